"""The safety chain of a run (docs/safety.md, "Runtime safety chain"): how the stop went is
recorded and sets the exit code, a run stops before any amplifier is enabled when a signal
arrives during start-up, corrupt-state trips cannot be ignored silently, the gain check covers
every delay the link accepts, the enable carries the hold forces, no GC collection runs inside
the loop."""

from __future__ import annotations

import gc
import json
import os
import signal

import numpy as np
import pytest

from rtctl.config.loader import load_default
from rtctl.runtime.runner import EXIT_STOP_UNCONFIRMED, run
from rtctl.runtime.telemetry import load_record
from sim_hal.backend import SimHardware

BASE = ["loop.mode=fast", "loop.realtime.gc=none", "telemetry.csv=false"]


def cfg_with(*overrides):
    return load_default([*BASE, *overrides])


# ----------------------------------------------------------------------------- item 3
def _unconfirmed_deactivate(monkeypatch):
    original = SimHardware.deactivate

    def deactivate(self):
        original(self)
        self.stop_confirmed = False
        self.stop_unconfirmed_reason = "link gone: the kill was not acknowledged"
    monkeypatch.setattr(SimHardware, "deactivate", deactivate)


def test_an_unconfirmed_stop_is_recorded_and_exits_3(tmp_path, monkeypatch):
    _unconfirmed_deactivate(monkeypatch)
    res = run(cfg_with(), duration=0.05, record_path=tmp_path / "u.npz", signals=False)
    assert res.exit_code == EXIT_STOP_UNCONFIRMED == 3
    assert res.fault is None and res.stop_confirmed is False
    assert "not acknowledged" in res.stop_unconfirmed_reason
    assert res.summary["stop"] == {"confirmed": False, "stopped_cleanly": False,
                                   "unconfirmed_reason": res.stop_unconfirmed_reason}
    assert any("stop unconfirmed" in p for p in res.stop_problems)
    rec = load_record(tmp_path / "u.npz")
    assert rec.meta["stop"]["confirmed"] is False
    assert rec.meta["supervisor"]["stopped_cleanly"] is False
    assert "not acknowledged" in rec.meta["supervisor"]["stop_unconfirmed_reason"]
    assert "safe stop: UNCONFIRMED: link gone" in res.table()


def test_a_confirmed_stop_is_recorded_as_such(tmp_path):
    res = run(cfg_with(), duration=0.05, record_path=tmp_path / "c.npz", signals=False)
    assert res.exit_code == 0 and res.stop_confirmed is True
    rec = load_record(tmp_path / "c.npz")
    assert rec.meta["stop"] == {"confirmed": True, "stopped_cleanly": True,
                                "unconfirmed_reason": None}
    assert "safe stop: confirmed" in res.table()


def test_the_cli_exits_3_on_an_unconfirmed_stop(tmp_path, monkeypatch, capsys):
    from rtctl.cli.main import main
    _unconfirmed_deactivate(monkeypatch)
    code = main(["run", "--hal", "sim", "--fast", "--duration", "0.05", "--record",
                 str(tmp_path / "cli.npz"), *sum((["--set", o] for o in BASE), [])])
    assert code == 3
    assert "UNCONFIRMED" in capsys.readouterr().out


# ----------------------------------------------------------------------------- item 9
class _CycleGarbage:
    """In every write of the loop, make reference cycles (tracked containers): with the
    collector enabled they set off generation-0 collections inside the loop."""

    def __init__(self, monkeypatch):
        from rtctl.runtime.loop import Loop
        self.collections_in_loop = 0
        self.enabled_in_loop: list[bool] = []
        self.enabled_after: bool | None = None
        orig_run, orig_write = Loop.run, SimHardware.write
        probe = self

        def on_gc(phase, info):  # noqa: ARG001 - gc.callbacks signature
            if phase == "start":
                probe.collections_in_loop += 1

        def run_(loop, n):
            gc.callbacks.append(on_gc)
            try:
                return orig_run(loop, n)
            finally:
                gc.callbacks.remove(on_gc)

        def write(hw, t_ns, forces):
            for _ in range(50):
                a: list = []
                a.append(a)
            if len(probe.enabled_in_loop) < 3:
                probe.enabled_in_loop.append(gc.isenabled())
            return orig_write(hw, t_ns, forces)
        monkeypatch.setattr(Loop, "run", run_)
        monkeypatch.setattr(SimHardware, "write", write)


def test_no_collection_runs_during_the_loop_and_the_gc_is_enabled_afterwards(tmp_path,
                                                                            monkeypatch):
    assert gc.isenabled()
    probe = _CycleGarbage(monkeypatch)
    res = run(cfg_with("loop.realtime.gc=disable"), duration=0.2,
              record_path=tmp_path / "gc.npz", signals=False)
    assert res.exit_code == 0 and len(res.record) == 400
    assert probe.enabled_in_loop == [False, False, False]
    assert probe.collections_in_loop == 0
    assert gc.isenabled() and gc.get_freeze_count() == 0
    steps = {s["name"]: s for s in res.realtime}
    assert steps["gc"]["applied"] and "disabled" in steps["gc"]["message"]


def test_the_gc_is_enabled_again_after_an_exception_in_the_loop(tmp_path, monkeypatch):
    from rtctl.control.core import Core
    original = Core.step
    calls = {"n": 0}

    def failing(self, zs, t, dt):
        calls["n"] += 1
        if calls["n"] == 20:
            assert not gc.isenabled()
            raise RuntimeError("injected")
        return original(self, zs, t, dt)
    monkeypatch.setattr(Core, "step", failing)
    with pytest.raises(RuntimeError, match="injected"):
        run(cfg_with("loop.realtime.gc=disable"), duration=0.2,
            record_path=tmp_path / "gx.npz", signals=False)
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_the_freeze_mode_leaves_the_collector_running_as_documented(tmp_path, monkeypatch):
    """The contrast that shows the probe can see collections: with gc = freeze they run."""
    probe = _CycleGarbage(monkeypatch)
    run(cfg_with("loop.realtime.gc=freeze"), duration=0.2, record_path=tmp_path / "gf.npz",
        signals=False)
    assert probe.enabled_in_loop == [True, True, True] and probe.collections_in_loop > 0


def test_the_default_configuration_disables_the_gc():
    assert load_default().loop.realtime.gc == "disable"


# ----------------------------------------------------------------------------- item 6
@pytest.mark.parametrize("name", ["nonfinite", "encoder_fault", "not_converged", "singular",
                                  "bad_input"])
def test_ignoring_a_corrupt_state_trip_needs_unsafe_ignore(name):
    from rtctl.config.spec import ConfigErrors
    with pytest.raises(ConfigErrors) as info:
        load_default([f"supervisor.ignore=[following_error, {name}]"])
    errs = info.value.errors
    assert [e.path for e in errs] == ["supervisor.ignore[1]"]
    assert f"supervisor.ignore[1] = '{name}'" in str(info.value)
    assert "--unsafe-ignore" in str(info.value)
    cfg = load_default([f"supervisor.ignore=[{name}]", "supervisor.unsafe_ignore=true"])
    assert cfg.supervisor.ignore == (name,)
    load_default(["supervisor.ignore=[following_error, near_singular]"])    # not corrupt state


def test_unsafe_ignore_from_the_cli_is_logged_and_recorded(tmp_path, capsys):
    from rtctl.cli.main import main
    argv = ["run", "--hal", "sim", "--fast", "--duration", "0.05", "--record",
            str(tmp_path / "ui.npz"), *sum((["--set", o] for o in BASE), []),
            "--set", "supervisor.ignore=[encoder_fault]"]
    assert main(argv) == 2
    assert "supervisor.ignore[0] = 'encoder_fault'" in capsys.readouterr().err
    assert main(["--log-json", *argv, "--unsafe-ignore"]) == 0
    out, err = capsys.readouterr()
    logs = [json.loads(line) for line in err.splitlines() if line.startswith("{")]
    warn = [e for e in logs if e.get("event") == "unsafe_ignore"]
    assert warn and warn[0]["ignored"] == ["encoder_fault"] and warn[0]["level"] == "warning"
    assert "UNSAFE: corrupt-state trips ignored: encoder_fault" in out
    rec = load_record(tmp_path / "ui.npz")
    assert rec.meta["unsafe_ignore"] == ["encoder_fault"]
    assert rec.meta["summary"]["unsafe_ignore"] == ["encoder_fault"]
    assert rec.meta["config"]["supervisor"]["unsafe_ignore"] is True


def test_force_max_above_the_force_trip_is_a_config_error():
    from rtctl.config.spec import ConfigErrors
    with pytest.raises(ConfigErrors) as info:
        load_default(["allocation.force_max=[3000, 3600, 3000, 3000]"])
    msg = str(info.value)
    assert "allocation.force_max[1] = 3600: must be <= supervisor.force_trip[1] = 3500" in msg
    with pytest.raises(ConfigErrors, match=r"allocation.force_min\[3\] = -3600: must be >= "):
        load_default(["allocation.force_min=[-3000, -3000, -3000, -3600]"])
    # the unbounded allocation does not use the bounds
    load_default(["allocation.force_max=[3000, 3600, 3000, 3000]", "allocation.kind=min_norm"])


def test_a_clipped_force_is_reported_counted_and_recorded(tmp_path):
    # the plant saturates at 60 N while the allocation may ask for 3 kN: the start clips
    res = run(cfg_with("plant.force_saturation=[60, 60, 60, 60]",
                       "supervisor.following_error_max=[0.5, 0.5, 0.5]",
                       "supervisor.velocity_max=[10, 10, 50]",
                       "supervisor.position_max=[0.15, 0.15, 0.5]",
                       "supervisor.position_min=[-0.15, -0.15, -0.5]"),
              duration=0.1, record_path=tmp_path / "clip.npz", signals=False)
    from hal.interface import HAL_CLIPPED, HAL_FAULT_MASK
    assert HAL_CLIPPED & HAL_FAULT_MASK == 0
    rec = load_record(tmp_path / "clip.npz")
    ws = rec["hal_write_status"].astype(np.int64)
    clipped = (ws & HAL_CLIPPED) != 0
    big = np.max(np.abs(rec.cols("F", "_cmd_n")), axis=1) > 60.0
    assert big.any() and np.array_equal(clipped, big)
    assert res.summary["clipped_cycles"] == int(clipped.sum()) > 0
    assert rec.meta["supervisor"]["clipped_cycles"] == int(clipped.sum())
    assert f"clipped by the backend in {int(clipped.sum())} cycles" in res.table()


# ----------------------------------------------------------------------------- item 7
def test_the_gain_check_covers_every_delay_the_link_accepts(tmp_path, monkeypatch, capsys):
    """The default gains pass at 2 kHz without delay and fail with one cycle (they need about
    4 kHz): a backend whose link accepts one cycle of lateness is refused, exit 2."""
    from rtctl.cli.main import main
    from rtctl.analysis.gaincheck import GainCheckError
    from rtctl.runtime.runner import gain_check_delays
    hw = SimHardware.from_config(cfg_with())
    assert hw.max_delay_cycles == hw.measurement_delay_cycles == 0
    assert gain_check_delays(hw) == [0]
    orig_init = SimHardware.__init__

    def init(self, *a, **k):
        orig_init(self, *a, **k)
        self.max_delay_cycles = 3
    monkeypatch.setattr(SimHardware, "__init__", init)
    assert gain_check_delays(SimHardware.from_config(cfg_with())) == [0, 1, 2, 3]
    with pytest.raises(GainCheckError, match=r"1 cycle\(s\) of measurement delay.*\[0, 1, 2, 3\]"):
        run(cfg_with(), duration=0.05, record_path=tmp_path / "g.npz", signals=False)
    assert not (tmp_path / "g.npz").exists()
    code = main(["run", "--hal", "sim", "--fast", "--duration", "0.05", "--record",
                 str(tmp_path / "g2.npz"), *sum((["--set", o] for o in BASE), [])])
    assert code == 2 and "gain check failed" in capsys.readouterr().err


def test_the_measurement_delay_itself_is_checked(tmp_path):
    from rtctl.analysis.gaincheck import GainCheckError
    with pytest.raises(GainCheckError, match=r"1 cycle\(s\) of measurement delay"):
        run(cfg_with("hal.sim.delay_cycles=1"), duration=0.05, record_path=tmp_path / "d.npz",
            signals=False)


# ----------------------------------------------------------------------------- item 4
STAGES = ["gain_check", "configure", "compile", "warm_up", "activation"]
START_SIGNALS = [signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT]


class _Activations:
    def __init__(self, monkeypatch, after=None):
        self.calls: list = []
        self.made: list = []
        orig_act, orig_conf = SimHardware.activate, SimHardware.configure
        probe = self

        def activate(hw, hold_forces=None):
            probe.calls.append(None if hold_forces is None else np.array(hold_forces))
            orig_act(hw, hold_forces)
            if after is not None:
                after()

        def configure(hw):
            probe.made.append(hw)
            return orig_conf(hw)
        monkeypatch.setattr(SimHardware, "activate", activate)
        monkeypatch.setattr(SimHardware, "configure", configure)


@pytest.mark.parametrize("stage", STAGES)
@pytest.mark.parametrize("sig", START_SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_a_signal_during_start_up_ends_the_run_before_any_enable(tmp_path, monkeypatch, stage,
                                                                  sig):
    name = signal.Signals(sig).name
    acts = _Activations(monkeypatch)
    seen = []

    def hook(s):
        seen.append(s)
        if s == stage:
            os.kill(os.getpid(), sig)        # delivered to the run's handler before this returns
    before = {s: signal.getsignal(s) for s in START_SIGNALS}
    res = run(cfg_with(), duration=0.2, record_path=tmp_path / "s.npz", signals=True,
              stage_hook=hook)
    assert {s: signal.getsignal(s) for s in START_SIGNALS} == before      # restored
    assert seen == STAGES[:STAGES.index(stage) + 1]                       # stopped right there
    assert acts.calls == []                                               # never enabled
    assert res.exit_code == 128 + sig and res.fault is None and res.stop_confirmed
    assert res.stop_reason.startswith(f"signal {name} during start-up (stopped after {stage}")
    assert len(res.record) == 0
    if stage == "gain_check":                      # before the record existed
        assert res.record_path is None and not (tmp_path / "s.npz").exists()
    else:
        rec = load_record(tmp_path / "s.npz")
        assert rec.complete and len(rec) == 0 and rec.meta["loop"]["stop_reason"] == res.stop_reason
        assert acts.made and acts.made[-1].state.name == "FINALIZED"


@pytest.mark.parametrize("sig", START_SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_a_signal_during_the_enable_ends_through_the_safe_stop(tmp_path, monkeypatch, sig):
    acts = _Activations(monkeypatch, after=lambda: os.kill(os.getpid(), sig))
    res = run(cfg_with(), duration=0.2, record_path=tmp_path / "e.npz", signals=True)
    assert len(acts.calls) == 1
    assert res.exit_code == 128 + sig and res.fault is None and res.stop_confirmed
    assert res.stop_reason == f"signal {signal.Signals(sig).name}"
    hw = acts.made[-1]
    assert hw.state.name == "FINALIZED" and np.all(hw.applied == 0.0)
    assert len(load_record(tmp_path / "e.npz")) == 0      # stopped before the first cycle


@pytest.mark.parametrize("sig", [signal.SIGHUP, signal.SIGQUIT, signal.SIGTSTP],
                         ids=lambda s: signal.Signals(s).name)
def test_sighup_sigquit_sigtstp_in_the_loop_are_named_safe_stops(tmp_path, monkeypatch, sig):
    from tests.faults import WriteHook, assert_record_intact
    acts = _Activations(monkeypatch)
    with WriteHook(SimHardware, 100, lambda n: os.kill(os.getpid(), sig)):
        res = run(cfg_with(), duration=0.5, record_path=tmp_path / "l.npz", signals=True)
    name = signal.Signals(sig).name
    assert res.exit_code == 128 + sig and res.fault is None
    assert res.stop_reason == f"signal {name}"
    rec = load_record(tmp_path / "l.npz")
    assert_record_intact(rec)
    assert len(rec) == 101          # the next cycle boundary stops: the safe stop writes zero
    assert acts.made[-1].state.name == "FINALIZED" and np.all(acts.made[-1].applied == 0.0)


# ----------------------------------------------------------------------------- item 8
def _sag(tmp_path, monkeypatch, name, with_hold: bool, latency: int):
    import rtctl.runtime.runner as runner
    if not with_hold:
        monkeypatch.setattr(runner, "hold_forces", lambda p, o, q: (np.zeros(4), 0.0))
    cfg = cfg_with("trajectory.kind=hold", "plant.encoders.noise_counts=[0, 0, 0, 0]",
                   f"hal.sim.enable_latency_cycles={latency}",
                   "supervisor.following_error_max=[0.1, 0.1, 0.5]")
    res = run(cfg, duration=0.01, record_path=tmp_path / f"{name}.npz", signals=False)
    monkeypatch.undo()
    rec = load_record(tmp_path / f"{name}.npz")
    p0 = np.array(rec.meta["start"]["pose"])
    first = np.array([rec["q_y_m"][0], rec["q_z_m"][0], rec["q_b_rad"][0]])
    return res, first - p0, np.array(rec.meta["start"]["hold_forces_n"]), p0


def test_the_enable_holds_the_start_pose(tmp_path, monkeypatch):
    """16 ms between enable and the first computed force (4 periods at 250 Hz): without hold
    forces the platform falls ~ 1/2 M^-1 G t^2; with them it sags only by the amplifiers'
    rise (the hold's residual is zero: the allocation is feasible).

    The hold forces are commands: the drive train turns them into ``eta F + F_off`` at the
    sliders (docs/model.md section 8), and that holds gravity, ``J^T (eta F + F_off) = G``.
    The amplifiers start at 0 N and follow the held command with their lag (time constant
    ``tau_a = 1 / (2 pi f_a)``, 0.18 ms at 900 Hz): the sliders miss ``G e^(-t/tau_a)``, so
    at rest ``M qdd = -G e^(-t/tau_a)`` and the platform sags by
    ``M^-1 G tau_a (t - tau_a (1 - e^(-t/tau_a)))``, 2 tau_a / t = 2.2 % of the free fall
    (the lag's share of the impulse G t)."""
    from rtctl.model import layout as L
    from rtctl.control.core import Core
    from rtctl.model.dynamics import gravity_vector_checked, mass_matrix_checked
    from rtctl.control.hold import hold_forces
    from rtctl.model.kinematics import jacobian_checked
    latency = 32                                     # 16 ms at the default 2 kHz
    t = latency / 2000.0
    res_h, d_hold, hold, p0 = _sag(tmp_path, monkeypatch, "hold", True, latency)
    res_0, d_zero, zero, _ = _sag(tmp_path, monkeypatch, "zero", False, latency)
    assert res_h.exit_code == 0 and res_0.exit_code == 0 and np.all(zero == 0.0)
    core = Core.from_config(cfg_with())
    f, resid = hold_forces(core.params, core.opts, p0)
    np.testing.assert_allclose(hold, f, rtol=0, atol=1e-9)
    j, g = jacobian_checked(core.model, p0), gravity_vector_checked(core.model, p0)
    drv = core.params[L.OFF_DRIVE:L.OFF_DRIVE + L.DRV_SIZE]
    eta, foff = drv[L.DRV_ETA:L.DRV_ETA + 4], drv[L.DRV_FOFF:L.DRV_FOFF + 4]
    assert np.all(eta < 1.0)                               # the inversion is seen: F != F_s
    np.testing.assert_allclose(j.T @ (eta * f + foff), g, atol=1e-9)   # J^T F_s = G
    assert resid < 1e-9
    acc = np.linalg.solve(mass_matrix_checked(core.model, p0), g)     # fall without hold
    fall = 0.5 * acc * t * t
    # a real sag: 0.37 mm (4800 counts); the rotors' m_r (3 x 64.3 kg on z, docs/model.md
    # section 8) take M_zz from 78.4 to 271.5 kg, so it is ~3.5 x less than the ~1.3 mm without
    assert abs(fall[1]) > 2e-4
    np.testing.assert_allclose(-d_zero[1], fall[1], rtol=0.1)
    count = 1.0 / 13107200.0                                          # encoder resolution [m]
    tau_a = 1.0 / (2 * np.pi * np.array(cfg_with().plant.drive_train.amplifier_bandwidth_hz))
    assert np.ptp(tau_a) == 0.0
    tau_a = float(tau_a[0])
    lag = acc * tau_a * (t - tau_a * (1.0 - np.exp(-t / tau_a)))      # the amplifiers' rise
    bound = 0.5 * resid * t * t / min(np.linalg.eigvalsh(mass_matrix_checked(core.model, p0))) \
        + 2 * count
    assert np.all(np.abs(d_hold[:2] + lag[:2]) <= 0.1 * np.abs(lag[:2]) + bound), (d_hold, lag)
    assert abs(lag[1]) > 50 * count                    # the rise is resolved: 8 um, 107 counts
    assert abs(d_zero[1]) > 0.5 * t / tau_a * abs(d_hold[1])          # ~ t / (2 tau_a) = 45
