"""Kinematics of the 3-DOF redundantly actuated parallel manipulator (derivation: docs/model.md).

Pose ``q = [y, z, beta]`` [m, m, rad] in the base frame (O at the midpoint of B1B2, Y along
B1 -> B2, +Z up); sliders ``zs = [z1, z2, z3, z4]`` [m]. Inverse kinematics, '+' branch::

    z1 = z + sqrt(S1),  S1 = L1^2 - (y - r1 + R1)^2
    z2 = z + sqrt(S2),  S2 = L2^2 - (y + r2 - R2)^2
    z3 = z + r3 sin(beta) + sqrt(S3),  S3 = L3^2 - A^2,  A = R3 - r3 cos(beta);   z4 = -y

    zs_dot = J qd,  J = [[-D1, 1, 0], [-D2, 1, 0], [0, 1, K3], [-1, 0, 0]]
    D1 = (y - r1 + R1)/sqrt(S1), D2 = (y + r2 - R2)/sqrt(S2), D3 = A r3 sin(beta)/sqrt(S3),
    K3 = r3 cos(beta) - D3

Forward kinematics is a weighted Gauss-Newton least-squares solve of ``IK(q) = zs``. Its
encoder-consistency residual ``||IK(q) - zs||`` (all four sliders) sees only the part of a
reading error along the left null space of J, ``n = [1, -1, 0, D2 - D1]``: an error on slider 3
alone is absorbed into ``beta`` (invisible), and slider 3 cannot be excluded (ST_SINGULAR).
Every kernel returns a status built from the ``ST_*`` bits of :mod:`rtctl.model.layout`.
"""

from __future__ import annotations

import math

import numpy as np

from rtctl.model._jit import kernel
from rtctl.model.layout import (
    MODEL_L1, MODEL_L2, MODEL_L3, MODEL_RB1, MODEL_RB2, MODEL_RB3, MODEL_RP1, MODEL_RP2,
    MODEL_RP3, MODEL_SIZE, ST_BAD_INPUT, ST_NEAR_SINGULAR, ST_NONFINITE, ST_NOT_CONVERGED, ST_OK,
    ST_SINGULAR, WS_SIZE,
)

#: minimum scratch length [float64] for :func:`forward_kinematics` and :func:`workspace_margins`
FK_WS_MIN = 64


# ----------------------------------------------------------------------------- shared helpers
# The per-cycle code passes the geometry as a tuple of floats (no array crosses a call, so the
# compiled helpers inline without reference counting) and reuses one evaluation of the legs
# per pose; the array kernels below are thin adapters over the same scalar code.
@kernel(inline="always")
def leg_geometry(model):
    """``(r1, R1, L1, r2, R2, L2, r3, R3, L3)`` [m] of a MODEL_* vector (for :func:`legs`)."""
    return (model[MODEL_RP1], model[MODEL_RB1], model[MODEL_L1], model[MODEL_RP2],
            model[MODEL_RB2], model[MODEL_L2], model[MODEL_RP3], model[MODEL_RB3],
            model[MODEL_L3])


@kernel
def legs(geo, y, beta):
    """:func:`leg_terms` on the geometry tuple of :func:`leg_geometry`, with ``sin, cos(beta)``.

    Returns ``(status, S1, S2, S3, s1, s2, s3, D1, D2, D3, A, sin(beta), cos(beta))`` (a
    non-finite ``(y, beta)``: ST_NONFINITE, zeros, then the sine and cosine of ``beta``).
    """
    rp1, rb1, l1, rp2, rb2, l2, r3, rb3, l3 = geo
    sb = math.sin(beta)
    cb = math.cos(beta)
    if not (math.isfinite(y) and math.isfinite(beta)):
        return ST_NONFINITE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, sb, cb
    st = ST_OK
    e1 = y - rp1 + rb1
    e2 = y + rp2 - rb2
    a = rb3 - r3 * cb
    big_s1 = l1 ** 2 - e1 * e1
    big_s2 = l2 ** 2 - e2 * e2
    big_s3 = l3 ** 2 - a * a
    if not (big_s1 > 0.0 and big_s2 > 0.0 and big_s3 > 0.0):
        st = ST_SINGULAR
    s1 = math.sqrt(max(big_s1, 0.0))
    s2 = math.sqrt(max(big_s2, 0.0))
    s3 = math.sqrt(max(big_s3, 0.0))
    d1 = e1 / s1 if big_s1 > 0.0 else 0.0
    d2 = e2 / s2 if big_s2 > 0.0 else 0.0
    d3 = a * r3 * sb / s3 if big_s3 > 0.0 else 0.0
    return st, big_s1, big_s2, big_s3, s1, s2, s3, d1, d2, d3, a, sb, cb


@kernel
def leg_terms(model, y, beta):
    """Square-root arguments and Jacobian entries of the three legs at ``(y, beta)``.

    Returns ``(status, S1, S2, S3, s1, s2, s3, D1, D2, D3, A)``: ``S_i`` [m^2] the square-root
    arguments, ``s_i = sqrt(S_i)`` [m], ``D1, D2`` [-], ``D3`` [m], ``A = R3 - r3 cos(beta)`` [m].
    A leg with ``S_i <= 0`` gives ``s_i = 0, D_i = 0`` and ``ST_SINGULAR``; a non-finite
    ``(y, beta)`` gives ``ST_NONFINITE``.
    """
    return legs(leg_geometry(model), y, beta)[:11]


@kernel
def leg_derivatives(geo, lt):
    """``(dD1/dy, dD2/dy, dD3/dbeta)`` from the tuple ``lt`` of :func:`legs` (see below)."""
    _, big_s1, big_s2, big_s3, s1, s2, s3, _, _, _, a, sb, cb = lt
    l1, l2, r3, l3 = geo[2], geo[5], geo[6], geo[8]
    dd1 = l1 ** 2 / (big_s1 * s1) if big_s1 > 0.0 else 0.0
    dd2 = l2 ** 2 / (big_s2 * s2) if big_s2 > 0.0 else 0.0
    dd3 = 0.0
    if big_s3 > 0.0:
        dd3 = l3 ** 2 * r3 * r3 * sb * sb / (big_s3 * s3) + r3 * a * cb / s3
    return dd1, dd2, dd3


@kernel
def leg_term_derivatives(model, beta, big_s1, big_s2, big_s3, s3, a):
    """Derivatives ``(dD1/dy, dD2/dy, dD3/dbeta)`` from the values of :func:`leg_terms`.

    ``dD_i/dy = L_i^2 / S_i^(3/2)`` (i = 1, 2) and
    ``dD3/dbeta = L3^2 r3^2 sin^2(beta) / S3^(3/2) + r3 A cos(beta) / S3^(1/2)``
    (the corrected Delta_5 and Delta_6 of the paper). A singular leg gives 0.
    """
    lt = (ST_OK, big_s1, big_s2, big_s3, math.sqrt(max(big_s1, 0.0)),
          math.sqrt(max(big_s2, 0.0)), s3, 0.0, 0.0, 0.0, a, math.sin(beta), math.cos(beta))
    return leg_derivatives(leg_geometry(model), lt)

@kernel
def solve_spd3(h11, h12, h13, h22, h23, h33, g1, g2, g3):
    """Solve the symmetric positive definite 3x3 system ``H x = g`` by Cholesky.

    Returns ``(ok, x1, x2, x3)``; ``ok`` is False (and x = 0) when a pivot is not positive,
    i.e. H is not positive definite to working precision relative to its diagonal.
    """
    tiny = 1e-14 * (abs(h11) + abs(h22) + abs(h33))
    if not (h11 > tiny):
        return False, 0.0, 0.0, 0.0
    l11 = math.sqrt(h11)
    l21 = h12 / l11
    l31 = h13 / l11
    p2 = h22 - l21 * l21
    if not (p2 > tiny):
        return False, 0.0, 0.0, 0.0
    l22 = math.sqrt(p2)
    l32 = (h23 - l31 * l21) / l22
    p3 = h33 - l31 * l31 - l32 * l32
    if not (p3 > tiny):
        return False, 0.0, 0.0, 0.0
    l33 = math.sqrt(p3)
    w1 = g1 / l11
    w2 = (g2 - l21 * w1) / l22
    w3 = (g3 - l31 * w1 - l32 * w2) / l33
    x3 = w3 / l33
    x2 = (w2 - l32 * x3) / l22
    x1 = (w1 - l21 * x2 - l31 * x3) / l11
    return True, x1, x2, x3


# ----------------------------------------------------------------------------- IK, J, Jdot
@kernel
def inverse_kinematics(model, pose, out_zs):
    """Slider positions of a pose ('+' branch).

    Parameters
    ----------
    model : (MODEL_SIZE,) float64, the MODEL_* vector.
    pose : (3,) float64, ``[y, z, beta]`` [m, m, rad].
    out_zs : (4,) float64, modified in place: ``[z1, z2, z3, z4]`` [m].

    Returns
    -------
    int : ST_OK; ST_SINGULAR if some ``S_i <= 0`` (that root is taken as 0, out_zs stays
    finite); ST_NONFINITE for a non-finite pose (out_zs untouched).
    """
    st, _, _, _, s1, s2, s3, _, _, _, _ = leg_terms(model, pose[0], pose[2])
    if st & ST_NONFINITE or not math.isfinite(pose[1]):
        return ST_NONFINITE
    z = pose[1]
    out_zs[0] = z + s1
    out_zs[1] = z + s2
    out_zs[2] = z + model[MODEL_RP3] * math.sin(pose[2]) + s3
    out_zs[3] = -pose[0]
    return st


@kernel
def jacobian(model, pose, out_J):
    """Velocity Jacobian ``zs_dot = J qd``.

    Parameters
    ----------
    model : (MODEL_SIZE,) float64.
    pose : (3,) float64 [m, m, rad].
    out_J : (4, 3) float64, modified in place; columns [y, z, beta], units [-, -, m/rad].

    Returns
    -------
    int : ST_OK, ST_SINGULAR (singular legs' entries set to 0) or ST_NONFINITE (untouched).
    """
    st, _, _, _, _, _, _, d1, d2, d3, _ = leg_terms(model, pose[0], pose[2])
    if st & ST_NONFINITE:
        return st
    for i in range(4):
        for j in range(3):
            out_J[i, j] = 0.0
    out_J[0, 0] = -d1
    out_J[0, 1] = 1.0
    out_J[1, 0] = -d2
    out_J[1, 1] = 1.0
    out_J[2, 1] = 1.0
    out_J[2, 2] = model[MODEL_RP3] * math.cos(pose[2]) - d3
    out_J[3, 0] = -1.0
    return st


@kernel
def jacobian_dot(model, pose, qd, out_Jd):
    """Time derivative of the Jacobian along the velocity ``qd``.

    Parameters
    ----------
    model : (MODEL_SIZE,) float64.
    pose : (3,) float64 [m, m, rad].
    qd : (3,) float64, ``[ydot, zdot, betadot]`` [m/s, m/s, rad/s].
    out_Jd : (4, 3) float64, modified in place: ``dJ/dt`` [1/s, 1/s, m/(rad s)].

    Returns
    -------
    int : ST_OK, ST_SINGULAR or ST_NONFINITE (also for a non-finite ``qd``; out_Jd untouched).
    """
    st, b1, b2, b3, _, _, s3, _, _, _, a = leg_terms(model, pose[0], pose[2])
    if st & ST_NONFINITE or not (math.isfinite(qd[0]) and math.isfinite(qd[2])):
        return st | ST_NONFINITE
    dd1, dd2, dd3 = leg_term_derivatives(model, pose[2], b1, b2, b3, s3, a)
    for i in range(4):
        for j in range(3):
            out_Jd[i, j] = 0.0
    out_Jd[0, 0] = -dd1 * qd[0]
    out_Jd[1, 0] = -dd2 * qd[0]
    out_Jd[2, 2] = (-model[MODEL_RP3] * math.sin(pose[2]) - dd3) * qd[2]
    return st


# ----------------------------------------------------------------------------- margins
@kernel
def _sym3_extreme_eigs(a11, a12, a13, a22, a23, a33, det):
    """Largest and smallest eigenvalue of a symmetric PSD 3x3 matrix (closed form).

    The largest comes from the trigonometric solution of the characteristic cubic; the two
    others from the quadratic left by the trace and the determinant, so the smallest is
    computed as a quotient (accurate when the determinant is, e.g. by Cauchy-Binet).
    """
    q = (a11 + a22 + a33) / 3.0
    p1 = a12 * a12 + a13 * a13 + a23 * a23
    p2 = (a11 - q) ** 2 + (a22 - q) ** 2 + (a33 - q) ** 2 + 2.0 * p1
    lmax = q
    if p2 > 0.0:
        p = math.sqrt(p2 / 6.0)
        b11 = (a11 - q) / p
        b22 = (a22 - q) / p
        b33 = (a33 - q) / p
        b12 = a12 / p
        b13 = a13 / p
        b23 = a23 / p
        r = 0.5 * (b11 * (b22 * b33 - b23 * b23) - b12 * (b12 * b33 - b23 * b13)
                   + b13 * (b12 * b23 - b22 * b13))
        r = min(1.0, max(-1.0, r))
        lmax = q + 2.0 * p * math.cos(math.acos(r) / 3.0)
    if not (lmax > 0.0):
        return 0.0, 0.0
    ssum = 3.0 * q - lmax
    prod = det / lmax
    disc = max(0.25 * ssum * ssum - prod, 0.0)
    lmid = 0.5 * ssum + math.sqrt(disc)
    lmin = prod / lmid if lmid > 0.0 else 0.0
    return lmax, lmin


@kernel
def margins_of_legs(geo, lt, margin_min, cond_max):
    """:func:`workspace_margins` from the tuple ``lt`` of :func:`legs` at a finite pose.

    Returns ``(status, S1/L1^2, S2/L2^2, S3/L3^2, cond(J))``.
    """
    st, b1, b2, b3, _, _, _, d1, d2, d3, _, _, cb = lt
    m1 = b1 / geo[2] ** 2
    m2 = b2 / geo[5] ** 2
    m3 = b3 / geo[8] ** 2
    k3 = geo[6] * cb - d3
    cond = np.inf
    if st == ST_OK:
        # J^T J and, by Cauchy-Binet, det(J^T J) = sum of the squared 3x3 minors of J
        det = k3 * k3 * ((d2 - d1) ** 2 + 2.0)
        lmax, lmin = _sym3_extreme_eigs(1.0 + d1 * d1 + d2 * d2, -(d1 + d2), 0.0, 3.0, k3,
                                        k3 * k3, det)
        if lmin > 0.0:
            cond = math.sqrt(lmax / lmin)
        else:
            st |= ST_SINGULAR
    mmin = min(m1, min(m2, m3))
    if st & ST_SINGULAR or mmin < margin_min or cond > cond_max:
        st |= ST_NEAR_SINGULAR
    return st, m1, m2, m3, cond


@kernel
def workspace_margins(model, pose, margin_min, cond_max, ws, out_m):
    """Distance to the workspace boundary and conditioning of J.

    Parameters
    ----------
    model : (MODEL_SIZE,) float64.
    pose : (3,) float64 [m, m, rad].
    margin_min : float, minimum allowed ``S_i / L_i^2`` [-].
    cond_max : float, maximum allowed condition number of J [-].
    ws : (>= 64,) float64 scratch (unused at present, kept for the contract).
    out_m : (4,) float64, modified in place: ``[S1/L1^2, S2/L2^2, S3/L3^2, cond(J)]``;
        ``cond(J) = sigma_max / sigma_min`` from the eigenvalues of ``J^T J`` (inf when J is
        rank deficient or a leg is singular).

    Returns
    -------
    int : ST_NEAR_SINGULAR if ``min(S_i/L_i^2) < margin_min`` or ``cond > cond_max``;
    ST_SINGULAR (with ST_NEAR_SINGULAR) if some ``S_i <= 0`` or J loses rank; ST_NONFINITE.
    """
    geo = leg_geometry(model)
    lt = legs(geo, pose[0], pose[2])
    if lt[0] & ST_NONFINITE:
        return lt[0]
    st, out_m[0], out_m[1], out_m[2], out_m[3] = margins_of_legs(geo, lt, margin_min, cond_max)
    return st


# ----------------------------------------------------------------------------- forward kinematics
@kernel
def _fk_residuals(geo, zs, lt, y, z):
    """``IK([y, z, beta]) - zs`` (zs a 4-tuple) from the legs ``lt`` at ``(y, beta)``.

    Returns ``(lt, r1, r2, r3, r4, D1, D2, K3)`` (residuals in m).
    """
    r3p = geo[6]
    res1 = z + lt[4] - zs[0]
    res2 = z + lt[5] - zs[1]
    res3 = z + r3p * lt[11] + lt[6] - zs[2]
    res4 = -y - zs[3]
    return lt, res1, res2, res3, res4, lt[7], lt[8], r3p * lt[12] - lt[9]


@kernel
def _fk_gauss_newton_step(w, ev):
    """Gauss-Newton step ``(J^T W J) dq = -J^T W r`` from the residuals ``ev`` of a pose inside
    the workspace (:func:`_fk_residuals`). Returns ``(ok, cost, dy, dz, dbeta)``, ``cost =
    sum w_i r_i^2`` [m^2]."""
    _, r1, r2, r3, r4, d1, d2, k3 = ev
    w1, w2, w3, w4 = w
    cost = w1 * r1 * r1 + w2 * r2 * r2 + w3 * r3 * r3 + w4 * r4 * r4
    # rows of J: [-d1, 1, 0], [-d2, 1, 0], [0, 1, k3], [-1, 0, 0]
    h11 = w1 * d1 * d1 + w2 * d2 * d2 + w4
    h12 = -(w1 * d1 + w2 * d2)
    h22 = w1 + w2 + w3
    h23 = w3 * k3
    h33 = w3 * k3 * k3
    g1 = -(w1 * d1 * r1 + w2 * d2 * r2 + w4 * r4)
    g2 = w1 * r1 + w2 * r2 + w3 * r3
    g3 = w3 * k3 * r3
    ok, dy, dz, db = solve_spd3(h11, h12, 0.0, h22, h23, h33, -g1, -g2, -g3)
    return ok, cost, dy, dz, db


@kernel
def _fk_line_search(geo, zs, w, y, z, beta, cost, dy, dz, db, tol, ev):
    """Largest step ``t in {1, 1/2, ...}`` that stays in the workspace and does not raise the cost.

    Returns ``(ok, t, residuals at the new pose)`` (``ev``, those of the current pose, when
    no step is found); a step shorter than ``tol`` is accepted as it is.
    """
    t = 1.0
    for _ in range(30):
        yt = y + t * dy
        bt = beta + t * db
        lt = legs(geo, yt, bt)
        if lt[0] == ST_OK:
            trial = _fk_residuals(geo, zs, lt, yt, z + t * dz)
            _, r1, r2, r3, r4, _, _, _ = trial
            c = w[0] * r1 * r1 + w[1] * r2 * r2 + w[2] * r3 * r3 + w[3] * r4 * r4
            if c <= cost or t * math.sqrt(dy * dy + dz * dz + db * db) < tol:
                return True, t, trial
        t *= 0.5
    return False, 0.0, ev


@kernel
def fk_inputs_status(zs, w, guess, max_iter):
    """ST_NONFINITE / ST_BAD_INPUT (a negative weight or ``max_iter < 1``); tuples in."""
    for i in range(4):
        if not (math.isfinite(zs[i]) and math.isfinite(w[i])):
            return ST_NONFINITE
        if w[i] < 0.0:
            return ST_BAD_INPUT
    for i in range(3):
        if not math.isfinite(guess[i]):
            return ST_NONFINITE
    if not (max_iter >= 1):
        return ST_BAD_INPUT
    return ST_OK


@kernel
def fk_solve(geo, zs, w, guess, max_iter, tol):
    """The solve of :func:`forward_kinematics` on tuples, for inputs that passed
    :func:`fk_inputs_status`: ``zs``, ``w`` 4-tuples, ``guess`` a 3-tuple.

    Returns ``(status, y, z, beta, residual, iterations, lt)`` with ``lt`` the :func:`legs` of
    the pose found (each pose is evaluated once: the line search's accepted point is the next
    step's start). When no start pose is inside the workspace: ST_SINGULAR, the guess, inf, 0.
    """
    y, z, beta = guess
    lt = legs(geo, y, beta)
    if lt[0] != ST_OK:
        y, beta = 0.0, 0.0
        lt = legs(geo, y, beta)
        if lt[0] != ST_OK:
            return ST_SINGULAR, guess[0], guess[1], guess[2], np.inf, 0.0, lt
    ev = _fk_residuals(geo, zs, lt, y, z)
    st = ST_NOT_CONVERGED
    n_iter = int(max_iter)
    k = 0
    while k < n_iter:
        k += 1
        ok, cost, dy, dz, db = _fk_gauss_newton_step(w, ev)
        if not ok:
            st = ST_SINGULAR
            break
        ok, t, ev_new = _fk_line_search(geo, zs, w, y, z, beta, cost, dy, dz, db, tol, ev)
        if not ok:
            break
        y += t * dy
        z += t * dz
        beta += t * db
        ev = ev_new
        if math.sqrt(dy * dy + dz * dz + db * db) < tol:
            st = ST_OK
            break
    lt, r1, r2, r3, r4, _, _, _ = ev
    return st, y, z, beta, math.sqrt(r1 * r1 + r2 * r2 + r3 * r3 + r4 * r4), float(k), lt


@kernel
def forward_kinematics(model, zs, weights, pose_guess, max_iter, tol, ws, out_pose, out_info):
    """Pose from the slider readings by weighted Gauss-Newton least squares on ``IK(q) - zs``.

    Parameters
    ----------
    model : (MODEL_SIZE,) float64.
    zs : (4,) float64, measured slider positions [m].
    weights : (4,) float64 >= 0; all ones: four-slider least squares; one zero: exact solve
        from the other three (slider 3 cannot be dropped: beta is then unobservable).
    pose_guess : (3,) float64, warm start [m, m, rad]; a guess outside the workspace is
        replaced by ``[0, z_guess, 0]``.
    max_iter : int or float >= 1, iteration cap.
    tol : float, convergence threshold on the Gauss-Newton step norm ``||dq||_2``.
    ws : (>= 64,) float64 scratch (unused at present, kept for the contract).
    out_pose : (3,) float64, modified in place: the pose [m, m, rad].
    out_info : (2,) float64, modified in place: ``[residual, iterations]``, residual =
        ``||IK(out_pose) - zs||_2`` over all four sliders [m] (inf on failure).

    Returns
    -------
    int : ST_OK; ST_NOT_CONVERGED when the cap is hit (or no descent step is found) before
    ``||dq|| < tol``; ST_SINGULAR if ``J^T W J`` is not positive definite or no start pose is
    inside the workspace; ST_NONFINITE / ST_BAD_INPUT for bad inputs. On an early failure
    out_pose is the guess (when finite).
    """
    z4 = (zs[0], zs[1], zs[2], zs[3])
    w4 = (weights[0], weights[1], weights[2], weights[3])
    guess = (pose_guess[0], pose_guess[1], pose_guess[2])
    st = fk_inputs_status(z4, w4, guess, max_iter)
    out_info[0] = np.inf
    out_info[1] = 0.0
    if math.isfinite(guess[0]) and math.isfinite(guess[1]) and math.isfinite(guess[2]):
        out_pose[0], out_pose[1], out_pose[2] = guess
    if st != ST_OK:
        return st
    st, out_pose[0], out_pose[1], out_pose[2], out_info[0], out_info[1], _ = fk_solve(
        leg_geometry(model), z4, w4, guess, max_iter, tol)
    return st


# ----------------------------------------------------------------------------- Python wrappers
def check_model(model) -> np.ndarray:
    """Validate a MODEL_* vector and return it as a C-contiguous float64 array.

    Raises
    ------
    ValueError
        naming the slot when the shape is not ``(MODEL_SIZE,)``, a value is not finite, a mass,
        inertia, radius or gravity is negative, a leg length is not positive, or LEG_ROT is not
        0 or 1.
    """
    from rtctl.model import layout as lay

    arr = np.ascontiguousarray(model, dtype=np.float64)
    if arr.shape != (MODEL_SIZE,):
        raise ValueError(f"model: shape {arr.shape}, expected ({MODEL_SIZE},)")
    names = {v: k for k, v in vars(lay).items() if k.startswith("MODEL_") and k != "MODEL_SIZE"}
    for i, x in enumerate(arr):
        name = names.get(i, str(i))
        if not np.isfinite(x):
            raise ValueError(f"model[{name}] = {float(x)!r}: must be finite")
        if i in (MODEL_L1, MODEL_L2, MODEL_L3):
            if x <= 0.0:
                raise ValueError(f"model[{name}] = {float(x)!r}: leg length must be > 0 m")
        elif i == lay.MODEL_LEG_ROT:
            if x not in (0.0, 1.0):
                raise ValueError(f"model[{name}] = {float(x)!r}: allowed values are 0.0 and 1.0")
        elif x < 0.0:
            raise ValueError(f"model[{name}] = {float(x)!r}: must be >= 0")
    return arr


def workspace_y_range(model) -> tuple[float, float]:
    """Open interval of ``y`` [m] where legs 1 and 2 are real (S1 > 0 and S2 > 0)."""
    m = np.asarray(model, dtype=np.float64)
    lo1, hi1 = m[MODEL_RP1] - m[MODEL_RB1] - m[MODEL_L1], m[MODEL_RP1] - m[MODEL_RB1] + m[MODEL_L1]
    lo2, hi2 = m[MODEL_RB2] - m[MODEL_RP2] - m[MODEL_L2], m[MODEL_RB2] - m[MODEL_RP2] + m[MODEL_L2]
    return float(max(lo1, lo2)), float(min(hi1, hi2))


def _vec(name: str, value, n: int) -> np.ndarray:
    arr = np.ascontiguousarray(value, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"{name}: shape {arr.shape}, expected ({n},)")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} = {arr.tolist()}: every element must be finite")
    return arr


def check_pose(model, pose, name: str = "pose") -> np.ndarray:
    """Validate a pose ``[y, z, beta]`` and that it lies strictly inside the workspace.

    Raises
    ------
    ValueError
        when the shape is not (3,), a value is not finite, ``y`` is outside
        :func:`workspace_y_range` or ``|R3 - r3 cos(beta)| >= L3``.
    """
    m = check_model(model)
    q = _vec(name, pose, 3)
    lo, hi = workspace_y_range(m)
    if not lo < q[0] < hi:
        raise ValueError(f"{name}[0] (y) = {float(q[0])!r} m: allowed range "
                         f"({lo:.6g}, {hi:.6g}) m")
    a = m[MODEL_RB3] - m[MODEL_RP3] * np.cos(q[2])
    if not abs(a) < m[MODEL_L3]:
        c_lo = (m[MODEL_RB3] - m[MODEL_L3]) / m[MODEL_RP3]
        c_hi = (m[MODEL_RB3] + m[MODEL_L3]) / m[MODEL_RP3]
        raise ValueError(f"{name}[2] (beta) = {float(q[2])!r} rad: leg 3 needs cos(beta) in "
                         f"({c_lo:.6g}, {c_hi:.6g})")
    return q


def fk_weights(exclude: int = 0) -> np.ndarray:
    """FK weights: all ones for ``exclude = 0``, else slider ``exclude`` (1..4) weighted 0."""
    if exclude not in (0, 1, 2, 3, 4):
        raise ValueError(f"exclude = {exclude!r}: allowed 0 (none) or 1..4")
    w = np.ones(4)
    if exclude:
        w[exclude - 1] = 0.0
    return w


def inverse_kinematics_checked(model, pose) -> np.ndarray:
    """Slider positions ``zs`` (4,) [m] of ``pose`` (3,); ValueError outside the workspace."""
    m = check_model(model)
    q = check_pose(m, pose)
    out = np.empty(4)
    inverse_kinematics(m, q, out)
    return out


def jacobian_checked(model, pose) -> np.ndarray:
    """Jacobian J (4, 3) at ``pose``; raises ValueError outside the workspace."""
    m = check_model(model)
    q = check_pose(m, pose)
    out = np.empty((4, 3))
    jacobian(m, q, out)
    return out


def jacobian_dot_checked(model, pose, qd) -> np.ndarray:
    """dJ/dt (4, 3) at ``pose`` along ``qd`` (3,); raises ValueError outside the workspace."""
    m = check_model(model)
    q = check_pose(m, pose)
    v = _vec("qd", qd, 3)
    out = np.empty((4, 3))
    jacobian_dot(m, q, v, out)
    return out


def workspace_margins_checked(model, pose, margin_min: float = 0.0,
                              cond_max: float = np.inf) -> tuple[np.ndarray, int]:
    """``([S1/L1^2, S2/L2^2, S3/L3^2, cond(J)], status)``; poses outside the workspace allowed."""
    m = check_model(model)
    q = _vec("pose", pose, 3)
    out = np.empty(4)
    st = workspace_margins(m, q, float(margin_min), float(cond_max), np.zeros(FK_WS_MIN), out)
    return out, int(st)


def forward_kinematics_checked(model, zs, weights=None, pose_guess=None, max_iter: int = 20,
                               tol: float = 1e-12) -> tuple[np.ndarray, float, int]:
    """Pose (3,) from slider positions ``zs`` (4,): ``(pose, residual [m], iterations)``.

    ``weights`` defaults to all ones (see :func:`fk_weights`), ``pose_guess`` to the home pose.

    Raises
    ------
    ValueError
        on bad inputs, or when the solve is singular or does not converge within ``max_iter``.
    """
    m = check_model(model)
    z = _vec("zs", zs, 4)
    w = fk_weights(0) if weights is None else _vec("weights", weights, 4)
    if np.any(w < 0.0):
        raise ValueError(f"weights = {w.tolist()}: every weight must be >= 0")
    g = np.zeros(3) if pose_guess is None else _vec("pose_guess", pose_guess, 3)
    if int(max_iter) < 1:
        raise ValueError(f"max_iter = {max_iter!r}: allowed range >= 1")
    if not tol > 0.0:
        raise ValueError(f"tol = {tol!r}: allowed range > 0")
    pose, info = np.empty(3), np.empty(2)
    st = forward_kinematics(m, z, w, g, float(max_iter), float(tol), np.zeros(WS_SIZE), pose, info)
    if st & ST_SINGULAR:
        raise ValueError(f"zs = {z.tolist()} with weights {w.tolist()}: singular "
                         "(no pose in the workspace, or the kept sliders do not fix the pose)")
    if st:
        raise ValueError(f"zs = {z.tolist()}: FK did not converge in {max_iter} iterations "
                         f"(status {st})")
    return pose, float(info[0]), int(info[1])
