"""The supervisor: latching, masks, stale counting, ramp, safe stop; and every trip provoked
in a closed-loop run (real core, simulated plant) ending with zero force within two cycles."""

from __future__ import annotations

import numpy as np
import pytest

from hal.interface import (HAL_IO_ERROR, HAL_NOT_ACTIVE, HAL_OK, HAL_STALE, HAL_TIMEOUT,
                           HalState)
from rtctl.model import layout as L
from rtctl.config.loader import load_default
from rtctl.runtime.runner import run
from rtctl.runtime.supervisor import RAMPING, RUNNING, STOPPED, Supervisor
from sim_hal.backend import SimFaults

DT = 5e-4


# ----------------------------------------------------------------------------- unit
def test_first_trip_is_latched_with_names_cycle_and_time():
    sup = Supervisor(L.ST_TRIP_DEFAULT, DT)
    assert sup.check(0, 0.0, L.ST_OK, HAL_OK) == RUNNING
    assert sup.check(1, DT, L.ST_FORCE_SATURATED, HAL_NOT_ACTIVE) == RUNNING   # not trip bits
    assert sup.check(7, 7 * DT, L.ST_FORCE_LIMIT | L.ST_VELOCITY_LIMIT, HAL_OK) == STOPPED
    f = sup.fault
    assert (f.source, f.cycle, f.t_s) == ("core", 7, pytest.approx(7 * DT))
    assert f.names == ("force_limit", "velocity_limit")
    assert "force_limit" in f.message and "cycle 7" in f.message
    sup.check(8, 8 * DT, L.ST_NONFINITE, HAL_IO_ERROR)
    assert sup.fault is f and sup.trips_after_latch == 2
    d = sup.summary()
    assert d["fault"]["names"] == ["force_limit", "velocity_limit"] and d["stop_reason"] == "fault"


def test_trip_mask_decides_which_core_bits_trip():
    sup = Supervisor(L.ST_TRIP_DEFAULT & ~L.ST_FOLLOWING_ERROR, DT)
    assert sup.check(0, 0.0, L.ST_FOLLOWING_ERROR, HAL_OK) == RUNNING and sup.fault is None
    assert sup.check(1, DT, L.ST_ENCODER_FAULT, HAL_OK) == STOPPED


def test_hal_fault_bits_trip_and_name_the_hal_status():
    sup = Supervisor(L.ST_TRIP_DEFAULT, DT)
    sup.check(3, 3 * DT, L.ST_OK, HAL_TIMEOUT)
    assert sup.fault.source == "hal" and sup.fault.names == ("timeout",)
    sup2 = Supervisor(L.ST_TRIP_DEFAULT, DT)
    assert sup2.check_write(4, 4 * DT, HAL_IO_ERROR) == STOPPED
    assert "on write" in sup2.fault.message


def test_stale_trips_only_after_more_than_the_allowed_consecutive_reads():
    sup = Supervisor(L.ST_TRIP_DEFAULT, DT, hal_stale_max_cycles=3)
    for k in range(3):
        assert sup.check(k, k * DT, L.ST_OK, HAL_STALE) == RUNNING
    assert sup.check(3, 3 * DT, L.ST_OK, HAL_OK) == RUNNING            # the count resets
    for k in range(4, 7):
        assert sup.check(k, k * DT, L.ST_OK, HAL_STALE) == RUNNING
    assert sup.check(7, 7 * DT, L.ST_OK, HAL_STALE) == STOPPED
    assert sup.fault.source == "hal_stale" and "4 consecutive" in sup.fault.message


def test_ramp_for_limit_trips_and_zero_for_measurement_faults():
    sup = Supervisor(L.ST_TRIP_DEFAULT, DT, stop_mode="ramp", ramp_time_s=4 * DT)
    assert sup.check(10, 10 * DT, L.ST_POSITION_LIMIT, HAL_OK) == RAMPING
    sup.hold_forces(np.array([100.0, -40.0, np.nan, 8.0]))
    out = np.zeros(4)
    seen = []
    for k in range(10, 16):
        seen.append((sup.stop_output(k * DT, out), out.copy()))
    np.testing.assert_allclose(seen[1][1], [75.0, -30.0, 0.0, 6.0])
    assert [s for s, _ in seen] == [RAMPING] * 4 + [STOPPED] * 2
    np.testing.assert_array_equal(seen[4][1], 0.0)
    # a HAL fault during the ramp zeroes at once
    sup2 = Supervisor(L.ST_TRIP_DEFAULT, DT, stop_mode="ramp", ramp_time_s=4 * DT)
    sup2.check(0, 0.0, L.ST_VELOCITY_LIMIT, HAL_OK)
    assert sup2.check(1, DT, L.ST_OK, HAL_IO_ERROR) == STOPPED
    for bits in (L.ST_NONFINITE, L.ST_ENCODER_FAULT):
        s = Supervisor(L.ST_TRIP_DEFAULT, DT, stop_mode="ramp", ramp_time_s=4 * DT)
        assert s.check(0, 0.0, bits, HAL_OK) == STOPPED


class RecordingHal:
    def __init__(self, fail_write=False):
        self.state = HalState.ACTIVE
        self.events = []
        self.fail_write = fail_write

    def write(self, t_ns, forces):
        self.events.append(("write", forces.copy()))
        if self.fail_write:
            raise OSError("link down")
        return HAL_OK

    def deactivate(self):
        self.events.append(("deactivate", None))
        self.state = HalState.INACTIVE
        self.stop_confirmed = True


def test_safe_stop_writes_one_zero_then_deactivates_and_never_raises():
    sup = Supervisor(L.ST_TRIP_DEFAULT, DT)
    hal = RecordingHal()
    assert sup.safe_stop(hal, 0) == [] and sup.stopped_cleanly
    assert [e for e, _ in hal.events] == ["write", "deactivate"]
    np.testing.assert_array_equal(hal.events[0][1], 0.0)
    assert sup.safe_stop(hal, 1) == []                 # idempotent: inactive, no second write
    assert [e for e, _ in hal.events] == ["write", "deactivate", "deactivate"]
    bad = RecordingHal(fail_write=True)
    problems = Supervisor(L.ST_TRIP_DEFAULT, DT).safe_stop(bad, 0)
    assert "link down" in problems[0] and bad.events[-1][0] == "deactivate"


class UnconfirmedHal(RecordingHal):
    def __init__(self, confirmed, reason=None):
        super().__init__()
        self.confirmed, self.reason = confirmed, reason

    def deactivate(self):
        super().deactivate()
        if self.confirmed is None:
            del self.stop_confirmed
        else:
            self.stop_confirmed, self.stop_unconfirmed_reason = self.confirmed, self.reason


@pytest.mark.parametrize("confirmed, reason, expect", [
    (False, "link gone, kill not acknowledged", "link gone, kill not acknowledged"),
    (False, None, "no reason given"),
    (None, None, "did not report"),
])
def test_an_unconfirmed_stop_is_not_clean_and_names_its_reason(confirmed, reason, expect):
    sup = Supervisor(L.ST_TRIP_DEFAULT, DT)
    problems = sup.safe_stop(UnconfirmedHal(confirmed, reason), 0)
    assert sup.stop_confirmed is False and not sup.stopped_cleanly
    assert expect in sup.stop_unconfirmed_reason and any(expect in p for p in problems)
    d = sup.summary()
    assert d["stop_confirmed"] is False and d["stopped_cleanly"] is False
    assert expect in d["stop_unconfirmed_reason"]
    ok = Supervisor(L.ST_TRIP_DEFAULT, DT)
    assert ok.safe_stop(UnconfirmedHal(True), 0) == [] and ok.stopped_cleanly
    assert ok.summary()["stop_confirmed"] is True


def test_bad_arguments_raise_naming_the_argument():
    for kw, match in (({"dt": 0.0}, "dt = 0.0"), ({"stop_mode": "brake"}, "stop_mode = 'brake'"),
                      ({"ramp_time_s": -1.0}, "ramp_time_s"),
                      ({"hal_stale_max_cycles": -1}, "hal_stale_max_cycles")):
        args = {"dt": DT, **kw}
        with pytest.raises(ValueError, match=match):
            Supervisor(L.ST_TRIP_DEFAULT, **args)


# ----------------------------------------------------------------------------- closed loop
def _trip_run(overrides, faults=None, duration=0.4, **kw):
    return run(load_default([*overrides, "telemetry.path=null"]), duration=duration, faults=faults,
               signals=False, **kw)


def _assert_safe_stop(res, source, name):
    rec = res.record
    assert res.exit_code == 1 and res.fault is not None, res.summary
    assert res.fault.source == source and name in res.fault.names, res.fault
    k = res.fault.cycle
    rows = np.nonzero(rec["cycle"] >= k)[0]
    assert 1 <= len(rows) <= 2                     # the trip cycle, at most one more
    f = rec.cols("F", "_cmd_n")
    assert np.all(f[rows[-1]] == 0.0)              # zero written no later than cycle k + 1
    assert np.any(f[: rows[0]] != 0.0) or rows[0] == 0
    assert rec["stop_state"][-1] == STOPPED
    assert res.record.meta["hal_info"]["state"] == "FINALIZED"


HEAVY_Y = ["trajectory.kind=hold", "controller.type=pd_gravity",
           "controller.gains.kp=[2.0e4, 4.0e5, 2.0e3]", "plant.disturbance.bias=[-1000, 0, 0]",
           "supervisor.position_max=[0.01, 0.12, 0.5]",
           "supervisor.following_error_max=[0.1, 0.1, 0.1]"]

CASES = {
    "force": (["supervisor.force_trip=[150, 150, 150, 150]", "allocation.kind=min_norm"], None,
              "core", "force_limit"),
    "position": (HEAVY_Y, None, "core", "position_limit"),
    "velocity": (["supervisor.velocity_max=[0.1, 0.1, 5.0]"], None, "core", "velocity_limit"),
    "following": (["supervisor.following_error_max=[0.00005, 0.00005, 0.1]"], None, "core",
                  "following_error"),
    "encoder": ([], SimFaults(jump_slider=1, jump_cycle=100, jump_m=2e-3), "core",
                "encoder_fault"),
    "nan": ([], SimFaults(nan_slider=2, nan_cycle=60), "core", "nonfinite"),
    "hal_fault": ([], SimFaults(hal_fault_cycle=40), "hal", "io_error"),
    "hal_stale": ([], SimFaults(stale_cycle=30, stale_cycles=10), "hal_stale", "stale"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_each_trip_ends_in_a_safe_stop_within_two_cycles(case):
    overrides, faults, source, name = CASES[case]
    _assert_safe_stop(_trip_run(overrides, faults), source, name)


def test_overrun_storm_from_a_slow_clock_trips_a_safe_stop():
    """Each clock read costs 0.4 periods: every cycle overruns, the 5th overrun trips."""
    state = {"now": 10**12}
    period = 500_000

    def clock():
        state["now"] += int(0.4 * period)
        return state["now"]

    def sleeper(s):
        state["now"] += int(s * 1e9)
    res = _trip_run(["loop.overrun.max_in_window=5"], mode="realtime", clock=clock,
                    sleeper=sleeper)
    _assert_safe_stop(res, "overrun", "overrun")
    assert res.stats.overruns == 5 and res.stats.missed >= 5


def test_ignored_bits_do_not_trip_and_a_clean_run_exits_zero():
    res = _trip_run(["supervisor.following_error_max=[0.00005, 0.00005, 0.1]",
                     "supervisor.ignore=[following_error]"], duration=0.2)
    assert res.exit_code == 0 and res.fault is None and res.stop_reason == "end"
    assert len(res.record) == 400
    assert "following_error" in res.summary["core_status_seen"]


def test_ramp_mode_trip_ramps_and_records_the_fault(tmp_path):
    res = run(load_default(["supervisor.velocity_max=[0.1, 0.1, 5.0]",
                            "supervisor.stop.mode=ramp", "supervisor.stop.ramp_time_s=0.005"]),
              duration=0.4, record_path=tmp_path / "ramp.npz", signals=False)
    rec = res.record
    k = int(np.nonzero(rec["cycle"] == res.fault.cycle)[0][0])
    f1 = rec["F1_cmd_n"][k - 1:]
    assert len(f1) == 1 + 10 + 1                    # 5 ms = 10 cycles of ramp, then zero
    assert np.all(np.abs(np.diff(np.abs(f1[1:]))) <= np.abs(f1[0]) / 10 + 1e-9)
    assert f1[-1] == 0.0
    from rtctl.runtime.telemetry import load_record
    saved = load_record(tmp_path / "ramp.npz")
    assert saved.fault["source"] == "core" and "velocity_limit" in saved.fault["names"]
    assert saved.meta["supervisor"]["stop_mode"] == "ramp"


def test_an_exception_in_the_loop_still_safe_stops_and_finalises(tmp_path, monkeypatch):
    from rtctl.control.core import Core
    from rtctl.runtime.telemetry import load_record
    original = Core.step
    calls = {"n": 0}

    def failing(self, zs, t, dt):
        calls["n"] += 1
        if calls["n"] == 51:                          # the warm-up call is the first
            raise RuntimeError("injected failure")
        return original(self, zs, t, dt)
    monkeypatch.setattr(Core, "step", failing)
    with pytest.raises(RuntimeError, match="injected failure"):
        run(load_default(), duration=0.2, record_path=tmp_path / "exc.npz", signals=False)
    rec = load_record(tmp_path / "exc.npz")
    assert rec.complete and len(rec) == 49
    assert rec.fault["source"] == "exception" and rec.fault["names"] == ["RuntimeError"]
    assert rec.fault["cycle"] == 48 and "injected failure" in rec.fault["message"]
    assert rec.meta["loop"]["cycles"] == 49
    assert rec.meta["hal_info"]["state"] == "FINALIZED" and rec.meta["stop_problems"] == []
