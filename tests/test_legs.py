"""The one source of the leg terms (rtctl.model.legs): J, its products, K3 and the IK that
the controller, the plant and the array kernels share, against the twin."""

from __future__ import annotations

import numpy as np
import pytest

from reference import model_twin as tw
from rtctl.model import layout as L
from rtctl.model import legs as LG


@pytest.fixture(scope="module")
def model():
    return tw.paper_model()


def _legs(model, q):
    geo = LG.geometry(model)
    return geo, LG.legs(geo, float(q[0]), float(q[2]))


def test_named_terms_match_the_twin(model):
    rng = np.random.default_rng(11)
    for q in tw.random_poses(rng, 100):
        geo, lt = _legs(model, q)
        assert lt.status == L.ST_OK
        assert lt.k3 == geo.rp3 * lt.cb - lt.d3            # K3 = r3 cos(beta) - D3
        np.testing.assert_allclose(np.reshape(LG.jacobian_t(lt), (4, 3)),
                                   tw.jacobian_twin(model, q), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(LG.slider_positions(geo, lt, q[0], q[1]),
                                   tw.ik_twin(model, q), rtol=0, atol=1e-14)


def test_products_are_the_products_with_j(model):
    rng = np.random.default_rng(12)
    for q in tw.random_poses(rng, 100):
        _, lt = _legs(model, q)
        j = np.reshape(LG.jacobian_t(lt), (4, 3))
        qd, f = rng.normal(size=3), rng.normal(0.0, 100.0, 4)
        np.testing.assert_allclose(LG.slider_rates(lt, *qd), j @ qd, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(LG.task_forces(lt, *f), j.T @ f, rtol=1e-13, atol=1e-12)


def test_normal_equations_are_jt_w_j_and_jt_w_r(model):
    rng = np.random.default_rng(13)
    for q in tw.random_poses(rng, 100):
        _, lt = _legs(model, q)
        j = np.reshape(LG.jacobian_t(lt), (4, 3))
        w, r = rng.uniform(0.0, 2.0, 4), rng.normal(0.0, 1e-3, 4)
        ne = LG.normal_equations(lt, tuple(w), *r)
        h = j.T @ np.diag(w) @ j
        assert h[0, 2] == 0.0
        np.testing.assert_allclose([ne.h11, ne.h12, ne.h22, ne.h23, ne.h33],
                                   [h[0, 0], h[0, 1], h[1, 1], h[1, 2], h[2, 2]],
                                   rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose([ne.g1, ne.g2, ne.g3], j.T @ (w * r), rtol=1e-12,
                                   atol=1e-16)


def test_jacobian_dot_is_the_derivative_of_j(model):
    rng = np.random.default_rng(13)
    h = 1e-6
    for q in tw.random_poses(rng, 50):
        qd = rng.normal(size=3)
        geo, lt = _legs(model, q)
        jd = np.reshape(LG.jacobian_dot_t(LG.leg_rates(geo, lt), qd[0], qd[2]), (4, 3))
        jp = np.reshape(LG.jacobian_t(_legs(model, q + h * qd)[1]), (4, 3))
        jm = np.reshape(LG.jacobian_t(_legs(model, q - h * qd)[1]), (4, 3))
        np.testing.assert_allclose(jd, (jp - jm) / (2 * h), rtol=1e-5, atol=1e-6)


def test_outside_the_workspace_and_non_finite(model):
    geo = LG.geometry(model)
    lt = LG.legs(geo, 10.0, 0.0)                           # legs 1 and 2 cannot reach
    assert lt.status == L.ST_SINGULAR and lt.s1 == 0.0 and lt.d1 == 0.0
    lt = LG.legs(geo, np.nan, 0.3)
    assert lt.status == L.ST_NONFINITE and lt.d3 == 0.0 and lt.k3 == geo.rp3 * np.cos(0.3)
