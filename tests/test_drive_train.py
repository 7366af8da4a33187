"""The drive train (rtctl/model/drive_train.py, docs/model.md section 8): reflected rotor inertia in
M and C, amplifier lag, screw efficiency, force offset and friction in the plant, and their
inverse in the controller's feedforward."""

from __future__ import annotations

import math

import numpy as np
import pytest

from asserts import assert_close
from reference.model_twin import (
    drive_slider_force_twin, jacobian_dot_twin, jacobian_twin, mass_matrix_twin, paper_model,
)
from rtctl.model import layout as L
from rtctl.config.build import build_core_arrays, build_plant_arrays
from rtctl.config.loader import load_default
from rtctl.model.drive_train import drive_command_checked, reflected_inertia
from rtctl.model.dynamics import (
    coriolis_matrix_checked, dynamics_terms_checked, energies_checked, gravity_vector_checked,
    mass_matrix_checked,
)
from sim_hal import plant as P

MR = np.array([64.35, 60.0, 55.0, 70.0])    # reflected inertias [kg], unequal on purpose


def _rotor_model(mr=MR, g=9.81):
    m = paper_model()
    m[L.MODEL_MR1:L.MODEL_MR4 + 1] = mr
    m[L.MODEL_G] = g
    return m


def _poses(n=6, seed=3):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-0.1, 0.1, n), rng.uniform(-0.08, 0.08, n),
                            rng.uniform(-0.4, 0.4, n)])


def test_reflected_inertia_is_j_times_screw_ratio_squared():
    assert reflected_inertia(1.63e-4, 0.01) == pytest.approx(1.63e-4 * (2 * math.pi / 0.01) ** 2)
    assert reflected_inertia(1.63e-4, 0.01) == pytest.approx(64.35, rel=1e-3)
    with pytest.raises(ValueError, match="screw_lead"):
        reflected_inertia([1e-4] * 4, [0.01, 0.0, 0.01, 0.01])


def test_rotor_adds_jt_diag_mr_j_to_m_and_nothing_to_g():
    m0, m1 = paper_model(), _rotor_model()
    for q in _poses():
        j = jacobian_twin(m1, q)
        M1 = mass_matrix_checked(m1, q)
        assert_close(M1 - mass_matrix_checked(m0, q), j.T @ np.diag(MR) @ j, rtol=1e-12,
                     what="M(rotors) - M = J^T diag(m_r) J")
        assert_close(M1, mass_matrix_twin(m1, q), rtol=1e-9, what="M against the body-point twin")
        assert np.all(np.linalg.eigvalsh(M1) > 0.0)
        assert_close(gravity_vector_checked(m1, q), gravity_vector_checked(m0, q), rtol=0,
                     what="G")


def test_rotor_coriolis_identities():
    """Mdot - 2C skew; the rotor's share of C qd is J^T diag(m_r) Jdot qd (and it is what the
    energy gives: d/dt (J^T m_r J qd) - 1/2 d(qd^T J^T m_r J qd)/dq at qdd = 0)."""
    m0, m1 = paper_model(), _rotor_model()
    rng = np.random.default_rng(5)
    h = 1e-6
    for q in _poses():
        qd = rng.uniform(-0.5, 0.5, 3)
        C1 = coriolis_matrix_checked(m1, q, qd)
        mdot = (mass_matrix_checked(m1, q + h * qd) - mass_matrix_checked(m1, q - h * qd)) / (2 * h)
        skew = mdot - 2 * C1
        assert_close(skew + skew.T, np.zeros((3, 3)), atol=1e-6 * np.abs(mdot).max() + 1e-9,
                     what="Mdot - 2C skew")
        j, jd = jacobian_twin(m1, q), jacobian_dot_twin(m1, q, qd)
        rotor = (C1 - coriolis_matrix_checked(m0, q, qd)) @ qd
        assert_close(rotor, j.T @ np.diag(MR) @ jd @ qd, rtol=1e-6, atol=1e-9,
                     what="rotor share of C qd")


def test_unforced_frictionless_plant_with_rotors_conserves_energy():
    m = _rotor_model(g=9.81)
    pl = P.plant_params(amplifier_bandwidth=500.0)      # a lagging amplifier at zero force
    s = P.plant_state([0.02, 0.01, 0.1], qd=[0.3, -0.2, 1.0])
    e0 = sum(energies_checked(m, s[:3], s[3:6]))
    ws = np.zeros(P.PLANT_WS_MIN)
    for k in range(1, 201):
        assert P.plant_step(m, pl, s, np.zeros(4), k * 1e-3, ws) == L.ST_OK
    e1 = sum(energies_checked(m, s[:3], s[3:6]))
    assert abs(e1 - e0) <= 1e-8 * abs(e0)
    assert abs(s[3:6]).max() > 0.01           # it moved


def test_amplifier_lag_is_exact_first_order_and_splits():
    m = _rotor_model(g=0.0)
    bw = np.array([100.0, 300.0, 900.0, np.inf])
    pl = P.plant_params(amplifier_bandwidth=bw, force_saturation=1000.0)
    f = np.array([40.0, -25.0, 10.0, 5000.0])              # the last one saturates
    ws = np.zeros(P.PLANT_WS_MIN)
    a = P.plant_state([0.0, 0.0, 0.0], amp_forces=[5.0, 0.0, -3.0, 0.0])
    b = a.copy()
    t = 1.7e-3                                             # not a multiple of the substep
    assert P.plant_step(m, pl, a, f, t, ws) == L.ST_OK
    assert P.plant_step(m, pl, b, f, 0.6e-3, ws) == L.ST_OK
    assert P.plant_step(m, pl, b, f, t, ws) == L.ST_OK
    fc = np.minimum(f, 1000.0)
    decay = np.exp(-2 * np.pi * np.where(np.isinf(bw), 1e300, bw) * t)
    expect = fc + (np.array([5.0, 0.0, -3.0, 0.0]) - fc) * decay
    assert_close(a[L.PS_FAMP:L.PS_FAMP + 4], expect, rtol=1e-12, what="F_amp(t)")
    assert_close(b[:L.PS_FAMP + 4], a[:L.PS_FAMP + 4], rtol=1e-9, atol=1e-15, what="split step")


def test_efficiency_offset_and_friction_enter_the_plant_at_the_sliders():
    m = _rotor_model()
    eta, off = np.array([0.9, 0.8, 0.95, 0.85]), np.array([10.0, -5.0, 3.0, -2.0])
    pl = P.plant_params(efficiency=eta, force_offset=off, viscous=20.0, coulomb=5.0,
                        smoothing_speed=1e-3)
    q, qd = np.array([0.03, -0.02, 0.2]), np.array([0.1, -0.2, 0.5])
    f = np.array([300.0, 250.0, 400.0, -100.0])
    xd = np.zeros(6)
    assert P.plant_derivative(m, pl, np.r_[q, qd], f, 0.0, np.zeros(P.PLANT_WS_MIN), xd) == 0
    j = jacobian_twin(m, q)
    v = j @ qd
    fs = eta * f + off - 20.0 * v - 5.0 * np.tanh(v / 1e-3)
    M, C, G = dynamics_terms_checked(m, q, qd)
    assert_close(xd[3:], np.linalg.solve(M, j.T @ fs - C @ qd - G), rtol=1e-9, what="qdd")


@pytest.fixture(scope="module")
def drive_cfg():
    return load_default([
        "machine.drive_train.screw_efficiency=[0.9, 0.8, 0.85, 0.95]",
        "machine.drive_train.force_offset=[4, -3, 2, -1]",
        "machine.drive_train.friction.viscous=[20, 10, 15, 5]",
        "machine.drive_train.friction.coulomb=[5, 4, 3, 2]",
        "plant.drive_train.rotor_inertia=[1e-4, 2e-4, 3e-4, 4e-4]",
        "plant.drive_train.screw_lead=[0.01, 0.02, 0.005, 0.01]",
        "plant.drive_train.force_offset=[1, 2, 3, 4]",
        "plant.drive_train.amplifier_bandwidth_hz=[500, 600, 700, .inf]"])


def test_config_builds_the_drive_train_slots(drive_cfg):
    core, pa = build_core_arrays(drive_cfg), build_plant_arrays(drive_cfg)
    d = core.params[L.OFF_DRIVE:L.OFF_DRIVE + L.DRV_SIZE]
    np.testing.assert_array_equal(d[L.DRV_ETA:L.DRV_ETA + 4], [0.9, 0.8, 0.85, 0.95])
    np.testing.assert_array_equal(d[L.DRV_FOFF:L.DRV_FOFF + 4], [4, -3, 2, -1])
    np.testing.assert_array_equal(d[L.DRV_VISC:L.DRV_VISC + 4], [20, 10, 15, 5])
    np.testing.assert_array_equal(d[L.DRV_COUL:L.DRV_COUL + 4], [5, 4, 3, 2])
    np.testing.assert_array_equal(d[L.DRV_AMP_BW:L.DRV_AMP_BW + 4], [900.0] * 4)
    assert_close(core.model[L.MODEL_MR1:L.MODEL_MR4 + 1],
                 [1.63e-4 * (2 * math.pi / 0.01) ** 2] * 4, rtol=1e-15)
    assert_close(pa.model[L.MODEL_MR1:L.MODEL_MR4 + 1],
                 np.array([1e-4, 2e-4, 3e-4, 4e-4]) * (2 * math.pi
                                                        / np.array([0.01, 0.02, 0.005, 0.01])) ** 2,
                 rtol=1e-15)
    np.testing.assert_array_equal(pa.plant[L.PL_FOFF:L.PL_FOFF + 4], [1, 2, 3, 4])
    np.testing.assert_array_equal(pa.plant[L.PL_AMP_BW:L.PL_AMP_BW + 4], [500, 600, 700, np.inf])
    np.testing.assert_array_equal(pa.plant[L.PL_ETA:L.PL_ETA + 4], [0.9] * 4)


def test_feedforward_inverts_the_modelled_drive_train(drive_cfg):
    params = build_core_arrays(drive_cfg).params
    rng = np.random.default_rng(11)
    m = params[:L.MODEL_SIZE]
    for q in _poses(4):
        j = jacobian_twin(m, q)
        qd_ref, f = rng.uniform(-0.3, 0.3, 3), rng.uniform(-500, 500, 4)
        cmd = drive_command_checked(params, j, qd_ref, f)
        assert_close(drive_slider_force_twin(params[L.OFF_DRIVE:], j, qd_ref, cmd), f,
                     rtol=1e-12, atol=1e-9, what="slider force of the command")
        assert np.all(np.abs(cmd - f) > 1.0)                # the drive train is not trivial


def test_gain_check_carries_the_amplifier_lag():
    from rtctl.analysis import gaincheck as gc
    one = "gain_check.poses=[[0.0, 0.0, 0.0]]"
    lm = gc.LoopModel(load_default([one]))
    assert lm.lag and lm.size(0) == 12 + 3 + 4
    assert not gc.LoopModel(load_default(
        [one, "machine.drive_train.amplifier_bandwidth_hz=[.inf, .inf, .inf, .inf]"])).lag
    assert gc.check_gains(load_default([one]), 0).ok
    slow = gc.check_gains(load_default(
        [one, "machine.drive_train.amplifier_bandwidth_hz=[100, 100, 100, 100]"]), 0)
    assert not slow.ok


# ----------------------------------------------------------------------------- the motor chain
def _chain_values(n=200, seed=11):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-3000.0, 3000.0, n), rng.uniform(0.002, 0.02, n),
            rng.uniform(0.6, 0.98, n), rng.uniform(0.5, 5.0, n), rng.uniform(2.0, 10.0, n),
            rng.uniform(1.0, 32767.0, n))


def test_motor_chain_helpers_keep_their_order_of_operations():
    """Each helper of the force -> torque -> volts -> DAC -> percent chain, bit for bit against
    the expression the UMAC scale and the card emulator were recorded with."""
    from rtctl.model import drive_train as D
    for f, lead, eta, t_amp, v_amp, i69 in zip(*_chain_values()):
        t = f * lead / (2.0 * math.pi * eta)
        assert D.motor_torque_from_force(f, lead, eta) == t
        assert D.force_from_motor_torque(t, lead, eta) == t * 2.0 * math.pi * eta / lead
        v = t / t_amp * v_amp
        assert D.volts_from_torque(t, t_amp, v_amp) == v
        assert D.torque_from_volts(v, t_amp, v_amp) == max(-1.0, min(1.0, v / v_amp)) * t_amp
        dac = v / 10.0 * 32767.0
        assert D.dac_from_volts(v) == dac
        assert D.volts_from_dac(dac) == dac / 32767.0 * 10.0
        assert D.percent_from_dac(dac, i69) == 100.0 * dac / i69
        assert D.dac_from_percent(f / 30.0, i69) == f / 30.0 / 100.0 * i69
    assert D.percent_from_dac(5.0, 0.0) == 0.0
    assert np.array_equal(D.amplifier_torque([2.0, 3.0, 4.0, 5.0], 80), [1.6, 2.4, 3.2, 4.0])


def test_motor_chain_helpers_invert_each_other_and_the_amplifier_saturates():
    from rtctl.model import drive_train as D
    for f, lead, eta, t_amp, v_amp, i69 in zip(*_chain_values(seed=12)):
        t = D.motor_torque_from_force(f, lead, eta)
        assert D.force_from_motor_torque(t, lead, eta) == pytest.approx(f, rel=1e-13)
        v = D.volts_from_torque(t, t_amp, v_amp)
        back = D.torque_from_volts(D.volts_from_dac(D.dac_from_volts(v)), t_amp, v_amp)
        assert back == pytest.approx(t if abs(v) <= v_amp else math.copysign(t_amp, v),
                                     rel=1e-13)
        dac = D.dac_from_volts(v)
        pct = D.percent_from_dac(dac, i69)
        assert D.dac_from_percent(pct, i69) == pytest.approx(dac, rel=1e-13)
    # 1 N m at 2 N m full torque: half of V_amp; 10 V is full scale
    assert D.volts_from_torque(1.0, 2.0, 8.0) == 4.0
    assert D.volts_from_dac(32767.0) == 10.0


def test_umac_scale_is_the_model_chain():
    """hal.umac.scaling's percent per newton is the chain of rtctl.model.drive_train."""
    from hal.umac.scaling import SC_PCT_PER_N, build_scale
    from rtctl.model import drive_train as D
    from rtctl.config.loader import config_from_dict
    u = config_from_dict({})["hal"]["umac"]
    drive, sign = u["drive"], np.asarray(u["motors"]["sign"], float)
    scale = build_scale(u)
    t_amp = D.amplifier_torque(drive["motor_max_torque_nm"],
                               drive["amplifier_torque_percent_at_max_volts"])
    for i in range(4):
        t = D.motor_torque_from_force(1000.0 * sign[i], drive["screw_lead_m"][i],
                                      drive["screw_efficiency"][i])
        v = D.volts_from_torque(t, t_amp[i], drive["amplifier_max_torque_at_volts"])
        pct = D.percent_from_dac(D.dac_from_volts(v), float(drive["ixx69"][i]))
        assert 1000.0 * scale[SC_PCT_PER_N + i] == pytest.approx(pct, rel=1e-12)
