"""The per-cycle path keeps no memory in steady state: the real loop on the UMAC backend.

The real :class:`rtctl.loop.Loop` (fast mode) runs the real core, supervisor and telemetry
(built as :mod:`rtctl.runner` builds them) over :class:`hal.umac.UmacHardware` against the
card emulator on loopback (its threads in this process). After a warm-up run, ``N_CYCLES`` further cycles must leave the number of allocated
blocks (``sys.getallocatedblocks``) and the memory traced by :mod:`tracemalloc` where they were,
within a small constant that does not grow with the number of cycles (the loop's own start
and end: its locals, the stop request's strings). Counts, not times: part of the default run.
"""

from __future__ import annotations

import gc
import sys
import tracemalloc

import numpy as np
from rtctl import layout as L

N_CYCLES = 10_000
MAX_BLOCKS = 64            # blocks a run's start and stop may leave (independent of N_CYCLES)
MAX_TRACED_BYTES = 16 * 1024


def _loop(core, hal, cfg, arrays, n: int):
    """A new loop of ``n`` cycles, the core's reference started again from the present pose."""
    from rtctl.loop import Loop
    from rtctl.runner import start_pose
    zs = np.zeros(4)
    hal.read(0, zs)
    p0, _ = start_pose(core.model, zs, int(core.opts[L.OPT_FK_EXCLUDE]),
                       float(core.params[L.OFF_LIMITS + L.LIM_FK_TOL]))
    core.activate(p0, hal.measurement_delay_cycles * core.dt)
    if hal.state.name != "ACTIVE":
        hal.activate()
    from rtctl.supervisor import Supervisor
    from rtctl.telemetry import Telemetry
    sup = Supervisor.from_config(cfg, arrays.trip_mask, arrays.dt)
    tel = Telemetry(None, n + 500)
    loop = Loop(core, hal, sup, tel, rate_hz=arrays.rate_hz, mode="fast")
    loop.warm_up()
    loop.prime(zs)
    return loop


def _measure(make_loop) -> tuple[int, int, int]:
    """(blocks kept, traced bytes kept, cycles) of a run of N_CYCLES after a warm-up run."""
    warm = make_loop(2000)
    warm.run(2000)
    loop = make_loop(N_CYCLES)
    gc.collect()
    tracemalloc.start()
    try:
        gc.disable()
        blocks0 = sys.getallocatedblocks()
        traced0 = tracemalloc.get_traced_memory()[0]
        stats = loop.run(N_CYCLES)
        traced1 = tracemalloc.get_traced_memory()[0]
        blocks1 = sys.getallocatedblocks()
    finally:
        gc.enable()
        tracemalloc.stop()
    assert loop.sup.fault is None, loop.sup.fault
    return blocks1 - blocks0, traced1 - traced0, stats.cycles


def _start(core, hw, cfg):
    from rtctl.runner import start_pose
    zs = np.zeros(4)
    hw.read(0, zs)
    p0, _ = start_pose(core.model, zs, int(core.opts[L.OPT_FK_EXCLUDE]),
                       float(core.params[L.OFF_LIMITS + L.LIM_FK_TOL]))
    core.activate(p0, hw.measurement_delay_cycles * core.dt)
    hw.activate()


def test_umac_cycle_keeps_no_memory():
    from hal.umac.backend import UmacHardware
    from rtctl.config import load_default
    from rtctl.config.build import build_core_arrays
    from rtctl.core import Core, LeadIn
    from sim_hal.emulator import Emulator
    sets = ["trajectory.kind=hold", "hal.umac.heartbeat.timeout_servo_cycles=4000",
            "hal.umac.exchange_timeout_fraction=100", "loop.rate_hz=250"]
    emu = Emulator(load_default(sets), host="127.0.0.1", port=0)
    port = emu.start()
    try:
        cfg = load_default(sets + ["hal.umac.host=127.0.0.1", f"hal.umac.port={port}"])
        arrays = build_core_arrays(cfg)
        core = Core(arrays, LeadIn.from_config(cfg))
        hw = UmacHardware.from_config(cfg, arrays.model, arrays.dt)
        hw.configure()
        core.warm_up()
        _start(core, hw, cfg)
        try:
            blocks, traced, cycles = _measure(lambda n: _loop(core, hw, cfg, arrays, n))
        finally:
            hw.close()
    finally:
        emu.stop()
    assert cycles >= N_CYCLES
    # (the emulator's threads run in this process: their allocations are counted too)
    assert blocks <= MAX_BLOCKS, f"{blocks} blocks kept over {N_CYCLES} cycles"
    assert traced <= MAX_TRACED_BYTES, f"{traced} bytes kept over {N_CYCLES} cycles"
