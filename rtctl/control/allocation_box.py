"""The infeasible case of the bounded allocation (step 2 of :mod:`rtctl.control.allocation`)
and the null-space line it shares with the feasible case.

``F = F0 + lam n`` is the line of the exact solutions; :func:`line_interval` is the part of it
inside the box, :func:`move_along_null_t` a point of it. When the box holds no exact solution,
:func:`box_forces_t` minimises ``||J^T F - tau||_2`` over the box by enumerating the 3^4 = 81
active-set patterns (each slider free, at ``lo`` or at ``hi``), each a closed-form least-squares
solve (:func:`rtctl.model.linalg3.solve_gram3`), and breaks ties along ``n``.
"""

from __future__ import annotations

import math

import numpy as np

from rtctl.model._jit import kernel
from rtctl.model.linalg3 import solve_gram3, t4

ALLOC_WS_SIZE = 64      # float64 scratch needed by the allocation kernels
_N_ZERO = 1e-14         # |n_i| below this: slider i does not move along the null space
_FEAS_RTOL = 1e-12      # slack when testing a bound (absorbs rounding of F0 and n)

# ws carving (offsets into ws), used by the infeasible case only: its result, then the
# enumeration's best and trial forces, normal equations, solution and right-hand side
_W_F0, _W_BEST, _W_TRY, _W_G, _W_X, _W_R = 0, 16, 20, 24, 33, 36
_W_GR = 39              # 20 slots: Gram of the rows of J (16) and J tau (4); ends at 59


@kernel
def residual_norm_t(j, f, tau):
    """``||J^T F - tau||_2`` for a 12-tuple J, 4-tuple F and 3-tuple tau, each component summed
    from ``-tau_k`` (the bounded allocation's order)."""
    acc = 0.0
    for k in range(3):
        r = -tau[k] + j[k] * f[0] + j[3 + k] * f[1] + j[6 + k] * f[2] + j[9 + k] * f[3]
        acc += r * r
    return np.sqrt(acc)


@kernel
def residual_norm_rows_t(j, f, tau):
    """:func:`residual_norm_t` with each component of ``J^T F`` summed first and ``tau_k``
    subtracted last (the minimum-norm allocation's order in the fused cycle). The two orders
    differ by rounding (about 1e-12 N for this machine's forces) and both are part of the
    recorded behaviour of :func:`rtctl.control.core.control_step`."""
    acc = 0.0
    for k in range(3):
        r = j[k] * f[0] + j[3 + k] * f[1] + j[6 + k] * f[2] + j[9 + k] * f[3]
        acc += (r - tau[k]) * (r - tau[k])
    return math.sqrt(acc)


@kernel
def line_interval(F, n, lo, hi):
    """Interval ``[a, b]`` of ``lam`` with ``lo <= F + lam n <= hi`` (a > b: empty); arrays or
    4-tuples."""
    a = -np.inf
    b = np.inf
    for i in range(4):
        tol = _FEAS_RTOL * (1.0 + abs(F[i]))
        if abs(n[i]) <= _N_ZERO:
            if F[i] < lo[i] - tol or F[i] > hi[i] + tol:
                return 1.0, -1.0
            continue
        t1 = (lo[i] - tol - F[i]) / n[i]
        t2 = (hi[i] + tol - F[i]) / n[i]
        if t1 > t2:
            t1, t2 = t2, t1
        if t1 > a:
            a = t1
        if t2 < b:
            b = t2
    return a, b


@kernel
def move_along_null_t(f, n, lo, hi, target):
    """``F + lam n`` (4-tuple) with ``lam`` the point of the box's interval nearest ``target``,
    clipped to the box (see :func:`_move_along_null`)."""
    a, b = line_interval(f, n, lo, hi)
    lam = target
    if lam < a:
        lam = a
    if lam > b:
        lam = b
    if not a <= b:
        lam = 0.0
    return (min(max(f[0] + lam * n[0], lo[0]), hi[0]), min(max(f[1] + lam * n[1], lo[1]), hi[1]),
            min(max(f[2] + lam * n[2], lo[2]), hi[2]), min(max(f[3] + lam * n[3], lo[3]), hi[3]))


@kernel
def _move_along_null(F, n, lo, hi, target):
    """``F += lam n`` with ``lam`` the point of the box's interval nearest ``target``, clipped."""
    F[0], F[1], F[2], F[3] = move_along_null_t(t4(F), t4(n), t4(lo), t4(hi), target)


@kernel
def dot4_0(a, b):
    return 0.0 + a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]


@kernel
def _pattern_free_set(lo, hi, n, code, out_F):
    """Fixed forces of pattern ``code`` (base 3 per slider: 0 free, 1 at lo, 2 at hi).

    Returns ``(mask, drop)``: the bit mask of the free sliders whose least-squares problem is
    solved, and ``drop``, a free slider left out because the free set contains the support of
    ``n`` (its columns are then dependent; ``-1`` otherwise). ``mask = -1``: the pattern puts a
    slider on an infinite bound.
    """
    mask = 0
    c = code
    for i in range(4):
        d = c % 3
        c //= 3
        if d == 0:
            mask |= 1 << i
            out_F[i] = 0.0
        else:
            v = lo[i] if d == 1 else hi[i]
            if not np.isfinite(v):
                return -1, -1
            out_F[i] = v
    for i in range(4):
        if abs(n[i]) > _N_ZERO and not (mask >> i) & 1:
            return mask, -1
    drop = -1
    big = 0.0
    for i in range(4):                  # drop the free slider with the largest |n_i|
        if (mask >> i) & 1 and abs(n[i]) > big:
            big = abs(n[i])
            drop = i
    return mask & ~(1 << drop), drop


@kernel
def _pattern_solve(jt, tau, lo, hi, n, code, gr, g, x, rhs, out_F):
    """Least squares of one active-set pattern (see :func:`_pattern_free_set`).

    Returns the residual, or ``inf`` when the pattern is not admissible (infinite bound,
    dependent free columns, or no solution of the pattern inside the box). When the free set
    contains the support of ``n`` its solutions form a line along ``n``: the point of the line
    inside the box with the smallest norm is taken. ``gr`` (20,) holds the Gram matrix of the
    rows of ``J`` (16, row-major) then ``J tau`` (4); ``g`` (9,), ``x`` (3,), ``rhs`` (3,) are
    scratch.
    """
    mask, drop = _pattern_free_set(lo, hi, n, code, out_F)
    if mask < 0:
        return np.inf
    i0 = -1
    i1 = -1
    i2 = -1
    for i in range(4):
        if (mask >> i) & 1:
            if i0 < 0:
                i0 = i
            elif i1 < 0:
                i1 = i
            else:
                i2 = i
    idx = (i0, i1, i2)
    for j in range(3):                  # normal equations of the free columns, padded with I
        rj = idx[j]
        if rj < 0:
            rhs[j] = 0.0
            for k in range(3):
                g[3 * j + k] = 1.0 if j == k else 0.0
            continue
        acc = gr[16 + rj]               # J_rj . (tau - sum over fixed sliders of J_i F_i)
        for i in range(4):
            if not (mask >> i) & 1:
                acc -= gr[4 * rj + i] * out_F[i]
        rhs[j] = acc
        for k in range(3):
            rk = idx[k]
            g[3 * j + k] = 0.0 if rk < 0 else gr[4 * rj + rk]
    ok, x[0], x[1], x[2] = solve_gram3((g[0], g[1], g[2], g[3], g[4], g[5], g[6], g[7], g[8]),
                                       (rhs[0], rhs[1], rhs[2]))
    if not ok:
        return np.inf
    for j in range(3):
        if idx[j] >= 0:
            out_F[idx[j]] = x[j]
    if drop >= 0:                       # a line of solutions: move along n into the box
        a, b = line_interval(out_F, n, lo, hi)
        if not a <= b:
            return np.inf
        fn = 0.0
        for i in range(4):
            fn += out_F[i] * n[i]
        _move_along_null(out_F, n, lo, hi, -fn)
    else:
        for i in range(4):
            tol = 1e-9 * (1.0 + abs(out_F[i]))
            if out_F[i] < lo[i] - tol or out_F[i] > hi[i] + tol:
                return np.inf
            out_F[i] = min(max(out_F[i], lo[i]), hi[i])
    return residual_norm_t(jt, t4(out_F), tau)


@kernel
def _box_least_squares(jt, tau, lo, hi, n, ws, out_F):
    """Minimise ``||J^T F - tau||`` over the box by active-set enumeration (smallest ``||F||``
    among near-equal residuals). Returns False if no pattern was admissible."""
    best = ws[_W_BEST:_W_BEST + 4]
    trial = ws[_W_TRY:_W_TRY + 4]
    g = ws[_W_G:_W_G + 9]
    x = ws[_W_X:_W_X + 3]
    rhs = ws[_W_R:_W_R + 3]
    gr = ws[_W_GR:_W_GR + 20]
    for i in range(4):
        a = 3 * i
        for k in range(4):
            b = 3 * k
            gr[4 * i + k] = jt[a] * jt[b] + jt[a + 1] * jt[b + 1] + jt[a + 2] * jt[b + 2]
        gr[16 + i] = jt[a] * tau[0] + jt[a + 1] * tau[1] + jt[a + 2] * tau[2]
    best_r = np.inf
    best_nrm = np.inf
    for code in range(81):
        r = _pattern_solve(jt, tau, lo, hi, n, code, gr, g, x, rhs, trial)
        if not r < np.inf:
            continue
        nrm = 0.0
        for i in range(4):
            nrm += trial[i] * trial[i]
        tie = 1e-12 * (1.0 + best_r) if best_r < np.inf else 0.0
        if r < best_r - tie or (r <= best_r + tie and nrm < best_nrm):
            best_r = r
            best_nrm = nrm
            for i in range(4):
                best[i] = trial[i]
    if best_nrm == np.inf:
        return False
    for i in range(4):
        out_F[i] = best[i]
    return True


@kernel
def box_forces_t(j, tau, lo, hi, n, f0, ws):
    """Forces of the infeasible case (step 2 of the module docstring) on tuples; ``ws``
    (>= ALLOC_WS_SIZE,) holds the enumeration's scratch. Returns F (4-tuple)."""
    fb = ws[_W_F0:_W_F0 + 4]
    if _box_least_squares(j, tau, lo, hi, n, ws, fb):
        f = (fb[0], fb[1], fb[2], fb[3])
    else:
        f = (min(max(f0[0], lo[0]), hi[0]), min(max(f0[1], lo[1]), hi[1]),
             min(max(f0[2], lo[2]), hi[2]), min(max(f0[3], lo[3]), hi[3]))
    return move_along_null_t(f, n, lo, hi, -dot4_0(f, n))
