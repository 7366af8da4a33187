"""The allocation probe of the per-cycle path, run in a child interpreter of its own.

The allocation tests (``tests/test_cycle_allocation.py``, ``tests/test_umac_cycle_allocation.py``)
count the interpreter's allocated blocks between two cycles of one real run. The count covers
every thread of the process, so it runs here, in a fresh ``python -m tests.alloc_probe``
process that has no thread but the loop's: under pytest-xdist the test's own process also runs
the worker's message thread, whose allocations would land between the two samples.

The loop's injected clock is the probe: in fast mode the loop reads the clock once before the
first cycle and four times per cycle (the cycle's start, after the read, after the step, after
the write), so clock reading ``1 + 4 k`` is the start of cycle ``k``. The probe samples at cycle
``start`` and at cycle ``start + N_CYCLES``, in the same run, at the same point of the cycle.
When the count exceeds the caller's slack, a second run under :mod:`tracemalloc` (filtered to
the project's code) names the lines that kept memory.

Usage: ``python -m tests.alloc_probe sim|umac START SLACK RECORD_DIR [SETTING ...]``; prints one
JSON object: ``grown`` (blocks), ``cycles``, ``hal_info``, ``where`` (only past the slack).
"""

from __future__ import annotations

import json
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

N_CYCLES = 10_000          # cycles between the two samples
CLOCK_CALLS_PER_CYCLE = 4  # fast mode: start, after read, after step, after write
ROOT = Path(__file__).resolve().parents[1]
PROJECT = [str(ROOT / d / "*") for d in ("rtctl", "hal", "sim_hal")]


class Probe:
    """The loop's clock (:func:`time.monotonic_ns`); at two cycle starts it calls ``sample``."""

    def __init__(self, sample, start: int):
        self.sample = sample
        self.calls = 0
        self.first = 1 + CLOCK_CALLS_PER_CYCLE * start
        self.last = 1 + CLOCK_CALLS_PER_CYCLE * (start + N_CYCLES)
        self.taken = [None, None]      # filled in place: the probe itself keeps nothing

    def __call__(self) -> int:
        k = self.calls
        self.calls = k + 1
        if k == self.first:
            self.taken[0] = self.sample()
        elif k == self.last:
            self.taken[1] = self.sample()
        return time.monotonic_ns()


def run_once(hal: str, start: int, settings: list[str], record: Path, sample):
    """One fast run, long enough for both samples; checks the probe's arithmetic."""
    from rtctl.config.loader import load_default
    from rtctl.runtime.runner import run
    cfg = load_default(settings)
    rate = float(cfg["loop"]["rate_hz"])
    probe = Probe(sample, start)
    res = run(cfg, hal=hal, mode="fast", duration=(start + N_CYCLES + 500) / rate,
              record_path=record, clock=probe, signals=False, status=False)
    if res.exit_code != 0 or res.fault is not None:
        raise SystemExit(f"the run ended with exit code {res.exit_code}, fault {res.fault}")
    n = len(res.record)
    # one reading before the loop, four per cycle, one after
    if probe.calls != 2 + CLOCK_CALLS_PER_CYCLE * n or any(t is None for t in probe.taken):
        raise SystemExit(f"probe arithmetic: {probe.calls} clock readings for {n} cycles")
    return res, probe


def traced_growth(hal: str, start: int, settings: list[str], record: Path) -> str:
    """The lines of the project's code that kept memory between the two samples."""
    keep = [tracemalloc.Filter(True, p, all_frames=True) for p in PROJECT]
    drop = [tracemalloc.Filter(False, tracemalloc.__file__, all_frames=True),
            tracemalloc.Filter(False, __file__)]      # the probe's own (most recent frame)

    def sample():
        return tracemalloc.take_snapshot().filter_traces(keep).filter_traces(drop)
    tracemalloc.start(4)
    try:
        _, probe = run_once(hal, start, settings, record, sample)
    finally:
        tracemalloc.stop()
    first, last = probe.taken
    grown = [s for s in last.compare_to(first, "traceback") if s.count_diff > 0]
    return "\n".join(f"{s.count_diff:+d} blocks {s.size_diff:+d} B at "
                     + " <- ".join(f"{Path(f.filename).name}:{f.lineno}" for f in reversed(s.traceback))
                     for s in grown[:8]) or "(no traced growth in rtctl/, hal/, sim_hal/)"


def main(argv: list[str]) -> int:
    hal, start, slack, rec_dir, settings = argv[0], int(argv[1]), int(argv[2]), Path(argv[3]), argv[4:]
    blocks = np.zeros(2, dtype=np.int64)   # the count goes into a preallocated array: the
    at = np.zeros(1, dtype=np.int64)       # sample keeps no int object alive

    def sample() -> bool:
        blocks[at[0]] = sys.getallocatedblocks()
        at[0] = 1
        return True
    res, _ = run_once(hal, start, settings, rec_dir / "alloc.npz", sample)
    out = {"grown": int(blocks[1] - blocks[0]), "cycles": len(res.record),
           "hal_info": res.record.meta.get("hal_info", {})}
    if out["grown"] > slack:
        out["where"] = traced_growth(hal, start, settings, rec_dir / "traced.npz")
    print(json.dumps(out, default=str))
    return 0


def measure(hal: str, start: int, slack: int, rec_dir: Path, settings: list[str]) -> dict:
    """Run the probe in a child interpreter and return its JSON (called by the tests)."""
    import subprocess
    proc = subprocess.run([sys.executable, "-m", "tests.alloc_probe", hal, str(start), str(slack),
                           str(rec_dir), *settings], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
