"""The backend registry (:mod:`hal.registry`): one table that the runner, the CLI's ``--hal``
choices and the configuration schema read; a backend defined here, in the tests, registers
with one call and runs through :func:`rtctl.runtime.runner.run` and ``rtctl run``."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hal import registry
from hal.interface import HAL_NOT_ACTIVE, HAL_OK, Hardware, HalState
from rtctl.config.loader import load_default
from rtctl.config.schema import SCHEMA

ROOT = Path(__file__).resolve().parents[1]
NO_FILE = ["telemetry.path=null"]


class StillMachine(Hardware):
    """A machine that never moves: the sliders read the inverse kinematics of
    ``plant.initial_pose``; the forces are recorded and have no effect."""

    def __init__(self, model, pose, period_s: float) -> None:
        super().__init__()
        from rtctl.model.kinematics import inverse_kinematics
        self.zs = np.zeros(4)
        inverse_kinematics(np.asarray(model, dtype=np.float64), np.asarray(pose, float), self.zs)
        self.period_s = period_s
        self.reads = 0
        self.writes: list[np.ndarray] = []
        self.hold = None

    @classmethod
    def from_config(cls, cfg, model, period_s, **options):
        assert not options
        return cls(model, cfg["plant"]["initial_pose"], period_s)

    def configure(self):
        self.state = HalState.INACTIVE

    def activate(self, hold_forces=None):
        self.hold = None if hold_forces is None else np.array(hold_forces)
        self.state = HalState.ACTIVE
        self.reads = 0

    def read(self, t_ns, out_zs):
        out_zs[:] = self.zs
        self.sample_time_s[0] = self.reads * self.period_s
        self.reads += 1
        return HAL_OK

    def write(self, t_ns, forces):
        if self.state != HalState.ACTIVE:
            return HAL_NOT_ACTIVE
        self.writes.append(np.array(forces))
        return HAL_OK

    def deactivate(self):
        self.state = HalState.INACTIVE
        self.stop_confirmed = True

    def close(self):
        self.state = HalState.FINALIZED


@pytest.fixture
def still():
    made = []

    def factory(cfg, model, period_s, **options):
        made.append(StillMachine.from_config(cfg, model, period_s, **options))
        return made[-1]

    registry.register(registry.Backend("still", factory, None, "a machine that never moves"))
    try:
        yield made
    finally:
        registry.unregister("still")
    assert "still" not in registry.names()


def test_the_table_lists_the_product_backends_sim_first():
    assert registry.names()[:2] == ("sim", "umac")
    assert registry.get("sim").options == ("faults", "pacing")
    with pytest.raises(ValueError, match="hal = 'can': must be one of sim, umac"):
        registry.get("can")


def test_the_schema_takes_each_backend_section_from_the_registry():
    for name, section in registry.settings_sections().items():
        assert SCHEMA.lookup(f"hal.{name}") is section
    assert set(SCHEMA.lookup("hal").entries) == set(registry.settings_sections())


def test_a_test_backend_registers_and_runs_through_the_runner(still):
    from rtctl.runtime.runner import run
    res = run(load_default(NO_FILE), hal="still", duration=0.05, trajectory="hold",
              signals=False)
    assert res.exit_code == 0, res.stop_reason
    hw, = still
    assert hw.state == HalState.FINALIZED and hw.stop_confirmed
    assert res.record.meta["hal"] == "still" and len(res.record) >= 25
    assert len(hw.writes) >= 25 and np.all(np.isfinite(hw.writes))
    # the enable carried the forces that hold the pose, the loop kept them, the stop zeroed them
    np.testing.assert_allclose(hw.writes[len(hw.writes) // 2], hw.hold, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(hw.writes[0], hw.hold, rtol=1e-6, atol=1e-6)
    assert not np.any(hw.writes[-1])


def test_a_registered_backend_is_a_choice_of_every_verb_that_takes_any_backend(still):
    from rtctl.cli.main import build_parser
    parser = build_parser()
    assert parser.parse_args(["run", "--hal", "still"]).hal == "still"
    assert parser.parse_args(["identify", "--hal", "still"]).hal == "still"
    with pytest.raises(SystemExit):         # the card's verbs take only the card
        parser.parse_args(["probe", "--hal", "still"])


def test_the_registered_backend_runs_from_the_cli(still, capsys):
    from rtctl.cli.main import main
    code = main(["run", "--hal", "still", "--duration", "0.05", "--trajectory", "hold",
                 "--set", "telemetry.path=null"])
    assert code == 0, capsys.readouterr().err
    assert len(still) == 1


def test_options_a_backend_does_not_take_are_refused():
    cfg = load_default(NO_FILE)
    with pytest.raises(ValueError, match="faults: not an option of --hal umac"):
        registry.create("umac", cfg, np.zeros(3), 0.001, faults=object())
    with pytest.raises(ValueError, match="already registered"):
        registry.register(registry.Backend("sim", "x:y"))
    with pytest.raises(ValueError, match="built in"):
        registry.unregister("umac")


def _in_a_fresh_interpreter(code: str) -> None:
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 0, done.stderr


def test_the_sim_backend_does_not_import_the_tcp_stack():
    """Only the card's settings section (the schema's ``hal.umac``) is imported."""
    code = ("import sys\n"
            "from hal import registry\n"
            "from rtctl.config.loader import load_default\n"
            "from rtctl.config.build import build_core_arrays\n"
            "cfg = load_default()\n"
            "a = build_core_arrays(cfg)\n"
            "hw = registry.create('sim', cfg, a.model, a.dt)\n"
            "assert type(hw).__name__ == 'SimHardware'\n"
            "bad = sorted(m for m in sys.modules if m.startswith('hal.umac')\n"
            "             and m not in ('hal.umac', 'hal.umac.settings'))\n"
            "assert not bad, bad\n")
    _in_a_fresh_interpreter(code)


def test_the_registry_itself_imports_no_backend():
    """The table names its backends' modules; importing it (the schema does) loads none."""
    code = ("import sys\n"
            "import hal.registry\n"
            "bad = sorted(m for m in sys.modules if m.startswith(('sim_hal', 'hal.umac')))\n"
            "assert not bad, bad\n")
    _in_a_fresh_interpreter(code)
