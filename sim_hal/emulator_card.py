"""The emulated Turbo PMAC2 card: variables, the on-line command interpreter, motors, plant.

Model (what the emulator promises, and where it simplifies):

* Time: the servo counter is ``floor(wall-clock time since start / servo period)`` with the
  period from I10 at start (as on the card, a new I10 takes effect only after a reset). The card
  catches up lazily: before every command line, and on the server's low-rate background tick,
  :func:`sim_hal.emulator_servo.servo_cycles` runs every servo cycle since the last catch-up in
  one compiled call (without the GIL): the closed-loop holds, the outputs, the plant
  (:mod:`sim_hal.plant`, one servo period per step, outputs held), the encoders and the
  protections. The enabled PLCs then scan once (``scan_on_advance``), or, in the server, once
  per background tick (:meth:`Card.scan_plcs`), as background PLCs run beside the host's
  commands.
* Output chain per motor: ``#nO{x}`` -> DAC = round(x/100 * Ixx69) -> volts = DAC/32767 * 10
  -> amplifier torque = clip(volts / V_amp, -1, 1) * T_max * PC13/100 -> slider force
  = sign * torque * 2 pi eta / lead (the physical values of ``hal.umac.drive``; each step a
  helper of :mod:`rtctl.model.drive_train`, as in :mod:`hal.umac.scaling`).
* Motor modes: killed (amplifier off, zero force), open loop (``O``), closed loop (``J/``,
  ``A``: a PD hold at the position where the loop closed, gains ``hold_kp``/``hold_kd``).
* Brakes: while any of the four amplifiers is off, the machine is held (velocity zero, no
  integration); the platform does not fall through its workspace.
* Protections (every servo cycle): soft limits Ixx13/Ixx14 [counts] (0 = off) and the fatal
  following error Ixx11 (closed loop, 1/16 count) kill the motor and set their status bits; I2T
  is a simplified model: ``acc += (DAC/32767)^2 - (Ixx57/32767)^2`` per servo cycle, a fault when
  acc > Ixx58.
* Reply framing follows I3 (0..3) and I6 (0..3) as set at the end of each line; a command that
  fails answers its error and the rest of the line is not executed (UNCONFIRMED on the card).

The motors' state lives in one array (``Card.mst``, rows ``MS_*`` of
:mod:`sim_hal.emulator_servo`, column = motor number); :class:`Motor` is a view of one column.
Per-motor I-variables that the servo uses (Ixx11, 13, 14, 57, 58, 69) are mirrored into
``Card.ivar`` by :meth:`Card.set_var`: write them through it.
"""

from __future__ import annotations

import math
import re
import threading
import time

import numpy as np

from rtctl.model import layout as L
from rtctl.model.drive_train import amplifier_torque, dac_from_percent, percent_from_dac
from sim_hal import emulator_servo as S
from sim_hal.emulator_commands import ERR_SYNTAX, MAX_RANGE, Commands
from sim_hal.emulator_plc import PlcError, PlcProgram
from sim_hal.emulator_servo import CLOSED, KILLED, OPEN
from sim_hal.plant import rng_seed

__all__ = ["Card", "Motor", "Port", "KILLED", "OPEN", "CLOSED", "ERR_SYNTAX", "MAX_RANGE"]

_SERVO_COUNTER_DEF = re.compile(r"^X:\$?0+,0,24(,[US])?$")
_IV_ROW = {sub: row for row, sub in enumerate(S.IV_SUFFIX)}


def _fmt(x: float) -> str:
    if math.isfinite(x) and x == int(x) and abs(x) < 1e15:
        return str(int(x))
    return f"{x:.10g}"


def _fmt_counts(x: float) -> str:
    return f"{round(x * 32.0) / 32.0:.5f}".rstrip("0").rstrip(".")


def _column(row: int, kind):
    def get(self):
        return kind(self._s[row, self.number])

    def put(self, value) -> None:
        self._s[row, self.number] = value
    return property(get, put)


class Motor:
    """One motor's card-side state, a view of column ``number`` of the motor-state array.

    ``slider`` = 0..3 when it drives a slider, else -1. Without ``state`` the motor has an
    array of its own.
    """

    __slots__ = ("number", "slider", "_s")

    def __init__(self, number: int, slider: int = -1, state: np.ndarray | None = None) -> None:
        if not 1 <= number <= S.N_MOTORS:
            raise ValueError(f"motor number = {number!r}: allowed 1..{S.N_MOTORS}")
        self.number, self.slider = number, slider
        self._s = np.zeros((S.MS_SIZE, S.N_MOTORS + 1)) if state is None else state

    mode = _column(S.MS_MODE, int)
    dac = _column(S.MS_DAC, int)
    out_pct = _column(S.MS_OUT_PCT, float)
    target = _column(S.MS_TARGET, float)      # closed-loop hold position [counts]
    counts = _column(S.MS_COUNTS, float)
    vel = _column(S.MS_VEL, float)            # counts per servo cycle
    jump = _column(S.MS_JUMP, float)          # injected encoder offset [counts]
    amp_fault = _column(S.MS_AMP_FAULT, bool)
    i2t_fault = _column(S.MS_I2T_FAULT, bool)
    fe_fault = _column(S.MS_FE_FAULT, bool)
    pos_limit = _column(S.MS_POS_LIMIT, bool)
    neg_limit = _column(S.MS_NEG_LIMIT, bool)
    i2t = _column(S.MS_I2T, float)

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
        self.sliders = np.array(self.numbers, dtype=np.int64)
        self.mst = np.zeros((S.MS_SIZE, S.N_MOTORS + 1))
        self.ivar = np.zeros((S.IV_SIZE, S.N_MOTORS + 1))
        self.motors = {n: Motor(n, state=self.mst) for n in range(1, S.N_MOTORS + 1)}
        for i, n in enumerate(self.numbers):
            self.motors[n].slider = i
        drive, mot = u["drive"], u["motors"]
        self.lead = np.array(drive["screw_lead_m"], float)
        self.eta = np.array(drive["screw_efficiency"], float)
        self.t_amp = amplifier_torque(drive["motor_max_torque_nm"],
                                      drive["amplifier_torque_percent_at_max_volts"])
        self.v_amp = float(drive["amplifier_max_torque_at_volts"])
        self.sign = np.array(mot["sign"], float)
        self.cpm = np.array(mot["counts_per_metre"], float)
        self.offset = np.array(mot["offset_m"], float)
        self.kp, self.kd = float(emu["hold_kp"]), float(emu["hold_kd"])
        self.firmware, self.cid, self.card_type = emu["firmware_version"], emu["cid"], emu["card_type"]
        self.heartbeat_var = u["heartbeat"]["variable"].upper()
        self.tripped_var = u["heartbeat"]["tripped_variable"].upper()
        self.heartbeat_cycle = -1
        self.servo_cycle = 0
        self.vars: dict[tuple[str, int], float] = {("I", 3): 1.0, ("I", 6): 3.0, ("I", 4): 1.0,
                                                   ("I", 5): 1.0, ("I", 10): float(emu["i10"])}
        for i, n in enumerate(self.numbers):
            for sub, value in ((0, 1), (11, emu["ixx11"]), (13, emu["ixx13"]),
                               (14, emu["ixx14"]), (57, emu["ixx57"]), (58, emu["ixx58"]),
                               (69, drive["ixx69"][i])):
                self.set_var("I", 100 * n + sub, float(value))
        self.mdefs: dict[int, str] = {0: "X:$000000,0,24,U"}
        self._counters = {0}                 # M-variables defined as the servo counter
        # the filter-result register of each slider motor (hal.umac.output.registers): an
        # M-variable defined on one of them is that motor's output in DAC units
        self._registers = {str(d).upper().replace(" ", ""): n
                           for d, n in zip(u["output"]["registers"], self.numbers)}
        self._outputs: dict[int, int] = {}   # M-variable number -> motor number
        self.enables = 0                     # times a killed slider motor was enabled again
        # the servo clock is set at power-on; writing I10 later changes nothing until a reset
        self.servo_period_s = float(emu["i10"]) / 8388608.0 * 1e-3
        self.sp = S.servo_params(self.servo_period_s, self.kp, self.kd, self.v_amp, self.sign,
                                 self.cpm, self.offset, self.lead, self.eta, self.t_amp)
        pa = build_plant_arrays(cfg)
        self.model, self.plant = pa.model, pa.plant
        self.pstate, self.rng = pa.pstate0.copy(), rng_seed(pa.seed)
        self.ws = np.zeros(max(S.SERVO_WS_MIN, L.WS_SIZE))
        self.forces, self.zs = np.zeros(4), np.zeros(4)
        self.flags = np.zeros(S.FL_SIZE)
        self.plcs_enabled: set[int] = set()
        self.program: PlcProgram | None = None
        #: True: every catch-up scans the PLCs once; False: only :meth:`scan_plcs` does (the
        #: server scans on its background tick, off the request path)
        self.scan_on_advance = True
        self.t0 = clock()
        self.last_advance_ns = self.last_scan_ns = self.t0
        self.killed_by_plc = False
        self.plc_kill_cycle = -1
        self.commands = 0
        self.interpreter = Commands(self)
        self._advancing = False
        self._plc_port = Port("plc")
        S.servo_cycles(self.sp, self.model, self.plant, self.sliders, self.ivar, self.pstate,
                       self.rng, self.mst, self.flags, 0, 0, self.ws, self.zs, self.forces)
        self._measure()
        for m in self.motors.values():
            m.target = m.counts

    @property
    def plant_fault(self) -> bool:
        """True after the plant left its workspace (the sliders were killed)."""
        return bool(self.flags[S.FL_PLANT_FAULT])

    # ------------------------------------------------------------------ variables
    def get_var(self, letter: str, number: int) -> float:
        if letter == "M":
            if number in self._counters:
                return float(self.servo_cycle % (1 << 24))
            if number in self._outputs:
                return float(self.motors[self._outputs[number]].dac)
        return self.vars.get((letter, number), 0.0)

    def set_var(self, letter: str, number: int, value: float) -> None:
        key = (letter, number)
        value = float(value)
        if letter == "M" and number in self._outputs:
            self.write_register(self.motors[self._outputs[number]], value)
            return
        if letter == "I" and 100 <= number < 100 * (S.N_MOTORS + 1):
            row = _IV_ROW.get(number % 100)
            if row is not None:
                self.ivar[row, number // 100] = value
        if f"{letter}{number}" == self.heartbeat_var and self.vars.get(key) != value:
            self.heartbeat_cycle = self.servo_cycle
        self.vars[key] = value

    def _ivar(self, motor: Motor, sub: int) -> float:
        return self.vars.get(("I", 100 * motor.number + sub), 0.0)

    def define(self, number: int, definition: str) -> None:
        """``M{number}->{definition}``."""
        self.mdefs[number] = definition
        if _SERVO_COUNTER_DEF.match(definition):
            self._counters.add(number)
        else:
            self._counters.discard(number)
        motor = self._registers.get(definition.upper().replace(" ", ""))
        if motor is None:
            self._outputs.pop(number, None)
        else:
            self._outputs[number] = motor

    # ------------------------------------------------------------------ time and physics
    def advance(self) -> None:
        """Catch the motors, the plant, the encoders and the PLCs up to the wall clock."""
        with self.lock:
            now = self.clock()
            target = int((now - self.t0) * 1e-9 / self.servo_period_s)
            n = target - self.servo_cycle
            if n <= 0 or self._advancing:
                return
            self._advancing = True
            try:
                S.servo_cycles(self.sp, self.model, self.plant, self.sliders, self.ivar,
                               self.pstate, self.rng, self.mst, self.flags, self.servo_cycle, n,
                               self.ws, self.zs, self.forces)
                self.servo_cycle = target
                self.last_advance_ns = now
                if self.scan_on_advance:
                    self._scan()
            finally:
                self._advancing = False

    def scan_plcs(self) -> None:
        """Catch up, then run one scan of every enabled PLC (the server's background scans)."""
        with self.lock:
            self.advance()
            if self._advancing:
                return
            self._advancing = True
            try:
                self._scan()
            finally:
                self._advancing = False
                self.last_scan_ns = self.clock()

    def _scan(self) -> None:
        if self.vars.get(("I", 5), 0.0) >= 2 and self.program is not None:
            for number in sorted(self.plcs_enabled):
                self.program.scan(number, self, self._plc_command)

    def _measure(self) -> None:
        S.servo_measure(self.sp, self.model, self.plant, self.sliders, self.pstate, self.rng,
                        self.mst, self.ws, self.zs)

    def _force_from_dac(self, m: Motor) -> float:
        """Slider force [N] of motor ``m``'s present DAC value (0 when killed)."""
        return float(S._force_from_dac(self.sp, self.mst, m.slider, m.number))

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
        """``#n?``: the two 24-bit status words as 12 hex digits (bits used by the backend)."""
        col = self.mst[:, m.number].tolist()
        mode = col[S.MS_MODE]
        w1 = ((self._ivar(m, 0) != 0) << 23 | (col[S.MS_NEG_LIMIT] != 0) << 22
              | (col[S.MS_POS_LIMIT] != 0) << 21 | (mode != KILLED) << 19
              | (mode != CLOSED) << 18 | (mode == CLOSED) << 13)
        in_pos = mode == CLOSED and abs(col[S.MS_TARGET] - col[S.MS_COUNTS]) < 10.0
        w2 = ((col[S.MS_I2T_FAULT] != 0) << 5 | (col[S.MS_AMP_FAULT] != 0) << 3
              | (col[S.MS_FE_FAULT] != 0) << 2 | in_pos)
        return f"{w1:06X}{w2:06X}"

    # ------------------------------------------------------------------ the interpreter
    def execute(self, text: str, port: Port) -> tuple[list[str], int]:
        """Run one command line; returns (data lines, error code or 0)."""
        with self.lock:
            self.advance()
            self.commands += 1
            lines: list[str] = []
            try:
                err = self.interpreter.run(text.upper(), port, lines)
            except Exception:  # a card answers every line; the client thread must survive
                err = ERR_SYNTAX
            return lines, err

    # ------------------------------------------------------------------ what commands read
    format_counts = staticmethod(_fmt_counts)
    format_value = staticmethod(_fmt)

    def read_position(self, m: Motor) -> str:
        """``P``: position [counts, 1/32 resolution]."""
        return _fmt_counts(m.counts)

    def read_velocity(self, m: Motor) -> str:
        """``V``: velocity [counts per servo cycle]."""
        return f"{m.vel:.3f}"

    def read_following_error(self, m: Motor) -> str:
        """``F``: following error [counts] (0 unless the loop is closed)."""
        return _fmt_counts(m.target - m.counts if m.mode == CLOSED else 0.0)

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
        """``#nO{pct}``: open loop, DAC = pct/100 * Ixx69 (pct clipped to +-100). It enables
        the amplifier, also of a killed motor."""
        s, j = self.mst, m.number
        if s[S.MS_AMP_FAULT, j] or s[S.MS_I2T_FAULT, j]:
            m.kill()
            return
        if s[S.MS_MODE, j] == KILLED and m.slider >= 0:
            self.enables += 1
        pct = max(-100.0, min(100.0, pct))
        s[S.MS_MODE, j], s[S.MS_OUT_PCT, j], s[S.MS_FE_FAULT, j] = OPEN, pct, 0.0
        limit = self.vars.get(("I", 100 * j + 69), 0.0)
        s[S.MS_DAC, j] = round(dac_from_percent(float(pct), limit))

    def close_loop(self, m: Motor) -> None:
        """``#nJ/``: close the loop at the present position."""
        if m.amp_fault or m.i2t_fault:
            return
        if m.mode == KILLED and m.slider >= 0:
            self.enables += 1
        m.mode, m.target, m.fe_fault = CLOSED, m.counts, False

    def write_register(self, m: Motor, dac: float) -> None:
        """A write to motor ``m``'s filter-result register [DAC units] (the 'variable
        O-command'): in open loop it is the output from the next servo cycle on; a killed motor
        keeps zero output and its amplifier off, and a closed loop overwrites it every servo
        cycle. The card does not apply Ixx69 to it: only the 16-bit range."""
        if m.mode != OPEN:
            return
        s, j = self.mst, m.number
        dac = int(round(max(-32767.0, min(32767.0, dac))))
        limit = self.vars.get(("I", 100 * j + 69), 0.0)
        s[S.MS_DAC, j] = dac
        s[S.MS_OUT_PCT, j] = percent_from_dac(float(dac), float(limit))

    def abort_all(self) -> None:
        """``A`` / Ctrl-A: every motor with its amplifier on holds its present position."""
        for m in self.motors.values():
            if m.mode == OPEN:
                m.mode, m.target = CLOSED, m.counts

    def set_amp_fault(self, number: int, on: bool = True) -> None:
        """The amplifier of motor ``number`` faults (killed, status bit) from now on."""
        with self.lock:
            self.advance()
            m = self.motors[number]
            m.amp_fault = on
            if on:
                m.kill()

    def add_encoder_jump(self, number: int, counts: float) -> None:
        """Motor ``number``'s position reads ``counts`` more from now on."""
        with self.lock:
            self.advance()
            self.motors[number].jump += counts
            self._measure()

    def clear_faults(self) -> None:
        """Clear the motors' fault flags and the heartbeat-kill record."""
        with self.lock:
            self.advance()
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
                "enables": self.enables,
                "plc_kill_cycle": self.plc_kill_cycle,
                "heartbeat_cycle": self.heartbeat_cycle,
                "heartbeat": self.vars.get(("P", int(self.heartbeat_var[1:])), 0.0),
                "plant_fault": self.plant_fault,
                "commands": self.commands,
                "plcs_enabled": sorted(self.plcs_enabled),
            }
