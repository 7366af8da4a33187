"""Latency test of this machine with the loop's own wait: what ``rtctl latency`` runs.

Like LinuxCNC's ``latency-test`` or ``cyclictest``, it runs a cycle that does no work at a
fixed rate and measures how late it runs. Here the cycle is :class:`rtctl.runtime.loop.Loop` itself
in ``realtime`` mode (absolute deadlines, sleep to ``deadline - spin window``, spin to the
deadline, skip-ahead on overruns), with a core and a HAL that do nothing, so the wait measured
is the one ``rtctl run --realtime`` uses, and with ``rt=True`` the best-effort real-time set-up
of :mod:`rtctl.runtime.realtime` (``loop.realtime.*``) that the run applies.

Two latencies per cycle
    **wake-up**: when the sleep returns, before any spin: the wake-up time minus the time the
    loop asked to wake at (``deadline - spin window``), the OS timer's latency as cyclictest
    reports it. A wake-up later than the spin window is a cycle that starts late.
    **cycle start**: when the cycle starts, after the spin: start time minus the deadline
    (the loop's ``lateness_ns``).
    A cycle that starts a full period or more late is an overrun; the grid points it skipped are
    **missed deadlines** (the loop's policy; the overrun trip is disabled during the test).

Cycle work
    The rate a machine can hold also depends on the work of one cycle. By default it is measured
    on the product's cycle over the simulated plant (HAL read, control step, HAL write,
    supervisor, telemetry row) paced at ``loop.rate_hz`` for ``work_seconds``, under the same
    real-time set-up (:func:`measure_work`); ``rtctl latency --work-us`` gives it instead, or
    ``--work-from`` takes it from a run record, e.g. of a ``--hal umac`` run
    (:func:`work_from_record`).

The rate that holds with margin (:func:`holdable_rate`)
    The highest of :data:`STANDARD_RATES_HZ` whose period is at least
    ``MARGIN`` x (p99.9 cycle-start lateness + p99.9 cycle work): at least half of each period
    left free at the 99.9th percentile. Lateness hardly depends on the rate of a sleeping loop
    (above ``1 / spin window`` the loop spins all the time and lateness falls), so the figure is
    extrapolated from the tested rate: run the test again at the rate it names.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import IO, Callable

import numpy as np

from rtctl.model import layout as L
from rtctl.runtime import telemetry as T

__all__ = ["STANDARD_RATES_HZ", "MARGIN", "LatencyResult", "run_latency", "holdable_rate",
           "measure_work", "work_from_record", "format_table", "Percentiles"]

#: candidate loop rates [Hz], checked from the highest down
STANDARD_RATES_HZ = (20000.0, 10000.0, 5000.0, 4000.0, 2000.0, 1000.0, 500.0, 250.0, 200.0,
                     100.0)
#: the period must be at least MARGIN x (p99.9 cycle-start lateness + p99.9 cycle work)
MARGIN = 2.0
#: bucket edges of the live histogram line [ns]
LIVE_EDGES_NS = (1_000, 10_000, 100_000, 1_000_000)
MAX_CYCLES = 20_000_000


@dataclass(frozen=True)
class Percentiles:
    """p50 / p99 / p99.9 / max of a sample [ns]; ``n`` samples (all NaN when empty)."""

    n: int
    p50: float
    p99: float
    p999: float
    max: float

    @classmethod
    def of(cls, x: np.ndarray) -> "Percentiles":
        x = np.asarray(x, dtype=np.float64)
        if x.size == 0:
            return cls(0, math.nan, math.nan, math.nan, math.nan)
        p = np.percentile(x, (50, 99, 99.9))
        return cls(int(x.size), float(p[0]), float(p[1]), float(p[2]), float(np.max(x)))

    def to_dict(self, scale: float = 1e-3) -> dict:
        """In microseconds by default."""
        return {"n": self.n, "p50_us": self.p50 * scale, "p99_us": self.p99 * scale,
                "p999_us": self.p999 * scale, "max_us": self.max * scale}


@dataclass
class LatencyResult:
    """What one latency test measured (see the module docstring for the definitions)."""

    rate_hz: float
    seconds: float
    cycles: int
    spin_window_us: float
    rt: bool
    wake: Percentiles                # timer overshoot at wake-up [ns]
    start: Percentiles               # cycle-start lateness [ns]
    missed: int                      # grid deadlines skipped
    overruns: int                    # overrun events
    wake_past_deadline: int          # wake-ups later than the spin window
    spun_only: int                   # cycles that did not sleep at all
    work: Percentiles | None         # cycle work [ns]
    work_source: str
    holdable_hz: float | None
    realtime_steps: list = field(default_factory=list)

    def to_dict(self) -> dict:
        need = required_period_ns(self.start, self.work)
        return {
            "rate_hz": self.rate_hz, "period_us": 1e6 / self.rate_hz, "seconds": self.seconds,
            "cycles": self.cycles, "spin_window_us": self.spin_window_us, "rt": self.rt,
            "wake_up_latency": self.wake.to_dict(), "cycle_start_lateness": self.start.to_dict(),
            "missed_deadlines": self.missed, "overruns": self.overruns,
            "wake_ups_past_deadline": self.wake_past_deadline, "cycles_without_sleep":
            self.spun_only, "cycle_work": None if self.work is None else self.work.to_dict(),
            "work_source": self.work_source, "margin": MARGIN,
            "required_period_us": need * 1e-3, "holdable_rate_hz": self.holdable_hz,
            "standard_rates_hz": list(STANDARD_RATES_HZ), "realtime": self.realtime_steps,
        }


# ----------------------------------------------------------------------------- the rule
def required_period_ns(start: Percentiles, work: Percentiles | None,
                       margin: float = MARGIN) -> float:
    """``margin`` x (p99.9 cycle-start lateness + p99.9 cycle work) [ns] (work 0 if unknown)."""
    w = 0.0 if work is None or work.n == 0 else work.p999
    return margin * (max(start.p999, 0.0) + w)


def holdable_rate(start: Percentiles, work: Percentiles | None, *, margin: float = MARGIN,
                  rates=STANDARD_RATES_HZ) -> float | None:
    """The highest rate of ``rates`` whose period >= :func:`required_period_ns`; None if none."""
    need = required_period_ns(start, work, margin)
    if not math.isfinite(need):
        return None
    for r in sorted(rates, reverse=True):
        if 1e9 / r >= need:
            return float(r)
    return None


# ----------------------------------------------------------------------------- loop stand-ins
class _IdleCore:
    """A core that computes nothing (the forces stay zero)."""

    def __init__(self) -> None:
        self.out = np.zeros(L.OUT_SIZE)

    def step(self, zs, t, dt) -> int:  # noqa: ARG002 - the core interface
        return 0


class _IdleHal:
    """A HAL that does no I/O."""

    measurement_delay_cycles = 0

    def read(self, t_ns, out_zs) -> int:  # noqa: ARG002
        return 0

    def write(self, t_ns, forces) -> int:  # noqa: ARG002
        return 0


class _LatenessRecorder:
    """Stands in for :class:`rtctl.runtime.telemetry.Telemetry`: keeps each cycle's start lateness.

    The loop's ``lateness_ns`` is taken after a skip-ahead (less than a period); the periods it
    skipped (``missed_total`` grew) are added back, so a cycle that started 2.3 periods after
    its deadline counts as 2.3 periods late.
    """

    def __init__(self, capacity: int, period_ns: int) -> None:
        self.capacity = int(capacity)
        self.period_ns = int(period_ns)
        self.late = np.zeros(self.capacity, dtype=np.int64)
        self.n = 0
        self._missed = 0

    flush_due = False           # nothing is written to disk: no writeback to start

    def warm_up(self) -> None:
        pass

    def flush_blocks(self) -> None:
        pass

    def cycle_writer(self, zs, f_cmd, core_out):  # noqa: ARG002 - the telemetry interface
        def put(cycle, t_s, dt_s, core_st, hal_rd, hal_wr, stop, missed, overruns, late,  # noqa: ARG001
                read, compute, write, wake, start) -> int:  # noqa: ARG001 - the same signature
            i = self.n
            self.late[i] = int(late) + (int(missed) - self._missed) * self.period_ns
            self._missed = int(missed)
            self.n = i + 1
            return i
        return put


class _WakeProbe:
    """The loop's sleeper, wrapped: records wake-up time minus the time asked for [ns]."""

    def __init__(self, clock: Callable[[], int], sleeper: Callable[[float], None],
                 capacity: int) -> None:
        self.clock, self.sleeper = clock, sleeper
        self.over = np.zeros(capacity, dtype=np.int64)
        self.n = 0

    def __call__(self, s: float) -> None:
        clock = self.clock
        t0 = clock()
        self.sleeper(s)
        t1 = clock()
        i = self.n
        if i < self.over.shape[0]:
            self.over[i] = t1 - t0 - int(s * 1e9)
            self.n = i + 1


class _LiveLine:
    """The live histogram line (called by the loop between cycles, every status interval)."""

    def __init__(self, rec: _LatenessRecorder, probe: _WakeProbe, stream: IO[str],
                 period_s: float) -> None:
        self.rec, self.probe, self.stream, self.period_s = rec, probe, stream, period_s
        self.edges = np.array(LIVE_EDGES_NS, dtype=np.int64)
        self.counts = np.zeros(len(LIVE_EDGES_NS) + 1, dtype=np.int64)
        self.seen = 0
        self.start_max = 0
        self.wake_seen = 0
        self.wake_max = 0
        self.lines = 0

    def update(self) -> None:
        n = self.rec.n
        block = self.rec.late[self.seen:n]
        if block.size:
            idx = np.searchsorted(self.edges, block, side="right")
            self.counts += np.bincount(idx, minlength=self.counts.size)
            self.start_max = max(self.start_max, int(block.max()))
        self.seen = n
        nw = self.probe.n
        if nw > self.wake_seen:
            self.wake_max = max(self.wake_max, int(self.probe.over[self.wake_seen:nw].max()))
        self.wake_seen = nw

    def text(self, grid: int, missed: int) -> str:
        total = max(1, int(self.counts.sum()))
        names = ("<1us", "<10us", "<100us", "<1ms", ">=1ms")
        hist = " ".join(f"{nm} {100.0 * c / total:5.1f}%" for nm, c in zip(names, self.counts))
        return (f"t {grid * self.period_s:7.2f} s  cycle start: {hist}  max "
                f"{self.start_max * 1e-3:8.1f} us  wake-up max {self.wake_max * 1e-3:8.1f} us  "
                f"missed {missed}")

    def __call__(self, n: int, grid: int, overruns: int, missed: int) -> None:  # noqa: ARG002
        self.update()
        self.stream.write("\r" + self.text(grid, missed) + "  ")
        self.stream.flush()
        self.lines += 1


# ----------------------------------------------------------------------------- cycle work
def _stage_sum(rows: np.ndarray) -> np.ndarray:
    return (rows[:, T.COL["read_ns"]] + rows[:, T.COL["compute_ns"]]
            + rows[:, T.COL["write_ns"]])


def measure_work(cfg, seconds: float = 1.0, skip: int = 20,
                 rt_settings=None) -> tuple[Percentiles, str]:
    """Work of the product's cycle over the simulated plant, paced at ``loop.rate_hz`` [ns].

    Builds the core, the sim backend, the supervisor and an in-memory telemetry record from
    ``cfg`` as the runner does, and runs :class:`rtctl.runtime.loop.Loop` in ``realtime`` mode; work
    = HAL read + control step + HAL write + checks of each running cycle. The reference holds the
    start pose and the plant advances one period per cycle (``lockstep``), so a missed deadline
    on a loaded machine neither inflates the next cycle's integration nor trips the run.
    """
    from rtctl.runtime.loop import Loop
    from rtctl.runtime.runner import activated_sim
    from rtctl.runtime.supervisor import Supervisor

    from rtctl.config.loader import config_from_dict

    # holding the start pose: a cycle missed on a loaded machine cannot turn into a
    # following-error trip that ends the measurement early (the per-cycle calls are the same)
    cfg = config_from_dict(cfg.to_dict(), getattr(cfg, "source", "<dict>"),
                           ["trajectory.kind=hold"])
    lc = cfg["loop"]
    rate = float(lc["rate_hz"])
    n = max(skip + 10, int(round(seconds * rate)))
    core, hw, zs = activated_sim(cfg, "lockstep")
    try:
        sup = Supervisor.from_config(cfg, core.trip_mask, 1.0 / rate)
        tel = T.Telemetry(None, n + 100)
        loop = Loop(core, hw, sup, tel, rate_hz=rate, mode="realtime",
                    spin_window_ns=int(float(lc["spin_window_us"]) * 1000),
                    overrun_max=2, overrun_window=1)       # no overrun trip (see run_latency)
        loop.warm_up()
        loop.prime(zs)
        applied = None
        if rt_settings is not None:           # the same set-up as the latency test's
            from rtctl.runtime.realtime import apply_realtime
            applied = apply_realtime(rt_settings)
        try:
            loop.run(n)
        finally:
            if applied is not None:
                applied.restore()
        rows = tel.rows()[skip:]
        rows = rows[rows[:, T.COL["stop_state"]] == 0]
    finally:
        try:
            hw.deactivate()
        finally:
            hw.close()
    what = (f"the sim cycle paced at {rate:g} Hz, {len(rows)} cycles "
            f"({'ended: ' + sup.stop_reason if sup.stop_reason != 'end' else 'no trip'})")
    return Percentiles.of(_stage_sum(rows)), what


def work_from_record(path) -> tuple[Percentiles, str]:
    """Cycle work of a recorded run (read + compute + write of its running cycles) [ns]."""
    rec = T.load_record(path)
    rows = rec.data[rec["stop_state"] == 0]
    work = rows[:, rec.columns.index("read_ns")] + rows[:, rec.columns.index("compute_ns")] \
        + rows[:, rec.columns.index("write_ns")]
    hal = rec.meta.get("hal", "?")
    return Percentiles.of(work), f"the record {path} (--hal {hal}, {len(work)} cycles)"


# ----------------------------------------------------------------------------- the test
def run_latency(rate_hz: float, seconds: float, *, spin_window_us: float = 300.0,
                rt_settings=None, work: tuple[Percentiles, str] | None = None,
                clock: Callable[[], int] | None = None,
                sleeper: Callable[[float], None] | None = None,
                live: IO[str] | None = None, live_interval_s: float = 0.25,
                skip: int = 1, signals: bool = False) -> LatencyResult:
    """Run the loop's wait at ``rate_hz`` for ``seconds`` and measure its latencies.

    Parameters
    ----------
    rate_hz : float
        Test rate [Hz] (> 0).
    seconds : float
        Test length [s] (> 0); ``rate_hz * seconds`` cycles are run.
    spin_window_us : float
        The loop's spin window [us] (``loop.spin_window_us``).
    rt_settings : rtctl.runtime.realtime.RtSettings, optional
        Applied before the test and restored after it (``--rt``); None applies nothing.
    work : (Percentiles, str), optional
        Cycle work [ns] and where it comes from, for the rate rule (None: lateness alone).
    clock, sleeper : callable, optional
        Injected clock (ns) and sleeper (s) (tests); default the loop's.
    live : text stream, optional
        Where the live histogram line goes (None: no live line).
    skip : int
        First cycles not counted (the first sleep after start-up).
    signals : bool
        Ctrl-C / SIGTERM end the test at the next cycle and the figures cover the cycles run
        (main thread only).
    """
    from rtctl.runtime.loop import Loop
    from rtctl.runtime.supervisor import Supervisor

    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate = {rate_hz!r}: must be > 0 (unit Hz)")
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
        raise ValueError(f"seconds = {seconds!r}: must be > 0 and finite (unit s)")
    n = int(math.ceil(rate_hz * seconds - 1e-9))
    if n > MAX_CYCLES:
        raise ValueError(f"rate x seconds = {n} cycles: must be <= {MAX_CYCLES}")
    n = max(n, skip + 1)
    clock = clock if clock is not None else time.monotonic_ns
    probe = _WakeProbe(clock, sleeper if sleeper is not None else time.sleep, n + 1)
    rec = _LatenessRecorder(n + 1, max(1, int(round(1e9 / rate_hz))))
    sup = Supervisor(0, 1.0 / rate_hz)
    line = None if live is None else _LiveLine(rec, probe, live, 1.0 / rate_hz)
    loop = Loop(_IdleCore(), _IdleHal(), sup, rec, rate_hz=rate_hz, mode="realtime",
                clock=clock, sleeper=probe, spin_window_ns=int(round(spin_window_us * 1000)),
                # two overruns can never fall within a window of one cycle: no overrun trip
                overrun_max=2, overrun_window=1, status_fn=line,
                status_interval_s=live_interval_s)
    loop.warm_up()
    restore_signals = loop.install_signal_handlers() if signals else (lambda: None)
    applied = None
    try:
        if rt_settings is not None:
            from rtctl.runtime.realtime import apply_realtime
            applied = apply_realtime(rt_settings)
        stats = loop.run(n)
    finally:
        if applied is not None:
            applied.restore()
        restore_signals()
        if line is not None:
            line.update()
            live.write("\r" + line.text(loop.stats.last_grid, loop.stats.missed) + "\n")
            live.flush()
    start = rec.late[skip:rec.n]
    over = probe.over[min(skip, probe.n):probe.n]
    spin_ns = spin_window_us * 1000
    start_p = Percentiles.of(start)
    work_p, work_src = (None, "not measured") if work is None else work
    return LatencyResult(
        rate_hz=float(rate_hz), seconds=stats.cycles / float(rate_hz), cycles=int(stats.cycles),
        spin_window_us=float(spin_window_us), rt=rt_settings is not None,
        wake=Percentiles.of(over), start=start_p, missed=int(stats.missed),
        overruns=int(stats.overruns), wake_past_deadline=int(np.count_nonzero(over > spin_ns)),
        spun_only=max(0, int(stats.cycles - probe.n)), work=work_p, work_source=work_src,
        holdable_hz=holdable_rate(start_p, work_p),
        realtime_steps=[] if applied is None else applied.to_list())


# ----------------------------------------------------------------------------- output
def _row(name: str, p: Percentiles | None) -> str:
    if p is None or p.n == 0:
        return f"  {name:<30}{'-':>10}{'-':>10}{'-':>10}{'-':>10}{0:>9d}"
    return (f"  {name:<30}{p.p50 * 1e-3:10.1f}{p.p99 * 1e-3:10.1f}{p.p999 * 1e-3:10.1f}"
            f"{p.max * 1e-3:10.1f}{p.n:9d}")


def format_table(r: LatencyResult) -> str:
    """The end-of-test table (lateness, missed deadlines, the rate that holds)."""
    lines = [f"{'rtctl latency':-^80}",
             f"rate {r.rate_hz:g} Hz (period {1e6 / r.rate_hz:.1f} us), {r.seconds:g} s, "
             f"{r.cycles} cycles, spin window {r.spin_window_us:g} us, "
             f"real-time set-up {'on (--rt)' if r.rt else 'off'}",
             f"  {'':<30}{'p50 us':>10}{'p99 us':>10}{'p99.9 us':>10}{'max us':>10}{'n':>9}",
             _row("wake-up latency (timer)", r.wake),
             _row("cycle-start lateness", r.start),
             _row("cycle work", r.work),
             f"missed deadlines: {r.missed} ({r.overruns} overruns); wake-ups past the deadline: "
             f"{r.wake_past_deadline}; cycles that only spun: {r.spun_only}",
             f"cycle work from {r.work_source}"]
    for s in r.realtime_steps:
        lines.append(f"  rt {s['name']:<16}{'ok ' if s['ok'] else 'NO '} {s['message']}")
    need = required_period_ns(r.start, r.work)
    rule = (f"period >= {MARGIN:g} x (p99.9 cycle-start lateness + p99.9 cycle work) = "
            f"{need * 1e-3:.1f} us")
    if r.holdable_hz is None:
        lines.append(f"holds with margin: none of {', '.join(f'{x:g}' for x in STANDARD_RATES_HZ)}"
                     f" Hz ({rule})")
    else:
        lines.append(f"holds with margin: {r.holdable_hz:g} Hz ({rule})")
    lines.append("-" * 80)
    return "\n".join(lines)
