"""Before/after timing of two revisions in one run: the sim cycle and the control step.

    python3 -m benchmarks.compare_revisions 44515db HEAD [--rounds 3] [--cycles 20000]

Each revision is exported (``git archive``) into a temporary directory with its own numba
cache. Then, alternating the revisions ``--rounds`` times (A B A B ...; the first pass of each
compiles and is not counted), a fresh interpreter in each tree sets up the default
configuration's core on the simulated plant (lockstep, started as the runner does:
``benchmarks/test_bench_cycle.SimCycle``) and runs one cycle written here with the calls both
revisions have (HAL read, ``Core.step``, HAL write, ``Telemetry.append``: the older tree's
loop, so the product's newer per-cycle calls are not what is compared), 2000 warm-up cycles,
then ``--cycles`` cycles of each of:

* ``sim_cycle``: one whole cycle, timed around it;
* ``step``: ``Core.step`` alone (the fused ``control_step`` and its Python wrapper).

Printed: each round's medians, the ratio after / before per round and the median of those
ratios. A ratio <= 1.05 means "no slower" within the noise this shared machine allows; the
rounds alternate so a change of the machine's speed between minutes hits both revisions.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_SNIPPET = r"""
import gc, json, sys, time
import numpy as np
sys.path.insert(0, "benchmarks")
from rtctl.config import load_default
from test_bench_cycle import SimCycle
try:
    from rtctl.runtime.telemetry import CYC_SIZE
except ImportError:                                  # the layout before rtctl/runtime/
    from rtctl.telemetry import CYC_SIZE
n = int(sys.argv[1])
sim = SimCycle(load_default(), 2 * n + 4000)        # the set-up only: core, backend, record
core, hw, tel = sim.core, sim.hw, sim.tel
zs, fw, cyc, out = np.zeros(4), np.zeros(4), np.zeros(CYC_SIZE), core.out
dt, period_ns = sim.dt, sim.period_ns
clock = time.perf_counter_ns
cyc_ns, step_ns = np.empty(n), np.empty(n)

def cycle(g, i, stamped):
    # the cycle written with the calls both revisions have (the older tree's loop)
    t_ns, t = g * period_ns, g * dt
    t0 = clock()
    hs = hw.read(t_ns, zs)
    t1 = clock()
    cs = core.step(zs, t, dt)
    t2 = clock()
    fw[0], fw[1], fw[2], fw[3] = out[0], out[1], out[2], out[3]
    h = hw.write(t_ns, fw)
    cyc[0], cyc[1], cyc[2], cyc[3], cyc[4], cyc[5] = g, t, dt, cs, hs, h
    tel.append(cyc, zs, fw, out)
    t3 = clock()
    if stamped:
        step_ns[i] = t2 - t1
    else:
        cyc_ns[i] = t3 - t0

g = 0
for _ in range(2000):
    cycle(g, 0, False)
    g += 1
gc.collect()
gc.disable()
for i in range(n):
    cycle(g, i, False)
    g += 1
for i in range(n):
    cycle(g, i, True)
    g += 1
gc.enable()
print(json.dumps({"sim_cycle": float(np.median(cyc_ns)), "step": float(np.median(step_ns))}))
"""


def _export(rev: str, into: Path) -> Path:
    """The tree of ``rev`` in ``into/<rev>`` (``git archive``)."""
    sha = subprocess.run(["git", "rev-parse", "--short", rev], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout.strip()
    tree = into / sha
    tree.mkdir()
    archive = subprocess.run(["git", "archive", sha], cwd=ROOT, check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    return tree


def _measure(tree: Path, cycles: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(tree / ".numba"))
    proc = subprocess.run([sys.executable, "-c", _SNIPPET, str(cycles)], cwd=tree, env=env,
                          capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"{tree.name}: the timing run failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("before")
    ap.add_argument("after", nargs="?", default="HEAD")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--cycles", type=int, default=20000)
    a = ap.parse_args(argv)
    if a.rounds < 1 or a.cycles < 1000:
        ap.error(f"--rounds = {a.rounds} (>= 1), --cycles = {a.cycles} (>= 1000)")
    with tempfile.TemporaryDirectory(prefix="rtctl-compare-") as tmp:
        trees = [_export(r, Path(tmp)) for r in (a.before, a.after)]
        for t in trees:                          # compile (or load) once: not counted
            _measure(t, 1000)
        ratios: dict[str, list[float]] = {"sim_cycle": [], "step": []}
        for k in range(a.rounds):
            got = [_measure(t, a.cycles) for t in trees]
            line = []
            for key in ratios:
                r = got[1][key] / got[0][key]
                ratios[key].append(r)
                line.append(f"{key} {got[0][key] / 1e3:.2f} -> {got[1][key] / 1e3:.2f} us "
                            f"({r:.3f})")
            print(f"round {k + 1}: " + ", ".join(line), flush=True)
        print(f"{trees[0].name} -> {trees[1].name}, median ratio after/before over "
              f"{a.rounds} rounds: " + ", ".join(f"{key} {statistics.median(v):.3f}"
                                                 for key, v in ratios.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
