"""Before/after timing of two revisions in one run: the sim cycle and the control step.

    python3 -m benchmarks.compare_revisions 44515db HEAD [--rounds 3] [--cycles 20000]

Each revision is exported (``git archive``) into a temporary directory with its own numba
cache. Then, alternating the revisions ``--rounds`` times (A B A B ...; the first pass of each
compiles and is not counted), a fresh interpreter in each tree runs its own
``benchmarks/test_bench_cycle.SimCycle`` (the default configuration's core on the simulated
plant, lockstep, as the runner starts it; the class is the same code in both trees up to the
module paths) and reports two medians over ``--cycles`` cycles after 2000 warm-up cycles:

* ``sim_cycle``: one whole cycle (HAL read, ``Core.step``, HAL write, telemetry row), timed
  around :meth:`SimCycle.cycle`;
* ``step``: ``Core.step`` alone (the fused ``control_step`` and its Python wrapper), from the
  clock reads of :meth:`SimCycle.cycle_stamped`.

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
n = int(sys.argv[1])
sim = SimCycle(load_default(), n + 4000)
for _ in range(2000):
    sim.cycle()
clock = time.perf_counter_ns
cyc = np.empty(n)
gc.collect()
gc.disable()
for i in range(n):
    t0 = clock()
    sim.cycle()
    cyc[i] = clock() - t0
k = sim.stamps.shape[0]
step = []
for _ in range(max(1, n // k)):
    for i in range(k):
        sim.cycle_stamped(i)
    step.append(sim.stamps[:, 2] - sim.stamps[:, 1])
gc.enable()
print(json.dumps({"sim_cycle": float(np.median(cyc)),
                  "step": float(np.median(np.concatenate(step)))}))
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
