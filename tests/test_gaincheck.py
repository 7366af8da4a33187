"""Gain check: the errata's sampling figures, the product's linearisation against a twin, the
verdicts, the error, the CLI, and the stability boundary confirmed in closed-loop simulation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from reference.law_twin import (
    coupling_twin, critical_rate_twin, fast_radius_twin, gains_vector, held_loop_gains_twin,
    sampled_loop_twin,
)
from reference.model_twin import mass_matrix_twin, paper_model
from rtctl.model import layout as L
from rtctl.cli.main import main
from rtctl.config.loader import load_default
from rtctl.analysis import gaincheck as gc
from rtctl.analysis.simulate import simulate_config

ONE_POSE = "gain_check.poses=[[0.0, 0.0, 0.0]]"
NO_FRICTION = ["plant.drive_train.friction.viscous=[0, 0, 0, 0]", "plant.drive_train.friction.coulomb=[0, 0, 0, 0]"]
LAWS = {"printed": L.LAW_PRINTED, "reaching": L.LAW_REACHING}
# the paper's ideal actuators in model and plant (the twins and the errata have no drive train)
PAPER_DRIVE = [f"{w}.drive_train.{k}" for w in ("machine", "plant") for k in (
    "rotor_inertia=[0, 0, 0, 0]", "screw_efficiency=[1, 1, 1, 1]",
    "amplifier_bandwidth_hz=[.inf, .inf, .inf, .inf]")]


def _twin_rate(law, delay, velocity, pose=(0.0, 0.0, 0.0)):
    """Critical rate of the linear twin (paper gains, worst tangent angle)."""
    M = mass_matrix_twin(paper_model(), np.array(pose))
    g = gains_vector()

    def radius(rate):
        return max(fast_radius_twin(sampled_loop_twin(
            M, *held_loop_gains_twin(M, g, coupling_twin(g, L.SIGMA_PAPER, a), LAWS[law]),
            rate, delay, velocity)) for a in gc.ALPHAS)
    return critical_rate_twin(radius)


@pytest.mark.parametrize("law, delay, errata_hz", [
    ("printed", 0, 1000.0), ("printed", 1, 2300.0),
    ("reaching", 0, 500.0), ("reaching", 1, 1200.0)])
def test_errata_figures_hold_for_an_exactly_measured_velocity(law, delay, errata_hz):
    """The errata's figures are those of state feedback with the true velocity."""
    assert _twin_rate(law, delay, "exact") == pytest.approx(errata_hz, rel=0.05)


@pytest.fixture(scope="module")
def product_rates():
    rates = {}
    for law in LAWS:
        cfg = load_default(PAPER_DRIVE + [f"controller.law={law}", ONE_POSE])
        rates[law] = {d: gc.minimum_stable_rate(cfg, d) for d in (0, 1)}
    return rates


@pytest.mark.parametrize("law", ["printed", "reaching"])
@pytest.mark.parametrize("delay", [0, 1])
def test_product_linearisation_agrees_with_the_twin(product_rates, law, delay):
    """With the product's velocity estimator (dirty derivative, 400 Hz) the twin and the
    finite-difference linearisation of the compiled loop give the same critical rate; the
    estimator's lag raises the errata's requirement (printed: ~1.5 / ~4.0 kHz)."""
    twin = _twin_rate(law, delay, "dirty")
    assert product_rates[law][delay] == pytest.approx(twin, rel=0.01)
    assert product_rates[law][delay] > 1.3 * _twin_rate(law, delay, "exact")


def test_verdicts_at_the_default_rate(default_config):
    report = gc.check_gains(default_config, 0)
    assert report.ok and report.rate_hz == 2000.0 and len(report.poses) == 5
    assert all(p.radius_fast < 0.999 and p.radius_slow < 1.0 for p in report.poses)
    # the slow adaptation modes sit just inside the unit circle, as expected for an integrator
    assert all(0.99 < p.radius_slow < 1.0 for p in report.poses)
    assert gc.enforce_gain_check(default_config, 0) is not None
    assert "ok" in report.table() and "UNSTABLE" not in report.table()
    # the printed law with one cycle of delay is unstable at 2 kHz, the reaching form is not
    assert not gc.check_gains(default_config, 1).ok
    # ... with an ideal amplifier; the default 900 Hz torque-loop lag costs it its margin
    assert gc.check_gains(load_default(["controller.law=reaching"] + PAPER_DRIVE[2::3]), 1).ok
    assert not gc.check_gains(load_default(["controller.law=reaching"]), 1).ok
    # a faster loop passes: slow modes are not held to the margin
    assert gc.check_gains(default_config, 1, rate_hz=5000.0).ok


def test_enforce_raises_with_radius_pose_and_minimum_rate():
    cfg = load_default([ONE_POSE])
    with pytest.raises(gc.GainCheckError) as info:
        gc.enforce_gain_check(cfg, 1)
    msg = str(info.value)
    report = gc.check_gains(cfg, 1)
    assert f"{report.worst.radius_fast:.6f}" in msg
    assert "[0.0, 0.0, 0.0]" in msg and "1 cycle(s)" in msg and "2000 Hz" in msg
    assert f"minimum stable rate {gc.minimum_stable_rate(cfg, 1):.0f} Hz" in msg
    assert isinstance(info.value, ValueError)
    assert gc.enforce_gain_check(load_default([ONE_POSE, "gain_check.enabled=false"]), 1) is None


def test_switching_term_in_the_linearisation():
    """SMC: sgn is dropped (same as k_sw = 0); the boundary layer adds the gain k_sw / phi."""
    base = ["controller.type=smc", ONE_POSE]
    sgn = gc.check_gains(load_default(base), 0).poses[0]
    off = gc.check_gains(load_default(base + ["controller.gains.k_sw=[0, 0, 0]",
                                              "controller.switching=sat"]), 0).poses[0]
    sat = gc.check_gains(load_default(base + ["controller.switching=sat"]), 0).poses[0]
    assert sgn.radius == pytest.approx(off.radius, abs=1e-9)
    assert abs(sat.radius_fast - sgn.radius_fast) > 1e-3


def test_bad_arguments(default_config):
    with pytest.raises(ValueError, match="delay_cycles = 11"):
        gc.check_gains(default_config, 11)
    with pytest.raises(ValueError, match="rate_hz"):
        gc.check_gains(default_config, 0, rate_hz=-5.0)
    with pytest.raises(ValueError, match="outside the workspace"):
        gc.check_gains(load_default(["gain_check.poses=[[0.2, 0.0, 0.0]]"]), 0)


def test_cli_gain_check(capsys):
    assert main(["gain-check", "--set", ONE_POSE]) == 0
    out = capsys.readouterr().out
    assert "stable" in out and "radius" in out
    assert main(["gain-check", "--delay", "1", "--set", ONE_POSE]) == 1
    out = capsys.readouterr().out
    assert "UNSTABLE" in out and "minimum stable rate" in out
    assert main(["gain-check", "--delay", "-1"]) == 2
    assert "delay_cycles" in capsys.readouterr().err
    assert main(["gain-check", "--set", "loop.rate_hz=fast"]) == 2


@pytest.mark.parametrize("law, delay, slow_hz, fast_hz", [
    ("printed", 0, 1300.0, 1700.0), ("reaching", 1, 1500.0, 1900.0)])
def test_simulation_confirms_the_boundary(law, delay, slow_hz, fast_hz):
    """Below the minimum stable rate the closed loop (friction off) ends in a limit cycle at the
    force bounds; above it the forces are smooth. The check's rate lies between."""
    cfg = load_default(PAPER_DRIVE + NO_FRICTION + [f"controller.law={law}", ONE_POSE])
    min_rate = gc.minimum_stable_rate(cfg, delay)
    assert slow_hz < min_rate < fast_hz
    chatter = {}
    for rate in (slow_hz, fast_hz):
        r = simulate_config(load_default(PAPER_DRIVE + NO_FRICTION + [f"controller.law={law}",
                                                        f"loop.rate_hz={rate}"]),
                            1.2, delay_cycles=delay, record=False)
        chatter[rate] = math.sqrt(np.mean(r.metrics.chattering ** 2))
        if rate == slow_hz:
            assert r.metrics.peak_force.max() >= 2999.0       # on the allocation bound
    assert chatter[slow_hz] > 300.0 > 30.0 > chatter[fast_hz]
