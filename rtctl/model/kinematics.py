"""Kinematics of the 3-DOF redundantly actuated parallel manipulator (derivation: docs/model.md).

Pose ``q = [y, z, beta]`` [m, m, rad] in the base frame (O at the midpoint of B1B2, Y along
B1 -> B2, +Z up); sliders ``zs = [z1, z2, z3, z4]`` [m]. Inverse kinematics, '+' branch::

    z1 = z + sqrt(S1),  S1 = L1^2 - (y - r1 + R1)^2
    z2 = z + sqrt(S2),  S2 = L2^2 - (y + r2 - R2)^2
    z3 = z + r3 sin(beta) + sqrt(S3),  S3 = L3^2 - A^2,  A = R3 - r3 cos(beta);   z4 = -y

    zs_dot = J qd,  J = [[-D1, 1, 0], [-D2, 1, 0], [0, 1, K3], [-1, 0, 0]]
    D1 = (y - r1 + R1)/sqrt(S1), D2 = (y + r2 - R2)/sqrt(S2), D3 = A r3 sin(beta)/sqrt(S3),
    K3 = r3 cos(beta) - D3

The leg terms, K3, J and the IK are computed once, in :mod:`rtctl.model.legs`; the kernels here
are their array adapters. Forward kinematics (a weighted Gauss-Newton least-squares solve of
``IK(q) = zs``) is :mod:`rtctl.model.fk`; its validating wrapper is here. Every kernel returns a
status built from the ``ST_*`` bits of :mod:`rtctl.model.layout`.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from rtctl.model._jit import kernel
from rtctl.model.fk import forward_kinematics
from rtctl.model.layout import (
    MODEL_L1, MODEL_L2, MODEL_L3, MODEL_RB1, MODEL_RB2, MODEL_RB3, MODEL_RP1, MODEL_RP2,
    MODEL_RP3, MODEL_SIZE, ST_NEAR_SINGULAR, ST_NONFINITE, ST_OK, ST_SINGULAR, WS_SIZE,
)
from rtctl.model.legs import (
    geometry, jacobian_dot_t, jacobian_t, leg_rates, legs, slider_positions,
)
from rtctl.model.linalg3 import store_rows, sym3_extreme_eigs

#: minimum scratch length [float64] for :func:`forward_kinematics` and :func:`workspace_margins`
FK_WS_MIN = 64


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
    geo = geometry(model)
    lt = legs(geo, pose[0], pose[2])
    if lt.status & ST_NONFINITE or not math.isfinite(pose[1]):
        return ST_NONFINITE
    out_zs[0], out_zs[1], out_zs[2], out_zs[3] = slider_positions(geo, lt, pose[0], pose[1])
    return lt.status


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
    lt = legs(geometry(model), pose[0], pose[2])
    if lt.status & ST_NONFINITE:
        return lt.status
    store_rows(jacobian_t(lt), out_J)
    return lt.status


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
    geo = geometry(model)
    lt = legs(geo, pose[0], pose[2])
    if lt.status & ST_NONFINITE or not (math.isfinite(qd[0]) and math.isfinite(qd[2])):
        return lt.status | ST_NONFINITE
    store_rows(jacobian_dot_t(leg_rates(geo, lt), qd[0], qd[2]), out_Jd)
    return lt.status


# ----------------------------------------------------------------------------- margins
@kernel
def margins_of_legs(geo, lt, margin_min, cond_max):
    """:func:`workspace_margins` from the :data:`rtctl.model.legs.Legs` ``lt`` at a finite
    pose. Returns ``(status, S1/L1^2, S2/L2^2, S3/L3^2, cond(J))``.
    """
    st, d1, d2, k3 = lt.status, lt.d1, lt.d2, lt.k3
    m1 = lt.S1 / geo.l1 ** 2
    m2 = lt.S2 / geo.l2 ** 2
    m3 = lt.S3 / geo.l3 ** 2
    cond = np.inf
    if st == ST_OK:
        # J^T J and, by Cauchy-Binet, det(J^T J) = sum of the squared 3x3 minors of J
        det = k3 * k3 * ((d2 - d1) ** 2 + 2.0)
        lmax, lmin = sym3_extreme_eigs(1.0 + d1 * d1 + d2 * d2, -(d1 + d2), 0.0, 3.0, k3,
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
    geo = geometry(model)
    lt = legs(geo, pose[0], pose[2])
    if lt.status & ST_NONFINITE:
        return lt.status
    st, out_m[0], out_m[1], out_m[2], out_m[3] = margins_of_legs(geo, lt, margin_min, cond_max)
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


def call_checked(kern, model, pose, shape, *vectors) -> np.ndarray:
    """``kern(model, pose, *vectors, out)`` on a checked model and pose, ``out`` a new array of
    ``shape``: the body of the checked wrappers of the pose kernels. ``vectors`` are
    ``(name, value)`` pairs of 3-vectors (checked and named in errors)."""
    m = check_model(model)
    q = check_pose(m, pose)
    out = np.empty(shape)
    kern(m, q, *(_vec(name, v, 3) for name, v in vectors), out)
    return out


def inverse_kinematics_checked(model, pose) -> np.ndarray:
    """Slider positions ``zs`` (4,) [m] of ``pose`` (3,); ValueError outside the workspace."""
    return call_checked(inverse_kinematics, model, pose, 4)


def jacobian_checked(model, pose) -> np.ndarray:
    """Jacobian J (4, 3) at ``pose``; raises ValueError outside the workspace."""
    return call_checked(jacobian, model, pose, (4, 3))


def jacobian_dot_checked(model, pose, qd) -> np.ndarray:
    """dJ/dt (4, 3) at ``pose`` along ``qd`` (3,); raises ValueError outside the workspace."""
    return call_checked(jacobian_dot, model, pose, (4, 3), ("qd", qd))


def workspace_margins_checked(model, pose, margin_min: float = 0.0,
                              cond_max: float = np.inf) -> tuple[np.ndarray, int]:
    """``([S1/L1^2, S2/L2^2, S3/L3^2, cond(J)], status)``; poses outside the workspace allowed."""
    m = check_model(model)
    q = _vec("pose", pose, 3)
    out = np.empty(4)
    st = workspace_margins(m, q, float(margin_min), float(cond_max), np.zeros(FK_WS_MIN), out)
    return out, int(st)


#: :func:`forward_kinematics_checked`'s result: ``pose`` (3,), ``residual`` [m], ``iterations``
FkResult = namedtuple("FkResult", "pose residual iterations")


def forward_kinematics_checked(model, zs, weights=None, pose_guess=None, max_iter: int = 20,
                               tol: float = 1e-12) -> FkResult:
    """Pose (3,) from slider positions ``zs`` (4,): the :data:`FkResult` ``(pose, residual
    [m], iterations)``.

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
    return FkResult(pose, float(info[0]), int(info[1]))
