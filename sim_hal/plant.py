"""The simulated manipulator: rigid-body dynamics, actuators, friction, disturbance, encoders.

State ``pstate`` (PS_SIZE,) = ``[y, z, beta, ydot, zdot, betadot, t, F_amp1..F_amp4]``
(rtctl.model.layout PS_*); extras ``plant`` (PL_SIZE,) (PL_*): friction, saturation, disturbance,
encoders, substep, screw efficiency, force offset, amplifier bandwidth. The equations of
motion, with the model kernels of :mod:`rtctl.model.dynamics` (M and C include the reflected rotor
inertias MODEL_MRi) and the drive train of :mod:`rtctl.model.drive_train`::

    M(q) qdd + C(q, qd) qd + G(q) = J^T (eta F_amp + F_off - F_fric) - tau_d(t)
    dF_amp/dt = 2 pi f_a (F_sat - F_amp),  F_sat = clip(F, -PL_FSAT, +PL_FSAT)  (f_a = inf: F_sat)
    F_fric = visc * zsdot + coul * tanh(zsdot / v_eps),  zsdot = J qd   (sign() if v_eps <= 0)
    tau_d  = amp * sin(2 pi freq t + phase) + bias                       (per axis y, z, beta)

:func:`plant_step` integrates with fixed-step RK4 (substep PL_DT_SUB, the last one shortened
to land on ``t_end``), the command held constant; the lag is solved exactly over the step
(``F_amp(s) = F_sat + (F_amp(0) - F_sat) exp(-2 pi f_a s)``, evaluated at each RK4 stage). Time is the plant's own (``pstate[PS_T]``): no
wall clock. :func:`plant_measure` models the encoders: IK of the true pose + PL_ENC_OFFSET +
Gaussian noise of PL_NOISE counts, rounded to whole counts of 1/PL_CPM m (PL_CPM = 0: no
quantisation, and then the noise must be 0). The noise comes from a xorshift128+ generator
whose (2,) uint64 state is passed in (:func:`rng_seed`), so plants are independent and a seed
reproduces a run.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from rtctl.model._jit import kernel
from rtctl.model.drive_train import friction_force, lag_factor
from rtctl.model.dynamics import (
    coriolis9, gravity_of_legs, inertia_of_legs, kinetic_energy, mass_params, potential_energy,
)
from rtctl.model.kinematics import check_model
from rtctl.model.legs import geometry, legs, slider_positions, slider_rates, task_forces
from rtctl.model.linalg3 import solve_spd3
from rtctl.model.layout import (
    PL_AMP_BW, PL_COUL, PL_CPM, PL_DIST_AMP, PL_DIST_BIAS, PL_DIST_FREQ,
    PL_DIST_PHASE, PL_DT_SUB, PL_ENC_OFFSET, PL_ETA, PL_FOFF, PL_FSAT, PL_NOISE, PL_SIZE, PL_VEPS,
    PL_VISC, PS_FAMP, PS_Q, PS_QD, PS_SIZE, PS_T,
    ST_BAD_INPUT, ST_NONFINITE, ST_OK, ST_SINGULAR,
)

#: minimum scratch length [float64] of the plant kernels
PLANT_WS_MIN = 64


# The integration runs on tuples of floats (the plant's parameters read once per call as the
# named tuple PlantParams, the state and the RK4 stages as 6-tuples): no array crosses a call
# inside the substeps, and one evaluation of the legs per derivative serves M, C, G and J. The
# array kernels are adapters.

#: the PL_* vector by name (``pl`` of the tuple helpers): per-slider 4-tuples ``visc coul fsat
#: cpm noise enc_offset eta foff amp_bw``, per-axis 3-tuples ``dist_*``, scalars ``veps dt_sub``
PlantParams = namedtuple("PlantParams", "visc coul veps fsat cpm noise dist_amp dist_freq "
                                        "dist_phase dist_bias dt_sub enc_offset eta foff amp_bw")

@kernel(inline="always")
def _four(v, o):
    return (v[o], v[o + 1], v[o + 2], v[o + 3])


@kernel(inline="always")
def _three(v, o):
    return (v[o], v[o + 1], v[o + 2])


@kernel(inline="always")
def plant_of(plant):
    """The :data:`PlantParams` of a PL_* vector."""
    return PlantParams(_four(plant, PL_VISC), _four(plant, PL_COUL), plant[PL_VEPS],
                       _four(plant, PL_FSAT), _four(plant, PL_CPM), _four(plant, PL_NOISE),
                       _three(plant, PL_DIST_AMP), _three(plant, PL_DIST_FREQ),
                       _three(plant, PL_DIST_PHASE), _three(plant, PL_DIST_BIAS),
                       plant[PL_DT_SUB], _four(plant, PL_ENC_OFFSET), _four(plant, PL_ETA),
                       _four(plant, PL_FOFF), _four(plant, PL_AMP_BW))


@kernel
def saturated(force, limit):
    """``clip(force, -limit, limit)``: an amplifier's output limit PL_FSAT [N]."""
    return min(max(force, -limit), limit)


@kernel
def _net_slider_force(pl, i, force, zsdot):
    """Force on slider ``i`` [N]: the screw's share of the (saturated) amplifier force plus the
    offset, minus friction."""
    f = saturated(force, pl.fsat[i])
    fr = friction_force(pl.visc[i], pl.coul[i], pl.veps, zsdot)
    return pl.eta[i] * f + pl.foff[i] - fr


@kernel
def _disturbance(pl, i, t):
    """tau_d component ``i`` at time ``t`` [N or N m]."""
    amp, bias = pl.dist_amp[i], pl.dist_bias[i]
    # no sine: amp * sin(..) is a signed zero and adding it to bias gives bias + 0.0 (the
    # sign of the zero only matters when bias is -0.0), so the sine is skipped
    if amp == 0.0 and (bias != 0.0 or math.copysign(1.0, bias) > 0.0):
        return bias + 0.0
    return (amp * math.sin(2.0 * math.pi * pl.dist_freq[i] * t + pl.dist_phase[i])
            + bias)


@kernel
def plant_derivative_t(geo, mass, pl, x, forces, t):
    """:func:`plant_derivative` on tuples: ``(status, xdot)`` (``xdot`` = ``x`` when refused)."""
    for v in x:
        if not math.isfinite(v):
            return ST_NONFINITE, x
    for f in forces:
        if math.isnan(f):
            return ST_NONFINITE, x
    y, b, yd, zd, bd = x[0], x[2], x[3], x[4], x[5]
    lt = legs(geo, y, b)
    if lt.status & ST_NONFINITE:
        return lt.status, x
    mi = inertia_of_legs(geo, mass, lt)
    if mi.status != ST_OK:
        return mi.status, x
    gr = gravity_of_legs(geo, mass, lt)
    v = slider_rates(lt, yd, zd, bd)
    tf = task_forces(lt, _net_slider_force(pl, 0, forces[0], v[0]),
                     _net_slider_force(pl, 1, forces[1], v[1]),
                     _net_slider_force(pl, 2, forces[2], v[2]),
                     _net_slider_force(pl, 3, forces[3], v[3]))
    # rhs = J^T f - tau_d - C qd - G (C qd by the non-zero entries of C, row by row)
    cm = coriolis9(mi.a, mi.b, mi.c, mi.d, yd, bd)
    r1 = tf[0] - _disturbance(pl, 0, t) - cm[0] * yd - gr.g1
    r2 = tf[1] - _disturbance(pl, 1, t) - cm[3] * yd - cm[5] * bd - gr.g2
    r3 = tf[2] - _disturbance(pl, 2, t) - cm[8] * bd - gr.g3
    ok, a1, a2, a3 = solve_spd3(mi.m11, mi.m12, 0.0, mi.m22, mi.m23, mi.m33, r1, r2, r3)
    if not ok:
        return ST_SINGULAR, x
    return ST_OK, (yd, zd, bd, a1, a2, a3)


@kernel
def plant_derivative(model, plant, x, forces, t, ws, out_xdot):
    """State derivative ``[qd, qdd]`` of the plant.

    Parameters
    ----------
    model : (MODEL_SIZE,) float64, the plant's MODEL_* vector.
    plant : (PL_SIZE,) float64, the PL_* extras.
    x : (6,) float64, ``[q, qd]`` [m, m, rad, m/s, m/s, rad/s].
    forces : (4,) float64, the amplifiers' output forces F_amp [N] (saturated here, then
        times PL_ETA plus PL_FOFF at the slider).
    t : float, plant time [s] (for the disturbance).
    ws : (>= PLANT_WS_MIN,) float64 scratch (unused at present).
    out_xdot : (6,) float64, modified in place.

    Returns
    -------
    int : ST_OK; ST_SINGULAR outside the workspace or with M not positive definite,
    ST_NONFINITE for non-finite x or forces (out_xdot untouched in both cases).
    """
    st, xd = plant_derivative_t(geometry(model), mass_params(model), plant_of(plant),
                                (x[0], x[1], x[2], x[3], x[4], x[5]),
                                (forces[0], forces[1], forces[2], forces[3]), t)
    if st == ST_OK:
        for i in range(6):
            out_xdot[i] = xd[i]
    return st


@kernel
def _axpy6(x, a, k):
    """``x + a k`` for 6-tuples."""
    return (x[0] + a * k[0], x[1] + a * k[1], x[2] + a * k[2], x[3] + a * k[3], x[4] + a * k[4],
            x[5] + a * k[5])


@kernel
def _rk4_substep(geo, mass, pl, x, fa, fm, fb, t, h):
    """One RK4 step of length ``h`` from ``x`` at ``t`` with the amplifier forces ``fa``, ``fm``,
    ``fb`` at its start, middle and end: ``(status, new state)`` (the first stage status,
    ST_NONFINITE for a non-finite result, or the legs' status at the new pose)."""
    st, k1 = plant_derivative_t(geo, mass, pl, x, fa, t)
    if st:
        return st, x
    st, k2 = plant_derivative_t(geo, mass, pl, _axpy6(x, 0.5 * h, k1), fm, t + 0.5 * h)
    if st:
        return st, x
    st, k3 = plant_derivative_t(geo, mass, pl, _axpy6(x, 0.5 * h, k2), fm, t + 0.5 * h)
    if st:
        return st, x
    st, k4 = plant_derivative_t(geo, mass, pl, _axpy6(x, h, k3), fb, t + h)
    if st:
        return st, x
    w = h / 6.0
    xn = (x[0] + w * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
          x[1] + w * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
          x[2] + w * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
          x[3] + w * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
          x[4] + w * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
          x[5] + w * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]))
    for v in xn:
        if not math.isfinite(v):
            return ST_NONFINITE, x
    return legs(geo, xn[0], xn[2]).status, xn


@kernel
def plant_step(model, plant, pstate, forces, t_end, ws):
    """Advance the plant from ``pstate[PS_T]`` to ``t_end`` with the forces held constant.

    Parameters
    ----------
    model, plant : the plant's MODEL_* and PL_* vectors.
    pstate : (PS_SIZE,) float64, ``[q, qd, t, F_amp]``, modified in place.
    forces : (4,) float64, commanded forces [N] (zero-order hold over the interval), clipped
        to PL_FSAT; the amplifier state F_amp follows them with the lag of PL_AMP_BW.
    t_end : float, end time [s], >= pstate[PS_T].
    ws : (>= PLANT_WS_MIN,) float64 scratch (unused at present, kept for the contract).

    Returns
    -------
    int : ST_OK; ST_SINGULAR / ST_NONFINITE when a substep would leave the workspace or become
    non-finite (integration stops, pstate keeps the last good state and its time);
    ST_BAD_INPUT for ``t_end < t``, a non-finite ``t_end`` or ``PL_DT_SUB <= 0``;
    ST_NONFINITE for a NaN command or a non-finite amplifier state.
    """
    t0, h = pstate[PS_T], plant[PL_DT_SUB]
    if not (math.isfinite(t_end) and math.isfinite(t0) and h > 0.0 and t_end >= t0):
        return ST_BAD_INPUT
    for i in range(4):
        if math.isnan(forces[i]) or not math.isfinite(pstate[PS_FAMP + i]):
            return ST_NONFINITE
    if t_end == t0:
        return ST_OK
    geo, mass, pl = geometry(model), mass_params(model), plant_of(plant)
    fc = _clip4(pl, forces[0], forces[1], forces[2], forces[3])
    f0 = (pstate[PS_FAMP], pstate[PS_FAMP + 1], pstate[PS_FAMP + 2], pstate[PS_FAMP + 3])
    bw = pl.amp_bw
    # e: what is left of the initial error F_amp(0) - F_sat at the substep's start (0 without lag)
    e = (_lag0(bw[0]), _lag0(bw[1]), _lag0(bw[2]), _lag0(bw[3]))
    r = (lag_factor(bw[0], 0.5 * h), lag_factor(bw[1], 0.5 * h), lag_factor(bw[2], 0.5 * h),
         lag_factor(bw[3], 0.5 * h))
    x = (pstate[PS_Q], pstate[PS_Q + 1], pstate[PS_Q + 2], pstate[PS_QD], pstate[PS_QD + 1],
         pstate[PS_QD + 2])
    n = max(1, int(math.ceil((t_end - t0) / h - 1e-6)))
    for i in range(n):
        ti = t0 + i * h
        hh = h if i < n - 1 else t_end - ti
        if hh != h:
            r = (lag_factor(bw[0], 0.5 * hh), lag_factor(bw[1], 0.5 * hh),
                 lag_factor(bw[2], 0.5 * hh), lag_factor(bw[3], 0.5 * hh))
        em = (e[0] * r[0], e[1] * r[1], e[2] * r[2], e[3] * r[3])
        eb = (em[0] * r[0], em[1] * r[1], em[2] * r[2], em[3] * r[3])
        fb = _lagged4(fc, f0, eb)
        st, x = _rk4_substep(geo, mass, pl, x, _lagged4(fc, f0, e), _lagged4(fc, f0, em), fb,
                             ti, hh)
        if st:
            return st
        for j in range(6):
            pstate[PS_Q + j] = x[j]
        for j in range(4):
            pstate[PS_FAMP + j] = fb[j]
        pstate[PS_T] = ti + hh if i < n - 1 else t_end
        e = eb
    return ST_OK


@kernel(inline="always")
def _clip4(pl, f1, f2, f3, f4):
    """The command clipped to the amplifiers' limits PL_FSAT."""
    return (saturated(f1, pl.fsat[0]), saturated(f2, pl.fsat[1]), saturated(f3, pl.fsat[2]),
            saturated(f4, pl.fsat[3]))


@kernel(inline="always")
def _lag0(bw):
    """1 for a lagging amplifier (the state starts the step), 0 for an ideal one."""
    return 0.0 if math.isinf(bw) else 1.0


@kernel
def lagged(fc, f0, e):
    """An amplifier's output ``F_sat + (F_amp(0) - F_sat) e`` for the decay factor ``e`` of
    :func:`rtctl.model.drive_train.lag_factor` (exactly ``F_sat`` where ``e = 0``)."""
    return fc if e == 0.0 else fc + (f0 - fc) * e


@kernel(inline="always")
def _lagged4(fc, f0, e):
    """:func:`lagged` per slider."""
    return (lagged(fc[0], f0[0], e[0]), lagged(fc[1], f0[1], e[1]), lagged(fc[2], f0[2], e[2]),
            lagged(fc[3], f0[3], e[3]))


@kernel(inline="always")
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
    y, z, beta = pstate[PS_Q], pstate[PS_Q + 1], pstate[PS_Q + 2]
    geo = geometry(model)
    lt = legs(geo, y, beta)       # inverse_kinematics() of the true pose
    st = lt.status
    if st & ST_NONFINITE or not math.isfinite(z):
        return ST_NONFINITE
    ws[0], ws[1], ws[2], ws[3] = slider_positions(geo, lt, y, z)
    u1 = _next_uniform(rng_state)
    u2 = _next_uniform(rng_state)
    rad = math.sqrt(-2.0 * math.log(u1))
    n1, n2 = rad * math.cos(2.0 * math.pi * u2), rad * math.sin(2.0 * math.pi * u2)
    u1 = _next_uniform(rng_state)
    u2 = _next_uniform(rng_state)
    rad = math.sqrt(-2.0 * math.log(u1))
    noise = (n1, n2, rad * math.cos(2.0 * math.pi * u2), rad * math.sin(2.0 * math.pi * u2))
    pl = plant_of(plant)
    for i in range(4):
        zi = ws[i] + pl.enc_offset[i]
        cpm, sigma = pl.cpm[i], pl.noise[i]
        if cpm > 0.0:
            out_zs[i] = np.floor(zi * cpm + sigma * noise[i] + 0.5) / cpm
        else:
            if sigma != 0.0:
                st |= ST_BAD_INPUT
            out_zs[i] = zi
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
                 dist_phase=0.0, dist_bias=0.0, substep=1e-4, encoder_offset=0.0,
                 efficiency=1.0, force_offset=0.0, amplifier_bandwidth=np.inf) -> np.ndarray:
    """A PL_* vector (PL_SIZE,); scalars broadcast to the 4 sliders / 3 axes.

    Defaults: an ideal plant (no friction, no saturation, no disturbance, exact encoders,
    substep 1e-4 s, lossless screws, no force offset, no amplifier lag). ``efficiency`` must
    be in (0, 1], ``amplifier_bandwidth`` [Hz] > 0 (inf: no lag). Raises ValueError naming the argument for a negative or non-finite value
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
            ("encoder_offset", encoder_offset, PL_ENC_OFFSET, 4),
            ("efficiency", efficiency, PL_ETA, 4), ("force_offset", force_offset, PL_FOFF, 4),
            ("amplifier_bandwidth", amplifier_bandwidth, PL_AMP_BW, 4)]
    signed = {"dist_phase", "dist_bias", "encoder_offset", "force_offset"}
    may_be_inf = {"force_saturation", "amplifier_bandwidth"}
    for name, value, off, n in spec:
        v = np.broadcast_to(np.asarray(value, dtype=np.float64), (n,))
        if np.any(np.isnan(v)) or (name not in may_be_inf and not np.all(np.isfinite(v))):
            raise ValueError(f"{name} = {v.tolist()}: must be finite")
        if name not in signed and np.any(v < 0.0):
            raise ValueError(f"{name} = {v.tolist()}: allowed range >= 0")
        p[off:off + n] = v
    if not p[PL_DT_SUB] > 0.0:
        raise ValueError(f"substep = {substep!r}: allowed range > 0 s")
    eta, bw = p[PL_ETA:PL_ETA + 4], p[PL_AMP_BW:PL_AMP_BW + 4]
    if np.any(eta <= 0.0) or np.any(eta > 1.0):
        raise ValueError(f"efficiency = {eta.tolist()}: allowed range (0, 1]")
    if np.any(bw <= 0.0):
        raise ValueError(f"amplifier_bandwidth = {bw.tolist()}: allowed range > 0 Hz (inf: no lag)")
    bad = (p[PL_NOISE:PL_NOISE + 4] > 0) & (p[PL_CPM:PL_CPM + 4] == 0)
    if np.any(bad):
        raise ValueError(f"noise_counts = {p[PL_NOISE:PL_NOISE + 4].tolist()}: needs "
                         "counts_per_metre > 0 on the same slider")
    return p


def plant_state(pose, qd=(0.0, 0.0, 0.0), t: float = 0.0, amp_forces=0.0) -> np.ndarray:
    """A pstate vector (PS_SIZE,) = [pose, qd, t, amplifier forces (4) [N]]."""
    s = np.zeros(PS_SIZE)
    s[PS_Q:PS_Q + 3] = pose
    s[PS_QD:PS_QD + 3] = qd
    s[PS_T] = t
    s[PS_FAMP:PS_FAMP + 4] = amp_forces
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
                         f"t = {s[PS_T]!r} s (state {s[:6].tolist()}, amplifiers "
                         f"{s[PS_FAMP:PS_FAMP + 4].tolist()} N)")
    return s
