"""Velocity estimators of the fused cycle (``opts[OPT_VEL_EST]``, stage 3 of
:mod:`rtctl.control.core`).

* ``VEL_DIFF``: the backward difference ``(q - q_prev) / dt`` (:func:`backward_difference`).
* ``VEL_DIRTY``: ``qdot+ = a qdot + (1 - a) (q - q_prev) / dt`` with
  ``a = exp(-2 pi f_c dt)`` (:func:`lowpass_coefficient`, :func:`dirty_derivative`): the exact
  discretisation of a first-order low pass of cutoff ``f_c = GAIN_VEL_CUTOFF`` on the backward
  difference.
* ``VEL_TRACK``: the alpha-beta-gamma tracker (:func:`tracker_gains_t`, :func:`tracker_axis`;
  bandwidth ``GAIN_VEL_BANDWIDTH``), lag-free for motions of constant acceleration.

Scalar helpers for the fused cycle, array kernels (:func:`tracker_gains`,
:func:`tracker_step`) and their validating wrappers.
"""

from __future__ import annotations

import math

import numpy as np

from rtctl.model._jit import kernel
from rtctl.model.drive_train import lag_factor
from rtctl.model.layout import ST_BAD_INPUT, ST_OK

__all__ = ["backward_difference", "dirty_derivative", "lowpass_coefficient", "tracker_axis",
           "tracker_gains", "tracker_gains_t", "tracker_step", "tracker_gains_checked",
           "track_checked"]


# ----------------------------------------------------------------------------- differences
@kernel
def lowpass_coefficient(cutoff_hz, dt):
    """``a = exp(-2 pi f_c dt)`` of :func:`dirty_derivative` (``cutoff_hz`` [Hz], ``dt`` [s]):
    the decay of a first-order lag over ``dt``, :func:`rtctl.model.drive_train.lag_factor`."""
    return lag_factor(cutoff_hz, dt)


@kernel
def backward_difference(q, q_prev, dt):
    """``(q - q_prev) / dt``."""
    return (q - q_prev) / dt


@kernel
def dirty_derivative(a, v_prev, raw):
    """``a v_prev + (1 - a) raw``: one step of the low pass on the backward difference ``raw``."""
    return a * v_prev + (1.0 - a) * raw


# ----------------------------------------------------------------------------- tracker
@kernel
def tracker_gains_t(bandwidth_hz, dt):
    """``(status, alpha, beta, gamma)`` of :func:`tracker_gains` (zero gains when refused)."""
    if not (math.isfinite(bandwidth_hz) and bandwidth_hz > 0.0 and math.isfinite(dt)
            and dt > 0.0):
        return ST_BAD_INPUT, 0.0, 0.0, 0.0
    th = lowpass_coefficient(bandwidth_hz, dt)
    u = 1.0 - th
    return ST_OK, 1.0 - th * th * th, 1.5 * u * u * (1.0 + th), 0.5 * u * u * u


@kernel
def tracker_axis(g_alpha, g_beta, g_gamma, dt, q_hat, v_hat, a_hat, y):
    """One axis of :func:`tracker_step`: ``(q+, v+, a+)``."""
    qp = q_hat + dt * v_hat + 0.5 * dt * dt * a_hat
    vp = v_hat + dt * a_hat
    r = y - qp
    return qp + g_alpha * r, vp + g_beta * r / dt, a_hat + 2.0 * g_gamma * r / (dt * dt)


@kernel
def tracker_gains(bandwidth_hz, dt, out_g):
    """Steady-state gains ``out_g = [alpha, beta, gamma]`` of the critically damped tracker.

    ``theta = exp(-2 pi f_b dt)``; ``alpha = 1 - theta^3``, ``beta = 1.5 (1 - theta)^2 (1 +
    theta)``, ``gamma = 0.5 (1 - theta)^3``: the estimation error of :func:`tracker_step` then
    has a triple pole at ``z = theta`` (the continuous triple pole ``-2 pi f_b`` sampled at
    ``dt``). ``bandwidth_hz`` [Hz] and ``dt`` [s] must be finite and > 0, else ``ST_BAD_INPUT``
    (and ``out_g`` = 0: no correction).
    """
    st, out_g[0], out_g[1], out_g[2] = tracker_gains_t(bandwidth_hz, dt)
    return st


@kernel
def tracker_step(bandwidth_hz, dt, q_hat, v_hat, a_hat, y, ws, out):
    """One predict-correct cycle of the alpha-beta-gamma tracker, per axis.

    Predict over ``dt``: ``q_p = q_hat + dt v_hat + dt^2/2 a_hat``, ``v_p = v_hat + dt a_hat``;
    correct with the residual ``r = y - q_p``: ``q+ = q_p + alpha r``, ``v+ = v_p + beta r / dt``,
    ``a+ = a_hat + 2 gamma r / dt^2`` (gains of :func:`tracker_gains`).

    Parameters
    ----------
    bandwidth_hz : float [Hz]; dt : float [s], time since the previous measurement.
    q_hat, v_hat, a_hat : (n,) previous estimates [m or rad, /s, /s^2] (read only).
    y : (n,) measured pose.
    ws : (>= 3,) scratch (unused at present, kept for the contract). out : (3 n,) modified in
        place: ``[q+ (n), v+ (n), a+ (n)]``; it may be the very array the estimates are views
        of (each axis is read before written).

    Returns
    -------
    int : ``ST_BAD_INPUT`` for a bad bandwidth or dt (then ``out`` = the prediction), else 0.
    """
    st, ga, gb, gg = tracker_gains_t(bandwidth_hz, dt)
    n = y.shape[0]
    for i in range(n):
        out[i], out[n + i], out[2 * n + i] = tracker_axis(ga, gb, gg, dt, q_hat[i], v_hat[i],
                                                          a_hat[i], y[i])
    return st


# ----------------------------------------------------------------------------- tracker wrappers
def _positive(name: str, value) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} = {value!r}: must be finite and > 0")
    return v


def tracker_gains_checked(bandwidth_hz: float, dt: float) -> tuple[float, float, float]:
    """``(alpha, beta, gamma)`` of :func:`tracker_gains` for ``bandwidth_hz`` [Hz], ``dt`` [s]."""
    g = np.zeros(3)
    tracker_gains(_positive("bandwidth_hz", bandwidth_hz), _positive("dt", dt), g)
    return float(g[0]), float(g[1]), float(g[2])


def track_checked(samples, dt: float, bandwidth_hz: float) -> np.ndarray:
    """Velocity estimates (n, m) of the tracker over ``samples`` (n, m) taken every ``dt`` [s].

    As in :func:`control_step`: the first sample starts the state (zero velocity and
    acceleration) and gets zero velocity.
    """
    y = np.array(samples, dtype=np.float64, order="C")
    if y.ndim != 2 or y.shape[0] < 1 or y.shape[1] < 1 or not np.all(np.isfinite(y)):
        raise ValueError(f"samples: shape {y.shape}: must be (n >= 1, m >= 1) finite values")
    dt, f = _positive("dt", dt), _positive("bandwidth_hz", bandwidth_hz)
    m = y.shape[1]
    state, ws, v = np.zeros(3 * m), np.zeros(3), np.zeros_like(y)
    state[0:m] = y[0]
    for k in range(1, y.shape[0]):
        tracker_step(f, dt, state[0:m], state[m:2 * m], state[2 * m:], y[k], ws, state)
        v[k] = state[m:2 * m]
    return v
