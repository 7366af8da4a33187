"""The real-time loop's lateness against a bare loop (the same wait, no work) in the same run.

Both runs use :class:`rtctl.runtime.loop.Loop` in ``realtime`` mode at the default rate with the
configured spin window and the configured best-effort real-time settings
(``loop.realtime.*``, applied and restored around each run as the runner does):

* the real loop: ``Core`` + ``SimHardware`` (realtime pacing) + ``Supervisor`` + in-memory
  ``Telemetry``, started as the runner starts it;
* the bare loop: the same ``Loop`` with a core and a HAL that do nothing (the supervisor and
  telemetry are the real ones, so the per-cycle bookkeeping is the same).

Lateness is measured twice per cycle (telemetry columns): at wake-up, before the spin
(``wake_late_ns``: the first clock reading after the sleep minus the time the sleep aimed at,
``deadline - spin_window``: the OS timer's lateness plus whatever the previous cycle left), and
at the cycle's start (``lateness_ns``: after the spin, against the deadline). The runs
alternate (bare, real, bare, real, ...) so both see the same machine load. Median, p99 and
max of both are recorded for both loops; the budget: the real loop's p99 <= 1.5x the bare
loop's, for both measurements (``LATENESS_P99_MAX_RATIO``).
"""

from __future__ import annotations

import numpy as np

from report import RESULTS, figures_from
from rtctl.model import layout as L
from rtctl.runtime import telemetry as T

CYCLES_PER_RUN = 2500
RUNS = 3                       # of each loop, alternating
LATENESS_P99_MAX_RATIO = 1.5
SKIP = 20                      # first cycles of a run (caches, first sleep) are not counted
# The overrun trip is disabled here (more overruns allowed than cycles run): this bench
# measures lateness, the overrun policy is tested in tests/test_loop.py. Overruns and missed
# cycles are counted and recorded.


class _IdleCore:
    """A core that computes nothing (``step`` returns ST_OK, forces stay zero)."""

    def __init__(self) -> None:
        self.out = np.zeros(L.OUT_SIZE)

    def step(self, zs, t, dt) -> int:
        return 0


class _IdleHal:
    """A HAL that does no I/O."""

    measurement_delay_cycles = 0

    def read(self, t_ns, out_zs) -> int:
        return 0

    def write(self, t_ns, forces) -> int:
        return 0


def _loop(cfg, core, hal, trip_mask: int):
    from rtctl.runtime.loop import Loop
    from rtctl.runtime.supervisor import Supervisor

    lc = cfg["loop"]
    rate = float(lc["rate_hz"])
    sup = Supervisor.from_config(cfg, trip_mask, 1.0 / rate)
    tel = T.Telemetry(None, CYCLES_PER_RUN + 100)
    loop = Loop(core, hal, sup, tel, rate_hz=rate, mode="realtime",
                spin_window_ns=int(float(lc["spin_window_us"]) * 1000),
                overrun_max=CYCLES_PER_RUN + 1, overrun_window=int(lc["overrun"]["window_cycles"]))
    loop.warm_up()
    return loop, tel


def _run(cfg, loop, tel):
    from rtctl.runtime.realtime import RtSettings, apply_realtime

    rt = apply_realtime(RtSettings.from_config(cfg["loop"]["realtime"], os_level=True))
    try:
        stats = loop.run(CYCLES_PER_RUN)
    finally:
        rt.restore()
    rows = tel.rows()
    stats.fault = None if loop.sup.fault is None else str(loop.sup.fault)
    return stats, rows[SKIP:], rt.to_list()


def _bare(cfg):
    loop, tel = _loop(cfg, _IdleCore(), _IdleHal(), L.ST_TRIP_DEFAULT)
    return _run(cfg, loop, tel)


def _real(cfg):
    from rtctl.runtime.runner import activated_sim

    core, hw, _ = activated_sim(cfg, "realtime")
    try:
        loop, tel = _loop(cfg, core, hw, core.trip_mask)
        return _run(cfg, loop, tel)
    finally:
        hw.deactivate()
        hw.close()


def _figs(x) -> dict:
    fig = figures_from(x)
    return {"median_ns": fig.median, "p99_ns": fig.p99, "max_ns": float(np.max(x)), "n": fig.n}


def test_loop_lateness(cfg, period_s):
    """Lateness at wake-up and at the cycle's start: real p99 <= 1.5x bare p99, same run."""
    runs = {"bare": [], "real": []}
    for _ in range(RUNS):
        for kind in ("bare", "real"):
            runs[kind].append((_bare if kind == "bare" else _real)(cfg))
    figs, info = {}, {}
    for kind, results in runs.items():
        rows = np.concatenate([r for _, r, _ in results])
        figs[kind] = {"wake": _figs(rows[:, T.COL["wake_late_ns"]]),
                      "start": _figs(rows[:, T.COL["lateness_ns"]])}
        info[kind] = {"overruns": sum(s.overruns for s, _, _ in results),
                      "missed": sum(s.missed for s, _, _ in results),
                      "stop_reasons": [s.stop_reason for s, _, _ in results],
                      "faults": [s.fault for s, _, _ in results if s.fault],
                      "cycles": [s.cycles for s, _, _ in results]}
        if kind == "real":
            info[kind]["work"] = figures_from(rows[:, T.COL["read_ns"]] + rows[:, T.COL["compute_ns"]]
                                              + rows[:, T.COL["write_ns"]]).as_dict()
    for kind in ("bare", "real"):
        RESULTS.add_bench(f"loop_lateness_{kind}_wake",
                          figures_from(np.concatenate([r[:, T.COL["wake_late_ns"]]
                                                       for _, r, _ in runs[kind]])),
                          period_s=period_s, max_ns=figs[kind]["wake"]["max_ns"], **info[kind])
        RESULTS.add_bench(f"loop_lateness_{kind}_start",
                          figures_from(np.concatenate([r[:, T.COL["lateness_ns"]]
                                                       for _, r, _ in runs[kind]])),
                          period_s=period_s, max_ns=figs[kind]["start"]["max_ns"])
    ratios = {}
    for where in ("wake", "start"):
        b, r = figs["bare"][where]["p99_ns"], figs["real"][where]["p99_ns"]
        ratios[where] = r / b if b > 0 else float("inf")
        RESULTS.add_ratio(f"loop_lateness_{where}_p99_real_over_bare", ratios[where],
                          ceiling=LATENESS_P99_MAX_RATIO)
    RESULTS.add_figure("loop_lateness", realtime_steps=runs["real"][0][2],
                       spin_window_us=float(cfg["loop"]["spin_window_us"]))
    assert all(r == "end" for r in info["bare"]["stop_reasons"]), info["bare"]
    # a trip of the real loop is accepted only when the machine made it miss cycles (the
    # plant then runs open-loop on held forces); without overruns it is a failure
    for (s, _, _) in runs["real"]:
        assert s.stop_reason == "end" or s.overruns > 0, f"the real loop tripped: {s.fault}"
        assert s.cycles > SKIP + 100, f"the real loop ran only {s.cycles} cycles: {s.fault}"
    text = "; ".join(f"{w}: real p99 {figs['real'][w]['p99_ns'] / 1e3:.1f} us, bare "
                     f"{figs['bare'][w]['p99_ns'] / 1e3:.1f} us (ratio {ratios[w]:.2f}; medians "
                     f"{figs['real'][w]['median_ns'] / 1e3:.2f} / "
                     f"{figs['bare'][w]['median_ns'] / 1e3:.2f} us)" for w in ("wake", "start"))
    text += f"; overruns real {info['real']['overruns']} / bare {info['bare']['overruns']}"
    assert ratios["wake"] <= LATENESS_P99_MAX_RATIO, text
    assert ratios["start"] <= LATENESS_P99_MAX_RATIO, text
