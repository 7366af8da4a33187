"""``trajectory.kind: sines``: the sum of sines in its window against its own derivatives,
at rest at both ends, refused parameters, and the configuration's checks."""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.model import layout as L
from rtctl.config.build import build_core_arrays
from rtctl.config.loader import load_default
from rtctl.config.spec import ConfigErrors
from rtctl.control.trajectory import reference

SINES = L.TRAJ_KIND_SINES


@pytest.fixture(scope="module")
def traj():
    cfg = load_default(["trajectory.kind=sines", "trajectory.center=[0.01, -0.02]",
                        "trajectory.beta=0.1", "trajectory.sines.duration=3.0",
                        "trajectory.sines.ramp=0.7",
                        "trajectory.sines.phase=[[0.3, 1, 2], [0.5, 0, 4], [1, 2, 3]]"])
    return np.array(build_core_arrays(cfg).params[L.OFF_TRAJ:L.OFF_TRAJ + L.TRAJ_SIZE])


def _ref(tr, t):
    q, qd, qdd = np.zeros(3), np.zeros(3), np.zeros(3)
    st = reference(tr, np.zeros(L.START_SIZE), SINES, t, q, qd, qdd)   # no lead-in, T0 = 0
    return st, q, qd, qdd


def test_sines_velocity_and_acceleration_are_the_derivatives_of_the_pose(traj):
    h = 1e-5
    for t in (0.05, 0.4, 0.69, 1.3, 2.1, 2.45, 2.9):
        st, q, qd, qdd = _ref(traj, t)
        _, qp, qdp, _ = _ref(traj, t + h)
        _, qm, qdm, _ = _ref(traj, t - h)
        assert st == L.ST_OK
        np.testing.assert_allclose(qd, (qp - qm) / (2 * h), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(qdd, (qdp - qdm) / (2 * h), rtol=1e-5, atol=1e-7)
    # the window's middle is the bare sum of sines
    _, q, _, _ = _ref(traj, 1.5)
    a = traj[L.TRAJ_SINES_AMP:L.TRAJ_SINES_AMP + 9].reshape(3, 3)
    f = traj[L.TRAJ_SINES_FREQ:L.TRAJ_SINES_FREQ + 9].reshape(3, 3)
    ph = traj[L.TRAJ_SINES_PHASE:L.TRAJ_SINES_PHASE + 9].reshape(3, 3)
    expect = np.array([0.01, -0.02, 0.1]) + (a * np.sin(2 * np.pi * f * 1.5 + ph)).sum(axis=1)
    np.testing.assert_allclose(q, expect, rtol=0, atol=1e-15)


def test_sines_start_and_end_at_rest_at_the_centre(traj):
    centre = np.array([0.01, -0.02, 0.1])
    for t in (0.0, 3.0, 3.5, 100.0):
        st, q, qd, qdd = _ref(traj, t)
        assert st == L.ST_OK
        np.testing.assert_allclose(q, centre, atol=1e-15)
        np.testing.assert_allclose(np.r_[qd, qdd], 0.0, atol=1e-15)
    _, q, qd, _ = _ref(traj, 1.5)
    assert np.all(np.abs(q - centre) > 1e-4) and np.all(np.abs(qd) > 1e-4)   # every axis moves


def test_sines_refuse_a_window_shorter_than_its_ramps(traj):
    bad = traj.copy()
    bad[L.TRAJ_SINES_T] = 1.0                                       # < 2 * 0.7
    assert _ref(bad, 0.5)[0] == L.ST_BAD_INPUT
    with pytest.raises(ConfigErrors, match="trajectory.sines.duration"):
        load_default(["trajectory.kind=sines", "trajectory.sines.duration=1.0"])
    with pytest.raises(ConfigErrors, match=r"trajectory.sines.amplitude\[2\]"):
        load_default(["trajectory.kind=sines", "trajectory.sines.amplitude=[[0,0,0],[0,0,0],[1,1,1]]"])
