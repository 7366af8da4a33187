"""The fault matrix on the simulated machine: every fault ends in a safe stop, nothing is lost.

Each test injects one fault (through ``sim_hal.SimFaults``, a limit set below what the run
reaches, an injected clock, a raising backend, or a signal) into a short run and checks:

* the right fault (source and status names) trips within two cycles of the first cycle whose
  data shows it (for limits: the first cycle of an identical fault-free twin run that crosses
  the limit; the rows before the trip equal the twin's rows bit for bit);
* the output written from the fault cycle on is zero and the stop state is STOPPED; the backend
  is left deactivated with zero force applied;
* the record read back from disk holds every cycle up to the fault (no gap, grid increasing,
  last row at or after the fault cycle) and carries the fault;
* the log names the cause (``safe_stop`` event with the fault message);
* the exit code is 1 for a fault (``RunResult.exit_code`` and, in subprocess runs, the CLI's).

SIGINT / SIGTERM are operator stops: exit code 0, the stop reason names the signal, the output
goes to zero through the safe stop (see docs/safety.md).
"""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest

from hal.interface import (HAL_AMP_FAULT, HAL_BAD_VALUE, HAL_DEVICE_ERROR, HAL_IO_ERROR,
                           HAL_PROTOCOL, HAL_TIMEOUT, HalState, hal_status_names)
from rtctl.config.loader import load_default
from rtctl.runtime.supervisor import RAMPING, RUNNING, STOPPED
from sim_hal.backend import SimFaults, SimHardware
from tests.faults import (REPEATS, SubprocessRun, WriteHook, assert_record_intact, assert_safe_stop,
                          assert_signal_stop, events, run_captured, wait_until)

DURATION_S = 0.6          # 1200 cycles at the default 2 kHz, fast mode
BASE = ["loop.mode=fast", "loop.realtime.gc=none", "telemetry.csv=false"]


def cfg_with(*overrides):
    return load_default([*BASE, *overrides])


class Backends:
    """Collect every SimHardware configured during a run (to check its final state)."""

    def __init__(self, monkeypatch) -> None:
        self.made: list[SimHardware] = []
        orig = SimHardware.configure
        made = self.made

        def configure(hw):
            made.append(hw)
            return orig(hw)
        monkeypatch.setattr(SimHardware, "configure", configure)

    def assert_stopped(self) -> None:
        assert self.made, "no backend was configured"
        hw = self.made[-1]
        assert hw.state == HalState.FINALIZED
        assert np.all(hw.applied == 0.0), hw.applied


@pytest.fixture
def backends(monkeypatch):
    return Backends(monkeypatch)


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    """The fault-free run every limit test is compared with (same config, same seed)."""
    out = run_captured(cfg_with(), tmp_path_factory.mktemp("twin") / "twin.npz",
                       duration=DURATION_S)
    assert out.error is None and out.result.exit_code == 0 and out.fault is None
    assert len(out.record) == int(DURATION_S * 2000)
    return out.record


def first_row(mask) -> int:
    idx = np.nonzero(mask)[0]
    assert idx.size, "the twin run never shows the condition"
    return int(idx[0])


def assert_fault_exit(out) -> None:
    assert out.error is None, repr(out.error)
    assert out.result.exit_code == 1
    assert out.result.record_path == out.path and out.record.complete
    assert not out.path.with_suffix(".partial").exists()


def assert_equal_to_twin_before(out, twin, row) -> None:
    """The rows before the trip are the fault-free twin's rows (timings excluded)."""
    skip = {"lateness_ns", "read_ns", "compute_ns", "write_ns", "wake_late_ns", "start_ns"}
    for col in out.record.columns:
        if col not in skip:
            np.testing.assert_array_equal(out.record[col][:row], twin[col][:row], err_msg=col)


# ----------------------------------------------------------------------------- measurement faults
@pytest.mark.parametrize("slider", [1, 2, 4])
def test_encoder_jump_trips_the_encoder_consistency_check(tmp_path, backends, slider):
    k = 300
    out = run_captured(cfg_with(), tmp_path / "r.npz", duration=DURATION_S,
                       faults=SimFaults(jump_slider=slider, jump_cycle=k, jump_m=2e-3))
    limit = load_default()["supervisor"]["encoder_residual_max"]
    shows = first_row(out.record["fk_res_m"] > limit)
    assert shows == k
    assert_safe_stop(out, source="core", names=["encoder_fault"], detected_at=shows)
    assert_fault_exit(out)
    backends.assert_stopped()
    assert "encoder_fault" in events(out.logs, "safe_stop")[-1]["fault"]


def test_slider3_encoder_fault_is_invisible_to_the_residual_but_a_step_trips_velocity(tmp_path):
    """The redundancy has one dimension and its direction (the left null vector of J) has no
    slider-3 component at any pose: slider 3 alone fixes beta. An offset of encoder 3 is
    therefore invisible to the consistency residual; a step is caught by the velocity limit,
    a slow drift would not be (docs/safety.md)."""
    from rtctl.config.build import build_core_arrays
    from rtctl.model.kinematics import jacobian_checked
    model = build_core_arrays(load_default()).model
    for pose in ([0.0, 0.0, 0.0], [0.05, 0.03, 0.2], [-0.08, -0.05, -0.3]):
        u = np.linalg.svd(jacobian_checked(model, np.array(pose)))[0]
        assert abs(u[2, 3]) < 1e-9 and np.min(np.abs(u[[0, 1, 3], 3])) > 0.3
    k = 300
    out = run_captured(cfg_with(), tmp_path / "r.npz", duration=DURATION_S,
                       faults=SimFaults(jump_slider=3, jump_cycle=k, jump_m=2e-3))
    limit = load_default()["supervisor"]["encoder_residual_max"]
    assert np.all(out.record["fk_res_m"] < 1e-3 * limit)
    assert_safe_stop(out, source="core", names=["velocity_limit"], detected_at=k)
    assert "encoder_fault" not in out.fault.names


def test_nan_measurement_trips_nonfinite_in_its_cycle(tmp_path, backends):
    k = 250
    out = run_captured(cfg_with(), tmp_path / "r.npz", duration=DURATION_S,
                       faults=SimFaults(nan_slider=2, nan_cycle=k))
    shows = first_row(~np.isfinite(out.record["z2_fb_m"]))
    assert shows == k
    assert_safe_stop(out, source="core", names=["nonfinite"], detected_at=shows)
    assert_fault_exit(out)
    backends.assert_stopped()


@pytest.mark.parametrize("status", [HAL_IO_ERROR, HAL_TIMEOUT, HAL_PROTOCOL, HAL_DEVICE_ERROR,
                                    HAL_AMP_FAULT, HAL_BAD_VALUE])
def test_hal_fault_on_read_trips_in_its_cycle(tmp_path, backends, status):
    k = 200
    out = run_captured(cfg_with(), tmp_path / "r.npz", duration=DURATION_S,
                       faults=SimFaults(hal_fault_cycle=k, hal_fault_status=status))
    shows = first_row(out.record["hal_read_status"] != 0)
    assert shows == k
    assert_safe_stop(out, source="hal", names=hal_status_names(status), detected_at=shows)
    assert_fault_exit(out)
    backends.assert_stopped()
    assert backends.made[-1].error.startswith("injected HAL fault")


def test_safe_stop_log_names_the_backends_latched_reason(tmp_path):
    """The log must say why the HAL failed (the backend's latched ``error``), not only the
    status class (``hal trip: io_error``): the reason is in the record, it belongs in the log."""
    out = run_captured(cfg_with(), tmp_path / "r.npz", duration=DURATION_S,
                       faults=SimFaults(hal_fault_cycle=100, hal_fault_status=HAL_IO_ERROR))
    reason = out.record.meta["hal_info"]["error"]
    assert reason.startswith("injected HAL fault at cycle 100")
    assert reason in repr(out.logs), "the backend's reason is not in the log"


def test_stale_reads_beyond_the_allowed_count_trip(tmp_path, backends):
    k, allowed = 200, 3
    out = run_captured(cfg_with(f"supervisor.hal_stale_max_cycles={allowed}"), tmp_path / "r.npz",
                       duration=DURATION_S, faults=SimFaults(stale_cycle=k, stale_cycles=50))
    shows = first_row(out.record["hal_read_status"] != 0)
    assert shows == k
    assert_safe_stop(out, source="hal_stale", names=["stale"], detected_at=k + allowed,
                     within=0)
    assert_fault_exit(out)
    backends.assert_stopped()


def test_stale_reads_within_the_allowed_count_do_not_trip(tmp_path):
    out = run_captured(cfg_with("supervisor.hal_stale_max_cycles=3"), tmp_path / "r.npz",
                       duration=DURATION_S, faults=SimFaults(stale_cycle=200, stale_cycles=3))
    assert out.fault is None and out.result.exit_code == 0
    assert np.count_nonzero(out.record["hal_read_status"]) == 3
    assert_record_intact(out.record)


# ----------------------------------------------------------------------------- limits
LIMITS = {
    # name: (overrides, trip names, twin condition)
    # (the bounded allocation keeps |F| <= allocation.force_max <= supervisor.force_trip: the
    # force trip guards the unbounded one, and its twin runs that allocation too)
    "force": (["supervisor.force_trip=[400.0, 400.0, 400.0, 400.0]", "allocation.kind=min_norm"],
              ["force_limit"],
              lambda r: np.max(np.abs(r.cols("F", "_ctrl_n")), axis=1) > 400.0),
    "velocity": (["supervisor.velocity_max=[0.2, 0.2, 5.0]"], ["velocity_limit"],
                 lambda r: np.maximum(np.abs(r["qdot_y_m_s"]), np.abs(r["qdot_z_m_s"])) > 0.2),
}


@pytest.mark.parametrize("name", sorted(LIMITS))
def test_limit_trips_in_the_first_cycle_beyond_it(tmp_path, backends, twin, name):
    overrides, names, crosses = LIMITS[name]
    if "allocation.kind=min_norm" in overrides:
        twin = run_captured(cfg_with("allocation.kind=min_norm"), tmp_path / "twin.npz",
                            duration=DURATION_S).record
    shows = first_row(crosses(twin))
    assert 10 < shows < len(twin) - 10, f"the twin crosses the {name} limit at row {shows}"
    out = run_captured(cfg_with(*overrides), tmp_path / "r.npz", duration=DURATION_S)
    assert_safe_stop(out, source="core", names=names, detected_at=shows)
    assert_equal_to_twin_before(out, twin, shows)
    assert_fault_exit(out)
    backends.assert_stopped()


#: a constant disturbance the PD controller holds with a steady 5 mm offset in z
PUSH = ["trajectory.kind=hold", "controller.type=pd_gravity",
        "plant.disturbance.bias=[0.0, -2000.0, 0.0]"]
POSITION = ["supervisor.position_max=[0.13, 0.003, 0.5]"]


@pytest.fixture(scope="module")
def pushed_twin(tmp_path_factory):
    out = run_captured(cfg_with(*PUSH), tmp_path_factory.mktemp("push") / "twin.npz",
                       duration=DURATION_S)
    assert out.fault is None and len(out.record) == int(DURATION_S * 2000)
    return out.record


def test_workspace_position_limit_trips(tmp_path, backends, pushed_twin):
    shows = first_row(pushed_twin["q_z_m"] > 0.003)
    assert 10 < shows < 400
    out = run_captured(cfg_with(*PUSH, *POSITION), tmp_path / "r.npz", duration=DURATION_S)
    assert_safe_stop(out, source="core", names=["position_limit"], detected_at=shows)
    assert_equal_to_twin_before(out, pushed_twin, shows)
    assert_fault_exit(out)
    backends.assert_stopped()


def test_workspace_margin_trips_near_singular(tmp_path, backends, twin):
    margin = twin["margin"]
    level = float(0.5 * (margin[0] + margin.min()))
    shows = first_row(margin < level)
    out = run_captured(cfg_with(f"supervisor.margin_min={level!r}"), tmp_path / "r.npz",
                       duration=DURATION_S)
    assert_safe_stop(out, source="core", names=["near_singular"], detected_at=shows)
    assert_equal_to_twin_before(out, twin, shows)
    assert_fault_exit(out)
    backends.assert_stopped()


def test_following_error_trips(tmp_path, backends, twin):
    e = np.maximum(np.abs(twin["e_y_m"]), np.abs(twin["e_z_m"]))
    limit = float(0.5 * e.max())
    shows = first_row(e > limit)
    out = run_captured(cfg_with(f"supervisor.following_error_max=[{limit!r}, {limit!r}, 0.1]"),
                       tmp_path / "r.npz", duration=DURATION_S)
    assert_safe_stop(out, source="core", names=["following_error"], detected_at=shows)
    assert_equal_to_twin_before(out, twin, shows)
    assert_fault_exit(out)
    backends.assert_stopped()


def test_limit_trip_in_ramp_mode_ramps_to_zero_then_stops(tmp_path, backends, pushed_twin):
    shows = first_row(pushed_twin["q_z_m"] > 0.003)
    out = run_captured(cfg_with(*PUSH, *POSITION, "supervisor.stop.mode=ramp",
                                "supervisor.stop.ramp_time_s=0.01"), tmp_path / "r.npz",
                       duration=DURATION_S)
    assert_safe_stop(out, source="core", names=["position_limit"], detected_at=shows, ramp=True)
    rec = out.record
    state = rec["stop_state"]
    ramp = np.nonzero(state == RAMPING)[0]
    assert ramp.size >= 15 and ramp[0] == first_row(rec["cycle"] >= out.fault.cycle)
    f = np.abs(rec.cols("F", "_cmd_n"))
    f0 = np.abs(pushed_twin.cols("F", "_cmd_n")[ramp[0] - 1])
    assert np.all(f[ramp] <= f0 + 1e-9) and np.all(np.diff(f[ramp], axis=0) <= 1e-9)
    assert state[-1] == STOPPED and np.all(f[-1] == 0.0)
    backends.assert_stopped()


# ----------------------------------------------------------------------- timing and code faults
class SteppedClock:
    """A monotonic clock that advances 1 us per call; from sleep number ``late_from`` on,
    every ``every``-th sleep wakes ``late_ns`` after its target (the OS delaying the loop;
    the loop sleeps until ``deadline - spin_window``, so the lateness is ``late_ns - 300 us``)."""

    def __init__(self, late_from: int, late_ns: int, every: int = 1) -> None:
        self.t = 1_000_000_000
        self.sleeps = 0
        self.late_from, self.late_ns, self.every = late_from, late_ns, every

    def clock(self) -> int:
        self.t += 1000
        return self.t

    def sleep(self, s: float) -> None:
        self.t += int(s * 1e9)
        self.sleeps += 1
        if self.sleeps >= self.late_from and (self.sleeps - self.late_from) % self.every == 0:
            self.t += self.late_ns


def test_overrun_storm_trips_when_the_budget_is_spent(tmp_path, backends):
    period = 500_000
    clk = SteppedClock(late_from=300, late_ns=2 * period)
    out = run_captured(cfg_with("loop.mode=realtime", "loop.overrun.max_in_window=5",
                                "loop.overrun.window_cycles=100"), tmp_path / "r.npz",
                       duration=DURATION_S, clock=clk.clock, sleeper=clk.sleep)
    rec = out.record
    shows = first_row(rec["overruns_total"] >= 5)
    assert first_row(rec["overruns_total"] >= 1) >= 290
    assert_safe_stop(out, source="overrun", names=["overrun"], detected_at=int(rec["cycle"][shows]),
                     within=0)
    assert rec["missed_total"][-1] >= 5                      # the skipped cycles are counted
    assert_fault_exit(out)
    backends.assert_stopped()


def test_sparse_overruns_do_not_trip(tmp_path):
    period = 500_000
    clk = SteppedClock(late_from=100, late_ns=2 * period, every=150)
    out = run_captured(cfg_with("loop.mode=realtime", "loop.overrun.max_in_window=5",
                                "loop.overrun.window_cycles=100"), tmp_path / "r.npz",
                       duration=DURATION_S, clock=clk.clock, sleeper=clk.sleep)
    assert out.fault is None and out.result.exit_code == 0
    assert out.record["overruns_total"][-1] >= 5
    assert_record_intact(out.record)


def test_exception_in_the_cycle_safe_stops_and_keeps_every_row(tmp_path, backends):
    """An exception raised inside cycle k: the rows of cycles 0..k-1 are kept, the fault names
    the last completed cycle, the safe stop writes zero and the exception reaches the caller."""
    k = 100

    def boom(n):
        raise RuntimeError(f"injected failure in write {n}")

    with WriteHook(SimHardware, k, boom):
        out = run_captured(cfg_with(), tmp_path / "r.npz", duration=DURATION_S)
    assert isinstance(out.error, RuntimeError)
    fault = out.fault
    assert fault.source == "exception" and "RuntimeError" in fault.names
    rec = out.record
    assert rec.complete and len(rec) == k
    assert_record_intact(rec)
    np.testing.assert_array_equal(rec["cycle"], np.arange(k))
    assert fault.cycle == k - 1
    backends.assert_stopped()
    assert backends.made[-1].writes >= k + 1                 # the safe stop wrote zero
    log = events(out.logs, "safe_stop")[-1]
    assert "RuntimeError" in log["fault"] and "injected failure" in log["fault"]


# ----------------------------------------------------------------------------- signals
class _Ignore:
    """Catch a late SIGINT/SIGTERM (after run() restored the handlers) instead of dying."""

    def __enter__(self):
        self.old = {s: signal.signal(s, lambda *a: None) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, *exc):
        for s, h in self.old.items():
            signal.signal(s, h)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_in_process_at_random_points_stops_safely(tmp_path, backends, sig):
    rng = np.random.default_rng(int(sig))
    name = signal.Signals(sig).name
    for rep in range(4):
        at = int(rng.integers(50, 400))
        delay = float(rng.uniform(0.0, 0.002))
        timers: list[threading.Timer] = []

        def fire(n, delay=delay):
            t = threading.Timer(delay, os.kill, (os.getpid(), sig))
            timers.append(t)
            t.start()

        with _Ignore(), WriteHook(SimHardware, at, fire):
            out = run_captured(cfg_with(), tmp_path / f"s{rep}.npz", duration=2.0, signals=True)
            for t in timers:
                t.join()
        assert out.error is None and out.result.exit_code == 128 + sig, out.result.stop_reason
        assert out.fault is None and out.result.stop_reason == f"signal {name}"
        rec = out.record
        assert_record_intact(rec)
        assert at <= rec["cycle"][-1] < 3999                 # stopped early, after the signal
        assert rec.meta["loop"]["stop_reason"] == f"signal {name}"
        assert rec.meta["loop"]["cycles"] == len(rec)
        assert events(out.logs, "safe_stop")[-1]["reason"] == f"signal {name}"
        backends.assert_stopped()


def test_signal_with_ramp_mode_ramps_the_output_to_zero(tmp_path, backends):
    def fire(n):
        os.kill(os.getpid(), signal.SIGINT)

    with _Ignore(), WriteHook(SimHardware, 300, fire):
        out = run_captured(cfg_with("supervisor.stop.mode=ramp",
                                    "supervisor.stop.ramp_time_s=0.01"),
                           tmp_path / "r.npz", duration=2.0, signals=True)
    rec = out.record
    state = rec["stop_state"]
    assert out.result.stop_reason == "signal SIGINT" and out.result.exit_code == 128 + signal.SIGINT
    ramp = np.nonzero(state == RAMPING)[0]
    assert np.all(state[: ramp[0]] == RUNNING)
    # 0.01 s at 2 kHz: 20 ramp samples, the 21st cycle writes zero and stops
    assert ramp.size == 20 and np.array_equal(ramp, np.arange(ramp[0], ramp[0] + 20))
    fs = rec.cols("F", "_cmd_n")
    held = fs[ramp[0] - 1]
    assert np.all(np.abs(held) > 1.0), held                 # the plant is held: not vacuous
    np.testing.assert_array_equal(fs[ramp[0]], held)        # the ramp starts from the held force
    f = np.abs(fs)
    assert np.all(np.diff(f[ramp[0]:], axis=0) <= 1e-9)     # monotone down to the zero
    np.testing.assert_allclose(fs[ramp], held * (1 - np.arange(20)[:, None] / 20), rtol=1e-9)
    assert state[-1] == STOPPED and np.all(f[-1] == 0.0) and len(rec) == ramp[-1] + 2
    backends.assert_stopped()


SUB_SIM = ["run", "--hal", "sim", "--realtime", "--duration", "60", "--trajectory", "hold",
           "--set", "loop.overrun.max_in_window=2000", "--set", "hal.sim.pacing=lockstep"]


def _rows(path) -> int:
    """Rows of a (possibly running) record, 0 while it cannot be read yet."""
    from rtctl.runtime.telemetry import load_record
    try:
        return len(load_record(path))
    except (FileNotFoundError, ValueError, OSError):
        return 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT,
                                 signal.SIGTSTP])
def test_signal_to_a_cli_run_at_random_points_stops_safely(tmp_path, sig):
    """``rtctl run --realtime``, signalled at seeded random delays after the loop started."""
    from rtctl.runtime.telemetry import load_record
    from rtctl.runtime.telemetry import partial_dir_for
    rng = np.random.default_rng(100 + int(sig))
    name = signal.Signals(sig).name
    for rep in range(REPEATS):
        rec_path = tmp_path / f"sig{rep}.npz"
        run = SubprocessRun([*SUB_SIM, "--record", str(rec_path)], tmp_path, f"sig{rep}")
        try:
            assert run.wait_event("loop_start", 120.0), run.stderr()[-2000:]
            # the random point lies after the first recorded cycle (a loaded machine may take
            # long from the loop's start to its first row)
            assert wait_until(lambda: _rows(rec_path) > 0, 120.0), run.stderr()[-2000:]
            threading.Event().wait(float(rng.uniform(0.2, 0.6)))
            assert run.proc.poll() is None, run.stderr()[-2000:]
            partial = load_record(rec_path)                  # the run is visible while it runs
            run.signal(sig)
            code = run.wait(60.0)
        finally:
            run.kill()
        assert_signal_stop(run, code, sig)
        assert f"stop: signal {name}" in run.stdout()
        rec = load_record(rec_path)
        # every cycle the loop ran is recorded, at least every row visible before the signal
        assert rec.complete and len(rec) >= len(partial) and len(rec) == rec.meta["loop"]["cycles"]
        np.testing.assert_array_equal(rec.data[: len(partial)], partial.data)
        assert_record_intact(rec)
        assert rec.meta["loop"]["stop_reason"] == f"signal {name}" and rec.fault is None
        assert not partial_dir_for(rec_path).exists()           # finalised, nothing left over
        assert rec.meta["hal_info"]["state"] == "FINALIZED"
