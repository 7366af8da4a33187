"""The per-cycle path of the sim keeps no memory in steady state, within one real run.

:func:`rtctl.runtime.runner.run` builds and runs the real :class:`rtctl.runtime.loop.Loop` (core,
supervisor, telemetry on a memory-mapped record, :class:`sim_hal.backend.SimHardware`) in fast
mode, in a child interpreter (:mod:`tests.alloc_probe`: the count covers every thread of a
process, and the test process may run other threads). The probe counts the interpreter's allocated blocks at
cycle ``START`` and at cycle ``START + 10^4``: in steady state the difference is zero blocks
(the Python integers and floats a cycle creates are freed within it), within ``SLACK_BLOCKS``.
On a failure the child runs again under :mod:`tracemalloc` to name the lines that keep memory.

Counts, not times: part of the default run.
"""

from __future__ import annotations

from tests.alloc_probe import N_CYCLES, measure

START = 2_000              # the first sample (past the warm-up of every path)
# The count was 0 in all but one of about fifteen runs (that one's count was not kept); the
# interpreter's free lists (floats, tuples) can hold a block more or less at one sample than at
# the other. A block kept per cycle shows as 10^4 (a list appended per cycle: 30000).
SLACK_BLOCKS = 4


def test_sim_cycle_keeps_no_blocks_over_10k_cycles(tmp_path):
    out = measure("sim", START, SLACK_BLOCKS, tmp_path, [])
    assert out["cycles"] >= START + N_CYCLES, out
    assert out["grown"] <= SLACK_BLOCKS, (
        f"{out['grown']} blocks kept over {N_CYCLES} cycles of the sim loop "
        f"(allowed: {SLACK_BLOCKS}):\n{out.get('where')}")
