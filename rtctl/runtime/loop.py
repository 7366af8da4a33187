"""The fixed-rate control loop: absolute deadlines, hybrid wait, explicit overrun policy.

One cycle::

    wait for the deadline -> hal.read -> core.step -> supervisor.check -> hal.write
    -> supervisor.check_write -> telemetry row

Timing (``mode="realtime"``)
    Deadlines sit on an absolute grid ``t_first + (g + 1) * period`` in integer nanoseconds of
    the injected ``clock`` (default :func:`time.monotonic_ns`, CLOCK_MONOTONIC). The loop
    sleeps (injected ``sleeper``, default :func:`time.sleep`) until ``deadline - spin_window``
    and then spins on the clock until the deadline, so a late wake-up of the OS timer (timer
    slack, ~50-150 us on a general-purpose kernel) costs nothing.

Overrun policy
    If the loop wakes a full period or more after its deadline (the previous cycle ran long or
    the process was descheduled), it **skips ahead** to the latest grid point already passed,
    counts the grid points it skipped as missed cycles and the event as one overrun, and runs
    the cycle there with ``dt`` covering the gap. ``overrun_max`` overruns within
    ``overrun_window`` grid cycles trip the supervisor (source ``overrun``): a safe stop.

Fast mode (``mode="fast"``)
    No waiting: cycles run back to back and the time given to the HAL and the core is the
    virtual grid ``g * period``, so the simulated plant runs in lockstep, faster than real time.
    Stage timings are still measured with the clock.

Sample time
    The HAL gets the grid time (``t_ns``); the core, the supervisor and the record get the
    time of the reading, ``hal.sample_time_s[0]`` after ``read`` (:mod:`hal.interface`: the
    card's servo counter on the UMAC, the plant's grid in the simulation), and ``dt`` is the
    time between two readings. A reading that brings no new time (stale, failed: ``dt <= 0``)
    is dated one grid step (``dt`` of the grid) after the previous one, so the core always
    gets ``dt > 0``; the next new reading's ``dt`` then spans the rest. A HAL without
    ``sample_time_s`` is dated by the grid, ``g * period``.

Record blocks: when the telemetry completed a block (``Telemetry.flush_due``), the loop hands
it to writeback (:meth:`rtctl.runtime.telemetry.Telemetry.flush_blocks`, which does not wait for the
disk) before waiting for the next deadline, and in real-time mode only when sleep time is left
before it: never between a reading and its write.

Per cycle nothing is logged, nothing compiled, and nothing allocated beyond the Python
integers and floats the interpreter must create. Stage timings go into the telemetry row:
the lateness at wake-up (``wake_late_ns``: the first clock reading after the sleep minus the
time the sleep aimed at, ``deadline - spin_window``; before the spin, so it shows what the OS
timer and the previous cycle's work left), the lateness at the cycle's start (``lateness_ns``:
after the spin, against the grid point the cycle runs on), the cycle's start (``start_ns``,
from the loop's first clock reading), read, compute, and write + checks. A stop request
(:meth:`Loop.request_stop`, or one of the :data:`STOP_SIGNALS` SIGINT, SIGTERM, SIGHUP, SIGQUIT
and SIGTSTP, whose handlers only set a flag) ends the loop through the supervisor's safe stop at
the next cycle boundary. SIGTSTP (Ctrl-Z) is a named safe stop like the others, never a pause:
a paused controller would leave the card holding its last force.

Before the loop exists, :class:`SignalStop` holds the same handlers for the whole run: the
runner installs it first, checks it between start-up stages (:meth:`SignalStop.check` raises
:class:`StopRequested`) and binds it to the loop once there is one.
"""

from __future__ import annotations

import signal
import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

from rtctl.model import layout as L
from rtctl.runtime.supervisor import RAMPING, RUNNING, STOPPED

__all__ = ["Loop", "LoopStats", "SignalStop", "StopRequested", "STOP_SIGNALS"]

#: the signals that stop a run through the safe stop (exit code 128 + signal number)
STOP_SIGNALS = tuple(getattr(signal, name) for name in
                     ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT", "SIGTSTP")
                     if hasattr(signal, name))


class StopRequested(Exception):
    """A stop signal arrived during start-up: raised at the next stage boundary."""

    def __init__(self, signum: int, stage: str) -> None:
        self.signum = int(signum)
        self.stage = stage
        super().__init__(f"signal {signal.Signals(signum).name} during start-up "
                         f"(before {stage})")


class SignalStop:
    """The run's stop-signal handlers, installed before anything slow.

    The handler only records the first signal number and, once :meth:`bind` gave it a loop,
    forwards it to :meth:`Loop._on_signal` (a flag read at the next cycle boundary).
    """

    def __init__(self) -> None:
        self.signum = 0
        self._loop: "Loop | None" = None

    def _handler(self, signum, frame) -> None:  # noqa: ARG002 - signal handler signature
        if not self.signum:
            self.signum = signum
        loop = self._loop
        if loop is not None:
            loop._on_signal(signum, frame)

    def install(self) -> Callable[[], None]:
        """Route every :data:`STOP_SIGNALS` here; returns a function restoring the old handlers
        (main thread only)."""
        old = {s: signal.signal(s, self._handler) for s in STOP_SIGNALS}

        def restore() -> None:
            for s, h in old.items():
                signal.signal(s, h)
        return restore

    def bind(self, loop: "Loop") -> None:
        """From now on signals go to ``loop``; one that came already is handed over."""
        self._loop = loop
        if self.signum:
            loop._on_signal(self.signum, None)

    def check(self, stage: str) -> None:
        """Raise :class:`StopRequested` if a stop signal came (call between start-up stages)."""
        if self.signum:
            raise StopRequested(self.signum, stage)


@dataclass
class LoopStats:
    """What the loop did (for the summary and the record's metadata)."""

    cycles: int = 0            # cycles executed (telemetry rows)
    last_grid: int = -1        # grid index of the last cycle
    overruns: int = 0          # overrun events
    missed: int = 0            # grid cycles skipped
    stop_reason: str = ""
    wall_s: float = 0.0        # wall (clock) time of the loop
    mode: str = "fast"
    rate_hz: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


class Loop:
    """The fixed-rate loop.

    Parameters
    ----------
    core : object
        ``step(zs, t, dt) -> int`` and ``out`` (OUT_SIZE,) (:class:`rtctl.control.core.Core`);
        when it has ``zs_in`` (4,), the array its step reads the sliders from, the HAL reads
        into that array (no copy per step).
    hal : hal.interface.Hardware
        Configured and activated backend.
    supervisor : rtctl.runtime.supervisor.Supervisor
    telemetry : rtctl.runtime.telemetry.Telemetry
        (or an object with its ``cycle_writer``, ``warm_up``, ``flush_blocks``, ``flush_due``
        and ``capacity``)
    rate_hz : float
        Cycle rate [Hz] (> 0); the period is rounded to whole nanoseconds.
    mode : str
        ``realtime`` (wait for each deadline) or ``fast`` (no waiting, virtual time).
    clock : callable () -> int, optional
        Monotonic time in ns (default :func:`time.monotonic_ns`).
    sleeper : callable (float) -> None, optional
        Sleeps for the given seconds (default :func:`time.sleep`).
    spin_window_ns : int
        Spin (instead of sleeping) for this long before each deadline [ns] (>= 0).
    overrun_max, overrun_window : int
        ``overrun_max`` overruns within ``overrun_window`` grid cycles trip a safe stop.
    status_fn : callable (cycles, grid, overruns, missed) -> None, optional
        Called between cycles at most every ``status_interval_s`` (realtime mode only).
    """

    def __init__(self, core, hal, supervisor, telemetry, *, rate_hz: float, mode: str = "fast",
                 clock: Callable[[], int] | None = None,
                 sleeper: Callable[[float], None] | None = None, spin_window_ns: int = 300_000,
                 overrun_max: int = 20, overrun_window: int = 2000,
                 status_fn: Callable[[int, int, int, int], None] | None = None,
                 status_interval_s: float = 0.5) -> None:
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz = {rate_hz!r}: must be > 0 (unit Hz)")
        if mode not in ("fast", "realtime"):
            raise ValueError(f"mode = {mode!r}: must be one of fast, realtime")
        if int(spin_window_ns) < 0:
            raise ValueError(f"spin_window_ns = {spin_window_ns!r}: must be >= 0 (unit ns)")
        if int(overrun_max) < 1:
            raise ValueError(f"overrun_max = {overrun_max!r}: must be >= 1")
        if int(overrun_window) < 1:
            raise ValueError(f"overrun_window = {overrun_window!r}: must be >= 1 (cycles)")
        if not (np.isfinite(status_interval_s) and status_interval_s > 0):
            raise ValueError(f"status_interval_s = {status_interval_s!r}: must be > 0 (unit s)")
        self.core = core
        self.hal = hal
        self.sup = supervisor
        self.tel = telemetry
        self.rate_hz = float(rate_hz)
        self.period_ns = max(1, int(round(1e9 / rate_hz)))
        self.period_s = self.period_ns * 1e-9
        self.mode = mode
        self.clock = clock if clock is not None else time.monotonic_ns
        self.sleeper = sleeper if sleeper is not None else time.sleep
        self.spin_ns = int(spin_window_ns)
        self.overrun_max = int(overrun_max)
        self.overrun_window = int(overrun_window)
        self.status_fn = status_fn
        self.status_interval_ns = int(status_interval_s * 1e9)
        self.stats = LoopStats(mode=mode, rate_hz=self.rate_hz)
        self.last_t_ns = 0               # HAL time of the last cycle (for the final zero write)
        self._stop_flag = False
        self._stop_signal = 0
        self._stop_reason = ""
        # preallocated per-cycle buffers
        # the core's own input row when it offers one (Core.zs_in): the HAL reads into it
        zs_in = getattr(core, "zs_in", None)
        self._zs = zs_in if zs_in is not None else np.zeros(4)
        self._fw = np.zeros(4)
        self._fview = core.out[L.OUT_F:L.OUT_F + 4]
        self._ring = [-(1 << 62)] * self.overrun_max

    # ------------------------------------------------------------------ stop requests
    def request_stop(self, reason: str = "stop") -> None:
        """Ask the loop to stop at the next cycle boundary (safe stop follows)."""
        self._stop_reason = reason
        self._stop_flag = True

    def _on_signal(self, signum, frame) -> None:  # noqa: ARG002 - signal handler signature
        if not self._stop_signal:
            self._stop_signal = signum
        self._stop_flag = True

    def install_signal_handlers(self) -> Callable[[], None]:
        """Route every :data:`STOP_SIGNALS` (SIGINT, SIGTERM, SIGHUP, SIGQUIT, SIGTSTP) to a
        stop request; returns a function restoring the old ones.

        The handler only sets a flag. Must be called from the main thread.
        """
        old = {s: signal.signal(s, self._on_signal) for s in STOP_SIGNALS}

        def restore() -> None:
            for s, h in old.items():
                signal.signal(s, h)
        return restore

    @property
    def stop_signal(self) -> int:
        """The signal number that requested the stop (0: none)."""
        return int(self._stop_signal)

    def _stop_text(self) -> str:
        if self._stop_signal:
            return f"signal {signal.Signals(self._stop_signal).name}"
        return self._stop_reason or "stop"

    def prime(self, zs0: np.ndarray, hold_forces: np.ndarray | None = None) -> None:
        """Start the slider buffer from the start-pose reading (4,) [m], and the held output
        from the forces the enable carried (4,) [N] (zero when None).

        A first read that delivers nothing new (HAL_STALE) then leaves the last good reading,
        not zeros, in front of the core; a stop before the first computed force ramps from
        the hold forces, as the backend applies them.
        """
        self._zs[:] = zs0
        self._fw[:] = 0.0 if hold_forces is None else hold_forces

    # ------------------------------------------------------------------ warm-up
    def warm_up(self) -> None:
        """Compile and touch every per-cycle path that is not the core's or the HAL's own."""
        self.tel.warm_up()

    # ------------------------------------------------------------------ the loop
    def _sample_clock(self):
        """The HAL's sample-time array (1,), or None: date the readings by the grid."""
        return getattr(self.hal, "sample_time_s", None)

    def run(self, n_cycles: int) -> LoopStats:
        """Run up to ``n_cycles`` cycles (fewer after a trip or a stop request).

        Returns
        -------
        LoopStats
        """
        if int(n_cycles) < 1:
            raise ValueError(f"n_cycles = {n_cycles!r}: must be >= 1")
        n_cycles = int(n_cycles)
        core_step, out, fview = self.core.step, self.core.out, self._fview
        read, write = self.hal.read, self.hal.write
        sup = self.sup
        check, check_write, stop_output = sup.check, sup.check_write, sup.stop_output
        tel = self.tel
        flush_blocks = tel.flush_blocks
        capacity = tel.capacity
        clock, sleeper = self.clock, self.sleeper
        period, period_s, spin = self.period_ns, self.period_s, self.spin_ns
        realtime = self.mode == "realtime"
        zs, fw = self._zs, self._fw
        put = tel.cycle_writer(zs, fw, out)   # one compiled call per row, these arrays
        ring, nring, ring_pos, window = self._ring, self.overrun_max, 0, self.overrun_window
        status_fn = self.status_fn if realtime else None
        status_next = 0
        overruns = missed = n = 0
        g, prev_g = 0, -1
        state = RUNNING
        t_first = clock()
        deadline = t_first + period
        t_ns = 0
        t_s = 0.0
        sample = self._sample_clock()
        t_prev = -period_s            # the first reading is one grid step after "before"
        dt = period_s
        try:
            while True:
                # a completed record block goes to writeback in the slack before the deadline
                # (realtime: only with sleep time ahead, else at a later cycle)
                if tel.flush_due and (not realtime or deadline - clock() > spin):
                    flush_blocks()
                # ---------------------------------------------------------- wait
                if realtime:
                    now = clock()
                    rem = deadline - spin - now
                    if rem > 0:
                        sleeper(rem * 1e-9)
                        now = clock()
                    wake = now - deadline + spin      # at wake-up, before the spin
                    while now < deadline:
                        now = clock()
                    late = now - deadline             # at the cycle's start
                    if late >= period:
                        skip = late // period
                        g += skip
                        deadline += skip * period
                        late -= skip * period
                        missed += skip
                        overruns += 1
                        ring[ring_pos] = g
                        ring_pos = (ring_pos + 1) % nring
                        oldest = ring[ring_pos]       # the (overrun_max - 1)-th previous one
                        if g - oldest < window:
                            sup.trip("overrun", 0, g, g * period_s,
                                     detail=f"{nring} overruns within {g - oldest + 1} cycles "
                                            f"(limit: {nring} within {window})")
                    t_ns = deadline
                else:
                    now = clock()
                    late = wake = 0
                    t_ns = g * period
                t_s = g * period_s if sample is None else t_prev + (g - prev_g) * period_s
                if self._stop_flag and state == RUNNING:
                    sup.request_stop(self._stop_text(), t_s)
                    state = sup.state
                    if state == STOPPED:
                        break                     # nothing to ramp: the safe stop writes zero
                # ---------------------------------------------------------- the cycle
                hs = read(t_ns, zs)
                t1 = clock()
                if sample is None:
                    dt = (g - prev_g) * period_s
                else:                             # dated by the HAL's clock
                    ts = sample.item(0)
                    dt = ts - t_prev
                    if dt > 0.0:
                        t_s = ts
                    else:                         # no new time: one grid step on (t_s)
                        dt = (g - prev_g) * period_s
                cs = core_step(zs, t_s, dt)
                t2 = clock()
                state = check(g, t_s, cs, hs)
                if state == RUNNING:
                    fw[...] = fview
                else:
                    # fw still holds the last forces written: the first call of a ramp (for
                    # any stop reason) starts from them
                    state = stop_output(t_s, fw)
                wrote = state
                hw = write(t_ns, fw)
                state = check_write(g, t_s, hw)
                t3 = clock()
                # ---------------------------------------------------------- record
                put(g, t_s, dt, cs, hs, hw, wrote, missed, overruns, late, t1 - now, t2 - t1,
                    t3 - t2, wake, now - t_first)
                n += 1
                prev_g = g
                t_prev = t_s
                g += 1
                deadline += period
                if wrote == STOPPED:
                    break                         # zero has been written in this cycle
                if state == RUNNING and (n >= n_cycles or n >= capacity):
                    sup.request_stop("end" if n >= n_cycles else "record full", t_s)
                    state = sup.state
                    if state == STOPPED:
                        break
                if status_fn is not None and t3 >= status_next:
                    status_fn(n, prev_g, overruns, missed)
                    status_next = clock() + self.status_interval_ns
                if n >= capacity:
                    break                         # no room left (mid-ramp): the safe stop zeroes
        finally:
            st = self.stats         # also after an exception, for the record
            st.cycles, st.last_grid, st.overruns, st.missed = n, prev_g, overruns, missed
            st.stop_reason = sup.stop_reason or self._stop_text()
            st.wall_s = (clock() - t_first) * 1e-9
            self.last_t_ns = t_ns
        return st
