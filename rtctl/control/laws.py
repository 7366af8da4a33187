"""Task-space control laws: synchronized adaptive SMC (the paper), conventional SMC, PD baselines.

Notation: pose ``q = [y, z, beta]``, desired ``q_d``, ``e = q_d - q``, ``edot = qd_dot - qdot``;
``M, C, G`` are the controller's model (``C`` in Christoffel form); gains are per axis
(``diag(...)``) and read from the ``GAIN_*`` slots of :mod:`rtctl.model.layout`. One cycle of the
synchronized adaptive SMC (``CTRL_ASMC``) is, step by step:

1. Tangent angle ``alpha`` of the desired path (``atan2(zd_dot, yd_dot)``, kept while at rest).
2. Synchronisation matrix ``sigma(alpha)``, by ``OPT_SIGMA``:

   * ``SIGMA_PAPER``, eq. (29) as printed::

        [[-sin^2 a,      cos a sin a, 0],
         [-cos a sin a,  cos^2 a,     0],
         [0,             0,           1]]

   * ``SIGMA_PROJECTOR``, the corrected eq. (27): ``[[n n^T, 0], [0, 1]]`` with the unit normal
     ``n = (-sin a, cos a)`` of the path, so that ``sigma e = (e_c n, e_beta)``.

   ``A = I + Gamma sigma`` (30); the contour error is ``e_c = -e_y sin a + e_z cos a`` (26).
3. Coupled error ``e* = A e`` and sliding surface (31) ``s = A edot + Lambda A e``.
4. Switching term ``w_i = k_w,i N_i sw(s_i)`` with ``N_i = ||rho||_2`` (``RHO_NORM2``, as printed)
   or ``|rho_i|`` (``RHO_PER_AXIS``) and ``sw = sgn`` (``SWITCH_SGN``) or ``sat(s / phi)``
   (``SWITCH_SAT``, boundary layer ``phi``).
5. Command, by ``OPT_LAW``:

   * ``LAW_PRINTED``, eq. (35)::

        tau = M (qdd_d + Lambda edot) + C (qd_dot + Lambda e) + G + tau_hat + k s + w

     The closed loop is ``M r_dot + C r = -k A r - w + tau_d - tau_hat`` with
     ``r = edot + Lambda e``: a force-level reaching law (``k`` in N s/m, N m s/rad).
   * ``LAW_REACHING``, the form that enforces the reaching law (33) ``s_dot = -k s - w`` on the
     model (with ``s_dot = A e_ddot + Lambda A edot``, eq. 32)::

        tau = M [qdd_d + A^-1 (Lambda A edot + k s + w)] + C qdot + G + tau_hat

     (``A^-1 Lambda A edot = Lambda edot`` when ``Lambda`` is a multiple of I, as in the paper.)
     ``ST_SINGULAR`` when ``A`` is singular (printed sigma with ``Gamma_y = 1`` at
     ``alpha = pi/2``); the command is then ``G + tau_hat``.
6. State update, after the command (the command uses the state at the start of the cycle):

   * ``rho_dot = k_f rho + s`` (33), integrated exactly over the cycle with ``s`` held
     (zero-order hold): ``rho+ = exp(k_f dt) rho + (exp(k_f dt) - 1) / k_f s`` (``expm1``).
   * ``tau_hat_dot_i = gamma_i A_ii s_i`` (``ADAPT_DIAG``, the paper) or
     ``gamma_i (A^T s)_i`` (``ADAPT_FULL``), forward Euler ``tau_hat+ = tau_hat + dt tau_hat_dot``,
     then clamped to ``|tau_hat_i| <= tau_hat_max_i`` (anti-windup).

Baselines:

* ``CTRL_SMC``, conventional SMC: ``Gamma = 0`` (``A = I``), no adaptation, no ``rho``;
  the printed form with a constant switching gain:
  ``tau = M (qdd_d + Lambda edot) + C (qd_dot + Lambda e) + G + k s + k_sw sw(s)``.
* ``CTRL_PDG``, PD + gravity: ``tau = kp e + kd edot + G``.
* ``CTRL_CTPD``, computed-torque PD: ``tau = M (qdd_d + Kd edot + Kp e) + C qdot + G`` with
  ``Kp = D^-1 kp``, ``Kd = D^-1 kd``, ``D = diag(M(q))``. The error dynamics are decoupled,
  ``e_ddot_i + kd_i / M_ii edot_i + kp_i / M_ii e_i = 0``, and ``kp``, ``kd`` keep the units of
  the PD + gravity baseline (N/m, N s/m; N m/rad, N m s/rad) and its per-axis stiffness and
  damping. (Used directly as 1/s^2 and 1/s, the shared default ``kd = 4000`` would make the
  Y/Z loops ``kd dt = 2`` at 2 kHz: unstable.)

Every function here is a kernel (``@kernel``): arguments params -> state -> inputs ->
workspace -> outputs, no allocation, no exception, an ``ST_*`` status. The array kernels are
adapters over helpers on tuples of floats (``*_t``, returning ``(status, values)``), which the
fused cycle calls directly.
"""

from __future__ import annotations

import math

import numpy as np

from rtctl.model._jit import kernel
from rtctl.model.layout import (
    ADAPT_DIAG, ADAPT_FULL, CTRL_ASMC, CTRL_CTPD, CTRL_PDG, CTRL_SMC, GAIN_ADAPT, GAIN_GAMMA,
    GAIN_K, GAIN_KD, GAIN_KF, GAIN_KP, GAIN_KSW, GAIN_KW, GAIN_LAMBDA, GAIN_PHI, GAIN_SIZE,
    GAIN_TAUHAT_MAX, LAW_PRINTED, LAW_REACHING, OPT_ADAPT, OPT_CONTROLLER, OPT_LAW, OPT_RHO_NORM,
    OPT_SIGMA, OPT_SIZE, OPT_SWITCH, RHO_NORM2, RHO_PER_AXIS, SIGMA_PAPER, SIGMA_PROJECTOR,
    ST_BAD_INPUT, ST_NONFINITE, ST_OK, ST_SINGULAR, SWITCH_SAT, SWITCH_SGN,
)

__all__ = [
    "sync_matrices", "contour_error", "sliding_surface", "switching_term", "solve3",
    "asmc_command", "smc_command", "pd_gravity_command", "computed_torque_command",
    "advance_integrals", "control_law", "options_valid", "control_law_checked",
]

#: scratch length [float64] needed by :func:`control_law`
LAW_WS_MIN = 24


# ----------------------------------------------------------------------------- tuples
# The laws are computed on tuples of floats (3-vectors, row-major 3x3 matrices as 9-tuples,
# the gains as the tuple ``g`` of gain_tuple): no array crosses a call, so the compiled helpers
# inline into the fused cycle without reference counting. The array kernels are adapters.
@kernel(inline="always")
def gain_tuple(gains, o):
    """The GAIN_* vector ``gains[o:o + GAIN_SIZE]`` as a tuple (the ``g`` of the tuple helpers)."""
    return (gains[o], gains[o + 1], gains[o + 2], gains[o + 3], gains[o + 4], gains[o +
            5], gains[o + 6], gains[o + 7], gains[o + 8], gains[o + 9], gains[o + 10],
            gains[o + 11], gains[o + 12], gains[o + 13], gains[o + 14], gains[o + 15],
            gains[o + 16], gains[o + 17], gains[o + 18], gains[o + 19], gains[o + 20],
            gains[o + 21], gains[o + 22], gains[o + 23], gains[o + 24], gains[o + 25],
            gains[o + 26], gains[o + 27], gains[o + 28], gains[o + 29], gains[o + 30],
            gains[o + 31], gains[o + 32], gains[o + 33], gains[o + 34])


assert GAIN_SIZE == 35


@kernel
def _t3(v):
    return (v[0], v[1], v[2])


@kernel
def _t9(m):
    return (m[0, 0], m[0, 1], m[0, 2], m[1, 0], m[1, 1], m[1, 2], m[2, 0], m[2, 1], m[2, 2])


@kernel
def _store3(t, out):
    out[0], out[1], out[2] = t


@kernel
def _store9(t, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = t[3 * i + j]


@kernel
def _dot0(a0, a1, a2, x):
    """``a . x`` summed from 0.0 in index order (the order of a scalar accumulation loop)."""
    return 0.0 + a0 * x[0] + a1 * x[1] + a2 * x[2]


@kernel
def _madd(t, m, x):
    """``t + M x`` for a 9-tuple ``M``."""
    return (t[0] + (m[0] * x[0] + m[1] * x[1] + m[2] * x[2]),
            t[1] + (m[3] * x[0] + m[4] * x[1] + m[5] * x[2]),
            t[2] + (m[6] * x[0] + m[7] * x[1] + m[8] * x[2]))


# ----------------------------------------------------------------------------- building blocks
@kernel
def sigma_matrix(sigma_kind, sa, ca):
    """``(status, sigma)`` (9-tuple) for ``sa, ca = sin, cos(alpha)``; see :func:`sync_matrices`."""
    if sigma_kind == SIGMA_PAPER:
        return ST_OK, (-sa * sa, ca * sa, 0.0, -ca * sa, ca * ca, 0.0, 0.0, 0.0, 1.0)
    if sigma_kind == SIGMA_PROJECTOR:
        return ST_OK, (sa * sa, -ca * sa, 0.0, -ca * sa, ca * ca, 0.0, 0.0, 0.0, 1.0)
    return ST_BAD_INPUT, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


@kernel
def coupling_matrix(g, sig):
    """``A = I + Gamma sigma`` (9-tuple) for the 9-tuple ``sig``."""
    g1, g2, g3 = g[GAIN_GAMMA], g[GAIN_GAMMA + 1], g[GAIN_GAMMA + 2]
    return (g1 * sig[0] + 1.0, g1 * sig[1] + 0.0, g1 * sig[2] + 0.0,
            g2 * sig[3] + 0.0, g2 * sig[4] + 1.0, g2 * sig[5] + 0.0,
            g3 * sig[6] + 0.0, g3 * sig[7] + 0.0, g3 * sig[8] + 1.0)


@kernel
def sync_matrices(gains, sigma_kind, alpha, out_sigma, out_A):
    """Synchronisation matrix ``sigma(alpha)`` and coupling matrix ``A = I + Gamma sigma``.

    Parameters
    ----------
    gains : (GAIN_SIZE,) float64, Gamma at ``GAIN_GAMMA``.
    sigma_kind : int, ``SIGMA_PAPER`` (eq. 29) or ``SIGMA_PROJECTOR`` (``n n^T``).
    alpha : float, tangent angle of the desired path [rad].
    out_sigma, out_A : (3, 3) float64, modified in place.

    Returns
    -------
    int : ST_OK, ST_BAD_INPUT for an unknown ``sigma_kind``, ST_NONFINITE for a bad ``alpha``.
    """
    if not math.isfinite(alpha):
        alpha = 0.0
        st = ST_NONFINITE
    else:
        st = ST_OK
    st_k, sig = sigma_matrix(sigma_kind, math.sin(alpha), math.cos(alpha))
    _store9(sig, out_sigma)
    _store9(coupling_matrix(gain_tuple(gains, 0), sig), out_A)
    return st | st_k


@kernel
def contour_error(e, alpha):
    """Signed contour error ``e_c = -e_y sin(alpha) + e_z cos(alpha)`` [m] (eq. 26)."""
    return -e[0] * math.sin(alpha) + e[1] * math.cos(alpha)


@kernel
def sliding_surface_t(g, A, e, edot):
    """``s = A edot + Lambda A e`` (3-tuple) from tuples (see :func:`sliding_surface`)."""
    lam = GAIN_LAMBDA
    return (_dot0(A[0], A[1], A[2], edot) + g[lam] * _dot0(A[0], A[1], A[2], e),
            _dot0(A[3], A[4], A[5], edot) + g[lam + 1] * _dot0(A[3], A[4], A[5], e),
            _dot0(A[6], A[7], A[8], edot) + g[lam + 2] * _dot0(A[6], A[7], A[8], e))


@kernel
def sliding_surface(gains, A, e, edot, out_s):
    """Sliding surface (31) ``s = A edot + Lambda A e`` into ``out_s`` (3,) [m/s, rad/s]."""
    _store3(sliding_surface_t(gain_tuple(gains, 0), _t9(A), _t3(e), _t3(edot)), out_s)
    return ST_OK


@kernel
def _switch(switch_kind, x, phi):
    """sgn(x) or sat(x / phi)."""
    if switch_kind == SWITCH_SAT:
        v = x / phi
        return 1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@kernel
def switching_term_t(g, switch_kind, rho_kind, rho, s):
    """``(status, w)`` of :func:`switching_term` from tuples."""
    if not ((switch_kind == SWITCH_SGN or switch_kind == SWITCH_SAT)
            and (rho_kind == RHO_NORM2 or rho_kind == RHO_PER_AXIS)):
        return ST_BAD_INPUT, (0.0, 0.0, 0.0)
    norm = math.sqrt(rho[0] * rho[0] + rho[1] * rho[1] + rho[2] * rho[2])
    kw, phi = GAIN_KW, GAIN_PHI
    n1 = norm if rho_kind == RHO_NORM2 else abs(rho[0])
    n2 = norm if rho_kind == RHO_NORM2 else abs(rho[1])
    n3 = norm if rho_kind == RHO_NORM2 else abs(rho[2])
    return ST_OK, (g[kw] * n1 * _switch(switch_kind, s[0], g[phi]),
                   g[kw + 1] * n2 * _switch(switch_kind, s[1], g[phi + 1]),
                   g[kw + 2] * n3 * _switch(switch_kind, s[2], g[phi + 2]))


@kernel
def switching_term(gains, switch_kind, rho_kind, rho, s, out_w):
    """Weighted-integral switching term ``w_i = k_w,i N_i sw(s_i)`` into ``out_w`` (3,).

    ``N_i = ||rho||_2`` (RHO_NORM2) or ``|rho_i|`` (RHO_PER_AXIS); ``sw = sgn`` (SWITCH_SGN) or
    ``sat(s_i / phi_i)`` (SWITCH_SAT). Returns ST_BAD_INPUT for an unknown option (``w = 0``).
    """
    st, w = switching_term_t(gain_tuple(gains, 0), switch_kind, rho_kind, _t3(rho), _t3(s))
    _store3(w, out_w)
    return st


@kernel
def solve3_t(a, b):
    """``(status, x)`` of :func:`solve3` for a 9-tuple ``a`` and a 3-tuple ``b``."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    b0, b1, b2 = b
    scale = max(abs(a00), abs(a01), abs(a02), abs(a10), abs(a11), abs(a12),
                abs(a20), abs(a21), abs(a22))
    tiny = 1e-12 * scale
    # pivot column 0
    if abs(a10) > abs(a00) and abs(a10) >= abs(a20):
        a00, a01, a02, b0, a10, a11, a12, b1 = a10, a11, a12, b1, a00, a01, a02, b0
    elif abs(a20) > abs(a00):
        a00, a01, a02, b0, a20, a21, a22, b2 = a20, a21, a22, b2, a00, a01, a02, b0
    if not abs(a00) > tiny:
        return ST_SINGULAR, (0.0, 0.0, 0.0)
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
        return ST_SINGULAR, (0.0, 0.0, 0.0)
    f = a21 / a11
    a22 -= f * a12
    b2 -= f * b1
    if not abs(a22) > tiny:
        return ST_SINGULAR, (0.0, 0.0, 0.0)
    x2 = b2 / a22
    x1 = (b1 - a12 * x2) / a11
    return ST_OK, ((b0 - a01 * x1 - a02 * x2) / a00, x1, x2)


@kernel
def solve3(A, b, out_x):
    """Solve the 3x3 system ``A x = b`` by Gaussian elimination with partial pivoting.

    ``A`` (3, 3) and ``b`` (3,) are not modified. Returns ST_OK, or ST_SINGULAR (``out_x = 0``)
    when a pivot is below ``1e-12`` times the largest entry of ``A``.
    """
    st, x = solve3_t(_t9(A), _t3(b))
    _store3(x, out_x)
    return st


# ----------------------------------------------------------------------------- commands
@kernel
def asmc_command_t(g, law_kind, tau_hat, qd_dot, qd_ddot, e, edot, qdot, M, C, G, A, s,
                w):
    """``(status, tau)`` of :func:`asmc_command` from tuples."""
    lam, k = GAIN_LAMBDA, GAIN_K
    if law_kind == LAW_PRINTED:
        v = (qd_ddot[0] + g[lam] * edot[0], qd_ddot[1] + g[lam + 1] * edot[1],
             qd_ddot[2] + g[lam + 2] * edot[2])
        x = (qd_dot[0] + g[lam] * e[0], qd_dot[1] + g[lam + 1] * e[1],
             qd_dot[2] + g[lam + 2] * e[2])
        tau = (G[0] + tau_hat[0] + g[k] * s[0] + w[0],
               G[1] + tau_hat[1] + g[k + 1] * s[1] + w[1],
               G[2] + tau_hat[2] + g[k + 2] * s[2] + w[2])
        return ST_OK, _madd(_madd(tau, M, v), C, x)
    if law_kind == LAW_REACHING:
        tau = (G[0] + tau_hat[0], G[1] + tau_hat[1], G[2] + tau_hat[2])
        rhs = (g[lam] * (A[0] * edot[0] + A[1] * edot[1] + A[2] * edot[2])
               + g[k] * s[0] + w[0],
               g[lam + 1] * (A[3] * edot[0] + A[4] * edot[1] + A[5] * edot[2])
               + g[k + 1] * s[1] + w[1],
               g[lam + 2] * (A[6] * edot[0] + A[7] * edot[1] + A[8] * edot[2])
               + g[k + 2] * s[2] + w[2])
        st, x = solve3_t(A, rhs)
        if st != ST_OK:
            return st, tau
        v = (qd_ddot[0] + x[0], qd_ddot[1] + x[1], qd_ddot[2] + x[2])
        return ST_OK, _madd(_madd(tau, M, v), C, qdot)
    return ST_BAD_INPUT, G


@kernel
def asmc_command(gains, law_kind, tau_hat, qd_dot, qd_ddot, e, edot, qdot, M, C, G, A, s, w,
                 ws, out_tau):
    """Synchronized adaptive SMC command ``tau`` (3,) [N, N, N m] (module docstring, step 5).

    ``w`` (3,) is the switching term of :func:`switching_term`; ``ws`` (>= 9,) scratch.
    Returns ST_OK, ST_SINGULAR (reaching form, ``A`` singular: ``tau = G + tau_hat``) or
    ST_BAD_INPUT (unknown ``law_kind``: ``tau = G``).
    """
    st, tau = asmc_command_t(gain_tuple(gains, 0), law_kind, _t3(tau_hat), _t3(qd_dot),
                             _t3(qd_ddot), _t3(e), _t3(edot), _t3(qdot), _t9(M), _t9(C),
                             _t3(G), _t9(A), _t3(s), _t3(w))
    _store3(tau, out_tau)
    return st


@kernel
def smc_command_t(g, switch_kind, qd_dot, qd_ddot, e, edot, M, C, G, s):
    """``tau`` of :func:`smc_command` from tuples."""
    lam, k, ksw, phi = GAIN_LAMBDA, GAIN_K, GAIN_KSW, GAIN_PHI
    v = (qd_ddot[0] + g[lam] * edot[0], qd_ddot[1] + g[lam + 1] * edot[1],
         qd_ddot[2] + g[lam + 2] * edot[2])
    x = (qd_dot[0] + g[lam] * e[0], qd_dot[1] + g[lam + 1] * e[1],
         qd_dot[2] + g[lam + 2] * e[2])
    tau = (G[0] + g[k] * s[0] + g[ksw] * _switch(switch_kind, s[0], g[phi]),
           G[1] + g[k + 1] * s[1]
           + g[ksw + 1] * _switch(switch_kind, s[1], g[phi + 1]),
           G[2] + g[k + 2] * s[2]
           + g[ksw + 2] * _switch(switch_kind, s[2], g[phi + 2]))
    return _madd(_madd(tau, M, v), C, x)


@kernel
def smc_command(gains, switch_kind, qd_dot, qd_ddot, e, edot, M, C, G, s, ws, out_tau):
    """Conventional SMC (``A = I``): ``M (qdd_d + Lambda edot) + C (qd_dot + Lambda e) + G + k s
    + k_sw sw(s)`` into ``out_tau`` (3,). ``ws`` (>= 6,) scratch. Returns ST_OK."""
    _store3(smc_command_t(gain_tuple(gains, 0), switch_kind, _t3(qd_dot), _t3(qd_ddot), _t3(e),
                          _t3(edot), _t9(M), _t9(C), _t3(G), _t3(s)), out_tau)
    return ST_OK


@kernel
def pd_gravity_command_t(g, e, edot, G):
    """``tau`` of :func:`pd_gravity_command` from tuples."""
    kp, kd = GAIN_KP, GAIN_KD
    return (g[kp] * e[0] + g[kd] * edot[0] + G[0],
            g[kp + 1] * e[1] + g[kd + 1] * edot[1] + G[1],
            g[kp + 2] * e[2] + g[kd + 2] * edot[2] + G[2])


@kernel
def pd_gravity_command(gains, e, edot, G, out_tau):
    """PD + gravity ``tau = kp e + kd edot + G`` into ``out_tau`` (3,). Returns ST_OK."""
    _store3(pd_gravity_command_t(gain_tuple(gains, 0), _t3(e), _t3(edot), _t3(G)), out_tau)
    return ST_OK


@kernel
def computed_torque_command_t(g, qd_ddot, e, edot, qdot, M, C, G):
    """``(status, tau)`` of :func:`computed_torque_command` from tuples (``tau = G`` when a
    diagonal entry of M is not positive)."""
    if not (M[0] > 0.0 and M[4] > 0.0 and M[8] > 0.0):
        return ST_SINGULAR, G
    kp, kd = GAIN_KP, GAIN_KD
    v = (qd_ddot[0] + (g[kd] * edot[0] + g[kp] * e[0]) / M[0],
         qd_ddot[1] + (g[kd + 1] * edot[1] + g[kp + 1] * e[1]) / M[4],
         qd_ddot[2] + (g[kd + 2] * edot[2] + g[kp + 2] * e[2]) / M[8])
    return ST_OK, _madd(_madd(G, M, v), C, qdot)


@kernel
def computed_torque_command(gains, qd_ddot, e, edot, qdot, M, C, G, ws, out_tau):
    """Computed-torque PD ``tau = M (qdd_d + D^-1 (kd edot + kp e)) + C qdot + G``, ``D = diag(M)``.

    Into ``out_tau`` (3,); ``ws`` (>= 3,) scratch. Returns ST_OK, or ST_SINGULAR when a
    diagonal entry of ``M`` is not positive (``tau = G`` up to that axis).
    """
    for i in range(3):
        if not M[i, i] > 0.0:
            for j in range(i + 1):
                out_tau[j] = G[j]
            return ST_SINGULAR
    _, tau = computed_torque_command_t(gain_tuple(gains, 0), _t3(qd_ddot), _t3(e), _t3(edot),
                                       _t3(qdot), _t9(M), _t9(C), _t3(G))
    _store3(tau, out_tau)
    return ST_OK


# ----------------------------------------------------------------------------- state update
@kernel
def _advance_axis(g, i, ok, rho_i, th_i, dt, s_i, drive):
    """One axis of :func:`advance_integrals_t`: ``(rho_i, tau_hat_i)`` after the cycle."""
    kf = g[GAIN_KF + i]
    if kf != 0.0:
        phi = math.exp(kf * dt)
        rho_i = phi * rho_i + math.expm1(kf * dt) / kf * s_i
    else:
        rho_i = rho_i + dt * s_i
    if not ok:
        return rho_i, th_i
    th = th_i + dt * g[GAIN_ADAPT + i] * drive
    lim = g[GAIN_TAUHAT_MAX + i]
    return rho_i, (lim if th > lim else (-lim if th < -lim else th))


@kernel
def advance_integrals_t(g, adapt_kind, rho, tau_hat, dt, A, s):
    """``(status, rho, tau_hat)`` after one cycle (:func:`advance_integrals`) from tuples."""
    ok = adapt_kind == ADAPT_DIAG or adapt_kind == ADAPT_FULL
    if adapt_kind == ADAPT_DIAG:
        d = (A[0] * s[0], A[4] * s[1], A[8] * s[2])
    else:
        d = (A[0] * s[0] + A[3] * s[1] + A[6] * s[2], A[1] * s[0] + A[4] * s[1] + A[7] * s[2],
             A[2] * s[0] + A[5] * s[1] + A[8] * s[2])
    r1, t1 = _advance_axis(g, 0, ok, rho[0], tau_hat[0], dt, s[0], d[0])
    r2, t2 = _advance_axis(g, 1, ok, rho[1], tau_hat[1], dt, s[1], d[1])
    r3, t3 = _advance_axis(g, 2, ok, rho[2], tau_hat[2], dt, s[2], d[2])
    return (ST_OK if ok else ST_BAD_INPUT), (r1, r2, r3), (t1, t2, t3)


@kernel
def advance_integrals(gains, adapt_kind, rho, tau_hat, dt, A, s):
    """Advance ``rho`` and ``tau_hat`` (3,) in place over one cycle of ``dt`` [s] (step 6).

    ``rho`` is integrated exactly for the linear leak with ``s`` held; ``tau_hat`` by forward
    Euler and clamped to ``tau_hat_max``. Returns ST_OK or ST_BAD_INPUT (unknown
    ``adapt_kind``: ``tau_hat`` unchanged).
    """
    st, r, th = advance_integrals_t(gain_tuple(gains, 0), adapt_kind, _t3(rho), _t3(tau_hat), dt,
                                    _t9(A), _t3(s))
    _store3(r, rho)
    _store3(th, tau_hat)
    return st


# ----------------------------------------------------------------------------- dispatch
@kernel(inline="always")
def options_valid(opts):
    """ST_OK when every option slot read by the laws holds a known value, else ST_BAD_INPUT."""
    c = opts[OPT_CONTROLLER]
    if not (c == CTRL_ASMC or c == CTRL_SMC or c == CTRL_PDG or c == CTRL_CTPD):
        return ST_BAD_INPUT
    if not (opts[OPT_LAW] == LAW_PRINTED or opts[OPT_LAW] == LAW_REACHING):
        return ST_BAD_INPUT
    if not (opts[OPT_SIGMA] == SIGMA_PAPER or opts[OPT_SIGMA] == SIGMA_PROJECTOR):
        return ST_BAD_INPUT
    if not (opts[OPT_SWITCH] == SWITCH_SGN or opts[OPT_SWITCH] == SWITCH_SAT):
        return ST_BAD_INPUT
    if not (opts[OPT_RHO_NORM] == RHO_NORM2 or opts[OPT_RHO_NORM] == RHO_PER_AXIS):
        return ST_BAD_INPUT
    if not (opts[OPT_ADAPT] == ADAPT_DIAG or opts[OPT_ADAPT] == ADAPT_FULL):
        return ST_BAD_INPUT
    return ST_OK


@kernel
def control_law_t(g, ctrl, law_kind, sigma_kind, switch_kind, rho_kind, rho, tau_hat, qd, qd_dot,
              qd_ddot, q, qdot, alpha, sa, ca, M, C, G):
    """:func:`control_law` on tuples, for options that passed :func:`options_valid`.

    ``g[GAIN_*]``; vectors are 3-tuples, ``M`` and ``C`` row-major 9-tuples;
    ``sa, ca = sin(alpha), cos(alpha)``. Returns ``(status, A, e, s, tau)`` (``A`` a 9-tuple).
    """
    e = (qd[0] - q[0], qd[1] - q[1], qd[2] - q[2])
    edot = (qd_dot[0] - qdot[0], qd_dot[1] - qdot[1], qd_dot[2] - qdot[2])
    st = ST_OK
    if ctrl == CTRL_ASMC:
        if not math.isfinite(alpha):       # sync_matrices: alpha taken as 0 (sin 0, cos 1)
            st, sa, ca = ST_NONFINITE, 0.0, 1.0
        st_k, sig = sigma_matrix(sigma_kind, sa, ca)
        st |= st_k
        A = coupling_matrix(g, sig)
    else:
        A = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    s = sliding_surface_t(g, A, e, edot)
    if ctrl == CTRL_ASMC:
        st_w, w = switching_term_t(g, switch_kind, rho_kind, rho, s)
        st_t, tau = asmc_command_t(g, law_kind, tau_hat, qd_dot, qd_ddot, e, edot, qdot, M, C,
                                   G, A, s, w)
        st |= st_w | st_t
    elif ctrl == CTRL_SMC:
        tau = smc_command_t(g, switch_kind, qd_dot, qd_ddot, e, edot, M, C, G, s)
    elif ctrl == CTRL_PDG:
        tau = pd_gravity_command_t(g, e, edot, G)
    else:
        st_t, tau = computed_torque_command_t(g, qd_ddot, e, edot, qdot, M, C, G)
        st |= st_t
    if not (math.isfinite(tau[0]) and math.isfinite(tau[1]) and math.isfinite(tau[2])):
        st |= ST_NONFINITE
    return st, A, e, s, tau


@kernel
def control_law(gains, opts, rho, tau_hat, qd, qd_dot, qd_ddot, q, qdot, alpha, M, C, G, ws,
                out_A, out_e, out_s, out_tau):
    """The command of the controller selected by ``opts[OPT_CONTROLLER]`` (module docstring).

    Parameters
    ----------
    gains : (GAIN_SIZE,) float64; opts : (OPT_SIZE,) int64.
    rho, tau_hat : (3,) float64, controller state (read only here; see :func:`advance_integrals`).
    qd, qd_dot, qd_ddot : (3,) float64, desired pose, velocity, acceleration.
    q, qdot : (3,) float64, measured pose and estimated velocity.
    alpha : float, tangent angle [rad].
    M, C : (3, 3) float64; G : (3,) float64, the controller's model at ``(q, qdot)``.
    ws : (>= LAW_WS_MIN,) float64 scratch (unused at present, kept for the contract).
    out_A : (3, 3) float64, ``I + Gamma sigma`` (``I`` for the baselines), modified in place.
    out_e, out_s, out_tau : (3,) float64, tracking error ``q_d - q``, sliding surface, command
        [N, N, N m], modified in place.

    Returns
    -------
    int : OR of ST_* (ST_BAD_INPUT for an unknown option, ST_SINGULAR, ST_NONFINITE).
    """
    st = options_valid(opts)
    for i in range(3):
        out_e[i] = qd[i] - q[i]
        out_tau[i] = G[i]
    if st != ST_OK:
        return st
    st, A, e, s, tau = control_law_t(
        gain_tuple(gains, 0), opts[OPT_CONTROLLER], opts[OPT_LAW], opts[OPT_SIGMA],
        opts[OPT_SWITCH], opts[OPT_RHO_NORM], _t3(rho), _t3(tau_hat), _t3(qd), _t3(qd_dot),
        _t3(qd_ddot), _t3(q), _t3(qdot), alpha, math.sin(alpha), math.cos(alpha), _t9(M), _t9(C),
        _t3(G))
    _store9(A, out_A)
    _store3(e, out_e)
    _store3(s, out_s)
    _store3(tau, out_tau)
    return st


# ----------------------------------------------------------------------------- Python wrapper
def _vec3(name, value):
    arr = np.ascontiguousarray(value, dtype=np.float64)
    if arr.shape != (3,):
        raise ValueError(f"{name} = {value!r}: expected a length-3 vector [y, z, beta]")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} = {arr.tolist()}: every entry must be finite")
    return arr


def _mat3(name, value):
    arr = np.ascontiguousarray(value, dtype=np.float64)
    if arr.shape != (3, 3):
        raise ValueError(f"{name}: shape {arr.shape}, expected (3, 3)")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: every entry must be finite")
    return arr


def control_law_checked(gains, opts, qd, qd_dot, qd_ddot, q, qdot, alpha, M, C, G,
                        rho=(0.0, 0.0, 0.0), tau_hat=(0.0, 0.0, 0.0), dt=None):
    """Validated, allocating front end of :func:`control_law` for scripts and notebooks.

    Parameters
    ----------
    gains : (GAIN_SIZE,) array_like; opts : (OPT_SIZE,) array_like of int.
    qd, qd_dot, qd_ddot, q, qdot : (3,) array_like [m, m, rad] and derivatives.
    alpha : float [rad]; M, C : (3, 3); G : (3,) [N, N, N m].
    rho, tau_hat : (3,) controller state before the cycle.
    dt : float [s] or None. When given, also returns the state after one cycle.

    Returns
    -------
    dict with ``tau``, ``e``, ``s``, ``A``, ``status`` and, when ``dt`` is given, ``rho`` and
    ``tau_hat`` after the cycle (only the adaptive SMC changes them).

    Raises
    ------
    ValueError naming the argument, its value and what is allowed.
    """
    gains = np.ascontiguousarray(gains, dtype=np.float64)
    if gains.shape != (GAIN_SIZE,) or not np.all(np.isfinite(gains)):
        raise ValueError(f"gains: shape {gains.shape}, expected ({GAIN_SIZE},) finite values")
    opts = np.ascontiguousarray(opts, dtype=np.int64)
    if opts.shape != (OPT_SIZE,):
        raise ValueError(f"opts: shape {opts.shape}, expected ({OPT_SIZE},)")
    if options_valid(opts) != ST_OK:
        raise ValueError(f"opts = {opts.tolist()}: an option value is out of range "
                         "(see the CTRL_*, LAW_*, SIGMA_*, SWITCH_*, RHO_*, ADAPT_* constants)")
    vecs = {n: _vec3(n, v) for n, v in dict(qd=qd, qd_dot=qd_dot, qd_ddot=qd_ddot, q=q,
                                             qdot=qdot, G=G, rho=rho, tau_hat=tau_hat).items()}
    M, C = _mat3("M", M), _mat3("C", C)
    if not math.isfinite(alpha):
        raise ValueError(f"alpha = {alpha!r}: must be a finite angle [rad]")
    if dt is not None and not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt = {dt!r}: must be > 0 [s]")
    ws = np.zeros(LAW_WS_MIN)
    A, e, s, tau = np.zeros((3, 3)), np.zeros(3), np.zeros(3), np.zeros(3)
    st = control_law(gains, opts, vecs["rho"], vecs["tau_hat"], vecs["qd"], vecs["qd_dot"],
                     vecs["qd_ddot"], vecs["q"], vecs["qdot"], float(alpha), M, C, vecs["G"], ws,
                     A, e, s, tau)
    result = dict(tau=tau, e=e, s=s, A=A, status=int(st))
    if dt is not None:
        rho1, th1 = vecs["rho"].copy(), vecs["tau_hat"].copy()
        if opts[OPT_CONTROLLER] == CTRL_ASMC:
            advance_integrals(gains, opts[OPT_ADAPT], rho1, th1, float(dt), A, s)
        result.update(rho=rho1, tau_hat=th1)
    return result
