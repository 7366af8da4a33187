"""The soak test: minutes of real-time ``--hal umac`` against the card emulator with reply jitter.

:func:`soak` starts the emulator in its own process (the ``start_emulator`` it is given:
``rtctl soak`` passes ``sim_hal.emulator_process.start_emulator_process``) with
``hal.umac.emulator.latency_us`` / ``jitter_us`` set, runs the controller against it in this
process (:func:`rtctl.runtime.runner.run`, real-time mode, SIGINT / SIGTERM end it with a safe stop)
and reports what the run met (:class:`SoakReport`):

* deadline misses: overrun events and the grid cycles they skipped (``missed``), and the cycles
  that woke later than ``late_fraction`` of a period;
* lateness (wake-up time minus deadline) p50 / p99 / p99.9 / max, the busy time of a cycle
  (read + compute + write) against the period, and the link's round trip;
* stale reads (the card's servo counter did not move) and the fault, if one tripped.

The preset (:data:`SOAK_PRESET`) holds a fixed pose under gravity with PD + gravity compensation
at 100 Hz, a rate the Python TCP emulator sustains; ``overrides`` (``--set``) change any key,
e.g. ``loop.rate_hz=250``. The soak is documented in docs/safety.md and is not part of CI (a
20-second smoke of it is a slow test).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rtctl.logs import get_logger

__all__ = ["SOAK_PRESET", "SoakReport", "soak", "soak_config", "report_from_record",
           "report_json"]

#: the soak's own defaults, applied before the caller's overrides
SOAK_PRESET = (
    "loop.mode=realtime", "loop.rate_hz=100.0", "controller.type=pd_gravity",
    "trajectory.kind=circle", "trajectory.radius=0.0", "trajectory.frequency=0.0",
    "controller.gains.kp=[20000.0, 20000.0, 200.0]", "controller.gains.kd=[800.0, 800.0, 8.0]",
    "supervisor.following_error_max=[0.03, 0.03, 0.2]", "telemetry.csv=false",
)


@dataclass
class SoakReport:
    """What a soak run met. Times in microseconds unless the name says otherwise.

    Attributes
    ----------
    cycles : int
        Cycles executed (record rows).
    wall_s : float
        Length of the loop [s].
    rate_hz, period_us : float
        Loop rate and period.
    latency_us, jitter_us : float
        Reply delay injected by the emulator: fixed part and uniform random part.
    overruns, missed : int
        Overrun events and the grid cycles they skipped (deadline misses).
    late_cycles : int
        Cycles whose lateness exceeded ``late_fraction`` of the period.
    late_fraction : float
    lateness_us, busy_us, rtt_us : dict
        ``p50``, ``p99``, ``p999``, ``max`` of the lateness, of read + compute + write, and of
        the link's round trips (the backend's last 4096 exchanges; no p99.9 there).
    stale : int
        Reads whose servo counter did not move.
    fault : dict or None
        The latched fault (``rtctl.runtime.supervisor.Fault.to_dict``).
    stop_reason : str
    exit_code : int
        0: no fault (and, with ``max_missed``, at most that many missed cycles); 1 otherwise.
    record_path : str or None
    """

    cycles: int
    wall_s: float
    rate_hz: float
    period_us: float
    latency_us: float
    jitter_us: float
    overruns: int
    missed: int
    late_cycles: int
    late_fraction: float
    lateness_us: dict
    busy_us: dict
    rtt_us: dict
    stale: int
    fault: dict | None
    stop_reason: str
    exit_code: int
    record_path: str | None = None
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """Plain data (for JSON)."""
        return asdict(self)

    def table(self) -> str:
        """The report as a text table for people."""
        def row(name, d):
            return (f"  {name:<10}{d.get('p50', math.nan):10.1f}{d.get('p99', math.nan):10.1f}"
                    f"{d.get('p999', math.nan):10.1f}{d.get('max', math.nan):10.1f}")
        lines = [f"{'soak':-^72}",
                 f"cycles {self.cycles}   loop {self.wall_s:.1f} s   rate {self.rate_hz:g} Hz "
                 f"(period {self.period_us:.0f} us)   reply jitter {self.jitter_us:g} us "
                 f"+ {self.latency_us:g} us",
                 f"deadline misses: {self.overruns} overruns, {self.missed} missed cycles, "
                 f"{self.late_cycles} cycles later than {self.late_fraction:.0%} of a period",
                 f"  {'us':<10}{'p50':>10}{'p99':>10}{'p99.9':>10}{'max':>10}",
                 row("lateness", self.lateness_us), row("busy", self.busy_us),
                 row("link rtt", self.rtt_us),
                 f"stale reads {self.stale}   stop: {self.stop_reason}",
                 f"fault: {self.fault['message'] if self.fault else 'none'}",
                 f"record: {self.record_path or '(memory only)'}",
                 f"result: {'PASS' if self.exit_code == 0 else 'FAIL'}",
                 "-" * 72]
        return "\n".join(lines)


def _stats(x: np.ndarray) -> dict:
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return {"p50": math.nan, "p99": math.nan, "p999": math.nan, "max": math.nan}
    p50, p99, p999 = np.percentile(x, [50.0, 99.0, 99.9])
    return {"p50": float(p50), "p99": float(p99), "p999": float(p999), "max": float(x.max())}


def soak_config(cfg, *, port: int | None = None, jitter_us: float = 0.0,
                latency_us: float = 0.0, overrides=()):
    """``cfg`` with :data:`SOAK_PRESET`, the emulator's reply delay, ``hal.umac.port`` (unless
    None) and ``overrides`` applied (in that order). Raises ``ConfigErrors`` on a bad value."""
    from rtctl.config.loader import config_from_dict
    sets = [*SOAK_PRESET, f"hal.umac.emulator.jitter_us={float(jitter_us)!r}",
            f"hal.umac.emulator.latency_us={float(latency_us)!r}",
            *([] if port is None else [f"hal.umac.port={int(port)}"]), *overrides]
    return config_from_dict(cfg.to_dict(), getattr(cfg, "source", "<dict>"), sets)


def report_from_record(rec, *, jitter_us: float, latency_us: float, late_fraction: float = 0.1,
                       max_missed: int | None = None, fault: dict | None = None,
                       stop_reason: str = "", wall_s: float = math.nan, stale: int = 0,
                       record_path: str | None = None) -> SoakReport:
    """Build the :class:`SoakReport` of a run record (a :class:`rtctl.runtime.telemetry.Record`).

    Raises
    ------
    ValueError
        If ``late_fraction`` is not in (0, 1] or ``max_missed`` is negative.
    """
    if not (isinstance(late_fraction, (int, float)) and 0 < late_fraction <= 1):
        raise ValueError(f"late_fraction = {late_fraction!r}: must be in (0, 1]")
    if max_missed is not None and max_missed < 0:
        raise ValueError(f"max_missed = {max_missed!r}: must be >= 0 (cycles)")
    rate = float(rec.meta.get("rate_hz", math.nan))
    period_us = 1e6 / rate if rate > 0 else math.nan
    n = len(rec)
    late = rec["lateness_ns"] * 1e-3 if n else np.zeros(0)
    busy = (rec["read_ns"] + rec["compute_ns"] + rec["write_ns"]) * 1e-3 if n else np.zeros(0)
    overruns = int(rec["overruns_total"][-1]) if n else 0
    missed = int(rec["missed_total"][-1]) if n else 0
    bad = fault is not None or (max_missed is not None and missed > max_missed)
    return SoakReport(
        cycles=n, wall_s=float(wall_s), rate_hz=rate, period_us=period_us,
        latency_us=float(latency_us), jitter_us=float(jitter_us), overruns=overruns,
        missed=missed, late_cycles=int(np.count_nonzero(late > late_fraction * period_us)),
        late_fraction=float(late_fraction), lateness_us=_stats(late), busy_us=_stats(busy),
        rtt_us=_stats(np.zeros(0)), stale=int(stale), fault=fault, stop_reason=stop_reason,
        exit_code=1 if bad else 0, record_path=record_path)


def soak(cfg, minutes: float, *, start_emulator, jitter_us: float = 500.0,
         latency_us: float = 0.0, record_path: str | Path | None = "runs/soak.npz",
         overrides=(), late_fraction: float = 0.1,
         max_missed: int | None = None, status: bool | None = None) -> SoakReport:
    """Run the soak and return its report (the record is finalised either way).

    Parameters
    ----------
    cfg : rtctl.config.Config
        Base configuration (the preset and ``overrides`` are applied on top).
    minutes : float
        Length of the run [min], > 0 and finite.
    start_emulator : callable
        ``start_emulator(cfg, port=0)`` starts the emulated card in its own process and returns
        a handle with ``port`` and ``stop()`` (``rtctl soak`` passes
        ``sim_hal.emulator_process.start_emulator_process``; the runtime does not import the
        emulator).
    jitter_us, latency_us : float
        Uniform random and fixed extra delay of every reply of the emulated card [us], >= 0.
    record_path : path or None
        Where the record goes (None: memory only).
    overrides : sequence of str
        ``dotted.key=value`` settings applied last.
    late_fraction : float
        A cycle waking later than this fraction of the period counts as late (0, 1].
    max_missed : int, optional
        Fail the soak when more cycles than this were missed (default: only a fault fails it).
    status : bool, optional
        Live status line (default: when stderr is a TTY).

    Raises
    ------
    ValueError
        For a bad argument (the message names it).
    rtctl.config.ConfigErrors
        For a bad override.
    RuntimeError
        If the emulator does not start.
    hal.interface.HalError
        If the backend cannot configure or activate against the emulator.
    """
    for name, value in (("jitter_us", jitter_us), ("latency_us", latency_us)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 <= value <= 1e6):
            raise ValueError(f"{name} = {value!r}: must be in [0, 1e6] (unit us)")
    if not (isinstance(minutes, (int, float)) and math.isfinite(minutes) and minutes > 0):
        raise ValueError(f"minutes = {minutes!r}: must be > 0 and finite (unit min)")
    from rtctl.runtime.runner import run

    log = get_logger("rtctl.runtime.soak")
    base = soak_config(cfg, jitter_us=jitter_us, latency_us=latency_us, overrides=overrides)
    handle = start_emulator(base, port=0)
    try:
        run_cfg = soak_config(cfg, port=handle.port, jitter_us=jitter_us,
                              latency_us=latency_us, overrides=overrides)
        log.info("soak_start", minutes=minutes, jitter_us=jitter_us, latency_us=latency_us,
                 port=handle.port, rate_hz=run_cfg["loop"]["rate_hz"])
        t0 = time.monotonic()
        result = run(run_cfg, hal="umac", duration=float(minutes) * 60.0,
                     record_path=record_path, status=status)
        wall = result.stats.wall_s if result.stats.wall_s else time.monotonic() - t0
    finally:
        handle.stop()
    hal_info = result.record.meta.get("hal_info") or {}
    link = hal_info.get("link") or {}
    report = report_from_record(
        result.record, jitter_us=jitter_us, latency_us=latency_us, late_fraction=late_fraction,
        max_missed=max_missed, fault=None if result.fault is None else result.fault.to_dict(),
        stop_reason=result.stop_reason, wall_s=wall, stale=int(hal_info.get("stale", 0)),
        record_path=None if result.record_path is None else str(result.record_path))
    report.rtt_us = {"p50": float(link.get("rtt_median_us", math.nan)),
                     "p99": float(link.get("rtt_p99_us", math.nan)), "p999": math.nan,
                     "max": float(link.get("rtt_max_us", math.nan))}
    report.extra.update(exchanges=int(link.get("exchanges", 0)),
                        link_timeouts=int(link.get("timeouts", 0)))
    if result.exit_code and result.fault is None:
        report.exit_code = 1
        report.extra["stop_problems"] = list(result.stop_problems)
    log.info("soak_end", cycles=report.cycles, overruns=report.overruns, missed=report.missed,
             lateness_p99_us=round(report.lateness_us["p99"], 1),
             lateness_max_us=round(report.lateness_us["max"], 1),
             fault=None if report.fault is None else report.fault["message"],
             result="pass" if report.exit_code == 0 else "fail")
    return report


def report_json(report: SoakReport) -> dict[str, Any]:
    """The report as JSON-ready data (non-finite numbers become None)."""
    def fix(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: fix(x) for k, x in v.items()}
        if isinstance(v, list):
            return [fix(x) for x in v]
        return v
    return fix(report.to_dict())
