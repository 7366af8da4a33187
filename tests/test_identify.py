"""``rtctl identify``: the regressor against the dynamics kernels and the sim plant's equations
of motion, the force samples against the amplifier lag, the base parameters, the least
squares on synthetic data, the procedure end to end on a short run on plant P (masses +30 %,
friction, offsets, rotors, lag: every base parameter within 3 %, friction within 15 %, the
tracking with the identified overlay), the UMAC backend (one short run through the in-process
lockstep emulator) and the screw-lead check. The whole default procedure on plant P and
through the emulator are ``-m slow``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rtctl.config.build import build_core_arrays, build_plant_arrays
from rtctl.config.loader import load_config, load_default
from rtctl.model.dynamics import dynamics_terms_checked
from rtctl.analysis.identification import regressor as R
from rtctl.analysis.identification.fit import fit, full_parameters
from rtctl.bringup.identify import nominal_from_config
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


def test_each_regressor_column_is_the_lagrangian_of_its_parameter_alone():
    """Against the energies of docs/model.md built independently (tests/reference/model_twin:
    body points, complex-step Jacobians, Christoffel symbols of that M): every rigid and rotor
    column, i.e. the beta row's ``I_p``, leg and slider terms one by one, at random states."""
    from tests.reference import model_twin as T
    geo = T.paper_model()
    q, qd, qdd = _states(geo, 6, 7)
    Y, st = R.regressor(geo, q, qd, qdd, 1e-3)
    assert st == 0
    slots = [s for _, s in R.RIGID] + list(R._ROTOR_SLOTS)
    cols = list(range(9)) + [R.I_REFL + i for i in range(4)]
    for slot, col in zip(slots, cols):
        m = geo.copy()
        m[[s for _, s in R.RIGID] + list(R._ROTOR_SLOTS)] = 0.0
        m[slot] = 1.0
        for k in range(len(q)):
            expect = (T.mass_matrix_twin(m, q[k]) @ qdd[k] + T.coriolis_twin(m, q[k], qd[k]) @ qd[k]
                      + T.gravity_twin(m, q[k]))
            np.testing.assert_allclose(Y[k, :, col], expect, rtol=1e-6, atol=1e-6,
                                       err_msg=R.PARAM_NAMES[col])


def test_regressor_times_the_plants_parameters_is_the_sim_plants_force_balance():
    """Against the sim plant's own equations of motion (sim_hal.plant, with the rotors, eta,
    friction and offsets of plant P): at random states and forces, ``Y(q, qd, qdd) theta`` with
    the plant's accelerations equals ``J^T eta F`` to machine precision."""
    from rtctl.model import layout as L
    from sim_hal.plant import plant_derivative
    cfg = load_default(PLANT)
    pl, pdt = build_plant_arrays(cfg), cfg.plant.drive_train
    pm, pp = np.array(pl.model), np.array(pl.plant)
    assert np.all(pm[list(R._ROTOR_SLOTS)] > 10.0)             # the rotors are in
    theta = R.nominal_theta(pm, pdt.friction.viscous, pdt.friction.coulomb,
                            offsets=pdt.force_offset)
    eta = pp[L.PL_ETA:L.PL_ETA + 4]
    rng = np.random.default_rng(4)
    q, qd, _ = _states(pm, 20, 5)
    for k in range(len(q)):
        force = rng.normal(scale=300.0, size=4)
        xdot = np.zeros(6)
        assert plant_derivative(pm, pp, np.concatenate([q[k], qd[k]]), force, 0.0,
                                np.zeros(64), xdot) == 0
        Y, st = R.regressor(pm, q[k], qd[k], xdot[3:], float(pp[L.PL_VEPS]))
        assert st == 0
        lhs = jacobian_checked(pm, q[k]).T @ (eta * force)
        np.testing.assert_allclose(Y[0] @ theta, lhs, rtol=1e-11, atol=1e-9)


def test_force_samples_are_the_lagged_force_the_second_difference_sees():
    """``amplifier_output`` against the lag integrated finely: the force acting over the two
    periods about each sample, weighted by the triangle of the second difference
    ``q_k+1 - 2 q_k + q_k-1`` (what the pose's acceleration estimate sees), also without a
    lag; the amplifier's state at the sample is not it."""
    from rtctl.analysis.identification.signals import amplifier_output
    rng = np.random.default_rng(6)
    dt, n, sub = 5e-4, 12, 4000
    f = rng.normal(scale=100.0, size=(n, 4))
    bw = np.array([900.0, 300.0, 50.0, np.inf])
    u = (np.arange(sub) + 0.5) / sub                      # midpoints in one period
    acting = np.empty((n, sub, 4))                        # the force inside each period
    amp = f[0].copy()
    for k in range(n):
        decay = np.where(np.isinf(bw), 0.0, np.exp(-2 * np.pi * np.outer(u * dt, np.where(
            np.isinf(bw), 0.0, bw))))
        acting[k] = f[k] + (amp - f[k]) * decay
        amp = f[k] + (amp - f[k]) * np.where(np.isinf(bw), 0.0, np.exp(-2 * np.pi * bw * dt))
    out = amplifier_output(f, dt, bw)
    for k in range(1, n - 1):
        seen = np.mean(acting[k - 1] * u[:, None], axis=0) + np.mean(
            acting[k] * (1.0 - u)[:, None], axis=0)
        np.testing.assert_allclose(out[k], seen, rtol=1e-6, atol=1e-6)
    # the lag matters: its 50 Hz slider differs from the ideal midpoint by far more
    mid = 0.5 * (f[1:] + f[:-1])
    assert np.max(np.abs(out[1:, 2] - mid[:, 2])) > 1.0


def test_screw_lead_of_the_model_and_of_the_card_must_agree():
    """The lead is stated twice (machine.drive_train.screw_lead for the model,
    hal.umac.drive.screw_lead_m for the card's scaling): a config that sets both differently
    is refused with both keys and values named; one set alone, or both equal, loads."""
    from rtctl.config.spec import ConfigErrors
    umac = ROOT / "config" / "umac.yaml"
    assert load_config(umac).machine.drive_train.screw_lead == (0.01,) * 4
    load_config(umac, ["machine.drive_train.screw_lead=[0.01, 0.01, 0.01, 0.01]"])
    load_default(["machine.drive_train.screw_lead=[0.005, 0.005, 0.005, 0.005]"])
    with pytest.raises(ConfigErrors) as exc:
        load_config(umac, ["machine.drive_train.screw_lead=[0.01, 0.01, 0.005, 0.01]"])
    text = str(exc.value)
    assert "machine.drive_train.screw_lead = [0.01, 0.01, 0.005, 0.01]" in text, text
    assert "hal.umac.drive.screw_lead_m = [0.01, 0.01, 0.01, 0.01]" in text, text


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


#: plant P: masses +30 % (I_p +4 %), friction and offsets, the rotors and the amplifier lag of
#: plant.drive_train on (as the controller's model has them)
PLANT = ["plant.mass_scale=1.3", "plant.inertia_scale=0.8",
         "plant.drive_train.friction.viscous=[20,25,15,30]",
         "plant.drive_train.friction.coulomb=[5,6,4,8]",
         "plant.drive_train.force_offset=[10,-10,10,-10]"]
#: a short procedure: one 3 s excitation run (best of 3 designs), one validation run, in memory
SHORT = ["identify.excitation.segments=1", "identify.excitation.segment_s=3",
         "identify.excitation.candidates=3", "identify.validation.segments=1",
         "identify.record_dir=null"]
#: the tracking run: 1 kHz, one cycle of delay, reaching law, gains that pass the gain check
TRACK = ["loop.rate_hz=1000", "hal.sim.delay_cycles=1", "controller.law=reaching",
         "controller.gains.Lambda=[215,215,215]", "controller.gains.k=[88.9,88.9,88.9]",
         "controller.gains.gamma=[20000,20000,200]", "loop.mode=fast", "telemetry.path=null"]
#: the paper's model: no rotors, an ideal screw, no friction or offsets (the defaults)
PAPER = ["machine.drive_train.rotor_inertia=[0,0,0,0]",
         "machine.drive_train.screw_efficiency=[1,1,1,1]"]


def _true_base(cfg, base):
    """The plant's base parameters (the structure ``base`` of the fit)."""
    pl, pdt = build_plant_arrays(cfg), cfg.plant.drive_train
    return base.B @ R.nominal_theta(pl.model, pdt.friction.viscous, pdt.friction.coulomb,
                                    offsets=pdt.force_offset)


def _assert_recovered(r, cfg, z_max: float):
    """Masses and I_p within 3 %, friction within 15 %, offsets within 1.5 N, every error
    within ``z_max`` standard errors."""
    true = _true_base(cfg, r.base)
    err = r.fit.theta - true
    for i, n in enumerate(r.fit.names):
        rel = abs(err[i]) / abs(true[i])
        print(f"{n:<40} {r.fit.theta[i]:11.5g} {true[i]:11.5g} {100 * rel:7.3f} % "
              f"z {err[i] / r.fit.std[i]:6.2f}")
    for i, n in enumerate(r.fit.names):
        if n.startswith(("m_", "I_p")):
            assert abs(err[i]) < 0.03 * abs(true[i]), (n, r.fit.theta[i], true[i])
        elif n.startswith(("Fv", "Fc")):
            assert abs(err[i]) < 0.15 * abs(true[i]), (n, r.fit.theta[i], true[i])
        else:
            assert abs(err[i]) < 1.5, (n, r.fit.theta[i], true[i])
        assert abs(err[i]) < z_max * r.fit.std[i], (n, r.fit.theta[i], true[i], r.fit.std[i])


@pytest.fixture(scope="module")
def short_p(tmp_path_factory):
    """One short identification of plant P on the sim backend, shared by the tests below."""
    from rtctl.bringup.identify import identify
    out = tmp_path_factory.mktemp("identify") / "identified.yaml"
    over = [*PLANT, *SHORT, f"identify.output={out}"]
    cfg = load_default(over)
    return identify(cfg, "sim", signals=False), out, over, cfg


def test_short_identification_recovers_plant_p(short_p):
    """The issue's targets; the standard errors cover the errors."""
    result, _, _, cfg = short_p
    assert result.fit.passed, result.fit.table()
    assert "I_p" in result.fit.names and "m_l3" in result.fit.names    # told apart
    _assert_recovered(result, cfg, z_max=4.0)


def test_short_identification_writes_a_valid_overlay(short_p):
    result, out, _, _ = short_p
    assert result.overlay_path == out and out.exists()
    cfg = load_config([ROOT / "config" / "default.yaml", out])     # loads as an overlay
    assert cfg["machine"]["masses"]["platform"] == pytest.approx(result.theta_full[0])
    assert cfg["machine"]["platform_inertia"] == pytest.approx(result.theta_full[8])
    # the identified model is heavier, as the plant is (+30 %): the total moving mass
    total = sum(result.theta_full[:8]) - result.theta_full[4]
    nominal = sum(build_core_arrays(load_default()).model[[0, 1, 2, 3, 5, 6, 7]])
    assert total == pytest.approx(1.3 * nominal, rel=0.01)


def test_a_failed_check_writes_no_overlay(short_p, tmp_path):
    """The same samples concluded with a condition limit they cannot meet."""
    import copy
    from rtctl.bringup.identify import conclude
    result, _, over, _ = short_p
    fail = tmp_path / "never.yaml"
    cfg = load_default([*over, f"identify.output={fail}", "identify.checks.max_condition=1.0"])
    r = conclude(cfg, copy.copy(result), "sim")
    assert not r.fit.passed and r.overlay_path is None and not fail.exists()
    assert not r.fit.checks["condition"]["ok"] and r.fit.checks["residual"]["ok"]
    assert r.fit.condition == pytest.approx(result.fit.condition)


def _max_tracking_error(files, over) -> np.ndarray:
    """max |e_y|, |e_z| [m] of a circle run on plant P from 1 s on (after the lead-in's
    transient)."""
    from rtctl.runtime.runner import run
    res = run(load_config(files, [*PLANT, *TRACK, *over]), "sim", signals=False)
    assert res.exit_code == 0, res.stop_reason
    rec = res.record
    after = rec["t_s"] >= 1.0
    return np.array([np.max(np.abs(rec[c][after])) for c in ("e_y_m", "e_z_m")])


def test_identified_overlay_tracks_within_50_um_5x_better_than_the_paper_model(short_p):
    """1 kHz, one cycle of delay, plant P: the identified overlay against the paper's model."""
    _, out, _, _ = short_p
    default = ROOT / "config" / "default.yaml"
    ident = _max_tracking_error([default, out], [])
    paper = _max_tracking_error([default], PAPER)
    print("max |e| y, z [mm]: identified", ident * 1e3, "paper's model", paper * 1e3)
    assert np.all(ident <= 0.05e-3), ident
    assert np.all(paper >= 5.0 * ident), (paper, ident)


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
    from rtctl.bringup.identify import run_segments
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
    from rtctl.bringup.identify import identify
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


@pytest.mark.slow
def test_default_procedure_recovers_plant_p(tmp_path):
    """The whole default procedure (4 excitation runs of 6 s, 12 designs, 2 validation runs)."""
    from rtctl.bringup.identify import identify
    cfg = load_default([*PLANT, "identify.record_dir=null",
                        f"identify.output={tmp_path / 'id.yaml'}"])
    pdt = cfg.plant.drive_train
    assert all(x > 0 for x in pdt.rotor_inertia) and all(np.isfinite(pdt.amplifier_bandwidth_hz))
    r = identify(cfg, "sim", signals=False)
    print(r.table())
    assert r.fit.passed
    _assert_recovered(r, cfg, z_max=8.0)
