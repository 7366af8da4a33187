"""``UmacHardware``: the HAL lifecycle on a Delta Tau UMAC (Turbo PMAC2) over TCP.

Card settings it needs: I3=2 and I6=1 (written at start-up, with I4=0), motors activated
(Ixx00=1), the servo counter M0->X:$0,0,24,U, the heartbeat PLC ``hal/umac/heartbeat.plc``
loaded and enabled (I5=2), and the card's protections on: Ixx11 (fatal following error),
Ixx13/Ixx14 (soft limits) and Ixx57/Ixx58 (I2T). Ixx69 must equal ``hal.umac.drive.ixx69``.
At start-up it defines the output M-variables (``hal.umac.output``: ``M1101->...``) on the
motors' filter-result registers.

The enable (``activate(hold_forces)``) is ONE line: heartbeat, the PLC's kill latch re-armed,
the amplifiers on with the output that holds the start pose::

    P100=<n> P101=0 #1O<h1>#2O<h2>#3O<h3>#4O<h4> M0

One cycle is ONE GETRESPONSE line, writes first so that a failing read cannot cancel them::

    P100=<n> M1101=<d1> M1201=<d2> M1301=<d3> M1401=<d4> M0 #1P#2P#3P#4P P101 P100 #1?#2?#3?#4?

(the outputs in DAC units on the filter-result registers: a register write cannot re-enable
an amplifier the card killed, where ``#nO`` would), answered by ``servo counter, 4 positions
[counts], P101, P100, 4 status words`` (11 lines, 7 without ``read_status``) and ACK. The
heartbeat read back is the stale check of the cycle: a reply that does not echo the value this
request wrote is not this request's (a late reply, a card one reply behind) and trips.
``read(t_ns, out_zs)`` sends that line with the outputs of the last ``write`` (of the enable
before the first) and waits for its reply (bounded by ``exchange_timeout_fraction`` of the
period); ``write(t_ns, forces)`` only converts and holds the forces (``HAL_CLIPPED`` when a
force was clipped to the output range). So the forces computed from a reading go out with the
next exchange, ``measurement_delay_cycles = 1``; a reply accepted up to f periods late is
``max_delay_cycles = ceil(f)``. Every reading is dated by the servo counter of its reply
(``sample_time_s``, :mod:`hal.umac.cycle`). In INACTIVE the line has no outputs
(``P100=<n> M0 #1P... P101 P100 ...``). The per-cycle path (line and reply packed and parsed in
place by compiled kernels, the checks of every reply) is :class:`hal.umac.cycle.CyclePath`;
the start-up queries and checks of ``configure`` are :class:`hal.umac.startup.StartupChecks`.

A card kill is final within a run (docs/umac.md): the host sends no output once its last
confirmed exchange is older than the heartbeat timeout less ``send_margin_servo_cycles`` (it
trips instead, ``HAL_TIMEOUT`` "host stalled"), and the first reply after a kill trips with a
named fault: ``P101`` set (the heartbeat PLC), a servo-counter jump larger than the heartbeat
timeout, or an amplifier off or faulted (each named per motor).

Every cycle the reply count, the heartbeat echo, the servo counter and the status words are
checked. A wrong count,
garbage, an ``ERRnnn``, a missed deadline or a lost link is returned as a ``HAL_*`` status
and latched: the backend moves to ERROR, fires a kill at once (best effort, without waiting),
and sends no other traffic; writes are never resent. ``deactivate()`` resynchronises (drain,
FLUSH, sync probe; reconnecting if needed), sends zero outputs and the kill, and checks that
the amplifiers are off: ``stop_confirmed`` is True only when the kill was acknowledged and
the amplifiers read back off (else False with ``stop_unconfirmed_reason``). ``close()`` does
the same before it closes the link, so every exit path (deactivate, close, ``__exit__``, a
latched error) leaves the outputs at zero. If the host dies, the card's heartbeat PLC kills
the motors after ``hal.umac.heartbeat.timeout_servo_cycles``.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Mapping

import numpy as np
import structlog

from hal.interface import HAL_OK, Hardware, HalError, HalState
from hal.umac import protocol as proto
from hal.umac.cycle import (FAULT_MASK, HEARTBEAT_WRAP, R_WORDS, SERVO_COUNTER_WRAP,
                            STATUS_AMP_ENABLED, STATUS_FAULT_BITS, STATUS_OPEN_LOOP, CyclePath)
from hal.umac.scaling import SC_PCT_LIMIT, SC_PCT_PER_N, build_scale, percent_from_force
from hal.umac.startup import StartupChecks
from hal.umac.transport import Transport
from rtctl.model.layout import ST_FORCE_SATURATED

__all__ = ["UmacHardware", "STATUS_AMP_ENABLED", "STATUS_OPEN_LOOP", "STATUS_FAULT_BITS",
           "HEARTBEAT_WRAP", "SERVO_COUNTER_WRAP", "check_force_range", "force_clip_newtons"]

log = structlog.get_logger("hal.umac.backend")
_FAULT_MASK = FAULT_MASK
_PVAR = re.compile(r"^[PMQ]\d+$")


def force_clip_newtons(scale) -> np.ndarray:
    """The largest slider force [N] (4,) each motor's output reaches before the clip."""
    return np.array([scale[SC_PCT_LIMIT + i] / abs(scale[SC_PCT_PER_N + i]) for i in range(4)])


def check_force_range(force_max, umac: Mapping) -> None:
    """Raise ValueError when ``allocation.force_max`` exceeds the card's output clip.

    Parameters
    ----------
    force_max : sequence (4,)
        ``allocation.force_max`` [N].
    umac : Mapping
        The ``hal.umac`` section: ``drive`` gives the clip in newtons (the force at
        ``O = +-O_lim``, :mod:`hal.umac.scaling`).
    """
    clip = force_clip_newtons(build_scale(umac))
    d = umac["drive"]
    for i, (fmax, c) in enumerate(zip(force_max, clip)):
        if fmax > c:
            raise ValueError(
                f"allocation.force_max[{i}] = {fmax:g} N is above the card's output clip of "
                f"{c:.1f} N on slider {i + 1} (from hal.umac.drive: motor_max_torque_nm[{i}] = "
                f"{d['motor_max_torque_nm'][i]:g}, amplifier_torque_percent_at_max_volts = "
                f"{d['amplifier_torque_percent_at_max_volts']:g}, screw_lead_m[{i}] = "
                f"{d['screw_lead_m'][i]:g}, screw_efficiency[{i}] = "
                f"{d['screw_efficiency'][i]:g}, ixx69[{i}] = {d['ixx69'][i]}): lower "
                "allocation.force_max or correct hal.umac.drive")


class UmacHardware(CyclePath, StartupChecks, Hardware):
    """The UMAC backend (see the module docstring for the cycle and the fault handling).

    Parameters
    ----------
    umac : Mapping
        The resolved ``hal.umac`` section.
    model : ndarray (MODEL_SIZE,)
        The controller's model (``rtctl.model.layout`` MODEL_*), for the FK consistency check.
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
        for i, var in enumerate(umac["output"]["variables"]):
            if not re.match(r"^M\d+$", str(var).upper()):
                raise ValueError(f"hal.umac.output.variables[{i}] = {var!r}: must be an "
                                 "M-variable such as M1101")
        if len({str(v).upper() for v in umac["output"]["variables"]}) != 4:
            raise ValueError(f"hal.umac.output.variables = {list(umac['output']['variables'])}: "
                             "must be 4 distinct M-variables")
        margin = hb["send_margin_servo_cycles"]
        if not margin < hb["timeout_servo_cycles"]:
            raise ValueError(f"hal.umac.heartbeat.send_margin_servo_cycles = {margin}: must be < "
                             f"hal.umac.heartbeat.timeout_servo_cycles = "
                             f"{hb['timeout_servo_cycles']}")
        if not re.match(r"^M\d+$", str(umac["card"]["servo_counter"]).upper()):
            raise ValueError(f"hal.umac.card.servo_counter = {umac['card']['servo_counter']!r}: "
                             "must be an M-variable such as M0")
        self.byteorder = umac["wvalue_byteorder"]
        card = umac["card"]
        self._setup_line = f"I3={card['i3']} I6={card['i6']}" + (
            f" I4={card['i4']}" if card["i4"] is not None else "")
        self.transport = Transport(umac["host"], umac["port"],
                                   connect_timeout_s=umac["connect_timeout_s"], clock=clock,
                                   sync_command=self._setup_line,
                                   receive_spin_us=umac["receive_spin_us"])
        self.parser = proto.ReplyParser(error_ack=umac["error_reply_ends_with_ack"])
        self.scale = build_scale(umac)
        self._deadline_ns = max(1, int(umac["exchange_timeout_fraction"] * period_s * 1e9))
        # a reply accepted up to f periods late is up to ceil(f) cycles of extra delay
        self.max_delay_cycles = max(self.measurement_delay_cycles,
                                    math.ceil(umac["exchange_timeout_fraction"] - 1e-9))
        self._setup_s = float(umac["setup_timeout_s"])
        # resynchronisation waits for the stream to be quiet for longer than a slow reply takes
        # (twice the per-cycle deadline, at least 5 ms, at most half the set-up timeout)
        self._quiet_s = min(0.5 * self._setup_s, max(0.005, 2e-9 * self._deadline_ns))
        self._build_lines()
        # DAC units per percent of Ixx69 of each motor (set from the card's Ixx69)
        self._dac_per_pct = tuple(float(x) / 100.0 for x in umac["drive"]["ixx69"])
        self._build_codec()
        self._stopped = True
        self._killed = True         # a kill went out since the last activation (no O0 after it)
        self._hb = 0
        self._servo = -1
        self._servo_active = False  # self._servo is from an exchange of this activation
        # the time before the send of the last exchange whose reply was confirmed [ns], and
        # how old it may get before the host refuses to send outputs (set from the card's I10)
        self._last_ok_ns = 0
        self._stall_ns = 0
        self.hold_percent = np.zeros(4)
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
        hw = cls(cfg["hal"]["umac"], model, period_s,
                 encoder_residual_max=cfg["supervisor"]["encoder_residual_max"])
        check_force_range(cfg["allocation"]["force_max"], cfg["hal"]["umac"])
        return hw

    # ------------------------------------------------------------------ command lines
    def _build_lines(self) -> None:
        m = self.numbers
        hb = self.u["heartbeat"]["variable"].upper()
        tripped = self.u["heartbeat"]["tripped_variable"].upper()
        # the reads in the order of the reply indices of hal.umac.cycle (R_*): the servo
        # counter, the positions, the PLC's kill latch, the heartbeat just written read back
        # (this reply is this request's: the content-based stale check), the status words
        reads = (self.u["card"]["servo_counter"].upper() + " " + "".join(f"#{n}P" for n in m)
                 + f" {tripped} {hb}")
        self.read_status = bool(self.u["read_status"])
        if self.read_status:
            reads += " " + "".join(f"#{n}?" for n in m)
        self.n_reply = R_WORDS + (4 if self.read_status else 0)
        # the outputs go to M-variables on the filter-result registers (DAC units), never as
        # '#nO': writing a register cannot re-enable an amplifier that the card killed
        outs = [str(v).upper() for v in self.u["output"]["variables"]]
        self._fmt_write = f"{hb}=%d " + " ".join(f"{v}=%.0f" for v in outs) + " " + reads
        self._fmt_read = f"{hb}=%d " + reads
        self._zero_line = " ".join(f"{v}=0" for v in outs)
        self._define_line = " ".join(f"{v}->{d}" for v, d in zip(outs,
                                                                  self.u["output"]["registers"]))
        # the enable: '#nO' with the hold output, the kill latch re-armed in the same line
        self._fmt_enable = (f"{hb}=%d {tripped}=0 " + "".join(f"#{n}O%.4f" for n in m)
                            + " " + self.u["card"]["servo_counter"].upper())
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
        longest = len(self._fmt_write % ((HEARTBEAT_WRAP - 1,) + (-32767.0,) * 4))
        if longest > self.u["max_line_chars"]:
            raise ValueError(f"the cycle line has {longest} characters: more than "
                             f"hal.umac.max_line_chars = {self.u['max_line_chars']}")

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
        self._query(self._define_line, 0, "output M-variable definitions")
        self.problems = self._check_motors()
        self.error, self.error_status = None, HAL_OK
        self.state = HalState.INACTIVE
        words = self._read_statuses("configure")
        self.problems += [f"motor {n}: {name}" for n, w in zip(self.numbers, words)
                          for bit, name in STATUS_FAULT_BITS.items() if w & bit]
        self.problems += self._encoder_problems()
        log.info("umac_configured", **self.card, problems=self.problems)

    def activate(self, hold_forces: np.ndarray | None = None) -> None:
        """Refuse on faults or missing protection, else enable the amplifiers with the output
        that holds the platform.

        Parameters
        ----------
        hold_forces : ndarray (4,), optional
            Slider forces [N] that hold the measured start pose (zero when None). They are
            converted like the cycle's forces (clipped to the output range) and go out with the
            enable itself (``#nO<hold>``), so the first servo cycle after it holds the platform,
            and with every exchange until the first ``write``.

        Raises
        ------
        HalError
            Listing every reason (also for non-finite hold forces).
        """
        hold = np.zeros(4)
        if hold_forces is not None:
            forces = np.asarray(hold_forces, dtype=np.float64)
            if forces.shape != (4,) or not np.all(np.isfinite(forces)):
                raise HalError(f"activate: hold_forces = {hold_forces!r}: must be 4 finite "
                               "forces [N]")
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
        if hold_forces is not None:
            if percent_from_force(self.scale, forces, hold) & ST_FORCE_SATURATED:
                log.warning("umac_hold_clipped", hold_forces_n=forces.tolist(),
                            hold_percent=hold.tolist())
        self._stopped = False
        self._killed = False
        self.stop_confirmed, self.stop_unconfirmed_reason = None, None
        t_send = self.clock()
        lines = self._query(self._fmt_enable % ((self._next_heartbeat(),) + tuple(hold)), 1,
                            "enable")
        words = self._check_amplifiers("enable")
        off = [n for n, w in zip(self.numbers, words)
               if not (w & STATUS_AMP_ENABLED and w & STATUS_OPEN_LOOP)]
        if off:
            self._safe_stop()
            raise HalError(f"motors {off}: amplifier not enabled in open loop after the enable")
        try:
            self._servo = int(float(lines[0]))
        except ValueError:
            self._safe_stop()
            raise HalError(f"enable: unreadable servo counter {lines!r}") from None
        self._servo_active = True
        self._ticks = -1                      # the next reply dates the activation (t = 0)
        self.sample_time_s[0] = 0.0
        self._last_ok_ns = t_send
        self.transport.allow_reconnect = False
        self.n_cycles = 0
        self._pct[:] = hold
        self.hold_percent = hold.copy()
        self.state = HalState.ACTIVE
        log.info("umac_active", unprotected=protection, hold_percent=hold.tolist())

    def deactivate(self) -> None:
        """Zero outputs and kill (resynchronising first if needed). Never raises.

        Sets ``stop_confirmed``: True when the kill was acknowledged and every amplifier read
        back off; False with ``stop_unconfirmed_reason`` otherwise (each such path also logs
        ``umac_stop_unconfirmed``). A second call after a confirmed stop sends nothing.
        """
        try:
            if not self._stopped:
                self._safe_stop()
            elif self.stop_confirmed is None:
                # never connected (configure failed before the link came up): this run
                # enabled nothing, so there is nothing to kill and the stop stands confirmed
                self.stop_confirmed, self.stop_unconfirmed_reason = True, None
        except Exception as exc:  # the last line of defence must not raise
            log.error("umac_deactivate_failed", error=repr(exc))
            self.transport.send_now(self._emergency)
            self._unconfirmed(f"deactivate raised {exc!r}")
        finally:
            self.transport.allow_reconnect = True
            if self.state in (HalState.ACTIVE, HalState.ERROR):
                self.state = HalState.INACTIVE

    def close(self) -> None:
        """Deactivate (zero + kill), then close the link. Never raises; idempotent."""
        if self.state == HalState.FINALIZED:
            return
        self.deactivate()
        self.transport.close()
        self.state = HalState.FINALIZED

    def _unconfirmed(self, reason: str) -> None:
        self.stop_confirmed, self.stop_unconfirmed_reason = False, reason
        log.error("umac_stop_unconfirmed", reason=reason)

    def _safe_stop(self) -> None:
        if not self.transport.connected and self.state == HalState.UNCONFIGURED:
            # never connected: this run enabled nothing, so the stop is confirmed as it stands
            self._stopped = True
            self.stop_confirmed, self.stop_unconfirmed_reason = True, None
            return
        self.transport.allow_reconnect = True
        acked = False
        for _ in range(2):              # a second round if the link failed during the first
            if self.transport.latched or self.parser.busy or self.parser.pending:
                if self.transport.reset(self.parser, timeout_s=self._setup_s, quiet_s=self._quiet_s):
                    self.transport.send_now(self._emergency)
                    self._unconfirmed(f"no link to send the kill: {self.transport.latch_reason}")
                    return
            deadline = self.clock() + int(self._setup_s * 1e9)
            # zero first (the heartbeat with it, so the PLC does not cut in mid-stop): register
            # writes, which cannot re-enable an amplifier the card or a kill has disabled
            hb = self.u["heartbeat"]["variable"]
            line = f"{hb}={self._next_heartbeat()} {self._zero_line}"
            self.transport.exchange(proto.getresponse_request(line), self.parser, deadline)
            replies = self.transport.exchange(self._kill_request, self.parser, deadline)
            self._killed = True
            acked = acked or (not isinstance(replies, int)
                              and replies[-1].kind == proto.ReplyKind.OK)
            if not self.transport.latched:
                break
        if self.transport.latched:          # e.g. a kill form that answers nothing
            self.transport.reset(self.parser, timeout_s=self._setup_s, quiet_s=self._quiet_s)
        try:
            words = self._read_statuses("deactivate")
        except HalError as exc:
            self._unconfirmed(f"amplifiers not read back after the kill: {exc}")
            return
        on = [n for n, w in zip(self.numbers, words) if w & STATUS_AMP_ENABLED]
        if on:
            self.transport.send_now(self._emergency)
            self._unconfirmed(f"amplifiers still enabled after the kill: motors {on}")
            return
        self._stopped = True
        if not acked:
            self._unconfirmed("the kill was not acknowledged (the amplifiers read back off)")
            return
        self.stop_confirmed, self.stop_unconfirmed_reason = True, None
        try:
            tripped = self._query_numbers([self.u["heartbeat"]["tripped_variable"]], "PLC")[0]
        except HalError:
            tripped = float("nan")
        log.info("umac_stopped", heartbeat_plc_tripped=tripped)

    def info(self) -> dict:
        """Card identity, settings, problems found and link statistics."""
        out = super().info()
        out.update(host=self.u["host"], port=self.u["port"], card=dict(self.card),
                   problems=list(self.problems), cycles=self.n_cycles, stale=self.n_stale,
                   saturated=self.n_saturated, general_replies=self.n_general,
                   link=self.transport.stats(), error=self.error)
        return out
