"""The slider forces that hold a pose at rest: gravity at that pose, allocated as the core does.

At rest (``qd = qdd = 0``) the dynamics ``M qdd + C qd + G = J^T F`` reduce to ``J^T F = G``:
:func:`hold_forces` evaluates the controller model's gravity vector ``G`` at the pose
(:func:`rtctl.model.dynamics.gravity_vector`) and maps it to four slider forces with the allocation
the core uses (``allocation.kind``: minimum-norm, or bounded with the configured limits and
preload; :func:`rtctl.control.allocation.allocate_forces`). The command is the drive train's
inverse of those slider forces (:func:`rtctl.model.drive_train.drive_command_checked`: efficiency
and force offset; no friction at rest), and the bounds hold the command as in the core. The runner
passes them to the backend's ``activate(hold_forces)``, so the enable already holds the measured
start pose, and starts the loop's held output (the force a ramp stop starts from before the first
computed force) from them. Not for the cycle: it allocates.
"""

from __future__ import annotations

import numpy as np

from rtctl.model import layout as L

__all__ = ["hold_forces"]


def hold_forces(params: np.ndarray, opts: np.ndarray, pose) -> tuple[np.ndarray, float]:
    """Slider forces (4,) [N] that hold ``pose`` (3,) [m, m, rad] at rest, and the residual.

    Parameters
    ----------
    params, opts : ndarray
        The core's parameter and option arrays (:class:`rtctl.control.core.Core` ``params`` /
        ``opts``): the model, the allocation kind and its limits come from them.
    pose : (3,) array_like
        The pose to hold (the measured start pose).

    Returns
    -------
    F : ndarray (4,)
        The commands [N] whose slider forces ``F_s`` give ``J^T F_s = G`` (when the allocation
        is feasible): ``F = (F_s - F_off) / eta`` by the drive train of the model.
    residual : float
        ``||J^T F - G||`` [N, N m mixed]: zero unless the bounds cannot give G.

    Raises
    ------
    ValueError
        If the pose is outside the workspace, not finite, or J is singular there.
    """
    from rtctl.control.allocation import allocate_forces
    from rtctl.model.drive_train import drive_command_checked, slider_bounds_checked
    from rtctl.model.dynamics import gravity_vector_checked
    from rtctl.model.kinematics import jacobian_checked

    model = np.asarray(params)[L.OFF_MODEL:L.OFF_MODEL + L.MODEL_SIZE]
    q = np.asarray(pose, dtype=np.float64)
    g = gravity_vector_checked(model, q)
    j = jacobian_checked(model, q)
    rest = np.zeros(3)
    if int(opts[L.OPT_ALLOC]) == L.ALLOC_BOUNDED:
        # as the core: the bounds hold the command, so the allocation gets them at the
        # sliders (eta b + F_off at rest), and the command is clipped to them (rounding only)
        lim = np.asarray(params)[L.OFF_LIMITS:L.OFF_LIMITS + L.LIM_SIZE]
        lo, hi = lim[L.LIM_FMIN:L.LIM_FMIN + 4], lim[L.LIM_FMAX:L.LIM_FMAX + 4]
        slo, shi = slider_bounds_checked(params, j, rest, lo, hi)
        f, _ = allocate_forces(j, g, slo, shi, lim[L.LIM_PRELOAD:L.LIM_PRELOAD + 4])
    else:
        lo, hi = np.full(4, -np.inf), np.full(4, np.inf)
        f, _ = allocate_forces(j, g)
    if not np.all(np.isfinite(f)):
        raise ValueError(f"hold forces at pose {q.tolist()}: not finite ({f.tolist()})")
    res = float(np.linalg.norm(j.T @ f - g))
    # the command the modelled drive train turns into f at rest (efficiency, force offset)
    return np.clip(drive_command_checked(params, j, rest, f), lo, hi), res
