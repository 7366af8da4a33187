"""A plain-NumPy implementation of the per-cycle step, the in-run reference of the benchmarks.

:func:`numpy_control_step` computes what :func:`rtctl.control.core.control_step` computes, from the
same arrays (``params``, ``opts``, ``cstate``, ``inp``; layouts of :mod:`rtctl.model.layout`),
written the way one would write it without numba: small NumPy arrays, ``np.linalg`` for the solves,
the condition number and the null space, Python control flow. It allocates freely. The benchmarks
time both on the same recorded inputs in the same run and assert the speed-up of the compiled
kernel; ``test_bench_kernels.py`` first checks that both give the same forces and signals, so
the comparison is between two implementations of one step.

Stages (and the per-kernel references the kernel benchmarks compare with)::

    forward_kinematics  weighted Gauss-Newton on IK(q) - zs with halving line search
    velocity            dirty derivative a qdot + (1 - a) (q - q_prev) / dt, a = exp(-2 pi fc dt),
                        raw difference, or the alpha-beta-gamma tracker
    margins             S_i / L_i^2 and cond(J) (SVD)
    reference           circle / points / hold with the quintic lead-in blend, tangent angle
    dynamics            M, C (Christoffel), G of docs/model.md
    control_law         ASMC (printed / reaching), SMC, PD + gravity, computed torque
    allocate            minimum norm (lstsq) or bounded (null space of J^T by SVD, interval of
                        the null-space coordinate; 3^4 active-set patterns when infeasible)
    limits, state       trip checks, sanitising, rho / tau_hat / filter / warm start update

Units are SI throughout (m, rad, N, N m, s).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from rtctl.model import layout as L

__all__ = ["numpy_control_step", "forward_kinematics", "dynamics", "control_law", "allocate",
           "reference", "leg_terms", "jacobian"]

_TWO_PI = 2.0 * math.pi
_TANGENT_SPEED_MIN = 1e-6
_FATAL = L.ST_BAD_INPUT | L.ST_NONFINITE
_LEGS = np.array([L.MODEL_L1, L.MODEL_L2, L.MODEL_L3])
_VEL_KINDS = tuple(getattr(L, k) for k in ("VEL_DIRTY", "VEL_DIFF", "VEL_TRACK") if hasattr(L, k))
_TRACKER = hasattr(L, "CS_QHAT")


# ----------------------------------------------------------------------------- geometry
def leg_terms(model, y, beta):
    """``(status, S (3,), sqrt(S) (3,), D (3,), A)``: root arguments S_i [m^2], their roots [m],
    D_i [-, -, m] and A = R3 - r3 cos(beta) [m]; a leg with S_i <= 0 gives root 0 and D_i = 0."""
    r3 = model[L.MODEL_RP3]
    a3 = model[L.MODEL_RB3] - r3 * math.cos(beta)
    e = np.array([y - model[L.MODEL_RP1] + model[L.MODEL_RB1],
                  y + model[L.MODEL_RP2] - model[L.MODEL_RB2], a3])
    S = model[_LEGS] ** 2 - e * e
    if np.all(S > 0.0):
        root = np.sqrt(S)
        e[2] *= r3 * math.sin(beta)
        return L.ST_OK, S, root, e / root, a3
    root = np.sqrt(np.maximum(S, 0.0))
    e[2] *= r3 * math.sin(beta)
    D = np.divide(e, root, out=np.zeros(3), where=S > 0.0)
    return L.ST_SINGULAR, S, root, D, a3


def inverse_kinematics(model, pose):
    """Slider positions (4,) [m] of ``pose`` ('+' branch)."""
    _, _, root, _, _ = leg_terms(model, pose[0], pose[2])
    z = pose[1]
    return np.array([z + root[0], z + root[1],
                     z + model[L.MODEL_RP3] * math.sin(pose[2]) + root[2], -pose[0]])


def jacobian(model, pose):
    """``zs_dot = J qd``, J (4, 3)."""
    st, _, _, D, _ = leg_terms(model, pose[0], pose[2])
    k3 = model[L.MODEL_RP3] * math.cos(pose[2]) - D[2]
    return st, np.array([[-D[0], 1.0, 0.0], [-D[1], 1.0, 0.0], [0.0, 1.0, k3], [-1.0, 0.0, 0.0]])


def forward_kinematics(model, zs, weights, guess, max_iter, tol):
    """Weighted Gauss-Newton least squares of ``IK(q) = zs``.

    Returns ``(status, pose (3,), residual [m], iterations)``.
    """
    if not all(np.all(np.isfinite(a)) for a in (zs, weights, guess)):
        return L.ST_NONFINITE, np.array(guess, dtype=float), np.inf, 0
    if np.any(weights < 0.0) or not max_iter >= 1:
        return L.ST_BAD_INPUT, np.array(guess, dtype=float), np.inf, 0
    q = np.array(guess, dtype=float)
    if leg_terms(model, q[0], q[2])[0] != L.ST_OK:
        q[0] = q[2] = 0.0
        if leg_terms(model, 0.0, 0.0)[0] != L.ST_OK:
            return L.ST_SINGULAR, q, np.inf, 0
    W = np.diag(weights)

    def residual(p):
        return inverse_kinematics(model, p) - zs

    st = L.ST_NOT_CONVERGED
    k = 0
    while k < int(max_iter):
        k += 1
        r = residual(q)
        _, J = jacobian(model, q)
        cost = r @ W @ r
        H = J.T @ W @ J
        try:
            np.linalg.cholesky(H)
        except np.linalg.LinAlgError:
            st = L.ST_SINGULAR
            break
        dq = np.linalg.solve(H, -J.T @ W @ r)
        step = np.linalg.norm(dq)
        t = 1.0
        for _ in range(30):
            trial = q + t * dq
            if leg_terms(model, trial[0], trial[2])[0] == L.ST_OK:
                rt = residual(trial)
                if rt @ W @ rt <= cost or t * step < tol:
                    break
            t *= 0.5
        else:
            break
        q = q + t * dq
        if step < tol:
            st = L.ST_OK
            break
    return st, q, float(np.linalg.norm(residual(q))), k


def margins(model, q, margin_min, cond_max):
    """``(status, [S1/L1^2, S2/L2^2, S3/L3^2, cond(J)])``."""
    st, S, _, _, _ = leg_terms(model, q[0], q[2])
    m = S / model[_LEGS] ** 2
    cond = np.inf
    if st == L.ST_OK:
        sv = np.linalg.svd(jacobian(model, q)[1], compute_uv=False)
        if sv[-1] > 0.0:
            cond = sv[0] / sv[-1]
        else:
            st |= L.ST_SINGULAR
    if st & L.ST_SINGULAR or m.min() < margin_min or cond > cond_max:
        st |= L.ST_NEAR_SINGULAR
    return st, np.append(m, cond)


# ----------------------------------------------------------------------------- dynamics
def dynamics(model, q, qd):
    """``(status, M (3, 3), C (3, 3), G (3,))`` of the model (docs/model.md)."""
    st, S, root, D, a3 = leg_terms(model, q[0], q[2])
    mp = model[L.MODEL_MP]
    ml, mb_g = model[L.MODEL_ML1:L.MODEL_ML3 + 1], model[L.MODEL_MB1:L.MODEL_MB4 + 1]
    mb = mb_g + model[L.MODEL_MR1:L.MODEL_MR4 + 1]     # rotors: kinetic energy only
    legs = model[_LEGS]
    r3, beta, g, rot = model[L.MODEL_RP3], q[2], model[L.MODEL_G], model[L.MODEL_LEG_ROT]
    if rot not in (0.0, 1.0):
        st |= L.ST_BAD_INPUT
        rot = 0.0
    sb, cb = math.sin(beta), math.cos(beta)
    dD = np.zeros(3)
    ok = S > 0.0
    dD[:2] = np.where(ok[:2], legs[:2] ** 2 / np.where(ok[:2], S[:2] * root[:2], 1.0), 0.0)
    if ok[2]:
        dD[2] = legs[2] ** 2 * r3 * r3 * sb * sb / (S[2] * root[2]) + r3 * a3 * cb / root[2]
    c12 = mb[:2] + ml[:2] / 4.0 + rot * ml[:2] / 12.0
    h12 = mb[:2] + ml[:2] / 2.0
    k3, h3 = r3 * cb - D[2], r3 * cb - 0.5 * D[2]
    dk3, dh3 = -r3 * sb - dD[2], -r3 * sb - 0.5 * dD[2]
    m11 = mp + mb[3] + ml[2] + ml[:2].sum() * (0.25 + rot / 12.0) + c12 @ D[:2] ** 2
    m12 = -(h12 @ D[:2])
    m22 = mp + mb[:3].sum() + ml.sum()
    m23 = mb[2] * k3 + ml[2] * h3
    m33 = (model[L.MODEL_IP] + mb[2] * k3 ** 2 + ml[2] * (0.25 * r3 * r3 * sb * sb + h3 * h3)
           + rot * ml[2] * (r3 * r3 * sb * sb + D[2] ** 2) / 12.0)
    a = 2.0 * (c12 @ (D[:2] * dD[:2]))
    b = -(h12 @ dD[:2])
    c = mb[2] * dk3 + ml[2] * dh3
    d = (2.0 * mb[2] * k3 * dk3 + ml[2] * (0.5 * r3 * r3 * sb * cb + 2.0 * h3 * dh3)
         + rot * ml[2] * (2.0 * r3 * r3 * sb * cb + 2.0 * D[2] * dD[2]) / 12.0)
    M = np.array([[m11, m12, 0.0], [m12, m22, m23], [0.0, m23, m33]])
    C = np.array([[0.5 * a * qd[0], 0.0, 0.0], [b * qd[0], 0.0, c * qd[2]],
                  [0.0, 0.0, 0.5 * d * qd[2]]])
    h12g = mb_g[:2] + ml[:2] / 2.0
    G = g * np.array([-(h12g @ D[:2]), mp + mb_g[:3].sum() + ml.sum(),
                      mb_g[2] * k3 + ml[2] * (k3 + 0.5 * D[2])])
    return st, M, C, G


def drive_command(params, J, qd_dot, F):
    """``(F + F_fric(J qd_dot) - F_off) / eta`` by the drive train ``params[OFF_DRIVE:]``."""
    d = params[L.OFF_DRIVE:L.OFF_DRIVE + L.DRV_SIZE]
    v = J @ qd_dot
    veps, coul = d[L.DRV_VEPS], d[L.DRV_COUL:L.DRV_COUL + 4]
    sgn = np.tanh(v / veps) if veps > 0 else np.sign(v)
    fr = d[L.DRV_VISC:L.DRV_VISC + 4] * v + coul * sgn
    return (F + fr - d[L.DRV_FOFF:L.DRV_FOFF + 4]) / d[L.DRV_ETA:L.DRV_ETA + 4]


# ----------------------------------------------------------------------------- reference
def _quintic(u):
    u = min(max(u, 0.0), 1.0)
    return (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5, 30 * u ** 2 * (1 - u) ** 2,
            60 * u * (1 - 3 * u + 2 * u * u))


def _on_circle(traj, theta, w, wd):
    r = traj[L.TRAJ_RADIUS]
    cs = np.array([math.cos(theta), math.sin(theta)])
    perp = np.array([-cs[1], cs[0]])
    pos = np.append(traj[L.TRAJ_CENTER:L.TRAJ_CENTER + 2] + r * cs, traj[L.TRAJ_BETA])
    vel = np.append(r * w * perp, 0.0)
    acc = np.append(-r * w * w * cs + r * wd * perp, 0.0)
    return pos, vel, acc


def _target(traj, p0, kind, tt):
    if kind == L.TRAJ_KIND_CIRCLE:
        cyc = traj[L.TRAJ_FREQ] * tt
        cyc -= math.floor(cyc)
        return L.ST_OK, *_on_circle(traj, _TWO_PI * cyc + traj[L.TRAJ_PHASE],
                                    _TWO_PI * traj[L.TRAJ_FREQ], 0.0)
    if kind == L.TRAJ_KIND_POINTS:
        npt = math.floor(traj[L.TRAJ_NPOINTS] + 0.5)
        move, dwell = traj[L.TRAJ_MOVE_T], traj[L.TRAJ_DWELL_T]
        if not (npt >= 1 and move > 0 and dwell >= 0):
            return L.ST_BAD_INPUT, None, None, None
        seg = dwell + move
        k = math.floor(tt / seg)
        local = tt - k * seg
        k -= npt * math.floor(k / npt)
        step = _TWO_PI / npt
        s, s1, s2 = _quintic((local - dwell) / move)
        return L.ST_OK, *_on_circle(traj, traj[L.TRAJ_PHASE] + step * (k + s), step * s1 / move,
                                    step * s2 / (move * move))
    p0 = p0.copy()
    return (L.ST_OK if kind == L.TRAJ_KIND_HOLD else L.ST_BAD_INPUT), p0, np.zeros(3), np.zeros(3)


def reference(traj, start, kind, t):
    """``(status, qd, qd_dot, qd_ddot)`` at controller time ``t`` (lead-in blended) for the
    run's ``start`` (START_*)."""
    p0 = start[L.START_P0:L.START_P0 + 3]
    finite = np.all(np.isfinite(traj)) and np.all(np.isfinite(start)) and math.isfinite(t)
    st = L.ST_OK if finite else L.ST_NONFINITE
    lead, tt = start[L.START_LEAD], t - start[L.START_T0]
    if st == L.ST_OK and not lead >= 0.0:
        st = L.ST_BAD_INPUT
    if st == L.ST_OK and tt >= 0.0:
        st, x, v, a = _target(traj, p0, kind, tt)
        if st == L.ST_OK and tt < lead:
            h, h1, h2 = _quintic(tt / lead)
            h1, h2 = h1 / lead, h2 / lead ** 2
            d = x - p0
            x, v, a = p0 + h * d, h1 * d + h * v, h2 * d + 2.0 * h1 * v + h * a
        if st == L.ST_OK and np.all(np.isfinite(np.concatenate((x, v, a)))):
            return L.ST_OK, x, v, a
        if st == L.ST_OK:
            st = L.ST_NONFINITE
    return st, np.where(np.isfinite(p0), p0, 0.0), np.zeros(3), np.zeros(3)


def tangent_angle(qd_dot, alpha_prev):
    """atan2 of the desired Y-Z velocity; ``alpha_prev`` while it is (nearly) at rest."""
    v = qd_dot[:2]
    if np.all(np.isfinite(v)) and v @ v > _TANGENT_SPEED_MIN ** 2:
        return math.atan2(v[1], v[0])
    return alpha_prev if math.isfinite(alpha_prev) else 0.0


# ----------------------------------------------------------------------------- control law
def _options_ok(opts):
    allowed = {L.OPT_CONTROLLER: (L.CTRL_ASMC, L.CTRL_SMC, L.CTRL_PDG, L.CTRL_CTPD),
               L.OPT_LAW: (L.LAW_PRINTED, L.LAW_REACHING),
               L.OPT_SIGMA: (L.SIGMA_PAPER, L.SIGMA_PROJECTOR),
               L.OPT_SWITCH: (L.SWITCH_SGN, L.SWITCH_SAT),
               L.OPT_RHO_NORM: (L.RHO_NORM2, L.RHO_PER_AXIS),
               L.OPT_ADAPT: (L.ADAPT_DIAG, L.ADAPT_FULL)}
    return all(opts[k] in v for k, v in allowed.items())


def _switch(kind, x, phi):
    return np.clip(x / phi, -1.0, 1.0) if kind == L.SWITCH_SAT else np.sign(x)


def coupling(gains, sigma_kind, alpha):
    """``A = I + Gamma sigma(alpha)`` (printed eq. 29 or the projector n n^T)."""
    sa, ca = math.sin(alpha), math.cos(alpha)
    if sigma_kind == L.SIGMA_PAPER:
        sig = np.array([[-sa * sa, ca * sa, 0.0], [-ca * sa, ca * ca, 0.0], [0.0, 0.0, 1.0]])
    else:
        n = np.array([-sa, ca])
        sig = np.zeros((3, 3))
        sig[:2, :2] = np.outer(n, n)
        sig[2, 2] = 1.0
    return np.eye(3) + gains[L.GAIN_GAMMA:L.GAIN_GAMMA + 3, None] * sig


def control_law(gains, opts, rho, tau_hat, qd, qd_dot, qd_ddot, q, qdot, alpha, M, C, G):
    """``(status, A, e, s, tau)`` of the controller selected by ``opts[OPT_CONTROLLER]``."""
    e, edot = qd - q, qd_dot - qdot
    if not _options_ok(opts):
        return L.ST_BAD_INPUT, np.eye(3), e, np.zeros(3), G.copy()
    g3 = lambda k: gains[k:k + 3]  # noqa: E731 - per-axis gain vector
    ctrl, st = opts[L.OPT_CONTROLLER], L.ST_OK
    A = coupling(gains, opts[L.OPT_SIGMA], alpha) if ctrl == L.CTRL_ASMC else np.eye(3)
    lam, k = g3(L.GAIN_LAMBDA), g3(L.GAIN_K)
    s = A @ edot + lam * (A @ e)
    if ctrl == L.CTRL_ASMC:
        mag = np.linalg.norm(rho) if opts[L.OPT_RHO_NORM] == L.RHO_NORM2 else np.abs(rho)
        w = g3(L.GAIN_KW) * mag * _switch(opts[L.OPT_SWITCH], s, g3(L.GAIN_PHI))
        if opts[L.OPT_LAW] == L.LAW_PRINTED:
            tau = (M @ (qd_ddot + lam * edot) + C @ (qd_dot + lam * e) + G + tau_hat + k * s + w)
        elif abs(np.linalg.det(A)) > 1e-12 * np.abs(A).max() ** 3:
            x = np.linalg.solve(A, lam * (A @ edot) + k * s + w)
            tau = M @ (qd_ddot + x) + C @ qdot + G + tau_hat
        else:
            st, tau = L.ST_SINGULAR, G + tau_hat
    elif ctrl == L.CTRL_SMC:
        tau = (M @ (qd_ddot + lam * edot) + C @ (qd_dot + lam * e) + G + k * s
               + g3(L.GAIN_KSW) * _switch(opts[L.OPT_SWITCH], s, g3(L.GAIN_PHI)))
    elif ctrl == L.CTRL_PDG:
        tau = g3(L.GAIN_KP) * e + g3(L.GAIN_KD) * edot + G
    else:
        tau = M @ (qd_ddot + g3(L.GAIN_KD) * edot + g3(L.GAIN_KP) * e) + C @ qdot + G
    if not np.all(np.isfinite(tau)):
        st |= L.ST_NONFINITE
    return st, A, e, s, tau


def advance_integrals(gains, adapt_kind, rho, tau_hat, dt, A, s):
    """``(rho+, tau_hat+)``: exact leak integration of rho, Euler + clamp for tau_hat."""
    kf = gains[L.GAIN_KF:L.GAIN_KF + 3]
    phi = np.exp(kf * dt)
    safe = np.where(kf != 0.0, kf, 1.0)
    rho_new = np.where(kf != 0.0, phi * rho + np.expm1(kf * dt) / safe * s, rho + dt * s)
    drive = np.diag(A) * s if adapt_kind == L.ADAPT_DIAG else A.T @ s
    lim = gains[L.GAIN_TAUHAT_MAX:L.GAIN_TAUHAT_MAX + 3]
    th = np.clip(tau_hat + dt * gains[L.GAIN_ADAPT:L.GAIN_ADAPT + 3] * drive, -lim, lim)
    return rho_new, th


# ----------------------------------------------------------------------------- allocation
def _null_vector(J):
    if np.linalg.det(J.T @ J) <= 1e-12 * np.prod(np.sum(J * J, axis=0)):
        return None
    n = np.linalg.svd(J.T)[2][-1]
    big = np.abs(n) > 1e-6 * np.abs(n).max()
    return -n if n[np.argmax(big)] < 0 else n


def _interval(F, n, lo, hi):
    tol = 1e-12 * (1.0 + np.abs(F))
    fixed = np.abs(n) <= 1e-14
    if np.any(fixed & ((F < lo - tol) | (F > hi + tol))):
        return 1.0, -1.0
    nn = np.where(fixed, 1.0, n)
    t1, t2 = (lo - tol - F) / nn, (hi + tol - F) / nn
    return np.max(np.minimum(t1, t2)[~fixed], initial=-np.inf), \
        np.min(np.maximum(t1, t2)[~fixed], initial=np.inf)


def _move(F, n, lo, hi, target):
    a, b = _interval(F, n, lo, hi)
    lam = min(max(target, a), b) if a <= b else 0.0
    return np.clip(F + lam * n, lo, hi)


def _box_least_squares(J, tau, lo, hi, n):
    """Least ``||J^T F - tau||`` over the box by enumerating the 3^4 active sets."""
    best, best_r = None, np.inf
    for pattern in itertools.product((0, 1, 2), repeat=4):
        F = np.where(np.array(pattern) == 1, lo, hi)
        free = np.array(pattern) == 0
        if not np.all(np.isfinite(F[~free])):
            continue
        F = np.where(free, 0.0, F)
        if free.any():
            x = np.linalg.lstsq(J.T[:, free], tau - J.T[:, ~free] @ F[~free], rcond=None)[0]
            F[free] = x
            if np.all(free[np.abs(n) > 1e-14]):
                if _interval(F, n, lo, hi)[0] > _interval(F, n, lo, hi)[1]:
                    continue
                F = _move(F, n, lo, hi, -(F @ n))
            elif np.any((F < lo - 1e-9 * (1 + np.abs(F))) | (F > hi + 1e-9 * (1 + np.abs(F)))):
                continue
            F = np.clip(F, lo, hi)
        r = np.linalg.norm(J.T @ F - tau)
        tie = 1e-12 * (1.0 + best_r) if best is not None else 0.0
        if r < best_r - tie or (best is not None and r <= best_r + tie and F @ F < best @ best):
            best, best_r = F, r
    return best


def allocate(lim, opts, J, tau):
    """``(status, F (4,), ||J^T F - tau||)`` by ``opts[OPT_ALLOC]``."""
    zero = np.zeros(4)
    if not (np.all(np.isfinite(J)) and np.all(np.isfinite(tau))):
        return L.ST_NONFINITE, zero, -1.0
    if opts[L.OPT_ALLOC] == L.ALLOC_MIN_NORM:
        if np.linalg.det(J.T @ J) <= 1e-12 * np.prod(np.sum(J * J, axis=0)):
            return L.ST_SINGULAR, zero, float(np.linalg.norm(tau))
        F = np.linalg.lstsq(J.T, tau, rcond=None)[0]
        return L.ST_OK, F, float(np.linalg.norm(J.T @ F - tau))
    fmin, fmax = lim[L.LIM_FMIN:L.LIM_FMIN + 4], lim[L.LIM_FMAX:L.LIM_FMAX + 4]
    p = lim[L.LIM_PRELOAD:L.LIM_PRELOAD + 4]
    lo = np.where((p > 0.0) & (p > fmin), p, fmin)
    hi = np.where((p < 0.0) & (p < fmax), p, fmax)
    if np.any(lo > hi):
        return L.ST_BAD_INPUT, zero, -1.0
    n = _null_vector(J)
    if n is None:
        return L.ST_SINGULAR, zero, float(np.linalg.norm(tau))
    F0 = np.linalg.lstsq(J.T, tau, rcond=None)[0]
    a, b = _interval(F0, n, lo, hi)
    if a <= b:
        F = _move(F0, n, lo, hi, 0.0)
        st = L.ST_FORCE_SATURATED if np.any((F <= lo) | (F >= hi)) else L.ST_OK
    else:
        F = _box_least_squares(J, tau, lo, hi, n)
        F = np.clip(F0, lo, hi) if F is None else F
        F = _move(F, n, lo, hi, -(F @ n))
        st = L.ST_ALLOC_INFEASIBLE
    return st, F, float(np.linalg.norm(J.T @ F - tau))


# ----------------------------------------------------------------------------- velocity
def tracker(bandwidth_hz, dt, q_hat, v_hat, a_hat, y):
    """One predict-correct step of the alpha-beta-gamma tracker: ``(status, q+, v+, a+)``.

    Gains from ``theta = exp(-2 pi f_b dt)``: ``alpha = 1 - theta^3``, ``beta = 1.5 (1 -
    theta)^2 (1 + theta)``, ``gamma = 0.5 (1 - theta)^3`` (a triple pole at ``z = theta``).
    """
    qp = q_hat + dt * v_hat + 0.5 * dt * dt * a_hat
    vp = v_hat + dt * a_hat
    if not (math.isfinite(bandwidth_hz) and bandwidth_hz > 0 and math.isfinite(dt) and dt > 0):
        return L.ST_BAD_INPUT, qp, vp, a_hat.copy()
    th = math.exp(-_TWO_PI * bandwidth_hz * dt)
    gains = np.array([1.0 - th ** 3, 1.5 * (1.0 - th) ** 2 * (1.0 + th), 0.5 * (1.0 - th) ** 3])
    r = y - qp
    return L.ST_OK, qp + gains[0] * r, vp + gains[1] * r / dt, a_hat + 2.0 * gains[2] * r / dt ** 2


def velocity(gains, opts, cstate, q, dt):
    """``(status, qdot, q_hat+, a_hat+)``: the velocity estimate and the tracker's next state."""
    q_hat, a_hat = q.copy(), np.zeros(3)
    kind = opts[L.OPT_VEL_EST]
    if cstate[L.CS_INIT] == 0.0:
        return L.ST_OK, np.zeros(3), q_hat, a_hat
    if _TRACKER and kind == L.VEL_TRACK:
        st, q_new, v_new, a_new = tracker(gains[L.GAIN_VEL_BANDWIDTH], dt,
                                          cstate[L.CS_QHAT:L.CS_QHAT + 3],
                                          cstate[L.CS_QDOT:L.CS_QDOT + 3],
                                          cstate[L.CS_AHAT:L.CS_AHAT + 3], q)
        return st, v_new, q_new, a_new
    raw = (q - cstate[L.CS_QPREV:L.CS_QPREV + 3]) / dt
    if kind == L.VEL_DIRTY:
        a = math.exp(-_TWO_PI * gains[L.GAIN_VEL_CUTOFF] * dt)
        return L.ST_OK, a * cstate[L.CS_QDOT:L.CS_QDOT + 3] + (1 - a) * raw, q_hat, a_hat
    return L.ST_OK, raw, q_hat, a_hat


# ----------------------------------------------------------------------------- the step
def _check_inputs(opts, cstate, inp):
    st = L.ST_OK
    dt, t = inp[L.IN_DT], inp[L.IN_T]
    if not (math.isfinite(dt) and dt > 0.0 and math.isfinite(t)):
        st |= L.ST_BAD_INPUT
    if (not _options_ok(opts) or not 0 <= opts[L.OPT_FK_EXCLUDE] <= 4
            or opts[L.OPT_ALLOC] not in (L.ALLOC_MIN_NORM, L.ALLOC_BOUNDED)
            or opts[L.OPT_VEL_EST] not in _VEL_KINDS
            or opts[L.OPT_TRAJ] not in (L.TRAJ_KIND_CIRCLE, L.TRAJ_KIND_POINTS, L.TRAJ_KIND_HOLD)):
        st |= L.ST_BAD_INPUT
    if not (np.all(np.isfinite(inp[L.IN_ZS:L.IN_ZS + 4])) and np.all(np.isfinite(cstate[:L.CS_START]))):
        st |= L.ST_NONFINITE
    return st


def _finish(st, out):
    bad = ~np.isfinite(out)
    if bad.any():
        out[bad] = 0.0
        st |= L.ST_NONFINITE
    if st & _FATAL:
        out[L.OUT_F:L.OUT_F + 4] = 0.0
    return st


def numpy_control_step(params, opts, cstate, inp, out) -> int:
    """One control cycle in plain NumPy; same arrays and meaning as
    ``rtctl.control.core.control_step``.

    Parameters
    ----------
    params : (PARAM_SIZE,) float64; opts : (OPT_SIZE,) int64.
    cstate : (CS_SIZE,) float64, controller state, modified in place.
    inp : (IN_SIZE,) float64, ``[z1..z4 [m], t [s], dt [s]]``.
    out : (OUT_SIZE,) float64, modified in place (forces at OUT_F, then the SIG_* signals).

    Returns
    -------
    int : OR of the ST_* bits met in the cycle.
    """
    model = params[L.OFF_MODEL:L.OFF_MODEL + L.MODEL_SIZE]
    gains = params[L.OFF_GAINS:L.OFF_GAINS + L.GAIN_SIZE]
    lim = params[L.OFF_LIMITS:L.OFF_LIMITS + L.LIM_SIZE]
    traj = params[L.OFF_TRAJ:L.OFF_TRAJ + L.TRAJ_SIZE]
    out[:] = 0.0
    st = _check_inputs(opts, cstate, inp)
    if st:
        return _finish(st, out)
    zs, t, dt = inp[L.IN_ZS:L.IN_ZS + 4], inp[L.IN_T], inp[L.IN_DT]
    weights = np.ones(4)
    if opts[L.OPT_FK_EXCLUDE]:
        weights[opts[L.OPT_FK_EXCLUDE] - 1] = 0.0
    fst, q, res, iters = forward_kinematics(model, zs, weights, cstate[L.CS_QFK:L.CS_QFK + 3],
                                            lim[L.LIM_FK_ITER], lim[L.LIM_FK_TOL])
    st |= fst
    out[L.SIG_FK_RES], out[L.SIG_FK_ITER] = res, iters
    if not res <= lim[L.LIM_ENC_RES]:
        st |= L.ST_ENCODER_FAULT
    vst, qdot, q_hat, a_hat = velocity(gains, opts, cstate, q, dt)
    st |= vst
    out[L.SIG_Q:L.SIG_Q + 3], out[L.SIG_QDOT:L.SIG_QDOT + 3] = q, qdot
    if not np.all(np.isfinite(q)):
        st |= L.ST_NONFINITE
    if st & (L.ST_NONFINITE | L.ST_SINGULAR | L.ST_BAD_INPUT):
        return _finish(st, out)
    mst, m = margins(model, q, lim[L.LIM_MARGIN_MIN], lim[L.LIM_COND_MAX])
    st |= mst
    out[L.SIG_MARGIN], out[L.SIG_COND] = m[:3].min(), m[3]
    rst, qd, qd_dot, qd_ddot = reference(traj, cstate[L.CS_START:L.CS_START + L.START_SIZE],
                                         opts[L.OPT_TRAJ], t)
    st |= rst
    alpha = tangent_angle(qd_dot, cstate[L.CS_ALPHA])
    out[L.SIG_QD:L.SIG_QD + 3], out[L.SIG_QD_DOT:L.SIG_QD_DOT + 3] = qd, qd_dot
    out[L.SIG_QD_DDOT:L.SIG_QD_DDOT + 3], out[L.SIG_ALPHA] = qd_ddot, alpha
    dst, M, C, G = dynamics(model, q, qdot)
    rho, tau_hat = cstate[L.CS_RHO:L.CS_RHO + 3], cstate[L.CS_TAUHAT:L.CS_TAUHAT + 3]
    lst, A, e, s, tau = control_law(gains, opts, rho, tau_hat, qd, qd_dot, qd_ddot, q, qdot,
                                    alpha, M, C, G)
    st |= dst | lst
    out[L.SIG_E:L.SIG_E + 3], out[L.SIG_S:L.SIG_S + 3], out[L.SIG_TAU:L.SIG_TAU + 3] = e, s, tau
    out[L.SIG_EC] = -e[0] * math.sin(alpha) + e[1] * math.cos(alpha)
    jst, J = jacobian(model, q)
    ast, F, err = allocate(lim, opts, J, tau)
    F = drive_command(params, J, qd_dot, F)
    st |= jst | ast
    out[L.OUT_F:L.OUT_F + 4], out[L.SIG_ALLOC_ERR] = F, err
    out[L.SIG_TAUHAT:L.SIG_TAUHAT + 3], out[L.SIG_RHO:L.SIG_RHO + 3] = tau_hat, rho
    if np.any(~(np.abs(F) <= lim[L.LIM_FTRIP:L.LIM_FTRIP + 4])):
        st |= L.ST_FORCE_LIMIT
    if np.any(~((lim[L.LIM_QMIN:L.LIM_QMIN + 3] <= q) & (q <= lim[L.LIM_QMAX:L.LIM_QMAX + 3]))):
        st |= L.ST_POSITION_LIMIT
    if np.any(~(np.abs(qdot) <= lim[L.LIM_VMAX:L.LIM_VMAX + 3])):
        st |= L.ST_VELOCITY_LIMIT
    if np.any(~(np.abs(e) <= lim[L.LIM_FE_MAX:L.LIM_FE_MAX + 3])):
        st |= L.ST_FOLLOWING_ERROR
    st = _finish(st, out)
    if not st & L.ST_NONFINITE:
        if opts[L.OPT_CONTROLLER] == L.CTRL_ASMC:
            rho_new, th_new = advance_integrals(gains, opts[L.OPT_ADAPT], rho, tau_hat, dt, A, s)
            cstate[L.CS_RHO:L.CS_RHO + 3], cstate[L.CS_TAUHAT:L.CS_TAUHAT + 3] = rho_new, th_new
        cstate[L.CS_QPREV:L.CS_QPREV + 3] = q
        cstate[L.CS_QDOT:L.CS_QDOT + 3] = qdot
        cstate[L.CS_QFK:L.CS_QFK + 3] = q
        if _TRACKER:
            cstate[L.CS_QHAT:L.CS_QHAT + 3], cstate[L.CS_AHAT:L.CS_AHAT + 3] = q_hat, a_hat
        cstate[L.CS_ALPHA], cstate[L.CS_INIT] = alpha, 1.0
    return int(st)
