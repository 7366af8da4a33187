"""The emulated Turbo PMAC2 card: variables, the on-line command interpreter, motors, plant.

Model (what the emulator promises, and where it simplifies):

* Time: the servo counter is ``floor(wall-clock time since start / servo period)`` with the
  period from I10 at start (as on the card, a new I10 takes effect only after a reset). Before every command and on every tick of the servo thread the card
  catches up: the plant (:mod:`sim_hal.plant`) is integrated to the current servo cycle with
  the outputs held, the encoders are read, the protections and the PLC run.
* Output chain per motor: ``#nO{x}`` -> DAC = round(x/100 * Ixx69) -> volts = DAC/32767 * 10
  -> amplifier torque = clip(volts / V_amp, -1, 1) * T_max * PC13/100 -> slider force
  = sign * torque * 2 pi eta / lead (the physical values of ``hal.umac.drive``).
* Motor modes: killed (amplifier off, zero force), open loop (``O``), closed loop (``J/``,
  ``A``: a PD hold at the position where the loop closed, gains ``hold_kp``/``hold_kd``).
* Brakes: while any of the four amplifiers is off, the machine is held (velocity zero, no
  integration); the platform does not fall through its workspace.
* Protections: soft limits Ixx13/Ixx14 [counts] (0 = off) and the fatal following error Ixx11
  (closed loop, 1/16 count) kill the motor and set their status bits; I2T is a simplified
  model: ``acc += ((DAC/32767)^2 - (Ixx57/32767)^2) * cycles``, a fault when acc > Ixx58.
* Reply framing follows I3 (0..3) and I6 (0..3) as set at the end of each line; a command that
  fails answers its error and the rest of the line is not executed (UNCONFIRMED on the card).
"""

from __future__ import annotations

import math
import re
import threading
import time

import numpy as np

from rtctl import layout as L
from sim_hal.emulator_plc import PlcError, PlcProgram, parse_expression
from sim_hal.plant import PLANT_WS_MIN, plant_measure, plant_step, rng_seed

__all__ = ["Card", "Motor", "Port", "KILLED", "OPEN", "CLOSED"]

KILLED, OPEN, CLOSED = 0, 1, 2
ERR_SYNTAX = 3          # ERR003: unrecognised command or bad data
MAX_RANGE = 256         # values one range query may report
_SERVO_COUNTER_DEF = re.compile(r"^X:\$?0+,0,24(,[US])?$")
_VAR = re.compile(r"([IPQM])(\d+)(?:\.\.(\d+))?")
_NUM = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)")
_KEYWORD = re.compile(r"(VERSION|VERS|VER|CID|TYPE|DATE|(ENABLE|DISABLE)\s*PLC\s*(\d+))")


def _fmt(x: float) -> str:
    if math.isfinite(x) and x == int(x) and abs(x) < 1e15:
        return str(int(x))
    return f"{x:.10g}"


def _fmt_counts(x: float) -> str:
    return f"{round(x * 32.0) / 32.0:.5f}".rstrip("0").rstrip(".")


class Motor:
    """One motor's card-side state (``slider`` = 0..3 when it drives a slider, else -1)."""

    def __init__(self, number: int, slider: int = -1) -> None:
        self.number, self.slider = number, slider
        self.mode = KILLED
        self.out_pct = 0.0
        self.dac = 0
        self.target = 0.0          # closed-loop hold position [counts]
        self.counts = 0.0
        self.vel = 0.0             # counts per servo cycle
        self.jump = 0.0            # injected encoder offset [counts]
        self.amp_fault = self.i2t_fault = self.fe_fault = False
        self.pos_limit = self.neg_limit = False
        self.i2t = 0.0

    def kill(self) -> None:
        self.mode, self.out_pct, self.dac = KILLED, 0.0, 0


class Port:
    """Per-connection command state (addressed motor and coordinate system)."""

    def __init__(self, name: str = "") -> None:
        self.name, self.motor, self.cs = name, 1, 1


class Card:
    """The emulated card. Every public method takes the card's lock.

    Parameters
    ----------
    cfg : Config
        The whole configuration: ``hal.umac`` (motors, drive, heartbeat, emulator) and the
        plant (``plant``, ``machine``) through ``build_plant_arrays``.
    clock : callable
        Monotonic clock [ns].
    """

    def __init__(self, cfg, clock=time.monotonic_ns) -> None:
        from rtctl.config.build import build_plant_arrays
        u = cfg["hal"]["umac"]
        emu = u["emulator"]
        self.lock = threading.RLock()
        self.clock = clock
        self.numbers = [int(n) for n in u["motors"]["numbers"]]
        self.motors = {n: Motor(n) for n in range(1, 33)}
        for i, n in enumerate(self.numbers):
            self.motors[n].slider = i
        drive, mot = u["drive"], u["motors"]
        self.lead = np.array(drive["screw_lead_m"], float)
        self.eta = np.array(drive["screw_efficiency"], float)
        self.t_amp = (np.array(drive["motor_max_torque_nm"], float)
                      * drive["amplifier_torque_percent_at_max_volts"] / 100.0)
        self.v_amp = float(drive["amplifier_max_torque_at_volts"])
        self.sign = np.array(mot["sign"], float)
        self.cpm = np.array(mot["counts_per_metre"], float)
        self.offset = np.array(mot["offset_m"], float)
        self.kp, self.kd = float(emu["hold_kp"]), float(emu["hold_kd"])
        self.firmware, self.cid, self.card_type = emu["firmware_version"], emu["cid"], emu["card_type"]
        self.vars: dict[tuple[str, int], float] = {("I", 3): 1.0, ("I", 6): 3.0, ("I", 4): 1.0,
                                                   ("I", 5): 1.0, ("I", 10): float(emu["i10"])}
        for i, n in enumerate(self.numbers):
            for sub, value in ((0, 1), (11, emu["ixx11"]), (13, emu["ixx13"]),
                               (14, emu["ixx14"]), (57, emu["ixx57"]), (58, emu["ixx58"]),
                               (69, drive["ixx69"][i])):
                self.vars[("I", 100 * n + sub)] = float(value)
        self.mdefs: dict[int, str] = {0: "X:$000000,0,24,U"}
        # the servo clock is set at power-on; writing I10 later changes nothing until a reset
        self.servo_period_s = float(emu["i10"]) / 8388608.0 * 1e-3
        self.heartbeat_var = u["heartbeat"]["variable"].upper()
        pa = build_plant_arrays(cfg)
        self.model, self.plant = pa.model, pa.plant
        self.pstate, self.rng = pa.pstate0.copy(), rng_seed(pa.seed)
        self.ws = np.zeros(max(PLANT_WS_MIN, L.WS_SIZE))
        self.forces, self.zs = np.zeros(4), np.zeros(4)
        self.plcs_enabled: set[int] = set()
        self.program: PlcProgram | None = None
        self.servo_cycle = 0
        self.t0 = clock()
        self.plant_fault = False
        self.killed_by_plc = False
        self.plc_kill_cycle = -1
        self.heartbeat_cycle = -1
        self.commands = 0
        self._advancing = False
        self._plc_port = Port("plc")
        plant_step(self.model, self.plant, self.pstate, self.forces, self.pstate[L.PS_T], self.ws)
        self._measure()
        for m in self.motors.values():
            m.target = m.counts

    # ------------------------------------------------------------------ variables
    def get_var(self, letter: str, number: int) -> float:
        if letter == "M" and _SERVO_COUNTER_DEF.match(self.mdefs.get(number, "")):
            return float(self.servo_cycle % (1 << 24))
        return self.vars.get((letter, number), 0.0)

    def set_var(self, letter: str, number: int, value: float) -> None:
        key = (letter, number)
        if f"{letter}{number}" == self.heartbeat_var and self.vars.get(key) != value:
            self.heartbeat_cycle = self.servo_cycle
        self.vars[key] = float(value)

    def _ivar(self, motor: Motor, sub: int) -> float:
        return self.vars.get(("I", 100 * motor.number + sub), 0.0)

    # ------------------------------------------------------------------ time and physics
    def advance(self) -> None:
        """Catch the plant, encoders, protections and PLCs up to the wall clock."""
        with self.lock:
            period = self.servo_period_s
            target = int((self.clock() - self.t0) * 1e-9 / period)
            n = target - self.servo_cycle
            if n <= 0 or self._advancing:
                return
            self._advancing = True
            try:
                self._advance(n, period)
            finally:
                self._advancing = False

    def _advance(self, n: int, period: float) -> None:
        closed = any(self.motors[k].mode == CLOSED for k in self.numbers)
        steps = min(n, 64) if closed else 1        # a closed loop is stepped per servo cycle
        for k in range(steps):
            self._step(n - (steps - 1) if k == steps - 1 else 1, period)
        if self.vars.get(("I", 5), 0.0) >= 2 and self.program is not None:
            for number in sorted(self.plcs_enabled):
                self.program.scan(number, self, self._plc_command)

    def _step(self, cycles: int, period: float) -> None:
        sliders = [self.motors[n] for n in self.numbers]
        for m in sliders:
            if m.mode == CLOSED:
                self._hold_output(m)
            self.forces[m.slider] = self._force_from_dac(m) if m.mode != KILLED else 0.0
        t_end = (self.servo_cycle + cycles) * period
        if all(m.mode != KILLED for m in sliders) and not self.plant_fault:
            st = plant_step(self.model, self.plant, self.pstate, self.forces, t_end, self.ws)
            if st:
                self.plant_fault = True
                for m in sliders:
                    m.kill()
        self.pstate[L.PS_T] = t_end
        if any(m.mode == KILLED for m in sliders):
            self.pstate[L.PS_QD:L.PS_QD + 3] = 0.0          # brakes hold the machine
        self.servo_cycle += cycles
        prev = [m.counts for m in sliders]
        self._measure()
        for m, p in zip(sliders, prev):
            m.vel = (m.counts - p) / cycles
            self._protect(m, cycles)

    def _measure(self) -> None:
        plant_measure(self.model, self.plant, self.pstate, self.rng, self.ws, self.zs)
        for n in self.numbers:
            m = self.motors[n]
            i = m.slider
            m.counts = self.sign[i] * (self.zs[i] - self.offset[i]) * self.cpm[i] + m.jump

    def _force_from_dac(self, m: Motor) -> float:
        i = m.slider
        volts = m.dac / 32767.0 * 10.0
        torque = max(-1.0, min(1.0, volts / self.v_amp)) * self.t_amp[i]
        return self.sign[i] * torque * 2.0 * math.pi * self.eta[i] / self.lead[i]

    def _hold_output(self, m: Motor) -> None:
        i = m.slider
        err_m = (m.target - m.counts) / self.cpm[i] * self.sign[i]
        vel_m = m.vel / self.servo_period_s / self.cpm[i] * self.sign[i]
        force = self.kp * err_m - self.kd * vel_m
        volts = self.sign[i] * force * self.lead[i] / (2.0 * math.pi * self.eta[i]) \
            / self.t_amp[i] * self.v_amp
        limit = self._ivar(m, 69)
        m.dac = int(round(max(-limit, min(limit, volts / 10.0 * 32767.0))))
        m.out_pct = 100.0 * m.dac / limit if limit else 0.0

    def _protect(self, m: Motor, cycles: int) -> None:
        if m.mode == KILLED:
            return
        hi, lo = self._ivar(m, 13), self._ivar(m, 14)
        m.pos_limit = hi != 0.0 and m.counts > hi
        m.neg_limit = lo != 0.0 and m.counts < lo
        fe_lim = self._ivar(m, 11)
        if m.mode == CLOSED and fe_lim > 0 and abs(m.target - m.counts) * 16.0 > fe_lim:
            m.fe_fault = True
        cont, integ = self._ivar(m, 57) / 32767.0, self._ivar(m, 58)
        m.i2t = max(0.0, m.i2t + ((m.dac / 32767.0) ** 2 - cont * cont) * cycles)
        if integ > 0 and m.i2t > integ:
            m.i2t_fault = True
        if m.pos_limit or m.neg_limit or m.fe_fault or m.i2t_fault or m.amp_fault:
            m.kill()

    def _plc_command(self, text: str) -> None:
        sliders = [self.motors[n] for n in self.numbers]
        enabled = any(m.mode != KILLED for m in sliders)
        self.execute(text, self._plc_port)
        if enabled and all(m.mode == KILLED for m in sliders):
            self.killed_by_plc = True
            self.plc_kill_cycle = self.servo_cycle

    # ------------------------------------------------------------------ PLC download
    def download(self, text: str) -> None:
        """Load a PLC file: run its on-line lines and keep its PLC buffers."""
        with self.lock:
            program = PlcProgram(text)
            self.program = program
            for line in program.online:
                lines, err = self.execute(line, Port("download"))
                if err:
                    raise PlcError(f"download: {line!r} answered ERR{err:03d}")

    # ------------------------------------------------------------------ status words
    def motor_status(self, m: Motor) -> str:
        w1 = ((self._ivar(m, 0) != 0) << 23 | m.neg_limit << 22 | m.pos_limit << 21
              | (m.mode != KILLED) << 19 | (m.mode != CLOSED) << 18
              | (m.mode == CLOSED) << 13)
        in_pos = m.mode == CLOSED and abs(m.target - m.counts) < 10.0
        w2 = m.i2t_fault << 5 | m.amp_fault << 3 | m.fe_fault << 2 | in_pos
        return f"{w1:06X}{w2:06X}"

    # ------------------------------------------------------------------ the interpreter
    def execute(self, text: str, port: Port) -> tuple[list[str], int]:
        """Run one command line; returns (data lines, error code or 0)."""
        with self.lock:
            self.advance()
            self.commands += 1
            lines: list[str] = []
            try:
                err = self._run(text.upper(), port, lines)
            except Exception:  # a card answers every line; the client thread must survive
                err = ERR_SYNTAX
            return lines, err

    def _run(self, text: str, port: Port, out: list[str]) -> int:
        pos, n = 0, len(text)
        while pos < n:
            c = text[pos]
            if c in " \t":
                pos += 1
                continue
            if c < " ":
                self._control(ord(c), out)
                pos += 1
                continue
            try:
                pos = self._one(text, pos, port, out)
            except (PlcError, ValueError, OverflowError):
                return ERR_SYNTAX
            if pos < 0:
                return -pos
        return 0

    def _one(self, text: str, pos: int, port: Port, out: list[str]) -> int:
        """Execute the command at ``pos``; the next position, or -errcode."""
        if text.startswith("???", pos):
            out.append("000000000000")
            return pos + 3
        if text.startswith("??", pos):
            out.append("000000000000000000")
            return pos + 2
        m = self.motors.get(port.motor)
        c = text[pos]
        if c == "?":
            out.append(self.motor_status(m))
            return pos + 1
        if c in "#&":
            d = re.match(r"\d+", text[pos + 1:])
            if d is None:
                out.append(str(port.motor if c == "#" else port.cs))
                return pos + 1
            value = int(d.group())
            if c == "#":
                if value not in self.motors:
                    return -ERR_SYNTAX
                port.motor = value
            else:
                port.cs = value
            return pos + 1 + len(d.group())
        k = _KEYWORD.match(text, pos)
        if k:
            return self._keyword(k, out)
        v = _VAR.match(text, pos)
        if v:
            return self._variable(text, v, out)
        if c in "PVF":
            value = {"P": m.counts, "V": m.vel,
                     "F": (m.target - m.counts) if m.mode == CLOSED else 0.0}[c]
            out.append(_fmt_counts(value) if c != "V" else f"{value:.3f}")
            return pos + 1
        if c == "O":
            num = _NUM.match(text, pos + 1)
            if num is None:
                return -ERR_SYNTAX
            self.output(m, float(num.group()))
            return num.end()
        if c == "K":
            m.kill()
            return pos + 1
        if text.startswith("J/", pos):
            self.close_loop(m)
            return pos + 2
        if c == "A":
            self.abort_all()
            return pos + 1
        return -ERR_SYNTAX

    def _keyword(self, k, out: list[str]) -> int:
        word = k.group(1)
        if word.startswith("VER"):
            out.append(self.firmware)
        elif word == "CID":
            out.append(str(self.cid))
        elif word == "TYPE":
            out.append(self.card_type)
        elif word == "DATE":
            out.append("01/01/2010")
        elif k.group(2) == "ENABLE":
            self.plcs_enabled.add(int(k.group(3)))
        else:
            self.plcs_enabled.discard(int(k.group(3)))
        return k.end()

    def _variable(self, text: str, v, out: list[str]) -> int:
        letter, a = v.group(1), int(v.group(2))
        b = int(v.group(3)) if v.group(3) else a
        if b < a or b - a >= MAX_RANGE:
            return -ERR_SYNTAX
        pos = v.end()
        if text.startswith("->", pos):
            if letter != "M":
                return -ERR_SYNTAX
            d = re.match(r"[^\s]*", text[pos + 2:]).group()
            if not d:
                out.extend(self.mdefs.get(i, "*") for i in range(a, b + 1))
            else:
                for i in range(a, b + 1):
                    self.mdefs[i] = d
            return pos + 2 + len(d)
        if pos < len(text) and text[pos] == "=":
            fn, end = parse_expression(text, pos + 1)
            value = fn(self)
            for i in range(a, b + 1):
                self.set_var(letter, i, value)
            return end
        out.extend(_fmt(self.get_var(letter, i)) for i in range(a, b + 1))
        return pos

    def _control(self, code: int, out: list[str]) -> None:
        sliders = [self.motors[n] for n in range(1, 9)]
        if code == 0x0B:                                   # Ctrl-K: kill all
            for m in self.motors.values():
                m.kill()
        elif code == 0x01:                                 # Ctrl-A: abort all
            self.abort_all()
        elif code == 0x10:                                 # Ctrl-P: positions
            out.append(" ".join(_fmt_counts(m.counts) for m in sliders))
        elif code == 0x16:                                 # Ctrl-V: velocities
            out.append(" ".join(f"{m.vel:.3f}" for m in sliders))
        elif code == 0x06:                                 # Ctrl-F: following errors
            out.append(" ".join(_fmt_counts(m.target - m.counts if m.mode == CLOSED else 0.0)
                                for m in sliders))
        elif code == 0x02:                                 # Ctrl-B: status words
            out.append(" ".join(self.motor_status(m) for m in sliders))

    # ------------------------------------------------------------------ motor actions
    def output(self, m: Motor, pct: float) -> None:
        """``#nO{pct}``: open loop, DAC = pct/100 * Ixx69 (pct clipped to +-100)."""
        if m.amp_fault or m.i2t_fault:
            m.kill()
            return
        pct = max(-100.0, min(100.0, pct))
        m.mode, m.out_pct = OPEN, pct
        m.dac = int(round(pct / 100.0 * self._ivar(m, 69)))
        m.fe_fault = False

    def close_loop(self, m: Motor) -> None:
        """``#nJ/``: close the loop at the present position."""
        if m.amp_fault or m.i2t_fault:
            return
        m.mode, m.target, m.fe_fault = CLOSED, m.counts, False

    def abort_all(self) -> None:
        """``A`` / Ctrl-A: every motor with its amplifier on holds its present position."""
        for m in self.motors.values():
            if m.mode == OPEN:
                m.mode, m.target = CLOSED, m.counts

    def set_amp_fault(self, number: int, on: bool = True) -> None:
        with self.lock:
            m = self.motors[number]
            m.amp_fault = on
            if on:
                m.kill()

    def add_encoder_jump(self, number: int, counts: float) -> None:
        with self.lock:
            self.motors[number].jump += counts
            self._measure()

    def clear_faults(self) -> None:
        """Clear the motors' fault flags and the heartbeat-kill record."""
        with self.lock:
            self.killed_by_plc, self.plc_kill_cycle = False, -1
            for m in self.motors.values():
                m.amp_fault = m.i2t_fault = m.fe_fault = False
                m.i2t = 0.0

    # ------------------------------------------------------------------ framing
    def format_reply(self, lines: list[str], err: int) -> bytes:
        """The reply bytes for ``lines`` / ``err`` under the current I3 and I6."""
        i3, i6 = int(self.vars.get(("I", 3), 2)), int(self.vars.get(("I", 6), 1))
        lead = b"\n" if i3 in (1, 3) else b""
        body = b"".join(lead + s.encode("ascii") + b"\r" for s in lines)
        if err:
            if i6 in (0, 2):
                return body + b"\x07"
            return body + (b"\x07\r" if i6 == 3 else b"\x07") + b"ERR%03d\r" % err
        if i3 == 2 or i3 == 3:
            return body + b"\x06"
        return body + (b"\n" if i3 == 1 and not lines else b"")

    def snapshot(self) -> dict:
        """The card's state for tests and people (JSON-friendly)."""
        with self.lock:
            self.advance()
            sl = [self.motors[n] for n in self.numbers]
            return {
                "servo_cycle": self.servo_cycle,
                "outputs_pct": [m.out_pct for m in sl],
                "dac": [m.dac for m in sl],
                "forces_n": [float(f) for f in self.forces],
                "amp_enabled": [m.mode != KILLED for m in sl],
                "open_loop": [m.mode == OPEN for m in sl],
                "amp_fault": [m.amp_fault for m in sl],
                "counts": [m.counts for m in sl],
                "zs_m": [float(z) for z in self.zs],
                "pose": [float(x) for x in self.pstate[:3]],
                "killed_by_heartbeat": self.killed_by_plc,
                "plc_kill_cycle": self.plc_kill_cycle,
                "heartbeat_cycle": self.heartbeat_cycle,
                "heartbeat": self.vars.get(("P", int(self.heartbeat_var[1:])), 0.0),
                "plant_fault": self.plant_fault,
                "commands": self.commands,
                "plcs_enabled": sorted(self.plcs_enabled),
            }
