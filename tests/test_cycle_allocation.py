"""The per-cycle path of the sim keeps no memory in steady state, within one real run.

:func:`rtctl.runtime.runner.run` builds and runs the real :class:`rtctl.runtime.loop.Loop` (core,
supervisor, telemetry on a memory-mapped record, :class:`sim_hal.backend.SimHardware`) in fast mode.
Its injected clock is the probe: in fast mode the loop reads the clock once before the first cycle
and four times per cycle (the cycle's start, after the read, after the step, after the write),
so clock reading ``1 + 4 k`` is the start of cycle ``k``. The probe counts the interpreter's
allocated blocks there at cycle ``START`` and at cycle ``START + N_CYCLES``, in the same run,
at the same point of the cycle: in steady state the difference is zero blocks (the Python
integers and floats a cycle creates are freed within it), within ``SLACK_BLOCKS``. On a
failure a second run does the same with :mod:`tracemalloc` snapshots filtered to the project's
code, to name the lines that keep memory.

Counts, not times: part of the default run.
"""

from __future__ import annotations

import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

from rtctl.config.loader import load_default

START = 2_000              # the first sample (past the warm-up of every path)
N_CYCLES = 10_000          # cycles between the two samples
CLOCK_CALLS_PER_CYCLE = 4  # fast mode: start, after read, after step, after write
# The count was 0 in all but one of about fifteen runs (that one's count was not kept); the
# interpreter's free lists (floats, tuples) can hold a block more or less at one sample than at
# the other. A block kept per cycle shows as 10^4 (a list appended per cycle: 30000).
SLACK_BLOCKS = 4
ROOT = Path(__file__).resolve().parents[1]
PROJECT = [str(ROOT / d / "*") for d in ("rtctl", "hal", "sim_hal")]


class _Probe:
    """The loop's clock (:func:`time.monotonic_ns`); at two cycle starts it calls ``sample``."""

    def __init__(self, sample):
        self.sample = sample
        self.calls = 0
        self.first = 1 + CLOCK_CALLS_PER_CYCLE * START
        self.last = 1 + CLOCK_CALLS_PER_CYCLE * (START + N_CYCLES)
        self.taken = [None, None]      # filled in place: the probe itself keeps nothing

    def __call__(self) -> int:
        k = self.calls
        self.calls = k + 1
        if k == self.first:
            self.taken[0] = self.sample()
        elif k == self.last:
            self.taken[1] = self.sample()
        return time.monotonic_ns()


def _run(probe, tmp_path):
    """One fast run of the default configuration, long enough for both samples."""
    from rtctl.runtime.runner import run
    cfg = load_default()
    rate = float(cfg["loop"]["rate_hz"])
    res = run(cfg, hal="sim", mode="fast", duration=(START + N_CYCLES + 500) / rate,
              record_path=tmp_path / "alloc.npz", clock=probe, signals=False, status=False)
    assert res.exit_code == 0 and res.fault is None, res.fault
    n = len(res.record)
    # the probe's arithmetic holds: one reading before the loop, four per cycle, one after
    assert probe.calls == 2 + CLOCK_CALLS_PER_CYCLE * n, (probe.calls, n)
    assert all(t is not None for t in probe.taken)
    return res


def _traced_growth(tmp_path) -> str:
    """The lines of the project's code that kept memory between the two samples (a second run
    under :mod:`tracemalloc`, for the failure message)."""
    keep = [tracemalloc.Filter(True, p, all_frames=True) for p in PROJECT]
    drop = [tracemalloc.Filter(False, tracemalloc.__file__, all_frames=True),
            tracemalloc.Filter(False, __file__)]      # the probe's own (most recent frame)

    def sample():
        return tracemalloc.take_snapshot().filter_traces(keep).filter_traces(drop)
    probe = _Probe(sample)
    tracemalloc.start(4)
    try:
        _run(probe, tmp_path)
    finally:
        tracemalloc.stop()
    first, last = probe.taken
    grown = [s for s in last.compare_to(first, "traceback") if s.count_diff > 0]
    return "\n".join(f"{s.count_diff:+d} blocks {s.size_diff:+d} B at "
                     + " <- ".join(f"{Path(f.filename).name}:{f.lineno}" for f in reversed(s.traceback))
                     for s in grown[:8]) or "(no traced growth in rtctl/, hal/, sim_hal/)"


def test_sim_cycle_keeps_no_blocks_over_10k_cycles(tmp_path):
    blocks = np.zeros(2, dtype=np.int64)   # the count goes into a preallocated array: the
    at = np.zeros(1, dtype=np.int64)       # sample keeps no int object alive

    def sample() -> bool:
        blocks[at[0]] = sys.getallocatedblocks()
        at[0] = 1
        return True
    _run(_Probe(sample), tmp_path)
    grown = int(blocks[1] - blocks[0])
    if grown > SLACK_BLOCKS:
        where = _traced_growth(tmp_path)
        raise AssertionError(f"{grown} blocks kept over {N_CYCLES} cycles of the sim loop "
                             f"(allowed: {SLACK_BLOCKS}):\n{where}")
