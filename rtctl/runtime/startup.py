"""The start-up steps of a run that stand on their own: the start pose from the slider
readings (:func:`start_pose`), the delays the gain check covers (:func:`gain_check_delays`),
the gain check itself as the runner logs it, and :func:`activated_sim` for the tools that drive
the loop themselves (``rtctl latency``, the loop benchmarks). :mod:`rtctl.runtime.runner` puts
them in order.
"""

from __future__ import annotations

import numpy as np

from hal import registry as backend_registry
from hal.interface import HalError
from rtctl.model import layout as L

__all__ = ["start_pose", "activated_sim", "gain_check_delays", "run_gain_check"]


def start_pose(model: np.ndarray, zs: np.ndarray, exclude: int, tol: float,
               max_iter: int = 100) -> tuple[np.ndarray, float]:
    """Pose (3,) [m, m, rad] from slider readings (4,) [m] by FK from the home pose.

    Returns the pose and the encoder-consistency residual [m].

    Raises
    ------
    HalError
        If the readings are not finite or FK fails (the machine cannot be located).
    """
    from rtctl.model.kinematics import fk_weights, forward_kinematics
    if not np.all(np.isfinite(zs)):
        raise HalError(f"start pose: slider readings {zs.tolist()} are not finite")
    pose, info = np.zeros(3), np.zeros(2)
    st = forward_kinematics(model, zs, fk_weights(exclude), np.zeros(3), float(max_iter),
                            float(tol), np.zeros(L.WS_SIZE), pose, info)
    if st & (L.ST_SINGULAR | L.ST_NONFINITE | L.ST_BAD_INPUT | L.ST_NOT_CONVERGED):
        raise HalError(f"start pose: forward kinematics failed for sliders {zs.tolist()} m "
                       f"({', '.join(L.status_names(st))})")
    return pose, float(info[0])


def activated_sim(cfg, pacing: str):
    """A warmed core and an ACTIVE sim backend holding the measured start pose, for tools that
    drive :class:`rtctl.runtime.loop.Loop` themselves (``rtctl latency``, the loop benchmarks).

    Returns ``(core, hw, zs)``; the caller ends with ``hw.deactivate(); hw.close()`` (done
    here if the set-up fails).
    """
    from rtctl.control.core import Core

    core = Core.from_config(cfg)
    hw = backend_registry.create("sim", cfg, core.model, core.dt, pacing=pacing)
    hw.configure()
    try:
        core.warm_up()
        zs = np.zeros(4)
        hw.read(0, zs)
        p0, _ = start_pose(core.model, zs, int(core.opts[L.OPT_FK_EXCLUDE]),
                           float(core.params[L.OFF_LIMITS + L.LIM_FK_TOL]))
        core.activate(p0, 0.0)
        hw.activate()
    except BaseException:
        hw.deactivate()
        hw.close()
        raise
    return core, hw, zs


def gain_check_delays(backend) -> list[int]:
    """The delays [cycles] the gain check must cover for ``backend``: its measurement delay
    and every delay 1..``max_delay_cycles`` its link accepts before reporting a timeout."""
    delay = int(getattr(backend, "measurement_delay_cycles", 0))
    top = int(getattr(backend, "max_delay_cycles", 0))
    return sorted({delay, *range(1, top + 1)})


def run_gain_check(cfg, delays: list[int], log) -> str:
    try:
        from rtctl.analysis import gaincheck
    except ImportError:
        log.info("gain_check", result="skipped: rtctl.analysis.gaincheck not installed")
        return "not available"
    if not cfg["gain_check"]["enabled"]:
        log.info("gain_check", result="disabled in the configuration")
        return "disabled"
    tables = []
    for d in delays:
        try:
            report = gaincheck.enforce_gain_check(cfg, d)
        except gaincheck.GainCheckError as exc:
            raise gaincheck.GainCheckError(
                f"{exc} (the link accepts delays up to {max(delays)} cycle(s): every delay in "
                f"{delays} is checked)") from None
        if report is None:
            return "disabled"
        radius = getattr(report, "radius", None)
        log.info("gain_check", result="passed", delay_cycles=d,
                 fast_mode_radius=None if radius is None else round(float(radius), 6))
        tables.append(report.table() if hasattr(report, "table") else str(report))
    return "\n".join(tables)

