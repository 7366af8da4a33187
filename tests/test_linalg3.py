"""The 3x3 linear algebra of the kernels (rtctl.model.linalg3): the three solvers against
NumPy, their one singular-case rule, and the products' summation order."""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.model import linalg3 as la


def _spd(rng):
    a = rng.normal(size=(3, 3))
    return a @ a.T + 0.1 * np.eye(3)


def _solve(kind, a, b):
    if kind == "spd":
        return la.solve_spd3(a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2], *b)
    t = tuple(a.ravel())
    return (la.solve_lu3 if kind == "lu" else la.solve_gram3)(t, tuple(b))


@pytest.mark.parametrize("kind", ["spd", "lu", "gram"])
def test_solvers_match_numpy(kind):
    rng = np.random.default_rng(4)
    for _ in range(200):
        a = rng.normal(size=(3, 3)) if kind == "lu" else _spd(rng)
        b = rng.normal(size=3)
        ok, *x = _solve(kind, a, b)
        want = np.linalg.solve(a, b)
        assert ok is True
        np.testing.assert_allclose(x, want, rtol=1e-9, atol=1e-9 * np.abs(want).max())


@pytest.mark.parametrize("kind", ["spd", "lu", "gram"])
@pytest.mark.parametrize("a", [
    np.zeros((3, 3)),
    np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [3.0, 6.0, 9.0]]),     # rank 1, symmetric
    np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [1.0, 1.0, 2.0]]),     # rank 2, symmetric
])
def test_every_solver_reports_singular_the_same_way(kind, a):
    ok, *x = _solve(kind, a, np.ones(3))
    assert ok is False
    assert x == [0.0, 0.0, 0.0]


def test_products_keep_their_summation_order():
    rng = np.random.default_rng(5)
    for _ in range(100):
        m, x, t = rng.normal(size=9), rng.normal(size=3), rng.normal(size=3)
        mv = la.mv(tuple(m), tuple(x))
        for i in range(3):
            assert mv[i] == m[3 * i] * x[0] + m[3 * i + 1] * x[1] + m[3 * i + 2] * x[2]
        assert la.madd(tuple(t), tuple(m), tuple(x)) == tuple(t[i] + mv[i] for i in range(3))
        assert la.dot3_0(m[0], m[1], m[2], tuple(x)) == (0.0 + m[0] * x[0] + m[1] * x[1]
                                                         + m[2] * x[2])


def test_extreme_eigenvalues_match_numpy():
    rng = np.random.default_rng(6)
    for _ in range(100):
        a = _spd(rng)
        lmax, lmin = la.sym3_extreme_eigs(a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2],
                                          np.linalg.det(a))
        w = np.linalg.eigvalsh(a)
        np.testing.assert_allclose([lmax, lmin], [w[-1], w[0]], rtol=1e-8)
