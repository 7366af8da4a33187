"""The excitation trajectory ``trajectory.kind: sines``: a sum of sines per task axis in a
smooth window, starting and ending at rest at the centre.

With ``c = (TRAJ_CENTER y, z, TRAJ_BETA)``, ``tt = t - T0``, ``D = TRAJ_SINES_T`` and
``Tr = TRAJ_SINES_RAMP`` (``D >= 2 Tr > 0``), per axis ``a``::

    S_a(tt) = sum_k A_ak sin(2 pi f_ak tt + phi_ak)          (k < TRAJ_SINES_N)
    w(tt)   = s(tt / Tr) s((D - tt) / Tr)                    (s the quintic, clipped to [0, 1])
    x_a     = c_a + w S_a,  x_a' = w' S_a + w S_a',  x_a'' = w'' S_a + 2 w' S_a' + w S_a''

``w`` and its first two derivatives are 0 at ``tt = 0`` and for ``tt >= D``: the reference
starts at rest at ``c`` and ends there (and holds ``c`` after ``D``). The quintic's values
come from :func:`rtctl.control.trajectory.quintic` (passed in: this module does not import
the trajectory module, which dispatches to it).
"""

from __future__ import annotations

import numpy as np

from rtctl.model._jit import kernel
from rtctl.model.layout import TRAJ_SINES_N

__all__ = ["sines_target"]

_TWO_PI = 2.0 * np.pi


@kernel(inline="always")
def _axis(tr, a, w, w1, w2, tt):
    """One axis of :func:`sines_target`: ``(x - c, x', x'')``."""
    s = 0.0
    s1 = 0.0
    s2 = 0.0
    for k in range(TRAJ_SINES_N):
        i = a * TRAJ_SINES_N + k
        amp = tr.sines_amp[i]
        om = _TWO_PI * tr.sines_freq[i]
        arg = om * tt + tr.sines_phase[i]
        sn = np.sin(arg)
        cs = np.cos(arg)
        s += amp * sn
        s1 += amp * om * cs
        s2 -= amp * om * om * sn
    return w * s, w1 * s + w * s1, w2 * s + 2.0 * w1 * s1 + w * s2


@kernel
def sines_target(tr, tt, up, down, ramp):
    """The sines target at ``tt`` (>= 0): ``(q, qd, qdd)`` (3-tuples).

    ``up`` = quintic(tt / ramp), ``down`` = quintic((D - tt) / ramp) (``(s, s', s'')`` in
    their own argument); ``ramp`` [s] > 0.
    """
    r1 = 1.0 / ramp
    r2 = r1 * r1
    w = up[0] * down[0]
    w1 = r1 * (up[1] * down[0] - up[0] * down[1])
    w2 = r2 * (up[2] * down[0] - 2.0 * up[1] * down[1] + up[0] * down[2])
    y = _axis(tr, 0, w, w1, w2, tt)
    z = _axis(tr, 1, w, w1, w2, tt)
    b = _axis(tr, 2, w, w1, w2, tt)
    return ((tr.center[0] + y[0], tr.center[1] + z[0], tr.beta + b[0]),
            (y[1], z[1], b[1]), (y[2], z[2], b[2]))
