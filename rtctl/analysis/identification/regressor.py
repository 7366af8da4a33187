"""The identification model ``J^T F_cmd = Y(q, qd, qdd) theta`` and its base parameters.

Standard parameters ``theta`` (:data:`PARAM_NAMES`, SI units)::

    m_p, m_b1..m_b4, m_l1..m_l3, I_p     rigid body (the MODEL_* masses and inertia)
    Fv1..Fv4, Fc1..Fc4                   slider friction Fv_i v_i + Fc_i tanh(v_i / v_eps)
    Fo1..Fo4                             force offsets: the drive adds Fo_i to the command
    m_r1..m_r4                           reflected rotor inertia of each slider [kg]: kinetic
                                         energy 1/2 m_ri zdot_i^2, no potential energy

with the generalized force balance of the plant (``docs/model.md``)::

    J^T F_cmd = M(q) qdd + C(q, qd) qd + G(q) + J^T (F_fric(J qd) - F_o)

The rigid-body terms are linear in the masses and the inertia, so each column is the inverse
dynamics ``M qdd + C qd + G`` of :func:`rtctl.model.dynamics.dynamics_terms` evaluated with that one
parameter set to 1 and every other mass zero (geometry and gravity of the controller's model).
A slider's reflected inertia is the slider mass's column without gravity (the same kernel with
``g = 0``): ``J_i^T (J_i qdd + Jdot_i qd)``. Friction and offsets act along the sliders:
columns ``J_i^T v_i``, ``J_i^T tanh(v_i / v_eps)`` and ``-J_i^T`` (``J_i`` the i-th row of the
Jacobian of :func:`rtctl.model.kinematics.jacobian`, ``v = J qd``).

Base parameters: the columns of Y are not independent (a mass that only ever appears together
with another, e.g. ``m_b4`` and ``m_r4``: slider 4 is horizontal, so its mass has no potential
energy and cannot be told from a rotor's). :func:`base_from_regressor` finds the dependent
columns by a QR factorisation (no pivoting, columns in :data:`PARAM_NAMES` order, so the earlier
parameter represents a group) of the regressor with unit-norm columns: a column whose diagonal
of R is at most ``tol`` is a combination of the earlier ones, ``R11^-1 R12`` gives it.
:func:`base_structure` does it on a structural regressor (random poses over the workspace,
random velocities and accelerations, ``tol`` 1e-8: the exact dependencies);
``rtctl identify`` again on the measured regressor with ``identify.rank_tolerance``: the
combinations the excitation does not tell apart (see docs/identification.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rtctl.model import layout as L
from rtctl.model.dynamics import dynamics_terms
from rtctl.model.kinematics import jacobian, jacobian_dot, workspace_margins

__all__ = ["PARAM_NAMES", "PARAM_UNITS", "RIGID", "BaseStructure", "regressor", "task_forces",
           "base_structure", "base_from_regressor", "nominal_theta", "param_groups"]

#: rigid-body parameters and their MODEL_* slots
RIGID = (("m_p", L.MODEL_MP), ("m_b1", L.MODEL_MB1), ("m_b2", L.MODEL_MB2),
         ("m_b3", L.MODEL_MB3), ("m_b4", L.MODEL_MB4), ("m_l1", L.MODEL_ML1),
         ("m_l2", L.MODEL_ML2), ("m_l3", L.MODEL_ML3), ("I_p", L.MODEL_IP))
#: the reflected rotor inertias of the model (kinetic energy only), when the layout has them
_ROTOR_SLOTS = tuple(getattr(L, f"MODEL_MR{i}") for i in range(1, 5) if hasattr(L, f"MODEL_MR{i}"))
_SLIDER_SLOTS = (L.MODEL_MB1, L.MODEL_MB2, L.MODEL_MB3, L.MODEL_MB4)
# the order is the QR's preference: an earlier parameter represents its group (the force
# offsets come before the reflected inertias, so that a slider's base parameters read as its
# effective mass m_bi + m_ri and its offset Fo_i + g m_ri)
PARAM_NAMES = ([n for n, _ in RIGID] + [f"Fv{i}" for i in range(1, 5)]
               + [f"Fc{i}" for i in range(1, 5)] + [f"Fo{i}" for i in range(1, 5)]
               + [f"m_r{i}" for i in range(1, 5)])
PARAM_UNITS = (["kg"] * 8 + ["kg m^2"] + ["N s/m"] * 4 + ["N"] * 4 + ["N"] * 4 + ["kg"] * 4)
I_VISC, I_COUL, I_OFF, I_REFL = 9, 13, 17, 21
_MASS_SLOTS = tuple(s for _, s in RIGID)
N_PARAM = len(PARAM_NAMES)


def param_groups(include) -> np.ndarray:
    """Boolean mask (N_PARAM,) of the parameters fitted: ``include`` is a set of group names
    among ``rigid``, ``reflected``, ``viscous``, ``coulomb``, ``offset``."""
    groups = ["rigid"] * 9 + ["viscous"] * 4 + ["coulomb"] * 4 + ["offset"] * 4 + ["reflected"] * 4
    unknown = set(include) - set(groups)
    if unknown:
        raise ValueError(f"parameter groups {sorted(unknown)}: allowed rigid, reflected, "
                         "viscous, coulomb, offset")
    return np.array([g in include for g in groups])


def _unit_models(model: np.ndarray) -> list[np.ndarray]:
    """One model per rigid parameter (that one = 1, every mass 0), then the four sliders
    without gravity (reflected inertia)."""
    base = np.array(model, dtype=np.float64)
    base[list(_MASS_SLOTS + _ROTOR_SLOTS)] = 0.0
    base[L.MODEL_LEG_ROT] = 0.0
    out = []
    for slot in _MASS_SLOTS:
        m = base.copy()
        m[slot] = 1.0
        out.append(m)
    for i, slot in enumerate(_SLIDER_SLOTS):
        m = base.copy()
        if _ROTOR_SLOTS:              # the model's own rotor term
            m[_ROTOR_SLOTS[i]] = 1.0
        else:                         # a slider's mass without its weight
            m[slot] = 1.0
            m[L.MODEL_G] = 0.0
        out.append(m)
    return out


def regressor(model, q, qd, qdd, v_eps: float, coulomb=None) -> tuple[np.ndarray, int]:
    """The regressor Y (n, 3, N_PARAM) at the samples ``q``, ``qd``, ``qdd`` (n, 3).

    ``model`` gives the geometry and gravity (its masses are not used); ``v_eps`` [m/s] is
    the smoothing speed of the Coulomb term; ``coulomb`` (n, 4), when given, replaces
    ``tanh(v_i / v_eps)`` (the filtered signal of :mod:`.signals`). Returns ``(Y, status)``: the OR of the kernels'
    statuses (ST_SINGULAR etc. when a sample lies outside the workspace).
    """
    q, qd, qdd = (np.ascontiguousarray(a, dtype=np.float64).reshape(-1, 3) for a in (q, qd, qdd))
    if not (v_eps > 0 and np.isfinite(v_eps)):
        raise ValueError(f"v_eps = {v_eps!r}: must be > 0 (unit m/s)")
    n = q.shape[0]
    units = _unit_models(model)
    geo_model = np.array(model, dtype=np.float64)
    Y = np.zeros((n, 3, N_PARAM))
    M, C, G, J = np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.empty((4, 3))
    st = 0
    for k in range(n):
        pk, vk, ak = q[k], qd[k], qdd[k]
        for j, um in enumerate(units):
            st |= dynamics_terms(um, pk, vk, M, C, G)
            Y[k, :, j if j < 9 else I_REFL + j - 9] = M @ ak + C @ vk + G
        st |= jacobian(geo_model, pk, J)
        v = J @ vk
        for i in range(4):
            Y[k, :, I_VISC + i] = J[i] * v[i]
            Y[k, :, I_COUL + i] = J[i] * (np.tanh(v[i] / v_eps) if coulomb is None
                                          else coulomb[k, i])
            Y[k, :, I_OFF + i] = -J[i]
    return Y, st


def task_forces(model, q, forces) -> np.ndarray:
    """``J(q)^T F`` (n, 3) [N, N, N m] for slider forces ``forces`` (n, 4) at poses ``q``."""
    q = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, 3)
    f = np.ascontiguousarray(forces, dtype=np.float64).reshape(-1, 4)
    m = np.array(model, dtype=np.float64)
    J = np.empty((4, 3))
    out = np.empty((q.shape[0], 3))
    for k in range(q.shape[0]):
        jacobian(m, q[k], J)
        out[k] = J.T @ f[k]
    return out


def nominal_theta(model, friction_viscous=(0.0,) * 4, friction_coulomb=(0.0,) * 4,
                  reflected=None, offsets=(0.0,) * 4) -> np.ndarray:
    """The standard parameter vector (N_PARAM,) of a MODEL_* vector plus drive terms."""
    m = np.asarray(model, dtype=np.float64)
    if reflected is None:
        reflected = m[list(_ROTOR_SLOTS)] if _ROTOR_SLOTS else np.zeros(4)
    return np.concatenate([m[list(_MASS_SLOTS)], np.broadcast_to(friction_viscous, 4),
                           np.broadcast_to(friction_coulomb, 4), np.broadcast_to(offsets, 4),
                           np.broadcast_to(reflected, 4)])


@dataclass
class BaseStructure:
    """Which standard parameters form the base parameters, and how.

    ``independent`` (r,) indices into the fitted parameters' columns of PARAM_NAMES;
    ``B`` (r, N_PARAM): ``theta_base = B theta`` (zero columns for parameters not fitted);
    ``names`` a readable formula of each base parameter.
    """

    independent: np.ndarray
    B: np.ndarray
    names: list = field(default_factory=list)
    dependent: list = field(default_factory=list)

    @property
    def rank(self) -> int:
        return int(self.independent.size)

    def columns(self, Y: np.ndarray) -> np.ndarray:
        """The base regressor Y (.., N_PARAM) -> (.., r): theta_base's columns."""
        return Y[..., self.independent]


def _structural_samples(model, n: int, rng, qmin, qmax, margin_min: float, cond_max: float):
    """Random poses inside the limits and the workspace (margins), random qd, qdd."""
    m = np.array(model, dtype=np.float64)
    out, ws, mg = [], np.zeros(L.WS_SIZE), np.zeros(4)
    tries = 0
    while len(out) < n and tries < 100 * n:
        tries += 1
        p = rng.uniform(qmin, qmax)
        st = workspace_margins(m, p, margin_min, cond_max, ws, mg)
        if st == 0:
            out.append(p)
    if len(out) < n:
        raise ValueError("identify: no pose inside the limits keeps the workspace margins")
    q = np.array(out)
    scale = np.maximum(np.abs(np.asarray(qmax) - np.asarray(qmin)), 1e-3)
    return q, rng.normal(size=q.shape) * scale, rng.normal(size=q.shape) * scale * 20.0


def base_from_regressor(Y: np.ndarray, fitted: np.ndarray, tol: float) -> BaseStructure:
    """Base parameters of the fitted columns (mask ``fitted``, (N_PARAM,)) of the regressor
    ``Y`` (.., N_PARAM): QR in PARAM_NAMES order of the unit-norm columns; a column whose
    |R_jj| is at most ``tol`` is (within tol) a combination of the earlier ones."""
    idx = np.flatnonzero(fitted)
    W = Y.reshape(-1, N_PARAM)[:, idx]
    norms = np.linalg.norm(W, axis=0)
    norms[norms == 0] = 1.0
    R = np.linalg.qr(W / norms, mode="r")
    keep = np.abs(np.diag(R)) > tol
    ind, dep = idx[keep], idx[~keep]
    B = np.zeros((ind.size, N_PARAM))
    B[np.arange(ind.size), ind] = 1.0
    if dep.size:
        # the dependent columns' least-squares combination of the kept ones, back in SI
        beta = np.linalg.lstsq(R[np.ix_(keep, keep)], R[:, ~keep][keep], rcond=None)[0]
        beta = beta * norms[~keep][None, :] / norms[keep][:, None]
        beta[np.abs(beta) < 1e-9] = 0.0
        B[:, dep] = beta
    names = []
    for row in B:
        text = ""
        for j in np.flatnonzero(np.abs(row) >= 1e-3):     # smaller terms: in B, not named
            c = row[j]
            sign = "-" if c < 0 else "+"
            coef = "" if abs(abs(c) - 1.0) < 1e-9 else f"{abs(c):.4g} "
            text += f" {sign} {coef}{PARAM_NAMES[j]}" if text else (
                f"{'-' if c < 0 else ''}{coef}{PARAM_NAMES[j]}")
        names.append(text)
    return BaseStructure(ind, B, names, [PARAM_NAMES[j] for j in dep])


def base_structure(model, fitted: np.ndarray, v_eps: float, qmin, qmax, *, n: int = 400,
                   seed: int = 0, tol: float = 1e-8, margin_min: float = 0.02,
                   cond_max: float = 200.0) -> BaseStructure:
    """Structural base parameters: :func:`base_from_regressor` of a regressor on ``n`` random
    states in ``[qmin, qmax]`` (poses inside the workspace margins, random qd, qdd)."""
    rng = np.random.default_rng(seed)
    q, qd, qdd = _structural_samples(model, n, rng, qmin, qmax, margin_min, cond_max)
    Y, _ = regressor(model, q, qd, qdd, v_eps)
    return base_from_regressor(Y, fitted, tol)
