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
