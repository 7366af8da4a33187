"""Small linear algebra on tuples of floats: 3-vectors, row-major 3x3 matrices (9-tuples).

The per-cycle code passes vectors and matrices as tuples (no array crosses a call, so the
compiled helpers inline without reference counting); every formula of 3x3 linear algebra the
kernels need is here, once.

Solvers. Three, each for the matrices it is used on; all follow one rule: they return
``(ok, x0, x1, x2)`` and, when the matrix is singular to working precision (the test is given
with each), ``ok`` is False and ``x = 0``; a caller that gets ``ok = False`` uses no part of x.

* :func:`solve_spd3`: symmetric positive definite (Cholesky); the Gauss-Newton normal equations
  of the forward kinematics and the mass matrix of the plant.
* :func:`solve_lu3`: general (Gaussian elimination with partial pivoting); the coupling
  matrix ``A = I + Gamma sigma`` of the laws (not symmetric).
* :func:`solve_gram3`: symmetric positive semi-definite (cofactors, Cramer's rule) with a
  scale-free rank test; the Gram matrices ``J^T J`` of the allocation.

The summation orders are part of the contract (the outputs of the fused step are compared bit
for bit with recorded ones): :func:`dot3_0` sums from ``0.0`` in index order, :func:`mv` each
row in index order from its first product, :func:`madd` adds the rows of ``M x`` to a vector.
"""

from __future__ import annotations

import math

from rtctl.model._jit import kernel

#: det(G) <= GRAM_RTOL * G00 G11 G22 means rank(G) < 3 in :func:`solve_gram3` (Hadamard)
GRAM_RTOL = 1e-12
#: a pivot of :func:`solve_lu3` below LU_RTOL * max|a_ij| is singular
LU_RTOL = 1e-12
#: a pivot of :func:`solve_spd3` below SPD_RTOL * (|h11| + |h22| + |h33|) is not positive
SPD_RTOL = 1e-14

IDENTITY9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


# ----------------------------------------------------------------------------- arrays <-> tuples
@kernel
def t3(v):
    """A (3,) array as a 3-tuple."""
    return (v[0], v[1], v[2])


@kernel
def t4(v):
    """A (4,) array as a 4-tuple."""
    return (v[0], v[1], v[2], v[3])


@kernel
def t9(m):
    """A (3, 3) array as a row-major 9-tuple."""
    return (m[0, 0], m[0, 1], m[0, 2], m[1, 0], m[1, 1], m[1, 2], m[2, 0], m[2, 1], m[2, 2])


@kernel
def store3(t, out):
    """Write the 3-tuple ``t`` into the (3,) array ``out``."""
    out[0], out[1], out[2] = t


@kernel
def store_rows(t, out):
    """Write the row-major tuple ``t`` into the 2-D array ``out`` (e.g. a 9-tuple into (3, 3),
    a 12-tuple into (4, 3))."""
    n = out.shape[1]
    for i in range(out.shape[0]):
        for j in range(n):
            out[i, j] = t[n * i + j]


# ----------------------------------------------------------------------------- products
@kernel
def dot3_0(a0, a1, a2, x):
    """``a . x`` summed from 0.0 in index order (the order of a scalar accumulation loop)."""
    return 0.0 + a0 * x[0] + a1 * x[1] + a2 * x[2]


@kernel
def mv(m, x):
    """``M x`` (3-tuple) for a 9-tuple ``M`` and a 3-tuple ``x``, each row summed in order."""
    return (m[0] * x[0] + m[1] * x[1] + m[2] * x[2], m[3] * x[0] + m[4] * x[1] + m[5] * x[2],
            m[6] * x[0] + m[7] * x[1] + m[8] * x[2])


@kernel
def madd(t, m, x):
    """``t + M x`` for a 3-tuple ``t``, a 9-tuple ``M`` and a 3-tuple ``x``."""
    p = mv(m, x)
    return (t[0] + p[0], t[1] + p[1], t[2] + p[2])


# ----------------------------------------------------------------------------- solvers
@kernel
def solve_spd3(h11, h12, h13, h22, h23, h33, g1, g2, g3):
    """Solve the symmetric positive definite system ``H x = g`` by Cholesky.

    Returns ``(ok, x1, x2, x3)``; singular (``ok`` False, x = 0) when a pivot is not above
    ``SPD_RTOL (|h11| + |h22| + |h33|)``: H not positive definite to working precision.
    """
    tiny = SPD_RTOL * (abs(h11) + abs(h22) + abs(h33))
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


@kernel
def solve_lu3(a, b):
    """Solve ``A x = b`` (``a`` a 9-tuple, ``b`` a 3-tuple) by Gaussian elimination with
    partial pivoting.

    Returns ``(ok, x0, x1, x2)``; singular (``ok`` False, x = 0) when a pivot is not above
    ``LU_RTOL`` times the largest ``|a_ij|``.
    """
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    b0, b1, b2 = b
    scale = max(abs(a00), abs(a01), abs(a02), abs(a10), abs(a11), abs(a12),
                abs(a20), abs(a21), abs(a22))
    tiny = LU_RTOL * scale
    # pivot column 0
    if abs(a10) > abs(a00) and abs(a10) >= abs(a20):
        a00, a01, a02, b0, a10, a11, a12, b1 = a10, a11, a12, b1, a00, a01, a02, b0
    elif abs(a20) > abs(a00):
        a00, a01, a02, b0, a20, a21, a22, b2 = a20, a21, a22, b2, a00, a01, a02, b0
    if not abs(a00) > tiny:
        return False, 0.0, 0.0, 0.0
    f1 = a10 / a00
    f2 = a20 / a00
    a11 -= f1 * a01
    a12 -= f1 * a02
    b1 -= f1 * b0
    a21 -= f2 * a01
    a22 -= f2 * a02
    b2 -= f2 * b0
    if abs(a21) > abs(a11):
        a11, a12, b1, a21, a22, b2 = a21, a22, b2, a11, a12, b1
    if not abs(a11) > tiny:
        return False, 0.0, 0.0, 0.0
    f = a21 / a11
    a22 -= f * a12
    b2 -= f * b1
    if not abs(a22) > tiny:
        return False, 0.0, 0.0, 0.0
    x2 = b2 / a22
    x1 = (b1 - a12 * x2) / a11
    return True, (b0 - a01 * x1 - a02 * x2) / a00, x1, x2


@kernel
def solve_gram3(g, rhs):
    """Solve the symmetric positive semi-definite ``G x = rhs`` (``g`` a 9-tuple) by Cramer's
    rule.

    Returns ``(ok, x0, x1, x2)``; singular (``ok`` False, x = 0) when
    ``det(G) <= GRAM_RTOL G00 G11 G22`` (Hadamard's bound makes this a scale-free rank test
    for a Gram matrix).
    """
    c00 = g[4] * g[8] - g[5] * g[7]
    c01 = g[5] * g[6] - g[3] * g[8]
    c02 = g[3] * g[7] - g[4] * g[6]
    det = g[0] * c00 + g[1] * c01 + g[2] * c02
    if not det > GRAM_RTOL * abs(g[0] * g[4] * g[8]):
        return False, 0.0, 0.0, 0.0
    c10 = g[2] * g[7] - g[1] * g[8]
    c11 = g[0] * g[8] - g[2] * g[6]
    c12 = g[1] * g[6] - g[0] * g[7]
    c20 = g[1] * g[5] - g[2] * g[4]
    c21 = g[2] * g[3] - g[0] * g[5]
    c22 = g[0] * g[4] - g[1] * g[3]
    return (True, (c00 * rhs[0] + c10 * rhs[1] + c20 * rhs[2]) / det,
            (c01 * rhs[0] + c11 * rhs[1] + c21 * rhs[2]) / det,
            (c02 * rhs[0] + c12 * rhs[1] + c22 * rhs[2]) / det)


# ----------------------------------------------------------------------------- eigenvalues
@kernel
def sym3_extreme_eigs(a11, a12, a13, a22, a23, a33, det):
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
