"""Time from process start to the end of the first control cycle, cold and warm.

A subprocess (the probe below) imports rtctl, builds the core, the simulated backend and the
telemetry from ``config/default.yaml``, configures the backend, warms up (compiles or loads
every kernel the loop calls), reads the start pose, activates (plans the lead-in), and runs
one cycle (read, step, write, telemetry row), in the order of ``rtctl.runtime.runner.run``.

* cold: ``NUMBA_CACHE_DIR`` points at a fresh, empty directory: every kernel compiles;
* warm: the same directory, now populated by the cold run: every kernel loads from the cache
  (median of three runs; budget ``WARM_START_MAX_S`` = 2 s).

The time is measured by this process from just before the subprocess is started to the
probe's clock reading after its first cycle (``CLOCK_MONOTONIC`` is system-wide), so it
includes the interpreter's own start-up; the probe reports its stages too.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

from report import RESULTS, WARM_START_MAX_S

_MARK = "RTCTL-PROBE "
PROBE = r"""
import time
t_start = time.monotonic_ns()
import json, os
import numpy as np
from rtctl.model import layout as L
from rtctl.config import load_default
from rtctl.control.core import Core
from rtctl.runtime.runner import start_pose
from rtctl.runtime.telemetry import CYC_SIZE, Telemetry
from sim_hal.backend import SimHardware
import structlog
structlog.configure(logger_factory=structlog.PrintLoggerFactory(open(os.devnull, "w")))
t_import = time.monotonic_ns()
cfg = load_default()
core = Core.from_config(cfg)
hw = SimHardware.from_config(cfg)
tel = Telemetry(None, 16)
t_build = time.monotonic_ns()
hw.configure()
core.warm_up()
tel.warm_up()
t_warm = time.monotonic_ns()
zs, cyc = np.zeros(4), np.zeros(CYC_SIZE)
hw.read(0, zs)
p0, _ = start_pose(core.model, zs, int(core.opts[L.OPT_FK_EXCLUDE]),
                   float(core.params[L.OFF_LIMITS + L.LIM_FK_TOL]))
core.activate(p0, 0.0)
hw.activate()
t_active = time.monotonic_ns()
hs = hw.read(0, zs)
cs = core.step(zs, 0.0, core.dt)
hw_st = hw.write(0, core.out[0:4])
tel.append(cyc, zs, core.out[0:4], core.out)
t_first = time.monotonic_ns()
print("RTCTL-PROBE " + json.dumps(dict(
    t_start=t_start, t_import=t_import, t_build=t_build, t_warm=t_warm, t_active=t_active,
    t_first=t_first, status=[int(hs), int(cs), int(hw_st)],
    forces=[float(f) for f in core.out[0:4]])), flush=True)
"""


def _probe(cache_dir: str, unpinned) -> dict:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    with unpinned():
        t0 = time.monotonic_ns()
        proc = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True,
                              text=True, timeout=900)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith(_MARK)]
    assert proc.returncode == 0 and lines, (f"probe failed (exit {proc.returncode}):\n"
                                            f"{proc.stderr[-3000:]}")
    p = json.loads(lines[-1][len(_MARK):])
    s = 1e-9
    return {"to_first_cycle_s": (p["t_first"] - t0) * s,
            "interpreter_s": (p["t_start"] - t0) * s,
            "imports_s": (p["t_import"] - p["t_start"]) * s,
            "build_s": (p["t_build"] - p["t_import"]) * s,
            "configure_and_warm_up_s": (p["t_warm"] - p["t_build"]) * s,
            "start_pose_and_activate_s": (p["t_active"] - p["t_warm"]) * s,
            "first_cycle_s": (p["t_first"] - p["t_active"]) * s,
            "statuses": p["status"], "forces_n": p["forces"]}


def test_cold_and_warm_start(tmp_path, unpinned):
    """Cold start (empty numba cache) and warm start (cache populated) to the first cycle."""
    cache = tmp_path / "numba_cache"
    cache.mkdir()
    cold = _probe(str(cache), unpinned)
    cached_files = sum(1 for _ in cache.rglob("*.nbi"))
    warm_runs = [_probe(str(cache), unpinned) for _ in range(3)]
    warm_s = float(np.median([w["to_first_cycle_s"] for w in warm_runs]))
    warm = min(warm_runs, key=lambda w: abs(w["to_first_cycle_s"] - warm_s))
    RESULTS.add_figure("startup", cold=cold, warm=warm, warm_median_s=warm_s,
                       warm_runs_s=[w["to_first_cycle_s"] for w in warm_runs],
                       cold_s=cold["to_first_cycle_s"], cached_kernel_indexes=cached_files,
                       warm_budget_s=WARM_START_MAX_S)
    for run in [cold] + warm_runs:
        assert run["statuses"] == [0, 0, 0], f"first cycle statuses {run['statuses']}"
        assert np.all(np.isfinite(run["forces_n"]))
    assert cached_files > 0, "the cold run stored nothing in NUMBA_CACHE_DIR"
    assert warm_s < cold["to_first_cycle_s"], "the populated cache did not shorten the start"
    assert warm_s <= WARM_START_MAX_S, (
        f"warm start {warm_s:.2f} s > {WARM_START_MAX_S} s: interpreter "
        f"{warm['interpreter_s']:.2f}, imports {warm['imports_s']:.2f}, build "
        f"{warm['build_s']:.2f}, configure + warm-up {warm['configure_and_warm_up_s']:.2f}, "
        f"start pose + activate {warm['start_pose_and_activate_s']:.2f}, first cycle "
        f"{warm['first_cycle_s']:.4f} s (cold: {cold['to_first_cycle_s']:.1f} s)")
