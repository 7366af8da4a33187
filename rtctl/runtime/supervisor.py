"""The supervisor: every trip condition, one latched fault, one safe stop.

Trip sources
------------
``core``       ``core_status & trip_mask`` (ST_* bits from the compiled core: force limit,
               task-space position / velocity limits, workspace margin and conditioning,
               following error, encoder-consistency residual, NaN / inf, FK failure, bad input;
               the mask is ``CoreArrays.trip_mask`` = ST_TRIP_DEFAULT minus
               ``supervisor.ignore``).
``hal``        ``hal_status & HAL_FAULT_MASK`` on a read or a write (link, timeout, protocol,
               device error, amplifier fault, bad value).
``hal_stale``  ``HAL_STALE`` on more than ``supervisor.hal_stale_max_cycles`` consecutive reads.
``overrun``    a deadline-miss storm reported by the loop (N overruns within W cycles).
``exception``  an exception escaped the loop (reported by the runner).

The first trip is **latched** as a :class:`Fault` (source, bits, their names, cycle number,
controller time, message); later ones are counted but do not replace it.

Safe stop
---------
A trip detected in cycle k zeroes the output written in cycle k itself when the core or a read
reported it (the check runs between ``core.step`` and ``write``), and in cycle k + 1 when it
came from a write. With ``supervisor.stop.mode: ramp`` the last forces written are instead
ramped linearly to zero over ``stop.ramp_time_s`` (the loop keeps cycling meanwhile) for core
limit trips and for operator / end-of-run stops; HAL faults, NaN / inf, encoder faults,
overrun storms and exceptions always zero at once. After the output is zero the runner calls
:meth:`Supervisor.safe_stop`: one final zero command, then ``deactivate()`` (which kills the
amplifiers). The same path runs at the normal end, on an exception, on Ctrl-C and SIGTERM.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from hal.interface import HAL_CLIPPED, HAL_FAULT_MASK, HAL_STALE, HalState, hal_status_names
from rtctl.model import layout as L

__all__ = ["Fault", "Supervisor", "RUNNING", "RAMPING", "STOPPED"]

RUNNING = 0    # forces from the core are written
RAMPING = 1    # forces ramp from their last value to zero
STOPPED = 2    # zero is written; the loop ends after this cycle

#: core bits for which a ramp is not safe (the measurement itself is suspect)
_NO_RAMP_CORE = L.ST_NONFINITE | L.ST_ENCODER_FAULT | L.ST_BAD_INPUT | L.ST_SINGULAR


@dataclass(frozen=True)
class Fault:
    """A latched fault: why the run stopped.

    Attributes
    ----------
    source : str
        ``core``, ``hal``, ``hal_stale``, ``overrun`` or ``exception``.
    status : int
        The bits that tripped (ST_* for ``core``, HAL_* for ``hal`` / ``hal_stale``, 0 else).
    names : tuple of str
        Names of those bits (or of the condition).
    cycle : int
        Grid index of the cycle in which the trip was detected (-1 = outside the loop).
    t_s : float
        Controller time of that cycle [s] (nan outside the loop).
    message : str
        One line for people.
    """

    source: str
    status: int
    names: tuple[str, ...]
    cycle: int
    t_s: float
    message: str

    def to_dict(self) -> dict:
        d = asdict(self)
        d["names"] = list(self.names)
        return d

    def __str__(self) -> str:
        return self.message


class Supervisor:
    """Per-cycle trip checks and the safe stop.

    Parameters
    ----------
    trip_mask : int
        Core ST_* bits that trip (``CoreArrays.trip_mask``).
    dt : float
        Control period [s] (> 0).
    hal_stale_max_cycles : int
        Consecutive HAL_STALE reads tolerated (>= 0).
    stop_mode : str
        ``zero`` or ``ramp``.
    ramp_time_s : float
        Ramp duration for ``ramp`` [s] (>= 0; 0 behaves as ``zero``).
    """

    def __init__(self, trip_mask: int, dt: float, *, hal_stale_max_cycles: int = 3,
                 stop_mode: str = "zero", ramp_time_s: float = 0.02) -> None:
        if not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r}: must be > 0 (unit s)")
        if stop_mode not in ("zero", "ramp"):
            raise ValueError(f"stop_mode = {stop_mode!r}: must be one of zero, ramp")
        if not (np.isfinite(ramp_time_s) and ramp_time_s >= 0):
            raise ValueError(f"ramp_time_s = {ramp_time_s!r}: must be >= 0 (unit s)")
        if int(hal_stale_max_cycles) < 0:
            raise ValueError(f"hal_stale_max_cycles = {hal_stale_max_cycles!r}: must be >= 0")
        self.trip_mask = int(trip_mask)
        self.dt = float(dt)
        self.hal_stale_max = int(hal_stale_max_cycles)
        self.stop_mode = stop_mode
        self.ramp_time_s = float(ramp_time_s)
        self.fault: Fault | None = None
        self.stop_reason: str | None = None
        self.state = RUNNING
        self.trips_after_latch = 0
        self.clipped_cycles = 0     # writes the backend reported as clipped (HAL_CLIPPED)
        self.stopped_cleanly = False
        # how the safe stop went (set by safe_stop): True = the backend confirmed the kill
        # (acknowledged, amplifiers read back off); False = unconfirmed, reason below
        self.stop_confirmed: bool | None = None
        self.stop_unconfirmed_reason: str | None = None
        self._stale = 0
        self._hal_mask = HAL_FAULT_MASK | HAL_STALE
        self._ramp_t0 = 0.0
        self._ramp_f0 = np.zeros(4)
        self._ramp_held = False     # _ramp_f0 set for this stop (hold_forces or stop_output)
        self._ramp_started = False  # _ramp_t0 set by the first stop_output of the ramp
        self._zero = np.zeros(4)

    @classmethod
    def from_config(cls, cfg, trip_mask: int, dt: float) -> "Supervisor":
        """Build from a configuration's ``supervisor`` section."""
        s = cfg["supervisor"]
        return cls(trip_mask, dt, hal_stale_max_cycles=int(s["hal_stale_max_cycles"]),
                   stop_mode=str(s["stop"]["mode"]), ramp_time_s=float(s["stop"]["ramp_time_s"]))

    # ------------------------------------------------------------------ in the cycle
    @property
    def tripped(self) -> bool:
        return self.fault is not None

    def check(self, cycle: int, t_s: float, core_status: int, hal_status: int) -> int:
        """Check one cycle's statuses (before the write); returns the stop state.

        Cheap when nothing is wrong: two mask tests and a counter.
        """
        if core_status & self.trip_mask or hal_status & self._hal_mask:
            self._check_slow(cycle, t_s, core_status, hal_status)
        elif self._stale:
            self._stale = 0
        return self.state

    def _check_slow(self, cycle, t_s, core_status, hal_status) -> None:
        hal_bits = hal_status & HAL_FAULT_MASK
        if hal_bits:
            self.trip("hal", hal_bits, cycle, t_s)
        if hal_status & HAL_STALE:
            self._stale += 1
            if self._stale > self.hal_stale_max:
                self.trip("hal_stale", HAL_STALE, cycle, t_s,
                          detail=f"{self._stale} consecutive stale reads (max "
                                 f"{self.hal_stale_max})")
        else:
            self._stale = 0
        core_bits = core_status & self.trip_mask
        if core_bits:
            self.trip("core", core_bits, cycle, t_s)

    def check_write(self, cycle: int, t_s: float, hal_status: int) -> int:
        """Check a write's status (after the write: zero output from the next cycle).

        A clipped write (``HAL_CLIPPED``) does not trip; it is counted in ``clipped_cycles``.
        """
        if hal_status & HAL_CLIPPED:
            self.clipped_cycles += 1
        bits = hal_status & HAL_FAULT_MASK
        if bits:
            self.trip("hal", bits, cycle, t_s, detail="on write")
        return self.state

    def trip(self, source: str, status: int, cycle: int, t_s: float, *, detail: str = "",
             names: tuple[str, ...] | None = None) -> None:
        """Latch a fault (the first one wins) and start the safe stop."""
        if self.fault is not None:
            self.trips_after_latch += 1
            if source in ("hal", "hal_stale", "overrun", "exception") and self.state == RAMPING:
                self.state = STOPPED      # a worse fault during a ramp: zero at once
            return
        if names is None:
            if source == "core":
                names = tuple(L.status_names(status))
            elif source in ("hal", "hal_stale"):
                names = tuple(hal_status_names(status))
            else:
                names = (source,)
        where = f"cycle {cycle}, t = {t_s:.6f} s" if cycle >= 0 else "outside the loop"
        msg = f"{source} trip: {', '.join(names) or 'status ' + hex(status)} ({where})"
        if detail:
            msg += f": {detail}"
        self.fault = Fault(source, int(status), names, int(cycle), float(t_s), msg)
        ramp_ok = source == "core" and not (status & _NO_RAMP_CORE)
        self._begin_stop(t_s, ramp_ok)

    def request_stop(self, reason: str, t_s: float) -> None:
        """Start a stop without a fault (end of run, Ctrl-C, SIGTERM)."""
        if self.stop_reason is None:
            self.stop_reason = reason
        if self.state == RUNNING:
            self._begin_stop(t_s, True)

    def _begin_stop(self, t_s: float, ramp_ok: bool) -> None:
        if self.stop_reason is None:
            self.stop_reason = "fault" if self.fault is not None else "stop"
        if self.state != RUNNING:
            return
        if ramp_ok and self.stop_mode == "ramp" and self.ramp_time_s > 0:
            self._ramp_t0 = t_s
            self._ramp_held = False
            self._ramp_started = False
            self.state = RAMPING
        else:
            self.state = STOPPED

    def hold_forces(self, last_written: np.ndarray) -> None:
        """Remember the forces the ramp starts from (non-finite values ramp from zero).

        Optional: without it, the first :meth:`stop_output` of a ramp takes the forces from
        its ``out`` argument (the loop passes the forces it wrote last).
        """
        for i in range(4):
            v = float(last_written[i])
            self._ramp_f0[i] = v if np.isfinite(v) else 0.0
        self._ramp_held = True

    def stop_output(self, t_s: float, out: np.ndarray) -> int:
        """Fill ``out`` (4,) with the output while stopping; returns the stop state.

        RAMPING: ``F0 * (1 - (t - t0) / ramp_time)`` until that reaches zero (then STOPPED),
        where ``t0`` is the time of the ramp's first call (whose output is ``F0`` itself) and
        ``F0`` the forces given to :meth:`hold_forces` or, when none were, the values ``out``
        holds at that first call (the last forces written: whatever the stop reason, the ramp
        starts from them); STOPPED: zero.
        """
        if self.state == RAMPING:
            if not self._ramp_started:
                if not self._ramp_held:
                    self.hold_forces(out)
                self._ramp_t0 = t_s
                self._ramp_started = True
            frac = 1.0 - (t_s - self._ramp_t0) / self.ramp_time_s
            if frac <= 1e-9:                  # (rounding of t: the ramp's last step is zero)
                self.state = STOPPED
            else:
                for i in range(4):
                    out[i] = self._ramp_f0[i] * frac
                return self.state
        for i in range(4):
            out[i] = 0.0
        return self.state

    # ------------------------------------------------------------------ after the loop
    def trip_exception(self, exc: BaseException, cycle: int = -1,
                       t_s: float = float("nan")) -> None:
        """Latch an exception that escaped the loop."""
        self.trip("exception", 0, cycle, t_s, detail=f"{type(exc).__name__}: {exc}",
                  names=(type(exc).__name__,))

    def safe_stop(self, hal, t_ns: int) -> list[str]:
        """Final zero command, then ``deactivate()``. Never raises; idempotent.

        Reads the backend's ``stop_confirmed`` / ``stop_unconfirmed_reason`` afterwards: the
        stop is confirmed only when the backend says so (a backend that says nothing, or a
        ``deactivate`` that raised, is an unconfirmed stop). Sets :attr:`stop_confirmed`,
        :attr:`stop_unconfirmed_reason` and :attr:`stopped_cleanly` (no problem and confirmed).

        Returns the list of problems met (empty when the stop was clean; an unconfirmed stop is
        one, ``stop unconfirmed: <reason>``).
        """
        problems: list[str] = []
        self.state = STOPPED
        if self.stop_reason is None:
            self.stop_reason = "fault" if self.fault is not None else "end"
        try:
            if getattr(hal, "state", None) == HalState.ACTIVE:
                st = hal.write(t_ns, self._zero)
                if st & HAL_FAULT_MASK:
                    problems.append(f"final zero write returned {', '.join(hal_status_names(st))}")
        except Exception as exc:  # noqa: BLE001 - the stop must go on to deactivate
            problems.append(f"final zero write raised {type(exc).__name__}: {exc}")
        raised = None
        try:
            hal.deactivate()
        except Exception as exc:  # noqa: BLE001
            raised = f"deactivate raised {type(exc).__name__}: {exc}"
            problems.append(raised)
        confirmed = getattr(hal, "stop_confirmed", None)
        if raised is not None:
            self.stop_confirmed, self.stop_unconfirmed_reason = False, raised
        elif confirmed is True:
            self.stop_confirmed, self.stop_unconfirmed_reason = True, None
        else:
            reason = (getattr(hal, "stop_unconfirmed_reason", None) if confirmed is False
                      else None) or ("the backend did not report whether the kill was confirmed"
                                     if confirmed is None else "no reason given by the backend")
            self.stop_confirmed, self.stop_unconfirmed_reason = False, str(reason)
            problems.append(f"stop unconfirmed: {reason}")
        self.stopped_cleanly = not problems and bool(self.stop_confirmed)
        return problems

    def summary(self) -> dict:
        """Metadata for the record: fault (or None), stop reason, extra trips."""
        return {"fault": None if self.fault is None else self.fault.to_dict(),
                "stop_reason": self.stop_reason, "trips_after_latch": self.trips_after_latch,
                "clipped_cycles": self.clipped_cycles,
                "stop_mode": self.stop_mode, "ramp_time_s": self.ramp_time_s,
                "stopped_cleanly": self.stopped_cleanly, "stop_confirmed": self.stop_confirmed,
                "stop_unconfirmed_reason": self.stop_unconfirmed_reason,
                "trip_mask": self.trip_mask, "trip_names": L.status_names(self.trip_mask)}
