"""One whole simulated cycle, and a fast-mode run of 10 s of simulated control.

* ``test_sim_cycle``: HAL read -> ``Core.step`` -> HAL write -> telemetry row (with the product
  loop's buffers and calls, without its supervisor and bookkeeping: the lower bound of the
  product's cycle), the closed loop
  of the default configuration on :class:`sim_hal.SimHardware` (lockstep), one cycle per round
  (median <= 10 us at 2 kHz). The same loop then runs with a clock read between the stages
  for the breakdown, and the plant's own integration (``plant_step``) is timed alone: the
  simulated machine's cost is part of a sim cycle, not of the controller.
* ``test_fast_mode_run``: ``rtctl.runtime.runner.run`` for 10 s of simulated control in fast mode
  (the loop, supervisor and telemetry of the product), judged by its mean wall time per cycle.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from report import FAST_RUN_MEAN_FRAC, RESULTS, assert_budget, figures_from, sample_calls
from rtctl.model import layout as L
from rtctl.runtime import telemetry as T

SIM_ROUNDS = 6000        # 3 s of simulated control (lead-in, then the circle)
STAGE_CYCLES = 3000


class SimCycle:
    """The default configuration's core on the simulated plant, started as the runner does."""

    def __init__(self, cfg, capacity: int) -> None:
        from rtctl.control.core import Core
        from rtctl.runtime.runner import start_pose
        from sim_hal.backend import SimHardware

        self.core = Core.from_config(cfg)
        self.core.warm_up()
        self.hw = SimHardware.from_config(cfg, pacing="lockstep")
        self.hw.configure()
        self.tel = T.Telemetry(None, capacity)
        self.tel.warm_up()
        # the product loop's buffers and calls (rtctl.runtime.loop.Loop.run): the HAL reads
        # into the core's input row, the forces are one array copy, the row one compiled call
        self.zs, self.fw = self.core.zs_in, np.zeros(4)
        self.fview = self.core.out[L.OUT_F:L.OUT_F + 4]
        self.put = self.tel.cycle_writer(self.zs, self.fw, self.core.out)
        self.hw.read(0, self.zs)
        p0, _ = start_pose(self.core.model, self.zs, int(self.core.opts[L.OPT_FK_EXCLUDE]),
                           float(self.core.params[L.OFF_LIMITS + L.LIM_FK_TOL]))
        self.lead_s = self.core.activate(p0, 0.0)
        self.hw.activate()
        self.dt = self.core.dt
        self.period_ns = int(round(self.dt * 1e9))
        self.g = 0
        self.stamps = np.zeros((STAGE_CYCLES, 5), dtype=np.int64)

    def cycle(self) -> None:
        """One cycle: read, step, write, telemetry row (what the loop does, minus the wait)."""
        g = self.g
        t_ns, t = g * self.period_ns, g * self.dt
        zs, fw, dt = self.zs, self.fw, self.dt
        hs = self.hw.read(t_ns, zs)
        cs = self.core.step(zs, t, dt)
        fw[...] = self.fview
        hw = self.hw.write(t_ns, fw)
        self.put(g, t, dt, cs, hs, hw, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        self.g = g + 1

    def cycle_stamped(self, i: int) -> None:
        """:meth:`cycle` with a clock read between the stages (row ``i`` of ``stamps``)."""
        clock = time.perf_counter_ns
        g = self.g
        t_ns, t = g * self.period_ns, g * self.dt
        zs, fw, dt = self.zs, self.fw, self.dt
        s = self.stamps[i]
        s[0] = clock()
        hs = self.hw.read(t_ns, zs)
        s[1] = clock()
        cs = self.core.step(zs, t, dt)
        s[2] = clock()
        fw[...] = self.fview
        hw = self.hw.write(t_ns, fw)
        s[3] = clock()
        self.put(g, t, dt, cs, hs, hw, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        s[4] = clock()
        self.g = g + 1


def test_sim_cycle(bench, cfg):
    """A whole sim cycle: median/p99 budget; the loop it measures tracks the circle."""
    from rtctl.config import load_default
    from rtctl.control.core import control_step
    from sim_hal.plant import plant_step

    sim = SimCycle(cfg, SIM_ROUNDS + STAGE_CYCLES + 200)
    fig, entry = bench.run("sim_cycle", sim.cycle, None, SIM_ROUNDS, budget="sim_cycle",
                           compiled=(control_step, plant_step, T.pack_cycle))
    rows = sim.tel.rows()
    status = rows[:, T.COL["core_status"]].astype(np.int64)
    assert not np.any(status), f"core status {int(status[status != 0][0])} during the bench"
    assert not np.any(rows[:, T.COL["hal_write_status"]]), "the HAL refused a write"
    t = rows[:, T.COL["t_s"]]
    settled = t > sim.lead_s + 0.5
    e = rows[settled][:, [T.COL["e_y_m"], T.COL["e_z_m"]]]
    assert settled.any() and np.max(np.abs(e)) < 1e-3, "the benchmarked loop does not track"

    for i in range(STAGE_CYCLES):                  # the same loop, continued, with stage stamps
        sim.cycle_stamped(i)
    d = np.diff(sim.stamps, axis=1)
    stages = {name: figures_from(d[:, j]).as_dict()
              for j, name in enumerate(("hal_read", "core_step", "hal_write", "telemetry_row"))}
    # the simulated machine alone: RK4 over one period at plant.substep_hz, forces held
    ps = sim.hw.pstate.copy()
    forces = sim.fw.copy()
    ws = np.zeros(L.WS_SIZE)

    def plant_args():
        ps[:] = sim.hw.pstate
        return (sim.hw.model, sim.hw.plant, ps, forces, ps[L.PS_T] + sim.dt, ws), {}
    plant = figures_from(sample_calls(plant_step, plant_args, 2000))
    substeps = int(np.ceil(sim.dt / sim.hw.plant[L.PL_DT_SUB] - 1e-9))
    # the same cycle with one RK4 substep per period: what the cycle costs besides the physics
    rate = float(cfg["loop"]["rate_hz"])
    one = SimCycle(load_default([f"plant.substep_hz={rate}"]), 2500)
    for _ in range(300):
        one.cycle()
    one_fig = figures_from(sample_calls(one.cycle, lambda: ((), {}), 2000, warmup_rounds=0))
    RESULTS.add_figure("sim_cycle_stages", **stages, plant_step=plant.as_dict(),
                       plant_substeps_per_cycle=substeps,
                       cycle_with_one_substep=one_fig.as_dict())
    hint = ("stages (median): " + ", ".join(f"{k} {v['median_ns'] / 1e3:.3f} us"
                                            for k, v in stages.items())
            + f"; of hal_write, plant_step alone (RK4, {substeps} substeps of "
              f"{sim.hw.plant[L.PL_DT_SUB] * 1e6:.0f} us) {plant.median / 1e3:.3f} us; the whole "
              f"cycle with plant.substep_hz = {rate:g} (one substep): {one_fig.median / 1e3:.3f} us")
    assert_budget("sim cycle", entry, hint)


def test_fast_mode_run(cfg, period_s, tmp_path):
    """``rtctl.runtime.runner.run``: 10 s of simulated control in fast mode, the product's loop."""
    from rtctl.runtime.runner import run

    duration = 10.0
    t0 = time.perf_counter()
    result = run(cfg, hal="sim", duration=duration, mode="fast",
                 record_path=tmp_path / "fast.npz", signals=False, status=False)
    total_s = time.perf_counter() - t0
    stats, rec = result.stats, result.record
    n_expected = int(round(duration / period_s))
    work = rec["read_ns"] + rec["compute_ns"] + rec["write_ns"]
    fig = figures_from(work)
    per_cycle = stats.wall_s / max(stats.cycles, 1)
    RESULTS.add_bench("fast_run_cycle_work", fig, period_s=period_s)
    RESULTS.add_figure("fast_run", duration_s=duration, cycles=stats.cycles,
                       loop_wall_s=stats.wall_s, run_total_s=total_s,
                       mean_wall_per_cycle_ns=per_cycle * 1e9,
                       mean_frac_of_period=per_cycle / period_s,
                       budget_mean_frac=FAST_RUN_MEAN_FRAC,
                       realtime_factor=duration / stats.wall_s if stats.wall_s > 0 else None,
                       stop_reason=stats.stop_reason)
    assert result.exit_code == 0 and result.fault is None, f"the run tripped: {result.fault}"
    assert stats.cycles >= n_expected, f"{stats.cycles} cycles, expected {n_expected}"
    assert per_cycle <= FAST_RUN_MEAN_FRAC * period_s, (
        f"fast mode: {per_cycle * 1e6:.2f} us per cycle (loop wall {stats.wall_s:.3f} s for "
        f"{stats.cycles} cycles) > {FAST_RUN_MEAN_FRAC} of the period "
        f"({FAST_RUN_MEAN_FRAC * period_s * 1e6:.1f} us); stage work median "
        f"{fig.median / 1e3:.2f} us, p99 {fig.p99 / 1e3:.2f} us")


@pytest.fixture(autouse=True)
def _quiet_logs():
    """The runner logs its start-up; keep it out of the benchmark output."""
    import structlog
    with structlog.testing.capture_logs():
        yield
