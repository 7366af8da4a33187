"""Redundant force allocation: four slider forces for a three-component task-space command.

The manipulator has four actuated sliders and three degrees of freedom, so ``tau = J^T F``
(eq. 23, ``J`` (4, 3) with ``zs_dot = J qd``) has a one-parameter family of solutions. With
``n`` the unit vector spanning the null space of ``J^T`` (``J^T n = 0``) and ``F0`` the
minimum-norm solution (eq. 24)::

    F0 = J (J^T J)^-1 tau,        every solution: F = F0 + lam n,   F0 . n = 0

so ``||F||^2 = ||F0||^2 + lam^2``.

Bounded allocation (``allocate_bounded``). Slider ``i`` has the box ``[lo_i, hi_i]``::

    preload p_i > 0:  lo_i = max(fmin_i, p_i),  hi_i = fmax_i        (F_i >= p_i)
    preload p_i < 0:  lo_i = fmin_i,            hi_i = min(fmax_i, p_i)   (F_i <= p_i)
    preload p_i = 0:  lo_i = fmin_i,            hi_i = fmax_i

1. Each slider with ``n_i != 0`` restricts ``lam`` to an interval; a slider with ``n_i = 0``
   (slider 3 on this machine: the null space has no slider-3 component) must already satisfy
   ``lo_i <= F0_i <= hi_i``. If the intersection is non-empty, ``lam`` is the point of it
   nearest to 0: the exact minimum-norm ``F`` inside the limits, ``J^T F = tau``. Status
   ``ST_OK``, or ``ST_FORCE_SATURATED`` when a force sits on a bound.
2. Otherwise no force in the box produces ``tau``. ``F`` minimises ``||J^T F - tau||_2`` over
   the box by exact enumeration of the 3^4 = 81 active-set patterns (each slider free, at
   ``lo`` or at ``hi``): each pattern is a closed-form least-squares solve of at most 3
   unknowns, accepted if its free forces lie in the box. A free set containing the support of
   ``n`` has dependent columns: one slider is dropped from the solve and the resulting line of
   solutions (along ``n``) is intersected with the box. All minimisers share ``J^T F`` and
   differ along ``n``, so the tie is broken exactly by moving the best one along ``n`` to the
   smallest ``||F||`` inside the box. Status
   ``ST_ALLOC_INFEASIBLE``. Runtime is bounded (81 tiny solves, no iteration).

``out_info`` (2,) = ``[||J^T F - tau||_2, lam]`` with ``lam = n . F`` (the null-space coordinate
of ``F``; equal to ``lam`` of step 1 in the feasible case).

Kernels take ``ws``, a 1-D float64 scratch of at least :data:`ALLOC_WS_SIZE` elements
(overwritten). Units: F in N, tau in [N, N, N m], J in [1, 1, m].
"""

from __future__ import annotations

import numpy as np

from rtctl.model._jit import kernel
from rtctl.model.layout import (
    ST_ALLOC_INFEASIBLE, ST_BAD_INPUT, ST_FORCE_SATURATED, ST_NONFINITE, ST_OK, ST_SINGULAR,
)
from rtctl.model.linalg3 import GRAM_RTOL, solve_gram3, t4
from rtctl.control.allocation_box import (  # noqa: F401  (residual_norm_t: re-exported)
    ALLOC_WS_SIZE, box_forces_t, dot4_0, line_interval, move_along_null_t, residual_norm_t,
)

SINGULAR_RTOL = GRAM_RTOL   # det(J^T J) <= SINGULAR_RTOL * prod(diag(J^T J)): rank(J) < 3
_SIGN_RTOL = 1e-6       # components below this fraction of max|n_i| do not fix the sign


@kernel
def j_tuple(J):
    """J (4, 3) as a row-major 12-tuple."""
    return (J[0, 0], J[0, 1], J[0, 2], J[1, 0], J[1, 1], J[1, 2], J[2, 0], J[2, 1], J[2, 2],
            J[3, 0], J[3, 1], J[3, 2])


@kernel
def finite_tuple(t):
    """True when every element of the tuple ``t`` is finite."""
    for v in t:
        if not np.isfinite(v):
            return False
    return True


@kernel
def _col_dot(j, a, b):
    """``sum_i J[i, a] J[i, b]`` summed from 0.0 in row order."""
    return 0.0 + j[a] * j[b] + j[3 + a] * j[3 + b] + j[6 + a] * j[6 + b] + j[9 + a] * j[9 + b]


@kernel
def _all_finite(a):
    for v in a.flat:
        if not np.isfinite(v):
            return False
    return True


@kernel
def _minor(j, r0, r1, r2):
    """Determinant of the rows ``r0, r1, r2`` of J."""
    a, b, c = 3 * r0, 3 * r1, 3 * r2
    return (j[a] * (j[b + 1] * j[c + 2] - j[b + 2] * j[c + 1])
            - j[a + 1] * (j[b] * j[c + 2] - j[b + 2] * j[c])
            + j[a + 2] * (j[b] * j[c + 1] - j[b + 1] * j[c]))


@kernel
def null_vector_t(j):
    """``(status, n)`` of :func:`null_vector` for a finite 12-tuple J."""
    zero = (0.0, 0.0, 0.0, 0.0)
    d0, d1 = _minor(j, 1, 2, 3), _minor(j, 0, 2, 3)
    d2, d3 = _minor(j, 0, 1, 3), _minor(j, 0, 1, 2)
    nn = 0.0 + d0 * d0 + d1 * d1 + d2 * d2 + d3 * d3
    if not nn > SINGULAR_RTOL * _col_dot(j, 0, 0) * _col_dot(j, 1, 1) * _col_dot(j, 2, 2):
        return ST_SINGULAR, zero
    n = (d0, -d1, d2, -d3)
    scale = 1.0 / np.sqrt(nn)
    amax = max(max(abs(n[0]), abs(n[1])), max(abs(n[2]), abs(n[3])))
    for i in range(4):                    # the first non-negligible component is positive
        if abs(n[i]) > _SIGN_RTOL * amax:
            if n[i] < 0.0:
                scale = -scale
            break
    return ST_OK, (n[0] * scale, n[1] * scale, n[2] * scale, n[3] * scale)


@kernel
def null_vector(J, out_n):
    """Unit vector spanning the null space of ``J^T`` (the internal-force direction).

    Parameters
    ----------
    J : (4, 3) float64
        Velocity Jacobian, ``zs_dot = J qd`` [1, 1, m].
    out_n : (4,) float64, modified in place
        ``n`` with ``J^T n = 0``, ``||n|| = 1``, sign fixed so that the first component
        larger than ``1e-6 max|n_i|`` is positive. Zero when singular.

    Returns
    -------
    int
        ``ST_OK``; ``ST_SINGULAR`` if ``rank(J) < 3``; ``ST_NONFINITE`` for NaN/inf in ``J``.

    Notes
    -----
    ``n_i = (-1)^i det(J without row i)`` (a 4-D cross product of the columns of ``J``);
    by Cauchy-Binet ``||n||^2 = det(J^T J)``, which gives the rank test. On this machine
    ``n ~ [1, -1, 0, D2 - D1]``: ``n_1 = -n_2`` always tie in magnitude and ``|D2 - D1|``
    crosses 1 inside the workspace, so a largest-component rule would flip the sign with
    rounding or pose; ``n_1 > 0`` is continuous over the whole workspace.
    """
    for i in range(4):
        out_n[i] = 0.0
    if not _all_finite(J):
        return ST_NONFINITE
    st, n = null_vector_t(j_tuple(J))
    out_n[0], out_n[1], out_n[2], out_n[3] = n
    return st


@kernel
def min_norm_t(j, tau):
    """``(status, F)`` of :func:`allocate_min_norm` for a finite 12-tuple J and 3-tuple tau."""
    zero = (0.0, 0.0, 0.0, 0.0)
    g = (_col_dot(j, 0, 0), _col_dot(j, 0, 1), _col_dot(j, 0, 2), _col_dot(j, 1, 0),
         _col_dot(j, 1, 1), _col_dot(j, 1, 2), _col_dot(j, 2, 0), _col_dot(j, 2, 1),
         _col_dot(j, 2, 2))
    f = zero
    r = tau
    for _ in range(2):                      # solve, then refine once on the residual
        ok, x0, x1, x2 = solve_gram3(g, r)
        if not ok:
            return ST_SINGULAR, zero
        f = (f[0] + (j[0] * x0 + j[1] * x1 + j[2] * x2),
             f[1] + (j[3] * x0 + j[4] * x1 + j[5] * x2),
             f[2] + (j[6] * x0 + j[7] * x1 + j[8] * x2),
             f[3] + (j[9] * x0 + j[10] * x1 + j[11] * x2))
        r = (tau[0] - j[0] * f[0] - j[3] * f[1] - j[6] * f[2] - j[9] * f[3],
             tau[1] - j[1] * f[0] - j[4] * f[1] - j[7] * f[2] - j[10] * f[3],
             tau[2] - j[2] * f[0] - j[5] * f[1] - j[8] * f[2] - j[11] * f[3])
    return ST_OK, f


@kernel
def allocate_min_norm(J, tau, ws, out_F):
    """Minimum-norm slider forces ``F = J (J^T J)^-1 tau`` (eq. 24), no limits.

    Parameters
    ----------
    J : (4, 3) float64
        Velocity Jacobian [1, 1, m].
    tau : (3,) float64
        Task-space generalised force [N, N, N m].
    ws : (>= ALLOC_WS_SIZE,) float64
        Scratch, overwritten.
    out_F : (4,) float64, modified in place
        Slider forces [N]; zero on ``ST_SINGULAR`` / ``ST_NONFINITE``.

    Returns
    -------
    int
        ``ST_OK``, ``ST_SINGULAR`` (rank(J) < 3) or ``ST_NONFINITE`` (NaN/inf input).

    Notes
    -----
    Explicit 3x3 solve of the normal equations (Cramer), then one step of iterative
    refinement on the residual ``tau - J^T F``.
    """
    for i in range(4):
        out_F[i] = 0.0
    if not (_all_finite(J) and _all_finite(tau)):
        return ST_NONFINITE
    st, f = min_norm_t(j_tuple(J), (tau[0], tau[1], tau[2]))
    out_F[0], out_F[1], out_F[2], out_F[3] = f
    return st


@kernel
def _bound(fmin, fmax, p):
    """``(lo, hi)`` of one slider from its limits and signed preload."""
    if p > 0.0 and p > fmin:
        return p, fmax
    if p < 0.0 and p < fmax:
        return fmin, p
    return fmin, fmax


@kernel
def effective_bounds_t(fmin, fmax, preload):
    """Per-slider box ``(ok, lo, hi)`` from limits and signed preload (4-tuples); ``ok`` is
    False if any ``lo > hi``."""
    lo0, hi0 = _bound(fmin[0], fmax[0], preload[0])
    lo1, hi1 = _bound(fmin[1], fmax[1], preload[1])
    lo2, hi2 = _bound(fmin[2], fmax[2], preload[2])
    lo3, hi3 = _bound(fmin[3], fmax[3], preload[3])
    ok = lo0 <= hi0 and lo1 <= hi1 and lo2 <= hi2 and lo3 <= hi3
    return ok, (lo0, lo1, lo2, lo3), (hi0, hi1, hi2, hi3)


@kernel
def allocate_bounded_t(j, tau, fmin, fmax, preload, ws):
    """:func:`allocate_bounded` on tuples (J a row-major 12-tuple, tau a 3-tuple, limits
    4-tuples); ``ws`` is only used when the allocation is infeasible.

    Returns ``(status, F, info0, info1)``.
    """
    zero = (0.0, 0.0, 0.0, 0.0)
    if not (finite_tuple(j) and finite_tuple(tau) and finite_tuple(preload)):
        return ST_NONFINITE, zero, -1.0, 0.0
    for i in range(4):
        if np.isnan(fmin[i]) or np.isnan(fmax[i]):
            return ST_NONFINITE, zero, -1.0, 0.0
    ok, lo, hi = effective_bounds_t(fmin, fmax, preload)
    if not ok:
        return ST_BAD_INPUT, zero, -1.0, 0.0
    st_m, f0 = min_norm_t(j, tau)
    st_n, n = null_vector_t(j)
    st = st_m | st_n
    if st != ST_OK:
        return st, zero, residual_norm_t(j, zero, tau), 0.0
    a, b = line_interval(f0, n, lo, hi)
    if a <= b:
        f = move_along_null_t(f0, n, lo, hi, 0.0)
        for i in range(4):
            if f[i] <= lo[i] or f[i] >= hi[i]:
                st = ST_FORCE_SATURATED
    else:
        f = box_forces_t(j, tau, lo, hi, n, f0, ws)
        st = ST_ALLOC_INFEASIBLE
    return st, f, residual_norm_t(j, f, tau), dot4_0(f, n)


@kernel
def allocate_bounded(J, tau, fmin, fmax, preload, ws, out_F, out_info):
    """Minimum-norm slider forces inside per-slider limits, else the least task-space error.

    Parameters
    ----------
    J : (4, 3) float64
        Velocity Jacobian [1, 1, m].
    tau : (3,) float64
        Task-space generalised force [N, N, N m].
    fmin, fmax : (4,) float64
        Force limits per slider [N] (``-inf`` / ``inf`` allowed: no limit).
    preload : (4,) float64
        Signed preload per slider [N]: ``p > 0`` keeps ``F_i >= p``, ``p < 0`` keeps
        ``F_i <= p``, 0 none.
    ws : (>= ALLOC_WS_SIZE,) float64
        Scratch, overwritten.
    out_F : (4,) float64, modified in place
        Slider forces [N], always inside the box unless the status is ``ST_BAD_INPUT``,
        ``ST_NONFINITE`` or ``ST_SINGULAR`` (then zero).
    out_info : (2,) float64, modified in place
        ``[||J^T F - tau||_2, lam = n . F]``; ``[-1, 0]`` (not computed) on ``ST_NONFINITE``
        and ``ST_BAD_INPUT``.

    Returns
    -------
    int
        ``ST_OK``, ``ST_FORCE_SATURATED`` (tau met exactly, a force on a bound),
        ``ST_ALLOC_INFEASIBLE`` (least task-space error used), ``ST_SINGULAR``,
        ``ST_NONFINITE`` (NaN/inf in J or tau, NaN in the limits, non-finite preload) or
        ``ST_BAD_INPUT`` (some ``lo_i > hi_i``).
    """
    st, f, out_info[0], out_info[1] = allocate_bounded_t(
        j_tuple(J), (tau[0], tau[1], tau[2]), t4(fmin), t4(fmax), t4(preload), ws)
    out_F[0], out_F[1], out_F[2], out_F[3] = f
    return st


# ----------------------------------------------------------------------------- Python wrappers
def _as_array(name, value, shape, allow_inf=False):
    arr = np.array(value, dtype=np.float64, copy=True)
    if arr.shape != shape:
        raise ValueError(f"{name}: shape {arr.shape}, expected {shape}")
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if bad.any():
        kind = "NaN" if allow_inf else "NaN or inf"
        raise ValueError(f"{name}: {arr.tolist()} contains {kind}; allowed: finite values"
                         + (" or +-inf" if allow_inf else ""))
    return np.ascontiguousarray(arr)


def allocate_forces(J, tau, fmin=None, fmax=None, preload=None):
    """Slider forces for a task-space command (validating wrapper of the kernels).

    Parameters
    ----------
    J : array_like (4, 3)
        Velocity Jacobian, ``zs_dot = J qd`` [1, 1, m], finite.
    tau : array_like (3,)
        Task-space generalised force [N, N, N m], finite.
    fmin, fmax : array_like (4,) or None
        Force limits [N] (``None``: ``-inf`` / ``inf``); ``fmin <= fmax``.
    preload : array_like (4,) or None
        Signed preload [N] (``None``: zero), see :func:`allocate_bounded`.

    Returns
    -------
    F : ndarray (4,)
        Slider forces [N].
    status : int
        ``ST_OK``, ``ST_FORCE_SATURATED`` or ``ST_ALLOC_INFEASIBLE`` (rtctl.model.layout).

    Raises
    ------
    ValueError
        Bad shape or non-finite value, ``fmin > fmax``, a preload outside its slider's limits,
        or a rank-deficient ``J``.

    Notes
    -----
    With no limit and no preload given this is :func:`allocate_min_norm` (eq. 24), otherwise
    :func:`allocate_bounded`.
    """
    J = _as_array("J", J, (4, 3))
    tau = _as_array("tau", tau, (3,))
    F = np.zeros(4)
    ws = np.zeros(ALLOC_WS_SIZE)
    if fmin is None and fmax is None and preload is None:
        status = int(allocate_min_norm(J, tau, ws, F))
    else:
        lo = np.full(4, -np.inf) if fmin is None else _as_array("fmin", fmin, (4,), True)
        hi = np.full(4, np.inf) if fmax is None else _as_array("fmax", fmax, (4,), True)
        p = np.zeros(4) if preload is None else _as_array("preload", preload, (4,))
        for i in range(4):
            if lo[i] > hi[i]:
                raise ValueError(f"fmin[{i}] = {lo[i]} > fmax[{i}] = {hi[i]}; "
                                 "allowed: fmin <= fmax")
            if p[i] > 0 and p[i] > hi[i]:
                raise ValueError(f"preload[{i}] = {p[i]} N; allowed for a positive preload: "
                                 f"<= fmax[{i}] = {hi[i]}")
            if p[i] < 0 and p[i] < lo[i]:
                raise ValueError(f"preload[{i}] = {p[i]} N; allowed for a negative preload: "
                                 f">= fmin[{i}] = {lo[i]}")
        info = np.zeros(2)
        status = int(allocate_bounded(J, tau, lo, hi, p, ws, F, info))
    if status & ST_SINGULAR:
        raise ValueError(f"J: rank < 3 (det(J^T J) <= {SINGULAR_RTOL} * prod(diag)); "
                         f"J = {J.tolist()}")
    return F, status
