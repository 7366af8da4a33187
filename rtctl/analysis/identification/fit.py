"""Least squares on the base regressor, standard errors, validation, checks, the overlay.

Fit: the rows of ``J^T F = Y_b theta_b`` (y and z in N, beta in N m) are weighted by the
inverse of their residual standard deviation (two passes: ordinary least squares with beta's
rows divided by r3, then each axis weighted by 1 / its residual rms), the columns scaled to
unit norm for the solve. The base parameters are found on the regressor weighted the same way
as the solve, so a combination dropped as below ``identify.rank_tolerance`` is orthogonal (in
the solve's metric) to the columns kept and biases none of them. Standard errors from
the Newey-West covariance of the weighted problem (the low pass correlates the residuals of
neighbouring samples; ``sigma^2 (W^T W)^-1`` with no lags).

Figures (``rel`` = rms of the error over the rms of the task forces' variation about their
mean, all three axes in N after dividing beta's by r3): the fit residual, the validation
prediction error on the second trajectory, and the condition number of the measured base
regressor (weighted rows, unit-norm columns).

Overlay: the standard parameters closest to the configuration's (relative change, each scaled
by its nominal value or a floor) that reproduce the identified base parameters exactly; the
parameters the data cannot tell apart keep their ratio to the nominal.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rtctl.model import layout as L
from rtctl.analysis.identification.regressor import (PARAM_NAMES, PARAM_UNITS, base_from_regressor,
                                            regressor)

__all__ = ["Fit", "fit", "predict", "relative_error", "full_parameters", "overlay_data"]


@dataclass
class Fit:
    """The identified base parameters and the figures of the fit."""

    names: list
    theta: np.ndarray              # base parameters (r,)
    std: np.ndarray                # their standard errors (r,)
    nominal: np.ndarray            # the configuration's base parameters (r,)
    condition: float
    residual: float                # rel. rms of the fit residual
    residual_rms: np.ndarray       # per axis [N, N, N m]
    n_samples: int
    weights: np.ndarray            # row weight per axis
    validation: float = float("nan")
    validation_rms: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    checks: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return bool(self.checks) and all(c["ok"] for c in self.checks.values())

    def table(self) -> str:
        """Base parameters (identified, std error, nominal) and the figures, as text."""
        lines = [f"{'base parameter':<34} {'identified':>12} {'std err':>10} {'nominal':>12}"]
        for n, v, s, m in zip(self.names, self.theta, self.std, self.nominal):
            lines.append(f"{n:<34} {v:12.5g} {s:10.2g} {m:12.5g}")
        lines.append("")
        lines.append(f"samples {self.n_samples}, condition number {self.condition:.1f}, "
                     f"residual {100 * self.residual:.2f} % (rms y/z/beta "
                     f"{self.residual_rms[0]:.3g} N / {self.residual_rms[1]:.3g} N / "
                     f"{self.residual_rms[2]:.3g} N m)")
        lines.append(f"validation error {100 * self.validation:.2f} % (rms y/z/beta "
                     f"{self.validation_rms[0]:.3g} N / {self.validation_rms[1]:.3g} N / "
                     f"{self.validation_rms[2]:.3g} N m)")
        for name, c in self.checks.items():
            lines.append(f"check {name:<22} {c['value']:10.4g} {c.get('op', '<=')} "
                         f"{c['limit']:<10.4g} "
                         f"{'ok' if c['ok'] else 'FAILED'}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {"base": [{"name": n, "value": float(v), "std": float(s), "nominal": float(m)}
                         for n, v, s, m in zip(self.names, self.theta, self.std, self.nominal)],
                "condition": self.condition, "residual": self.residual,
                "residual_rms": self.residual_rms.tolist(), "n_samples": self.n_samples,
                "validation": self.validation, "validation_rms": self.validation_rms.tolist(),
                "checks": self.checks, "passed": self.passed}


def relative_error(err: np.ndarray, tau: np.ndarray, r3: float) -> float:
    """rms(err) / rms(tau - mean tau) over the three axes, beta's divided by r3."""
    s = np.array([1.0, 1.0, 1.0 / r3])
    e, t = err * s, (tau - tau.mean(axis=0)) * s
    return float(np.sqrt(np.mean(e ** 2)) / np.sqrt(np.mean(t ** 2)))


def measured_regressor(model, samples, v_eps: float) -> np.ndarray:
    """The full regressor (n, 3, N_PARAM) at the samples; ValueError outside the workspace."""
    Y, st = regressor(model, samples.q, samples.qd, samples.qdd, v_eps,
                      getattr(samples, "coulomb", None))
    if st & (L.ST_SINGULAR | L.ST_NONFINITE):
        raise ValueError(f"identify: samples outside the workspace ({L.status_names(st)})")
    return Y


def known_forces(Y, fitted, theta_nominal) -> np.ndarray:
    """The task forces (n, 3) of the parameters not fitted, at their configured values (e.g.
    the model's reflected rotor inertia): moved to the measured side of the fit."""
    nom = np.where(fitted, 0.0, np.asarray(theta_nominal, dtype=np.float64))
    return np.einsum("nij,j->ni", Y, nom)


def _solve(Y, tau, w, fitted, tol):
    Yw = Y * w[None, :, None]
    base = base_from_regressor(Yw, fitted, tol)
    W = base.columns(Yw).reshape(-1, base.rank)
    norms = np.linalg.norm(W, axis=0)
    norms[norms == 0] = 1.0
    x, *_ = np.linalg.lstsq(W / norms, (tau * w).reshape(-1), rcond=None)
    theta = x / norms
    res = tau - np.einsum("nij,j->ni", base.columns(Y), theta)
    return base, theta, res, W / norms, norms


def _covariance(Wn, e, n_axes: int, lags: int, dof: int) -> np.ndarray:
    """Covariance of the unit-norm-column solution of ``Wn x = b`` with weighted residuals
    ``e`` (rows sample-major, ``n_axes`` rows per sample): ``sigma^2 (W^T W)^-1`` for
    ``lags = 0``, else the Newey-West sandwich ``(W^T W)^-1 S (W^T W)^-1`` with Bartlett
    weights over ``lags`` samples (the residuals of neighbouring samples are correlated by
    the low pass), scaled by ``rows / dof``."""
    A = np.linalg.pinv(Wn.T @ Wn)
    if lags <= 0:
        return float(np.sum(e ** 2)) / dof * A
    g = (Wn * e[:, None]).reshape(-1, n_axes, Wn.shape[1]).sum(axis=1)   # per sample
    S = g.T @ g
    for lag in range(1, lags + 1):
        c = g[lag:].T @ g[:-lag]
        S += (1.0 - lag / (lags + 1.0)) * (c + c.T)
    return (Wn.shape[0] / dof) * (A @ S @ A)


def fit(model, samples, fitted, tol: float, theta_nominal, v_eps: float, lags: int = 0):
    """Weighted least squares of the base parameters on ``samples`` (module docstring);
    the base parameters are found (:func:`base_from_regressor`, tolerance ``tol``) on the
    regressor weighted as in the solve; ``lags`` the correlation length of the residuals in
    samples for the standard errors (:func:`_covariance`). Returns ``(Fit, BaseStructure)``."""
    Y = measured_regressor(model, samples, v_eps)
    tau = samples.tau - known_forces(Y, fitted, theta_nominal)
    r3 = float(model[L.MODEL_RP3])
    w = np.array([1.0, 1.0, 1.0 / r3])
    base, theta, res, Wn, norms = _solve(Y, tau, w, fitted, tol)
    w = 1.0 / np.maximum(np.sqrt(np.mean(res ** 2, axis=0)), 1e-9)
    base, theta, res, Wn, norms = _solve(Y, tau, w, fitted, tol)
    dof = max(1, Wn.shape[0] - base.rank)
    cov = _covariance(Wn, (res * w).reshape(-1), 3, int(lags), dof) / np.outer(norms, norms)
    f = Fit(list(base.names), theta, np.sqrt(np.abs(np.diag(cov))), base.B @ theta_nominal,
            float(np.linalg.cond(Wn)), relative_error(res, tau, r3),
            np.sqrt(np.mean(res ** 2, axis=0)), len(samples), w)
    return f, base


def predict(model, samples, base, theta, v_eps: float) -> np.ndarray:
    """Predicted task forces ``Y_b theta_b`` (n, 3) at the samples."""
    return np.einsum("nij,j->ni", base.columns(measured_regressor(model, samples, v_eps)), theta)


def validate(f: Fit, model, samples, base, v_eps: float, fitted=None, theta_nominal=None) -> None:
    """Fill the validation figures of ``f`` from a second trajectory's samples (the parameters
    not ``fitted`` at ``theta_nominal``)."""
    err = samples.tau - predict(model, samples, base, f.theta, v_eps)
    if fitted is not None:
        err -= known_forces(measured_regressor(model, samples, v_eps), fitted, theta_nominal)
    f.validation_rms = np.sqrt(np.mean(err ** 2, axis=0))
    f.validation = relative_error(err, samples.tau, float(model[L.MODEL_RP3]))


def run_checks(f: Fit, checks) -> dict:
    """The pass / fail of each ``identify.checks`` limit, stored in ``f.checks``."""
    f.checks = {
        "condition": {"value": f.condition, "limit": float(checks["max_condition"])},
        "residual": {"value": f.residual, "limit": float(checks["max_residual"])},
        "validation_error": {"value": f.validation,
                             "limit": float(checks["max_validation_error"])},
    }
    for c in f.checks.values():
        c["ok"] = bool(np.isfinite(c["value"]) and c["value"] <= c["limit"])
    return f.checks


def full_parameters(base, theta_base, theta_nominal, fitted) -> np.ndarray:
    """The standard parameters closest to the nominal (relative change) that reproduce the
    base parameters: ``min ||D^-1 (theta - nom)||  s.t.  B theta = theta_base``."""
    nom = np.asarray(theta_nominal, dtype=np.float64)
    scale = np.where(fitted, np.maximum(np.abs(nom), _FLOOR), 0.0)
    B = base.B
    D2 = scale ** 2
    A = (B * D2) @ B.T
    lam = np.linalg.solve(A, theta_base - B @ nom)
    return nom + D2 * (B.T @ lam)


#: floor of the scale of a parameter whose nominal is zero, in its unit (PARAM_UNITS)
_FLOOR = np.array([{"kg": 0.1, "kg m^2": 1e-3, "N s/m": 1.0, "N": 1.0}[u] for u in PARAM_UNITS])


def overlay_data(theta_full, schema_machine_keys, v_eps: float = 1e-3, screw_lead=None,
                 reflected: bool = False) -> dict:
    """The ``machine.*`` overlay of a standard parameter vector (the drive-train keys only
    when the schema has them): masses, I_p, friction (with the fit's ``v_eps``), offsets, and
    the rotor inertias ``m_r (lead / 2 pi)^2`` when ``reflected`` was fitted."""
    th = {n: float(v) for n, v in zip(PARAM_NAMES, theta_full)}
    machine = {
        "masses": {"platform": th["m_p"],
                   "sliders": [th[f"m_b{i}"] for i in range(1, 5)],
                   "legs": [th[f"m_l{i}"] for i in range(1, 4)]},
        "platform_inertia": th["I_p"],
    }
    if "drive_train" in schema_machine_keys:
        machine["drive_train"] = {
            "friction": {"viscous": [th[f"Fv{i}"] for i in range(1, 5)],
                         "coulomb": [th[f"Fc{i}"] for i in range(1, 5)],
                         "smoothing_speed": float(v_eps)},
            "force_offset": [th[f"Fo{i}"] for i in range(1, 5)],
        }
        if reflected and screw_lead is not None:
            machine["drive_train"]["rotor_inertia"] = [
                th[f"m_r{i + 1}"] * (float(screw_lead[i]) / (2 * np.pi)) ** 2 for i in range(4)]
    return {"machine": machine}
