"""Desired trajectories: circle, test points on the circle, hold; the lead-in that joins them.

All quantities SI: pose ``[y, z, beta]`` [m, m, rad], time [s]. ``traj`` is the TRAJ_* vector
of :mod:`rtctl.model.layout` (parameters, read only), ``kind`` one of the TRAJ_KIND_* values;
``start`` the START_* vector of the run (set at activation, kept in the controller state):
``P0 = start[START_P0:START_P0 + 3]``, ``T0 = start[START_T0]``, ``LEAD = start[START_LEAD]``;
``tt = t - T0``.

Targets (``X(t)``, beta = TRAJ_BETA for circle and points)::

    circle:  theta = 2 pi f tt + phase,  y = cy + R cos(theta),  z = cz + R sin(theta)
             (the paper: R = 0.05 m, f = 1 Hz, phase 0, centre 0: y = 0.05 cos 2 pi t, ...)
    points:  N test points, point i at theta_i = phase + 2 pi i / N (counterclockwise; P1 =
             (R, 0) for the paper's 12). Each segment of length dwell + move: dwell at P_k,
             then theta = theta_k + (2 pi / N) s(u), u = (tt - k seg - dwell) / move along the
             arc, s(u) = 10u^3 - 15u^4 + 6u^5; starts with a dwell at P1, cycles forever.
    hold:    P0.
    sines:   a sum of sines per axis in a smooth window around (centre, beta), at rest at
             both ends (:mod:`rtctl.control.sines`; the identification's excitation).

Lead-in (LEAD > 0): for 0 <= tt < LEAD the output is ``(1 - h) P0 + h X(t)``
with ``h = s(tt / LEAD)`` and the exact derivatives
``qd_dot = h' (X - P0) + h X'``, ``qd_ddot = h'' (X - P0) + 2 h' X' + h X''``; h, h' and h''
are 0, 0, 0 at the start and 1, 0, 0 at the end, so position, velocity and acceleration are
continuous at both ends and the reference starts at rest at P0. Before T0 the output holds P0.

:func:`plan_lead_in` (non-real-time, at activation) chooses LEAD so that the slider speeds and
accelerations along the blended reference respect the configured limits. When the target
itself exceeds a limit on some slider (the paper's 1 Hz circle of R = 0.05 m demands up to
|z4_dot| = 2 pi R f = 0.314 m/s > 0.2 m/s), the lead-in may reach, on that slider only, the
target's own peak plus a headroom (default 5 %): it never adds materially to what the target
demands anyway. The limits are not enforced on the target; :func:`plan_lead_in_report` says
whether the target is within them and :func:`plan_lead_in` logs a warning when it is not.
"""

from __future__ import annotations

import dataclasses
from collections import namedtuple

import numpy as np
import structlog

from rtctl.model import kinematics
from rtctl.model._jit import kernel
from rtctl.control.sines import sines_target
from rtctl.model.layout import (
    MODEL_SIZE, START_LEAD, START_P0, START_SIZE, START_T0, ST_BAD_INPUT, ST_NONFINITE, ST_OK,
    TRAJ_BETA, TRAJ_CENTER, TRAJ_DWELL_T, TRAJ_FREQ, TRAJ_KIND_CIRCLE, TRAJ_KIND_HOLD,
    TRAJ_KIND_POINTS, TRAJ_KIND_SINES, TRAJ_LEAD_MIN, TRAJ_MOVE_T, TRAJ_NPOINTS, TRAJ_PHASE,
    TRAJ_RADIUS, TRAJ_SINES_AMP, TRAJ_SINES_FREQ, TRAJ_SINES_PHASE, TRAJ_SINES_RAMP,
    TRAJ_SINES_T, TRAJ_SIZE, status_names,
)

log = structlog.get_logger(__name__)

TANGENT_SPEED_MIN = 1e-6  # [m/s] below this desired Y-Z speed the tangent angle is kept
_TWO_PI = 2.0 * np.pi
_KINDS = (TRAJ_KIND_CIRCLE, TRAJ_KIND_POINTS, TRAJ_KIND_HOLD, TRAJ_KIND_SINES)


# ----------------------------------------------------------------------------- kernels
# The reference is computed on tuples of floats (the TRAJ_* vector read once, as Traj): no
# array crosses a call, so it inlines into the fused cycle; the array kernels are adapters.
@kernel
def quintic(u):
    """``(s, ds/du, d2s/du2)`` of ``s = 10u^3 - 15u^4 + 6u^5``, u clipped to [0, 1]."""
    u = min(max(u, 0.0), 1.0)
    u2 = u * u
    return (u2 * u * (10.0 + u * (-15.0 + 6.0 * u)), 30.0 * u2 * (1.0 - u) * (1.0 - u),
            60.0 * u * (1.0 + u * (-3.0 + 2.0 * u)))


#: the TRAJ_* vector by name (``tr`` of :func:`reference_t`): ``center`` (y, z) and the
#: sines' ``sines_amp``, ``sines_freq``, ``sines_phase`` (axis-major 9-tuples); the rest floats
Traj = namedtuple("Traj", "center radius freq phase beta npoints move_t dwell_t lead_min "
                          "sines_t sines_ramp sines_amp sines_freq sines_phase")


@kernel(inline="always")
def traj_tuple(traj, o):
    """The :data:`Traj` of the TRAJ_* vector ``traj[o:o + TRAJ_SIZE]``."""
    return Traj((traj[o + TRAJ_CENTER], traj[o + TRAJ_CENTER + 1]), traj[o + TRAJ_RADIUS],
                traj[o + TRAJ_FREQ], traj[o + TRAJ_PHASE], traj[o + TRAJ_BETA],
                traj[o + TRAJ_NPOINTS], traj[o + TRAJ_MOVE_T], traj[o + TRAJ_DWELL_T],
                traj[o + TRAJ_LEAD_MIN], traj[o + TRAJ_SINES_T], traj[o + TRAJ_SINES_RAMP],
                _nine(traj, o + TRAJ_SINES_AMP), _nine(traj, o + TRAJ_SINES_FREQ),
                _nine(traj, o + TRAJ_SINES_PHASE))


@kernel(inline="always")
def _nine(v, o):
    return (v[o], v[o + 1], v[o + 2], v[o + 3], v[o + 4], v[o + 5], v[o + 6], v[o + 7], v[o + 8])


#: the run's start: ``p0`` (3-tuple) [m, m, rad], ``t0`` [s], ``lead`` [s] (START_* slots)
Start = namedtuple("Start", "p0 t0 lead")


@kernel(inline="always")
def start_tuple(v, o):
    """The :data:`Start` of the START_* vector ``v[o:o + START_SIZE]``."""
    return Start((v[o + START_P0], v[o + START_P0 + 1], v[o + START_P0 + 2]), v[o + START_T0],
                 v[o + START_LEAD])


@kernel
def _on_circle(tr, theta, w, wd):
    """Point at angle theta [rad] with angular rate w [rad/s] and acceleration wd [rad/s^2]:
    ``(q, qd, qdd)`` (3-tuples)."""
    r = tr.radius
    c = np.cos(theta)
    s = np.sin(theta)
    return ((tr.center[0] + r * c, tr.center[1] + r * s, tr.beta),
            (-r * s * w, r * c * w, 0.0),
            (-r * c * w * w - r * s * wd, -r * s * w * w + r * c * wd, 0.0))


@kernel
def _target(tr, p0, kind, tt, prev):
    """The target X(T0 + tt), tt >= 0, without lead-in: ``(status, q, qd, qdd)``; ``prev``
    (the three 3-tuples) is returned when the parameters are refused before any output."""
    if kind == TRAJ_KIND_CIRCLE:
        cyc = tr.freq * tt
        cyc -= np.floor(cyc)                      # keeps theta accurate for long runs
        w = _TWO_PI * tr.freq
        q, qd, qdd = _on_circle(tr, _TWO_PI * cyc + tr.phase, w, 0.0)
        return ST_OK, q, qd, qdd
    if kind == TRAJ_KIND_POINTS:
        npt = np.floor(tr.npoints + 0.5)
        move = tr.move_t
        dwell = tr.dwell_t
        if not (npt >= 1.0 and move > 0.0 and dwell >= 0.0):
            return ST_BAD_INPUT, prev[0], prev[1], prev[2]
        seg = dwell + move
        k = np.floor(tt / seg)
        local = tt - k * seg
        k -= npt * np.floor(k / npt)              # point index modulo N
        step = _TWO_PI / npt
        s, s1, s2 = quintic((local - dwell) / move)
        q, qd, qdd = _on_circle(tr, tr.phase + step * (k + s), step * s1 / move,
                                step * s2 / (move * move))
        return ST_OK, q, qd, qdd
    if kind == TRAJ_KIND_SINES:
        ramp = tr.sines_ramp
        dur = tr.sines_t
        if not (ramp > 0.0 and dur >= 2.0 * ramp):
            return ST_BAD_INPUT, prev[0], prev[1], prev[2]
        q, qd, qdd = sines_target(tr, tt, quintic(tt / ramp), quintic((dur - tt) / ramp), ramp)
        return ST_OK, q, qd, qdd
    zero = (0.0, 0.0, 0.0)
    return (ST_OK if kind == TRAJ_KIND_HOLD else ST_BAD_INPUT), p0, zero, zero


@kernel
def _blend(h, h1, h2, p, x, xd, xdd):
    """One axis of the lead-in blend: ``(q, qd, qdd)`` from P0 ``p`` and the target's values."""
    d = x - p
    return p + h * d, h1 * d + h * xd, h2 * d + 2.0 * h1 * xd + h * xdd


@kernel
def reference_t(tr, start, kind, t, prev):
    """:func:`reference` on the :data:`Traj` ``tr`` of :func:`traj_tuple` and the :data:`Start`
    ``start``: ``(status, qd, qd_dot, qd_ddot)`` (3-tuples). ``prev`` = the output's values
    before the call (see _target)."""
    st = ST_OK
    for v in (tr.center + (tr.radius, tr.freq, tr.phase, tr.beta, tr.npoints, tr.move_t,
                           tr.dwell_t, tr.lead_min, tr.sines_t, tr.sines_ramp)
              + tr.sines_amp + tr.sines_freq + tr.sines_phase):         # every TRAJ_* value
        if not np.isfinite(v):
            st = ST_NONFINITE
    p = start.p0
    lead = start.lead
    if not (np.isfinite(p[0]) and np.isfinite(p[1]) and np.isfinite(p[2])
            and np.isfinite(start.t0) and np.isfinite(lead) and np.isfinite(t)):
        st = ST_NONFINITE
    tt = t - start.t0
    if st == ST_OK and not lead >= 0.0:
        st = ST_BAD_INPUT
    if st == ST_OK and tt >= 0.0:
        st, q, qd, qdd = _target(tr, p, kind, tt, prev)
        if st == ST_OK and tt < lead:
            h, h1, h2 = quintic(tt / lead)
            h1 /= lead
            h2 /= lead * lead
            y = _blend(h, h1, h2, p[0], q[0], qd[0], qdd[0])
            z = _blend(h, h1, h2, p[1], q[1], qd[1], qdd[1])
            b = _blend(h, h1, h2, p[2], q[2], qd[2], qdd[2])
            q, qd, qdd = (y[0], z[0], b[0]), (y[1], z[1], b[1]), (y[2], z[2], b[2])
        for i in range(3):
            if not (np.isfinite(q[i]) and np.isfinite(qd[i]) and np.isfinite(qdd[i])):
                st = ST_NONFINITE
        if st == ST_OK:
            return ST_OK, q, qd, qdd
    # before T0, or on any fault: P0 at rest
    zero = (0.0, 0.0, 0.0)
    return (st, (p[0] if np.isfinite(p[0]) else 0.0, p[1] if np.isfinite(p[1]) else 0.0,
                 p[2] if np.isfinite(p[2]) else 0.0), zero, zero)


@kernel
def reference(traj, start, kind, t, out_qd, out_qd_dot, out_qd_ddot):
    """Desired pose, velocity and acceleration at controller time ``t``.

    Parameters
    ----------
    traj : (TRAJ_SIZE,) float64
        Trajectory parameters (TRAJ_* of rtctl.model.layout).
    start : (START_SIZE,) float64
        The run's start (START_*): start pose P0, start time T0, lead-in duration.
    kind : int
        TRAJ_KIND_CIRCLE, TRAJ_KIND_POINTS or TRAJ_KIND_HOLD.
    t : float
        Controller time [s].
    out_qd, out_qd_dot, out_qd_ddot : (3,) float64, modified in place
        Desired pose [m, m, rad], velocity [m/s, m/s, rad/s], acceleration [m/s^2, m/s^2,
        rad/s^2].

    Returns
    -------
    int
        ``ST_OK``; ``ST_NONFINITE`` (non-finite t, trajectory parameter or output) or
        ``ST_BAD_INPUT`` (unknown kind, N < 1, move time <= 0, dwell or lead-in < 0). On a
        non-zero status the output is P0 at rest (zeros where P0 is not finite).
    """
    prev = ((out_qd[0], out_qd[1], out_qd[2]), (out_qd_dot[0], out_qd_dot[1], out_qd_dot[2]),
            (out_qd_ddot[0], out_qd_ddot[1], out_qd_ddot[2]))
    st, q, qd, qdd = reference_t(traj_tuple(traj, 0), start_tuple(start, 0), kind, t, prev)
    out_qd[0], out_qd[1], out_qd[2] = q
    out_qd_dot[0], out_qd_dot[1], out_qd_dot[2] = qd
    out_qd_ddot[0], out_qd_ddot[1], out_qd_ddot[2] = qdd
    return st


@kernel
def tangent_angle_t(vy, vz, alpha_prev):
    """:func:`tangent_angle` from the desired Y-Z velocity ``(vy, vz)``."""
    if np.isfinite(vy) and np.isfinite(vz) and vy * vy + vz * vz > TANGENT_SPEED_MIN**2:
        return np.arctan2(vz, vy)
    return alpha_prev if np.isfinite(alpha_prev) else 0.0


@kernel
def tangent_angle(qd_dot, qd_ddot, alpha_prev):
    """Tangent angle ``alpha = atan2(zdot_d, ydot_d)`` of the desired path [rad].

    Parameters
    ----------
    qd_dot : (3,) float64
        Desired velocity [m/s, m/s, rad/s]; only the Y-Z part is used.
    qd_ddot : (3,) float64
        Desired acceleration; part of the contract, not used: near a stop the acceleration
        points backwards, so it cannot stand in for the direction of motion.
    alpha_prev : float
        The last valid angle [rad], kept while the Y-Z speed is below TANGENT_SPEED_MIN
        (dwell, hold, the first instants of the lead-in) or the velocity is not finite.

    Returns
    -------
    float
        alpha in (-pi, pi] (0.0 if it would be kept but alpha_prev is not finite).
    """
    return tangent_angle_t(qd_dot[0], qd_dot[1], alpha_prev)


@kernel
def _slider_rates_grid(model, traj, start, kind, t_grid, J, Jd, q, qd, qdd, out_speed,
                       out_accel):
    """Largest |slider speed| (J qd) and |slider acceleration| (J qdd + Jd qd) over t_grid."""
    st = ST_OK
    for i in range(4):
        out_speed[i] = 0.0
        out_accel[i] = 0.0
    for t in t_grid:
        st |= reference(traj, start, kind, t, q, qd, qdd)
        st |= kinematics.jacobian(model, q, J)
        st |= kinematics.jacobian_dot(model, q, qd, Jd)
        for i in range(4):
            v = 0.0
            a = 0.0
            for k in range(3):
                v += J[i, k] * qd[k]
                a += J[i, k] * qdd[k] + Jd[i, k] * qd[k]
            out_speed[i] = max(out_speed[i], abs(v))
            out_accel[i] = max(out_accel[i], abs(a))
    return st


# ----------------------------------------------------------------------------- Python helpers
def _check_traj(traj, kind):
    traj = np.ascontiguousarray(traj, dtype=np.float64)
    if traj.shape != (TRAJ_SIZE,):
        raise ValueError(f"traj: shape {traj.shape}, expected ({TRAJ_SIZE},)")
    if not np.all(np.isfinite(traj)):
        raise ValueError(f"traj: {traj.tolist()} contains NaN or inf; allowed: finite values")
    if int(kind) not in _KINDS:
        raise ValueError(f"kind: {kind}; allowed: {_KINDS} (TRAJ_KIND_CIRCLE, _POINTS, _HOLD, "
                         "_SINES)")
    return traj, int(kind)


def start_vector(p0, t0: float = 0.0, lead: float = 0.0) -> np.ndarray:
    """The START_* vector (START_SIZE,) of a run from ``p0`` (3,) at ``t0`` [s] with a lead-in
    of ``lead`` [s]; ValueError for a non-finite value or a negative lead-in."""
    start = np.zeros(START_SIZE)
    start[START_P0:START_P0 + 3] = p0
    start[START_T0] = t0
    start[START_LEAD] = lead
    if not np.all(np.isfinite(start)) or lead < 0.0:
        raise ValueError(f"start = {start.tolist()}: p0, t0 and lead must be finite, lead >= 0")
    return start


def slider_rates_along(model, traj, start, kind, t_grid):
    """Peak slider speeds and accelerations along the reference, sampled on ``t_grid``.

    Parameters
    ----------
    model : (MODEL_SIZE,) float64
        MODEL_* vector.
    traj : (TRAJ_SIZE,) float64
        Trajectory parameters.
    start : (START_SIZE,) float64
        The run's start (:func:`start_vector`; the lead-in is ``start[START_LEAD]``).
    kind : int
        TRAJ_KIND_*.
    t_grid : array_like (m,)
        Sample times [s].

    Returns
    -------
    max_speed : ndarray (4,)
        max over the grid of |J qd_dot| per slider [m/s].
    max_accel : ndarray (4,)
        max over the grid of |J qd_ddot + Jdot qd_dot| per slider [m/s^2].

    Raises
    ------
    ValueError
        Bad arguments, or the reference leaves the workspace / gives non-finite values.
    """
    model = np.ascontiguousarray(model, dtype=np.float64)
    if model.shape != (MODEL_SIZE,):
        raise ValueError(f"model: shape {model.shape}, expected ({MODEL_SIZE},)")
    traj, kind = _check_traj(traj, kind)
    start = np.ascontiguousarray(start, dtype=np.float64)
    if start.shape != (START_SIZE,) or not np.all(np.isfinite(start)):
        raise ValueError(f"start = {start.tolist()}: expected ({START_SIZE},) finite values")
    t_grid = np.ascontiguousarray(t_grid, dtype=np.float64).ravel()
    if t_grid.size == 0 or not np.all(np.isfinite(t_grid)):
        raise ValueError("t_grid: must be a non-empty array of finite times [s]")
    speed, accel = np.zeros(4), np.zeros(4)
    st = _slider_rates_grid(model, traj, start, kind, t_grid, np.zeros((4, 3)), np.zeros((4, 3)),
                            np.zeros(3), np.zeros(3), np.zeros(3), speed, accel)
    if st != ST_OK:
        raise ValueError(f"traj: the reference on t in [{t_grid.min()}, {t_grid.max()}] s "
                         f"gives status {status_names(st)} (outside the workspace?)")
    return speed, accel


@dataclasses.dataclass(frozen=True)
class LeadInPlan:
    """Result of :func:`plan_lead_in_report` (speeds [m/s], accelerations [m/s^2], per slider)."""

    duration: float                   # lead-in duration [s]
    lead_max_speed: np.ndarray        # peaks during the lead-in (4,)
    lead_max_accel: np.ndarray
    target_max_speed: np.ndarray      # peaks of the target over one period (4,)
    target_max_accel: np.ndarray
    speed_bound: np.ndarray           # bounds applied to the lead-in (4,)
    accel_bound: np.ndarray
    target_within_limits: bool        # the target respects max_slider_speed / _accel


def _target_period(traj, kind):
    if kind == TRAJ_KIND_CIRCLE:
        f = abs(traj[TRAJ_FREQ])
        return 1.0 / f if f > 0 else 1.0
    if kind == TRAJ_KIND_POINTS:
        return round(traj[TRAJ_NPOINTS]) * (traj[TRAJ_MOVE_T] + traj[TRAJ_DWELL_T])
    if kind == TRAJ_KIND_SINES:
        return max(float(traj[TRAJ_SINES_T]), 1.0)
    return 1.0


def _grid(t_start, duration, step):
    return t_start + np.linspace(0.0, duration, max(2001, int(np.ceil(duration / step)) + 1))


def plan_lead_in_report(model, traj, kind, p0, t0, max_slider_speed, max_slider_accel,
                        min_duration, *, max_duration=30.0, headroom=0.05, sample_dt=2e-4):
    """Shortest lead-in keeping the slider rates within limits, with the figures behind it.

    Parameters as :func:`plan_lead_in`, plus ``max_duration`` [s] (search cap), ``headroom``
    (fraction over the target's own peak allowed on a slider whose target exceeds the limit)
    and ``sample_dt`` [s] (largest sample spacing; at least 2001 samples per window).

    Returns
    -------
    LeadInPlan

    Raises
    ------
    ValueError
        Bad arguments, a blended pose outside the workspace, or no duration up to
        ``max_duration`` keeping the rates within the bounds (the message names the limit).
    """
    base = np.asarray(traj, dtype=np.float64)
    if base.shape != (TRAJ_SIZE,):
        raise ValueError(f"traj: shape {base.shape}, expected ({TRAJ_SIZE},)")
    p0 = np.asarray(p0, dtype=np.float64)
    if p0.shape != (3,) or not np.all(np.isfinite(p0)):
        raise ValueError(f"p0: {p0.tolist()}; allowed: 3 finite values [m, m, rad]")
    for name, value in (("t0", t0), ("max_slider_speed", max_slider_speed),
                        ("max_slider_accel", max_slider_accel), ("min_duration", min_duration)):
        if not np.isfinite(value) or (name != "t0" and value <= 0):
            raise ValueError(f"{name}: {value}; allowed: finite" + ("" if name == "t0" else ", > 0"))
    if not max_duration >= min_duration:
        raise ValueError(f"max_duration: {max_duration}; allowed: >= min_duration = {min_duration}")
    base, kind = _check_traj(base, kind)
    period = _target_period(base, kind)
    tgt_v, tgt_a = slider_rates_along(model, base, start_vector(p0, t0), kind,
                                      _grid(t0, period, sample_dt))
    v_bound = np.where(tgt_v > max_slider_speed, tgt_v * (1 + headroom), max_slider_speed)
    a_bound = np.where(tgt_a > max_slider_accel, tgt_a * (1 + headroom), max_slider_accel)

    def rates(duration):
        return slider_rates_along(model, base, start_vector(p0, t0, duration), kind,
                                  _grid(t0, duration, sample_dt))

    def ok(duration):
        v, a = rates(duration)
        return bool(np.all(v <= v_bound) and np.all(a <= a_bound))

    lo, hi = None, float(min_duration)
    while not ok(hi):
        if hi >= max_duration:
            v, a = rates(hi)
            i = int(np.argmax(np.maximum(v / v_bound, a / a_bound)))
            raise ValueError(
                f"max_slider_speed / max_slider_accel: no lead-in up to {max_duration} s keeps "
                f"slider {i + 1} within {v_bound[i]:.4g} m/s and {a_bound[i]:.4g} m/s^2 "
                f"(at {hi} s: {v[i]:.4g} m/s, {a[i]:.4g} m/s^2)")
        lo, hi = hi, min(2.0 * hi, max_duration)
    while lo is not None and hi - lo > 1e-3 * hi:      # bisection; hi is always verified
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    v, a = rates(hi)
    within = bool(np.all(tgt_v <= max_slider_speed) and np.all(tgt_a <= max_slider_accel))
    return LeadInPlan(hi, v, a, tgt_v, tgt_a, v_bound, a_bound, within)


def plan_lead_in(model, traj, kind, p0, t0, max_slider_speed, max_slider_accel, min_duration,
                 **options):
    """Lead-in duration [s] for the reference starting at rest at ``p0`` at time ``t0``.

    Parameters
    ----------
    model : (MODEL_SIZE,) float64
        MODEL_* vector of the controller's model.
    traj : (TRAJ_SIZE,) float64
        Trajectory parameters (TRAJ_LEAD_MIN is not read: ``min_duration`` is).
    kind : int
        TRAJ_KIND_*.
    p0 : (3,) float64
        Start pose (the measured pose at activation) [m, m, rad].
    t0 : float
        Controller time at which the lead-in starts [s].
    max_slider_speed, max_slider_accel : float
        Limits on |J qd_dot| [m/s] and |J qd_ddot + Jdot qd_dot| [m/s^2], every slider.
    min_duration : float
        Shortest lead-in [s], > 0.
    **options
        ``max_duration``, ``headroom``, ``sample_dt`` of :func:`plan_lead_in_report`.

    Returns
    -------
    float
        The shortest duration >= min_duration (to 0.1 %, found by doubling then bisection on a
        dense sampling) for which the lead-in stays within the limits; on a slider where the
        target itself exceeds a limit the bound is the target's peak plus ``headroom``, and a
        ``lead_in.target_exceeds_limits`` warning is logged.

    Raises
    ------
    ValueError
        See :func:`plan_lead_in_report`.
    """
    plan = plan_lead_in_report(model, traj, kind, p0, t0, max_slider_speed, max_slider_accel,
                               min_duration, **options)
    if not plan.target_within_limits:
        log.warning("lead_in.target_exceeds_limits", duration_s=plan.duration,
                    target_max_speed_m_s=plan.target_max_speed.round(4).tolist(),
                    target_max_accel_m_s2=plan.target_max_accel.round(4).tolist(),
                    max_slider_speed_m_s=max_slider_speed, max_slider_accel_m_s2=max_slider_accel)
    return plan.duration
