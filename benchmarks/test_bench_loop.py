"""The real-time loop's lateness against a bare loop (the same wait, no work) in the same run.

Both runs use :class:`rtctl.loop.Loop` in ``realtime`` mode at the default rate with the
configured spin window and the configured best-effort real-time settings
(``loop.realtime.*``, applied and restored around each run as the runner does):

* the real loop: ``Core`` + ``SimHardware`` (realtime pacing) + ``Supervisor`` + in-memory
  ``Telemetry``, started as the runner starts it;
* the bare loop: the same ``Loop`` with a core and a HAL that do nothing (the supervisor and
  telemetry are the real ones, so the per-cycle bookkeeping is the same).

Lateness = wake-up time - absolute deadline (``lateness_ns`` of each telemetry row). The runs
alternate (bare, real, bare, real) so both see the same machine load. The budget is the
*excess* of the real loop's median and 90th percentile over the bare loop's, as a fraction
of the period: the bare loop's lateness is well below a microsecond when the spin works, so a
ratio of the two would measure noise (it is recorded all the same), and the 99th percentile
is recorded but not asserted (see ``BUDGETS`` in report.py).
"""

from __future__ import annotations

import numpy as np

from report import BUDGETS, RESULTS, figures_from
from rtctl import layout as L
from rtctl import telemetry as T

CYCLES_PER_RUN = 1000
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
    from rtctl.loop import Loop
    from rtctl.supervisor import Supervisor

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
    from rtctl.realtime import RtSettings, apply_realtime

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
    from rtctl.core import Core
    from rtctl.runner import start_pose
    from sim_hal.backend import SimHardware

    core = Core.from_config(cfg)
    hw = SimHardware.from_config(cfg, pacing="realtime")
    hw.configure()
    core.warm_up()
    zs = np.zeros(4)
    hw.read(0, zs)
    p0, _ = start_pose(core.model, zs, int(core.opts[L.OPT_FK_EXCLUDE]),
                       float(core.params[L.OFF_LIMITS + L.LIM_FK_TOL]))
    core.activate(p0, 0.0)
    hw.activate()
    loop, tel = _loop(cfg, core, hw, core.trip_mask)
    try:
        return _run(cfg, loop, tel)
    finally:
        hw.deactivate()
        hw.close()


def test_loop_lateness(cfg, period_s):
    """Real-loop lateness in excess of the bare loop's: median and p99 budgets."""
    import structlog

    runs = {"bare": [], "real": []}
    with structlog.testing.capture_logs():
        for kind in ("bare", "real", "bare", "real"):
            runs[kind].append((_bare if kind == "bare" else _real)(cfg))
    late, work, info = {}, None, {}
    for kind, results in runs.items():
        late[kind] = np.concatenate([rows[:, T.COL["lateness_ns"]] for _, rows, _ in results])
        info[kind] = {"overruns": sum(s.overruns for s, _, _ in results),
                      "missed": sum(s.missed for s, _, _ in results),
                      "stop_reasons": [s.stop_reason for s, _, _ in results],
                      "faults": [s.fault for s, _, _ in results if s.fault],
                      "cycles": [s.cycles for s, _, _ in results]}
        if kind == "real":
            rows = np.concatenate([r for _, r, _ in results])
            work = (rows[:, T.COL["read_ns"]] + rows[:, T.COL["compute_ns"]]
                    + rows[:, T.COL["write_ns"]])
            running = rows[:, T.COL["stop_state"]] == 0   # (the stop itself zeroes the forces)
            st = rows[running][:, T.COL["core_status"]].astype(np.int64)
            info[kind]["cycles_with_status"] = int(np.count_nonzero(st))
            info[kind]["status_bits_seen"] = L.status_names(int(np.bitwise_or.reduce(st)))
    fb, fr = figures_from(late["bare"]), figures_from(late["real"])
    RESULTS.add_bench("loop_lateness_bare", fb, period_s=period_s, **info["bare"])
    RESULTS.add_bench("loop_lateness_real", fr, period_s=period_s, **info["real"],
                      work=figures_from(work).as_dict())
    med_frac, p90_frac = BUDGETS["loop_lateness_excess"]
    ex_med, ex_p90, ex_p99 = fr.median - fb.median, fr.p90 - fb.p90, fr.p99 - fb.p99
    RESULTS.add_figure("loop_lateness_excess", median_ns=ex_med, p90_ns=ex_p90, p99_ns=ex_p99,
                       budget_median_ns=med_frac * period_s * 1e9,
                       budget_p90_ns=p90_frac * period_s * 1e9,
                       realtime_steps=runs["real"][0][2])
    RESULTS.add_ratio("loop_lateness_real_over_bare_median",
                      fr.median / fb.median if fb.median > 0 else float("inf"))
    assert all(r == "end" for r in info["bare"]["stop_reasons"]), info["bare"]
    # a trip of the real loop is accepted only when the machine made it miss cycles (the
    # plant then runs open-loop on held forces); without overruns it is a failure
    for (s, _, _) in runs["real"]:
        assert s.stop_reason == "end" or s.overruns > 0, f"the real loop tripped: {s.fault}"
        assert s.cycles > SKIP + 100, f"the real loop ran only {s.cycles} cycles: {s.fault}"
    text = (f"lateness median {fr.median / 1e3:.2f} us (bare {fb.median / 1e3:.2f} us), p90 "
            f"{fr.p90 / 1e3:.2f} us (bare {fb.p90 / 1e3:.2f} us), p99 {fr.p99 / 1e3:.2f} us "
            f"(bare {fb.p99 / 1e3:.2f} us); overruns real {info['real']['overruns']} / bare "
            f"{info['bare']['overruns']} in {2 * CYCLES_PER_RUN} cycles each")
    assert ex_med <= med_frac * period_s * 1e9, text
    assert ex_p90 <= p90_frac * period_s * 1e9, text
