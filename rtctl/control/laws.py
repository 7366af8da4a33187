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
adapters over helpers on tuples of floats (``*_t``, returning ``(status, values)``; the gains
as the named tuple :data:`rtctl.control.sliding.Gains`), which the fused cycle calls directly.
Steps 1-4 (gains, sigma, A, contour error, s, w) are :mod:`rtctl.control.sliding`.
"""

from __future__ import annotations

import math

import numpy as np

from rtctl.model._jit import kernel
from rtctl.control.sliding import (  # noqa: F401  (re-exported: the laws' building blocks)
    Gains, contour_error, contour_error_t, coupling_matrix, gains_of, sigma_matrix,
    sliding_surface_t, switch_value, switching_term, switching_term_t, sync_matrices,
)
from rtctl.model.linalg3 import IDENTITY9, madd, mv, solve_lu3, store3, store_rows, t3, t9
from rtctl.model.layout import (
    ADAPT_DIAG, ADAPT_FULL, CTRL_ASMC, CTRL_CTPD, CTRL_PDG, CTRL_SMC, GAIN_SIZE, LAW_PRINTED,
    LAW_REACHING, OPT_ADAPT, OPT_CONTROLLER, OPT_LAW, OPT_RHO_NORM, OPT_SIGMA, OPT_SIZE,
    OPT_SWITCH, RHO_NORM2, RHO_PER_AXIS, SIGMA_PAPER, SIGMA_PROJECTOR, ST_BAD_INPUT,
    ST_NONFINITE, ST_OK, ST_SINGULAR, SWITCH_SAT, SWITCH_SGN,
)

__all__ = [
    "Gains", "gains_of", "sync_matrices", "contour_error", "contour_error_t", "switching_term",
    "advance_integrals", "control_law", "options_valid", "control_law_checked",
]

#: scratch length [float64] needed by :func:`control_law`
LAW_WS_MIN = 24


# ----------------------------------------------------------------------------- commands
@kernel
def _printed_terms(g, qd_dot, qd_ddot, e, edot):
    """``(qdd_d + Lambda edot, qd_dot + Lambda e)`` of the printed forms (35) and the SMC."""
    lam = g.lam
    return ((qd_ddot[0] + lam[0] * edot[0], qd_ddot[1] + lam[1] * edot[1],
             qd_ddot[2] + lam[2] * edot[2]),
            (qd_dot[0] + lam[0] * e[0], qd_dot[1] + lam[1] * e[1], qd_dot[2] + lam[2] * e[2]))


@kernel
def asmc_command_t(g, law_kind, tau_hat, qd_dot, qd_ddot, e, edot, qdot, M, C, G, A, s,
                   w):
    """``(status, tau)`` [N, N, N m] of the synchronized adaptive SMC (module docstring, step
    5); ``w`` is the switching term of :func:`switching_term_t`. ST_SINGULAR (reaching form,
    ``A`` singular: ``tau = G + tau_hat``) or ST_BAD_INPUT (unknown ``law_kind``: ``tau = G``).
    """
    k = g.k
    if law_kind == LAW_PRINTED:
        v, x = _printed_terms(g, qd_dot, qd_ddot, e, edot)
        tau = (G[0] + tau_hat[0] + k[0] * s[0] + w[0],
               G[1] + tau_hat[1] + k[1] * s[1] + w[1],
               G[2] + tau_hat[2] + k[2] * s[2] + w[2])
        return ST_OK, madd(madd(tau, M, v), C, x)
    if law_kind == LAW_REACHING:
        lam = g.lam
        tau = (G[0] + tau_hat[0], G[1] + tau_hat[1], G[2] + tau_hat[2])
        ae = mv(A, edot)
        rhs = (lam[0] * ae[0] + k[0] * s[0] + w[0], lam[1] * ae[1] + k[1] * s[1] + w[1],
               lam[2] * ae[2] + k[2] * s[2] + w[2])
        ok, x0, x1, x2 = solve_lu3(A, rhs)
        if not ok:
            return ST_SINGULAR, tau
        v = (qd_ddot[0] + x0, qd_ddot[1] + x1, qd_ddot[2] + x2)
        return ST_OK, madd(madd(tau, M, v), C, qdot)
    return ST_BAD_INPUT, G


@kernel
def smc_command_t(g, switch_kind, qd_dot, qd_ddot, e, edot, M, C, G, s):
    """Conventional SMC (``A = I``): ``M (qdd_d + Lambda edot) + C (qd_dot + Lambda e) + G + k s
    + k_sw sw(s)`` (3-tuple)."""
    k, ksw, phi = g.k, g.ksw, g.phi
    v, x = _printed_terms(g, qd_dot, qd_ddot, e, edot)
    tau = (G[0] + k[0] * s[0] + ksw[0] * switch_value(switch_kind, s[0], phi[0]),
           G[1] + k[1] * s[1] + ksw[1] * switch_value(switch_kind, s[1], phi[1]),
           G[2] + k[2] * s[2] + ksw[2] * switch_value(switch_kind, s[2], phi[2]))
    return madd(madd(tau, M, v), C, x)


@kernel
def pd_gravity_command_t(g, e, edot, G):
    """PD + gravity ``tau = kp e + kd edot + G`` (3-tuple)."""
    kp, kd = g.kp, g.kd
    return (kp[0] * e[0] + kd[0] * edot[0] + G[0],
            kp[1] * e[1] + kd[1] * edot[1] + G[1],
            kp[2] * e[2] + kd[2] * edot[2] + G[2])


@kernel
def computed_torque_command_t(g, qd_ddot, e, edot, qdot, M, C, G):
    """``(status, tau)`` of the computed-torque PD ``tau = M (qdd_d + D^-1 (kd edot + kp e)) +
    C qdot + G``, ``D = diag(M)``. When a diagonal entry of M is not positive: ST_SINGULAR and
    ``tau = G`` on every axis."""
    if not (M[0] > 0.0 and M[4] > 0.0 and M[8] > 0.0):
        return ST_SINGULAR, G
    kp, kd = g.kp, g.kd
    v = (qd_ddot[0] + (kd[0] * edot[0] + kp[0] * e[0]) / M[0],
         qd_ddot[1] + (kd[1] * edot[1] + kp[1] * e[1]) / M[4],
         qd_ddot[2] + (kd[2] * edot[2] + kp[2] * e[2]) / M[8])
    return ST_OK, madd(madd(G, M, v), C, qdot)


# ----------------------------------------------------------------------------- state update
@kernel
def _advance_axis(g, i, ok, rho_i, th_i, dt, s_i, drive):
    """One axis of :func:`advance_integrals_t`: ``(rho_i, tau_hat_i)`` after the cycle."""
    kf = g.kf[i]
    if kf != 0.0:
        phi = math.exp(kf * dt)
        rho_i = phi * rho_i + math.expm1(kf * dt) / kf * s_i
    else:
        rho_i = rho_i + dt * s_i
    if not ok:
        return rho_i, th_i
    th = th_i + dt * g.adapt[i] * drive
    lim = g.tauhat_max[i]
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
    st, r, th = advance_integrals_t(gains_of(gains, 0), adapt_kind, t3(rho), t3(tau_hat), dt,
                                    t9(A), t3(s))
    store3(r, rho)
    store3(th, tau_hat)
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

    ``g`` the :data:`Gains`; vectors are 3-tuples, ``M`` and ``C`` row-major 9-tuples;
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
        A = IDENTITY9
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
        gains_of(gains, 0), opts[OPT_CONTROLLER], opts[OPT_LAW], opts[OPT_SIGMA],
        opts[OPT_SWITCH], opts[OPT_RHO_NORM], t3(rho), t3(tau_hat), t3(qd), t3(qd_dot),
        t3(qd_ddot), t3(q), t3(qdot), alpha, math.sin(alpha), math.cos(alpha), t9(M), t9(C),
        t3(G))
    store_rows(A, out_A)
    store3(e, out_e)
    store3(s, out_s)
    store3(tau, out_tau)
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
