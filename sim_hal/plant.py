"""The simulated manipulator: rigid-body dynamics, actuators, friction, disturbance, encoders.

State ``pstate`` (PS_SIZE,) = ``[y, z, beta, ydot, zdot, betadot, t]`` (rtctl.layout PS_*);
extras ``plant`` (PL_SIZE,) (PL_*): friction, saturation, disturbance, encoders, substep. The
equations of motion, with the model kernels of :mod:`rtctl.dynamics`::

    M(q) qdd + C(q, qd) qd + G(q) = J^T (F_sat - F_fric) - tau_d(t)
    F_sat  = clip(F, -PL_FSAT, +PL_FSAT)
    F_fric = visc * zsdot + coul * tanh(zsdot / v_eps),  zsdot = J qd   (sign() if v_eps <= 0)
    tau_d  = amp * sin(2 pi freq t + phase) + bias                       (per axis y, z, beta)

:func:`plant_step` integrates with fixed-step RK4 (substep PL_DT_SUB, the last one shortened
to land on ``t_end``), forces held constant. Time is the plant's own (``pstate[PS_T]``): no
wall clock. :func:`plant_measure` models the encoders: IK of the true pose + PL_ENC_OFFSET +
Gaussian noise of PL_NOISE counts, rounded to whole counts of 1/PL_CPM m (PL_CPM = 0: no
quantisation, and then the noise must be 0). The noise comes from a xorshift128+ generator
whose (2,) uint64 state is passed in (:func:`rng_seed`), so plants are independent and a seed
reproduces a run.
"""

from __future__ import annotations

import math

import numpy as np

from rtctl._jit import kernel
from rtctl.dynamics import gravity_terms, inertia_terms, kinetic_energy, potential_energy
from rtctl.kinematics import check_model, inverse_kinematics, leg_terms, solve_spd3
from rtctl.layout import (
    MODEL_RP3, PL_COUL, PL_CPM, PL_DIST_AMP, PL_DIST_BIAS, PL_DIST_FREQ, PL_DIST_PHASE, PL_DT_SUB,
    PL_ENC_OFFSET, PL_FSAT, PL_NOISE, PL_SIZE, PL_VEPS, PL_VISC, PS_Q, PS_QD, PS_SIZE, PS_T,
    ST_BAD_INPUT, ST_NONFINITE, ST_OK, ST_SINGULAR,
)

#: minimum scratch length [float64] of the plant kernels
PLANT_WS_MIN = 64


@kernel
def _net_slider_force(plant, i, force, zsdot):
    """Saturated actuator force minus friction on slider ``i`` [N]."""
    fs = plant[PL_FSAT + i]
    f = min(max(force, -fs), fs)
    veps = plant[PL_VEPS]
    if veps > 0.0:
        sgn = math.tanh(zsdot / veps)
    else:
        sgn = 1.0 if zsdot > 0.0 else (-1.0 if zsdot < 0.0 else 0.0)
    return f - plant[PL_VISC + i] * zsdot - plant[PL_COUL + i] * sgn


@kernel
def _disturbance(plant, i, t):
    """tau_d component ``i`` at time ``t`` [N or N m]."""
    return (plant[PL_DIST_AMP + i] * math.sin(2.0 * math.pi * plant[PL_DIST_FREQ + i] * t
                                              + plant[PL_DIST_PHASE + i])
            + plant[PL_DIST_BIAS + i])


@kernel
def plant_derivative(model, plant, x, forces, t, ws, out_xdot):
    """State derivative ``[qd, qdd]`` of the plant.

    Parameters
    ----------
    model : (MODEL_SIZE,) float64, the plant's MODEL_* vector.
    plant : (PL_SIZE,) float64, the PL_* extras.
    x : (6,) float64, ``[q, qd]`` [m, m, rad, m/s, m/s, rad/s].
    forces : (4,) float64, commanded slider forces [N].
    t : float, plant time [s] (for the disturbance).
    ws : (>= PLANT_WS_MIN,) float64 scratch (unused at present).
    out_xdot : (6,) float64, modified in place.

    Returns
    -------
    int : ST_OK; ST_SINGULAR outside the workspace or with M not positive definite,
    ST_NONFINITE for non-finite x or forces (out_xdot untouched in both cases).
    """
    for i in range(6):
        if not math.isfinite(x[i]):
            return ST_NONFINITE
    for i in range(4):
        if math.isnan(forces[i]):
            return ST_NONFINITE
    y, b, yd, zd, bd = x[0], x[2], x[3], x[4], x[5]
    st, m11, m12, m22, m23, m33, a, bb, c, d = inertia_terms(model, y, b)
    if st != ST_OK:
        return st
    _, _, _, _, _, _, _, d1, d2, d3, _ = leg_terms(model, y, b)
    _, g1, g2, g3 = gravity_terms(model, y, b)
    k3 = model[MODEL_RP3] * math.cos(b) - d3
    f1 = _net_slider_force(plant, 0, forces[0], zd - d1 * yd)
    f2 = _net_slider_force(plant, 1, forces[1], zd - d2 * yd)
    f3 = _net_slider_force(plant, 2, forces[2], zd + k3 * bd)
    f4 = _net_slider_force(plant, 3, forces[3], -yd)
    # rhs = J^T f - tau_d - C qd - G, with C qd = [a yd^2/2, b yd^2 + c bd^2, d bd^2/2]
    r1 = -d1 * f1 - d2 * f2 - f4 - _disturbance(plant, 0, t) - 0.5 * a * yd * yd - g1
    r2 = f1 + f2 + f3 - _disturbance(plant, 1, t) - bb * yd * yd - c * bd * bd - g2
    r3 = k3 * f3 - _disturbance(plant, 2, t) - 0.5 * d * bd * bd - g3
    ok, a1, a2, a3 = solve_spd3(m11, m12, 0.0, m22, m23, m33, r1, r2, r3)
    if not ok:
        return ST_SINGULAR
    out_xdot[0], out_xdot[1], out_xdot[2] = yd, zd, bd
    out_xdot[3], out_xdot[4], out_xdot[5] = a1, a2, a3
    return ST_OK


@kernel
def _rk4_substep(model, plant, x, forces, t, h, ws):
    """One RK4 step of length ``h`` from ``x`` at ``t``; the new state goes to ``ws[36:42]``.

    ``ws[0:36]`` holds the four stages and the stage state. Returns the first stage status.
    """
    k1, k2, k3, k4 = ws[0:6], ws[6:12], ws[12:18], ws[18:24]
    xs, xn = ws[24:30], ws[36:42]
    st = plant_derivative(model, plant, x, forces, t, ws[42:], k1)
    if st:
        return st
    for i in range(6):
        xs[i] = x[i] + 0.5 * h * k1[i]
    st = plant_derivative(model, plant, xs, forces, t + 0.5 * h, ws[42:], k2)
    if st:
        return st
    for i in range(6):
        xs[i] = x[i] + 0.5 * h * k2[i]
    st = plant_derivative(model, plant, xs, forces, t + 0.5 * h, ws[42:], k3)
    if st:
        return st
    for i in range(6):
        xs[i] = x[i] + h * k3[i]
    st = plant_derivative(model, plant, xs, forces, t + h, ws[42:], k4)
    if st:
        return st
    for i in range(6):
        xn[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        if not math.isfinite(xn[i]):
            return ST_NONFINITE
    return leg_terms(model, xn[0], xn[2])[0]


@kernel
def plant_step(model, plant, pstate, forces, t_end, ws):
    """Advance the plant from ``pstate[PS_T]`` to ``t_end`` with the forces held constant.

    Parameters
    ----------
    model, plant : the plant's MODEL_* and PL_* vectors.
    pstate : (PS_SIZE,) float64, ``[q, qd, t]``, modified in place.
    forces : (4,) float64, slider forces [N] (zero-order hold over the interval).
    t_end : float, end time [s], >= pstate[PS_T].
    ws : (>= PLANT_WS_MIN,) float64 scratch.

    Returns
    -------
    int : ST_OK; ST_SINGULAR / ST_NONFINITE when a substep would leave the workspace or become
    non-finite (integration stops, pstate keeps the last good state and its time);
    ST_BAD_INPUT for ``t_end < t``, a non-finite ``t_end`` or ``PL_DT_SUB <= 0``.
    """
    t0, h = pstate[PS_T], plant[PL_DT_SUB]
    if not (math.isfinite(t_end) and math.isfinite(t0) and h > 0.0 and t_end >= t0):
        return ST_BAD_INPUT
    for i in range(4):
        if math.isnan(forces[i]):
            return ST_NONFINITE
    if t_end == t0:
        return ST_OK
    n = max(1, int(math.ceil((t_end - t0) / h - 1e-6)))
    x, xn = pstate[PS_Q:PS_QD + 3], ws[36:42]
    for i in range(n):
        ti = t0 + i * h
        hh = h if i < n - 1 else t_end - ti
        st = _rk4_substep(model, plant, x, forces, ti, hh, ws)
        if st:
            return st
        for j in range(6):
            x[j] = xn[j]
        pstate[PS_T] = ti + hh if i < n - 1 else t_end
    return ST_OK


@kernel
def _next_uniform(rng_state):
    """xorshift128+: a uniform draw in (0, 1], advancing ``rng_state`` (2,) uint64 in place."""
    s1 = rng_state[0]
    s0 = rng_state[1]
    rng_state[0] = s0
    s1 ^= s1 << np.uint64(23)
    s1 = s1 ^ s0 ^ (s1 >> np.uint64(17)) ^ (s0 >> np.uint64(26))
    rng_state[1] = s1
    # (s1 + s0) mod 2^64 >> 11, summed in pieces so that no step wraps around
    low = np.uint64(2047)
    carry = ((s1 & low) + (s0 & low)) >> np.uint64(11)
    r = ((s1 >> np.uint64(11)) + (s0 >> np.uint64(11)) + carry) & np.uint64(9007199254740991)
    return (float(r) + 1.0) * (1.0 / 9007199254740992.0)


@kernel
def plant_measure(model, plant, pstate, rng_state, ws, out_zs):
    """Encoder readings of the four sliders.

    Parameters
    ----------
    model, plant : the plant's MODEL_* and PL_* vectors.
    pstate : (PS_SIZE,) float64, the plant state (only the pose is used).
    rng_state : (2,) uint64, generator state from :func:`rng_seed`, advanced in place
        (4 uniform draws per call, Box-Muller).
    ws : (>= PLANT_WS_MIN,) float64 scratch; ws[0:4] receives the true slider positions.
    out_zs : (4,) float64, modified in place: readings [m], whole multiples of 1/PL_CPM.

    Returns
    -------
    int : ST_OK; ST_SINGULAR outside the workspace (readings finite); ST_NONFINITE for a
    non-finite pose; ST_BAD_INPUT if PL_NOISE > 0 on a slider with PL_CPM = 0 (noise skipped).
    """
    st = inverse_kinematics(model, pstate[PS_Q:PS_Q + 3], ws[0:4])
    if st & ST_NONFINITE:
        return st
    for k in range(2):
        u1 = _next_uniform(rng_state)
        u2 = _next_uniform(rng_state)
        rad = math.sqrt(-2.0 * math.log(u1))
        ws[4 + 2 * k] = rad * math.cos(2.0 * math.pi * u2)
        ws[5 + 2 * k] = rad * math.sin(2.0 * math.pi * u2)
    for i in range(4):
        z = ws[i] + plant[PL_ENC_OFFSET + i]
        cpm, sigma = plant[PL_CPM + i], plant[PL_NOISE + i]
        if cpm > 0.0:
            out_zs[i] = np.floor(z * cpm + sigma * ws[4 + i] + 0.5) / cpm
        else:
            if sigma != 0.0:
                st |= ST_BAD_INPUT
            out_zs[i] = z
    return st


# ----------------------------------------------------------------------------- Python helpers
_MASK64 = (1 << 64) - 1


def rng_seed(seed: int) -> np.ndarray:
    """A (2,) uint64 xorshift128+ state from ``seed`` (int >= 0) by splitmix64."""
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed = {seed!r}: allowed an integer >= 0")
    x, out = int(seed) & _MASK64, []
    for _ in range(2):
        x = (x + 0x9E3779B97F4A7C15) & _MASK64
        z = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
        out.append(z ^ (z >> 31))
    if out[0] == 0 and out[1] == 0:
        out[1] = 1
    return np.array(out, dtype=np.uint64)


def plant_params(*, viscous=0.0, coulomb=0.0, smoothing_speed=1e-3, force_saturation=np.inf,
                 counts_per_metre=0.0, noise_counts=0.0, dist_amplitude=0.0, dist_frequency=0.0,
                 dist_phase=0.0, dist_bias=0.0, substep=1e-4, encoder_offset=0.0) -> np.ndarray:
    """A PL_* vector (PL_SIZE,); scalars broadcast to the 4 sliders / 3 axes.

    Defaults: an ideal plant (no friction, no saturation, no disturbance, exact encoders,
    substep 1e-4 s). Raises ValueError naming the argument for a negative or non-finite value
    (force_saturation may be inf) or ``substep <= 0``.
    """
    p = np.zeros(PL_SIZE)
    spec = [("viscous", viscous, PL_VISC, 4), ("coulomb", coulomb, PL_COUL, 4),
            ("smoothing_speed", smoothing_speed, PL_VEPS, 1),
            ("force_saturation", force_saturation, PL_FSAT, 4),
            ("counts_per_metre", counts_per_metre, PL_CPM, 4),
            ("noise_counts", noise_counts, PL_NOISE, 4), ("dist_amplitude", dist_amplitude,
                                                          PL_DIST_AMP, 3),
            ("dist_frequency", dist_frequency, PL_DIST_FREQ, 3), ("dist_phase", dist_phase,
                                                                  PL_DIST_PHASE, 3),
            ("dist_bias", dist_bias, PL_DIST_BIAS, 3), ("substep", substep, PL_DT_SUB, 1),
            ("encoder_offset", encoder_offset, PL_ENC_OFFSET, 4)]
    signed = {"dist_phase", "dist_bias", "encoder_offset"}
    for name, value, off, n in spec:
        v = np.broadcast_to(np.asarray(value, dtype=np.float64), (n,))
        if np.any(np.isnan(v)) or (name != "force_saturation" and not np.all(np.isfinite(v))):
            raise ValueError(f"{name} = {v.tolist()}: must be finite")
        if name not in signed and np.any(v < 0.0):
            raise ValueError(f"{name} = {v.tolist()}: allowed range >= 0")
        p[off:off + n] = v
    if not p[PL_DT_SUB] > 0.0:
        raise ValueError(f"substep = {substep!r}: allowed range > 0 s")
    bad = (p[PL_NOISE:PL_NOISE + 4] > 0) & (p[PL_CPM:PL_CPM + 4] == 0)
    if np.any(bad):
        raise ValueError(f"noise_counts = {p[PL_NOISE:PL_NOISE + 4].tolist()}: needs "
                         "counts_per_metre > 0 on the same slider")
    return p


def plant_state(pose, qd=(0.0, 0.0, 0.0), t: float = 0.0) -> np.ndarray:
    """A pstate vector (PS_SIZE,) = [pose, qd, t]."""
    s = np.zeros(PS_SIZE)
    s[PS_Q:PS_Q + 3] = pose
    s[PS_QD:PS_QD + 3] = qd
    s[PS_T] = t
    if not np.all(np.isfinite(s)):
        raise ValueError(f"pstate = {s.tolist()}: every element must be finite")
    return s


def plant_energy(model, pstate) -> tuple[float, float]:
    """``(T, U)`` [J]: kinetic and potential energy of the plant state (NaN outside)."""
    m = check_model(model)
    s = np.ascontiguousarray(pstate, dtype=np.float64)
    if s.shape != (PS_SIZE,):
        raise ValueError(f"pstate: shape {s.shape}, expected ({PS_SIZE},)")
    q, qd = s[PS_Q:PS_Q + 3].copy(), s[PS_QD:PS_QD + 3].copy()
    return float(kinetic_energy(m, q, qd)), float(potential_energy(m, q))


def plant_step_checked(model, plant, pstate, forces, t_end: float) -> np.ndarray:
    """Advance a copy of ``pstate`` to ``t_end``; raises ValueError on any non-OK status."""
    m = check_model(model)
    p = np.ascontiguousarray(plant, dtype=np.float64)
    if p.shape != (PL_SIZE,):
        raise ValueError(f"plant: shape {p.shape}, expected ({PL_SIZE},)")
    s = np.array(pstate, dtype=np.float64)
    f = np.ascontiguousarray(forces, dtype=np.float64)
    if f.shape != (4,):
        raise ValueError(f"forces: shape {f.shape}, expected (4,)")
    st = plant_step(m, p, s, f, float(t_end), np.zeros(PLANT_WS_MIN))
    if st:
        raise ValueError(f"plant_step to t_end = {t_end!r} s failed with status {st} at "
                         f"t = {s[PS_T]!r} s (state {s[:6].tolist()})")
    return s
