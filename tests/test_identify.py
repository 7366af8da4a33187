"""``rtctl identify``: the regressor against the dynamics kernels, the base parameters, the
least squares on synthetic data, and the procedure end to end on tiny runs (sim, and the UMAC
backend: one short run through the in-process lockstep emulator). The whole procedure through
the emulator and the recovery of a plant that differs from the model (+30 % masses, friction,
offsets, rotors, lag) are ``-m slow``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rtctl.config.build import build_core_arrays, build_plant_arrays
from rtctl.config.loader import load_config, load_default
from rtctl.model.dynamics import dynamics_terms_checked
from rtctl.analysis.identification import regressor as R
from rtctl.analysis.identification.fit import fit, full_parameters
from rtctl.analysis.identification.procedure import nominal_from_config
from rtctl.analysis.identification.signals import Samples
from rtctl.model.kinematics import jacobian_checked

ROOT = Path(__file__).resolve().parents[1]
ALL = {"rigid", "viscous", "coulomb", "offset", "reflected"}
LIMITS = ([-0.1, -0.1, -0.4], [0.1, 0.1, 0.4])
# tiny procedure: one 1 s excitation run, one validation run, one candidate, in memory
TINY = ["identify.excitation.segments=1", "identify.excitation.segment_s=0.8",
        "identify.excitation.ramp_s=0.25",
        "identify.excitation.candidates=1", "identify.validation.segments=1",
        "identify.record_dir=null", "identify.filter.trim_s=0.1"]


@pytest.fixture(scope="module")
def model():
    m = np.array(build_core_arrays(load_default()).model)
    m[list(R._ROTOR_SLOTS)] = 0.0      # the regressor's columns do not depend on the model's masses
    return m


def _states(model, n, seed):
    rng = np.random.default_rng(seed)
    q, qd, qdd = R._structural_samples(model, n, rng, *LIMITS, 0.02, 200.0)
    return q, qd * 0.2, qdd * 0.2


def test_regressor_times_the_parameters_is_the_inverse_dynamics_plus_the_drive_terms(model):
    q, qd, qdd = _states(model, 20, 1)
    visc, coul, off = np.array([20., 25, 15, 30]), np.array([5., 6, 4, 8]), np.array([1., -2, 3, -4])
    refl, v_eps = np.array([3., 4, 5, 6]), 2e-3
    theta = R.nominal_theta(model, visc, coul, refl, off)
    Y, st = R.regressor(model, q, qd, qdd, v_eps)
    assert st == 0
    no_g = model.copy()
    no_g[18] = 0.0                                   # MODEL_G
    for k in range(len(q)):
        M, C, G = dynamics_terms_checked(model, q[k], qd[k])
        J = jacobian_checked(model, q[k])
        v = J @ qd[k]
        Mr = sum(refl[i] * np.outer(J[i], J[i]) for i in range(4))   # 1/2 sum m_ri v_i^2
        # d/dt (Mr qd) - dT/dq: the reflected inertia's force, from J and Jdot
        from rtctl.model.kinematics import jacobian_dot_checked
        Jd = jacobian_dot_checked(model, q[k], qd[k])
        f_refl = sum(refl[i] * J[i] * (J[i] @ qdd[k] + Jd[i] @ qd[k]) for i in range(4))
        drive = J.T @ (visc * v + coul * np.tanh(v / v_eps) - off)
        expect = M @ qdd[k] + C @ qd[k] + G + drive + f_refl
        np.testing.assert_allclose(Y[k] @ theta, expect, rtol=1e-10, atol=1e-9)
        assert Mr.shape == (3, 3)


def test_base_parameters_group_what_only_appears_together(model):
    b = R.base_structure(model, R.param_groups(ALL), 1e-3, *LIMITS, n=120)
    # slider 4 is horizontal: its mass and a rotor's are one; a rotor of sliders 1-3 differs
    # from the slider's mass only by gravity, i.e. by a constant slider force (the offset)
    assert b.dependent == ["m_r1", "m_r2", "m_r3", "m_r4"]
    assert "m_b4 + m_r4" in b.names and "Fo1 + 9.81 m_r1" in b.names
    b2 = R.base_structure(model, R.param_groups(ALL - {"reflected"}), 1e-3, *LIMITS, n=120)
    assert b2.rank == 21 and not b2.dependent


def test_least_squares_recovers_the_base_parameters_of_synthetic_data(model):
    q, qd, qdd = _states(model, 150, 2)
    fitted = R.param_groups(ALL - {"reflected"})
    scaled = model.copy()
    scaled[[s for _, s in R.RIGID]] *= 1.3
    true = R.nominal_theta(scaled, [20, 25, 15, 30], [5, 6, 4, 8], offsets=[1.0, -2.0, 3.0, -4.0])
    Y, _ = R.regressor(model, q, qd, qdd, 1e-3)
    tau = Y @ true + np.random.default_rng(3).normal(scale=0.005, size=(len(q), 3))
    s = Samples(np.arange(len(q)), q, qd, qdd, np.zeros((len(q), 4)), tau)
    f, base = fit(model, s, fitted, 1e-6, R.nominal_theta(model), 1e-3)
    assert base.rank == 21
    np.testing.assert_allclose(f.theta, base.B @ true, rtol=5e-3, atol=2e-2)
    assert np.all(np.abs(f.theta - base.B @ true) < 6 * f.std + 1e-6)
    full = full_parameters(base, f.theta, R.nominal_theta(model), fitted)
    np.testing.assert_allclose(base.B @ full, f.theta, rtol=1e-9, atol=1e-9)


@pytest.fixture(scope="module")
def tiny_sim(tmp_path_factory):
    """One tiny identification on the sim backend (+20 % masses), shared by the tests below."""
    from rtctl.analysis.identification.procedure import identify
    out = tmp_path_factory.mktemp("identify") / "identified.yaml"
    over = [*TINY, f"identify.output={out}", "plant.mass_scale=1.2",
            "identify.parameters=[rigid, offset]", "identify.checks.max_condition=1e6",
            "identify.checks.max_residual=1", "identify.checks.max_validation_error=1"]
    return identify(load_default(over), "sim", signals=False), out, over


def test_tiny_sim_identification_writes_a_valid_overlay(tiny_sim):
    result, out, _ = tiny_sim
    assert result.fit.passed and result.overlay_path == out and out.exists()
    cfg = load_config([ROOT / "config" / "default.yaml", out])     # loads as an overlay
    assert cfg["machine"]["masses"]["platform"] == pytest.approx(result.theta_full[0])
    # the identified model is heavier, as the plant is (+20 %): the total moving mass
    total = sum(result.theta_full[:8]) - result.theta_full[4]
    nominal = sum(build_core_arrays(load_default()).model[[0, 1, 2, 3, 5, 6, 7]])
    assert total == pytest.approx(1.2 * nominal, rel=0.03)


def test_a_failed_check_writes_no_overlay(tiny_sim, tmp_path):
    """The same samples concluded with a condition limit they cannot meet."""
    import copy
    from rtctl.analysis.identification.procedure import conclude
    result, _, over = tiny_sim
    fail = tmp_path / "never.yaml"
    cfg = load_default([*over, f"identify.output={fail}", "identify.checks.max_condition=1.0"])
    r = conclude(cfg, copy.copy(result), "sim")
    assert not r.fit.passed and r.overlay_path is None and not fail.exists()
    assert not r.fit.checks["condition"]["ok"] and r.fit.checks["residual"]["ok"]
    assert r.fit.condition == pytest.approx(result.fit.condition)


def test_cli_identify_rejects_a_bad_key(capsys):
    from rtctl.cli.main import main
    assert main(["identify", "--set", "identify.filter.cutoff_hz=-1"]) == 2
    assert "identify.filter.cutoff_hz" in capsys.readouterr().err


_UMAC_LINK = ["hal.umac.exchange_timeout_fraction=50",
              "hal.umac.heartbeat.timeout_servo_cycles=1500", "gain_check.enabled=false",
              "loop.mode=fast"]


def test_umac_segment_through_the_lockstep_emulator():
    """One short excitation run through the card (in-process emulator, lockstep): its samples
    are the nominal model's forces (the emulator's plant is the model), the amplifiers end
    killed by the host's stop."""
    from rtctl.analysis.identification import excitation as X
    from rtctl.analysis.identification.fit import measured_regressor
    from rtctl.analysis.identification.procedure import run_segments
    from sim_hal.emulator import Emulator
    umac = ROOT / "config" / "umac.yaml"
    cfg = load_config(umac, TINY)
    seg = X.Segment(center=(0.0, 0.0), beta=0.0, window=0.6, ramp=0.25, duration=1.0,
                    amplitude=[[0.006, 0.0, 0.0], [0.006, 0.0, 0.0], [0.08, 0.0, 0.0]],
                    frequency=[[1.5, 1, 1], [2.0, 1, 1], [1.0, 1, 1]],
                    phase=[[0.0] * 3, [1.0, 0, 0], [0.5, 0, 0]])
    with Emulator(cfg, port=0, lockstep_s=1.0 / float(cfg.loop.rate_hz)) as emu:
        c = load_config(umac, [*TINY, *_UMAC_LINK, f"hal.umac.port={emu.port}"])
        (s,), _ = run_segments(c, "umac", [seg], signals=False)
        state = emu.state()
    assert not any(state["amp_enabled"]) and not state["killed_by_heartbeat"]
    model = np.array(build_core_arrays(c).model)
    assert len(s) > 100 and np.ptp(s.q[:, 2]) > 0.08      # beta moved through the card
    pred = measured_regressor(model, s, 1e-3) @ nominal_from_config(c)
    dt, dp = s.tau - s.tau.mean(axis=0), pred - pred.mean(axis=0)
    scale = np.sum(dt * dp, axis=0) / np.sum(dp * dp, axis=0)     # least-squares tau ~ a pred
    rel = np.sqrt(np.mean((dt - dp) ** 2, axis=0)) / np.std(dt, axis=0)
    # the card's units, screw efficiency and counts scale the forces: a 1:1 match per axis (the
    # rest is the 25 Hz filter at 250 Hz during the 0.2 s lead-in)
    np.testing.assert_allclose(scale, 1.0, atol=0.03)
    assert np.all(rel < 0.2), rel


@pytest.mark.slow
def test_umac_identification_through_the_lockstep_emulator(tmp_path):
    from rtctl.analysis.identification.procedure import identify
    from sim_hal.emulator_process import start_emulator_process
    umac = ROOT / "config" / "umac.yaml"
    cfg = load_config(umac)
    dt = 1.0 / float(cfg.loop.rate_hz)
    card = start_emulator_process(cfg, port=0, lockstep_s=dt)
    try:
        over = [*TINY, *_UMAC_LINK, f"hal.umac.port={card.port}",
                f"identify.output={tmp_path / 'u.yaml'}",
                "identify.checks.max_condition=1e6", "identify.checks.max_residual=1",
                "identify.checks.max_validation_error=1"]
        r = identify(load_config(umac, over), "umac", signals=False)
        state = card.state()
    finally:
        card.stop()
    # every run went through the card: samples from both, amplifiers killed by the host's stop
    assert r.fit.n_samples > 100 and np.isfinite(r.fit.residual) and np.isfinite(r.fit.validation)
    assert (r.overlay_path is not None) == r.fit.passed == (tmp_path / "u.yaml").exists()
    assert not any(state["amp_enabled"]) and not state["killed_by_heartbeat"]


#: the plant of the slow recovery: masses +30 % (I_p +4 %), friction and offsets, the rotors
#: and the amplifier lag of plant.drive_train on (as the controller's model has them)
PLANT = ["plant.mass_scale=1.3", "plant.inertia_scale=0.8",
         "plant.drive_train.friction.viscous=[20,25,15,30]",
         "plant.drive_train.friction.coulomb=[5,6,4,8]",
         "plant.drive_train.force_offset=[10,-10,10,-10]"]


@pytest.mark.slow
def test_recovers_a_plant_with_heavier_masses_friction_rotors_and_lag(tmp_path):
    """The base parameters within 3 %, the friction within 15 %, the offsets within 1.5 N."""
    from rtctl.analysis.identification.procedure import identify
    cfg = load_default([*PLANT, "identify.record_dir=null",
                        f"identify.output={tmp_path / 'id.yaml'}"])
    pdt = cfg.plant.drive_train
    assert all(x > 0 for x in pdt.rotor_inertia) and all(np.isfinite(pdt.amplifier_bandwidth_hz))
    r = identify(cfg, "sim", signals=False)
    print(r.table())
    assert r.fit.passed
    pl = build_plant_arrays(cfg)
    true = r.base.B @ R.nominal_theta(pl.model, pdt.friction.viscous, pdt.friction.coulomb,
                                      offsets=pdt.force_offset)
    err = np.abs(r.fit.theta - true) / np.maximum(np.abs(true), 1e-9)
    for i, n in enumerate(r.fit.names):
        print(f"{n:<40} {r.fit.theta[i]:10.4g} {true[i]:10.4g} {100 * err[i]:6.2f} %")
    for i, n in enumerate(r.fit.names):
        if n.startswith(("m_", "I_p")):
            assert err[i] < 0.03, (n, r.fit.theta[i], true[i])
        elif n.startswith(("Fv", "Fc")):
            assert err[i] < 0.15, (n, r.fit.theta[i], true[i])
        else:
            assert abs(r.fit.theta[i] - true[i]) < 1.5, (n, r.fit.theta[i], true[i])
