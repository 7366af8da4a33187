"""Redundant force allocation: kernels against SciPy twins on Jacobians of random poses."""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.control import allocation as A
from rtctl.model.layout import (
    ST_ALLOC_INFEASIBLE, ST_BAD_INPUT, ST_FORCE_SATURATED, ST_NONFINITE, ST_OK, ST_SINGULAR,
)

try:
    from reference import control_twin as tw
except ImportError:  # pragma: no cover - tests run as a package
    from tests.reference import control_twin as tw

N_POSES = 60


@pytest.fixture(scope="module")
def jacobians():
    rng = np.random.default_rng(11)
    model = tw.paper_model()
    return [tw.jacobian_twin(model, q) for q in tw.random_poses(rng, N_POSES)]


def _bounded(J, tau, fmin, fmax, preload):
    F = np.full(4, np.nan)
    info = np.full(2, np.nan)
    ws = np.full(A.ALLOC_WS_SIZE, np.nan)          # garbage scratch must not matter
    st = A.allocate_bounded(J, tau, np.asarray(fmin, float), np.asarray(fmax, float),
                            np.asarray(preload, float), ws, F, info)
    return F, info, st


def _cases(jacobians, seed, n_per_pose):
    """Random (J, tau, fmin, fmax, preload) with limits comparable to the forces."""
    rng = np.random.default_rng(seed)
    for J in jacobians:
        for _ in range(n_per_pose):
            tau = rng.normal(0.0, 1.0, 3) * [150.0, 300.0, 40.0]
            fmax = rng.uniform(60.0, 500.0, 4)
            fmin = -rng.uniform(60.0, 500.0, 4)
            preload = np.where(rng.random(4) < 0.3, rng.uniform(-50, 50, 4), 0.0)
            yield J, tau, fmin, fmax, preload


# ----------------------------------------------------------------------------- null vector
def test_null_vector_matches_scipy_and_sign_rule(jacobians):
    n = np.zeros(4)
    for J in jacobians:
        assert A.null_vector(J, n) == ST_OK
        np.testing.assert_allclose(J.T @ n, 0.0, atol=1e-14)
        assert abs(np.linalg.norm(n) - 1.0) < 1e-14
        assert n[0] > 0                    # n ~ [1, -1, 0, D2 - D1]: n_1 fixes the sign
        np.testing.assert_allclose(n, tw.null_vector_twin(J), atol=1e-12)
        assert abs(n[2]) < 1e-14          # the machine's internal force never loads slider 3


def test_null_vector_singular_and_nonfinite(jacobians):
    n = np.ones(4)
    J = jacobians[0].copy()
    J[:, 2] = 2.0 * J[:, 1]               # rank 2
    assert A.null_vector(J, n) == ST_SINGULAR
    assert np.all(n == 0.0)
    J = jacobians[0].copy()
    J[1, 1] = np.nan
    assert A.null_vector(J, n) == ST_NONFINITE


# ----------------------------------------------------------------------------- minimum norm
def test_min_norm_equals_pinv(jacobians):
    rng = np.random.default_rng(3)
    F = np.zeros(4)
    ws = np.zeros(A.ALLOC_WS_SIZE)
    for J in jacobians:
        tau = rng.normal(0.0, 200.0, 3)
        assert A.allocate_min_norm(J, tau, ws, F) == ST_OK
        np.testing.assert_allclose(J.T @ F, tau, rtol=0, atol=1e-9 * np.abs(tau).max())
        np.testing.assert_allclose(F, tw.min_norm_twin(J, tau), rtol=1e-10, atol=1e-9)
        n = tw.null_vector_twin(J)
        assert abs(F @ n) < 1e-9 * np.linalg.norm(F)      # F0 . n = 0


def test_min_norm_singular_gives_zero(jacobians):
    J = jacobians[1].copy()
    J[:, 0] = 0.0
    F = np.ones(4)
    assert A.allocate_min_norm(J, np.ones(3), np.zeros(A.ALLOC_WS_SIZE), F) == ST_SINGULAR
    assert np.all(F == 0.0)


# ----------------------------------------------------------------------------- bounded
def test_wide_limits_give_min_norm(jacobians):
    rng = np.random.default_rng(5)
    inf4 = np.full(4, np.inf)
    for J in jacobians[:20]:
        tau = rng.normal(0.0, 200.0, 3)
        F, info, st = _bounded(J, tau, -inf4, inf4, np.zeros(4))
        assert st == ST_OK
        np.testing.assert_allclose(F, tw.min_norm_twin(J, tau), rtol=1e-10, atol=1e-9)
        assert abs(info[1]) < 1e-9 and info[0] < 1e-9


def test_feasible_is_exact_min_norm_inside_limits(jacobians):
    n_active = 0
    for J, tau, fmin, fmax, pre in _cases(jacobians, seed=7, n_per_pose=4):
        lo, hi = tw.bounds_twin(fmin, fmax, pre)
        if not tw.is_feasible_twin(J, tau, lo, hi):
            continue
        F, info, st = _bounded(J, tau, fmin, fmax, pre)
        assert st in (ST_OK, ST_FORCE_SATURATED)
        assert np.all(F >= lo) and np.all(F <= hi)
        np.testing.assert_allclose(J.T @ F, tau, rtol=0, atol=1e-9 * max(1.0, np.abs(tau).max()))
        assert info[0] < 1e-9 * max(1.0, np.abs(tau).max())
        f0 = tw.min_norm_twin(J, tau)
        if np.all((f0 >= lo) & (f0 <= hi)):
            np.testing.assert_allclose(F, f0, atol=1e-9)
            continue
        n_active += 1
        assert st == ST_FORCE_SATURATED
        assert np.any(np.isclose(F, lo, atol=1e-9) | np.isclose(F, hi, atol=1e-9))
        twin = tw.bounded_feasible_twin(J, tau, lo, hi)
        np.testing.assert_allclose(F, twin, atol=2e-5 * np.abs(twin).max())
        assert F @ F <= twin @ twin * (1 + 1e-9)          # never worse than the solver
        np.testing.assert_allclose(F, tw.lam_grid_twin(J, tau, lo, hi), atol=0.05)
        np.testing.assert_allclose(info[1], F @ tw.null_vector_twin(J), atol=1e-9)
    assert n_active >= 15, n_active                         # the test exercised the limits


def test_infeasible_gives_least_task_error(jacobians):
    n_inf = 0
    for J, tau, fmin, fmax, pre in _cases(jacobians, seed=8, n_per_pose=4):
        tau = 3.0 * tau                                      # push towards infeasibility
        lo, hi = tw.bounds_twin(fmin, fmax, pre)
        if tw.is_feasible_twin(J, tau, lo, hi):
            continue
        n_inf += 1
        F, info, st = _bounded(J, tau, fmin, fmax, pre)
        assert st == ST_ALLOC_INFEASIBLE
        assert np.all(F >= lo) and np.all(F <= hi)
        f_twin, r_twin = tw.box_lsq_twin(J, tau, lo, hi)
        r = np.linalg.norm(J.T @ F - tau)
        assert abs(info[0] - r) < 1e-9 * (1 + r)
        assert r > 0
        assert abs(r - r_twin) <= 1e-7 * (1 + r_twin), (r, r_twin)
        if abs(r - r_twin) <= 1e-9 * (1 + r_twin):          # same minimiser set: tie-break
            assert F @ F <= f_twin @ f_twin * (1 + 1e-9) + 1e-9
    assert n_inf >= 30, n_inf


def test_infeasible_tie_broken_by_smallest_norm(jacobians):
    """Slider 3 is off the null space: forcing it beyond its box leaves a line of minimisers."""
    rng = np.random.default_rng(9)
    for J in jacobians[:15]:
        tau = rng.normal(0.0, 100.0, 3)
        f0 = tw.min_norm_twin(J, tau)
        fmin = np.full(4, -np.inf)
        fmax = np.full(4, np.inf)
        hi3 = f0[2] - 10.0 - abs(f0[2])                      # slider 3 cannot reach F0_3
        fmax[2] = hi3
        F, info, st = _bounded(J, tau, fmin, fmax, np.zeros(4))
        assert st == ST_ALLOC_INFEASIBLE
        assert F[2] == hi3
        B = J.T[:, [0, 1, 3]]
        rest = np.linalg.pinv(B) @ (tau - J[2] * hi3)       # min-norm among the minimisers
        np.testing.assert_allclose(F[[0, 1, 3]], rest, rtol=1e-9, atol=1e-9)
        _, r_twin = tw.box_lsq_twin(J, tau, fmin, fmax)
        assert abs(info[0] - r_twin) <= 1e-8 * (1 + r_twin)


def test_preload_keeps_signs(jacobians):
    rng = np.random.default_rng(12)
    pre = np.array([30.0, 30.0, -20.0, -30.0])
    big = np.full(4, 2000.0)
    for J in jacobians:
        tau = rng.normal(0.0, 150.0, 3)
        F, _, st = _bounded(J, tau, -big, big, pre)
        assert st != ST_BAD_INPUT
        assert np.all(F[pre > 0] >= pre[pre > 0])
        assert np.all(F[pre < 0] <= pre[pre < 0])
        if st != ST_ALLOC_INFEASIBLE:
            np.testing.assert_allclose(J.T @ F, tau, atol=1e-9 * max(1, np.abs(tau).max()))


def test_nonfinite_and_bad_bounds(jacobians):
    J = jacobians[2]
    lim = np.full(4, 100.0)
    for bad in (np.array([np.nan, 0, 0]), np.array([np.inf, 0, 0])):
        F, info, st = _bounded(J, bad, -lim, lim, np.zeros(4))
        assert st == ST_NONFINITE and np.all(F == 0.0) and np.all(np.isfinite(info))
    Jn = J.copy()
    Jn[0, 0] = np.inf
    assert _bounded(Jn, np.ones(3), -lim, lim, np.zeros(4))[2] == ST_NONFINITE
    assert _bounded(J, np.ones(3), -lim, [np.nan, 1, 1, 1], np.zeros(4))[2] == ST_NONFINITE
    F, _, st = _bounded(J, np.ones(3), -lim, lim, [150.0, 0, 0, 0])   # preload above fmax
    assert st == ST_BAD_INPUT and np.all(F == 0.0)
    Js = J.copy()
    Js[:, 2] = 0.0
    assert _bounded(Js, np.ones(3), -lim, lim, np.zeros(4))[2] == ST_SINGULAR


# ----------------------------------------------------------------------------- wrapper
def test_wrapper_paths_and_errors(jacobians):
    J = jacobians[3]
    tau = np.array([10.0, 200.0, -5.0])
    F, st = A.allocate_forces(J, tau)
    assert st == ST_OK
    np.testing.assert_allclose(F, tw.min_norm_twin(J, tau), rtol=1e-10)
    F, st = A.allocate_forces(J, tau, fmax=[1e3] * 4, preload=[0, 0, 0, -10.0])
    assert F[3] <= -10.0 and st in (ST_OK, ST_FORCE_SATURATED)
    with pytest.raises(ValueError, match="J: shape"):
        A.allocate_forces(J[:3], tau)
    with pytest.raises(ValueError, match="tau"):
        A.allocate_forces(J, [np.nan, 0, 0])
    with pytest.raises(ValueError, match=r"fmin\[1\]"):
        A.allocate_forces(J, tau, fmin=[0, 5, 0, 0], fmax=[1, 1, 1, 1])
    with pytest.raises(ValueError, match=r"preload\[0\]"):
        A.allocate_forces(J, tau, fmax=[10] * 4, preload=[20, 0, 0, 0])
    with pytest.raises(ValueError, match="rank"):
        A.allocate_forces(np.zeros((4, 3)), tau)


def test_kernels_use_project_flags():
    from rtctl.model._jit import JIT_FLAGS
    if not hasattr(A.null_vector, "targetoptions"):
        pytest.skip("NUMBA_DISABLE_JIT=1: plain Python functions")
    for fn in (A.null_vector, A.allocate_min_norm, A.allocate_bounded):
        for key, value in JIT_FLAGS.items():
            if key == "cache":
                assert type(fn._cache).__name__ == "FunctionCache"
            else:
                assert fn.targetoptions[key] == value


def test_read_only_parameters_and_carved_views(jacobians):
    """As the fused core calls it: limits from a read-only parameter vector, J, F from scratch."""
    rng = np.random.default_rng(4)
    params = np.r_[np.full(4, 150.0), np.full(4, -150.0), [20.0, 0.0, 0.0, -20.0]]
    params.flags.writeable = False
    ws = np.zeros(200)
    out = np.zeros(10)
    for J in jacobians[:10]:
        tau = rng.normal(0.0, 200.0, 3)
        Jv = ws[100:112].reshape(4, 3)
        Jv[:] = J
        st = A.allocate_bounded(Jv, tau, params[4:8], params[0:4], params[8:12], ws[20:84],
                                out[2:6], out[6:8])
        F, info, st2 = _bounded(J, tau, params[4:8], params[0:4], params[8:12])
        assert st == st2
        np.testing.assert_array_equal(out[2:6], F)
        np.testing.assert_array_equal(out[6:8], info)
        np.testing.assert_array_equal(Jv, J)                 # inputs untouched
