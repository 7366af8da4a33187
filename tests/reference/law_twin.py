"""Plain-NumPy twins of the control laws and of the velocity estimators, for tests only.

Written from the equations of the paper (26)-(35) and the corrections of docs/control.md with
NumPy matrices (``np.linalg.solve`` for ``A^-1``), not from the kernels' scalar loops.
"""

from __future__ import annotations

import numpy as np

from rtctl.model import layout as L


def gains_vector(Gamma=0.3, Lambda=600.0, k=400.0, k_w=10.0, k_f=-5.0, gamma=(2000.0, 2000.0, 20.0),
                 phi=0.005, k_sw=(200.0, 200.0, 5.0), kp=(4.0e5, 4.0e5, 2.0e3),
                 kd=(4.0e3, 4.0e3, 40.0), tau_hat_max=(500.0, 1500.0, 50.0), cutoff_hz=400.0,
                 bandwidth_hz=800.0):
    """A GAIN_* vector from per-axis values (scalars are broadcast); defaults: the paper's."""
    g = np.zeros(L.GAIN_SIZE)
    for slot, v in ((L.GAIN_GAMMA, Gamma), (L.GAIN_LAMBDA, Lambda), (L.GAIN_K, k),
                    (L.GAIN_KW, k_w), (L.GAIN_KF, k_f), (L.GAIN_ADAPT, gamma), (L.GAIN_PHI, phi),
                    (L.GAIN_KSW, k_sw), (L.GAIN_KP, kp), (L.GAIN_KD, kd),
                    (L.GAIN_TAUHAT_MAX, tau_hat_max)):
        g[slot:slot + 3] = np.broadcast_to(np.asarray(v, dtype=float), (3,))
    g[L.GAIN_VEL_CUTOFF] = cutoff_hz
    g[L.GAIN_VEL_BANDWIDTH] = bandwidth_hz
    return g


def per_axis(gains, slot):
    return np.asarray(gains[slot:slot + 3], dtype=float)


def sigma_twin(kind, alpha):
    """eq. (29) as printed, or the projector built from the unit normal n = (-sin a, cos a)."""
    s = np.zeros((3, 3))
    s[2, 2] = 1.0
    if kind == L.SIGMA_PAPER:
        s[:2, :2] = [[-np.sin(alpha) ** 2, np.cos(alpha) * np.sin(alpha)],
                     [-np.cos(alpha) * np.sin(alpha), np.cos(alpha) ** 2]]
    else:
        n = np.array([-np.sin(alpha), np.cos(alpha)])
        s[:2, :2] = np.outer(n, n)
    return s


def coupling_twin(gains, kind, alpha):
    """A = I + diag(Gamma) sigma."""
    return np.eye(3) + np.diag(per_axis(gains, L.GAIN_GAMMA)) @ sigma_twin(kind, alpha)


def switch_twin(kind, s, phi):
    return np.clip(s / phi, -1.0, 1.0) if kind == L.SWITCH_SAT else np.sign(s)


def law_twin(gains, opts, rho, tau_hat, qd, qd_dot, qd_ddot, q, qdot, alpha, M, C, G):
    """(tau, e, s, A) of the controller selected by ``opts`` (see rtctl.control.laws)."""
    lam = np.diag(per_axis(gains, L.GAIN_LAMBDA))
    kmat = np.diag(per_axis(gains, L.GAIN_K))
    e = np.asarray(qd) - np.asarray(q)
    edot = np.asarray(qd_dot) - np.asarray(qdot)
    ctrl = opts[L.OPT_CONTROLLER]
    A = coupling_twin(gains, opts[L.OPT_SIGMA], alpha) if ctrl == L.CTRL_ASMC else np.eye(3)
    s = A @ edot + lam @ A @ e
    phi = per_axis(gains, L.GAIN_PHI)
    if ctrl == L.CTRL_ASMC:
        mag = (np.linalg.norm(rho) * np.ones(3) if opts[L.OPT_RHO_NORM] == L.RHO_NORM2
               else np.abs(rho))
        w = per_axis(gains, L.GAIN_KW) * mag * switch_twin(opts[L.OPT_SWITCH], s, phi)
        if opts[L.OPT_LAW] == L.LAW_PRINTED:
            tau = (M @ (qd_ddot + lam @ edot) + C @ (qd_dot + lam @ e) + G + tau_hat + kmat @ s + w)
        else:
            tau = (M @ (qd_ddot + np.linalg.solve(A, lam @ A @ edot + kmat @ s + w))
                   + C @ qdot + G + tau_hat)
    elif ctrl == L.CTRL_SMC:
        sw = per_axis(gains, L.GAIN_KSW) * switch_twin(opts[L.OPT_SWITCH], s, phi)
        tau = M @ (qd_ddot + lam @ edot) + C @ (qd_dot + lam @ e) + G + kmat @ s + sw
    elif ctrl == L.CTRL_PDG:
        tau = per_axis(gains, L.GAIN_KP) * e + per_axis(gains, L.GAIN_KD) * edot + G
    else:
        dinv = np.diag(1.0 / np.diag(M))          # Kp = diag(M)^-1 kp, Kd = diag(M)^-1 kd
        acc = qd_ddot + dinv @ (per_axis(gains, L.GAIN_KD) * edot + per_axis(gains, L.GAIN_KP) * e)
        tau = M @ acc + C @ qdot + G
    return tau, e, s, A


def advance_twin(gains, adapt_kind, rho, tau_hat, dt, A, s):
    """rho and tau_hat after one cycle: exact leak for rho, Euler + clamp for tau_hat."""
    kf = per_axis(gains, L.GAIN_KF)
    rho_new = np.exp(kf * dt) * rho + np.expm1(kf * dt) / kf * s
    drive = np.diag(A) * s if adapt_kind == L.ADAPT_DIAG else A.T @ s
    lim = per_axis(gains, L.GAIN_TAUHAT_MAX)
    th = np.clip(tau_hat + dt * per_axis(gains, L.GAIN_ADAPT) * drive, -lim, lim)
    return rho_new, th


def dirty_derivative_twin(q_samples, dt, cutoff_hz):
    """Velocity estimates of the first-order filtered backward difference (zero first sample)."""
    a = np.exp(-2.0 * np.pi * cutoff_hz * dt)
    q_samples = np.asarray(q_samples, dtype=float)
    v = np.zeros_like(q_samples)
    for k in range(1, len(q_samples)):
        v[k] = a * v[k - 1] + (1.0 - a) * (q_samples[k] - q_samples[k - 1]) / dt
    return v


def tracker_matrices_twin(bandwidth_hz, dt):
    """(F, K, H) of the critically damped alpha-beta-gamma tracker (one axis).

    Constant-acceleration model ``F`` over ``dt``, measurement ``H = [1, 0, 0]``, gain
    ``K = [alpha, beta / dt, 2 gamma / dt^2]`` with the fading-memory (critically damped)
    choice ``alpha = 1 - th^3, beta = 1.5 (1 - th)^2 (1 + th), gamma = 0.5 (1 - th)^3``,
    ``th = exp(-2 pi f_b dt)``.
    """
    th = np.exp(-2.0 * np.pi * bandwidth_hz * dt)
    F = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    K = np.array([1.0 - th ** 3, 1.5 * (1.0 - th) ** 2 * (1.0 + th) / dt,
                  (1.0 - th) ** 3 / dt ** 2])
    return F, K, np.array([1.0, 0.0, 0.0])


def tracker_twin(q_samples, dt, bandwidth_hz):
    """Velocity estimates of the tracker (state from the first sample, zero velocity there).

    ``x+ = F x + K (y - H F x)`` per axis, in matrix form; returns (n, m) velocities.
    """
    F, K, H = tracker_matrices_twin(bandwidth_hz, dt)
    q_samples = np.asarray(q_samples, dtype=float)
    v = np.zeros_like(q_samples)
    for j in range(q_samples.shape[1]):
        x = np.array([q_samples[0, j], 0.0, 0.0])
        for k in range(1, len(q_samples)):
            xp = F @ x
            x = xp + K * (q_samples[k, j] - H @ xp)
            v[k, j] = x[1]
    return v


def held_loop_gains_twin(M, gains, A, law):
    """(Kp, Kd) of the adaptive SMC linearised at rest on an exact model: dtau = -Kp dq - Kd dqdot.

    Gravity cancels (the controller's G is the plant's), C and the switching term are second
    order. Printed (35): Kd = M Lambda + k A, Kp = k Lambda A. Reaching form:
    Kd = M A^-1 (Lambda + k) A, Kp = M A^-1 k Lambda A (Lambda, k diagonal).
    """
    lam = np.diag(per_axis(gains, L.GAIN_LAMBDA))
    k = np.diag(per_axis(gains, L.GAIN_K))
    if law == L.LAW_PRINTED:
        return k @ lam @ A, M @ lam + k @ A
    ainv = np.linalg.inv(A)
    return M @ ainv @ k @ lam @ A, M @ ainv @ (lam + k) @ A


def sampled_loop_twin(M, Kp, Kd, rate_hz, delay, velocity="exact", cutoff_hz=400.0,
                      bandwidth_hz=800.0):
    """One-cycle matrix of the linear loop M dq'' = u, u = -Kp y - Kd v_est held over a cycle.

    ``y = dq(t_{k-d})``; ``v_est``: ``"exact"`` the true velocity at ``t_{k-d}``,
    ``"difference"`` ``(y_k - y_{k-1}) / dt``, ``"dirty"`` that difference low-passed with
    ``a = exp(-2 pi f_c dt)``, ``"tracker"`` the velocity of :func:`tracker_matrices_twin`.
    The plant is discretised exactly (zero-order hold).
    State: ``[dq, dv, (dq, dv) at k-1 .. k-d, y_{k-1}, v_filt (, q_hat, a_hat: tracker)]``.
    """
    dt = 1.0 / rate_hz
    minv = np.linalg.inv(M)
    a = np.exp(-2.0 * np.pi * cutoff_hz * dt)
    F, K, _ = tracker_matrices_twin(bandwidth_hz, dt)
    n = 6 + 6 * delay + (12 if velocity == "tracker" else 6)
    o = 12 + 6 * delay

    def step(x):
        q, v = x[0:3], x[3:6]
        hist = x[6:6 + 6 * delay].reshape(delay, 6)
        y_prev, v_filt = x[6 + 6 * delay:9 + 6 * delay], x[9 + 6 * delay:12 + 6 * delay]
        meas = hist[-1] if delay else x[0:6]
        y = meas[0:3]
        diff = (y - y_prev) / dt
        if velocity == "tracker":           # rows of x_hat = [q_hat, v_hat, a_hat] per axis
            xh = np.stack([x[o:o + 3], v_filt, x[o + 3:o + 6]])
            xp = F @ xh
            xh = xp + np.outer(K, y - xp[0])
            v_est = xh[1]
        else:
            v_est = {"exact": meas[3:6], "difference": diff,
                     "dirty": a * v_filt + (1 - a) * diff}[velocity]
        acc = minv @ (-Kp @ y - Kd @ v_est)
        nxt = np.empty(n)
        nxt[0:3] = q + dt * v + 0.5 * dt * dt * acc
        nxt[3:6] = v + dt * acc
        if delay:
            nxt[6:6 + 6 * delay] = np.vstack([x[0:6][None, :], hist[:-1]]).ravel()
        nxt[6 + 6 * delay:9 + 6 * delay] = y
        nxt[9 + 6 * delay:12 + 6 * delay] = v_est
        if velocity == "tracker":
            nxt[o:o + 3], nxt[o + 3:o + 6] = xh[0], xh[2]
        return nxt

    return np.column_stack([step(col) for col in np.eye(n)])


def fast_radius_twin(phi, slow=0.01):
    """Largest |z| among eigenvalues farther than ``slow`` from z = 1 (0 if none)."""
    z = np.linalg.eigvals(phi)
    fast = np.abs(z - 1.0) >= slow
    return float(np.abs(z[fast]).max()) if fast.any() else 0.0


def critical_rate_twin(radius_of_rate, limit=0.999, lo=50.0, hi=20000.0, tol=1e-3):
    """Lowest rate with ``radius_of_rate(rate) < limit``, by bisection (lo must fail, hi pass)."""
    assert radius_of_rate(lo) >= limit and radius_of_rate(hi) < limit
    while hi / lo > 1.0 + tol:
        mid = np.sqrt(lo * hi)
        if radius_of_rate(mid) < limit:
            hi = mid
        else:
            lo = mid
    return hi
