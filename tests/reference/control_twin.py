"""Plain NumPy / SciPy twins of the allocation and trajectory kernels (tests only).

Slow and readable: the allocation twins solve the optimisation problems with generic SciPy
solvers (pinv, linprog, SLSQP, lsq_linear) instead of the kernels' closed forms; the trajectory
twin evaluates the formulas of the specification vectorised over time.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy import linalg, optimize

from rtctl.model import layout as L

# ----------------------------------------------------------------------------- the machine
PAPER_MACHINE = dict(
    mp=8.103, mb=(11.815, 11.815, 16.401, 70.318), ml=(10.875, 10.875, 8.525),
    L=(0.269, 0.269, 0.216), r=(0.09817, 0.09817, 0.140), R=(0.21391, 0.21391, 0.2078), g=9.81,
)


def paper_model() -> np.ndarray:
    """MODEL vector of the paper's Section 5 machine (I_p = 1/2 m_p r1^2)."""
    m = np.zeros(L.MODEL_SIZE)
    p = PAPER_MACHINE
    m[L.MODEL_MP] = p["mp"]
    m[L.MODEL_MB1:L.MODEL_MB1 + 4] = p["mb"]
    m[L.MODEL_ML1:L.MODEL_ML1 + 3] = p["ml"]
    m[L.MODEL_IP] = 0.5 * p["mp"] * p["r"][0] ** 2
    m[L.MODEL_L1:L.MODEL_L1 + 3] = p["L"]
    m[L.MODEL_RP1:L.MODEL_RP1 + 3] = p["r"]
    m[L.MODEL_RB1:L.MODEL_RB1 + 3] = p["R"]
    m[L.MODEL_G] = p["g"]
    return m


def jacobian_twin(model: np.ndarray, pose) -> np.ndarray:
    """J (4, 3) from the errata's formula (section 2), zs_dot = J qd."""
    y, _, beta = pose
    l1, l2, l3 = model[L.MODEL_L1:L.MODEL_L1 + 3]
    r1, r2, r3 = model[L.MODEL_RP1:L.MODEL_RP1 + 3]
    b1, b2, b3 = model[L.MODEL_RB1:L.MODEL_RB1 + 3]
    e1, e2 = y - r1 + b1, y + r2 - b2
    a = b3 - r3 * np.cos(beta)
    d1 = e1 / np.sqrt(l1**2 - e1**2)
    d2 = e2 / np.sqrt(l2**2 - e2**2)
    d3 = a * r3 * np.sin(beta) / np.sqrt(l3**2 - a**2)
    return np.array([[-d1, 1, 0], [-d2, 1, 0], [0, 1, r3 * np.cos(beta) - d3], [-1, 0, 0]], float)


def ik_twin(model: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Slider positions (n, 4) of poses q (n, 3) from the errata's IK ('+' branch)."""
    q = np.atleast_2d(q)
    y, z, beta = q[:, 0], q[:, 1], q[:, 2]
    l1, l2, l3 = model[L.MODEL_L1:L.MODEL_L1 + 3]
    r1, r2, r3 = model[L.MODEL_RP1:L.MODEL_RP1 + 3]
    b1, b2, b3 = model[L.MODEL_RB1:L.MODEL_RB1 + 3]
    a = b3 - r3 * np.cos(beta)
    return np.stack([z + np.sqrt(l1**2 - (y - r1 + b1) ** 2), z + np.sqrt(l2**2 - (y + r2 - b2) ** 2),
                     z + r3 * np.sin(beta) + np.sqrt(l3**2 - a**2), -y], axis=1)


def random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    """Poses well inside the workspace: |y| < 0.12 m, |z| < 0.1 m, |beta| < 0.5 rad."""
    return rng.uniform([-0.12, -0.1, -0.5], [0.12, 0.1, 0.5], size=(n, 3))


# ----------------------------------------------------------------------------- allocation
def null_vector_twin(J: np.ndarray) -> np.ndarray:
    """Unit null vector of J^T (scipy.linalg.null_space), first significant component > 0."""
    ns = linalg.null_space(J.T)
    assert ns.shape[1] == 1
    n = ns[:, 0]
    first = np.flatnonzero(np.abs(n) > 1e-6 * np.abs(n).max())[0]
    return n if n[first] > 0 else -n


def min_norm_twin(J: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """F = pinv(J^T) tau."""
    return np.linalg.pinv(J.T) @ tau


def bounds_twin(fmin, fmax, preload):
    lo = np.array(fmin, float).copy()
    hi = np.array(fmax, float).copy()
    for i, p in enumerate(preload):
        if p > 0:
            lo[i] = max(lo[i], p)
        elif p < 0:
            hi[i] = min(hi[i], p)
    return lo, hi


def is_feasible_twin(J, tau, lo, hi) -> bool:
    """linprog: does some F in [lo, hi] satisfy J^T F = tau?"""
    res = optimize.linprog(np.zeros(4), A_eq=J.T, b_eq=tau, bounds=list(zip(lo, hi)),
                           method="highs")
    return res.status == 0


def bounded_feasible_twin(J, tau, lo, hi) -> np.ndarray:
    """Minimum ||F|| with J^T F = tau in the box (SLSQP from the clipped pinv solution)."""
    x0 = np.clip(min_norm_twin(J, tau), lo, hi)
    res = optimize.minimize(
        lambda f: f @ f, x0, jac=lambda f: 2 * f, method="SLSQP",
        bounds=list(zip(lo, hi)),
        constraints=[{"type": "eq", "fun": lambda f: J.T @ f - tau, "jac": lambda f: J.T}],
        options={"ftol": 1e-15, "maxiter": 500},
    )
    return res.x


def lam_grid_twin(J, tau, lo, hi, n_grid=200001, span=None) -> np.ndarray:
    """Dense grid on lam along F0 + lam n: the admissible point of smallest norm."""
    f0 = min_norm_twin(J, tau)
    n = null_vector_twin(J)
    span = span or 4 * (np.abs(f0).max() + np.abs(np.r_[lo, hi][np.isfinite(np.r_[lo, hi])]).max())
    lam = np.linspace(-span, span, n_grid)
    F = f0[None, :] + lam[:, None] * n[None, :]
    ok = np.all((F >= lo - 1e-9) & (F <= hi + 1e-9), axis=1)
    assert ok.any()
    k = np.argmin(np.where(ok, np.abs(lam), np.inf))
    return F[k]


def box_lsq_twin(J, tau, lo, hi):
    """lsq_linear: least ||J^T F - tau|| in the box; returns (F, residual)."""
    res = optimize.lsq_linear(J.T, tau, bounds=(lo, hi), method="bvls", tol=1e-14)
    return res.x, float(np.linalg.norm(J.T @ res.x - tau))


# ----------------------------------------------------------------------------- trajectory
def quintic(u):
    """h, dh/du, d2h/du2 of 10u^3 - 15u^4 + 6u^5 (u clipped to [0, 1])."""
    u = np.clip(u, 0.0, 1.0)
    return (10 * u**3 - 15 * u**4 + 6 * u**5, 30 * u**2 - 60 * u**3 + 30 * u**4,
            60 * u - 180 * u**2 + 120 * u**3)


def _circle_points(traj, theta, dtheta, ddtheta):
    c = traj[L.TRAJ_CENTER:L.TRAJ_CENTER + 2]
    r = traj[L.TRAJ_RADIUS]
    q = np.stack([c[0] + r * np.cos(theta), c[1] + r * np.sin(theta),
                  np.full_like(theta, traj[L.TRAJ_BETA])], axis=-1)
    qd = np.stack([-r * np.sin(theta) * dtheta, r * np.cos(theta) * dtheta,
                   np.zeros_like(theta)], axis=-1)
    qdd = np.stack([-r * np.cos(theta) * dtheta**2 - r * np.sin(theta) * ddtheta,
                    -r * np.sin(theta) * dtheta**2 + r * np.cos(theta) * ddtheta,
                    np.zeros_like(theta)], axis=-1)
    return q, qd, qdd


def target_twin(run, kind, t):
    """The target trajectory (no lead-in, no hold before T0) at times t (n,) of a :class:`Run`."""
    traj, start = run
    t = np.asarray(t, float)
    tt = t - start[L.START_T0]
    if kind == L.TRAJ_KIND_CIRCLE:
        w = 2 * np.pi * traj[L.TRAJ_FREQ]
        return _circle_points(traj, w * tt + traj[L.TRAJ_PHASE], np.full_like(tt, w),
                              np.zeros_like(tt))
    if kind == L.TRAJ_KIND_POINTS:
        n = int(traj[L.TRAJ_NPOINTS])
        move, dwell = traj[L.TRAJ_MOVE_T], traj[L.TRAJ_DWELL_T]
        k = np.floor(tt / (move + dwell))
        s, ds, dds = quintic((tt - k * (move + dwell) - dwell) / move)
        step = 2 * np.pi / n
        return _circle_points(traj, traj[L.TRAJ_PHASE] + step * (k + s), step * ds / move,
                              step * dds / move**2)
    p0 = start[L.START_P0:L.START_P0 + 3]
    return np.tile(p0, (t.size, 1)), np.zeros((t.size, 3)), np.zeros((t.size, 3))


def reference_twin(run, kind, t):
    """Desired pose, velocity, acceleration (each (n, 3)) at times t (n,), with the lead-in."""
    t = np.atleast_1d(np.asarray(t, float))
    start = run.start
    p0 = start[L.START_P0:L.START_P0 + 3]
    t0, lead = start[L.START_T0], start[L.START_LEAD]
    x, xd, xdd = target_twin(run, kind, t)
    if lead > 0:
        h, h1, h2 = quintic((t - t0) / lead)
        h1, h2 = h1 / lead, h2 / lead**2
    else:
        h, h1, h2 = np.ones_like(t), np.zeros_like(t), np.zeros_like(t)
    h, h1, h2 = h[:, None], h1[:, None], h2[:, None]
    d = x - p0
    q = p0 + h * d
    qd = h1 * d + h * xd
    qdd = h2 * d + 2 * h1 * xd + h * xdd
    before = (t < t0)[:, None]
    q = np.where(before, p0, q)
    qd = np.where(before, 0.0, qd)
    qdd = np.where(before, 0.0, qdd)
    return q, qd, qdd


class Run(NamedTuple):
    """A trajectory's parameters (TRAJ_SIZE,) and a run's start (START_SIZE,)."""

    traj: np.ndarray
    start: np.ndarray


def with_start(run: Run, **kw) -> Run:
    """A copy of ``run`` with start keys (``p0``, ``t0``, ``lead_t``) replaced."""
    start = run.start.copy()
    names = {"p0": (L.START_P0, 3), "t0": (L.START_T0, 1), "lead_t": (L.START_LEAD, 1)}
    for key, value in kw.items():
        off, size = names[key]
        start[off:off + size] = value
    return Run(run.traj.copy(), start)


def make_traj(**kw) -> Run:
    """A TRAJ vector with the paper's defaults (R = 0.05 m, 1 Hz, 12 points), overridable,
    and a start (``p0``, ``t0``, ``lead_t``; zeros by default)."""
    starts = {k: kw.pop(k) for k in ("p0", "t0", "lead_t") if k in kw}
    traj = np.zeros(L.TRAJ_SIZE)
    traj[L.TRAJ_RADIUS] = 0.05
    traj[L.TRAJ_FREQ] = 1.0
    traj[L.TRAJ_NPOINTS] = 12
    traj[L.TRAJ_MOVE_T] = 0.5
    traj[L.TRAJ_DWELL_T] = 0.5
    names = {"center": (L.TRAJ_CENTER, 2), "radius": (L.TRAJ_RADIUS, 1),
             "freq": (L.TRAJ_FREQ, 1), "phase": (L.TRAJ_PHASE, 1), "beta": (L.TRAJ_BETA, 1),
             "npoints": (L.TRAJ_NPOINTS, 1), "move_t": (L.TRAJ_MOVE_T, 1),
             "dwell_t": (L.TRAJ_DWELL_T, 1)}
    for key, value in kw.items():
        off, size = names[key]
        traj[off:off + size] = value
    return with_start(Run(traj, np.zeros(L.START_SIZE)), **starts)
