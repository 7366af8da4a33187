"""Shared set-up of the benchmark suites: configuration, the recorded closed loop, the bench helper.

Run with ``python3 -m pytest benchmarks`` (the default ``python3 -m pytest`` collects only
``tests/``). Every budget is a fraction of the cycle period at the default rate of
``config/default.yaml`` (``loop.rate_hz``); ratios are asserted where a reference is measured
in the same run. Each run writes ``benchmarks/results/latest.json`` and a timestamped copy
(see :mod:`report`).

Environment
-----------
``RTCTL_BENCH_CPU``
    CPU to pin the benchmark process to (default: none, the affinity is left alone; the CPU
    set and the CPU last run on are recorded). On a shared machine pinning can hurt: it keeps
    the scheduler from moving the benchmark off a core that another process is using (measured
    on a shared 2-core VM: fused-step median 4.1 us pinned vs 3.5 us unpinned, p99 10.1 vs
    4.7 us). Subprocesses (start-up probes, the card emulator) are started with the inherited
    affinity, not the pinned one.
``RTCTL_BENCH_RESULTS``
    Directory of the JSON record (default ``benchmarks/results``).
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

import report
from report import (BUDGETS, FAST_RUN_MEAN_FRAC, FUSED_SPEEDUP_MIN, KERNEL_SPEEDUP_MIN,
                    RESULTS, WARM_START_MAX_S, Bench)

_ORIGINAL_AFFINITY: set[int] | None = None
ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- session hooks
@pytest.hookimpl(tryfirst=True)
def pytest_cmdline_main(config):
    """Benchmarks run in one process: the project's ``addopts`` start two pytest-xdist workers
    for the tests, but timings taken beside another worker measure the other worker, and
    pytest-benchmark switches itself off under xdist. This runs before xdist's own hook."""
    if getattr(config.option, "numprocesses", None):
        config.option.numprocesses = 0
        config.option.dist = "no"


def _pin_cpu() -> dict:
    global _ORIGINAL_AFFINITY
    want = os.environ.get("RTCTL_BENCH_CPU", "").strip().lower()
    try:
        _ORIGINAL_AFFINITY = set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return {"pinned_cpu": None, "pin_message": "sched_getaffinity not available"}
    if want in ("", "none"):
        return {"pinned_cpu": None, "pin_message": "not pinned (RTCTL_BENCH_CPU unset)"}
    cpu = int(want)
    try:
        os.sched_setaffinity(0, {cpu})
    except OSError as exc:
        return {"pinned_cpu": None, "pin_message": f"sched_setaffinity({cpu}) failed: {exc}"}
    return {"pinned_cpu": cpu, "pin_message": "ok"}


@contextlib.contextmanager
def inherited_affinity():
    """Run the block (e.g. starting a subprocess) with the affinity the session started with."""
    try:
        current = set(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        yield
        return
    if _ORIGINAL_AFFINITY:
        os.sched_setaffinity(0, _ORIGINAL_AFFINITY)
    try:
        yield
    finally:
        os.sched_setaffinity(0, current)


def pytest_configure(config):
    from rtctl.config import load_default

    cfg = load_default()
    rate = float(cfg["loop"]["rate_hz"])
    RESULTS.context.update(rate_hz=rate, period_s=1.0 / rate, budgets=BUDGETS,
                           fused_speedup_min=FUSED_SPEEDUP_MIN,
                           kernel_speedup_min=KERNEL_SPEEDUP_MIN,
                           fast_run_mean_frac=FAST_RUN_MEAN_FRAC,
                           warm_start_max_s=WARM_START_MAX_S, **_pin_cpu())


def pytest_sessionfinish(session, exitstatus):
    if not RESULTS:
        return
    RESULTS.context["exit_status"] = int(exitstatus)
    directory = Path(os.environ.get("RTCTL_BENCH_RESULTS", report.RESULTS_DIR))
    latest, stamped = RESULTS.write(directory)
    session.config._rtctl_bench_paths = (latest, stamped)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    paths = getattr(config, "_rtctl_bench_paths", None)
    if paths:
        terminalreporter.write_line(f"benchmark record: {paths[0]} (copy: {paths[1].name})")


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="session")
def cfg():
    """``config/default.yaml``, loaded once."""
    from rtctl.config import load_default
    return load_default()


@pytest.fixture(scope="session")
def period_s(cfg) -> float:
    """Cycle period at the default rate [s]."""
    return 1.0 / float(cfg["loop"]["rate_hz"])


@dataclass
class ClosedLoopRecord:
    """A closed-loop run of the controller on the simulated plant, cycle by cycle.

    ``inp`` (n, IN_SIZE), ``cstate`` (n, CS_SIZE) = the controller state *before* each cycle,
    ``out`` (n, OUT_SIZE), ``status`` (n,), and the ``core`` whose ``params`` / ``opts`` ran it.
    Replaying row k (state ``cstate[k]``, input ``inp[k]``) reproduces cycle k exactly.
    """

    core: object
    inp: np.ndarray
    cstate: np.ndarray
    out: np.ndarray
    status: np.ndarray
    lead_s: float


def run_closed_loop(cfg, n_cycles: int) -> ClosedLoopRecord:
    """Core + SimHardware (lockstep) from ``cfg``, started as the runner starts it."""
    from rtctl.model import layout as L
    from rtctl.control.core import Core, control_step
    from rtctl.runtime.runner import start_pose
    from sim_hal.backend import SimHardware

    core = Core.from_config(cfg)
    core.warm_up()
    hw = SimHardware.from_config(cfg, pacing="lockstep")
    hw.configure()
    zs = np.zeros(4)
    hw.read(0, zs)
    p0, _ = start_pose(core.model, zs, int(core.opts[L.OPT_FK_EXCLUDE]),
                       float(core.params[L.OFF_LIMITS + L.LIM_FK_TOL]))
    lead = core.activate(p0, 0.0)
    hw.activate()
    inp = np.zeros((n_cycles, L.IN_SIZE))
    cst = np.zeros((n_cycles, L.CS_SIZE))
    out = np.zeros((n_cycles, L.OUT_SIZE))
    status = np.zeros(n_cycles, dtype=np.int64)
    dt = core.dt
    for k in range(n_cycles):
        hw.read(0, zs)
        core.inp[0:4] = zs
        core.inp[L.IN_T] = k * dt
        core.inp[L.IN_DT] = dt
        inp[k] = core.inp
        cst[k] = core.cstate
        status[k] = control_step(core.params, core.opts, core.cstate, core.inp, core.ws, core.out)
        out[k] = core.out
        hw.write(0, core.out[L.OUT_F:L.OUT_F + 4])
    hw.deactivate()
    hw.close()
    return ClosedLoopRecord(core, inp, cst, out, status, lead)


@pytest.fixture(scope="session")
def closed_loop(cfg) -> ClosedLoopRecord:
    """1.5 s of the default configuration (lead-in, then the circle), every cycle recorded."""
    rec = run_closed_loop(cfg, 3000)
    bad = np.flatnonzero(rec.status)
    assert bad.size == 0, (f"the recorded closed loop left the nominal path: status "
                           f"{int(rec.status[bad[0]])} at cycle {int(bad[0])}")
    return rec


@pytest.fixture
def bench(benchmark, period_s) -> Bench:
    """The :class:`report.Bench` helper around pytest-benchmark's fixture."""
    return Bench(benchmark, period_s)


@pytest.fixture(autouse=True)
def _quiet_logs():
    """The runner logs its start-up; keep it out of the benchmark output."""
    import structlog
    with structlog.testing.capture_logs():
        yield


@pytest.fixture(scope="session")
def unpinned():
    """Context manager factory: run a block with the affinity the session started with."""
    return inherited_affinity
