"""Task-space control laws: synchronized adaptive SMC (the paper), conventional SMC, PD baselines.

Notation: pose ``q = [y, z, beta]``, desired ``q_d``, ``e = q_d - q``, ``edot = qd_dot - qdot``;
``M, C, G`` are the controller's model (``C`` in Christoffel form); gains are per axis
(``diag(...)``) and read from the ``GAIN_*`` slots of :mod:`rtctl.layout`. One cycle of the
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
workspace -> outputs, no allocation, no exception, an ``ST_*`` status.
"""

from __future__ import annotations

import math

import numpy as np

from rtctl._jit import kernel
from rtctl.layout import (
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


# ----------------------------------------------------------------------------- building blocks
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
    sa = math.sin(alpha)
    ca = math.cos(alpha)
    for i in range(3):
        for j in range(3):
            out_sigma[i, j] = 0.0
    out_sigma[2, 2] = 1.0
    if sigma_kind == SIGMA_PAPER:
        out_sigma[0, 0] = -sa * sa
        out_sigma[0, 1] = ca * sa
        out_sigma[1, 0] = -ca * sa
        out_sigma[1, 1] = ca * ca
    elif sigma_kind == SIGMA_PROJECTOR:
        out_sigma[0, 0] = sa * sa
        out_sigma[0, 1] = -ca * sa
        out_sigma[1, 0] = -ca * sa
        out_sigma[1, 1] = ca * ca
    else:
        st |= ST_BAD_INPUT
    for i in range(3):
        g = gains[GAIN_GAMMA + i]
        for j in range(3):
            out_A[i, j] = g * out_sigma[i, j] + (1.0 if i == j else 0.0)
    return st


@kernel
def contour_error(e, alpha):
    """Signed contour error ``e_c = -e_y sin(alpha) + e_z cos(alpha)`` [m] (eq. 26)."""
    return -e[0] * math.sin(alpha) + e[1] * math.cos(alpha)


@kernel
def sliding_surface(gains, A, e, edot, out_s):
    """Sliding surface (31) ``s = A edot + Lambda A e`` into ``out_s`` (3,) [m/s, rad/s]."""
    for i in range(3):
        ae = 0.0
        aed = 0.0
        for j in range(3):
            ae += A[i, j] * e[j]
            aed += A[i, j] * edot[j]
        out_s[i] = aed + gains[GAIN_LAMBDA + i] * ae
    return ST_OK


@kernel
def switching_term(gains, switch_kind, rho_kind, rho, s, out_w):
    """Weighted-integral switching term ``w_i = k_w,i N_i sw(s_i)`` into ``out_w`` (3,).

    ``N_i = ||rho||_2`` (RHO_NORM2) or ``|rho_i|`` (RHO_PER_AXIS); ``sw = sgn`` (SWITCH_SGN) or
    ``sat(s_i / phi_i)`` (SWITCH_SAT). Returns ST_BAD_INPUT for an unknown option (``w = 0``).
    """
    st = ST_OK
    if not (switch_kind == SWITCH_SGN or switch_kind == SWITCH_SAT):
        st |= ST_BAD_INPUT
    if not (rho_kind == RHO_NORM2 or rho_kind == RHO_PER_AXIS):
        st |= ST_BAD_INPUT
    norm = math.sqrt(rho[0] * rho[0] + rho[1] * rho[1] + rho[2] * rho[2])
    for i in range(3):
        if st != ST_OK:
            out_w[i] = 0.0
            continue
        mag = norm if rho_kind == RHO_NORM2 else abs(rho[i])
        out_w[i] = gains[GAIN_KW + i] * mag * _switch(switch_kind, s[i], gains[GAIN_PHI + i])
    return st


@kernel
def _switch(switch_kind, x, phi):
    """sgn(x) or sat(x / phi)."""
    if switch_kind == SWITCH_SAT:
        v = x / phi
        return 1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@kernel
def solve3(A, b, out_x):
    """Solve the 3x3 system ``A x = b`` by Gaussian elimination with partial pivoting.

    ``A`` (3, 3) and ``b`` (3,) are not modified. Returns ST_OK, or ST_SINGULAR (``out_x = 0``)
    when a pivot is below ``1e-12`` times the largest entry of ``A``.
    """
    a00, a01, a02, a10, a11, a12 = A[0, 0], A[0, 1], A[0, 2], A[1, 0], A[1, 1], A[1, 2]
    a20, a21, a22 = A[2, 0], A[2, 1], A[2, 2]
    b0, b1, b2 = b[0], b[1], b[2]
    scale = max(abs(a00), abs(a01), abs(a02), abs(a10), abs(a11), abs(a12),
                abs(a20), abs(a21), abs(a22))
    tiny = 1e-12 * scale
    # pivot column 0
    if abs(a10) > abs(a00) and abs(a10) >= abs(a20):
        a00, a01, a02, b0, a10, a11, a12, b1 = a10, a11, a12, b1, a00, a01, a02, b0
    elif abs(a20) > abs(a00):
        a00, a01, a02, b0, a20, a21, a22, b2 = a20, a21, a22, b2, a00, a01, a02, b0
    if not abs(a00) > tiny:
        out_x[0] = out_x[1] = out_x[2] = 0.0
        return ST_SINGULAR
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
        out_x[0] = out_x[1] = out_x[2] = 0.0
        return ST_SINGULAR
    f = a21 / a11
    a22 -= f * a12
    b2 -= f * b1
    if not abs(a22) > tiny:
        out_x[0] = out_x[1] = out_x[2] = 0.0
        return ST_SINGULAR
    x2 = b2 / a22
    x1 = (b1 - a12 * x2) / a11
    out_x[0] = (b0 - a01 * x1 - a02 * x2) / a00
    out_x[1] = x1
    out_x[2] = x2
    return ST_OK


@kernel
def _matvec_add(M, x, out):
    """``out += M x`` for (3, 3) M."""
    for i in range(3):
        out[i] += M[i, 0] * x[0] + M[i, 1] * x[1] + M[i, 2] * x[2]


# ----------------------------------------------------------------------------- commands
@kernel
def asmc_command(gains, law_kind, tau_hat, qd_dot, qd_ddot, e, edot, qdot, M, C, G, A, s, w,
                 ws, out_tau):
    """Synchronized adaptive SMC command ``tau`` (3,) [N, N, N m] (module docstring, step 5).

    ``w`` (3,) is the switching term of :func:`switching_term`; ``ws`` (>= 9,) scratch.
    Returns ST_OK, ST_SINGULAR (reaching form, ``A`` singular: ``tau = G + tau_hat``) or
    ST_BAD_INPUT (unknown ``law_kind``: ``tau = G``).
    """
    v = ws[0:3]
    x = ws[3:6]
    rhs = ws[6:9]
    st = ST_OK
    if law_kind == LAW_PRINTED:
        for i in range(3):
            lam = gains[GAIN_LAMBDA + i]
            v[i] = qd_ddot[i] + lam * edot[i]
            x[i] = qd_dot[i] + lam * e[i]
            out_tau[i] = G[i] + tau_hat[i] + gains[GAIN_K + i] * s[i] + w[i]
        _matvec_add(M, v, out_tau)
        _matvec_add(C, x, out_tau)
    elif law_kind == LAW_REACHING:
        for i in range(3):
            ae = A[i, 0] * edot[0] + A[i, 1] * edot[1] + A[i, 2] * edot[2]
            rhs[i] = gains[GAIN_LAMBDA + i] * ae + gains[GAIN_K + i] * s[i] + w[i]
            out_tau[i] = G[i] + tau_hat[i]
        st = solve3(A, rhs, x)
        if st != ST_OK:
            return st
        for i in range(3):
            v[i] = qd_ddot[i] + x[i]
        _matvec_add(M, v, out_tau)
        _matvec_add(C, qdot, out_tau)
    else:
        for i in range(3):
            out_tau[i] = G[i]
        st = ST_BAD_INPUT
    return st


@kernel
def smc_command(gains, switch_kind, qd_dot, qd_ddot, e, edot, M, C, G, s, ws, out_tau):
    """Conventional SMC (``A = I``): ``M (qdd_d + Lambda edot) + C (qd_dot + Lambda e) + G + k s
    + k_sw sw(s)`` into ``out_tau`` (3,). ``ws`` (>= 6,) scratch. Returns ST_OK."""
    v = ws[0:3]
    x = ws[3:6]
    for i in range(3):
        lam = gains[GAIN_LAMBDA + i]
        v[i] = qd_ddot[i] + lam * edot[i]
        x[i] = qd_dot[i] + lam * e[i]
        out_tau[i] = (G[i] + gains[GAIN_K + i] * s[i]
                      + gains[GAIN_KSW + i] * _switch(switch_kind, s[i], gains[GAIN_PHI + i]))
    _matvec_add(M, v, out_tau)
    _matvec_add(C, x, out_tau)
    return ST_OK


@kernel
def pd_gravity_command(gains, e, edot, G, out_tau):
    """PD + gravity ``tau = kp e + kd edot + G`` into ``out_tau`` (3,). Returns ST_OK."""
    for i in range(3):
        out_tau[i] = gains[GAIN_KP + i] * e[i] + gains[GAIN_KD + i] * edot[i] + G[i]
    return ST_OK


@kernel
def computed_torque_command(gains, qd_ddot, e, edot, qdot, M, C, G, ws, out_tau):
    """Computed-torque PD ``tau = M (qdd_d + D^-1 (kd edot + kp e)) + C qdot + G``, ``D = diag(M)``.

    Into ``out_tau`` (3,); ``ws`` (>= 3,) scratch. Returns ST_OK, or ST_SINGULAR when a
    diagonal entry of ``M`` is not positive (``tau = G``).
    """
    v = ws[0:3]
    for i in range(3):
        out_tau[i] = G[i]
        if not M[i, i] > 0.0:
            return ST_SINGULAR
    for i in range(3):
        v[i] = qd_ddot[i] + (gains[GAIN_KD + i] * edot[i] + gains[GAIN_KP + i] * e[i]) / M[i, i]
    _matvec_add(M, v, out_tau)
    _matvec_add(C, qdot, out_tau)
    return ST_OK


# ----------------------------------------------------------------------------- state update
@kernel
def advance_integrals(gains, adapt_kind, rho, tau_hat, dt, A, s):
    """Advance ``rho`` and ``tau_hat`` (3,) in place over one cycle of ``dt`` [s] (step 6).

    ``rho`` is integrated exactly for the linear leak with ``s`` held; ``tau_hat`` by forward
    Euler and clamped to ``tau_hat_max``. Returns ST_OK or ST_BAD_INPUT (unknown
    ``adapt_kind``: ``tau_hat`` unchanged).
    """
    st = ST_OK
    if not (adapt_kind == ADAPT_DIAG or adapt_kind == ADAPT_FULL):
        st = ST_BAD_INPUT
    for i in range(3):
        kf = gains[GAIN_KF + i]
        if kf != 0.0:
            phi = math.exp(kf * dt)
            rho[i] = phi * rho[i] + math.expm1(kf * dt) / kf * s[i]
        else:
            rho[i] = rho[i] + dt * s[i]
        if st != ST_OK:
            continue
        if adapt_kind == ADAPT_DIAG:
            drive = A[i, i] * s[i]
        else:
            drive = A[0, i] * s[0] + A[1, i] * s[1] + A[2, i] * s[2]
        th = tau_hat[i] + dt * gains[GAIN_ADAPT + i] * drive
        lim = gains[GAIN_TAUHAT_MAX + i]
        tau_hat[i] = lim if th > lim else (-lim if th < -lim else th)
    return st


# ----------------------------------------------------------------------------- dispatch
@kernel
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
    ws : (>= LAW_WS_MIN,) float64 scratch.
    out_A : (3, 3) float64, ``I + Gamma sigma`` (``I`` for the baselines), modified in place.
    out_e, out_s, out_tau : (3,) float64, tracking error ``q_d - q``, sliding surface, command
        [N, N, N m], modified in place.

    Returns
    -------
    int : OR of ST_* (ST_BAD_INPUT for an unknown option, ST_SINGULAR, ST_NONFINITE).
    """
    st = options_valid(opts)
    edot = ws[0:3]
    w = ws[3:6]
    sig = ws[6:15].reshape((3, 3))
    sub = ws[15:24]
    for i in range(3):
        out_e[i] = qd[i] - q[i]
        edot[i] = qd_dot[i] - qdot[i]
        out_tau[i] = G[i]
    if st != ST_OK:
        return st
    ctrl = opts[OPT_CONTROLLER]
    if ctrl == CTRL_ASMC:
        st |= sync_matrices(gains, opts[OPT_SIGMA], alpha, sig, out_A)
    else:
        for i in range(3):
            for j in range(3):
                out_A[i, j] = 1.0 if i == j else 0.0
    sliding_surface(gains, out_A, out_e, edot, out_s)
    if ctrl == CTRL_ASMC:
        st |= switching_term(gains, opts[OPT_SWITCH], opts[OPT_RHO_NORM], rho, out_s, w)
        st |= asmc_command(gains, opts[OPT_LAW], tau_hat, qd_dot, qd_ddot, out_e, edot, qdot,
                           M, C, G, out_A, out_s, w, sub, out_tau)
    elif ctrl == CTRL_SMC:
        st |= smc_command(gains, opts[OPT_SWITCH], qd_dot, qd_ddot, out_e, edot, M, C, G, out_s,
                          sub, out_tau)
    elif ctrl == CTRL_PDG:
        st |= pd_gravity_command(gains, out_e, edot, G, out_tau)
    else:
        st |= computed_torque_command(gains, qd_ddot, out_e, edot, qdot, M, C, G, sub, out_tau)
    for i in range(3):
        if not math.isfinite(out_tau[i]):
            st |= ST_NONFINITE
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
