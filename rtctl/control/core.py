"""The fused per-cycle kernel ``control_step`` and its Python holder :class:`Core`.

One compiled call per cycle does, in order (arrays and slots of :mod:`rtctl.model.layout`):

1. **Inputs**: ``dt <= 0``, non-finite ``t``/``dt`` or an unknown option -> ``ST_BAD_INPUT``;
   a non-finite slider reading -> ``ST_NONFINITE``. Either gives zero forces at once.
2. **Pose**: forward kinematics from the four sliders (or the three left when
   ``opts[OPT_FK_EXCLUDE] = n``), warm-started from ``cstate[CS_QFK]``, capped at
   ``LIM_FK_ITER`` iterations with tolerance ``LIM_FK_TOL``. The encoder-consistency residual
   ``||IK(q) - zs||`` above ``LIM_ENC_RES`` -> ``ST_ENCODER_FAULT``.
3. **Velocity**: ``VEL_DIRTY``: ``qdot+ = a qdot + (1 - a) (q - q_prev) / dt`` with
   ``a = exp(-2 pi f_c dt)`` (the exact discretisation of a first-order low pass of cutoff
   ``f_c = GAIN_VEL_CUTOFF`` on the backward difference); ``VEL_DIFF``: the raw backward
   difference; ``VEL_TRACK``: the alpha-beta-gamma tracker of :func:`tracker_step` (bandwidth
   ``GAIN_VEL_BANDWIDTH``, state ``CS_QHAT``, ``CS_QDOT``, ``CS_AHAT``; lag-free for motions of
   constant acceleration). The first cycle after a reset has zero velocity (the tracker starts
   at the measured pose with zero velocity and acceleration).
4. **Workspace**: margins ``S_i / L_i^2`` and ``cond(J)`` (``ST_NEAR_SINGULAR`` below
   ``LIM_MARGIN_MIN`` / above ``LIM_COND_MAX``).
5. **Reference** ``q_d, qd_dot, qd_ddot`` at ``t`` and its tangent angle ``alpha``.
6. **Model** ``M, C, G`` of the controller's model at ``(q, qdot)``.
7. **Law** (:mod:`rtctl.control.laws`) -> ``tau``; the contour error ``e_c``.
8. **Allocation** ``J^T F = tau`` by ``opts[OPT_ALLOC]`` (min-norm or bounded with preload),
   then the drive-train feedforward: ``F_cmd = (F + F_fric(J qd_dot) - F_off) / eta`` (the
   force bounds apply to ``F_cmd``: the allocation gets them mapped to the sliders).
9. **Limits**: ``|F_i| > LIM_FTRIP`` -> ``ST_FORCE_LIMIT``; pose outside ``[QMIN, QMAX]`` ->
   ``ST_POSITION_LIMIT``; ``|qdot_i| > VMAX`` -> ``ST_VELOCITY_LIMIT``; ``|e_i| > FE_MAX`` ->
   ``ST_FOLLOWING_ERROR``; anything non-finite -> ``ST_NONFINITE``.
10. **Outputs and state**: forces and every ``SIG_*`` into ``out``; the controller state
    (``rho``, ``tau_hat``, velocity filter, FK warm start, ``alpha``) advances only when the
    cycle's values are finite. Non-finite outputs are replaced by 0 (forces then all 0).

The kernel returns the OR of every status; whether a status trips a stop is the supervisor's
decision (``CoreArrays.trip_mask``). It allocates nothing (the intermediate vectors and
matrices are tuples of floats; ``ws`` is the scratch of the infeasible allocation's search),
raises nothing and reads no clock.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from rtctl.model import layout as L
from rtctl.model._jit import kernel
from rtctl.control.allocation import ALLOC_WS_SIZE, allocate_bounded_t, finite_tuple, min_norm_t
from rtctl.control.laws import advance_integrals_t, gain_tuple, control_law_t, options_valid
from rtctl.control.trajectory import plan_lead_in, reference_t, tangent_angle_t, traj_tuple
from rtctl.model.drive_train import drive_command_t, slider_bounds_t
from rtctl.model.dynamics import (coriolis9, gravity_of_legs, inertia_of_legs, mass_matrix9,
                                  mass_params)
from rtctl.model.kinematics import (
    fk_inputs_status, fk_solve, inverse_kinematics, leg_geometry, legs, margins_of_legs,
)
from rtctl.model.layout import (
    ALLOC_BOUNDED, ALLOC_MIN_NORM, CS_AHAT, CS_ALPHA, CS_INIT, CS_QDOT, CS_QFK, CS_QHAT, CS_QPREV,
    CS_RHO, CS_TAUHAT, CTRL_ASMC, GAIN_VEL_BANDWIDTH, GAIN_VEL_CUTOFF, IN_DT, IN_T, IN_ZS,
    LIM_COND_MAX, LIM_ENC_RES, LIM_FE_MAX, LIM_FK_ITER, LIM_FK_TOL, LIM_FMAX, LIM_FMIN, LIM_FTRIP,
    LIM_MARGIN_MIN, LIM_PRELOAD, LIM_QMAX, LIM_QMIN, LIM_VMAX, MODEL_RP3, MODEL_SIZE, OFF_DRIVE,
    OFF_GAINS,
    OFF_LIMITS, OFF_MODEL, OFF_TRAJ, OPT_ADAPT, OPT_ALLOC, OPT_CONTROLLER, OPT_FK_EXCLUDE,
    OPT_LAW, OPT_RHO_NORM, OPT_SIGMA, OPT_SWITCH, OPT_TRAJ, OPT_VEL_EST, OUT_F, OUT_SIZE,
    SIG_ALLOC_ERR, SIG_ALPHA, SIG_COND, SIG_E, SIG_EC, SIG_FK_ITER, SIG_FK_RES, SIG_MARGIN, SIG_Q,
    SIG_QD, SIG_QDOT, SIG_QD_DDOT, SIG_QD_DOT, SIG_RHO, SIG_S, SIG_TAU, SIG_TAUHAT, ST_BAD_INPUT,
    ST_ENCODER_FAULT, ST_FOLLOWING_ERROR, ST_FORCE_LIMIT, ST_NONFINITE, ST_OK, ST_POSITION_LIMIT,
    ST_SINGULAR, ST_VELOCITY_LIMIT, TRAJ_KIND_CIRCLE, TRAJ_KIND_HOLD, TRAJ_KIND_POINTS,
    TRAJ_KIND_SINES,
    TRAJ_LEAD_T, TRAJ_P0, TRAJ_SIZE, TRAJ_T0, VEL_DIFF, VEL_DIRTY, VEL_TRACK, WS_SIZE,
)

__all__ = ["control_step", "Core", "LeadIn", "CORE_WS_MIN", "tracker_gains", "tracker_step",
           "tracker_gains_checked", "track_checked"]

# The cycle creates no array view and passes no array between its helpers: the stages below
# are inlined into control_step (kernel(inline="always")) and read and write the six arrays
# at fixed slots; the physics comes from tuple helpers of the stage modules, which compile to
# straight-line code without reference counting (every array view would cost an atomic
# increment and decrement per use). ``params[MODEL_*]`` is the model: OFF_MODEL is 0.
assert OFF_MODEL == 0
CORE_WS_MIN = ALLOC_WS_SIZE   # scratch used by the step (the infeasible allocation's search)
assert CORE_WS_MIN <= WS_SIZE

_FATAL = ST_BAD_INPUT | ST_NONFINITE   # statuses after which no force is computed
_LIM = OFF_LIMITS
_GAIN = OFF_GAINS


# ----------------------------------------------------------------------------- tracker
@kernel
def tracker_gains_t(bandwidth_hz, dt):
    """``(status, alpha, beta, gamma)`` of :func:`tracker_gains` (zero gains when refused)."""
    if not (math.isfinite(bandwidth_hz) and bandwidth_hz > 0.0 and math.isfinite(dt)
            and dt > 0.0):
        return ST_BAD_INPUT, 0.0, 0.0, 0.0
    th = math.exp(-2.0 * math.pi * bandwidth_hz * dt)
    u = 1.0 - th
    return ST_OK, 1.0 - th * th * th, 1.5 * u * u * (1.0 + th), 0.5 * u * u * u


@kernel
def tracker_axis(g_alpha, g_beta, g_gamma, dt, q_hat, v_hat, a_hat, y):
    """One axis of :func:`tracker_step`: ``(q+, v+, a+)``."""
    qp = q_hat + dt * v_hat + 0.5 * dt * dt * a_hat
    vp = v_hat + dt * a_hat
    r = y - qp
    return qp + g_alpha * r, vp + g_beta * r / dt, a_hat + 2.0 * g_gamma * r / (dt * dt)


@kernel
def tracker_gains(bandwidth_hz, dt, out_g):
    """Steady-state gains ``out_g = [alpha, beta, gamma]`` of the critically damped tracker.

    ``theta = exp(-2 pi f_b dt)``; ``alpha = 1 - theta^3``, ``beta = 1.5 (1 - theta)^2 (1 +
    theta)``, ``gamma = 0.5 (1 - theta)^3``: the estimation error of :func:`tracker_step` then
    has a triple pole at ``z = theta`` (the continuous triple pole ``-2 pi f_b`` sampled at
    ``dt``). ``bandwidth_hz`` [Hz] and ``dt`` [s] must be finite and > 0, else ``ST_BAD_INPUT``
    (and ``out_g`` = 0: no correction).
    """
    st, out_g[0], out_g[1], out_g[2] = tracker_gains_t(bandwidth_hz, dt)
    return st


@kernel
def tracker_step(bandwidth_hz, dt, q_hat, v_hat, a_hat, y, ws, out):
    """One predict-correct cycle of the alpha-beta-gamma tracker, per axis.

    Predict over ``dt``: ``q_p = q_hat + dt v_hat + dt^2/2 a_hat``, ``v_p = v_hat + dt a_hat``;
    correct with the residual ``r = y - q_p``: ``q+ = q_p + alpha r``, ``v+ = v_p + beta r / dt``,
    ``a+ = a_hat + 2 gamma r / dt^2`` (gains of :func:`tracker_gains`).

    Parameters
    ----------
    bandwidth_hz : float [Hz]; dt : float [s], time since the previous measurement.
    q_hat, v_hat, a_hat : (n,) previous estimates [m or rad, /s, /s^2] (read only).
    y : (n,) measured pose.
    ws : (>= 3,) scratch (unused at present, kept for the contract). out : (3 n,) modified in
        place: ``[q+ (n), v+ (n), a+ (n)]``; it may be the very array the estimates are views
        of (each axis is read before written).

    Returns
    -------
    int : ``ST_BAD_INPUT`` for a bad bandwidth or dt (then ``out`` = the prediction), else 0.
    """
    st, ga, gb, gg = tracker_gains_t(bandwidth_hz, dt)
    n = y.shape[0]
    for i in range(n):
        out[i], out[n + i], out[2 * n + i] = tracker_axis(ga, gb, gg, dt, q_hat[i], v_hat[i],
                                                          a_hat[i], y[i])
    return st


# ----------------------------------------------------------------------------- cycle stages
@kernel(inline="always")
def _check_inputs(opts, cstate, inp):
    """ST_BAD_INPUT for a bad dt / t / option, ST_NONFINITE for a bad reading or state."""
    st = ST_OK
    dt = inp[IN_DT]
    if not (math.isfinite(dt) and dt > 0.0) or not math.isfinite(inp[IN_T]):
        st |= ST_BAD_INPUT
    if options_valid(opts) != ST_OK:
        st |= ST_BAD_INPUT
    if opts[OPT_FK_EXCLUDE] < 0 or opts[OPT_FK_EXCLUDE] > 4:
        st |= ST_BAD_INPUT
    if not (opts[OPT_ALLOC] == ALLOC_MIN_NORM or opts[OPT_ALLOC] == ALLOC_BOUNDED):
        st |= ST_BAD_INPUT
    v = opts[OPT_VEL_EST]
    if not (v == VEL_DIRTY or v == VEL_DIFF or v == VEL_TRACK):
        st |= ST_BAD_INPUT
    k = opts[OPT_TRAJ]
    if not (k == TRAJ_KIND_CIRCLE or k == TRAJ_KIND_POINTS or k == TRAJ_KIND_HOLD
            or k == TRAJ_KIND_SINES):
        st |= ST_BAD_INPUT
    for i in range(4):
        if not math.isfinite(inp[IN_ZS + i]):
            st |= ST_NONFINITE
    for i in range(cstate.shape[0]):
        if not math.isfinite(cstate[i]):
            st |= ST_NONFINITE
    return st


@kernel(inline="always")
def _pose_from_sliders(params, opts, cstate, inp):
    """FK of the cycle (stage 2): ``(status, pose, residual, iterations, legs at the pose)``."""
    excl = opts[OPT_FK_EXCLUDE]
    w = (0.0 if excl == 1 else 1.0, 0.0 if excl == 2 else 1.0, 0.0 if excl == 3 else 1.0,
         0.0 if excl == 4 else 1.0)
    zs = (inp[IN_ZS], inp[IN_ZS + 1], inp[IN_ZS + 2], inp[IN_ZS + 3])
    guess = (cstate[CS_QFK], cstate[CS_QFK + 1], cstate[CS_QFK + 2])
    max_iter = params[_LIM + LIM_FK_ITER]
    geo = leg_geometry(params)
    st = fk_inputs_status(zs, w, guess, max_iter)
    if st == ST_OK:
        st, y, z, b, res, iters, lt = fk_solve(geo, zs, w, guess, max_iter,
                                               params[_LIM + LIM_FK_TOL])
    else:                                # the guess (finite: checked with the state), no fit
        y, z, b, res, iters = guess[0], guess[1], guess[2], np.inf, 0.0
        lt = legs(geo, y, b)
    return st, (y, z, b), res, iters, lt


@kernel(inline="always")
def _measure(params, opts, cstate, inp, out):
    """FK, encoder residual and velocity estimate into ``out[SIG_Q]``, ``out[SIG_QDOT]``.

    Returns ``(status, legs at the pose, the tracker's new state (9-tuple))``.
    """
    st, pose, res, iters, lt = _pose_from_sliders(params, opts, cstate, inp)
    out[SIG_FK_RES] = res
    out[SIG_FK_ITER] = iters
    if not res <= params[_LIM + LIM_ENC_RES]:
        st |= ST_ENCODER_FAULT
    dt = inp[IN_DT]
    a = math.exp(-2.0 * math.pi * params[_GAIN + GAIN_VEL_CUTOFF] * dt)
    vel = opts[OPT_VEL_EST]
    init = cstate[CS_INIT] != 0.0
    trk = (pose[0], pose[1], pose[2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # first cycle: at rest
    if vel == VEL_TRACK:                 # a bad bandwidth is refused from the first cycle on
        st_g, ga, gb, gg = tracker_gains_t(params[_GAIN + GAIN_VEL_BANDWIDTH], dt)
        st |= st_g
        if init:
            y = tracker_axis(ga, gb, gg, dt, cstate[CS_QHAT], cstate[CS_QDOT],
                             cstate[CS_AHAT], pose[0])
            z = tracker_axis(ga, gb, gg, dt, cstate[CS_QHAT + 1], cstate[CS_QDOT + 1],
                             cstate[CS_AHAT + 1], pose[1])
            b = tracker_axis(ga, gb, gg, dt, cstate[CS_QHAT + 2], cstate[CS_QDOT + 2],
                             cstate[CS_AHAT + 2], pose[2])
            trk = (y[0], z[0], b[0], y[1], z[1], b[1], y[2], z[2], b[2])
    for i in range(3):
        out[SIG_Q + i] = pose[i]
        if not math.isfinite(pose[i]):
            st |= ST_NONFINITE
        if not init:
            out[SIG_QDOT + i] = 0.0
        elif vel == VEL_TRACK:
            out[SIG_QDOT + i] = trk[3 + i]
        else:
            raw = (pose[i] - cstate[CS_QPREV + i]) / dt
            if vel == VEL_DIRTY:
                out[SIG_QDOT + i] = a * cstate[CS_QDOT + i] + (1.0 - a) * raw
            else:
                out[SIG_QDOT + i] = raw
    return st, lt, trk


@kernel(inline="always")
def _reference_and_model(params, opts, cstate, inp, out, lt):
    """Margins, reference, tangent angle (stages 4, 5) into ``out``; the model at the pose
    (stage 6). Returns ``(status, alpha, M, C, G)`` (M, C row-major 9-tuples)."""
    geo = leg_geometry(params)
    mass = mass_params(params)
    st, m1, m2, m3, cond = margins_of_legs(geo, lt, params[_LIM + LIM_MARGIN_MIN],
                                           params[_LIM + LIM_COND_MAX])
    out[SIG_MARGIN] = min(m1, m2, m3)
    out[SIG_COND] = cond
    zero = (0.0, 0.0, 0.0)
    st_r, qd, qd_dot, qd_ddot = reference_t(traj_tuple(params, OFF_TRAJ), opts[OPT_TRAJ],
                                            inp[IN_T], (zero, zero, zero))
    for i in range(3):
        out[SIG_QD + i] = qd[i]
        out[SIG_QD_DOT + i] = qd_dot[i]
        out[SIG_QD_DDOT + i] = qd_ddot[i]
    alpha = tangent_angle_t(qd_dot[0], qd_dot[1], cstate[CS_ALPHA])
    out[SIG_ALPHA] = alpha
    st_m, m11, m12, m22, m23, m33, a, b, c, d = inertia_of_legs(geo, mass, lt)
    if not (math.isfinite(out[SIG_QDOT]) and math.isfinite(out[SIG_QDOT + 1])
            and math.isfinite(out[SIG_QDOT + 2]) and math.isfinite(out[SIG_Q + 1])):
        st_m |= ST_NONFINITE
    _, g1, g2, g3 = gravity_of_legs(geo, mass, lt)
    return (st | st_r | st_m, alpha, mass_matrix9(m11, m12, m22, m23, m33),
            coriolis9(a, b, c, d, out[SIG_QDOT], out[SIG_QDOT + 2]), (g1, g2, g3))


@kernel(inline="always")
def _law(params, opts, cstate, out, alpha, M, C, G):
    """The control law (stage 7) into ``out[SIG_E]``, ``out[SIG_S]``, ``out[SIG_TAU]`` and the
    contour error. Returns ``(status, A, tau)``."""
    sa = math.sin(alpha)
    ca = math.cos(alpha)
    st, A, e, s, tau = control_law_t(
        gain_tuple(params, _GAIN), opts[OPT_CONTROLLER], opts[OPT_LAW], opts[OPT_SIGMA],
        opts[OPT_SWITCH], opts[OPT_RHO_NORM],
        (cstate[CS_RHO], cstate[CS_RHO + 1], cstate[CS_RHO + 2]),
        (cstate[CS_TAUHAT], cstate[CS_TAUHAT + 1], cstate[CS_TAUHAT + 2]),
        (out[SIG_QD], out[SIG_QD + 1], out[SIG_QD + 2]),
        (out[SIG_QD_DOT], out[SIG_QD_DOT + 1], out[SIG_QD_DOT + 2]),
        (out[SIG_QD_DDOT], out[SIG_QD_DDOT + 1], out[SIG_QD_DDOT + 2]),
        (out[SIG_Q], out[SIG_Q + 1], out[SIG_Q + 2]),
        (out[SIG_QDOT], out[SIG_QDOT + 1], out[SIG_QDOT + 2]), alpha, sa, ca, M, C, G)
    for i in range(3):
        out[SIG_E + i] = e[i]
        out[SIG_S + i] = s[i]
        out[SIG_TAU + i] = tau[i]
    out[SIG_EC] = -e[0] * sa + e[1] * ca          # contour_error(e, alpha)
    return st, A, tau


@kernel
def _min_norm_with_error(j, tau):
    """ALLOC_MIN_NORM: ``(status, F, ||J^T F - tau||)`` (F = 0 on a non-finite input)."""
    if not (finite_tuple(j) and finite_tuple(tau)):
        st, f = ST_NONFINITE, (0.0, 0.0, 0.0, 0.0)
    else:
        st, f = min_norm_t(j, tau)
    err = 0.0
    for k in range(3):
        r = j[k] * f[0] + j[3 + k] * f[1] + j[6 + k] * f[2] + j[9 + k] * f[3]
        err += (r - tau[k]) * (r - tau[k])
    return st, f, math.sqrt(err)


@kernel(inline="always")
def _allocate(params, opts, ws, out, lt, tau):
    """Jacobian at the pose and slider forces for ``tau`` by ``opts[OPT_ALLOC]`` (stage 8),
    then the drive train's command for them (:func:`rtctl.model.drive_train.drive_command_t`)."""
    _, _, _, _, _, _, _, d1, d2, d3, _, _, cb = lt
    j = (-d1, 1.0, 0.0, -d2, 1.0, 0.0, 0.0, 1.0, params[MODEL_RP3] * cb - d3, -1.0, 0.0, 0.0)
    qdr = (out[SIG_QD_DOT], out[SIG_QD_DOT + 1], out[SIG_QD_DOT + 2])
    inf = math.inf
    lo, hi = (-inf, -inf, -inf, -inf), (inf, inf, inf, inf)
    if opts[OPT_ALLOC] == ALLOC_BOUNDED:     # the bounds hold the command: mapped to the sliders
        b, pre = _LIM + LIM_FMIN, _LIM + LIM_PRELOAD
        lo = (params[b], params[b + 1], params[b + 2], params[b + 3])
        b = _LIM + LIM_FMAX
        hi = (params[b], params[b + 1], params[b + 2], params[b + 3])
        slo, shi = slider_bounds_t(params, OFF_DRIVE, j, qdr, lo, hi)
        st, f, err, _ = allocate_bounded_t(
            j, tau, slo, shi, (params[pre], params[pre + 1], params[pre + 2], params[pre + 3]), ws)
    else:
        st, f, err = _min_norm_with_error(j, tau)
    f = drive_command_t(params, OFF_DRIVE, j, qdr, f, lo, hi)
    for i in range(4):
        out[OUT_F + i] = f[i]
    out[SIG_ALLOC_ERR] = err
    return st | lt[0]                    # jacobian(): the legs' status


@kernel(inline="always")
def _limit_checks(params, out):
    """Force trip, pose, velocity and following-error limits on the values in ``out``."""
    st = ST_OK
    for i in range(4):
        if not abs(out[OUT_F + i]) <= params[_LIM + LIM_FTRIP + i]:
            st |= ST_FORCE_LIMIT
    for i in range(3):
        q = out[SIG_Q + i]
        if not (params[_LIM + LIM_QMIN + i] <= q <= params[_LIM + LIM_QMAX + i]):
            st |= ST_POSITION_LIMIT
        if not abs(out[SIG_QDOT + i]) <= params[_LIM + LIM_VMAX + i]:
            st |= ST_VELOCITY_LIMIT
        if not abs(out[SIG_E + i]) <= params[_LIM + LIM_FE_MAX + i]:
            st |= ST_FOLLOWING_ERROR
    return st


@kernel(inline="always")
def _sanitize(st, out):
    """Non-finite signals -> 0 (and ST_NONFINITE); forces -> 0 after a fatal status."""
    for i in range(OUT_SIZE):
        if not math.isfinite(out[i]):
            out[i] = 0.0
            st |= ST_NONFINITE
    if st & _FATAL:
        for i in range(4):
            out[OUT_F + i] = 0.0
    return st


@kernel(inline="always")
def _advance_state(params, opts, cstate, inp, out, alpha, A, trk):
    """Carry this cycle's values into ``cstate`` (called only for a finite cycle)."""
    if opts[OPT_CONTROLLER] == CTRL_ASMC:
        _, rho, th = advance_integrals_t(
            gain_tuple(params, _GAIN), opts[OPT_ADAPT],
            (cstate[CS_RHO], cstate[CS_RHO + 1], cstate[CS_RHO + 2]),
            (cstate[CS_TAUHAT], cstate[CS_TAUHAT + 1], cstate[CS_TAUHAT + 2]), inp[IN_DT], A,
            (out[SIG_S], out[SIG_S + 1], out[SIG_S + 2]))
        for i in range(3):
            cstate[CS_RHO + i] = rho[i]
            cstate[CS_TAUHAT + i] = th[i]
    for i in range(3):
        cstate[CS_QPREV + i] = out[SIG_Q + i]
        cstate[CS_QDOT + i] = out[SIG_QDOT + i]
        cstate[CS_QFK + i] = out[SIG_Q + i]
        cstate[CS_QHAT + i] = trk[i]
        cstate[CS_AHAT + i] = trk[6 + i]
    cstate[CS_ALPHA] = alpha
    cstate[CS_INIT] = 1.0


# ----------------------------------------------------------------------------- the cycle
@kernel
def control_step(params, opts, cstate, inp, ws, out):
    """One control cycle: measured sliders -> slider forces and every telemetry signal.

    Parameters
    ----------
    params : (PARAM_SIZE,) float64, model | gains | limits | traj (``OFF_*`` of rtctl.model.layout).
    opts : (OPT_SIZE,) int64, option codes.
    cstate : (CS_SIZE,) float64, controller state, modified in place.
    inp : (IN_SIZE,) float64, ``[z1..z4 [m], t [s], dt [s]]``.
    ws : (>= CORE_WS_MIN,) float64 scratch (WS_SIZE is enough).
    out : (OUT_SIZE,) float64, modified in place: forces ``F1..F4`` [N] at ``OUT_F`` and the
        ``SIG_*`` signals.

    Returns
    -------
    int : OR of the ``ST_*`` bits met in the cycle (0 = ok). See the module docstring.
    """
    for i in range(OUT_SIZE):
        out[i] = 0.0
    st = _check_inputs(opts, cstate, inp)
    if st != ST_OK:
        return _sanitize(st, out)
    st_m, lt, trk = _measure(params, opts, cstate, inp, out)
    st |= st_m
    if st & (ST_NONFINITE | ST_SINGULAR | ST_BAD_INPUT):
        return _sanitize(st, out)   # forces stay zero: no usable pose
    st_r, alpha, M, C, G = _reference_and_model(params, opts, cstate, inp, out, lt)
    st_l, A, tau = _law(params, opts, cstate, out, alpha, M, C, G)
    st |= st_r | st_l | _allocate(params, opts, ws, out, lt, tau)
    for i in range(3):
        out[SIG_TAUHAT + i] = cstate[CS_TAUHAT + i]
        out[SIG_RHO + i] = cstate[CS_RHO + i]
    st |= _limit_checks(params, out)
    st = _sanitize(st, out)
    if not st & ST_NONFINITE:
        _advance_state(params, opts, cstate, inp, out, alpha, A, trk)
    return st


# ----------------------------------------------------------------------------- tracker wrappers
def _positive(name: str, value) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} = {value!r}: must be finite and > 0")
    return v


def tracker_gains_checked(bandwidth_hz: float, dt: float) -> tuple[float, float, float]:
    """``(alpha, beta, gamma)`` of :func:`tracker_gains` for ``bandwidth_hz`` [Hz], ``dt`` [s]."""
    g = np.zeros(3)
    tracker_gains(_positive("bandwidth_hz", bandwidth_hz), _positive("dt", dt), g)
    return float(g[0]), float(g[1]), float(g[2])


def track_checked(samples, dt: float, bandwidth_hz: float) -> np.ndarray:
    """Velocity estimates (n, m) of the tracker over ``samples`` (n, m) taken every ``dt`` [s].

    As in :func:`control_step`: the first sample starts the state (zero velocity and
    acceleration) and gets zero velocity.
    """
    y = np.array(samples, dtype=np.float64, order="C")
    if y.ndim != 2 or y.shape[0] < 1 or y.shape[1] < 1 or not np.all(np.isfinite(y)):
        raise ValueError(f"samples: shape {y.shape}: must be (n >= 1, m >= 1) finite values")
    dt, f = _positive("dt", dt), _positive("bandwidth_hz", bandwidth_hz)
    m = y.shape[1]
    state, ws, v = np.zeros(3 * m), np.zeros(3), np.zeros_like(y)
    state[0:m] = y[0]
    for k in range(1, y.shape[0]):
        tracker_step(f, dt, state[0:m], state[m:2 * m], state[2 * m:], y[k], ws, state)
        v[k] = state[m:2 * m]
    return v


# ----------------------------------------------------------------------------- Python holder
@dataclass(frozen=True)
class LeadIn:
    """Lead-in settings (``trajectory.lead_in``): enabled, slider limits [m/s, m/s^2], min [s]."""

    enabled: bool = True
    max_slider_speed: float = 0.2
    max_slider_accel: float = 100.0
    min_duration: float = 0.2

    @classmethod
    def from_config(cls, cfg) -> "LeadIn":
        """The ``trajectory.lead_in`` section of a loaded configuration."""
        li = cfg["trajectory"]["lead_in"]
        return cls(bool(li["enabled"]), float(li["max_slider_speed"]),
                   float(li["max_slider_accel"]), float(li["min_duration"]))

    @classmethod
    def from_arrays(cls, arrays) -> "LeadIn":
        """What ``CoreArrays`` tell: ``params[TRAJ_LEAD_T]`` is the minimum duration when the
        lead-in is enabled and 0 when it is not; the slider limits are the schema defaults."""
        lead = float(arrays.params[OFF_TRAJ + TRAJ_LEAD_T])
        return cls(enabled=lead > 0.0, min_duration=lead if lead > 0.0 else cls.min_duration)


def _pose3(name: str, value) -> np.ndarray:
    arr = np.ascontiguousarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} = {value!r}: must be 3 finite numbers [y m, z m, beta rad]")
    return arr


class Core:
    """The controller as the loop uses it: arrays built once, one compiled call per cycle.

    Parameters
    ----------
    arrays : rtctl.config.build.CoreArrays
        From ``build_core_arrays(cfg)``. ``params`` and ``opts`` are copied into writable
        arrays owned by this object (activation writes the lead-in slots into ``params``).
    lead_in : LeadIn, optional
        Lead-in settings; default :meth:`LeadIn.from_arrays` (enabled and minimum duration as
        built from the configuration, slider limits of the schema). :meth:`from_config` takes
        every lead-in key from the configuration.
    pose_guess : (3,) array_like
        FK warm start before the first cycle [m, m, rad].

    Attributes
    ----------
    params, opts, cstate, inp, ws, out : ndarray
        The very arrays passed to :func:`control_step` every cycle; ``out[OUT_F:OUT_F + 4]``
        holds the forces to write [N].
    trip_mask : int; rate_hz : float; dt : float [s]; lead_time : float [s] (after activate).

    Notes
    -----
    Call :meth:`warm_up` (compiles) and :meth:`activate` before the loop; nothing compiles
    afterwards because every later call uses the same arrays (same numba types).
    """

    def __init__(self, arrays, lead_in: LeadIn | None = None, pose_guess=(0.0, 0.0, 0.0)):
        self.params = np.array(arrays.params, dtype=np.float64, copy=True, order="C")
        self.opts = np.array(arrays.opts, dtype=np.int64, copy=True, order="C")
        if self.params.shape != (L.PARAM_SIZE,) or self.opts.shape != (L.OPT_SIZE,):
            raise ValueError(f"arrays: params {self.params.shape} / opts {self.opts.shape}, "
                             f"expected ({L.PARAM_SIZE},) / ({L.OPT_SIZE},)")
        self.trip_mask = int(arrays.trip_mask)
        self.rate_hz = float(arrays.rate_hz)
        self.dt = float(arrays.dt)
        self.lead_in = lead_in if lead_in is not None else LeadIn.from_arrays(arrays)
        self.cstate = np.zeros(L.CS_SIZE)
        self.inp = np.zeros(L.IN_SIZE)
        self.ws = np.zeros(WS_SIZE)
        self.out = np.zeros(OUT_SIZE)
        self.lead_time = 0.0
        self.warm_up_s = None
        self.reset(pose_guess)

    @classmethod
    def from_config(cls, cfg) -> "Core":
        """A Core for a loaded configuration (``build_core_arrays`` + ``trajectory.lead_in``)."""
        from rtctl.config.build import build_core_arrays
        return cls(build_core_arrays(cfg), LeadIn.from_config(cfg))

    @property
    def model(self) -> np.ndarray:
        """View (MODEL_SIZE,) of the controller's model in ``params``."""
        return self.params[OFF_MODEL:OFF_MODEL + MODEL_SIZE]

    @property
    def traj(self) -> np.ndarray:
        """View (TRAJ_SIZE,) of the trajectory parameters in ``params``."""
        return self.params[OFF_TRAJ:OFF_TRAJ + TRAJ_SIZE]

    @property
    def forces(self) -> np.ndarray:
        """View (4,) of the slider forces of the last cycle [N]."""
        return self.out[OUT_F:OUT_F + 4]

    def reset(self, pose_guess=(0.0, 0.0, 0.0)) -> None:
        """Zero the controller state; the next cycle starts the velocity estimate afresh."""
        guess = _pose3("pose_guess", pose_guess)
        self.cstate[:] = 0.0
        self.cstate[CS_QFK:CS_QFK + 3] = guess
        self.out[:] = 0.0

    def warm_up(self) -> float:
        """Compile :func:`control_step` for these arrays and run it once; returns seconds.

        The call uses the slider positions of the FK warm-start pose, then the state is reset.
        """
        guess = self.cstate[CS_QFK:CS_QFK + 3].copy()
        zs = np.zeros(4)
        inverse_kinematics(self.model, guess, zs)
        t0 = time.perf_counter()
        self.step(zs, 0.0, self.dt)
        self.warm_up_s = time.perf_counter() - t0
        self.reset(guess)
        return self.warm_up_s

    def step(self, zs, t: float, dt: float) -> int:
        """One cycle: ``zs`` (4,) slider readings [m] at controller time ``t`` [s], ``dt`` [s].

        Returns the kernel's status; forces and signals are in :attr:`out`.
        """
        inp = self.inp
        inp[0:4] = zs
        inp[IN_T] = t
        inp[IN_DT] = dt
        return control_step(self.params, self.opts, self.cstate, inp, self.ws, self.out)

    def activate(self, p0, t0: float = 0.0) -> float:
        """Start the trajectory at ``t0`` [s] from the measured pose ``p0`` (3,).

        Writes ``TRAJ_P0``, ``TRAJ_T0`` and the planned ``TRAJ_LEAD_T`` (0 when the lead-in
        is disabled: the paper's raw start) into :attr:`params`, resets the state with the FK
        warm start ``p0`` and returns the lead-in duration [s].

        Raises
        ------
        ValueError
            For a bad ``p0`` / ``t0``, or when the trajectory planner refuses the lead-in.
        """
        p0 = _pose3("p0", p0)
        if not math.isfinite(t0):
            raise ValueError(f"t0 = {t0!r}: must be a finite time [s]")
        traj = self.traj
        traj[TRAJ_P0:TRAJ_P0 + 3] = p0
        traj[TRAJ_T0] = t0
        traj[TRAJ_LEAD_T] = 0.0
        lead = 0.0
        if self.lead_in.enabled:
            li = self.lead_in
            lead = float(plan_lead_in(self.model, traj, int(self.opts[OPT_TRAJ]), p0, float(t0),
                                      li.max_slider_speed, li.max_slider_accel, li.min_duration))
        traj[TRAJ_LEAD_T] = lead
        self.lead_time = lead
        self.reset(p0)
        return lead
