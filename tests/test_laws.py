"""Control laws: kernels against the NumPy twin, and the identities each law is built on."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from rtctl.model import layout as L
from rtctl.control import laws
from rtctl.model.dynamics import dynamics_terms_checked
from reference.law_twin import (
    advance_twin, coupling_twin, gains_vector, law_twin, sigma_twin,
)
from reference.model_twin import paper_model, random_poses, random_velocities

RNG_SEED = 20240611


def _opts(ctrl=L.CTRL_ASMC, law=L.LAW_PRINTED, sigma=L.SIGMA_PAPER, switch=L.SWITCH_SGN,
          rho=L.RHO_NORM2, adapt=L.ADAPT_DIAG):
    o = np.zeros(L.OPT_SIZE, dtype=np.int64)
    o[L.OPT_CONTROLLER], o[L.OPT_LAW], o[L.OPT_SIGMA] = ctrl, law, sigma
    o[L.OPT_SWITCH], o[L.OPT_RHO_NORM], o[L.OPT_ADAPT] = switch, rho, adapt
    return o


ALL_OPTS = [
    _opts(L.CTRL_ASMC, law, sigma, sw, rn, ad)
    for law, sigma, sw, rn, ad in itertools.product(
        (L.LAW_PRINTED, L.LAW_REACHING), (L.SIGMA_PAPER, L.SIGMA_PROJECTOR),
        (L.SWITCH_SGN, L.SWITCH_SAT), (L.RHO_NORM2, L.RHO_PER_AXIS), (L.ADAPT_DIAG, L.ADAPT_FULL))
] + [_opts(c, sw) for c in (L.CTRL_SMC,) for sw in (L.SWITCH_SGN, L.SWITCH_SAT)] + [
    _opts(L.CTRL_PDG), _opts(L.CTRL_CTPD)]


def _random_case(rng, model):
    q = random_poses(rng, 1)[0]
    qdot = random_velocities(rng, 1)[0]
    M, C, G = dynamics_terms_checked(model, q, qdot)
    return dict(
        qd=q + rng.normal(0, 0.01, 3), qd_dot=qdot + rng.normal(0, 0.1, 3),
        qd_ddot=rng.normal(0, 2.0, 3), q=q, qdot=qdot, alpha=rng.uniform(-np.pi, np.pi),
        M=M, C=C, G=G, rho=rng.normal(0, 1e-3, 3), tau_hat=rng.normal(0, 20.0, 3))


def _random_gains(rng):
    return gains_vector(Gamma=rng.uniform(0, 1, 3), Lambda=rng.uniform(50, 800, 3),
                        k=rng.uniform(10, 500, 3), k_w=rng.uniform(0, 50, 3),
                        k_f=-rng.uniform(0.5, 20, 3), gamma=rng.uniform(1, 3000, 3),
                        phi=rng.uniform(1e-3, 1e-1, 3), k_sw=rng.uniform(0, 300, 3),
                        kp=rng.uniform(1e2, 1e5, 3), kd=rng.uniform(1, 1e3, 3),
                        tau_hat_max=rng.uniform(10, 100, 3))


@pytest.fixture(scope="module")
def model():
    return paper_model()


def test_kernel_matches_twin_for_every_option(model):
    rng = np.random.default_rng(RNG_SEED)
    dt = 5e-4
    for opts in ALL_OPTS:
        for _ in range(15):
            gains = _random_gains(rng)
            case = _random_case(rng, model)
            r = laws.control_law_checked(gains, opts, dt=dt, **case)
            assert r["status"] == L.ST_OK, (opts, r["status"])
            tau, e, s, A = law_twin(gains, opts, **case)
            np.testing.assert_allclose(r["tau"], tau, rtol=1e-10, atol=1e-8 * np.abs(tau).max())
            np.testing.assert_allclose(r["e"], e, atol=1e-15)
            np.testing.assert_allclose(r["s"], s, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(r["A"], A, atol=1e-15)
            if opts[L.OPT_CONTROLLER] == L.CTRL_ASMC:
                rho1, th1 = advance_twin(gains, opts[L.OPT_ADAPT], case["rho"], case["tau_hat"],
                                         dt, A, s)
                np.testing.assert_allclose(r["rho"], rho1, rtol=1e-12, atol=1e-18)
                np.testing.assert_allclose(r["tau_hat"], th1, rtol=1e-12, atol=1e-12)
            else:   # the baselines carry no integral state
                np.testing.assert_array_equal(r["rho"], case["rho"])
                np.testing.assert_array_equal(r["tau_hat"], case["tau_hat"])


def test_projector_sigma_is_the_contour_error_vector():
    rng = np.random.default_rng(1)
    gains = gains_vector()
    sig, A = np.zeros((3, 3)), np.zeros((3, 3))
    for alpha in rng.uniform(-np.pi, np.pi, 50):
        laws.sync_matrices(gains, L.SIGMA_PROJECTOR, alpha, sig, A)
        np.testing.assert_allclose(sig, sig.T, atol=1e-15)
        np.testing.assert_allclose(sig @ sig, sig, atol=1e-15)       # projector
        e = rng.normal(size=3)
        ec = laws.contour_error(e, alpha)
        n = np.array([-np.sin(alpha), np.cos(alpha)])
        np.testing.assert_allclose((sig @ e)[:2], ec * n, atol=1e-15)  # corrected eq. (27)
        assert (sig @ e)[2] == e[2]
        tangent = np.array([np.cos(alpha), np.sin(alpha), 0.0])
        assert abs(laws.contour_error(tangent, alpha)) < 1e-15       # along the path: none
        assert math.isclose(laws.contour_error(np.r_[n, 0.0], alpha), 1.0, rel_tol=1e-14)


def test_printed_sigma_has_the_errata_eigenvalues():
    gains = gains_vector()
    sig, A = np.zeros((3, 3)), np.zeros((3, 3))
    for alpha in np.linspace(-3, 3, 13):
        laws.sync_matrices(gains, L.SIGMA_PAPER, alpha, sig, A)
        ev = np.sort(np.linalg.eigvals(sig).real)
        np.testing.assert_allclose(ev, np.sort([0.0, np.cos(2 * alpha), 1.0]), atol=1e-12)
        np.testing.assert_allclose(sig, sigma_twin(L.SIGMA_PAPER, alpha), atol=1e-15)
        np.testing.assert_allclose(A[0, 0], 1 - 0.3 * np.sin(alpha) ** 2, atol=1e-15)


def test_printed_law_closed_loop_identity(model):
    """With (35) on the exact model: M r_dot + C r = -k s - w + tau_d - tau_hat, and s = A r
    (r = edot + Lambda e) when Lambda is a multiple of I (the paper's gains)."""
    rng = np.random.default_rng(2)
    for _ in range(40):
        gains = _random_gains(rng)
        gains[L.GAIN_LAMBDA:L.GAIN_LAMBDA + 3] = rng.uniform(50, 800)
        opts = _opts(law=L.LAW_PRINTED, sigma=rng.integers(0, 2), rho=rng.integers(0, 2))
        c = _random_case(rng, model)
        r = laws.control_law_checked(gains, opts, **c)
        tau_d = rng.normal(0, 10, 3)
        qdd = np.linalg.solve(c["M"], r["tau"] - tau_d - c["G"] - c["C"] @ c["qdot"])
        lam = gains[L.GAIN_LAMBDA:L.GAIN_LAMBDA + 3]
        edot = c["qd_dot"] - c["qdot"]
        rvec = edot + lam * r["e"]
        rdot = c["qd_ddot"] - qdd + lam * edot
        np.testing.assert_allclose(r["s"], r["A"] @ rvec, rtol=1e-12, atol=1e-12)
        w = laws.control_law_checked(gains, opts, **c)["tau"] - laws.control_law_checked(
            gains, opts, **{**c, "rho": np.zeros(3)})["tau"]
        lhs = c["M"] @ rdot + c["C"] @ rvec
        rhs = -gains[L.GAIN_K:L.GAIN_K + 3] * r["s"] - w + tau_d - c["tau_hat"]
        np.testing.assert_allclose(lhs, rhs, rtol=1e-9, atol=1e-7 * np.abs(r["tau"]).max())


def test_reaching_law_enforces_eq33(model):
    """With the reaching form on the exact model and tau_hat = tau_d: s_dot = -k s - w."""
    rng = np.random.default_rng(3)
    for _ in range(40):
        gains = _random_gains(rng)
        opts = _opts(law=L.LAW_REACHING, sigma=rng.integers(0, 2), switch=rng.integers(0, 2),
                     rho=rng.integers(0, 2))
        c = _random_case(rng, model)
        r = laws.control_law_checked(gains, opts, **c)
        qdd = np.linalg.solve(c["M"], r["tau"] - c["tau_hat"] - c["G"] - c["C"] @ c["qdot"])
        lam = gains[L.GAIN_LAMBDA:L.GAIN_LAMBDA + 3]
        A = r["A"]
        edot = c["qd_dot"] - c["qdot"]
        s_dot = A @ (c["qd_ddot"] - qdd) + lam * (A @ edot)      # eq. (32)
        mag = (np.linalg.norm(c["rho"]) if opts[L.OPT_RHO_NORM] == L.RHO_NORM2
               else np.abs(c["rho"]))
        phi = gains[L.GAIN_PHI:L.GAIN_PHI + 3]
        sw = np.sign(r["s"]) if opts[L.OPT_SWITCH] == L.SWITCH_SGN else np.clip(r["s"] / phi, -1, 1)
        target = -gains[L.GAIN_K:L.GAIN_K + 3] * r["s"] - gains[L.GAIN_KW:L.GAIN_KW + 3] * mag * sw
        np.testing.assert_allclose(s_dot, target, rtol=1e-8, atol=1e-8 * np.abs(s_dot).max())


def test_reaching_law_singular_coupling_is_reported():
    gains = gains_vector(Gamma=(1.0, 0.3, 0.3))
    A = coupling_twin(gains, L.SIGMA_PAPER, np.pi / 2)
    assert abs(np.linalg.det(A)) < 1e-15
    G = np.array([1.0, 700.0, 3.0])
    th = np.array([5.0, -2.0, 0.5])
    r = laws.control_law_checked(gains, _opts(law=L.LAW_REACHING), np.zeros(3), np.ones(3),
                                 np.zeros(3), np.full(3, 0.01), np.zeros(3), np.pi / 2,
                                 np.eye(3), np.zeros((3, 3)), G, tau_hat=th)
    assert r["status"] & L.ST_SINGULAR
    np.testing.assert_array_equal(r["tau"], G + th)
    # the projector form is never singular for Gamma in [0, 1]
    r = laws.control_law_checked(gains, _opts(law=L.LAW_REACHING, sigma=L.SIGMA_PROJECTOR),
                                 np.zeros(3), np.ones(3), np.zeros(3), np.full(3, 0.01),
                                 np.zeros(3), np.pi / 2, np.eye(3), np.zeros((3, 3)), G)
    assert r["status"] == L.ST_OK


def test_rho_leak_is_integrated_exactly():
    """n cycles of the discrete update equal the exact solution of rho' = k_f rho + s (s const)."""
    gains = gains_vector(k_f=(-5.0, -0.5, -50.0), gamma=0.0)
    rho, th = np.array([1e-3, -2e-3, 5e-4]), np.zeros(3)
    rho0 = rho.copy()
    s = np.array([0.02, -0.01, 0.3])
    dt, n = 1e-3, 700
    for _ in range(n):
        laws.advance_integrals(gains, L.ADAPT_DIAG, rho, th, dt, np.eye(3), s)
    kf = gains[L.GAIN_KF:L.GAIN_KF + 3]
    T = n * dt
    exact = np.exp(kf * T) * rho0 + (np.exp(kf * T) - 1) / kf * s
    np.testing.assert_allclose(rho, exact, rtol=1e-11)
    np.testing.assert_array_equal(th, 0.0)


def test_adaptation_direction_and_clamp():
    gains = gains_vector(gamma=(100.0, 100.0, 100.0), tau_hat_max=(2.0, 3.0, 4.0))
    A = coupling_twin(gains, L.SIGMA_PAPER, 0.7)
    s = np.array([0.1, -0.2, 0.05])
    rho, th = np.zeros(3), np.zeros(3)
    laws.advance_integrals(gains, L.ADAPT_DIAG, rho, th, 1e-3, A, s)
    np.testing.assert_array_equal(np.sign(th), np.sign(np.diag(A) * s))   # drives tau_hat with s
    for _ in range(10_000):
        laws.advance_integrals(gains, L.ADAPT_DIAG, rho, th, 1e-3, A, s)
    np.testing.assert_array_equal(np.abs(th), [2.0, 3.0, 4.0])             # anti-windup clamp
    rho, th = np.zeros(3), np.zeros(3)
    laws.advance_integrals(gains, L.ADAPT_FULL, rho, th, 1e-3, A, s)
    np.testing.assert_allclose(th, 1e-3 * 100.0 * (A.T @ s), rtol=1e-14)
    assert laws.advance_integrals(gains, 7, rho, th, 1e-3, A, s) == L.ST_BAD_INPUT


def test_boundary_layer_is_linear_inside_and_saturates_outside():
    gains = gains_vector(k_w=(2.0, 3.0, 4.0), phi=(0.01, 0.02, 0.04))
    w = np.zeros(3)
    rho = np.array([0.3, -0.4, 0.0])     # ||rho|| = 0.5
    laws.switching_term(gains, L.SWITCH_SAT, L.RHO_NORM2, rho, np.array([0.005, -0.01, 0.1]), w)
    np.testing.assert_allclose(w, [2 * 0.5 * 0.5, 3 * 0.5 * -0.5, 4 * 0.5 * 1.0], rtol=1e-14)
    laws.switching_term(gains, L.SWITCH_SGN, L.RHO_PER_AXIS, rho, np.array([0.005, -0.01, 0.1]), w)
    np.testing.assert_allclose(w, [2 * 0.3, -3 * 0.4, 0.0], rtol=1e-14)


def test_sliding_variable_decays_under_the_reaching_law(model):
    """Integrating the exact model under the reaching form, s(t) follows s0 exp(-k t)."""
    gains = gains_vector(k=200.0, k_w=0.0, Lambda=100.0, Gamma=0.3)
    opts = _opts(law=L.LAW_REACHING, sigma=L.SIGMA_PROJECTOR)
    qd = np.array([0.01, 0.0, 0.02])
    q, qdot = np.zeros(3), np.zeros(3)
    h, n = 1e-5, 1000
    s0 = None
    for _ in range(n):
        M, C, G = dynamics_terms_checked(model, q, qdot)
        r = laws.control_law_checked(gains, opts, qd, np.zeros(3), np.zeros(3), q, qdot, 0.3,
                                     M, C, G)
        s0 = r["s"] if s0 is None else s0
        qdd = np.linalg.solve(M, r["tau"] - G - C @ qdot)
        qdot = qdot + h * qdd
        q = q + h * qdot
    s_end = laws.control_law_checked(gains, opts, qd, np.zeros(3), np.zeros(3), q, qdot, 0.3,
                                     *dynamics_terms_checked(model, q, qdot))["s"]
    np.testing.assert_allclose(s_end, s0 * np.exp(-200.0 * n * h), rtol=2e-2, atol=1e-6)


def test_bad_options_and_wrapper_errors():
    gains = gains_vector()
    z3, M = np.zeros(3), np.eye(3)
    ws = np.zeros(laws.LAW_WS_MIN)
    A, e, s, tau = np.zeros((3, 3)), np.zeros(3), np.zeros(3), np.zeros(3)
    for slot in (L.OPT_CONTROLLER, L.OPT_LAW, L.OPT_SIGMA, L.OPT_SWITCH, L.OPT_RHO_NORM,
                 L.OPT_ADAPT):
        o = _opts()
        o[slot] = 9
        st = laws.control_law(gains, o, z3, z3, z3, z3, z3, z3, z3, 0.0, M, M, np.ones(3), ws,
                              A, e, s, tau)
        assert st == L.ST_BAD_INPUT
        np.testing.assert_array_equal(tau, np.ones(3))     # gravity only
        with pytest.raises(ValueError, match="opts"):
            laws.control_law_checked(gains, o, z3, z3, z3, z3, z3, 0.0, M, M, z3)
    with pytest.raises(ValueError, match=r"qd = .*finite"):
        laws.control_law_checked(gains, _opts(), [np.nan, 0, 0], z3, z3, z3, z3, 0.0, M, M, z3)
    with pytest.raises(ValueError, match="qdot"):
        laws.control_law_checked(gains, _opts(), z3, z3, z3, z3, [1, 2], 0.0, M, M, z3)
    with pytest.raises(ValueError, match=r"dt = -1"):
        laws.control_law_checked(gains, _opts(), z3, z3, z3, z3, z3, 0.0, M, M, z3, dt=-1)
    with pytest.raises(ValueError, match="M"):
        laws.control_law_checked(gains, _opts(), z3, z3, z3, z3, z3, 0.0, np.eye(2), M, z3)


def test_computed_torque_decouples_the_error_dynamics(model):
    """On the exact model: e_ddot = -diag(M)^-1 (kd edot + kp e), axis by axis."""
    rng = np.random.default_rng(5)
    for _ in range(30):
        gains = _random_gains(rng)
        c = _random_case(rng, model)
        r = laws.control_law_checked(gains, _opts(L.CTRL_CTPD), **c)
        qdd = np.linalg.solve(c["M"], r["tau"] - c["G"] - c["C"] @ c["qdot"])
        e_ddot = c["qd_ddot"] - qdd
        edot = c["qd_dot"] - c["qdot"]
        kp, kd = gains[L.GAIN_KP:L.GAIN_KP + 3], gains[L.GAIN_KD:L.GAIN_KD + 3]
        np.testing.assert_allclose(e_ddot * np.diag(c["M"]), -(kd * edot + kp * r["e"]),
                                   rtol=1e-8, atol=1e-8 * np.abs(r["tau"]).max())


def test_pd_gravity_and_smc_at_rest_on_target_command_gravity():
    gains = gains_vector()
    G = np.array([3.0, 770.0, 1.2])
    z3, M = np.zeros(3), np.diag([99.0, 78.0, 0.5])
    for ctrl in (L.CTRL_PDG, L.CTRL_CTPD, L.CTRL_SMC, L.CTRL_ASMC):
        r = laws.control_law_checked(gains, _opts(ctrl), z3, z3, z3, z3, z3, 0.4, M, M * 0, G)
        np.testing.assert_allclose(r["tau"], G, atol=1e-12)
        assert r["status"] == L.ST_OK
