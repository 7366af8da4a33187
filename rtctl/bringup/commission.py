"""``rtctl commission``: what the checks conclude from the readings (pure: no link, no clock).

The manipulator is redundant: four sliders, three degrees of freedom, so its readings lie on a
3-D manifold of slider space, ``zs = IK(FK(zs))``. A reading error ``e`` shows in the forward
kinematics residual ``r = zs - IK(FK(zs))`` only along the left null vector of the Jacobian,
``n = [1, -1, 0, D2 - D1]`` (:mod:`rtctl.model.kinematics`): the signed consistency
``rho = n_hat . r = n_hat . e``. Slider 3 has ``n_3 = 0``: its scale and offset are invisible to
this check and must be verified by hand.

The sliders are coupled through the platform, so a push on one motor moves all four: with the
platform held at rest (the hold forces), an extra force ``d`` on slider ``c`` accelerates the
sliders along ``P[:, c] d``, ``P = J M^-1 J^T`` (:mod:`rtctl.model.dynamics`, the reflected rotor
inertias in M). Half the difference of a push each way cancels the drift of an imperfect hold.
Under a wiring in which host channel ``c`` is the slider ``perm[c]`` with sign ``s[c]``, the
host sees ``s[c] s[d] P[perm[d], perm[c]]`` on channel ``d``; the checks fit the measured
responses with each single change of wiring (a sign, a swap of two motors) and name the one
that explains them clearly better (:mod:`rtctl.bringup.commission_match`: the drive train in the
prediction, the fit, the margin).

Checks, in order (the first mismatch stops, with the key to change and its value):

1. rest: the residual of the readings; above ``supervisor.encoder_residual_max``, a sign or a
   swap that makes the readings consistent is named at once (no motion);
2. mapping and sign: the pushes' responses fitted by the predicted ones of each wiring (chi2
   against the measured noise and ``commission.model_tolerance``, margin
   ``commission.match_margin``, gains within ``commission.gain_tolerance``);
3. encoder scale: the change of ``rho`` along the pushes, explained by one slider's (1, 2 or
   4) relative scale error against the others (``commission.scale_tolerance``; a common
   error of all four is invisible: verify one slider's travel by hand);
4. offsets: the residual at rest within ``supervisor.encoder_residual_max`` and, with
   ``commission.rest_pose``, each slider within ``commission.rest_tolerance_m`` of
   ``IK(rest_pose)``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from rtctl.model.dynamics import mass_matrix_checked
from rtctl.model.kinematics import (forward_kinematics_checked, inverse_kinematics_checked,
                                    jacobian_checked)

__all__ = ["Finding", "Wiring", "WIRINGS", "response_matrix", "null_vector", "consistency",
           "rest_wiring", "predicted", "fix_of", "fit_scale", "check_offsets"]


@dataclass
class Finding:
    """One check's verdict: ``ok``, what was seen, and the change that fixes it."""

    check: str
    ok: bool
    detail: str
    key: str = ""
    value: object = None

    def message(self) -> str:
        fix = f": set {self.key} = {self.value}" if self.key else ""
        return f"{self.check}: {self.detail}{fix}"


@dataclass(frozen=True)
class Wiring:
    """Host channel ``c`` is slider ``perm[c]`` with sign ``sign[c]``."""

    name: str
    perm: tuple = (0, 1, 2, 3)
    sign: tuple = (1, 1, 1, 1)
    kind: str = "as configured"
    sliders: tuple = field(default=())


def _wirings() -> list[Wiring]:
    out = [Wiring("as configured")]
    for k in range(4):
        s = [1, 1, 1, 1]
        s[k] = -1
        out.append(Wiring(f"slider {k + 1} reversed", sign=tuple(s), kind="sign", sliders=(k,)))
    for i, j in itertools.combinations(range(4), 2):
        p = [0, 1, 2, 3]
        p[i], p[j] = j, i
        out.append(Wiring(f"sliders {i + 1} and {j + 1} swapped", perm=tuple(p), kind="swap",
                          sliders=(i, j)))
    return out


#: the configured wiring, then every single sign change and every swap of two motors
WIRINGS = _wirings()


def fix_of(w: Wiring, motors) -> tuple[str, object]:
    """The config key and value that correct the wiring ``w`` (``motors``: hal.umac.motors)."""
    if w.kind == "sign":
        k = w.sliders[0]
        return f"hal.umac.motors.sign[{k}]", -int(motors["sign"][k])
    i, j = w.sliders
    numbers = [int(n) for n in motors["numbers"]]
    numbers[i], numbers[j] = numbers[j], numbers[i]
    return "hal.umac.motors.numbers", numbers


def response_matrix(model, pose) -> np.ndarray:
    """``P = J M^-1 J^T`` (4, 4): slider accelerations per slider force at rest [1/kg]."""
    j = jacobian_checked(model, pose)
    return j @ np.linalg.solve(mass_matrix_checked(model, pose), j.T)


def null_vector(model, pose) -> np.ndarray:
    """Unit left null vector of J at ``pose`` (4,), with a positive first entry."""
    u = np.linalg.svd(jacobian_checked(model, pose))[0][:, 3]
    return u if u[0] >= 0 else -u


def consistency(model, zs, guess=None) -> tuple[float, float, np.ndarray]:
    """``(residual [m], rho [m], pose)`` of readings ``zs``; ValueError when they give no
    pose."""
    pose = forward_kinematics_checked(model, zs, pose_guess=guess, max_iter=50).pose
    r = np.asarray(zs, dtype=float) - inverse_kinematics_checked(model, pose)
    return float(np.linalg.norm(r)), float(null_vector(model, pose) @ r), pose


def _corrected(w: Wiring, zs, offset) -> np.ndarray:
    """The true slider positions under wiring ``w`` from the host's readings."""
    z = np.asarray(zs, dtype=float)
    true = np.empty(4)
    for c in range(4):
        # host reading c = s (z_true[perm c] - off) + off
        true[w.perm[c]] = w.sign[c] * (z[c] - offset[c]) + offset[c]
    return true


def rest_wiring(model, zs, offset, residual_max: float) -> tuple[float, Wiring | None]:
    """The residual of the readings at rest and, when it is above ``residual_max``, the single
    sign or swap that brings it under (None if none does)."""
    try:
        residual = consistency(model, zs)[0]
    except ValueError:
        residual = float("inf")
    if residual <= residual_max:
        return residual, None
    best, best_r = None, residual
    for w in WIRINGS[1:]:
        try:
            r = consistency(model, _corrected(w, zs, offset))[0]
        except ValueError:
            continue
        if r < best_r:
            best, best_r = w, r
    return residual, (best if best_r <= residual_max else None)


def predicted(p: np.ndarray, w: Wiring) -> np.ndarray:
    """The host's view (4, 4) of the responses ``p`` (column = pushed channel) under ``w``."""
    q = np.empty((4, 4))
    for c in range(4):
        for d in range(4):
            q[d, c] = w.sign[c] * w.sign[d] * p[w.perm[d], w.perm[c]]
    return q


def fit_scale(rho: np.ndarray, n_dz: np.ndarray) -> tuple[int, float, np.ndarray]:
    """The single slider (of 1, 2, 4) whose relative scale error ``s - 1`` best explains the
    change of the signed consistency along the pushes: ``(slider index, error, errors (4,))``.

    ``rho - rho_0 = sum_k n_k dz_k (s_k - 1)``. Every consistent motion has ``n . dz = 0``, so
    the three columns sum to zero to first order: a common scale error of every encoder is
    invisible, and only one slider's error against the others can be told; each slider alone
    is fitted and the best fit taken (slider 3 has ``n_3 = 0``: nan).

    Parameters
    ----------
    rho : (N,) change of the signed consistency from each push's start [m]
    n_dz : (N, 4) ``n_hat_k * (z_k - z_k at the push's start)`` [m]
    """
    rho, a = np.asarray(rho, dtype=float), np.asarray(n_dz, dtype=float)
    errs, cost = np.full(4, np.nan), np.full(4, np.inf)
    for k in (0, 1, 3):
        col = a[:, k]
        den = float(col @ col)
        if den > 0:
            errs[k] = float(col @ rho) / den
            cost[k] = float(np.sum((rho - errs[k] * col) ** 2))
    k = int(np.argmin(cost))
    return k, float(errs[k]), errs


def check_offsets(model, zs, offset, residual_max: float, rest_pose, tolerance: float
                  ) -> tuple[list[Finding], np.ndarray]:
    """The offset checks at rest and the measured offsets (4,) [m] (the configured ones where
    nothing measures them)."""
    out, measured = [], np.asarray(offset, dtype=float).copy()
    residual, rho, pose = consistency(model, zs)
    n = null_vector(model, pose)
    if rest_pose is not None:
        err = np.asarray(zs, dtype=float) - inverse_kinematics_checked(model, rest_pose)
        measured = measured - err
        for k in np.argsort(-np.abs(err)):
            if abs(err[k]) > tolerance:
                out.append(Finding("offset", False, f"slider {k + 1} reads {err[k] * 1e3:+.3f} mm"
                                   f" from IK(commission.rest_pose) (tolerance "
                                   f"{tolerance * 1e3:g} mm" + ("; or its counts_per_metre: "
                                   "slider 3's scale is not observable" if k == 2 else "") + ")",
                                   f"hal.umac.motors.offset_m[{k}]",
                                   round(float(measured[k]), 7)))
                return out, measured
        out.append(Finding("offset", True, "every slider within "
                           f"{tolerance * 1e3:g} mm of IK(commission.rest_pose)"))
    if residual > residual_max:
        cands = ", ".join(f"offset_m[{k}] = {offset[k] - rho / n[k]:.6f}" for k in (0, 1, 3)
                          if abs(n[k]) > 1e-6)
        out.append(Finding("offset", False, f"FK residual at rest {residual * 1e3:.3f} mm > "
                           f"supervisor.encoder_residual_max = {residual_max * 1e3:g} mm; one "
                           f"offset explains it, measure which (hal.umac.motors.{cands}), or "
                           "set commission.rest_pose"))
    else:
        out.append(Finding("offset", True, f"FK residual at rest {residual * 1e6:.1f} um <= "
                           f"{residual_max * 1e6:g} um"))
    return out, measured
