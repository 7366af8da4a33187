"""Building blocks of the laws (steps 1-4 of :mod:`rtctl.control.laws`): the gains by name,
the synchronisation matrix ``sigma(alpha)``, ``A = I + Gamma sigma``, the contour error, the
sliding surface ``s = A edot + Lambda A e`` and the switching term ``w``.

Tuple helpers (``*_t``; 3-vectors as 3-tuples, 3x3 matrices as row-major 9-tuples, the gains
as :data:`Gains`) for the fused cycle, and their array kernels.
"""

from __future__ import annotations

import math
from collections import namedtuple

from rtctl.model._jit import kernel
from rtctl.model import layout
from rtctl.model.controllers import GAINS
from rtctl.model.linalg3 import dot3_0, store3, store_rows, t3
from rtctl.model.layout import (
    RHO_NORM2, RHO_PER_AXIS, SIGMA_PAPER, SIGMA_PROJECTOR, ST_BAD_INPUT, ST_NONFINITE, ST_OK,
    SWITCH_SAT, SWITCH_SGN,
)


# ----------------------------------------------------------------------------- gains
# The laws are computed on tuples of floats (3-vectors, row-major 3x3 matrices as 9-tuples,
# the gains as the named tuple Gains): no array crosses a call, so the compiled helpers inline
# into the fused cycle without reference counting. The array kernels are adapters.

#: the GAIN_* vector by name: per-axis 3-tuples [y, z, beta] and the estimator scalars, one
#: field per declaration of the controller table (``GAINS``: ``Gain.field``), in slot order
Gains = namedtuple("Gains", [d.field for d in GAINS])


@kernel(inline="always")
def _axes(v, o):
    return (v[o], v[o + 1], v[o + 2])


def _gains_of_source() -> str:
    """The source of :func:`gains_of`: one argument of ``Gains`` per declaration (numba builds
    no named tuple of a length known only at run time, so the constructor is written out)."""
    assert all(d.size in (1, 3) for d in GAINS), "a gain is a scalar or per axis"
    slot = {d.const: getattr(layout, d.const) for d in GAINS}      # GAIN_* of the layout
    parts = [f"_axes(params, o + {slot[d.const]})" if d.size == 3
             else f"params[o + {slot[d.const]}]" for d in GAINS]
    return ("def gains_of(params, o):\n"
            '    """The :data:`Gains` of the GAIN_* vector ``params[o:o + GAIN_SIZE]``."""\n'
            f"    return Gains({', '.join(parts)})\n")


# compiled under this file's name, so numba caches it as it does the kernels written here
exec(compile(_gains_of_source(), __file__, "exec"), globals())
gains_of = kernel(inline="always")(gains_of)  # noqa: F821  (defined by the exec above)


# ----------------------------------------------------------------------------- building blocks
@kernel
def sigma_matrix(sigma_kind, sa, ca):
    """``(status, sigma)`` (9-tuple) for ``sa, ca = sin, cos(alpha)`` (:func:`sync_matrices`)."""
    if sigma_kind == SIGMA_PAPER:
        return ST_OK, (-sa * sa, ca * sa, 0.0, -ca * sa, ca * ca, 0.0, 0.0, 0.0, 1.0)
    if sigma_kind == SIGMA_PROJECTOR:
        return ST_OK, (sa * sa, -ca * sa, 0.0, -ca * sa, ca * ca, 0.0, 0.0, 0.0, 1.0)
    return ST_BAD_INPUT, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


@kernel
def coupling_matrix(g, sig):
    """``A = I + Gamma sigma`` (9-tuple) for the 9-tuple ``sig``."""
    g1, g2, g3 = g.gamma
    return (g1 * sig[0] + 1.0, g1 * sig[1] + 0.0, g1 * sig[2] + 0.0,
            g2 * sig[3] + 0.0, g2 * sig[4] + 1.0, g2 * sig[5] + 0.0,
            g3 * sig[6] + 0.0, g3 * sig[7] + 0.0, g3 * sig[8] + 1.0)


@kernel
def sync_matrices(gains, sigma_kind, alpha, out_sigma, out_A):
    """Synchronisation matrix ``sigma(alpha)`` and coupling matrix ``A = I + Gamma sigma``.

    Parameters
    ----------
    gains : (GAIN_SIZE,) float64, Gamma at ``GAIN_GAMMA``.
    sigma_kind : int, ``SIGMA_PAPER`` (eq. 29) or ``SIGMA_PROJECTOR`` (``n n^T``).
    alpha : float, tangent angle of the desired path [rad].
    out_sigma, out_A : (3, 3) float64, modified in place.

    Returns
    -------
    int : ST_OK, ST_BAD_INPUT for an unknown ``sigma_kind``, ST_NONFINITE for a bad ``alpha``.
    """
    if not math.isfinite(alpha):
        alpha = 0.0
        st = ST_NONFINITE
    else:
        st = ST_OK
    st_k, sig = sigma_matrix(sigma_kind, math.sin(alpha), math.cos(alpha))
    store_rows(sig, out_sigma)
    store_rows(coupling_matrix(gains_of(gains, 0), sig), out_A)
    return st | st_k


@kernel
def contour_error_t(e, sa, ca):
    """Signed contour error ``e_c = -e_y sin(alpha) + e_z cos(alpha)`` [m] (eq. 26) from
    ``sa, ca = sin, cos(alpha)``."""
    return -e[0] * sa + e[1] * ca


@kernel
def contour_error(e, alpha):
    """:func:`contour_error_t` at the tangent angle ``alpha`` [rad]."""
    return contour_error_t(e, math.sin(alpha), math.cos(alpha))


@kernel
def sliding_surface_t(g, A, e, edot):
    """Sliding surface (31) ``s = A edot + Lambda A e`` (3-tuple) [m/s, rad/s]."""
    lam = g.lam
    return (dot3_0(A[0], A[1], A[2], edot) + lam[0] * dot3_0(A[0], A[1], A[2], e),
            dot3_0(A[3], A[4], A[5], edot) + lam[1] * dot3_0(A[3], A[4], A[5], e),
            dot3_0(A[6], A[7], A[8], edot) + lam[2] * dot3_0(A[6], A[7], A[8], e))


@kernel
def switch_value(switch_kind, x, phi):
    """sgn(x) or sat(x / phi)."""
    if switch_kind == SWITCH_SAT:
        v = x / phi
        return 1.0 if v > 1.0 else (-1.0 if v < -1.0 else v)
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


@kernel
def switching_term_t(g, switch_kind, rho_kind, rho, s):
    """``(status, w)`` of :func:`switching_term` from tuples."""
    if not ((switch_kind == SWITCH_SGN or switch_kind == SWITCH_SAT)
            and (rho_kind == RHO_NORM2 or rho_kind == RHO_PER_AXIS)):
        return ST_BAD_INPUT, (0.0, 0.0, 0.0)
    norm = math.sqrt(rho[0] * rho[0] + rho[1] * rho[1] + rho[2] * rho[2])
    kw, phi = g.kw, g.phi
    n1 = norm if rho_kind == RHO_NORM2 else abs(rho[0])
    n2 = norm if rho_kind == RHO_NORM2 else abs(rho[1])
    n3 = norm if rho_kind == RHO_NORM2 else abs(rho[2])
    return ST_OK, (kw[0] * n1 * switch_value(switch_kind, s[0], phi[0]),
                   kw[1] * n2 * switch_value(switch_kind, s[1], phi[1]),
                   kw[2] * n3 * switch_value(switch_kind, s[2], phi[2]))


@kernel
def switching_term(gains, switch_kind, rho_kind, rho, s, out_w):
    """Weighted-integral switching term ``w_i = k_w,i N_i sw(s_i)`` into ``out_w`` (3,).

    ``N_i = ||rho||_2`` (RHO_NORM2) or ``|rho_i|`` (RHO_PER_AXIS); ``sw = sgn`` (SWITCH_SGN) or
    ``sat(s_i / phi_i)`` (SWITCH_SAT). Returns ST_BAD_INPUT for an unknown option (``w = 0``).
    """
    st, w = switching_term_t(gains_of(gains, 0), switch_kind, rho_kind, t3(rho), t3(s))
    store3(w, out_w)
    return st
