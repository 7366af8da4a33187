"""Trajectories: the paper's circle and test points, continuity of the lead-in, its planner."""

from __future__ import annotations

import numpy as np
import pytest
from structlog.testing import capture_logs

from rtctl.model import layout as L
from rtctl.control import trajectory as T

try:
    from reference import control_twin as tw
except ImportError:  # pragma: no cover - tests run as a package
    from tests.reference import control_twin as tw

CIRCLE, POINTS, HOLD = L.TRAJ_KIND_CIRCLE, L.TRAJ_KIND_POINTS, L.TRAJ_KIND_HOLD

# Table 1 of the paper, desired values [mm], P1 corrected to (50, 0) (errata)
TABLE1_MM = [(50.0, 0.0), (43.301, 25.0), (25.0, 43.300), (0.0, 50.0), (-25.0, 43.300),
             (-43.301, 25.0), (-50.0, 0.0), (-43.301, -25.0), (-25.0, -43.300), (0.0, -50.0),
             (25.0, -43.30), (43.301, -25.0)]


def sample(run, kind, ts):
    """Kernel output on times ts for a ``tw.Run``: (q, qd, qdd, status), (n, 3) x3, (n,)."""
    out = np.zeros((3, len(ts), 3))
    st = np.zeros(len(ts), dtype=np.int64)
    q, qd, qdd = np.zeros(3), np.zeros(3), np.zeros(3)
    for k, t in enumerate(ts):
        st[k] = T.reference(run.traj, run.start, kind, t, q, qd, qdd)
        out[0, k], out[1, k], out[2, k] = q, qd, qdd
    return out[0], out[1], out[2], st


def assert_derivatives_consistent(traj, kind, times, h=1e-5):
    """Central differences of the kernel's own outputs equal its derivatives at ``times``.

    At a boundary a step of size X would show as an O(X / h) error; the smooth error is
    O(h^2 * third derivative) (plus O(h * jerk step) for the acceleration).
    """
    times = np.asarray(times, float)
    qp, vp, _, _ = sample(traj, kind, times + h)
    qm, vm, _, _ = sample(traj, kind, times - h)
    q0, v0, a0, st = sample(traj, kind, times)
    assert np.all(st == L.ST_OK)
    np.testing.assert_allclose((qp - qm) / (2 * h), v0, rtol=0, atol=1e-6)
    np.testing.assert_allclose((vp - vm) / (2 * h), a0, rtol=0, atol=1e-3)
    np.testing.assert_allclose(qp - qm, 2 * h * v0, rtol=0, atol=1e-10)   # no position step


# ----------------------------------------------------------------------------- the paper
def test_circle_is_the_papers_formula():
    traj = tw.make_traj()                       # R = 0.05, f = 1, phase 0, centre 0, no lead-in
    ts = np.linspace(0.0, 2.0, 401)
    q, qd, qdd, st = sample(traj, CIRCLE, ts)
    assert np.all(st == L.ST_OK)
    w = 2 * np.pi
    np.testing.assert_allclose(q[:, 0], 0.05 * np.cos(w * ts), atol=1e-15)
    np.testing.assert_allclose(q[:, 1], 0.05 * np.sin(w * ts), atol=1e-15)
    np.testing.assert_allclose(q[:, 2], 0.0)
    np.testing.assert_allclose(qd[:, :2], np.c_[-0.05 * w * np.sin(w * ts),
                                                0.05 * w * np.cos(w * ts)], atol=1e-13)
    np.testing.assert_allclose(qdd[:, :2], -w**2 * q[:, :2], atol=1e-12)


def test_circle_stays_accurate_for_long_runs():
    traj = tw.make_traj(freq=1.3, phase=0.4)
    ts = 1e6 + np.array([0.0, 0.123, 0.5])
    q, _, _, _ = sample(traj, CIRCLE, ts)
    theta = 2 * np.pi * np.mod(1.3 * ts, 1.0) + 0.4
    np.testing.assert_allclose(q[:, 0], 0.05 * np.cos(theta), atol=1e-9)


def test_twelve_points_are_table_1():
    traj = tw.make_traj(move_t=0.5, dwell_t=0.5)
    seg = 1.0
    mid_dwell = 0.25 + seg * np.arange(12)
    q, qd, qdd, st = sample(traj, POINTS, mid_dwell)
    assert np.all(st == L.ST_OK)
    np.testing.assert_allclose(q[:, :2] * 1e3, TABLE1_MM, atol=2e-3)
    assert np.all(q[:, 2] == 0.0)
    assert np.all(qd == 0.0) and np.all(qdd == 0.0)             # dwelling at rest
    q2, _, _, _ = sample(traj, POINTS, mid_dwell + 12 * seg)     # cycles forever
    np.testing.assert_allclose(q2, q, atol=1e-14)
    qm, qdm, _, _ = sample(traj, POINTS, 0.5 + 0.25 + seg * np.arange(12))   # mid-move
    ang = np.arctan2(qm[:, 1], qm[:, 0])
    np.testing.assert_allclose(np.unwrap(ang), np.deg2rad(15 + 30 * np.arange(12)), atol=1e-12)
    assert np.all(qm[:, 0] * qdm[:, 1] - qm[:, 1] * qdm[:, 0] > 0)   # counterclockwise


def test_kernel_matches_twin_on_random_parameters():
    rng = np.random.default_rng(21)
    for _ in range(6):
        traj = tw.make_traj(center=rng.uniform(-0.02, 0.02, 2), radius=rng.uniform(0.01, 0.06),
                            freq=rng.uniform(-2, 2), phase=rng.uniform(-3, 3),
                            beta=rng.uniform(-0.2, 0.2), npoints=rng.integers(3, 16),
                            move_t=rng.uniform(0.1, 1), dwell_t=rng.uniform(0, 1),
                            lead_t=rng.uniform(0.1, 2), p0=rng.uniform(-0.05, 0.05, 3),
                            t0=rng.uniform(0, 1))
        ts = rng.uniform(-0.5, 6.0, 300)
        for kind in (CIRCLE, POINTS, HOLD):
            got = sample(traj, kind, ts)
            want = tw.reference_twin(traj, kind, ts)
            for g, w in zip(got[:3], want):
                np.testing.assert_allclose(g, w, rtol=1e-9, atol=1e-11)


# ----------------------------------------------------------------------------- continuity
@pytest.mark.parametrize("kind", [CIRCLE, POINTS])
def test_lead_in_is_continuous_and_starts_at_rest(kind):
    p0 = np.array([0.02, -0.01, 0.03])
    traj = tw.make_traj(p0=p0, t0=0.7, lead_t=0.6, beta=0.05)
    q, qd, qdd, _ = sample(traj, kind, [0.0, 0.7 - 1e-9, 0.7])
    np.testing.assert_allclose(q, np.tile(p0, (3, 1)), atol=1e-12)
    np.testing.assert_allclose(qd, 0.0, atol=1e-12)
    np.testing.assert_allclose(qdd, 0.0, atol=1e-9)
    ends = [0.7, 1.3]
    assert_derivatives_consistent(traj, kind, ends)
    assert_derivatives_consistent(traj, kind, np.linspace(0.72, 2.9, 40))
    after = sample(traj, kind, [1.3, 1.9])                  # after the lead-in: the target
    plain = tw.target_twin(traj, kind, [1.3, 1.9])
    for g, w in zip(after[:3], plain):
        np.testing.assert_allclose(g, w, atol=1e-12)


def test_point_transitions_are_continuous():
    traj = tw.make_traj(move_t=0.4, dwell_t=0.3, phase=0.2)
    starts = 0.3 + 0.7 * np.arange(13)                       # dwell -> move
    stops = 0.7 * np.arange(1, 14)                           # move -> dwell
    assert_derivatives_consistent(traj, POINTS, np.r_[starts, stops])
    traj0 = tw.make_traj(move_t=0.4, dwell_t=0.0)            # moves back to back
    assert_derivatives_consistent(traj0, POINTS, 0.4 * np.arange(1, 13))


def test_a_step_is_detected():
    """The continuity check fails on the paper's raw start (no lead-in, start off the circle)."""
    traj = tw.make_traj(p0=[0.02, -0.01, 0.0], t0=0.5, lead_t=0.0)
    with pytest.raises(AssertionError):
        assert_derivatives_consistent(traj, CIRCLE, [0.5])


# ----------------------------------------------------------------------------- tangent angle
def test_tangent_angle_of_the_circle():
    traj = tw.make_traj()
    ts = np.linspace(0.0, 1.5, 151)
    _, qd, qdd, _ = sample(traj, CIRCLE, ts)
    alpha = np.array([T.tangent_angle(v, a, 0.0) for v, a in zip(qd, qdd)])
    diff = np.angle(np.exp(1j * (alpha - (2 * np.pi * ts + np.pi / 2))))
    np.testing.assert_allclose(diff, 0.0, atol=1e-12)
    assert np.all(np.abs(alpha) <= np.pi)


def test_tangent_angle_kept_at_rest():
    traj = tw.make_traj(move_t=0.5, dwell_t=0.5)
    _, qd, qdd, _ = sample(traj, POINTS, [0.75, 1.2])         # mid-move (15 deg), dwelling at P2
    a_move = T.tangent_angle(qd[0], qdd[0], 0.0)
    np.testing.assert_allclose(a_move, np.deg2rad(15 + 90), atol=1e-12)
    assert T.tangent_angle(qd[1], qdd[1], a_move) == a_move
    assert T.tangent_angle(np.zeros(3), np.ones(3), 1.25) == 1.25
    assert T.tangent_angle(np.array([np.nan, 0, 0]), np.zeros(3), -0.5) == -0.5
    assert T.tangent_angle(np.zeros(3), np.zeros(3), np.nan) == 0.0


# ----------------------------------------------------------------------------- faults
def test_bad_parameters_give_status_and_p0_at_rest():
    p0 = [0.01, 0.02, 0.0]
    q, qd, qdd = np.zeros(3), np.ones(3), np.ones(3)
    traj = tw.make_traj(p0=p0)
    assert T.reference(*traj, 7, 1.0, q, qd, qdd) == L.ST_BAD_INPUT
    np.testing.assert_allclose(q, p0)
    assert np.all(qd == 0) and np.all(qdd == 0)
    assert T.reference(*traj, CIRCLE, np.nan, q, qd, qdd) == L.ST_NONFINITE
    for bad in (dict(npoints=0), dict(move_t=0.0), dict(dwell_t=-1.0)):
        assert T.reference(*tw.make_traj(**bad), POINTS, 1.0, q, qd, qdd) == L.ST_BAD_INPUT
    assert T.reference(*tw.make_traj(lead_t=-1.0), CIRCLE, 1.0, q, qd, qdd) == L.ST_BAD_INPUT
    for bad in (tw.make_traj(p0=[np.nan, 0, 0]), tw.make_traj(t0=np.inf)):
        assert T.reference(*bad, HOLD, 1.0, q, qd, qdd) == L.ST_NONFINITE
    assert np.all(np.isfinite(q))


def test_traj_is_read_by_name_and_every_slot_is_checked():
    """``traj_tuple``: each field of Traj is its TRAJ_* slot, and a NaN in any one slot gives
    ST_NONFINITE (the check covers every value of the named tuple)."""
    v = np.arange(L.TRAJ_SIZE, dtype=np.float64) + 0.25
    tr = T.traj_tuple(v, 0)
    slots = {"center": (L.TRAJ_CENTER, 2), "radius": (L.TRAJ_RADIUS, 0),
             "freq": (L.TRAJ_FREQ, 0), "phase": (L.TRAJ_PHASE, 0), "beta": (L.TRAJ_BETA, 0),
             "npoints": (L.TRAJ_NPOINTS, 0), "move_t": (L.TRAJ_MOVE_T, 0),
             "dwell_t": (L.TRAJ_DWELL_T, 0), "lead_min": (L.TRAJ_LEAD_MIN, 0),
             "sines_t": (L.TRAJ_SINES_T, 0), "sines_ramp": (L.TRAJ_SINES_RAMP, 0),
             "sines_amp": (L.TRAJ_SINES_AMP, 9), "sines_freq": (L.TRAJ_SINES_FREQ, 9),
             "sines_phase": (L.TRAJ_SINES_PHASE, 9)}
    assert set(slots) == set(T.Traj._fields)
    seen = []
    for name, (off, n) in slots.items():
        assert getattr(tr, name) == (v[off] if n == 0 else tuple(v[off:off + n])), name
        seen += [off] if n == 0 else list(range(off, off + n))
    assert sorted(seen) == list(range(L.TRAJ_SIZE))
    traj, start = tw.make_traj()
    q, qd, qdd = np.zeros(3), np.zeros(3), np.zeros(3)
    for i in range(L.TRAJ_SIZE):
        bad = traj.copy()
        bad[i] = np.nan
        assert T.reference(bad, start, HOLD, 1.0, q, qd, qdd) == L.ST_NONFINITE, i


# ----------------------------------------------------------------------------- lead-in planner
@pytest.fixture(scope="module")
def model():
    return tw.paper_model()


def fd_slider_rates(model, traj, kind, t_start, duration, n=4001):
    """Slider speed / acceleration by finite differences of the twin IK along the kernel's pose."""
    ts = t_start + np.linspace(0.0, duration, n)
    dt = ts[1] - ts[0]
    q, _, _, _ = sample(traj, kind, ts)
    zs = tw.ik_twin(model, q)
    v = np.gradient(zs, dt, axis=0)
    a = (zs[2:] - 2 * zs[1:-1] + zs[:-2]) / dt**2
    return np.abs(v[1:-1]).max(axis=0), np.abs(a).max(axis=0)


def test_points_lead_in_respects_limits_and_is_shortest(model):
    traj = tw.make_traj()
    p0 = np.array([-0.03, 0.04, 0.1])
    plan = T.plan_lead_in_report(model, traj.traj, POINTS, p0, 2.0, 0.2, 100.0, 0.2)
    assert plan.target_within_limits
    np.testing.assert_allclose(plan.speed_bound, 0.2)
    assert plan.duration > 0.2                                   # the speed limit binds
    run = tw.with_start(traj, p0=p0, t0=2.0, lead_t=plan.duration)
    v, a = fd_slider_rates(model, run, POINTS, 2.0, plan.duration)
    assert np.all(v <= 0.2 * (1 + 1e-4)) and np.all(a <= 100.0)
    assert v.max() > 0.19                                        # and is nearly reached
    shorter = tw.with_start(run, lead_t=0.97 * plan.duration)
    v2, _ = T.slider_rates_along(model, *shorter, POINTS,
                                 2.0 + np.linspace(0, 0.97 * plan.duration, 4001))
    assert v2.max() > 0.2
    vt, at = T.slider_rates_along(model, *traj, POINTS, np.linspace(0.0, 12.0, 24001))
    assert np.all(vt <= 0.2) and np.all(at <= 100.0)             # the experiment's limits hold


def test_accel_limit_binds(model):
    traj = tw.make_traj()
    p0 = np.array([0.0, -0.05, 0.0])
    d = T.plan_lead_in(model, traj.traj, POINTS, p0, 0.0, 10.0, 1.0, 0.05)
    run = tw.with_start(traj, p0=p0, lead_t=d)
    v, a = fd_slider_rates(model, run, POINTS, 0.0, d)
    assert a.max() <= 1.0 * (1 + 1e-3) and a.max() > 0.95


def test_circle_exceeds_limits_and_is_reported(model):
    traj = tw.make_traj()
    p0 = np.array([0.02, -0.01, 0.0])                         # the paper's initial pose
    with capture_logs() as logs:
        d = T.plan_lead_in(model, traj.traj, CIRCLE, p0, 0.0, 0.2, 100.0, 0.2)
    assert isinstance(d, float) and d >= 0.2
    assert [e["event"] for e in logs] == ["lead_in.target_exceeds_limits"]
    plan = T.plan_lead_in_report(model, traj.traj, CIRCLE, p0, 0.0, 0.2, 100.0, 0.2)
    assert not plan.target_within_limits
    np.testing.assert_allclose(plan.target_max_speed[3], 2 * np.pi * 0.05, rtol=1e-6)
    np.testing.assert_allclose(plan.target_max_speed[2], 2 * np.pi * 0.05, rtol=1e-6)
    run = tw.with_start(traj, p0=p0, lead_t=d)
    v, _ = fd_slider_rates(model, run, CIRCLE, 0.0, d)
    assert np.all(v <= plan.speed_bound * (1 + 1e-4))
    assert np.all(v <= 1.05 * plan.target_max_speed * (1 + 1e-4))


def test_planner_errors(model):
    traj = tw.make_traj().traj
    with pytest.raises(ValueError, match="max_slider_speed"):
        T.plan_lead_in(model, traj, POINTS, [0.1, -0.05, 0], 0.0, 0.01, 100.0, 0.2,
                       max_duration=1.0)
    with pytest.raises(ValueError, match="min_duration"):
        T.plan_lead_in(model, traj, POINTS, [0, 0, 0], 0.0, 0.2, 100.0, 0.0)
    with pytest.raises(ValueError, match="p0"):
        T.plan_lead_in(model, traj, POINTS, [0, 0], 0.0, 0.2, 100.0, 0.2)
    with pytest.raises(ValueError, match="kind"):
        T.plan_lead_in(model, traj, 5, [0, 0, 0], 0.0, 0.2, 100.0, 0.2)
    with pytest.raises(ValueError, match="workspace"):
        T.slider_rates_along(model, *tw.make_traj(radius=0.3), CIRCLE, np.linspace(0, 1, 11))
    with pytest.raises(ValueError, match="start"):
        T.slider_rates_along(model, traj, np.zeros(3), CIRCLE, np.linspace(0, 1, 11))
    assert T.plan_lead_in(model, traj, HOLD, [0.01, 0, 0], 0.0, 0.2, 100.0, 0.2) == 0.2
