"""The product's own cycle, as ``rtctl run`` runs it, over the sim backend and the emulator link.

* ``test_product_cycle_sim``: :func:`rtctl.runtime.runner.run` (the real
  :class:`rtctl.runtime.loop.Loop`, core, supervisor, telemetry and :class:`sim_hal.SimHardware`,
  built by the runner) in fast mode, two runs of ``PRODUCT_CYCLES / 2`` cycles. One cycle = the
  difference of two consecutive cycle starts (``start_ns`` of the record): HAL read, control step,
  supervisor, HAL write, telemetry row and the loop's bookkeeping. The lower bound measured in the
  same run, alternating with the product runs: the bare re-implementation of the cycle
  (:class:`test_bench_cycle.SimCycle`: read, step, write, row; no supervisor, no loop).
  Budgets: median <= 10 us (0.02 of the period) and <= 2x the lower bound; p99 and max recorded.
* ``test_product_cycle_umac``: the same over the UMAC backend against the card emulator in its
  own process (``config/umac.yaml``, ``trajectory.kind = hold``: in fast mode the controller's
  time runs ahead of the emulated plant's wall clock, so a moving reference would trip on the
  following error; the exchange deadline is widened so a slow reply on a loaded machine is not
  a timeout). Recorded, with the emulator round trip it contains; no budget.
"""

from __future__ import annotations

import gc
import time

import numpy as np
import pytest

from report import BUDGETS, RESULTS, figures_from
from test_bench_cycle import SimCycle

PRODUCT_CYCLES = 100_000
UMAC_CYCLES = 100_000
PRODUCT_MAX_RATIO = 2.0


def _product_run(cfg, hal: str, cycles: int, rate: float, record_path):
    from rtctl.runtime.runner import run
    result = run(cfg, hal=hal, duration=cycles / rate, mode="fast", record_path=record_path,
                 signals=False, status=False)
    rec = result.record
    cyc = np.diff(rec["start_ns"])
    return result, rec, cyc


def _bare(cfg, rounds: int) -> np.ndarray:
    sim = SimCycle(cfg, rounds + 400)
    for _ in range(300):
        sim.cycle()
    clock = time.perf_counter_ns
    out = np.empty(rounds)
    gc.collect()
    gc.disable()
    try:
        for i in range(rounds):
            t0 = clock()
            sim.cycle()
            out[i] = clock() - t0
    finally:
        gc.enable()
    return out


def _max_figs(x) -> dict:
    fig = figures_from(x).as_dict()
    fig["max_ns"] = float(np.max(x))
    return fig


def test_product_cycle_sim(cfg, period_s, tmp_path):
    """The product's cycle over the sim: median <= 10 us and <= 2x the bare cycle, same run."""
    rate = 1.0 / period_s
    half = PRODUCT_CYCLES // 2
    prod, bare, faults, stages = [], [], [], []
    for k in range(2):
        bare.append(_bare(cfg, half))
        result, rec, cyc = _product_run(cfg, "sim", half, rate, tmp_path / f"p{k}.npz")
        faults.append(None if result.fault is None else result.fault.message)
        prod.append(cyc)
        stages.append({c: float(np.median(rec[c])) for c in ("read_ns", "compute_ns",
                                                             "write_ns")})
    p, b = np.concatenate(prod), np.concatenate(bare)
    fp, fb = figures_from(p), figures_from(b)
    med_frac = BUDGETS["sim_cycle"][0]
    RESULTS.add_bench("product_cycle_sim", fp, period_s=period_s, median_frac=med_frac,
                      max_ns=float(p.max()), cycles=int(p.size), faults=faults,
                      stage_medians_ns=stages)
    RESULTS.add_bench("bare_cycle_sim_lower_bound", fb, period_s=period_s,
                      max_ns=float(b.max()))
    ratio = fp.median / fb.median
    RESULTS.add_ratio("product_over_bare_cycle_sim", ratio, ceiling=PRODUCT_MAX_RATIO)
    assert all(f is None for f in faults), faults
    assert p.size >= PRODUCT_CYCLES - 4
    text = (f"product cycle median {fp.median / 1e3:.2f} us (p99 {fp.p99 / 1e3:.1f}, max "
            f"{p.max() / 1e3:.0f} us), bare {fb.median / 1e3:.2f} us: ratio {ratio:.2f}; "
            f"stage medians {stages}")
    assert fp.median <= med_frac * period_s * 1e9, text
    assert ratio <= PRODUCT_MAX_RATIO, text


def test_product_cycle_umac(cfg, period_s, tmp_path, unpinned):
    """The product's cycle over the emulator link (fast mode): recorded."""
    from rtctl.config.loader import load_config
    emulator = pytest.importorskip("sim_hal.emulator_process",
                                   reason="sim_hal.emulator_process not available")
    from conftest import ROOT
    # a 50-period reply deadline, so no stall of a shared machine trips the bench; the gain
    # check would then have to cover 50 cycles of delay, which no gains pass, so it is off (the
    # platform holds its pose: the bench times the cycle, not the tracking). In fast mode the
    # loop asks faster than the card's servo clock (a 443 us servo cycle, exchanges of ~0.1 ms),
    # so several replies in a row carry the same servo counter: stale reads by design here, not
    # a fault of the link (how many depends on how fast the exchange is), so they are tolerated
    sets = ["trajectory.kind=hold", "hal.umac.heartbeat.timeout_servo_cycles=4000",
            "hal.umac.exchange_timeout_fraction=50", "gain_check.enabled=false",
            "supervisor.hal_stale_max_cycles=1000000"]
    base = load_config(ROOT / "config" / "umac.yaml", sets)
    with unpinned():
        handle = emulator.start_emulator_process(base, port=0)
    try:
        ucfg = load_config(ROOT / "config" / "umac.yaml",
                           sets + [f"hal.umac.host={handle.host}", f"hal.umac.port={handle.port}"])
        rate = float(ucfg["loop"]["rate_hz"])
        result, rec, cyc = _product_run(ucfg, "umac", UMAC_CYCLES, rate, tmp_path / "u.npz")
    finally:
        handle.stop()
    fig = figures_from(cyc)
    link = result.record.meta.get("hal_info", {}).get("link", {})
    RESULTS.add_bench("product_cycle_umac", fig, period_s=period_s, max_ns=float(cyc.max()),
                      cycles=int(cyc.size), read=_max_figs(rec["read_ns"]), link=link,
                      fault=None if result.fault is None else result.fault.message)
    assert result.fault is None, result.fault
    assert cyc.size >= UMAC_CYCLES - 4
