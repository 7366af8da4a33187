"""Forward kinematics: the pose from the slider readings (kernels; wrappers in
:mod:`rtctl.model.kinematics`).

A weighted Gauss-Newton least-squares solve of ``IK(q) = zs`` (the IK and J of
:mod:`rtctl.model.legs`), with a halving line search that keeps every trial pose inside the
workspace. Its encoder-consistency residual ``||IK(q) - zs||`` (all four sliders) sees only the
part of a reading error along the left null space of J, ``n = [1, -1, 0, D2 - D1]``: an error
on slider 3 alone is absorbed into ``beta`` (invisible), and slider 3 cannot be excluded
(ST_SINGULAR). The tuple helpers (:func:`fk_inputs_status`, :func:`fk_solve`) serve the fused
cycle; :func:`forward_kinematics` is their array kernel.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from rtctl.model._jit import kernel
from rtctl.model.layout import ST_BAD_INPUT, ST_NONFINITE, ST_NOT_CONVERGED, ST_OK, ST_SINGULAR
from rtctl.model.legs import geometry, legs, normal_equations, slider_positions
from rtctl.model.linalg3 import solve_spd3

#: a pose evaluated by the solve: its :data:`rtctl.model.legs.Legs` and ``IK(q) - zs`` [m]
FkEval = namedtuple("FkEval", "lt r1 r2 r3 r4")

@kernel
def _fk_residuals(geo, zs, lt, y, z):
    """``IK([y, z, beta]) - zs`` (zs a 4-tuple) from the :data:`Legs` ``lt`` at ``(y, beta)``.

    Returns the :data:`FkEval`.
    """
    p = slider_positions(geo, lt, y, z)
    return FkEval(lt, p[0] - zs[0], p[1] - zs[1], p[2] - zs[2], p[3] - zs[3])


@kernel
def _fk_cost(w, ev):
    """``sum w_i r_i^2`` [m^2] of the :data:`FkEval` ``ev``."""
    return (w[0] * ev.r1 * ev.r1 + w[1] * ev.r2 * ev.r2 + w[2] * ev.r3 * ev.r3
            + w[3] * ev.r4 * ev.r4)


@kernel
def _fk_gauss_newton_step(w, ev):
    """Gauss-Newton step ``(J^T W J) dq = -J^T W r`` (:func:`rtctl.model.legs.normal_equations`)
    from the residuals ``ev`` of a pose inside the workspace (:func:`_fk_residuals`).
    Returns ``(ok, cost, dy, dz, dbeta)``, ``cost = sum w_i r_i^2`` [m^2]."""
    cost = _fk_cost(w, ev)
    ne = normal_equations(ev.lt, w, ev.r1, ev.r2, ev.r3, ev.r4)
    ok, dy, dz, db = solve_spd3(ne.h11, ne.h12, 0.0, ne.h22, ne.h23, ne.h33, -ne.g1, -ne.g2,
                                -ne.g3)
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
        if lt.status == ST_OK:
            trial = _fk_residuals(geo, zs, lt, yt, z + t * dz)
            if _fk_cost(w, trial) <= cost or t * math.sqrt(dy * dy + dz * dz + db * db) < tol:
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
    if lt.status != ST_OK:
        y, beta = 0.0, 0.0
        lt = legs(geo, y, beta)
        if lt.status != ST_OK:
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
    r1, r2, r3, r4 = ev.r1, ev.r2, ev.r3, ev.r4
    return st, y, z, beta, math.sqrt(r1 * r1 + r2 * r2 + r3 * r3 + r4 * r4), float(k), ev.lt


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
        geometry(model), z4, w4, guess, max_iter, tol)
    return st
