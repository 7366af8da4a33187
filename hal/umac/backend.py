"""``UmacHardware``: the HAL lifecycle on a Delta Tau UMAC (Turbo PMAC2) over TCP.

Card settings it needs: I3=2 and I6=1 (written at start-up, with I4=0), motors activated
(Ixx00=1), the servo counter M0->X:$0,0,24,U, the heartbeat PLC ``hal/umac/heartbeat.plc``
loaded and enabled (I5=2), and the card's protections on: Ixx11 (fatal following error),
Ixx13/Ixx14 (soft limits) and Ixx57/Ixx58 (I2T). Ixx69 must equal ``hal.umac.drive.ixx69``.

One cycle is ONE GETRESPONSE line, writes first so that a failing read cannot cancel them::

    P100=<n> #1O<o1>#2O<o2>#3O<o3>#4O<o4> M0 #1P#2P#3P#4P #1?#2?#3?#4?

answered by ``servo counter, 4 positions [counts], 4 status words`` (9 lines, 5 without
``read_status``) and ACK. ``read(t_ns, out_zs)`` sends that line with the outputs of the last
``write`` and waits for its reply (bounded by ``exchange_timeout_fraction`` of the period);
``write(t_ns, forces)`` only converts and holds the forces. So the forces computed from a
reading go out with the next exchange, ``measurement_delay_cycles = 1``, and every reading is
taken when ``read`` runs (a late cycle does not misdate its sample). In INACTIVE the line has
no outputs (``P100=<n> M0 #1P...``).

Every cycle the reply count, the servo counter and the status words are checked. A wrong count,
garbage, an ``ERRnnn``, a missed deadline or a lost link is returned as a ``HAL_*`` status
and latched: the backend moves to ERROR, fires zero outputs and a kill at once (best effort,
without waiting), and sends no other traffic; writes are never resent. ``deactivate()``
resynchronises (drain, FLUSH, sync probe; reconnecting if needed), sends zero outputs and
the kill, and checks that the amplifiers are off. ``close()`` does the same before it closes
the link, so every exit path (deactivate, close, ``__exit__``, a latched error) leaves the
outputs at zero. If the host dies, the card's heartbeat PLC kills the motors after
``hal.umac.heartbeat.timeout_servo_cycles``.
"""

from __future__ import annotations

import re
import time
from collections.abc import Mapping

import numpy as np
import structlog

from hal.interface import (HAL_AMP_FAULT, HAL_BAD_VALUE, HAL_DEVICE_ERROR, HAL_NOT_ACTIVE,
                           HAL_OK, HAL_PROTOCOL, HAL_STALE, Hardware, HalError, HalState)
from hal.umac import protocol as proto
from hal.umac.scaling import build_scale, metres_from_counts, percent_from_force
from hal.umac.transport import Transport
from rtctl.layout import ST_NONFINITE

__all__ = ["UmacHardware", "STATUS_AMP_ENABLED", "STATUS_OPEN_LOOP", "STATUS_FAULT_BITS"]

log = structlog.get_logger("hal.umac.backend")

# `#n?` = word 1 (bits 47..24 here) and word 2 (bits 23..0)
STATUS_AMP_ENABLED = 1 << (24 + 19)
STATUS_OPEN_LOOP = 1 << (24 + 18)
STATUS_FAULT_BITS = {1 << 6: "integrated fatal following error", 1 << 5: "I2T amplifier fault",
                     1 << 3: "amplifier fault", 1 << 2: "fatal following error"}
_FAULT_MASK = sum(STATUS_FAULT_BITS)
_PVAR = re.compile(r"^[PMQ]\d+$")
HEARTBEAT_WRAP = 1_000_000


class UmacHardware(Hardware):
    """The UMAC backend (see the module docstring for the cycle and the fault handling).

    Parameters
    ----------
    umac : Mapping
        The resolved ``hal.umac`` section.
    model : ndarray (MODEL_SIZE,)
        The controller's model (``rtctl.layout`` MODEL_*), for the FK consistency check.
    period_s : float
        Loop period [s]; the per-cycle deadline is ``exchange_timeout_fraction * period_s``.
    encoder_residual_max : float
        FK consistency limit [m]: activation is refused above it.
    clock : callable
        Monotonic clock [ns] for deadlines.
    """

    measurement_delay_cycles = 1

    def __init__(self, umac: Mapping, model, period_s: float, *,
                 encoder_residual_max: float = 5e-4, clock=time.monotonic_ns) -> None:
        super().__init__()
        if not (np.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s = {period_s!r}: must be > 0 (unit s)")
        self.u = umac
        self.model = np.asarray(model, dtype=np.float64)
        self.period_s = float(period_s)
        self.encoder_residual_max = float(encoder_residual_max)
        self.clock = clock
        self.numbers = [int(n) for n in umac["motors"]["numbers"]]
        if len(set(self.numbers)) != 4:
            raise ValueError(f"hal.umac.motors.numbers = {self.numbers}: must be 4 distinct motors")
        hb = umac["heartbeat"]
        for key in ("variable", "tripped_variable", "scan_variable", "timeout_variable"):
            if not _PVAR.match(str(hb[key]).upper()):
                raise ValueError(f"hal.umac.heartbeat.{key} = {hb[key]!r}: must be a P, M or Q "
                                 "variable such as P100")
        if not re.match(r"^M\d+$", str(umac["card"]["servo_counter"]).upper()):
            raise ValueError(f"hal.umac.card.servo_counter = {umac['card']['servo_counter']!r}: "
                             "must be an M-variable such as M0")
        self.byteorder = umac["wvalue_byteorder"]
        card = umac["card"]
        self._setup_line = f"I3={card['i3']} I6={card['i6']}" + (
            f" I4={card['i4']}" if card["i4"] is not None else "")
        self.transport = Transport(umac["host"], umac["port"],
                                   connect_timeout_s=umac["connect_timeout_s"], clock=clock,
                                   sync_command=self._setup_line)
        self.parser = proto.ReplyParser(error_ack=umac["error_reply_ends_with_ack"])
        self.scale = build_scale(umac)
        self._deadline_ns = max(1, int(umac["exchange_timeout_fraction"] * period_s * 1e9))
        self._setup_s = float(umac["setup_timeout_s"])
        # resynchronisation waits for the stream to be quiet for longer than a slow reply takes
        # (twice the per-cycle deadline, at least 5 ms, at most half the set-up timeout)
        self._quiet_s = min(0.5 * self._setup_s, max(0.005, 2e-9 * self._deadline_ns))
        self._build_lines()
        self._pct = np.zeros(4)
        self._counts = np.zeros(4)
        self._zs = np.zeros(4)
        self._status = [0, 0, 0, 0]
        self._stopped = True
        self._killed = True         # a kill went out since the last activation (no O0 after it)
        self._hb = 0
        self._servo = -1
        self.card: dict = {}
        self.problems: list[str] = []
        self.n_cycles = self.n_stale = self.n_saturated = 0

    @classmethod
    def from_config(cls, cfg, model, period_s: float) -> "UmacHardware":
        """Build from the loaded configuration.

        Parameters
        ----------
        cfg : rtctl.config.loader.Config
            The whole configuration; reads ``hal.umac`` (declared in
            :mod:`hal.umac.settings`) and ``supervisor.encoder_residual_max``.
        model : ndarray (MODEL_SIZE,)
            The controller's MODEL vector (``build_core_arrays(cfg).model``), for the FK check.
        period_s : float
            The loop period [s] (``1 / loop.rate_hz``).

        Returns
        -------
        UmacHardware
            UNCONFIGURED: nothing is connected until ``configure()``.

        Raises
        ------
        ValueError
            If the section is inconsistent (e.g. the cycle line exceeds ``max_line_chars``).
        """
        return cls(cfg["hal"]["umac"], model, period_s,
                   encoder_residual_max=cfg["supervisor"]["encoder_residual_max"])

    # ------------------------------------------------------------------ command lines
    def _build_lines(self) -> None:
        m = self.numbers
        hb = self.u["heartbeat"]["variable"].upper()
        reads = self.u["card"]["servo_counter"].upper() + " " + "".join(f"#{n}P" for n in m)
        if self.u["read_status"]:
            reads += " " + "".join(f"#{n}?" for n in m)
        self.n_reply = 5 + (4 if self.u["read_status"] else 0)
        self._fmt_write = f"{hb}=%d " + "".join(f"#{n}O%.4f" for n in m) + " " + reads
        self._fmt_read = f"{hb}=%d " + reads
        self._zero_line = "".join(f"#{n}O0" for n in m)
        kill = self.u["card"]["kill_command"]
        if kill == "motor_k":
            self._kill_request = proto.getresponse_request("".join(f"#{n}K" for n in m),
                                                           byteorder=self.byteorder)
        elif kill == "ctrl_k":
            self._kill_request = proto.getresponse_request(bytes((proto.CTRL_K,)))
        else:
            self._kill_request = proto.ctrl_response_request(proto.CTRL_K, byteorder=self.byteorder)
        # the emergency stop is the kill alone: '#nK' (and Ctrl-K) force zero output and disable
        # the amplifier, whereas a separate '#nO0' re-enables a killed amplifier; if a link
        # failure split a zero line from its kill, the amplifiers would stay enabled
        self._emergency = self._kill_request
        longest = len(self._fmt_write % ((HEARTBEAT_WRAP - 1,) + (-100.0,) * 4))
        if longest > self.u["max_line_chars"]:
            raise ValueError(f"the cycle line has {longest} characters: more than "
                             f"hal.umac.max_line_chars = {self.u['max_line_chars']}")

    def _next_heartbeat(self) -> int:
        self._hb = self._hb % (HEARTBEAT_WRAP - 1) + 1
        return self._hb

    # ------------------------------------------------------------------ start-up checks
    def _query(self, line: str, n_lines: int | None, what: str) -> list[str]:
        """One start-up exchange; raises HalError unless it answers OK with ``n_lines``."""
        replies = self.transport.exchange(proto.getresponse_request(line, byteorder=self.byteorder),
                                          self.parser, self.clock() + int(self._setup_s * 1e9))
        if isinstance(replies, int):
            raise HalError(f"{what}: no valid reply from the card at {self.u['host']}:"
                           f"{self.u['port']} ({self.transport.latch_reason})")
        reply = replies[-1]
        if reply.kind == proto.ReplyKind.ERROR:
            raise HalError(f"{what}: the card answered ERR{reply.error_code:03d} to {line!r}")
        if reply.kind != proto.ReplyKind.OK or (n_lines is not None and len(reply.lines) != n_lines):
            raise HalError(f"{what}: expected {n_lines} line(s) and ACK for {line!r}, got "
                           f"{reply.kind.name} {list(reply.lines)!r}")
        return list(reply.lines)

    def _query_numbers(self, names: list[str], what: str) -> list[float]:
        lines = self._query(" ".join(names), len(names), what)
        try:
            return [float(x) for x in lines]
        except ValueError:
            raise HalError(f"{what}: unreadable values {lines!r} for {names}") from None

    def _read_statuses(self, what: str) -> list[int]:
        lines = self._query("".join(f"#{n}?" for n in self.numbers), 4, what)
        try:
            return [int(x, 16) for x in lines]
        except ValueError:
            raise HalError(f"{what}: unreadable status words {lines!r}") from None

    def _check_identity(self) -> None:
        card = self.u["card"]
        self._query(self._setup_line, 0, "start-up settings")
        version = self._query("ver", 1, "firmware version")[0].strip()
        if not re.search(card["firmware_regex"], version):
            raise HalError(f"the card's firmware 'ver' = {version!r} does not match "
                           f"hal.umac.card.firmware_regex = {card['firmware_regex']!r}")
        cid_text = self._query("cid", 1, "card ID")[0].strip()
        try:
            cid = int(cid_text)
        except ValueError:
            raise HalError(f"the card's 'cid' = {cid_text!r} is not a number") from None
        if card["allowed_cids"] and cid not in card["allowed_cids"]:
            raise HalError(f"the card's cid = {cid} is not in hal.umac.card.allowed_cids = "
                           f"{list(card['allowed_cids'])}")
        i10 = int(self._query_numbers(["I10"], "servo period")[0])
        if card["expected_i10"] is not None and i10 != card["expected_i10"]:
            raise HalError(f"the card's I10 = {i10}: hal.umac.card.expected_i10 = "
                           f"{card['expected_i10']}")
        servo_s = i10 / 8388608.0 * 1e-3
        self.card = {"firmware": version, "cid": cid, "i10": i10, "servo_period_s": servo_s}
        hb_s = self.u["heartbeat"]["timeout_servo_cycles"] * servo_s
        if hb_s < max(3.0 * self.period_s, 2e-9 * self._deadline_ns):
            raise HalError(f"hal.umac.heartbeat.timeout_servo_cycles gives {hb_s * 1e3:.1f} ms on "
                           f"this card: must exceed 3 loop periods and 2 exchange deadlines "
                           f"({max(3.0 * self.period_s, 2e-9 * self._deadline_ns) * 1e3:.1f} ms)")

    def _check_motors(self) -> list[str]:
        """Read each motor's settings; raise on hard mismatches, return protection problems."""
        problems, i69 = [], []
        expected = list(self.u["drive"]["ixx69"])
        for i, n in enumerate(self.numbers):
            names = [f"I{n}{k:02d}" for k in (0, 11, 13, 14, 57, 58, 69)]
            ixx00, ixx11, ixx13, ixx14, ixx57, ixx58, ixx69 = self._query_numbers(
                names, f"motor {n} settings")
            if ixx00 != 1:
                raise HalError(f"motor {n}: I{n}00 = {ixx00:g}, the motor is not activated")
            if int(ixx69) != expected[i]:
                raise HalError(f"motor {n}: I{n}69 = {ixx69:g} on the card, but "
                               f"hal.umac.drive.ixx69[{i}] = {expected[i]}: fix one of them")
            i69.append(int(ixx69))
            if ixx11 == 0:
                problems.append(f"motor {n}: fatal following error limit I{n}11 = 0 (off)")
            if ixx13 == 0 or ixx14 == 0:
                problems.append(f"motor {n}: soft limit off (I{n}13 = {ixx13:g}, "
                                f"I{n}14 = {ixx14:g})")
            if ixx57 == 0 or ixx58 == 0:
                problems.append(f"motor {n}: I2T protection off (I{n}57 = {ixx57:g}, "
                                f"I{n}58 = {ixx58:g})")
        self.scale = build_scale(self.u, ixx69=i69)
        self.card["ixx69"] = i69
        self._warm_up()
        return problems + self._check_heartbeat_plc()

    def _warm_up(self) -> None:
        """Compile the per-cycle kernels now (writable and read-only force arrays)."""
        frozen = np.zeros(4)
        frozen.flags.writeable = False
        for forces in (np.zeros(4), frozen):
            percent_from_force(self.scale, forces, self._pct)
        metres_from_counts(self.scale, self._counts, self._zs)

    def _check_heartbeat_plc(self) -> list[str]:
        hb = self.u["heartbeat"]
        self._query(f"{hb['timeout_variable']}={hb['timeout_servo_cycles']}", 0, "heartbeat timeout")
        scan = hb["scan_variable"]
        first = self._query_numbers([scan], "heartbeat PLC")[0]
        deadline = time.monotonic() + self._setup_s
        while time.monotonic() < deadline:
            if self._query_numbers([scan], "heartbeat PLC")[0] != first:
                return []
            time.sleep(0.01)
        return [f"heartbeat PLC not running ({scan} did not change in {self._setup_s} s)"]

    def _check_amplifiers(self, what: str) -> list[int]:
        words = self._read_statuses(what)
        bad = [f"motor {n}: {name}" for n, w in zip(self.numbers, words)
               for bit, name in STATUS_FAULT_BITS.items() if w & bit]
        if bad:
            raise HalError(f"{what}: " + "; ".join(bad) + " (clear the fault on the card)")
        return words

    def _encoder_problems(self) -> list[str]:
        residual = self._fk_residual()
        if residual > self.encoder_residual_max:
            return [f"encoder consistency residual {residual:.3g} m > "
                    f"supervisor.encoder_residual_max = {self.encoder_residual_max:g}"]
        return []

    def _fk_residual(self) -> float:
        from rtctl.kinematics import forward_kinematics_checked
        self._exchange_read()
        if self.state == HalState.ERROR:
            raise HalError(f"reading the encoders failed: {self.error}")
        try:
            pose, residual, _ = forward_kinematics_checked(self.model, self._zs, max_iter=50)
        except ValueError as exc:
            raise HalError(f"the encoder readings zs = {self._zs.tolist()} m give no pose: "
                           f"{exc}") from None
        self.card["pose"] = pose.tolist()
        self.card["fk_residual_m"] = residual
        return residual

    # ------------------------------------------------------------------ lifecycle
    def configure(self) -> None:
        """Connect, set I3/I6/I4, check ver, cid, I10, each motor's settings, the heartbeat PLC,
        the amplifiers and the encoders; afterwards reads work and writes are refused.

        Raises
        ------
        HalError
            With the reason (unreachable card, wrong firmware or cid, Ixx69 mismatch, ...).
        """
        if self.state not in (HalState.UNCONFIGURED, HalState.INACTIVE):
            raise HalError(f"configure() in state {self.state.name}: only from UNCONFIGURED "
                           "or INACTIVE")
        self.transport.allow_reconnect = True
        self.transport.connect()
        self._stopped = False
        if self.transport.reset(self.parser, timeout_s=self._setup_s, quiet_s=self._quiet_s):
            raise HalError(f"no sync with the card: {self.transport.latch_reason}")
        self._check_identity()
        self.problems = self._check_motors()
        self.error, self.error_status = None, HAL_OK
        self.state = HalState.INACTIVE
        words = self._read_statuses("configure")
        self.problems += [f"motor {n}: {name}" for n, w in zip(self.numbers, words)
                          for bit, name in STATUS_FAULT_BITS.items() if w & bit]
        self.problems += self._encoder_problems()
        log.info("umac_configured", **self.card, problems=self.problems)

    def activate(self, hold_forces: np.ndarray | None = None) -> None:
        """Refuse on faults or missing protection, else enable the amplifiers with O0.

        Raises
        ------
        HalError
            Listing every reason.
        """
        if self.state != HalState.INACTIVE:
            raise HalError(f"activate() in state {self.state.name}: configure() first "
                           "(or deactivate() after a fault)")
        if self.transport.latched and self.transport.reset(self.parser, timeout_s=self._setup_s, quiet_s=self._quiet_s):
            raise HalError(f"no sync with the card: {self.transport.latch_reason}")
        self.error, self.error_status = None, HAL_OK
        self._check_amplifiers("activate")
        protection = self._check_motors()
        refuse = self._encoder_problems()
        card = self.u["card"]
        if protection and card["require_protection"] and not card["allow_unprotected"]:
            refuse += protection
        if refuse:
            raise HalError("activation refused: " + "; ".join(refuse))
        self._stopped = False
        self._killed = False
        self._query(f"{self.u['heartbeat']['variable']}={self._next_heartbeat()} "
                    + self._zero_line, 0, "enable")
        words = self._check_amplifiers("enable")
        off = [n for n, w in zip(self.numbers, words)
               if not (w & STATUS_AMP_ENABLED and w & STATUS_OPEN_LOOP)]
        if off:
            self._safe_stop()
            raise HalError(f"motors {off}: amplifier not enabled in open loop after O0")
        self.transport.allow_reconnect = False
        self.n_cycles = 0
        self._pct[:] = 0.0
        self.state = HalState.ACTIVE
        log.info("umac_active", unprotected=protection)

    def deactivate(self) -> None:
        """Zero outputs and kill (resynchronising first if needed). Never raises."""
        try:
            if not self._stopped:
                self._safe_stop()
        except Exception as exc:  # the last line of defence must not raise
            log.error("umac_deactivate_failed", error=repr(exc))
            self.transport.send_now(self._emergency)
        finally:
            self.transport.allow_reconnect = True
            if self.state in (HalState.ACTIVE, HalState.ERROR):
                self.state = HalState.INACTIVE
            self.stop_confirmed = bool(self._stopped)
            self.stop_unconfirmed_reason = (None if self._stopped else
                                            "kill not confirmed (umac_stop_unconfirmed in the log)")

    def close(self) -> None:
        """Deactivate (zero + kill), then close the link. Never raises; idempotent."""
        if self.state == HalState.FINALIZED:
            return
        self.deactivate()
        self.transport.close()
        self.state = HalState.FINALIZED

    def _safe_stop(self) -> None:
        if not self.transport.connected and self.state == HalState.UNCONFIGURED:
            self._stopped = True
            return
        self.transport.allow_reconnect = True
        for _ in range(2):              # a second round if the link failed during the first
            if self.transport.latched or self.parser.busy or self.parser.pending:
                if self.transport.reset(self.parser, timeout_s=self._setup_s, quiet_s=self._quiet_s):
                    self.transport.send_now(self._emergency)
                    log.error("umac_stop_unconfirmed", reason=self.transport.latch_reason)
                    return
            deadline = self.clock() + int(self._setup_s * 1e9)
            if not self._killed:
                # zero first (the heartbeat with it, so the PLC does not cut in mid-stop); once
                # a kill has gone out, no O0 may follow: it would re-enable the amplifiers
                hb = self.u["heartbeat"]["variable"]
                line = f"{hb}={self._next_heartbeat()} {self._zero_line}"
                self.transport.exchange(proto.getresponse_request(line), self.parser, deadline)
            self.transport.exchange(self._kill_request, self.parser, deadline)
            self._killed = True
            if not self.transport.latched:
                break
        if self.transport.latched:          # e.g. a kill form that answers nothing
            self.transport.reset(self.parser, timeout_s=self._setup_s, quiet_s=self._quiet_s)
        try:
            words = self._read_statuses("deactivate")
        except HalError as exc:
            log.error("umac_stop_unconfirmed", reason=str(exc))
            return
        on = [n for n, w in zip(self.numbers, words) if w & STATUS_AMP_ENABLED]
        if on:
            self.transport.send_now(self._emergency)
            log.error("umac_stop_unconfirmed", reason=f"amplifiers still enabled: motors {on}")
            return
        self._stopped = True
        try:
            tripped = self._query_numbers([self.u["heartbeat"]["tripped_variable"]], "PLC")[0]
        except HalError:
            tripped = float("nan")
        log.info("umac_stopped", heartbeat_plc_tripped=tripped)

    # ------------------------------------------------------------------ the cycle
    def _fail(self, status: int, reason: str) -> int:
        if self.state == HalState.ACTIVE:
            self.transport.send_now(self._emergency)
            self._killed = True
        self._stopped = False
        self.transport.latch(status, reason)
        return self._latch(status, reason)

    def _exchange_read(self) -> int:
        """One cycle exchange: the outputs (when ACTIVE), the heartbeat and the reads."""
        if self.state == HalState.ACTIVE:
            p = self._pct
            line = self._fmt_write % (self._next_heartbeat(), p[0], p[1], p[2], p[3])
        else:
            line = self._fmt_read % self._next_heartbeat()
        replies = self.transport.exchange(proto.getresponse_cycle_request(line), self.parser,
                                          self.clock() + self._deadline_ns)
        if isinstance(replies, int):
            return self._fail(replies, self.transport.latch_reason)
        reply = replies[-1]
        if len(replies) != 1 or reply.kind != proto.ReplyKind.OK:
            if reply.kind == proto.ReplyKind.ERROR:
                return self._fail(HAL_DEVICE_ERROR, f"the card answered ERR{reply.error_code:03d}"
                                  " to the cycle line")
            return self._fail(HAL_PROTOCOL, f"cycle reply {reply.kind.name}")
        return self._parse(reply.lines)

    def _parse(self, lines) -> int:
        if len(lines) != self.n_reply:
            return self._fail(HAL_PROTOCOL, f"{len(lines)} reply lines, expected {self.n_reply}")
        try:
            servo = int(float(lines[0]))
            self._counts[:] = (float(lines[1]), float(lines[2]), float(lines[3]), float(lines[4]))
            if self.n_reply == 9:
                st = self._status
                st[0], st[1], st[2], st[3] = (int(lines[5], 16), int(lines[6], 16),
                                              int(lines[7], 16), int(lines[8], 16))
        except ValueError:
            return self._fail(HAL_PROTOCOL, f"unreadable cycle reply {list(lines)!r}")
        if metres_from_counts(self.scale, self._counts, self._zs) & ST_NONFINITE:
            return self._fail(HAL_BAD_VALUE, f"non-finite position {self._counts.tolist()}")
        status = HAL_OK
        if servo == self._servo:
            status |= HAL_STALE
            self.n_stale += 1
        self._servo = servo
        self.n_cycles += 1
        if self.n_reply == 9:
            faults = 0
            active = self.state == HalState.ACTIVE
            for w in self._status:
                faults |= w & _FAULT_MASK
                if active and not w & STATUS_AMP_ENABLED:
                    faults |= 1 << 24
            if faults:
                if active:
                    return self._fail(HAL_AMP_FAULT, "amplifier disabled or faulted: status "
                                      + " ".join(f"{w:012X}" for w in self._status))
                status |= HAL_AMP_FAULT
        return status

    def read(self, t_ns: int, out_zs: np.ndarray) -> int:
        """Exchange the cycle line; slider positions [m] into ``out_zs`` (4,); a ``HAL_*``
        status. Never raises."""
        try:
            if self.state not in (HalState.INACTIVE, HalState.ACTIVE):
                out_zs[:] = self._zs
                return self.error_status if self.state == HalState.ERROR else HAL_NOT_ACTIVE
            status = self._exchange_read()
            out_zs[:] = self._zs
            return status
        except Exception as exc:  # never raise inside the cycle
            return self._fail(HAL_PROTOCOL, f"read failed: {exc!r}")

    def write(self, t_ns: int, forces: np.ndarray) -> int:
        """Hold the four slider forces [N] for the next exchange. Never raises."""
        try:
            if self.state != HalState.ACTIVE:
                return HAL_NOT_ACTIVE | (self.error_status if self.state == HalState.ERROR else 0)
            st = percent_from_force(self.scale, forces, self._pct)
            if st & ST_NONFINITE:
                self._pct[:] = 0.0
                return self._fail(HAL_BAD_VALUE, f"non-finite force command {list(forces)!r}")
            if st:
                self.n_saturated += 1
            return HAL_OK
        except Exception as exc:  # never raise inside the cycle
            return self._fail(HAL_BAD_VALUE, f"write failed: {exc!r}")

    def info(self) -> dict:
        """Card identity, settings, problems found and link statistics."""
        out = super().info()
        out.update(host=self.u["host"], port=self.u["port"], card=dict(self.card),
                   problems=list(self.problems), cycles=self.n_cycles, stale=self.n_stale,
                   saturated=self.n_saturated, link=self.transport.stats(), error=self.error)
        return out
