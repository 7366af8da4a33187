"""Dynamics: M, C, G and the energies, against the geometric twin and Lagrangian identities."""

from __future__ import annotations

import numpy as np
import pytest

from asserts import assert_close, assert_skew, assert_spd, assert_status
from reference import model_twin as tw
from rtctl.model import dynamics as D
from rtctl.model import kinematics as K
from rtctl.model import layout as L


def _model(kind):
    if kind == "paper":
        m = tw.paper_model()
    elif kind == "leg_rot":
        m = tw.paper_model(leg_rot=1.0)
    else:                                   # unequal legs, leg rotation on
        m = tw.perturbed_model(np.random.default_rng(7))
        m[L.MODEL_LEG_ROT] = 1.0 if kind == "unequal_rot" else 0.0
    m.flags.writeable = False
    return m


MODELS = ["paper", "leg_rot", "unequal", "unequal_rot"]


@pytest.fixture(scope="module", params=MODELS)
def model(request):
    return _model(request.param)


def _poses(model, n, seed):
    """Random poses in the test box, kept well inside this machine's workspace."""
    rng = np.random.default_rng(seed)
    out, m4, ws = [], np.empty(4), np.zeros(L.WS_SIZE)
    while len(out) < n:
        q = tw.random_poses(rng, 1)[0]
        K.workspace_margins(model, q, 0.0, np.inf, ws, m4)
        if m4[:3].min() > 0.05:
            out.append(q)
    return np.array(out), tw.random_velocities(rng, n)


def terms(model, q, qd):
    mm, cc, gg = np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    assert_status(D.dynamics_terms(model, q, qd, mm, cc, gg), what="dynamics_terms")
    return mm, cc, gg


def mass(model, q):
    out = np.empty((3, 3))
    assert_status(D.mass_matrix(model, q, out), what="mass_matrix")
    return out


# ----------------------------------------------------------------------------- identities
def test_mass_matrix_is_symmetric_positive_definite(model):
    poses, _ = _poses(model, 100, 1)
    for q in poses:
        assert_spd(mass(model, q), rtol=0.0, what=f"M at {q}")


def test_mdot_minus_2c_is_skew_symmetric(model):
    poses, vels = _poses(model, 60, 2)
    h = 1e-6
    for q, qd in zip(poses, vels):
        mdot = (mass(model, q + h * qd) - mass(model, q - h * qd)) / (2 * h)
        _, cc, _ = terms(model, q, qd)
        assert_skew(mdot - 2 * cc, atol=1e-6 * max(1.0, np.abs(mdot).max()), what="Mdot - 2C")


def test_c_qd_is_the_lagrangian_velocity_term(model):
    """C qd = Mdot qd - 1/2 d(qd^T M qd)/dq (Lagrange's equations)."""
    poses, vels = _poses(model, 60, 3)
    h = 1e-6
    for q, qd in zip(poses, vels):
        mdot = (mass(model, q + h * qd) - mass(model, q - h * qd)) / (2 * h)
        dt_dq = np.array([(D.kinetic_energy(model, q + h * e, qd)
                           - D.kinetic_energy(model, q - h * e, qd)) / (2 * h) for e in np.eye(3)])
        _, cc, _ = terms(model, q, qd)
        assert_close(cc @ qd, mdot @ qd - dt_dq, rtol=1e-6, atol=1e-8, what="C qd")


def test_gravity_is_the_gradient_of_the_potential(model):
    poses, _ = _poses(model, 60, 4)
    h = 1e-6
    for q in poses:
        fd = np.array([(D.potential_energy(model, q + h * e) - D.potential_energy(model, q - h * e))
                       / (2 * h) for e in np.eye(3)])
        _, _, gg = terms(model, q, np.zeros(3))
        assert_close(gg, fd, rtol=1e-8, what=f"G at {q}")


def test_kinetic_energy_is_the_quadratic_form(model):
    poses, vels = _poses(model, 30, 5)
    for q, qd in zip(poses, vels):
        assert_close(D.kinetic_energy(model, q, qd), 0.5 * qd @ mass(model, q) @ qd, rtol=1e-14)


# ----------------------------------------------------------------------------- twins
def test_kernels_agree_with_the_geometric_twin(model):
    poses, vels = _poses(model, 15, 6)
    for q, qd in zip(poses, vels):
        mm, cc, gg = terms(model, q, qd)
        assert_close(mm, tw.mass_matrix_twin(model, q), rtol=1e-12, what="M vs twin")
        assert_close(cc, tw.coriolis_twin(model, q, qd), rtol=1e-7, atol=1e-9, what="C vs twin")
        assert_close(gg, tw.gravity_twin(model, q), rtol=1e-12, what="G vs twin")
        assert_close(D.kinetic_energy(model, q, qd), tw.kinetic_twin(model, q, qd), rtol=1e-12)
        assert_close(D.potential_energy(model, q), tw.potential_twin(model, q), rtol=1e-12)


def test_single_kernels_equal_dynamics_terms(model):
    poses, vels = _poses(model, 10, 8)
    for q, qd in zip(poses, vels):
        mm, cc, gg = terms(model, q, qd)
        c1, g1 = np.empty((3, 3)), np.empty(3)
        assert_status(D.coriolis_matrix(model, q, qd, c1))
        assert_status(D.gravity_vector(model, q, g1))
        assert np.array_equal(mass(model, q), mm) and np.array_equal(c1, cc)
        assert np.array_equal(g1, gg)


# ----------------------------------------------------------------------------- model facts
def test_home_pose_values_from_the_errata():
    m = _model("paper")
    mm = mass(m, np.zeros(3))
    assert_close(mm[2, 2], 0.5276, atol=1e-4, what="M33(0)")
    assert_close(m[L.MODEL_IP], 0.039046, atol=1e-6, what="I_p")
    _, _, gg = terms(m, np.zeros(3), np.zeros(3))
    assert_close(gg[0], 0.0, atol=1e-12, what="G1(0): symmetric machine")
    assert mm[0, 1] == pytest.approx(0.0, abs=1e-12)


def test_leg_rotation_adds_positive_inertia_in_y_and_beta_only():
    base, rot = _model("paper"), _model("leg_rot")
    poses, _ = _poses(base, 20, 9)
    for q in poses:
        diff = mass(rot, q) - mass(base, q)
        assert np.all(np.diag(diff)[[0, 2]] > 0) and diff[1, 1] == 0
        assert_close(diff - np.diag(np.diag(diff)), np.zeros((3, 3)), atol=1e-15)


def test_zero_gravity_gives_zero_g_and_u():
    m = tw.paper_model(g=0.0)
    _, _, gg = terms(m, np.array([0.05, 0.02, 0.1]), np.zeros(3))
    assert np.all(gg == 0.0) and D.potential_energy(m, np.array([0.05, 0.02, 0.1])) == 0.0


def test_bad_inputs_give_statuses_and_errors():
    m = _model("paper")
    out, q = np.empty((3, 3)), np.array([0.2, 0.0, 0.0])       # y beyond the edge 0.153 m
    assert_status(D.mass_matrix(m, q, out), L.ST_SINGULAR)
    assert np.all(np.isfinite(out))
    assert np.isnan(D.kinetic_energy(m, q, np.ones(3))) and np.isnan(D.potential_energy(m, q))
    gg = np.full(3, 5.0)
    assert_status(D.gravity_vector(m, np.array([0, np.nan, 0]), gg), L.ST_NONFINITE)
    assert np.all(gg == 5.0)
    cc = np.empty((3, 3))
    assert_status(D.coriolis_matrix(m, np.zeros(3), np.array([0, 0, np.inf]), cc), L.ST_NONFINITE)
    weird = tw.paper_model(leg_rot=0.5)
    assert_status(D.mass_matrix(weird, np.zeros(3), out), L.ST_BAD_INPUT)
    with pytest.raises(ValueError, match=r"MODEL_LEG_ROT\] = 0.5"):
        D.mass_matrix_checked(weird, np.zeros(3))
    with pytest.raises(ValueError, match=r"pose\[0\] \(y\) = 0.2"):
        D.dynamics_terms_checked(m, q, np.zeros(3))
    mm, cc, gg = D.dynamics_terms_checked(m, np.zeros(3), np.zeros(3))
    assert_close(mm, D.mass_matrix_checked(m, np.zeros(3)), atol=0)
    t, u = D.energies_checked(m, np.zeros(3), np.array([0.1, 0, 0]))
    assert_close(t, 0.5 * 0.01 * mm[0, 0], rtol=1e-14)


def test_h3_two_recorded_orders_are_one_quantity():
    """H3 = dz_G3/dbeta (the centre of leg 3): M sums it as r3 cos(beta) - D3/2, G3 as
    K3 + D3/2; each bit for bit in its own order, both the derivative of z_G3."""
    from rtctl.model import legs as LG
    model = tw.paper_model()
    geo = LG.geometry(model)
    rng = np.random.default_rng(31)
    for q in tw.random_poses(rng, 50):
        lt = LG.legs(geo, float(q[0]), float(q[2]))
        assert D.h3_of_legs(geo, lt) == geo.rp3 * lt.cb - 0.5 * lt.d3
        assert D.h3_of_k3(lt) == lt.k3 + 0.5 * lt.d3
        # z_G3 = z + r3 sin(beta) + s3 / 2: its beta derivative by central differences
        h = 1e-6
        zg = [geo.rp3 * np.sin(b) + 0.5 * LG.legs(geo, float(q[0]), b).s3
              for b in (float(q[2]) - h, float(q[2]) + h)]
        fd = (zg[1] - zg[0]) / (2 * h)
        assert D.h3_of_legs(geo, lt) == pytest.approx(fd, rel=1e-6, abs=1e-9)
        assert D.h3_of_k3(lt) == pytest.approx(D.h3_of_legs(geo, lt), rel=1e-12, abs=1e-15)
