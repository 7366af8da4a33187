"""``rtctl commission``, mapping and sign: which wiring explains the pushes (pure: no link).

**Prediction.** A push adds ``d_c`` [N] to motor ``c``'s command on top of the hold. By the
controller's drive train the slider receives ``eta_c d_c`` (the screw; the force offset and the
hold cancel in half the difference of a push each way), through the amplifier's first-order lag
of bandwidth ``f_a,c``; at rest (``qd = 0``: no Coriolis term, gravity held) the sliders
accelerate along ``P[:, c] eta_c F_amp,c(t)``, ``P = J M^-1 J^T`` with the reflected rotor
inertias in ``M`` (:func:`rtctl.bringup.commission.response_matrix`). After ``T`` seconds of push
the sliders have moved::

    dz[:, c] = P[:, c] eta_c d_c s_c(T),   s(T) = T^2/2 - tau T + tau^2 (1 - exp(-T / tau))

(``s`` = the double integral of the lag's unit step, ``tau = 1 / (2 pi f_a)``, ``T^2 / 2``
without lag; :func:`rtctl.model.drive_train.lag_factor` gives the exponential).

**Fit.** For each candidate wiring ``w`` (:data:`rtctl.bringup.commission.WIRINGS`) the measured
response ``R`` (4 x 4, column = pushed channel) is fitted by ``g_c pred_w[:, c]`` with one gain
per push (least squares), and judged by::

    chi2_w = sum_dc (R_dc - g_c pred_w,dc)^2 / (sigma_d^2 + (tol max(|R_dc|, |g_c pred_w,dc|))^2)

``sigma_d``: the noise of slider ``d``'s reading, measured at rest (each entry of half the
difference of two pushes, each the end minus the start, has that variance), at least one
count's quantisation; ``tol`` = ``commission.model_tolerance``: the relative error the model
may have in each entry (masses, inertias: what the per-push gain cannot absorb). A sign error
flips the sign of the entries it touches, a change of 2 in relative terms: each such entry adds
about ``4 / tol^2`` to chi2 (64 at ``tol`` = 0.25), however small the coupling, as long as it
stands above the noise.

**Decision** (margin ``m`` = ``commission.match_margin``, in chi2; 12 degrees of freedom: 16
entries, 4 gains):

* a fit *explains* the pushes when ``chi2 <= 12 + m`` and every push's gain is within
  ``commission.gain_tolerance`` of 1 (the model's magnitude: efficiency, lag, rotor inertia,
  the drive's scaling);
* a candidate replaces the configured wiring only when it explains the pushes and
  ``chi2_w + m < chi2_configured`` (clearly better); candidates within ``m`` of each other are
  named together (a reversed slider 4 and swapped sliders 1 and 2 predict the same pushes at a
  pose mirror-symmetric about ``y = 0``);
* the configured wiring passes when it explains the pushes and every other wiring that does is
  worse by at least ``m`` (else the pushes cannot tell them apart: push harder or longer);
* anything else matches no single sign or swap: check by hand.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rtctl.model import layout as L
from rtctl.bringup.commission import WIRINGS, Finding, Wiring, fix_of, predicted, response_matrix
from rtctl.model.drive_train import lag_factor

__all__ = ["Fit", "step_travel", "push_response", "fit_wirings", "judge_mapping", "DOF"]

#: degrees of freedom of a fit: 16 entries less one gain per push
DOF = 12


def step_travel(bandwidth_hz: float, duration_s: float) -> float:
    """``s(T)`` [s^2]: the travel per unit acceleration after ``T`` s of a force step through a
    first-order lag of bandwidth ``f_a`` (``T^2 / 2`` for an infinite bandwidth)."""
    t = float(duration_s)
    if math.isinf(bandwidth_hz):
        return 0.5 * t * t
    tau = 1.0 / (2.0 * math.pi * float(bandwidth_hz))
    return 0.5 * t * t - tau * t + tau * tau * (1.0 - lag_factor(float(bandwidth_hz), t))


def push_response(params, pose, push_n, duration_s: float) -> np.ndarray:
    """Predicted slider travel (4, 4) [m], column ``c`` = a push of ``push_n[c]`` [N] on motor
    ``c``'s command for ``duration_s`` from rest at ``pose``, by the controller's model and
    drive train (``params``: the core's parameter vector)."""
    params = np.asarray(params, dtype=float)
    model = params[L.OFF_MODEL:L.OFF_MODEL + L.MODEL_SIZE]
    drive = params[L.OFF_DRIVE:L.OFF_DRIVE + L.DRV_SIZE]
    eta = drive[L.DRV_ETA:L.DRV_ETA + 4]
    bw = drive[L.DRV_AMP_BW:L.DRV_AMP_BW + 4]
    s = np.array([step_travel(bw[c], duration_s) for c in range(4)])
    return response_matrix(model, pose) * (eta * np.asarray(push_n, dtype=float) * s)[None, :]


@dataclass(frozen=True)
class Fit:
    """One wiring's fit of the measured response."""

    wiring: Wiring
    gains: tuple        # per push (4,)
    chi2: float
    residual_m: float   # ||R - g pred|| [m]


def fit_wirings(pred: np.ndarray, observed: np.ndarray, sigma, tolerance: float) -> list[Fit]:
    """Every wiring's fit (module docstring), best (smallest chi2) first.

    Parameters
    ----------
    pred : (4, 4) predicted response of the configured wiring [m] (:func:`push_response`)
    observed : (4, 4) measured response [m], column = pushed channel
    sigma : (4,) noise of each slider's reading [m], > 0
    tolerance : relative error of the model in each entry (``commission.model_tolerance``)
    """
    obs = np.asarray(observed, dtype=float)
    sig = np.asarray(sigma, dtype=float)[:, None]
    out = []
    for w in WIRINGS:
        q = predicted(pred, w)
        den = np.sum(q * q, axis=0)
        g = np.where(den > 0, np.sum(q * obs, axis=0) / np.where(den > 0, den, 1.0), 0.0)
        fit = q * g[None, :]
        var = sig ** 2 + (tolerance * np.maximum(np.abs(obs), np.abs(fit))) ** 2
        r = obs - fit
        out.append(Fit(w, tuple(float(x) for x in g), float(np.sum(r * r / var)),
                       float(np.linalg.norm(r))))
    return sorted(out, key=lambda f: f.chi2)


def _gains(f: Fit) -> str:
    return "[" + ", ".join(f"{g:.3f}" for g in f.gains) + "]"


def _fix(f: Fit, motors) -> str:
    key, value = fix_of(f.wiring, motors)
    return f"{f.wiring.name} (set {key} = {value})"


def judge_mapping(fits: list[Fit], motors, margin: float, gain_tolerance: float) -> Finding:
    """The mapping and sign verdict of :func:`fit_wirings`'s fits (module docstring);
    ``motors`` = hal.umac.motors (for the key and value of a fix).

    A fit *explains* the pushes when its chi2 is at most ``DOF + margin`` and every gain is
    within ``gain_tolerance`` of 1. Wirings whose chi2 differ by less than ``margin`` are not
    told apart: at a pose mirror-symmetric about ``y = 0`` a reversed slider 4 and swapped
    sliders 1 and 2 predict the same pushes exactly, so both are named."""
    ok_max = DOF + margin

    def explains(f: Fit) -> bool:
        return f.chi2 <= ok_max and all(abs(g - 1.0) <= gain_tolerance for g in f.gains)

    conf = next(f for f in fits if f.wiring.kind == "as configured")
    others = [f for f in fits if f.wiring.kind != "as configured"]
    best = others[0]
    seen = (f"chi2 as configured {conf.chi2:.1f}, {best.wiring.name} {best.chi2:.1f}; margin "
            f"{margin:g}, a fit explains them at chi2 <= {ok_max:g} with gains within "
            f"{gain_tolerance:g} of 1")
    if best.chi2 + margin < conf.chi2 and explains(best):
        order = [w.name for w in WIRINGS]
        tied = sorted((f for f in others if f.chi2 < best.chi2 + margin and explains(f)),
                      key=lambda f: order.index(f.wiring.name))
        if len(tied) == 1:
            key, value = fix_of(best.wiring, motors)
            return Finding("mapping/sign", False, f"the pushes move the sliders as with "
                           f"{best.wiring.name} ({seen})", key, value)
        return Finding("mapping/sign", False, "the pushes move the sliders as with "
                       + " or, as well, ".join(_fix(f, motors) for f in tied)
                       + f" ({seen}); they cannot tell these apart at this pose: jog each motor "
                       "by hand and watch which slider moves and which way")
    if conf.chi2 > ok_max:
        return Finding("mapping/sign", False, f"the pushes match no single sign or swap ({seen}; "
                       f"residual as configured {conf.residual_m * 1e6:.2f} um): check the "
                       "wiring of every motor and encoder by hand")
    near = [f for f in others if f.chi2 < conf.chi2 + margin and explains(f)]
    if near:
        return Finding("mapping/sign", False, f"the pushes cannot tell the configured wiring "
                       f"from {near[0].wiring.name} (chi2 as configured {conf.chi2:.1f}, "
                       f"{near[0].wiring.name} {near[0].chi2:.1f}; margin {margin:g}): raise "
                       "commission.force_share or commission.push_s (within "
                       "commission.travel_m)")
    off = [c for c, g in enumerate(conf.gains) if abs(g - 1.0) > gain_tolerance]
    if off:
        return Finding("mapping/sign", False, f"the pushes move the sliders {_gains(conf)} "
                       f"times the model's prediction (commission.gain_tolerance = "
                       f"{gain_tolerance:g}; push {off[0] + 1} first): check "
                       "machine.drive_train (rotor_inertia, screw_efficiency), the masses and "
                       "the drive's scaling (hal.umac.drive) by hand")
    told = min((f for f in others if explains(f)), key=lambda f: f.chi2, default=None)
    nearest = (f"the nearest wiring that explains the pushes, {told.wiring.name}, is worse by "
               f"{told.chi2 - conf.chi2:.1f}" if told else "no other wiring explains them")
    return Finding("mapping/sign", True, f"as configured, chi2 {conf.chi2:.1f} <= {ok_max:g}, "
                   f"gains {_gains(conf)}; {nearest} (margin {margin:g})")
