"""The stages of the fused cycle :func:`rtctl.control.core.control_step` (its docstring gives
the order), each inlined into it (``kernel(inline="always")``).

The stages read and write the cycle's arrays at fixed slots and pass no array between them: the
physics comes from tuple helpers (the named tuples of :mod:`rtctl.model.legs`, the laws' and the
allocation's ``*_t``), which compile to straight-line code without reference counting.
``params[MODEL_*]`` is the model: OFF_MODEL is 0.
"""

from __future__ import annotations

import math

import numpy as np

from rtctl.control.allocation import allocate_bounded_t, finite_tuple, min_norm_t
from rtctl.control.allocation_box import residual_norm_rows_t
from rtctl.control.estimators import (
    backward_difference, dirty_derivative, lowpass_coefficient, tracker_axis, tracker_gains_t,
)
from rtctl.control.laws import advance_integrals_t, gains_of, options_valid
from rtctl.control.trajectory import reference_t, start_tuple, tangent_angle_t, traj_tuple
from rtctl.model._jit import kernel
from rtctl.model.drive_train import drive_command_t, slider_bounds_t
from rtctl.model.dynamics import (
    coriolis9, gravity_of_legs, inertia_of_legs, mass_matrix9, mass_params,
)
from rtctl.model.fk import fk_inputs_status, fk_solve
from rtctl.model.kinematics import margins_of_legs
from rtctl.model.layout import (
    ALLOC_BOUNDED, ALLOC_MIN_NORM, CS_AHAT, CS_ALPHA, CS_INIT, CS_QDOT, CS_QFK, CS_QHAT, CS_QPREV,
    CS_RHO, CS_START, CS_TAUHAT, CTRL_ASMC, GAIN_VEL_BANDWIDTH, GAIN_VEL_CUTOFF, IN_DT, IN_T,
    IN_ZS,
    LIM_COND_MAX, LIM_ENC_RES, LIM_FE_MAX, LIM_FK_ITER, LIM_FK_TOL, LIM_FMAX, LIM_FMIN, LIM_FTRIP,
    LIM_MARGIN_MIN, LIM_PRELOAD, LIM_QMAX, LIM_QMIN, LIM_VMAX, OFF_DRIVE, OFF_GAINS, OFF_LIMITS,
    OFF_MODEL, OFF_TRAJ, OPT_ADAPT, OPT_ALLOC, OPT_CONTROLLER, OPT_FK_EXCLUDE, OPT_TRAJ,
    OPT_VEL_EST, OUT_F, OUT_SIZE, SIG_ALLOC_ERR, SIG_ALPHA, SIG_COND, SIG_E, SIG_FK_ITER,
    SIG_FK_RES, SIG_MARGIN, SIG_Q, SIG_QD, SIG_QDOT, SIG_QD_DDOT, SIG_QD_DOT, SIG_S, ST_BAD_INPUT,
    ST_ENCODER_FAULT, ST_FOLLOWING_ERROR, ST_FORCE_LIMIT, ST_NONFINITE, ST_OK, ST_POSITION_LIMIT,
    ST_VELOCITY_LIMIT, TRAJ_KIND_CIRCLE, TRAJ_KIND_HOLD, TRAJ_KIND_POINTS, TRAJ_KIND_SINES,
    VEL_DIFF, VEL_DIRTY, VEL_TRACK,
)
from rtctl.model.legs import geometry, jacobian_t, legs

assert OFF_MODEL == 0
FATAL = ST_BAD_INPUT | ST_NONFINITE   # statuses after which no force is computed
_LIM = OFF_LIMITS
_GAIN = OFF_GAINS


@kernel(inline="always")
def check_inputs(opts, cstate, inp):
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
    for i in range(CS_START):            # the run's start is checked by the reference
        if not math.isfinite(cstate[i]):
            st |= ST_NONFINITE
    return st


@kernel(inline="always")
def pose_from_sliders(params, opts, cstate, inp):
    """FK of the cycle (stage 2): ``(status, pose, residual, iterations, legs at the pose)``."""
    excl = opts[OPT_FK_EXCLUDE]
    w = (0.0 if excl == 1 else 1.0, 0.0 if excl == 2 else 1.0, 0.0 if excl == 3 else 1.0,
         0.0 if excl == 4 else 1.0)
    zs = (inp[IN_ZS], inp[IN_ZS + 1], inp[IN_ZS + 2], inp[IN_ZS + 3])
    guess = (cstate[CS_QFK], cstate[CS_QFK + 1], cstate[CS_QFK + 2])
    max_iter = params[_LIM + LIM_FK_ITER]
    geo = geometry(params)
    st = fk_inputs_status(zs, w, guess, max_iter)
    if st == ST_OK:
        st, y, z, b, res, iters, lt = fk_solve(geo, zs, w, guess, max_iter,
                                               params[_LIM + LIM_FK_TOL])
    else:                                # the guess (finite: checked with the state), no fit
        y, z, b, res, iters = guess[0], guess[1], guess[2], np.inf, 0.0
        lt = legs(geo, y, b)
    return st, (y, z, b), res, iters, lt


@kernel(inline="always")
def measure(params, opts, cstate, inp, out):
    """FK, encoder residual and velocity estimate into ``out[SIG_Q]``, ``out[SIG_QDOT]``.

    Returns ``(status, legs at the pose, the tracker's new state (9-tuple))``.
    """
    st, pose, res, iters, lt = pose_from_sliders(params, opts, cstate, inp)
    out[SIG_FK_RES] = res
    out[SIG_FK_ITER] = iters
    if not res <= params[_LIM + LIM_ENC_RES]:
        st |= ST_ENCODER_FAULT
    dt = inp[IN_DT]
    a = lowpass_coefficient(params[_GAIN + GAIN_VEL_CUTOFF], dt)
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
            raw = backward_difference(pose[i], cstate[CS_QPREV + i], dt)
            if vel == VEL_DIRTY:
                out[SIG_QDOT + i] = dirty_derivative(a, cstate[CS_QDOT + i], raw)
            else:
                out[SIG_QDOT + i] = raw
    return st, lt, trk


@kernel(inline="always")
def reference_and_model(params, opts, cstate, inp, out, lt):
    """Margins, reference, tangent angle (stages 4, 5) into ``out``; the model at the pose
    (stage 6). Returns ``(status, alpha, M, C, G)`` (M, C row-major 9-tuples)."""
    geo = geometry(params)
    mass = mass_params(params)
    st, m1, m2, m3, cond = margins_of_legs(geo, lt, params[_LIM + LIM_MARGIN_MIN],
                                           params[_LIM + LIM_COND_MAX])
    out[SIG_MARGIN] = min(m1, m2, m3)
    out[SIG_COND] = cond
    zero = (0.0, 0.0, 0.0)
    st_r, qd, qd_dot, qd_ddot = reference_t(traj_tuple(params, OFF_TRAJ),
                                            start_tuple(cstate, CS_START), opts[OPT_TRAJ],
                                            inp[IN_T], (zero, zero, zero))
    for i in range(3):
        out[SIG_QD + i] = qd[i]
        out[SIG_QD_DOT + i] = qd_dot[i]
        out[SIG_QD_DDOT + i] = qd_ddot[i]
    alpha = tangent_angle_t(qd_dot[0], qd_dot[1], cstate[CS_ALPHA])
    out[SIG_ALPHA] = alpha
    mi = inertia_of_legs(geo, mass, lt)
    st_m = mi.status
    if not (math.isfinite(out[SIG_QDOT]) and math.isfinite(out[SIG_QDOT + 1])
            and math.isfinite(out[SIG_QDOT + 2]) and math.isfinite(out[SIG_Q + 1])):
        st_m |= ST_NONFINITE
    gr = gravity_of_legs(geo, mass, lt)
    return (st | st_r | st_m, alpha, mass_matrix9(mi.m11, mi.m12, mi.m22, mi.m23, mi.m33),
            coriolis9(mi.a, mi.b, mi.c, mi.d, out[SIG_QDOT], out[SIG_QDOT + 2]),
            (gr.g1, gr.g2, gr.g3))


@kernel
def min_norm_with_error(j, tau):
    """ALLOC_MIN_NORM: ``(status, F, ||J^T F - tau||)`` (F = 0 on a non-finite input)."""
    if not (finite_tuple(j) and finite_tuple(tau)):
        st, f = ST_NONFINITE, (0.0, 0.0, 0.0, 0.0)
    else:
        st, f = min_norm_t(j, tau)
    return st, f, residual_norm_rows_t(j, f, tau)


@kernel(inline="always")
def allocate(params, opts, ws, out, lt, tau):
    """Jacobian at the pose and slider forces for ``tau`` by ``opts[OPT_ALLOC]`` (stage 8),
    then the drive train's command for them (:func:`rtctl.model.drive_train.drive_command_t`)."""
    j = jacobian_t(lt)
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
        st, f, err = min_norm_with_error(j, tau)
    f = drive_command_t(params, OFF_DRIVE, j, qdr, f, lo, hi)
    for i in range(4):
        out[OUT_F + i] = f[i]
    out[SIG_ALLOC_ERR] = err
    return st | lt.status                # jacobian(): the legs' status


@kernel(inline="always")
def limit_checks(params, out):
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
def sanitize(st, out):
    """Non-finite signals -> 0 (and ST_NONFINITE); forces -> 0 after a fatal status."""
    for i in range(OUT_SIZE):
        if not math.isfinite(out[i]):
            out[i] = 0.0
            st |= ST_NONFINITE
    if st & FATAL:
        for i in range(4):
            out[OUT_F + i] = 0.0
    return st


@kernel(inline="always")
def advance_state(params, opts, cstate, inp, out, alpha, A, trk):
    """Carry this cycle's values into ``cstate`` (called only for a finite cycle)."""
    if opts[OPT_CONTROLLER] == CTRL_ASMC:
        _, rho, th = advance_integrals_t(
            gains_of(params, _GAIN), opts[OPT_ADAPT],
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
