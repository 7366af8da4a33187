"""The fused per-cycle kernel and its holder: a twin of the cycle, statuses, no recompiling, the
velocity estimators (the tracker: poles, lag, twin, state, gain check)."""

from __future__ import annotations

import numpy as np
import pytest

from asserts import assert_close, assert_status
from reference.law_twin import (
    advance_twin, coupling_twin, dirty_derivative_twin, fast_radius_twin, held_loop_gains_twin,
    law_twin, sampled_loop_twin, tracker_matrices_twin, tracker_twin,
)
from reference.model_twin import (
    drive_slider_force_twin,
    coriolis_twin, gravity_twin, ik_twin, jacobian_twin, mass_matrix_twin,
)
from rtctl.model import layout as L
from rtctl.control.core import (
    Core, LeadIn, control_step, track_checked, tracker_gains, tracker_gains_checked,
)

HOME = np.zeros(3)
HARD_FAULTS = (L.ST_NONFINITE | L.ST_BAD_INPUT | L.ST_SINGULAR | L.ST_NOT_CONVERGED
               | L.ST_ENCODER_FAULT)


@pytest.fixture(scope="module")
def arrays(default_arrays):
    return default_arrays


@pytest.fixture(scope="module")
def warm_core(arrays):
    core = Core(arrays)
    core.warm_up()
    return core


def _core(arrays, params=(), **opts):
    """A fresh Core sharing the compiled kernel (same array types), options overridden and
    ``params`` ((slot, value) pairs, slot an index or a slice) changed before the build (the
    Core's parameters are read-only)."""
    if params:
        p = np.array(arrays.params)
        for slot, value in params:
            p[slot] = value
        arrays = arrays._replace(params=p)
    core = Core(arrays, LeadIn(enabled=False))
    for slot, value in opts.items():
        core.opts[getattr(L, slot)] = value
    return core


def _hold(core, p0=HOME, t0=0.0):
    core.opts[L.OPT_TRAJ] = L.TRAJ_KIND_HOLD
    core.activate(p0, t0)


def test_warm_up_compiles_once_and_the_loop_adds_nothing(warm_core, arrays):
    if not hasattr(control_step, "signatures"):
        pytest.skip("NUMBA_DISABLE_JIT: nothing is compiled")
    n_sigs = len(control_step.signatures)
    core = Core(arrays)        # a second holder: same array types, nothing new to compile
    core.warm_up()
    core.activate(HOME, 0.0)
    zs = ik_twin(core.model, HOME)
    for k in range(200):
        core.step(zs, k * core.dt, core.dt)
    assert len(control_step.signatures) == n_sigs
    assert warm_core.warm_up_s is not None and warm_core.warm_up_s >= 0.0
    np.testing.assert_array_equal(core.cstate[L.CS_QFK:L.CS_QFK + 3], core.out[L.SIG_Q:L.SIG_Q + 3])


def test_a_warm_step_calls_the_compiled_entry_and_gives_the_dispatchers_result(arrays):
    """After warm-up the Core calls control_step's compiled entry for its own arrays (no
    type dispatch per cycle); the outputs and the state are the dispatcher's, bit for bit."""
    if not hasattr(control_step, "signatures"):
        pytest.skip("NUMBA_DISABLE_JIT: nothing is compiled")
    core = Core(arrays)
    core.warm_up()
    assert core._entry is not None
    core.activate(HOME, 0.0)
    twin_cs, twin_out = core.cstate.copy(), core.out.copy()
    zs = ik_twin(core.model, HOME)
    for k in range(50):
        st = core.step(zs + 1e-6 * k, k * core.dt, core.dt)
        twin_in = core.inp.copy()
        st_twin = control_step(core.params, core.opts, twin_cs, twin_in, core.ws, twin_out)
        assert st == st_twin
        np.testing.assert_array_equal(core.out, twin_out)
        np.testing.assert_array_equal(core.cstate, twin_cs)


@pytest.mark.parametrize("law", [L.LAW_PRINTED, L.LAW_REACHING])
def test_cycle_matches_a_twin_of_its_stages(arrays, law):
    """Measured sliders of a known motion -> FK, dirty derivative, model, law, allocation."""
    core = _core(arrays, OPT_LAW=law, OPT_ALLOC=L.ALLOC_MIN_NORM)
    core.activate(np.array([0.05, 0.0, 0.0]), 0.0)      # circle from its start point, no lead-in
    model = core.model
    gains = core.params[L.OFF_GAINS:L.OFF_GAINS + L.GAIN_SIZE]
    dt = core.dt
    n = 40
    t = np.arange(n) * dt
    rng = np.random.default_rng(7)
    amp = rng.uniform(-2e-3, 2e-3, 3)
    poses = np.array([[0.05, 0.0, 0.0]]) + amp * np.sin(2 * np.pi * 3.0 * t)[:, None]
    v_twin = dirty_derivative_twin(poses, dt, gains[L.GAIN_VEL_CUTOFF])
    rho, tau_hat = np.zeros(3), np.zeros(3)
    for k in range(n):
        st = core.step(ik_twin(model, poses[k]), t[k], dt)
        assert_status(st, forbidden=HARD_FAULTS, what=f"cycle {k}")
        out = core.out
        q = out[L.SIG_Q:L.SIG_Q + 3]
        assert_close(q, poses[k], atol=1e-11, what="FK pose")
        assert_close(out[L.SIG_QDOT:L.SIG_QDOT + 3], v_twin[k], atol=1e-7, rtol=1e-6,
                     what="velocity estimate")
        qdot = out[L.SIG_QDOT:L.SIG_QDOT + 3]
        M, C, G = mass_matrix_twin(model, q), coriolis_twin(model, q, qdot), gravity_twin(model, q)
        tau, e, s, A = law_twin(gains, core.opts, rho, tau_hat, out[L.SIG_QD:L.SIG_QD + 3],
                                out[L.SIG_QD_DOT:L.SIG_QD_DOT + 3],
                                out[L.SIG_QD_DDOT:L.SIG_QD_DDOT + 3], q, qdot,
                                out[L.SIG_ALPHA], M, C, G)
        assert_close(out[L.SIG_TAU:L.SIG_TAU + 3], tau, rtol=1e-6, what=f"tau at cycle {k}")
        assert_close(out[L.SIG_S:L.SIG_S + 3], s, rtol=1e-6, atol=1e-9, what="s")
        J = jacobian_twin(model, q)
        F = drive_slider_force_twin(core.params[L.OFF_DRIVE:], J, out[L.SIG_QD_DOT:L.SIG_QD_DOT + 3],
                                    out[L.OUT_F:L.OUT_F + 4])   # what the command gives at the sliders
        assert_close(J.T @ F, out[L.SIG_TAU:L.SIG_TAU + 3], rtol=1e-9, what="J^T F = tau")
        assert_close(F, J @ np.linalg.solve(J.T @ J, tau), rtol=1e-6, what="minimum-norm F")
        assert_close(out[L.SIG_TAUHAT:L.SIG_TAUHAT + 3], tau_hat, rtol=1e-9, atol=1e-12)
        assert out[L.SIG_EC] == pytest.approx(-e[0] * np.sin(out[L.SIG_ALPHA])
                                              + e[1] * np.cos(out[L.SIG_ALPHA]), abs=1e-15)
        rho, tau_hat = advance_twin(gains, core.opts[L.OPT_ADAPT], rho, tau_hat, dt, A,
                                    out[L.SIG_S:L.SIG_S + 3])
    assert np.abs(tau_hat).max() > 0.0       # the adaptation did run


def test_raw_difference_velocity(arrays):
    core = _core(arrays, OPT_VEL_EST=L.VEL_DIFF)
    _hold(core)
    q0, q1 = np.array([0.0, 0.001, 0.0]), np.array([1e-4, 0.0011, 2e-4])
    core.step(ik_twin(core.model, q0), 0.0, 1e-3)
    assert np.all(core.out[L.SIG_QDOT:L.SIG_QDOT + 3] == 0.0)          # first cycle: zero
    core.step(ik_twin(core.model, q1), 1e-3, 1e-3)
    assert_close(core.out[L.SIG_QDOT:L.SIG_QDOT + 3], (q1 - q0) / 1e-3, rtol=1e-8)


@pytest.mark.parametrize("dt, t", [(0.0, 0.0), (-5e-4, 0.0), (np.nan, 0.0), (np.inf, 0.0),
                                   (5e-4, np.nan)])
def test_bad_timing_gives_bad_input_and_zero_forces(arrays, dt, t):
    core = _core(arrays)
    _hold(core)
    zs = ik_twin(core.model, HOME)
    core.step(zs, 0.0, core.dt)
    before = core.cstate.copy()
    st = core.step(zs, t, dt)
    assert_status(st, required=L.ST_BAD_INPUT)
    assert np.all(core.out[0:4] == 0.0) and np.all(np.isfinite(core.out))
    np.testing.assert_array_equal(core.cstate, before)        # state untouched


def test_nonfinite_reading_and_bad_option(arrays):
    core = _core(arrays)
    _hold(core)
    zs = ik_twin(core.model, HOME)
    zs[2] = np.nan
    st = core.step(zs, 0.0, core.dt)
    assert_status(st, required=L.ST_NONFINITE)
    assert np.all(core.out[0:4] == 0.0) and np.all(np.isfinite(core.out))
    for slot in ("OPT_CONTROLLER", "OPT_ALLOC", "OPT_VEL_EST", "OPT_TRAJ", "OPT_FK_EXCLUDE"):
        core = _core(arrays, **{slot: 9})
        st = core.step(ik_twin(core.model, HOME), 0.0, core.dt)
        assert_status(st, required=L.ST_BAD_INPUT, what=slot)
        assert np.all(core.out[0:4] == 0.0)


def test_encoder_consistency_residual(arrays):
    core = _core(arrays)
    _hold(core)
    lim = core.params[L.OFF_LIMITS + L.LIM_ENC_RES]
    zs = ik_twin(core.model, HOME)
    assert_status(core.step(zs, 0.0, core.dt), forbidden=L.ST_ENCODER_FAULT)
    assert core.out[L.SIG_FK_RES] < 1e-12
    for slider in (0, 1, 3):
        bad = zs.copy()
        bad[slider] += 3 * lim
        core.reset(HOME)
        st = core.step(bad, 0.0, core.dt)
        assert_status(st, required=L.ST_ENCODER_FAULT, what=f"offset on slider {slider + 1}")
        assert core.out[L.SIG_FK_RES] > lim
    # FK from the other three sliders: an offset on the excluded one is the residual
    core = _core(arrays, OPT_FK_EXCLUDE=4)
    _hold(core)
    q = np.array([0.01, -0.02, 0.05])
    bad = ik_twin(core.model, q)
    bad[3] += 1e-4
    core.step(bad, 0.0, core.dt)
    assert_close(core.out[L.SIG_Q:L.SIG_Q + 3], q, atol=1e-11, what="three-slider FK")
    assert core.out[L.SIG_FK_RES] == pytest.approx(1e-4, rel=1e-6)


def test_limit_statuses(arrays):
    # following error: hold the home pose, measure 20 mm away (limit 10 mm)
    core = _core(arrays)
    _hold(core)
    zs_home = ik_twin(core.model, HOME)
    st = core.step(ik_twin(core.model, np.array([0.02, 0.0, 0.0])), 0.0, core.dt)
    assert_status(st, required=L.ST_FOLLOWING_ERROR, forbidden=L.ST_POSITION_LIMIT)
    # position limit: y = 0.135 m is inside the workspace but outside [-0.13, 0.13]
    core = _core(arrays)
    _hold(core, np.array([0.135, 0.0, 0.0]))
    st = core.step(ik_twin(core.model, np.array([0.135, 0.0, 0.0])), 0.0, core.dt)
    assert_status(st, required=L.ST_POSITION_LIMIT)
    # velocity limit: 1 mm in one 0.5 ms cycle is 2 m/s (> 1 m/s), raw difference
    core = _core(arrays, OPT_VEL_EST=L.VEL_DIFF)
    _hold(core)
    core.step(zs_home, 0.0, core.dt)
    st = core.step(ik_twin(core.model, np.array([0.0, 0.001, 0.0])), core.dt, core.dt)
    assert_status(st, required=L.ST_VELOCITY_LIMIT)
    # force trip: 1 N trip level, gravity alone needs more
    core = _core(arrays, [(slice(L.OFF_LIMITS + L.LIM_FTRIP, L.OFF_LIMITS + L.LIM_FTRIP + 4),
                           1.0)])
    _hold(core)
    st = core.step(zs_home, 0.0, core.dt)
    assert_status(st, required=L.ST_FORCE_LIMIT)
    assert np.abs(core.out[0:4]).max() > 1.0          # the command is still written (finite)
    # a reading outside the workspace: FK fails, no force at all
    core = _core(arrays)
    _hold(core)
    st = core.step(np.array([0.5, 0.5, 0.5, -0.3]), 0.0, core.dt)
    assert st & (L.ST_SINGULAR | L.ST_NOT_CONVERGED | L.ST_ENCODER_FAULT)
    assert np.all(np.isfinite(core.out))


def test_bounded_allocation_keeps_forces_inside(arrays):
    lim = L.OFF_LIMITS
    core = _core(arrays, [(slice(lim + L.LIM_FMAX, lim + L.LIM_FMAX + 4), 200.0),
                          (slice(lim + L.LIM_FMIN, lim + L.LIM_FMIN + 4), -200.0)],
                 OPT_ALLOC=L.ALLOC_BOUNDED)
    _hold(core)
    st = core.step(ik_twin(core.model, HOME), 0.0, core.dt)   # gravity needs ~260 N per slider
    assert_status(st, required=L.ST_ALLOC_INFEASIBLE,
                  forbidden=L.ST_TRIP_DEFAULT)
    assert np.abs(core.out[0:4]).max() <= 200.0
    assert core.out[L.SIG_ALLOC_ERR] > 0.0


def test_activate_sets_the_start_in_the_state(arrays):
    core = Core(arrays, LeadIn(enabled=True, max_slider_speed=0.2, max_slider_accel=100.0,
                               min_duration=0.2))
    p0 = np.array([0.02, -0.01, 0.0])
    lead = core.activate(p0, 1.5)
    start = core.cstate[L.CS_START:L.CS_START + L.START_SIZE]
    np.testing.assert_array_equal(start[L.START_P0:L.START_P0 + 3], p0)
    assert start[L.START_T0] == 1.5 and start[L.START_LEAD] == lead >= 0.2
    np.testing.assert_array_equal(core.start, start)
    np.testing.assert_array_equal(core.cstate[L.CS_QFK:L.CS_QFK + 3], p0)
    core.reset(HOME)                                        # a reset keeps the run's start
    np.testing.assert_array_equal(core.start[L.START_P0:L.START_P0 + 3], p0)
    core.step(ik_twin(core.model, p0), 1.0, core.dt)        # before t0: hold p0
    assert_close(core.out[L.SIG_QD:L.SIG_QD + 3], p0, atol=1e-15)
    off = Core(arrays, LeadIn(enabled=False))
    assert off.activate(p0, 0.0) == 0.0
    # without explicit settings the arrays decide: the raw-start configuration has no lead-in
    from rtctl.config.build import build_core_arrays
    from rtctl.config.loader import load_default
    raw = Core(build_core_arrays(load_default(["trajectory.lead_in.enabled=false"])))
    assert raw.lead_in.enabled is False and raw.activate(p0, 0.0) == 0.0
    assert Core(arrays).lead_in == LeadIn(min_duration=0.2)
    assert off.start[L.START_LEAD] == 0.0 and off.lead_time == 0.0
    with pytest.raises(ValueError, match="p0"):
        core.activate([0.0, np.nan, 0.0], 0.0)
    with pytest.raises(ValueError, match="t0"):
        core.activate(p0, np.inf)
    with pytest.raises(ValueError, match="pose_guess"):
        core.reset([0.0, 0.0])


def test_parameters_are_read_only_and_a_whole_run_leaves_them_unchanged(arrays):
    core = Core(arrays, LeadIn(enabled=True, min_duration=0.2))
    before = core.params.copy()
    assert not core.params.flags.writeable and not arrays.params.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        core.params[L.OFF_TRAJ + L.TRAJ_RADIUS] = 0.0
    core.warm_up()
    core.opts[L.OPT_TRAJ] = L.TRAJ_KIND_CIRCLE
    p0 = np.array([0.01, -0.005, 0.02])
    lead = core.activate(p0, 0.25)
    assert lead > 0.2
    for k in range(4000):                               # lead-in and part of the circle
        t = 0.25 + k * core.dt
        qd = np.array(core.out[L.SIG_QD:L.SIG_QD + 3]) if k else p0
        core.step(ik_twin(core.model, qd), t, core.dt)
    core.reset(p0)
    core.activate(HOME, 3.0)
    np.testing.assert_array_equal(core.params, before)
    np.testing.assert_array_equal(arrays.params, before)


# ----------------------------------------------------------------------------- the tracker
@pytest.mark.parametrize("bandwidth_hz, dt", [(50.0, 5e-4), (800.0, 5e-4), (800.0, 1e-4),
                                              (3000.0, 2e-4)])
def test_tracker_gains_put_a_triple_pole_at_theta(bandwidth_hz, dt):
    """The estimation error e+ = (I - K H) F e of the kernel's gains has (z - theta)^3 as its
    characteristic polynomial, theta = exp(-2 pi f_b dt); the twin's closed forms agree."""
    alpha, beta, gamma = tracker_gains_checked(bandwidth_hz, dt)
    F, K_twin, H = tracker_matrices_twin(bandwidth_hz, dt)
    K = np.array([alpha, beta / dt, 2.0 * gamma / dt ** 2])
    assert_close(K, K_twin, rtol=1e-13, what="gains")
    theta = np.exp(-2.0 * np.pi * bandwidth_hz * dt)
    charpoly = np.poly((np.eye(3) - np.outer(K, H)) @ F)
    assert_close(charpoly, np.poly([theta] * 3), atol=1e-12, what="characteristic polynomial")


def test_tracker_is_lag_free_for_constant_acceleration_and_the_differences_are_not():
    """A pose of constant acceleration: after the start transient (theta^k) the tracker's velocity
    is exact, while the backward difference lags dt/2 and the dirty derivative dt/2 plus the
    low pass's a dt / (1 - a), a = exp(-2 pi f_c dt) (0.45 ms at 400 Hz and 2 kHz)."""
    dt, fb, fc = 5e-4, 800.0, 400.0
    t = np.arange(400) * dt
    acc = np.array([2.0, -1.5, 4.0])
    q = np.array([0.01, -0.02, 0.1]) + 0.3 * t[:, None] + 0.5 * acc * t[:, None] ** 2
    v_true = 0.3 + acc * t[:, None]
    lag_free = track_checked(q, dt, fb)
    assert_close(lag_free[-50:], v_true[-50:], atol=1e-9, what="tracker velocity")
    assert_close(lag_free, tracker_twin(q, dt, fb), atol=1e-9, what="tracker twin")
    diff = np.diff(q, axis=0) / dt
    assert_close(v_true[-1] - diff[-1], acc * dt / 2, rtol=1e-6, what="difference lag dt/2")
    dirty = dirty_derivative_twin(q, dt, fc)
    a = np.exp(-2 * np.pi * fc * dt)
    lag = dt / 2 + a * dt / (1 - a)
    assert_close(v_true[-1] - dirty[-1], acc * lag, rtol=1e-6, what="dirty lag")


def test_deadbeat_tracker_is_the_half_sample_lead_difference():
    """theta -> 0 (f_b >> rate): the tracker forgets its start after three samples and becomes the
    backward difference with a half-sample lead, (3 q_k - 4 q_k-1 + q_k-2) / (2 dt)."""
    rng = np.random.default_rng(2)
    dt = 5e-4
    y = rng.normal(0.0, 1e-3, (40, 3))
    v = track_checked(y, dt, 1e9)
    lead = (3 * y[2:] - 4 * y[1:-1] + y[:-2]) / (2 * dt)
    assert_close(v[3:], lead[1:], rtol=1e-9, what="deadbeat tracker")


def test_tracker_wrapper_matches_the_twin_on_noise_and_validates():
    rng = np.random.default_rng(11)
    y = np.cumsum(rng.normal(0.0, 1e-6, (300, 3)), axis=0)
    for fb in (60.0, 800.0):
        assert_close(track_checked(y, 5e-4, fb), tracker_twin(y, 5e-4, fb), atol=1e-10,
                     what=f"bandwidth {fb}")
    for bad in (0.0, -5.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="bandwidth_hz"):
            tracker_gains_checked(bad, 5e-4)
        with pytest.raises(ValueError, match="dt"):
            track_checked(y, bad, 800.0)
    with pytest.raises(ValueError, match="samples"):
        track_checked(np.zeros(5), 5e-4, 800.0)
    with pytest.raises(ValueError, match="samples"):
        track_checked([[0.0, np.nan]], 5e-4, 800.0)
    g = np.ones(3)
    assert_status(tracker_gains(np.nan, 5e-4, g), L.ST_BAD_INPUT)
    assert np.all(g == 0.0)


def test_cycle_with_the_tracker_matches_the_twin_and_keeps_its_state(arrays):
    """control_step with VEL_TRACK: SIG_QDOT is the twin's velocity, cstate holds q_hat, v_hat,
    a_hat; the first cycle (and the first after a reset) starts at rest on the measurement."""
    core = _core(arrays, OPT_VEL_EST=L.VEL_TRACK)
    _hold(core, np.array([0.02, 0.0, 0.0]))
    fb = core.params[L.OFF_GAINS + L.GAIN_VEL_BANDWIDTH]
    dt, n = core.dt, 60
    rng = np.random.default_rng(3)
    amp = rng.uniform(-1e-3, 1e-3, 3)
    t = np.arange(n) * dt
    poses = np.array([0.02, 0.0, 0.0]) + amp * np.sin(2 * np.pi * 5.0 * t)[:, None]
    F, K, H = tracker_matrices_twin(fb, dt)
    x = np.stack([poses[0], np.zeros(3), np.zeros(3)])
    for k in range(n):
        assert_status(core.step(ik_twin(core.model, poses[k]), t[k], dt), forbidden=HARD_FAULTS)
        if k:
            xp = F @ x
            x = xp + np.outer(K, poses[k] - xp[0])
        assert_close(core.out[L.SIG_QDOT:L.SIG_QDOT + 3], x[1], atol=1e-8, what=f"v at {k}")
        cs = core.cstate
        for slot, row in ((L.CS_QHAT, 0), (L.CS_QDOT, 1), (L.CS_AHAT, 2)):
            assert_close(cs[slot:slot + 3], x[row], atol=1e-8 * 10 ** (2 * row), what="state")
    assert np.abs(core.cstate[L.CS_AHAT:L.CS_AHAT + 3]).max() > 1e-3      # it did track
    core.reset(poses[-1])
    core.step(ik_twin(core.model, poses[-1]), 0.0, dt)
    assert np.all(core.out[L.SIG_QDOT:L.SIG_QDOT + 3] == 0.0)
    assert_close(core.cstate[L.CS_QHAT:L.CS_QHAT + 3], poses[-1], atol=1e-12)
    assert np.all(core.cstate[L.CS_AHAT:L.CS_AHAT + 3] == 0.0)


def test_tracker_uses_each_cycles_dt(arrays):
    """Irregular cycles (a late read): the prediction and the gains use the measured dt, so a
    motion of constant acceleration stays exact."""
    core = _core(arrays, OPT_VEL_EST=L.VEL_TRACK)
    _hold(core)
    rng = np.random.default_rng(5)
    dts = core.dt * rng.choice([1.0, 1.0, 1.0, 2.0, 0.5], 300)
    t = np.concatenate([[0.0], np.cumsum(dts[1:])])
    a = np.array([1.0, -2.0, 3.0])
    for k in range(len(t)):
        q = 0.2 * a * t[k] ** 2 * 0.5 + 1e-3 * a
        core.step(ik_twin(core.model, q), t[k], dts[k])
    assert_close(core.out[L.SIG_QDOT:L.SIG_QDOT + 3], 0.2 * a * t[-1], rtol=1e-6,
                 what="velocity after irregular cycles")


@pytest.mark.parametrize("bandwidth", [0.0, -100.0, np.nan])
def test_tracker_bad_bandwidth_is_bad_input_from_the_first_cycle(arrays, bandwidth):
    core = _core(arrays, [(L.OFF_GAINS + L.GAIN_VEL_BANDWIDTH, bandwidth)],
                 OPT_VEL_EST=L.VEL_TRACK)
    _hold(core)
    zs = ik_twin(core.model, HOME)
    for k in range(2):
        st = core.step(zs, k * core.dt, core.dt)
        assert_status(st, required=L.ST_BAD_INPUT, what=f"cycle {k}")
        assert np.all(core.out[0:4] == 0.0)
        assert core.cstate[L.CS_INIT] == 0.0              # the state never advanced


def test_gain_check_linearises_the_tracker_state():
    """The gain check's one-cycle map carries q_hat and a_hat: its radius equals the linear twin's
    with the tracker (and differs from the dirty derivative's)."""
    from reference.model_twin import mass_matrix_twin
    from rtctl.config.loader import load_default
    from rtctl.analysis import gaincheck as gc
    pose = "gain_check.poses=[[0.0, 0.0, 0.0]]"
    ideal = "machine.drive_train.amplifier_bandwidth_hz=[.inf, .inf, .inf, .inf]"  # twin: no lag
    cfg = load_default(["controller.velocity_estimator.kind=tracker", pose, ideal])
    fb = cfg["controller"]["velocity_estimator"]["bandwidth_hz"]
    lm = gc.LoopModel(cfg)
    assert lm.size(1) == 12 + 4 + 6 + 3
    model = np.array(lm.model)
    M = mass_matrix_twin(model, np.zeros(3))
    g = np.array(lm.params[L.OFF_GAINS:L.OFF_GAINS + L.GAIN_SIZE])
    for rate, delay in ((2000.0, 0), (3000.0, 1)):
        report = gc.check_gains(cfg, delay, rate_hz=rate)
        twin = max(fast_radius_twin(sampled_loop_twin(
            M, *held_loop_gains_twin(M, g, coupling_twin(g, L.SIGMA_PAPER, a), L.LAW_PRINTED),
            rate, delay, "tracker", bandwidth_hz=fb)) for a in gc.ALPHAS)
        assert report.poses[0].radius_fast == pytest.approx(twin, rel=2e-3), (rate, delay)
    dirty = gc.check_gains(load_default([pose, ideal]), 0).poses[0].radius_fast
    assert abs(dirty - gc.check_gains(cfg, 0).poses[0].radius_fast) > 0.02
