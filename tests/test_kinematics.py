"""Kinematics: IK, J, Jdot, workspace margins and FK, against twins and identities."""

from __future__ import annotations

import numpy as np
import pytest

from asserts import assert_close, assert_status
from reference import model_twin as tw
from rtctl.model import kinematics as K
from rtctl.model import layout as L

N_POSES = 200


@pytest.fixture(scope="module")
def model():
    m = tw.paper_model()
    m.flags.writeable = False        # as the loop uses it: read-only parameter arrays
    return m


@pytest.fixture(scope="module")
def poses():
    return tw.random_poses(np.random.default_rng(1), N_POSES)


def ik(model, q):
    out = np.empty(4)
    assert_status(K.inverse_kinematics(model, np.ascontiguousarray(q, float), out), what="IK")
    return out


def jac(model, q):
    out = np.empty((4, 3))
    assert_status(K.jacobian(model, np.ascontiguousarray(q, float), out), what="J")
    return out


def fk(model, zs, weights, guess, max_iter=20, tol=1e-13):
    pose, info = np.empty(3), np.empty(2)
    st = K.forward_kinematics(model, zs, weights, np.asarray(guess, float), max_iter, tol,
                              np.zeros(L.WS_SIZE), pose, info)
    return st, pose, info


# ----------------------------------------------------------------------------- IK / J / Jdot
def test_home_pose_matches_the_errata(model):
    zs = ik(model, np.zeros(3))
    assert_close(zs, [0.242828, 0.242828, 0.205083, 0.0], atol=6e-7, what="zs(0)")
    j = jac(model, np.zeros(3))
    assert_close([-j[0, 0], -j[1, 0]], [0.476634, -0.476634], atol=6e-7, what="D1, D2 at 0")


def test_ik_satisfies_the_closure_equations(model, poses):
    r, rb, ln = (model[L.MODEL_RP1:L.MODEL_RP3 + 1], model[L.MODEL_RB1:L.MODEL_RB3 + 1],
                 model[L.MODEL_L1:L.MODEL_L3 + 1])
    for q in poses:
        y, z, b = q
        z1, z2, z3, z4 = ik(model, q)
        assert_close((y - r[0] + rb[0]) ** 2 + (z - z1) ** 2, ln[0] ** 2, atol=1e-15)
        assert_close((y + r[1] - rb[1]) ** 2 + (z - z2) ** 2, ln[1] ** 2, atol=1e-15)
        assert_close((rb[2] - r[2] * np.cos(b)) ** 2 + (z3 - r[2] * np.sin(b) - z) ** 2,
                     ln[2] ** 2, atol=1e-15)
        assert z4 == -y and min(z1 - z, z2 - z, z3 - z - r[2] * np.sin(b)) > 0  # '+' branch


def test_ik_and_jacobians_agree_with_the_twin(model, poses):
    rng = np.random.default_rng(2)
    for q in poses[:60]:
        qd = tw.random_velocities(rng, 1)[0]
        assert_close(ik(model, q), tw.ik_twin(model, q), atol=1e-15, what="IK")
        assert_close(jac(model, q), tw.jacobian_twin(model, q), rtol=1e-13, what="J")
        jd = np.empty((4, 3))
        assert_status(K.jacobian_dot(model, q, qd, jd))
        assert_close(jd, tw.jacobian_dot_twin(model, q, qd), rtol=1e-8, what="Jdot")


def test_jacobian_matches_central_differences_of_ik(model, poses):
    h = 1e-6
    for q in poses:
        fd = np.column_stack([(ik(model, q + h * e) - ik(model, q - h * e)) / (2 * h)
                              for e in np.eye(3)])
        assert_close(jac(model, q), fd, rtol=1e-8, what=f"J at {q}")


def test_jacobian_dot_matches_differences_of_j_along_qd(model, poses):
    rng = np.random.default_rng(3)
    h = 1e-6
    for q in poses:
        qd = tw.random_velocities(rng, 1)[0]
        fd = (jac(model, q + h * qd) - jac(model, q - h * qd)) / (2 * h)
        jd = np.empty((4, 3))
        assert_status(K.jacobian_dot(model, q, qd, jd))
        assert_close(jd, fd, rtol=1e-7, what=f"Jdot at {q}")


def test_outside_the_workspace_is_singular_and_finite(model):
    y_edge = K.workspace_y_range(model)[1]
    for q in ([y_edge + 1e-3, 0.0, 0.0], [0.0, 0.0, 1.7]):
        q = np.array(q)
        zs, j = np.full(4, 7.0), np.empty((4, 3))
        assert_status(K.inverse_kinematics(model, q, zs), L.ST_SINGULAR)
        assert np.all(np.isfinite(zs))
        assert_status(K.jacobian(model, q, j), L.ST_SINGULAR)
        assert np.all(np.isfinite(j))
    jd = np.full((4, 3), 7.0)
    assert_status(K.jacobian_dot(model, np.zeros(3), np.array([0, 0, np.nan]), jd), L.ST_NONFINITE)
    assert np.all(jd == 7.0)
    zs = np.full(4, 7.0)
    assert_status(K.inverse_kinematics(model, np.array([np.nan, 0, 0]), zs), L.ST_NONFINITE)
    assert np.all(zs == 7.0)
    assert abs(y_edge - 0.15326) < 1e-5          # errata: |y| < L1 - (R1 - r1)


# ----------------------------------------------------------------------------- margins
def test_margins_agree_with_the_twin(model, poses):
    out, ws = np.empty(4), np.zeros(L.WS_SIZE)
    for q in poses:
        assert_status(K.workspace_margins(model, q, 0.0, np.inf, ws, out))
        assert_close(out, tw.margins_twin(model, q), rtol=1e-9, what=f"margins at {q}")


def test_margins_flag_near_singular_and_singular(model):
    out, ws = np.empty(4), np.zeros(L.WS_SIZE)
    y_edge = K.workspace_y_range(model)[1]
    near = np.array([y_edge - 1e-4, 0.0, 0.0])
    st = K.workspace_margins(model, near, 0.02, 1e9, ws, out)
    assert_status(st, L.ST_NEAR_SINGULAR)
    assert out[0] < 0.02 and out[1] > 0.5 and np.isfinite(out[3])   # leg 1 at the +y edge
    st = K.workspace_margins(model, np.zeros(3), 0.02, 1.0, ws, out)     # cond always > 1
    assert_status(st, L.ST_NEAR_SINGULAR)
    st = K.workspace_margins(model, np.array([y_edge + 1e-3, 0, 0]), 0.02, 200, ws, out)
    assert_status(st, L.ST_SINGULAR | L.ST_NEAR_SINGULAR)
    assert out[0] < 0 and out[3] == np.inf


# ----------------------------------------------------------------------------- FK
@pytest.mark.parametrize("exclude", [0, 1, 2, 4])
def test_fk_inverts_ik(model, poses, exclude):
    rng = np.random.default_rng(10 + exclude)
    w = K.fk_weights(exclude)
    for q in poses[:80]:
        guess = q + rng.normal(scale=[5e-3, 5e-3, 2e-2])
        st, pose, info = fk(model, ik(model, q), w, guess)
        assert_status(st, what=f"FK exclude={exclude}")
        assert_close(pose, q, atol=1e-11, what="FK(IK(q))")
        assert info[0] < 1e-12 and 1 <= info[1] <= 8


def test_fk_without_slider_3_is_singular(model):
    """beta enters only z3: without slider 3, J^T W J is singular."""
    q = np.array([0.03, 0.01, 0.2])
    st, pose, _ = fk(model, ik(model, q), K.fk_weights(3), q + 1e-3)
    assert_status(st, L.ST_SINGULAR)
    with pytest.raises(ValueError, match="singular"):
        K.forward_kinematics_checked(model, ik(model, q), K.fk_weights(3))


def test_fk_least_squares_agrees_with_the_twin(model, poses):
    rng = np.random.default_rng(4)
    for q in poses[:25]:
        zs = ik(model, q) + rng.normal(scale=2e-5, size=4)
        st, pose, info = fk(model, zs, np.ones(4), q)
        assert_status(st)
        ref = tw.fk_twin(model, zs, np.ones(4), q)
        assert_close(pose, ref, atol=1e-11, what="least-squares pose")
        assert_close(info[0], np.linalg.norm(tw.ik_twin(model, ref) - zs), atol=1e-12)


def test_fk_iteration_cap_reports_not_converged(model):
    q = np.array([0.08, -0.05, 0.3])
    st, pose, info = fk(model, ik(model, q), np.ones(4), np.zeros(3), max_iter=1)
    assert_status(st, L.ST_NOT_CONVERGED)
    assert info[1] == 1 and np.all(np.isfinite(pose))


def test_fk_bad_inputs(model):
    pose, info, ws = np.empty(3), np.empty(2), np.zeros(L.WS_SIZE)
    zs = ik(model, np.zeros(3))
    bad = zs.copy()
    bad[2] = np.nan
    st = K.forward_kinematics(model, bad, np.ones(4), np.zeros(3), 10, 1e-12, ws, pose, info)
    assert_status(st, L.ST_NONFINITE)
    assert np.all(pose == 0.0) and info[0] == np.inf
    st = K.forward_kinematics(model, zs, np.array([1, -1, 1, 1.0]), np.zeros(3), 10, 1e-12, ws,
                              pose, info)
    assert_status(st, L.ST_BAD_INPUT)
    # a warm start outside the workspace falls back to y = beta = 0
    st = K.forward_kinematics(model, zs, np.ones(4), np.array([0.5, 0, 0]), 20, 1e-12, ws, pose,
                              info)
    assert_status(st)
    assert_close(pose, np.zeros(3), atol=1e-12)


# ----------------------------------------------------------------------------- observability
def test_left_null_space_of_j_has_no_slider_3_component(model, poses):
    for q in poses[:40]:
        j = jac(model, q)
        n = np.array([1.0, -1.0, 0.0, j[0, 0] - j[1, 0]])   # [1, -1, 0, D2 - D1]
        assert_close(j.T @ n, np.zeros(3), atol=1e-14, what="J^T n")
        u = np.linalg.svd(j)[0][:, 3]                     # the 1-D left null space, from SVD
        assert abs(u[2]) < 1e-12 and abs(abs(u @ n) - np.linalg.norm(n)) < 1e-12


@pytest.mark.parametrize("slider", [0, 1, 2, 3])
def test_encoder_residual_sees_offsets_on_sliders_1_2_4_only(model, slider):
    rng = np.random.default_rng(20 + slider)
    delta = 1e-3
    for q in tw.random_poses(rng, 20):
        zs = ik(model, q)
        zs[slider] += delta
        st, pose, info = fk(model, zs, np.ones(4), q)
        assert_status(st)
        j = jac(model, q)
        n = np.array([1.0, -1.0, 0.0, j[0, 0] - j[1, 0]])
        # first order: residual = |projection of the offset on the left null space|
        expected = delta * abs(n[slider]) / np.linalg.norm(n)
        assert_close(info[0], expected, rtol=2e-2, atol=1e-9, what=f"residual, slider {slider + 1}")
        if slider == 2:
            assert info[0] < 1e-9 and abs(pose[2] - q[2]) > 1e-3    # absorbed into beta
        else:
            assert info[0] > 0.3 * delta


@pytest.mark.parametrize("exclude", [1, 2, 4])
def test_three_slider_residual_is_the_disagreement_of_the_fourth(model, exclude):
    q = np.array([0.04, -0.02, 0.1])
    zs = ik(model, q)
    zs[exclude - 1] += 2e-4
    st, pose, info = fk(model, zs, K.fk_weights(exclude), q)
    assert_status(st)
    assert_close(pose, q, atol=1e-11)
    assert_close(info[0], 2e-4, rtol=1e-9)


# ----------------------------------------------------------------------------- wrappers
def test_wrappers_validate_and_agree(model):
    q = np.array([0.05, 0.01, 0.2])
    assert_close(K.inverse_kinematics_checked(model, q), ik(model, q), atol=0)
    assert_close(K.jacobian_checked(model, q), jac(model, q), atol=0)
    fk = K.forward_kinematics_checked(model, ik(model, q), pose_guess=q + 1e-3)
    assert_close(fk.pose, q, atol=1e-11)
    assert 0.0 <= fk.residual < 1e-12 and isinstance(fk.iterations, int) and fk.iterations >= 1
    with pytest.raises(ValueError, match=r"pose\[0\] \(y\) = 0.2 m: allowed range"):
        K.inverse_kinematics_checked(model, [0.2, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"beta"):
        K.jacobian_checked(model, [0.0, 0.0, 2.0])
    with pytest.raises(ValueError, match=r"pose: shape"):
        K.inverse_kinematics_checked(model, [0.0, 0.0])
    with pytest.raises(ValueError, match=r"qd = .*finite"):
        K.jacobian_dot_checked(model, q, [np.inf, 0, 0])
    bad = np.array(model)
    bad[L.MODEL_L2] = 0.0
    with pytest.raises(ValueError, match=r"model\[MODEL_L2\] = 0.0"):
        K.inverse_kinematics_checked(bad, q)
    with pytest.raises(ValueError, match=r"exclude = 5"):
        K.fk_weights(5)
    with pytest.raises(ValueError, match="did not converge"):
        K.forward_kinematics_checked(model, ik(model, q), max_iter=1)
