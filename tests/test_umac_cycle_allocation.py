"""The per-cycle path of the UMAC backend keeps no memory in steady state, within one real run.

:func:`rtctl.runtime.runner.run` drives the real loop (core, supervisor, telemetry row) with
:class:`hal.umac.backend.UmacHardware` against the card emulator in its own process, its servo
clock in lockstep (one host period of card time per cycle line), the loop in fast mode. The
probe of :mod:`tests.alloc_probe`, in a child interpreter of its own, counts the interpreter's allocated blocks at cycle ``START`` and at
cycle ``START + N_CYCLES``. Each cycle: the line packed into its preallocated request, one
``send``, one receive into the preallocated buffer (or, polled, both in one compiled call:
``hal.umac.receive_spin_us``), the reply parsed in place by the kernel, the checks, the
control step, the supervisor, the telemetry row. Both receive modes are measured.

The allowed slack, from the design: everything a cycle keeps from one cycle to the next is a
slot that is overwritten (the heartbeat, the servo counter and its unwrapped count, the time of
the last confirmed exchange, the link's counters: each an int replaced by another, one block
for one block) or an array element; every other object (the ints of the
deadline's arithmetic, floats) dies within the cycle. So the design's count is 0,
and a block kept per cycle shows as 10^4. The only difference left between two samples at the
same point of two identical cycles is the occupancy of the interpreter's free lists (floats,
tuples) and of pymalloc's partially used pools, which hold what the last few cycles released:
a reply that arrives in two segments takes the general path once (a list, a Reply, a tuple of
lines: about six blocks, released again) and can leave such blocks cached at one sample and
not at the other. Two such events between the samples bound it at 12 blocks, three orders of
magnitude below a per-cycle leak.

Counts, not times: part of the default run (about 17 s: 2 x 10,500 loopback exchanges).
"""

from __future__ import annotations

import pytest

from rtctl.config.loader import load_default
from sim_hal.emulator_process import start_emulator_process
from tests.alloc_probe import N_CYCLES, measure

START = 500                # the first sample (past the start-up exchanges and the first cycles)

SLACK_BLOCKS = 12
RATE_HZ = 100
BASE = [f"loop.rate_hz={RATE_HZ}", "loop.mode=fast", "controller.type=pd_gravity",
        "trajectory.kind=circle", "trajectory.radius=0.0", "trajectory.frequency=0.0",
        "controller.gains.kp=[20000.0, 20000.0, 200.0]",
        "controller.gains.kd=[800.0, 800.0, 8.0]",
        "supervisor.following_error_max=[0.03, 0.03, 0.2]", "telemetry.csv=false",
        # a 1 s reply deadline (100 periods of 10 ms) against loopback replies of ~0.3 ms: a
        # 100 ms one was missed once under .ci/stress, the emulator starved by busy cores; a
        # heartbeat timeout of 4.4 s of card time (card time runs one period per line, so no
        # stall can reach it). The loop runs in fast mode: the rate sets card time, not wall time
        "hal.umac.exchange_timeout_fraction=100", "hal.umac.heartbeat.timeout_servo_cycles=10000",
        "gain_check.enabled=false"]


@pytest.fixture(scope="module")
def emu():
    handle = start_emulator_process(load_default(BASE), port=0, lockstep_s=1.0 / RATE_HZ)
    yield handle
    handle.stop()


@pytest.mark.parametrize("spin_us", [0.0, 2000.0], ids=["block", "poll"])
def test_umac_cycle_keeps_no_blocks_over_10k_cycles(emu, tmp_path, spin_us):
    emu.reset(lockstep_s=1.0 / RATE_HZ)
    out = measure("umac", START, SLACK_BLOCKS, tmp_path, [*BASE, f"hal.umac.port={emu.port}",
                                                          f"hal.umac.receive_spin_us={spin_us}"])
    # the cycles measured ran the compiled path (a run that fell back to the general parser
    # every cycle would measure something else)
    hal_info = out["hal_info"]
    assert hal_info["cycles"] >= START + N_CYCLES, hal_info
    assert hal_info["general_replies"] <= 0.01 * hal_info["cycles"], hal_info
    assert out["grown"] <= SLACK_BLOCKS, (
        f"{out['grown']} blocks kept over {N_CYCLES} cycles of the UMAC loop "
        f"(allowed: {SLACK_BLOCKS}); link {hal_info.get('link')}\n{out.get('where')}")
