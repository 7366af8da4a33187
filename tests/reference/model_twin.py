"""Plain-NumPy twins of the model kernels (kinematics, dynamics, plant), for tests only.

The twins do not reuse the closed forms of the kernels. They start from the geometry: the
positions of every body point (platform centre, leg centres, leg ends, sliders) as functions
of the pose, written so that they accept complex poses. Exact first derivatives come from the
complex-step rule ``df/dq_k = Im f(q + i h e_k) / h`` (no cancellation, h = 1e-30):

* J is the complex-step Jacobian of the slider positions;
* M = sum_k m_k J_k^T J_k + I_p e_beta e_beta^T (+ the legs' rotation) with J_k the
  complex-step Jacobian of body point k;
* G = g sum_k m_k dz_k/dq; U = g sum_k m_k z_k;
* C from the Christoffel symbols of central differences of this M (second derivatives).

The forward-kinematics twin uses scipy.optimize.least_squares; the plant twin is a NumPy RK4.
"""

from __future__ import annotations

import numpy as np
from scipy import optimize

from rtctl.model import layout as L

PAPER_MACHINE = dict(
    mp=8.103, mb=(11.815, 11.815, 16.401, 70.318), ml=(10.875, 10.875, 8.525),
    L=(0.269, 0.269, 0.216), r=(0.09817, 0.09817, 0.140), R=(0.21391, 0.21391, 0.2078), g=9.81,
)

CS_STEP = 1e-30   # complex step
FD_STEP = 1e-6    # central-difference step for second derivatives


def paper_model(leg_rot: float = 0.0, g: float | None = None) -> np.ndarray:
    """MODEL vector (MODEL_SIZE,) of the paper's Section 5 machine, I_p = 1/2 m_p r1^2."""
    p = PAPER_MACHINE
    m = np.zeros(L.MODEL_SIZE)
    m[L.MODEL_MP] = p["mp"]
    m[L.MODEL_MB1:L.MODEL_MB4 + 1] = p["mb"]
    m[L.MODEL_ML1:L.MODEL_ML3 + 1] = p["ml"]
    m[L.MODEL_IP] = 0.5 * p["mp"] * p["r"][0] ** 2
    m[L.MODEL_L1:L.MODEL_L3 + 1] = p["L"]
    m[L.MODEL_RP1:L.MODEL_RP3 + 1] = p["r"]
    m[L.MODEL_RB1:L.MODEL_RB3 + 1] = p["R"]
    m[L.MODEL_G] = p["g"] if g is None else g
    m[L.MODEL_LEG_ROT] = leg_rot
    return m


def _geom(m):
    return (m[L.MODEL_L1:L.MODEL_L3 + 1], m[L.MODEL_RP1:L.MODEL_RP3 + 1],
            m[L.MODEL_RB1:L.MODEL_RB3 + 1])


# ----------------------------------------------------------------------------- geometry
def sliders(m, q):
    """Slider positions (4,) solving the three closure equations, '+' branch (complex-capable)."""
    ln, r, rb = _geom(m)
    y, z, b = q[0], q[1], q[2]
    p1, p2, p3 = np.array([0, y - r[0], z]), np.array([0, y + r[1], z]), \
        np.array([-r[2] * np.cos(b), y, z + r[2] * np.sin(b)])
    # |B_i - P_i| = L_i with B1 = [0, -R1, z1], B2 = [0, R2, z2], B3 = [-R3, y, z3]
    z1 = p1[2] + np.sqrt(ln[0] ** 2 - (p1[1] + rb[0]) ** 2)
    z2 = p2[2] + np.sqrt(ln[1] ** 2 - (p2[1] - rb[1]) ** 2)
    z3 = p3[2] + np.sqrt(ln[2] ** 2 - (p3[0] + rb[2]) ** 2)
    return np.array([z1, z2, z3, -y])


def body_points(m, q):
    """Named body points -> (position (3,), mass [kg]) as in the paper's energy model.

    Also returns the leg vectors ``B_i - P_i`` (for the legs' rotational energy).
    """
    ln, r, rb = _geom(m)
    y, z, b = q[0], q[1], q[2]
    zs = sliders(m, q)
    pts_p = [np.array([0, y - r[0], z]), np.array([0, y + r[1], z]),
             np.array([-r[2] * np.cos(b), y, z + r[2] * np.sin(b)])]
    pts_b = [np.array([0, -rb[0], zs[0]]), np.array([0, rb[1], zs[1]]),
             np.array([-rb[2], y, zs[2]])]
    ml = m[L.MODEL_ML1:L.MODEL_ML3 + 1]
    mb = m[L.MODEL_MB1:L.MODEL_MB4 + 1]
    points = {"platform": (np.array([0, y, z]), m[L.MODEL_MP])}
    for i in range(3):
        points[f"leg{i + 1}"] = ((pts_p[i] + pts_b[i]) / 2, ml[i])
    # sliders 1-3 move along Z (slider 3's Y travel is lumped in m_b4, as the paper does)
    points["slider1"] = (np.array([0, -rb[0], zs[0]]), mb[0])
    points["slider2"] = (np.array([0, rb[1], zs[1]]), mb[1])
    points["slider3"] = (np.array([-rb[2], 0 * y, zs[2]]), mb[2])
    points["slider4"] = (np.array([0, -zs[3], 0 * y]), mb[3])
    legs = [pts_b[i] - pts_p[i] for i in range(3)]
    return points, legs


def complex_step_jacobian(f, q):
    """d f / d q (len(f), 3) by the complex-step rule."""
    q = np.asarray(q, dtype=float)
    cols = []
    for k in range(3):
        qc = q.astype(complex)
        qc[k] += 1j * CS_STEP
        cols.append(np.imag(np.asarray(f(qc))) / CS_STEP)
    return np.stack(cols, axis=-1)


def ik_twin(m, q):
    z = sliders(m, np.asarray(q, dtype=float))
    if not np.all(np.isfinite(z)):
        raise ValueError("pose outside the workspace")
    return z


def jacobian_twin(m, q):
    return complex_step_jacobian(lambda qc: sliders(m, qc), q)


def jacobian_dot_twin(m, q, qd, h=1e-4):
    """dJ/dt along qd: fourth-order central differences of the complex-step J."""
    q, qd = np.asarray(q, float), np.asarray(qd, float)
    def jj(s):
        return jacobian_twin(m, q + s * h * qd)
    return (-jj(2) + 8 * jj(1) - 8 * jj(-1) + jj(-2)) / (12 * h)


def margins_twin(m, q):
    ln, r, rb = _geom(m)
    y, b = q[0], q[2]
    s = np.array([ln[0] ** 2 - (y - r[0] + rb[0]) ** 2, ln[1] ** 2 - (y + r[1] - rb[1]) ** 2,
                  ln[2] ** 2 - (rb[2] - r[2] * np.cos(b)) ** 2])
    return np.append(s / ln ** 2, np.linalg.cond(jacobian_twin(m, q)))


def fk_twin(m, zs, weights, guess):
    w = np.sqrt(np.asarray(weights, float))
    res = optimize.least_squares(lambda q: w * (ik_twin(m, q) - zs), guess,
                                 jac=lambda q: w[:, None] * jacobian_twin(m, q),
                                 xtol=1e-15, ftol=1e-15, gtol=1e-15, method="lm")
    return res.x


# ----------------------------------------------------------------------------- dynamics
def mass_matrix_twin(m, q):
    q = np.asarray(q, dtype=float)
    points, _ = body_points(m, q)
    mm = np.zeros((3, 3))
    for name, (_, mass) in points.items():
        jk = complex_step_jacobian(lambda qc, n=name: body_points(m, qc)[0][n][0], q)
        mm += mass * jk.T @ jk
    mm[2, 2] += m[L.MODEL_IP]
    # rotors: 1/2 m_r,i zs_i_dot^2 with zs_dot = J qd (complex-step J of the slider positions)
    mr = m[L.MODEL_MR1:L.MODEL_MR4 + 1]
    if np.any(mr):
        js = jacobian_twin(m, q)
        mm += js.T @ np.diag(mr) @ js
    if m[L.MODEL_LEG_ROT]:
        ml = m[L.MODEL_ML1:L.MODEL_ML3 + 1]
        for i in range(3):
            jr = complex_step_jacobian(lambda qc, i=i: body_points(m, qc)[1][i], q)
            mm += ml[i] / 12.0 * jr.T @ jr      # uniform rod: m L^2/12 omega^2 / 2
    return mm


def mass_matrix_derivatives_twin(m, q, h=FD_STEP):
    """dM/dq_k (3, 3, 3), index [k, i, j], by central differences."""
    q = np.asarray(q, dtype=float)
    out = np.zeros((3, 3, 3))
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        out[k] = (mass_matrix_twin(m, q + e) - mass_matrix_twin(m, q - e)) / (2 * h)
    return out


def coriolis_twin(m, q, qd):
    dm = mass_matrix_derivatives_twin(m, q)
    c = np.zeros((3, 3))
    for i in range(3):
        for j in range(3):
            for k in range(3):
                c[i, j] += 0.5 * (dm[k, i, j] + dm[j, i, k] - dm[i, j, k]) * qd[k]
    return c


def potential_twin(m, q):
    points, _ = body_points(m, q)
    return m[L.MODEL_G] * sum(mass * p[2] for n, (p, mass) in points.items() if n != "slider4")


def gravity_twin(m, q):
    return complex_step_jacobian(lambda qc: potential_twin(m, qc), q)


def kinetic_twin(m, q, qd):
    return 0.5 * qd @ mass_matrix_twin(m, q) @ qd


def drive_slider_force_twin(drive, jac, qd_ref, command):
    """The slider forces the controller's drive-train model expects from ``command`` (4,):
    ``eta F_cmd + F_off - (F_v v + F_c tanh(v / v_eps))`` at ``v = J qd_ref``; ``drive`` is the
    DRV_* vector."""
    v = jac @ np.asarray(qd_ref, float)
    fr = (drive[L.DRV_VISC:L.DRV_VISC + 4] * v
          + drive[L.DRV_COUL:L.DRV_COUL + 4] * np.tanh(v / drive[L.DRV_VEPS]))
    return (drive[L.DRV_ETA:L.DRV_ETA + 4] * np.asarray(command, float)
            + drive[L.DRV_FOFF:L.DRV_FOFF + 4] - fr)


# ----------------------------------------------------------------------------- plant
def disturbance_twin(plant, t):
    amp, freq = plant[L.PL_DIST_AMP:L.PL_DIST_AMP + 3], plant[L.PL_DIST_FREQ:L.PL_DIST_FREQ + 3]
    ph, bias = plant[L.PL_DIST_PHASE:L.PL_DIST_PHASE + 3], plant[L.PL_DIST_BIAS:L.PL_DIST_BIAS + 3]
    return amp * np.sin(2 * np.pi * freq * t + ph) + bias


def plant_derivative_twin(m, plant, x, forces, t):
    q, qd = x[:3], x[3:]
    jac = jacobian_twin(m, q)
    zsd = jac @ qd
    fsat = np.clip(forces, -plant[L.PL_FSAT:L.PL_FSAT + 4], plant[L.PL_FSAT:L.PL_FSAT + 4])
    fric = plant[L.PL_VISC:L.PL_VISC + 4] * zsd + plant[L.PL_COUL:L.PL_COUL + 4] * np.tanh(
        zsd / plant[L.PL_VEPS])
    tau = jac.T @ (fsat - fric) - disturbance_twin(plant, t)
    rhs = tau - coriolis_twin(m, q, qd) @ qd - gravity_twin(m, q)
    return np.concatenate([qd, np.linalg.solve(mass_matrix_twin(m, q), rhs)])


def rk4_twin(f, x0, t0, t1, h):
    """Fixed-step RK4 of ``xdot = f(t, x)`` from t0 to t1, the last step shortened."""
    x, t = np.array(x0, float), t0
    n = int(np.ceil((t1 - t0) / h - 1e-9))
    for i in range(n):
        hh = (t1 - t) if i == n - 1 else h
        k1 = f(t, x)
        k2 = f(t + hh / 2, x + hh / 2 * k1)
        k3 = f(t + hh / 2, x + hh / 2 * k2)
        k4 = f(t + hh, x + hh * k3)
        x = x + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t = t0 + (i + 1) * h if i < n - 1 else t1
    return x


# ----------------------------------------------------------------------------- sampling
WORKSPACE_BOX = np.array([0.12, 0.1, 0.5])   # |y| < 0.12 m, |z| < 0.1 m, |beta| < 0.5 rad


def random_poses(rng, n, box=WORKSPACE_BOX):
    """``n`` poses (n, 3) uniform in the box ``|q_i| < box_i`` (inside the paper's workspace)."""
    return rng.uniform(-1.0, 1.0, size=(n, 3)) * np.asarray(box)


def random_velocities(rng, n, scale=(0.5, 0.5, 2.0)):
    """``n`` velocities (n, 3) [m/s, m/s, rad/s], normal with the given standard deviations."""
    return rng.normal(size=(n, 3)) * np.asarray(scale)


def perturbed_model(rng, base=None, spread=0.15):
    """A machine with unequal legs: every mass, length and radius scaled by 1 +- spread."""
    m = (paper_model() if base is None else np.array(base, float)).copy()
    idx = list(range(L.MODEL_MP, L.MODEL_RB3 + 1))
    m[idx] *= 1.0 + rng.uniform(-spread, spread, size=len(idx))
    return m


# ----------------------------------------------------------------------------- encoders
_M64 = (1 << 64) - 1


class XorShift128Plus:
    """Python-int xorshift128+ with the same (0, 1] mapping as the plant's generator."""

    def __init__(self, state):
        self.s = [int(state[0]), int(state[1])]

    def uniform(self):
        s1, s0 = self.s
        self.s[0] = s0
        s1 = (s1 ^ (s1 << 23)) & _M64
        s1 = s1 ^ s0 ^ (s1 >> 17) ^ (s0 >> 26)
        self.s[1] = s1
        return (((s1 + s0) & _M64) >> 11) / 2.0 ** 53 + 2.0 ** -53

    def normals4(self):
        out = []
        for _ in range(2):
            u1, u2 = self.uniform(), self.uniform()
            rad = np.sqrt(-2.0 * np.log(u1))
            out += [rad * np.cos(2 * np.pi * u2), rad * np.sin(2 * np.pi * u2)]
        return np.array(out)


def measure_twin(m, plant, pose, gen):
    """Encoder readings: IK + offset + noise [counts], rounded to whole counts."""
    cpm = plant[L.PL_CPM:L.PL_CPM + 4]
    z = ik_twin(m, pose) + plant[L.PL_ENC_OFFSET:L.PL_ENC_OFFSET + 4]
    noise = gen.normals4() * plant[L.PL_NOISE:L.PL_NOISE + 4]
    counts = np.floor(z * np.where(cpm > 0, cpm, 1.0) + noise + 0.5)
    return np.where(cpm > 0, counts / np.where(cpm > 0, cpm, 1.0), z)
