"""The safety chain of a run (docs/safety.md, "Runtime safety chain"): how the stop went is
recorded and sets the exit code, a run stops before any amplifier is enabled when a signal
arrives during start-up, corrupt-state trips cannot be ignored silently, the gain check covers
every delay the link accepts, the enable carries the hold forces, no GC collection runs inside
the loop."""

from __future__ import annotations

import gc
import os
import signal

import numpy as np
import pytest

from rtctl.config.loader import load_default
from rtctl.runner import EXIT_STOP_UNCONFIRMED, run
from rtctl.telemetry import load_record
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
        from rtctl.loop import Loop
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
    from rtctl.core import Core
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
