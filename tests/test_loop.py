"""The fixed-rate loop on an injected clock: deadlines, hybrid wait, skip-ahead, storms, stops.

The core and the HAL are small fakes here (the loop's logic is what is under test); the loop
with the real core and the simulated plant is exercised in test_supervisor and test_run_cli.
"""

from __future__ import annotations

import os
import signal
import tracemalloc

import numpy as np
import pytest

from hal.interface import HAL_IO_ERROR, HAL_OK, HalState
from rtctl.model import layout as L
from rtctl.runtime.loop import Loop
from rtctl.runtime.supervisor import STOPPED, Supervisor
from rtctl.runtime.telemetry import Telemetry

RATE = 1000.0
P = 1_000_000          # period [ns] at RATE


class FakeClock:
    """Integer-ns clock: each read advances ``tick`` ns; the sleeper adds its time + oversleep."""

    def __init__(self, start=10**12, tick=100, oversleep=0):
        self.now = start
        self.tick = tick
        self.oversleep = oversleep
        self.sleeps = []

    def clock(self):
        self.now += self.tick
        return self.now

    def sleep(self, s):
        self.sleeps.append((self.now, s))
        self.now += int(s * 1e9) + self.oversleep


class FakeCore:
    """Constant forces; optional status per cycle and a hook run inside step (cost, signals)."""

    def __init__(self, forces=(10.0, 20.0, 30.0, 40.0), status=None, hook=None):
        self.out = np.zeros(L.OUT_SIZE)
        self.out[L.OUT_F:L.OUT_F + 4] = forces
        self.status = status or {}
        self.hook = hook
        self.calls = []
        self.k = 0

    def step(self, zs, t, dt):
        self.calls.append((t, dt))
        if self.hook is not None:
            self.hook(self.k)
        st = self.status.get(self.k, 0)
        self.k += 1
        return st


class FakeHal:
    state = HalState.ACTIVE

    def __init__(self, read_status=None, write_status=None):
        self.read_status = read_status or {}
        self.write_status = write_status or {}
        self.reads, self.writes = [], []

    def read(self, t_ns, out_zs):
        out_zs[:] = 0.1
        self.reads.append(t_ns)
        return self.read_status.get(len(self.reads) - 1, HAL_OK)

    def write(self, t_ns, forces):
        self.writes.append(forces.copy())
        return self.write_status.get(len(self.writes) - 1, HAL_OK)

    def deactivate(self):
        self.state = HalState.INACTIVE


def make_loop(core=None, hal=None, *, mode="realtime", clock=None, sup=None, n=200, **kw):
    core = core or FakeCore()
    hal = hal or FakeHal()
    sup = sup or Supervisor(L.ST_TRIP_DEFAULT, 1.0 / RATE)
    tel = Telemetry(None, n + 50)
    clock = clock or FakeClock()
    loop = Loop(core, hal, sup, tel, rate_hz=RATE, mode=mode, clock=clock.clock,
                sleeper=clock.sleep, **kw)
    loop.warm_up()
    return loop, core, hal, sup, tel, clock


def test_fast_mode_runs_every_cycle_on_the_virtual_grid():
    loop, core, hal, sup, tel, _ = make_loop(mode="fast")
    stats = loop.run(150)
    rec = tel.record()
    assert stats.cycles == 150 == len(rec) and stats.overruns == 0 and stats.missed == 0
    np.testing.assert_array_equal(rec["cycle"], np.arange(150))
    np.testing.assert_allclose(rec["t_s"], np.arange(150) / RATE, rtol=0, atol=1e-12)
    assert hal.reads == [k * P for k in range(150)]
    assert all(dt == pytest.approx(1.0 / RATE) for _, dt in core.calls)
    assert np.all(rec["lateness_ns"] == 0) and np.all(rec["compute_ns"] > 0)
    np.testing.assert_array_equal(rec.cols("F", "_cmd_n"), np.tile([10.0, 20, 30, 40], (150, 1)))
    assert stats.stop_reason == "end" and sup.fault is None


def test_realtime_deadlines_are_absolute_and_the_spin_absorbs_oversleep():
    clock = FakeClock(tick=200, oversleep=150_000)       # every sleep wakes 150 us late
    loop, core, hal, sup, tel, _ = make_loop(clock=clock, spin_window_ns=300_000)
    t_first = clock.now + clock.tick
    loop.run(100)
    rec = tel.record()
    # the grid does not drift: cycle k runs at t_first + (k + 1) P, whatever the sleeps did
    assert hal.reads == [t_first + (k + 1) * P for k in range(100)]
    late = rec["lateness_ns"]
    assert np.all(late >= 0) and np.all(late < 2 * clock.tick)
    # the wake-up is measured before the spin: it shows the 150 us the spin absorbed
    np.testing.assert_allclose(rec["wake_late_ns"], 150_000, rtol=0, atol=2 * clock.tick)
    np.testing.assert_allclose(np.diff(rec["start_ns"]), P, rtol=0, atol=2 * clock.tick)
    # every sleep was aimed at deadline - spin window
    for k, (now, s) in enumerate(clock.sleeps):
        assert now + s * 1e9 == pytest.approx(t_first + (k + 1) * P - 300_000, abs=1)


def test_overrun_skips_ahead_counts_missed_and_stretches_dt():
    clock = FakeClock(tick=100)

    def slow(k):
        if k == 5:
            clock.now += int(2.5 * P)                    # cycle 5 takes 2.5 periods
    loop, core, hal, sup, tel, _ = make_loop(FakeCore(hook=slow), clock=clock)
    stats = loop.run(20)
    rec = tel.record()
    cycles = rec["cycle"].astype(int).tolist()
    assert cycles[:7] == [0, 1, 2, 3, 4, 5, 7]            # grid point 6 skipped
    assert stats.overruns == 1 and stats.missed == 1 and sup.fault is None
    assert core.calls[6][1] == pytest.approx(2.0 / RATE)  # dt covers the gap
    assert rec["missed_total"][5] == 0 and rec["missed_total"][6] == 1
    # the cycle after the stall woke 1.5 periods after its sleep target (deadline - spin
    # window: the stall was 2.5 periods, it was due one period after the slow cycle) and ran
    # on grid point 7, half a period late; every other cycle woke and started on time
    late, wake = rec["lateness_ns"], rec["wake_late_ns"]
    assert wake[6] == pytest.approx(1.5 * P + 300_000, abs=20 * clock.tick)
    assert late[6] == pytest.approx(0.5 * P, abs=20 * clock.tick)
    others = np.r_[0:6, 7:len(rec)]
    assert np.all(late[others] < 20 * clock.tick) and np.all(wake[others] < 20 * clock.tick)
    assert rec["start_ns"][6] - rec["start_ns"][5] == pytest.approx(2.5 * P, abs=20 * clock.tick)


def test_overrun_storm_trips_a_safe_stop_with_zero_output():
    clock = FakeClock(tick=100)
    loop, core, hal, sup, tel, _ = make_loop(
        FakeCore(hook=lambda k: setattr(clock, "now", clock.now + int(2.5 * P))),
        clock=clock, overrun_max=5, overrun_window=100)
    stats = loop.run(200)
    assert sup.fault is not None and sup.fault.source == "overrun"
    assert stats.overruns == 5 and stats.cycles == 6       # 5th overrun at the 6th cycle
    np.testing.assert_array_equal(hal.writes[-1], 0.0)      # zero written in the trip cycle
    assert all(np.any(w != 0) for w in hal.writes[:-1])
    assert tel.record()["stop_state"][-1] == STOPPED
    assert "5 overruns" in sup.fault.message


def test_sparse_overruns_do_not_trip():
    clock = FakeClock(tick=100)

    def every_40(k):
        if k % 40 == 39:
            clock.now += int(2.5 * P)
    loop, core, hal, sup, tel, _ = make_loop(FakeCore(hook=every_40), clock=clock,
                                             overrun_max=3, overrun_window=60)
    stats = loop.run(200)
    assert stats.overruns >= 4 and sup.fault is None and stats.stop_reason == "end"


@pytest.mark.parametrize("k", [0, 7])
def test_core_trip_in_cycle_k_writes_zero_in_cycle_k(k):
    loop, core, hal, sup, tel, _ = make_loop(FakeCore(status={k: L.ST_FORCE_LIMIT}))
    loop.run(50)
    assert len(hal.writes) == k + 1
    np.testing.assert_array_equal(hal.writes[k], 0.0)
    assert sup.fault.source == "core" and sup.fault.names == ("force_limit",)
    assert sup.fault.cycle == k


def test_ignored_core_bits_do_not_trip():
    sup = Supervisor(L.ST_TRIP_DEFAULT & ~L.ST_FOLLOWING_ERROR, 1.0 / RATE)
    loop, core, hal, *_ = make_loop(FakeCore(status={3: L.ST_FOLLOWING_ERROR}), sup=sup)
    assert loop.run(30).cycles == 30 and sup.fault is None


def test_write_fault_zeroes_the_next_cycle():
    loop, core, hal, sup, tel, _ = make_loop(hal=FakeHal(write_status={4: HAL_IO_ERROR}))
    loop.run(50)
    assert len(hal.writes) == 6 and np.any(hal.writes[4] != 0)
    np.testing.assert_array_equal(hal.writes[5], 0.0)
    assert sup.fault.source == "hal" and "io_error" in sup.fault.names


def test_ramp_mode_ramps_the_last_forces_to_zero():
    sup = Supervisor(L.ST_TRIP_DEFAULT, 1.0 / RATE, stop_mode="ramp", ramp_time_s=10.0 / RATE)
    loop, core, hal, *_ = make_loop(FakeCore(status={20: L.ST_POSITION_LIMIT}), sup=sup)
    loop.run(100)
    f1 = np.array([w[0] for w in hal.writes[20:]])
    np.testing.assert_allclose(f1[:-1], 10.0 * (1 - np.arange(len(f1) - 1) / 10.0), atol=1e-9)
    assert f1[-1] == 0.0 and len(f1) == 11


def _assert_ramp_from_held(hal, tel, held, ramp_cycles):
    """The writes from the first RAMPING row on: the first equals the held force, |F| falls
    monotonically and is zero after ``ramp_cycles`` periods, then the loop stops."""
    from rtctl.runtime.supervisor import RAMPING
    state = tel.rows()[:, tel_col("stop_state")]
    ramp = np.nonzero(state == RAMPING)[0]
    assert ramp.size == ramp_cycles, state
    w = np.array(hal.writes)
    np.testing.assert_array_equal(w[ramp[0]], held)
    np.testing.assert_array_equal(w[ramp[0] - 1], held)       # the last force before the stop
    mag = np.abs(w[ramp[0]:])
    assert np.all(np.diff(mag, axis=0) <= 1e-12) and np.all(mag[:-1, 3] > 0)
    np.testing.assert_array_equal(w[-1], 0.0)
    assert state[-1] == STOPPED and len(w) == ramp[-1] + 2
    np.testing.assert_allclose(w[ramp[0]:, 3], 40.0 * (1 - np.arange(len(w) - ramp[0]) / 10))


def tel_col(name):
    from rtctl.runtime.telemetry import COL
    return COL[name]


@pytest.mark.parametrize("how", ["request", "end"])
def test_every_ramp_stop_starts_from_the_held_force(how):
    """Operator stop and end of run: the ramp starts from the last forces written (non-zero),
    is monotone and reaches zero in ramp_time_s."""
    sup = Supervisor(L.ST_TRIP_DEFAULT, 1.0 / RATE, stop_mode="ramp", ramp_time_s=10.0 / RATE)
    holder = {}
    hook = (lambda k: k == 30 and holder["loop"].request_stop("operator")) if how == "request" \
        else None
    loop, core, hal, sup, tel, _ = make_loop(FakeCore(hook=hook), sup=sup)
    holder["loop"] = loop
    loop.run(100 if how == "request" else 40)
    _assert_ramp_from_held(hal, tel, [10.0, 20.0, 30.0, 40.0], 10)
    assert sup.fault is None and sup.stop_reason == ("operator" if how == "request" else "end")


def test_a_signal_stop_ramps_from_the_held_force():
    sup = Supervisor(L.ST_TRIP_DEFAULT, 1.0 / RATE, stop_mode="ramp", ramp_time_s=10.0 / RATE)
    holder = {}
    loop, core, hal, sup, tel, _ = make_loop(
        FakeCore(hook=lambda k: k == 12 and holder["loop"]._on_signal(signal.SIGTERM, None)),
        sup=sup)
    holder["loop"] = loop
    loop.run(100)
    _assert_ramp_from_held(hal, tel, [10.0, 20.0, 30.0, 40.0], 10)
    assert sup.stop_reason == "signal SIGTERM"


def test_nonfinite_trip_zeroes_at_once_even_in_ramp_mode():
    sup = Supervisor(L.ST_TRIP_DEFAULT, 1.0 / RATE, stop_mode="ramp", ramp_time_s=10.0 / RATE)
    loop, core, hal, *_ = make_loop(FakeCore(status={5: L.ST_NONFINITE}), sup=sup)
    loop.run(100)
    assert len(hal.writes) == 6
    np.testing.assert_array_equal(hal.writes[5], 0.0)


def test_stop_request_ends_at_the_next_cycle_boundary():
    holder = {}
    loop, core, hal, sup, tel, _ = make_loop(
        FakeCore(hook=lambda k: k == 9 and holder["loop"].request_stop("operator")))
    holder["loop"] = loop
    stats = loop.run(100)
    assert stats.cycles == 10 and stats.stop_reason == "operator" and sup.fault is None


def test_sigint_handler_only_sets_a_flag_and_is_restored():
    holder = {}
    loop, *_ = make_loop(
        FakeCore(hook=lambda k: k == 4 and os.kill(os.getpid(), signal.SIGINT)))
    holder["loop"] = loop
    before = signal.getsignal(signal.SIGINT)
    restore = loop.install_signal_handlers()
    try:
        stats = loop.run(100)
    finally:
        restore()
    assert signal.getsignal(signal.SIGINT) is before
    assert stats.cycles == 5 and stats.stop_reason == "signal SIGINT"


class QuietCore(FakeCore):
    def step(self, zs, t, dt):
        return 0


class QuietHal(FakeHal):
    def read(self, t_ns, out_zs):
        return HAL_OK

    def write(self, t_ns, forces):
        return HAL_OK


def test_the_cycle_does_not_accumulate_memory():
    loop, *_ = make_loop(QuietCore(), QuietHal(), mode="fast", n=20000)
    loop.run(200)                                        # first calls: caches, small ints
    loop2, *_ = make_loop(QuietCore(), QuietHal(), mode="fast", n=20000)
    tracemalloc.start()
    base = tracemalloc.take_snapshot()
    loop2.run(20000)
    grown = sum(s.size_diff for s in tracemalloc.take_snapshot().compare_to(base, "filename"))
    tracemalloc.stop()
    assert grown < 64 * 1024


def test_bad_arguments_raise_naming_the_argument():
    core, hal = FakeCore(), FakeHal()
    sup, tel = Supervisor(0, 1e-3), Telemetry(None, 4)
    for kw, match in (({"rate_hz": 0.0}, "rate_hz = 0.0"), ({"mode": "slow"}, "mode = 'slow'"),
                      ({"spin_window_ns": -1}, "spin_window_ns"),
                      ({"overrun_max": 0}, "overrun_max"), ({"overrun_window": 0},
                                                            "overrun_window")):
        args = {"rate_hz": RATE, **kw}
        with pytest.raises(ValueError, match=match):
            Loop(core, hal, sup, tel, **args)
    with pytest.raises(ValueError, match="n_cycles"):
        Loop(core, hal, sup, tel, rate_hz=RATE).run(0)


# ----------------------------------------------------------------------------- real-time set-up
def test_realtime_steps_report_failures_instead_of_raising_and_restore():
    import gc
    import sys
    from pathlib import Path

    from rtctl.runtime.realtime import RtSettings, apply_realtime
    slack_file = Path("/proc/self/timerslack_ns")
    slack0 = slack_file.read_text() if slack_file.exists() else None
    switch0 = sys.getswitchinterval()
    affinity0 = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    s = apply_realtime(RtSettings(fifo_priority=0, cpu=4096, mlockall=False, timer_slack_ns=1,
                                  gc="disable"))
    steps = {st.name: st for st in s.steps}
    try:
        assert set(steps) == {"kernel", "timer_slack", "sched_fifo", "cpu_affinity", "mlockall",
                              "switch_interval", "gc"}
        assert steps["sched_fifo"].ok and not steps["sched_fifo"].applied   # off
        if affinity0 is not None:
            assert not steps["cpu_affinity"].ok and "4096" in steps["cpu_affinity"].message
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        assert sys.getswitchinterval() == pytest.approx(0.0005)
        if slack0 is not None and steps["timer_slack"].applied:
            assert slack_file.read_text().strip() == "1"
    finally:
        s.restore()
        s.restore()                                  # idempotent
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert sys.getswitchinterval() == switch0
    if slack0 is not None:
        assert slack_file.read_text() == slack0
    if affinity0 is not None:
        assert os.sched_getaffinity(0) == affinity0
    assert all(isinstance(d["message"], str) for d in s.to_list())


def test_fast_mode_settings_skip_the_os_level_steps(default_config):
    from rtctl.runtime.realtime import RtSettings, apply_realtime
    st = RtSettings.from_config(default_config.loop.realtime, os_level=False)
    assert st.gc == default_config.loop.realtime.gc
    s = apply_realtime(st)
    s.restore()
    assert [x.name for x in s.steps] == ["kernel", "os_level", "gc"]
