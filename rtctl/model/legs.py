"""The legs of the manipulator: the one place of the leg terms, K3, the Jacobian and the IK.

Pose ``q = [y, z, beta]`` [m, m, rad]; sliders ``zs = [z1, z2, z3, z4]`` [m] (docs/model.md)::

    S1 = L1^2 - (y - r1 + R1)^2,  S2 = L2^2 - (y + r2 - R2)^2,  S3 = L3^2 - A^2,
    A = R3 - r3 cos(beta),  s_i = sqrt(S_i)
    D1 = (y - r1 + R1)/s1,  D2 = (y + r2 - R2)/s2,  D3 = A r3 sin(beta)/s3,
    K3 = r3 cos(beta) - D3                         (= dz3/dbeta)
    zs = [z + s1, z + s2, z + r3 sin(beta) + s3, -y]
    J = [[-D1, 1, 0], [-D2, 1, 0], [0, 1, K3], [-1, 0, 0]]    (zs_dot = J qd)

Everything here works on numba-compatible named tuples of floats (no array crosses a call,
so the helpers compile to straight-line code inlined into their callers): :data:`Geometry`
(the nine lengths, from :func:`geometry`), :data:`Legs` (the terms at one ``(y, beta)``, from
:func:`legs`) and :data:`LegRates` (their derivatives, from :func:`leg_rates`). The controller
(:mod:`rtctl.control.core`), the plant (:mod:`sim_hal.plant`) and the array kernels of
:mod:`rtctl.model.kinematics` and :mod:`rtctl.model.dynamics` all take the legs from here.
"""

from __future__ import annotations

import math
from collections import namedtuple

from rtctl.model._jit import kernel
from rtctl.model.layout import (
    MODEL_L1, MODEL_L2, MODEL_L3, MODEL_RB1, MODEL_RB2, MODEL_RB3, MODEL_RP1, MODEL_RP2,
    MODEL_RP3, ST_NONFINITE, ST_OK, ST_SINGULAR,
)

#: platform radii ``rp_i`` (r_i), base radii ``rb_i`` (R_i) and leg lengths ``l_i`` (L_i) [m]
Geometry = namedtuple("Geometry", "rp1 rb1 l1 rp2 rb2 l2 rp3 rb3 l3")

#: the leg terms at ``(y, beta)``: ``status`` (ST_OK, ST_SINGULAR or ST_NONFINITE), the
#: square-root arguments ``S1..S3`` [m^2] and roots ``s1..s3`` [m], ``d1, d2`` [-], ``d3`` [m],
#: ``a`` = A [m], ``sb, cb`` = sin, cos(beta), ``k3`` = K3 [m/rad]
Legs = namedtuple("Legs", "status S1 S2 S3 s1 s2 s3 d1 d2 d3 a sb cb k3")

#: ``dd1 = dD1/dy``, ``dd2 = dD2/dy`` [1/m], ``dd3 = dD3/dbeta``, ``dk3 = dK3/dbeta`` [m/rad^2]
LegRates = namedtuple("LegRates", "dd1 dd2 dd3 dk3")

#: the weighted normal equations of J: ``J^T W J`` by its independent non-zero entries
#: ``h11 h12 h22 h23 h33`` (``h13 = 0``) and ``J^T W r`` as ``g1 g2 g3``
Normal = namedtuple("Normal", "h11 h12 h22 h23 h33 g1 g2 g3")


@kernel(inline="always")
def geometry(model):
    """The :data:`Geometry` of a MODEL_* vector."""
    return Geometry(model[MODEL_RP1], model[MODEL_RB1], model[MODEL_L1], model[MODEL_RP2],
                    model[MODEL_RB2], model[MODEL_L2], model[MODEL_RP3], model[MODEL_RB3],
                    model[MODEL_L3])


@kernel
def legs(geo, y, beta):
    """The :data:`Legs` at ``(y, beta)``.

    A leg with ``S_i <= 0`` gives ``s_i = 0, D_i = 0`` and ST_SINGULAR; a non-finite
    ``(y, beta)`` gives ST_NONFINITE, zeros, the sine and cosine of ``beta`` and
    ``K3 = r3 cos(beta)``.
    """
    sb = math.sin(beta)
    cb = math.cos(beta)
    r3 = geo.rp3
    if not (math.isfinite(y) and math.isfinite(beta)):
        return Legs(ST_NONFINITE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, sb, cb,
                    r3 * cb - 0.0)
    st = ST_OK
    e1 = y - geo.rp1 + geo.rb1
    e2 = y + geo.rp2 - geo.rb2
    a = geo.rb3 - r3 * cb
    big_s1 = geo.l1 ** 2 - e1 * e1
    big_s2 = geo.l2 ** 2 - e2 * e2
    big_s3 = geo.l3 ** 2 - a * a
    if not (big_s1 > 0.0 and big_s2 > 0.0 and big_s3 > 0.0):
        st = ST_SINGULAR
    s1 = math.sqrt(max(big_s1, 0.0))
    s2 = math.sqrt(max(big_s2, 0.0))
    s3 = math.sqrt(max(big_s3, 0.0))
    d1 = e1 / s1 if big_s1 > 0.0 else 0.0
    d2 = e2 / s2 if big_s2 > 0.0 else 0.0
    d3 = a * r3 * sb / s3 if big_s3 > 0.0 else 0.0
    return Legs(st, big_s1, big_s2, big_s3, s1, s2, s3, d1, d2, d3, a, sb, cb, r3 * cb - d3)


@kernel
def leg_rates(geo, lt):
    """The :data:`LegRates` from the :data:`Legs` ``lt`` (a singular leg gives 0).

    ``dD_i/dy = L_i^2 / S_i^(3/2)`` (i = 1, 2),
    ``dD3/dbeta = L3^2 r3^2 sin^2(beta) / S3^(3/2) + r3 A cos(beta) / S3^(1/2)`` (the
    corrected Delta_5 and Delta_6 of the paper) and ``dK3/dbeta = -r3 sin(beta) - dD3/dbeta``.
    """
    r3, sb = geo.rp3, lt.sb
    dd1 = geo.l1 ** 2 / (lt.S1 * lt.s1) if lt.S1 > 0.0 else 0.0
    dd2 = geo.l2 ** 2 / (lt.S2 * lt.s2) if lt.S2 > 0.0 else 0.0
    dd3 = 0.0
    if lt.S3 > 0.0:
        dd3 = geo.l3 ** 2 * r3 * r3 * sb * sb / (lt.S3 * lt.s3) + r3 * lt.a * lt.cb / lt.s3
    return LegRates(dd1, dd2, dd3, -r3 * sb - dd3)


@kernel
def slider_positions(geo, lt, y, z):
    """``zs = IK(y, z, beta)`` (4-tuple) [m] from the :data:`Legs` ``lt`` at ``(y, beta)``."""
    return (z + lt.s1, z + lt.s2, z + geo.rp3 * lt.sb + lt.s3, -y)


@kernel
def jacobian_t(lt):
    """J (row-major 12-tuple, columns [y, z, beta]) from the :data:`Legs` ``lt``."""
    return (-lt.d1, 1.0, 0.0, -lt.d2, 1.0, 0.0, 0.0, 1.0, lt.k3, -1.0, 0.0, 0.0)


@kernel
def jacobian_dot_t(lr, qd0, qd2):
    """dJ/dt (row-major 12-tuple) along ``ydot = qd0``, ``betadot = qd2`` from the
    :data:`LegRates` ``lr``."""
    return (-lr.dd1 * qd0, 0.0, 0.0, -lr.dd2 * qd0, 0.0, 0.0, 0.0, 0.0, lr.dk3 * qd2, 0.0, 0.0,
            0.0)


@kernel
def slider_rates(lt, yd, zd, bd):
    """``J qd`` (4-tuple) [m/s], the product with :func:`jacobian_t` written by its zeros."""
    return (zd - lt.d1 * yd, zd - lt.d2 * yd, zd + lt.k3 * bd, -yd)


@kernel
def task_forces(lt, f1, f2, f3, f4):
    """``J^T F`` (3-tuple) [N, N, N m], the product with :func:`jacobian_t` by its zeros."""
    return (-lt.d1 * f1 - lt.d2 * f2 - f4, f1 + f2 + f3, lt.k3 * f3)


@kernel
def normal_equations(lt, w, r1, r2, r3, r4):
    """The :data:`Normal` ``(J^T W J, J^T W r)`` of :func:`jacobian_t` by its zeros, for the
    weights ``w`` (4-tuple) and the residuals ``r1..r4`` (the Gauss-Newton step of the FK).

    The weights multiply first (``w_i d_i r_i``, not :func:`task_forces` of ``w_i r_i``): the
    order the FK was recorded with. The workspace margin's ``J^T J`` (unit weights,
    :func:`rtctl.model.kinematics.margins_of_legs`) sums ``1 + d1^2 + d2^2`` in another order,
    also recorded, so it keeps its own line.
    """
    d1, d2, k3 = lt.d1, lt.d2, lt.k3
    w1, w2, w3, w4 = w
    return Normal(w1 * d1 * d1 + w2 * d2 * d2 + w4, -(w1 * d1 + w2 * d2), w1 + w2 + w3,
                  w3 * k3, w3 * k3 * k3,
                  -(w1 * d1 * r1 + w2 * d2 * r2 + w4 * r4), w1 * r1 + w2 * r2 + w3 * r3,
                  w3 * k3 * r3)
