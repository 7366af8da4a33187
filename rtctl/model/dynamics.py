"""Task-space dynamics ``M(q) qdd + C(q, qd) qd + G(q) = tau`` of the manipulator.

Derived from the energies (Lagrange, ``L = T - U``), see ``docs/model.md``. With the leg terms
of :func:`rtctl.model.legs.legs` (D1, D2, D3, ``K3 = r3 cos(beta) - D3`` = dz3/dbeta) and
``H3 = r3 cos(beta) - D3/2`` (= dz_G3/dbeta)::

    T = 1/2 m_p (ydot^2 + zdot^2) + 1/2 I_p betadot^2                          platform
      + sum_i 1/2 m_li |v_Gi|^2  (+ 1/24 m_li |d(B_i - P_i)/dt|^2 if LEG_ROT)     legs
      + 1/2 m_b1 z1dot^2 + 1/2 m_b2 z2dot^2 + 1/2 m_b3 z3dot^2 + 1/2 m_b4 ydot^2  sliders
    U = g [m_p z + sum_i m_li z_Gi + m_b1 z1 + m_b2 z2 + m_b3 z3]   (slider 4: no potential)

    M11 = m_p + m_b4 + m_l3 + (m_l1 + m_l2)/4 + (m_b1 + m_l1/4) D1^2 + (m_b2 + m_l2/4) D2^2
    M12 = -(m_b1 + m_l1/2) D1 - (m_b2 + m_l2/2) D2,   M13 = 0
    M22 = m_p + m_b1 + m_b2 + m_b3 + m_l1 + m_l2 + m_l3
    M23 = m_b3 K3 + m_l3 H3
    M33 = I_p + m_b3 K3^2 + m_l3 (r3^2 sin^2(beta)/4 + H3^2)
    (in T and M, m_bi stands for m_bi + m_ri: the reflected rotor inertia of slider i,
    MODEL_MRi, moves with the slider and has no weight, so U and G keep m_bi alone)
    LEG_ROT adds (m_l1 (1 + D1^2) + m_l2 (1 + D2^2))/12 to M11, m_l3 (r3^2 sin^2 + D3^2)/12 to M33.

M depends on y (M11, M12) and beta (M23, M33) only. With a = dM11/dy, b = dM12/dy,
c = dM23/dbeta, d = dM33/dbeta the Christoffel form ``C_ij = sum_k Gamma_ijk qd_k`` is::

    C = [[a ydot/2, 0, 0], [b ydot, 0, c betadot], [0, 0, d betadot/2]]

so that ``Mdot - 2C`` is skew-symmetric. ``G = dU/dq``::

    G1 = -g [(m_b1 + m_l1/2) D1 + (m_b2 + m_l2/2) D2],  G2 = g (m_p + sum m_bi + sum m_li),
    G3 = g (m_b3 K3 + m_l3 H3)
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from rtctl.model._jit import kernel
from rtctl.model.kinematics import _vec, call_checked, check_model, check_pose
from rtctl.model.legs import geometry, leg_rates, legs
from rtctl.model.linalg3 import store_rows
from rtctl.model.layout import (
    MODEL_G, MODEL_IP, MODEL_LEG_ROT, MODEL_MB1, MODEL_MB2, MODEL_MB3, MODEL_MB4, MODEL_ML1,
    MODEL_ML2, MODEL_ML3, MODEL_MP, MODEL_MR1, MODEL_MR2, MODEL_MR3, MODEL_MR4, MODEL_RP3,
    ST_BAD_INPUT, ST_NONFINITE, ST_OK,
)


#: the masses of a MODEL_* vector [kg, kg m^2], gravity ``g`` [m/s^2], ``leg_rot`` (LEG_ROT)
#: and the reflected rotor inertias ``mr1..mr4`` [kg] of the sliders
Mass = namedtuple("Mass", "mp mb1 mb2 mb3 mb4 ml1 ml2 ml3 ip g leg_rot mr1 mr2 mr3 mr4")

#: the independent entries of M and of its derivatives (:func:`inertia_terms`), with a status
Inertia = namedtuple("Inertia", "status m11 m12 m22 m23 m33 a b c d")

#: G (:func:`gravity_terms`), with a status
Gravity = namedtuple("Gravity", "status g1 g2 g3")


@kernel(inline="always")
def mass_params(model):
    """The :data:`Mass` of a MODEL_* vector (for :func:`inertia_of_legs`,
    :func:`gravity_of_legs`)."""
    return Mass(model[MODEL_MP], model[MODEL_MB1], model[MODEL_MB2], model[MODEL_MB3],
                model[MODEL_MB4], model[MODEL_ML1], model[MODEL_ML2], model[MODEL_ML3],
                model[MODEL_IP], model[MODEL_G], model[MODEL_LEG_ROT], model[MODEL_MR1],
                model[MODEL_MR2], model[MODEL_MR3], model[MODEL_MR4])


@kernel(inline="always")
def h3_of_legs(geo, lt):
    """``H3 = r3 cos(beta) - D3/2`` [m] (= dz_G3/dbeta), summed as M's entries use it."""
    return geo.rp3 * lt.cb - 0.5 * lt.d3


@kernel(inline="always")
def h3_of_k3(lt):
    """``H3`` written ``K3 + D3/2``, as G3 uses it: the same quantity rounded another way; the
    two orders are both recorded behaviour (the golden replay of M and of G), so each stays."""
    return lt.k3 + 0.5 * lt.d3


@kernel
def inertia_of_legs(geo, mass, lt):
    """:func:`inertia_terms` from the :data:`rtctl.model.legs.Legs` ``lt`` (at a finite pose),
    the :data:`rtctl.model.legs.Geometry` and the :data:`Mass`."""
    st, d1, d2, d3, sb, cb, k3 = lt.status, lt.d1, lt.d2, lt.d3, lt.sb, lt.cb, lt.k3
    mp, ml1, ml2, ml3, ip, rot = mass.mp, mass.ml1, mass.ml2, mass.ml3, mass.ip, mass.leg_rot
    # the rotor of slider i adds 1/2 m_ri zs_i_dot^2 to T, exactly as the slider's own mass
    # does (zs_dot = J qd), and nothing to U: M += J^T diag(m_r) J (docs/model.md section 8)
    mb1 = mass.mb1 + mass.mr1
    mb2 = mass.mb2 + mass.mr2
    mb3 = mass.mb3 + mass.mr3
    mb4 = mass.mb4 + mass.mr4
    if rot != 0.0 and rot != 1.0:
        st |= ST_BAD_INPUT
        rot = 0.0
    lr = leg_rates(geo, lt)
    dd1, dd2, dd3, dk3 = lr.dd1, lr.dd2, lr.dd3, lr.dk3
    r3 = geo.rp3
    # y-dependent block (legs 1, 2 and sliders 1, 2, 4)
    c1 = mb1 + ml1 / 4.0 + rot * ml1 / 12.0
    c2 = mb2 + ml2 / 4.0 + rot * ml2 / 12.0
    m11 = (mp + mb4 + ml3 + (ml1 + ml2) / 4.0 + rot * (ml1 + ml2) / 12.0
           + c1 * d1 * d1 + c2 * d2 * d2)
    m12 = -(mb1 + ml1 / 2.0) * d1 - (mb2 + ml2 / 2.0) * d2
    a = 2.0 * (c1 * d1 * dd1 + c2 * d2 * dd2)
    b = -(mb1 + ml1 / 2.0) * dd1 - (mb2 + ml2 / 2.0) * dd2
    m22 = mp + mb1 + mb2 + mb3 + ml1 + ml2 + ml3
    # beta-dependent block (leg 3 and slider 3)
    h3 = h3_of_legs(geo, lt)
    dh3 = -r3 * sb - 0.5 * dd3
    m23 = mb3 * k3 + ml3 * h3
    c = mb3 * dk3 + ml3 * dh3
    m33 = (ip + mb3 * k3 * k3 + ml3 * (0.25 * r3 * r3 * sb * sb + h3 * h3)
           + rot * ml3 * (r3 * r3 * sb * sb + d3 * d3) / 12.0)
    d = (2.0 * mb3 * k3 * dk3 + ml3 * (0.5 * r3 * r3 * sb * cb + 2.0 * h3 * dh3)
         + rot * ml3 * (2.0 * r3 * r3 * sb * cb + 2.0 * d3 * dd3) / 12.0)
    return Inertia(st, m11, m12, m22, m23, m33, a, b, c, d)


@kernel
def inertia_terms(model, y, beta):
    """Independent entries of M and of its derivatives at ``(y, beta)``.

    Returns the :data:`Inertia` ``(status, M11, M12, M22, M23, M33, a, b, c, d)`` with
    ``a = dM11/dy``, ``b = dM12/dy``, ``c = dM23/dbeta``, ``d = dM33/dbeta`` (kg, kg m,
    kg m^2 and their derivatives per m or rad). ST_BAD_INPUT if ``model[MODEL_LEG_ROT]`` is
    not 0 or 1.
    """
    geo = geometry(model)
    lt = legs(geo, y, beta)
    if lt.status & ST_NONFINITE:
        return Inertia(lt.status, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    return inertia_of_legs(geo, mass_params(model), lt)


@kernel
def gravity_of_legs(geo, mass, lt):
    """The :data:`Gravity` of :func:`gravity_terms` from the named tuples of
    :func:`inertia_of_legs`. (``G3 = g (m_b3 K3 + m_l3 H3)`` with ``H3`` of :func:`h3_of_k3`.)"""
    k3 = lt.k3
    mb1, mb2, mb3, ml1, ml2, ml3, g = (mass.mb1, mass.mb2, mass.mb3, mass.ml1, mass.ml2,
                                       mass.ml3, mass.g)
    g1 = -g * ((mb1 + 0.5 * ml1) * lt.d1 + (mb2 + 0.5 * ml2) * lt.d2)
    g2 = g * (mass.mp + mb1 + mb2 + mb3 + ml1 + ml2 + ml3)
    g3 = g * (mb3 * k3 + ml3 * h3_of_k3(lt))
    return Gravity(lt.status, g1, g2, g3)


@kernel
def gravity_terms(model, y, beta):
    """The :data:`Gravity` ``(status, G1, G2, G3)`` [N, N, N m], the gradient of U (gravity
    along -Z)."""
    geo = geometry(model)
    return gravity_of_legs(geo, mass_params(model), legs(geo, y, beta))


@kernel
def mass_matrix9(m11, m12, m22, m23, m33):
    """M as a row-major 9-tuple from its independent entries."""
    return (m11, m12, 0.0, m12, m22, m23, 0.0, m23, m33)


@kernel
def coriolis9(a, b, c, d, qd0, qd2):
    """C (Christoffel form) as a row-major 9-tuple from ``a, b, c, d`` and ``ydot, betadot``."""
    return (0.5 * a * qd0, 0.0, 0.0, b * qd0, 0.0, c * qd2, 0.0, 0.0, 0.5 * d * qd2)


@kernel
def _write_M(mi, out_M):
    store_rows(mass_matrix9(mi.m11, mi.m12, mi.m22, mi.m23, mi.m33), out_M)


@kernel
def _write_C(mi, qd, out_C):
    store_rows(coriolis9(mi.a, mi.b, mi.c, mi.d, qd[0], qd[2]), out_C)


@kernel
def _write_G(gr, out_G):
    out_G[0] = gr.g1
    out_G[1] = gr.g2
    out_G[2] = gr.g3


@kernel
def _finite3(v):
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


@kernel
def mass_matrix(model, pose, out_M):
    """Inertia matrix M(q).

    Parameters
    ----------
    model : (MODEL_SIZE,) float64.
    pose : (3,) float64 [m, m, rad].
    out_M : (3, 3) float64, modified in place [kg, kg m, kg m^2].

    Returns
    -------
    int : ST_OK; ST_SINGULAR outside the workspace (a singular leg's D is taken as 0, outputs
    finite but meaningless); ST_NONFINITE (out_M untouched); ST_BAD_INPUT (bad LEG_ROT).
    """
    mi = inertia_terms(model, pose[0], pose[2])
    if mi.status & ST_NONFINITE:
        return mi.status
    _write_M(mi, out_M)
    return mi.status


@kernel
def coriolis_matrix(model, pose, qd, out_C):
    """Coriolis/centrifugal matrix C(q, qd) in Christoffel form (``Mdot - 2C`` skew).

    Parameters
    ----------
    model : (MODEL_SIZE,) float64.
    pose, qd : (3,) float64 [m, m, rad], [m/s, m/s, rad/s].
    out_C : (3, 3) float64, modified in place [kg/s, kg m/s, kg m^2/s].

    Returns
    -------
    int : as :func:`mass_matrix`; ST_NONFINITE also for a non-finite qd.
    """
    mi = inertia_terms(model, pose[0], pose[2])
    if mi.status & ST_NONFINITE or not _finite3(qd):
        return mi.status | ST_NONFINITE
    _write_C(mi, qd, out_C)
    return mi.status


@kernel
def gravity_vector(model, pose, out_G):
    """Gravity vector G(q) = dU/dq, out_G (3,) modified in place [N, N, N m]; status as M."""
    gr = gravity_terms(model, pose[0], pose[2])
    if gr.status & ST_NONFINITE or not math.isfinite(pose[1]):
        return gr.status | ST_NONFINITE
    _write_G(gr, out_G)
    return gr.status


@kernel
def dynamics_terms(model, pose, qd, out_M, out_C, out_G):
    """M (3, 3), C (3, 3) and G (3,) together, sharing the leg terms; status as the three."""
    geo = geometry(model)
    mass = mass_params(model)
    lt = legs(geo, pose[0], pose[2])
    if lt.status & ST_NONFINITE:
        return lt.status
    mi = inertia_of_legs(geo, mass, lt)
    if not (_finite3(qd) and math.isfinite(pose[1])):
        return mi.status | ST_NONFINITE
    _write_M(mi, out_M)
    _write_C(mi, qd, out_C)
    _write_G(gravity_of_legs(geo, mass, lt), out_G)
    return mi.status


@kernel
def kinetic_energy(model, pose, qd):
    """Kinetic energy ``T = 1/2 qd^T M(q) qd`` [J] (rotors included); NaN outside the workspace
    or on bad input."""
    mi = inertia_terms(model, pose[0], pose[2])
    if mi.status != ST_OK:
        return np.nan
    y, z, b = qd[0], qd[1], qd[2]
    return (0.5 * (mi.m11 * y * y + mi.m22 * z * z + mi.m33 * b * b) + mi.m12 * y * z
            + mi.m23 * z * b)


@kernel
def potential_energy(model, pose):
    """Potential energy U(q) [J] (zero at the XOY plane, gravity along -Z); NaN outside."""
    lt = legs(geometry(model), pose[0], pose[2])
    st, s1, s2, s3 = lt.status, lt.s1, lt.s2, lt.s3
    if st != ST_OK or not math.isfinite(pose[1]):
        return np.nan
    z = pose[1]
    z3 = z + model[MODEL_RP3] * math.sin(pose[2])
    u = (model[MODEL_MP] * z
         + model[MODEL_ML1] * (z + 0.5 * s1) + model[MODEL_MB1] * (z + s1)
         + model[MODEL_ML2] * (z + 0.5 * s2) + model[MODEL_MB2] * (z + s2)
         + model[MODEL_ML3] * (z3 + 0.5 * s3) + model[MODEL_MB3] * (z3 + s3))
    return model[MODEL_G] * u


# ----------------------------------------------------------------------------- Python wrappers
def mass_matrix_checked(model, pose) -> np.ndarray:
    """M (3, 3) at ``pose``; raises ValueError on a bad model or a pose outside the workspace."""
    return call_checked(mass_matrix, model, pose, (3, 3))


def coriolis_matrix_checked(model, pose, qd) -> np.ndarray:
    """C (3, 3) at ``pose`` and velocity ``qd`` (3,); raises ValueError on bad inputs."""
    return call_checked(coriolis_matrix, model, pose, (3, 3), ("qd", qd))


def gravity_vector_checked(model, pose) -> np.ndarray:
    """G (3,) at ``pose``; raises ValueError on bad inputs."""
    return call_checked(gravity_vector, model, pose, 3)


def dynamics_terms_checked(model, pose, qd) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(M, C, G)`` at ``pose``, ``qd``; raises ValueError on bad inputs."""
    m = check_model(model)
    q = check_pose(m, pose)
    out_m, out_c, out_g = np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    dynamics_terms(m, q, _vec("qd", qd, 3), out_m, out_c, out_g)
    return out_m, out_c, out_g


def energies_checked(model, pose, qd) -> tuple[float, float]:
    """``(T, U)`` [J] at ``pose``, ``qd``; raises ValueError on bad inputs."""
    m = check_model(model)
    q = check_pose(m, pose)
    return float(kinetic_energy(m, q, _vec("qd", qd, 3))), float(potential_energy(m, q))
