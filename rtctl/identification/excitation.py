"""Excitation segments: runs of the configured controller on the trajectories the core
follows (circle, points), each with its own centre, radius, rate, phase and beta.

Every segment is one run (:func:`rtctl.runner.run`) whose lead-in moves the machine from the
start pose onto the segment's trajectory at the segment's beta: the lead-ins excite beta and
its acceleration (the trajectories themselves hold beta), the circles at a high rate and small
radius excite the accelerations, those at a low rate and large radius the pose-dependent
gravity terms, the point-to-point moves (quintic) the velocity range the friction needs.

Design (:func:`design`): ``candidates`` random sets of ``segments`` segments, each segment
drawn within ``identify.excitation`` ranges and kept only when its reference (lead-in
included, as the core plans it) stays within the limits of the configuration: pose inside the
supervisor's position limits (minus ``position_margin``), workspace margins and cond J, task
speeds below ``supervisor.velocity_max``, slider speeds and accelerations below
``trajectory.lead_in.max_slider_speed`` / ``max_slider_accel``, and the inverse-dynamics forces
of the nominal model (min-norm allocation) below ``force_fraction`` of the force bounds and
trips. The set whose stacked base regressor (reference states, rows y, z in N and beta in N m
divided by r3, columns scaled to unit norm) has the smallest condition number wins.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from rtctl import layout as L
from rtctl.identification.regressor import regressor

__all__ = ["Segment", "design", "reference_states", "segment_overrides", "check_segment"]


@dataclass
class Segment:
    """One excitation run: trajectory keys and the run length [s] (lead-in included)."""

    kind: str = "circle"
    center: tuple = (0.0, 0.0)
    radius: float = 0.02
    frequency: float = 1.0
    phase: float = 0.0
    beta: float = 0.0
    count: int = 4
    move_time: float = 0.4
    dwell_time: float = 0.0
    duration: float = 2.0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["center"] = [float(c) for c in self.center]
        return d


def segment_overrides(seg: Segment) -> list[str]:
    """``--set`` overrides that make a configuration run ``seg``."""
    return [f"trajectory.kind={seg.kind}",
            f"trajectory.center=[{seg.center[0]!r}, {seg.center[1]!r}]",
            f"trajectory.radius={seg.radius!r}", f"trajectory.frequency={seg.frequency!r}",
            f"trajectory.phase={seg.phase!r}", f"trajectory.beta={seg.beta!r}",
            f"trajectory.points.count={int(seg.count)}",
            f"trajectory.points.move_time={seg.move_time!r}",
            f"trajectory.points.dwell_time={seg.dwell_time!r}",
            f"loop.duration_s={seg.duration!r}"]


def reference_states(cfg, seg: Segment, p0, sample_hz: float):
    """The reference the core will follow in ``seg`` from ``p0``: ``(t, q, qd, qdd)``."""
    from rtctl.config.loader import config_from_dict
    from rtctl.control.trajectory import plan_lead_in_report, reference
    from rtctl.core import Core

    c = config_from_dict(cfg.to_dict(), getattr(cfg, "source", "<dict>"), segment_overrides(seg))
    core = Core.from_config(c)
    li = core.lead_in
    plan = plan_lead_in_report(core.model, core.traj, int(core.opts[L.OPT_TRAJ]),
                               np.asarray(p0, dtype=np.float64), 0.0, li.max_slider_speed,
                               li.max_slider_accel, li.min_duration)
    if not plan.target_within_limits:     # refused before the planner would warn about it
        raise ValueError("slider speed or acceleration of the target beyond the limits")
    core.activate(np.asarray(p0, dtype=np.float64), 0.0)
    t = np.arange(0.0, seg.duration, 1.0 / sample_hz)
    q, qd, qdd = (np.zeros((t.size, 3)) for _ in range(3))
    kind = int(core.opts[L.OPT_TRAJ])
    traj = core.traj.copy()
    st = 0
    for k, tk in enumerate(t):
        st |= reference(traj, kind, float(tk), q[k], qd[k], qdd[k])
    if st:
        raise ValueError(f"segment {seg}: reference status {L.status_names(st)}")
    return t, q, qd, qdd


def _limits(cfg):
    s, li, al = cfg["supervisor"], cfg["trajectory"]["lead_in"], cfg["allocation"]
    fmax = np.minimum(np.minimum(np.abs(al["force_max"]), np.abs(al["force_min"])),
                      np.asarray(s["force_trip"], dtype=float))
    return (np.asarray(s["position_min"], float), np.asarray(s["position_max"], float),
            np.asarray(s["velocity_max"], float), float(li["max_slider_speed"]),
            float(li["max_slider_accel"]), fmax, float(s["margin_min"]), float(s["cond_max"]))


def check_segment(cfg, model, seg: Segment, p0, ex) -> tuple[bool, str, tuple]:
    """Whether ``seg``'s reference stays within the limits (module docstring): ``(ok, why,
    (t, q, qd, qdd))``. ``ex`` is the ``identify.excitation`` section."""
    from rtctl.dynamics import dynamics_terms
    from rtctl.kinematics import jacobian, jacobian_dot, workspace_margins

    try:
        t, q, qd, qdd = reference_states(cfg, seg, p0, float(ex["sample_hz"]))
    except ValueError as exc:
        return False, str(exc), ()
    qmin, qmax, vmax, smax, amax, fmax, margin_min, cond_max = _limits(cfg)
    pm = float(ex["position_margin"])
    if np.any(q < qmin + pm) or np.any(q > qmax - pm):
        return False, "pose limits", ()
    if np.any(np.abs(qd) > vmax):
        return False, "task speed", ()
    M, C, G = np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    J, Jd, ws, mg = np.empty((4, 3)), np.empty((4, 3)), np.zeros(L.WS_SIZE), np.zeros(4)
    frac = float(ex["force_fraction"])
    for k in range(t.size):
        if workspace_margins(model, q[k], margin_min, cond_max, ws, mg):
            return False, "workspace margins", ()
        jacobian(model, q[k], J)
        jacobian_dot(model, q[k], qd[k], Jd)
        if np.any(np.abs(J @ qd[k]) > smax * 1.0001):
            return False, "slider speed", ()
        if np.any(np.abs(J @ qdd[k] + Jd @ qd[k]) > amax):
            return False, "slider acceleration", ()
        dynamics_terms(model, q[k], qd[k], M, C, G)
        tau = M @ qdd[k] + C @ qd[k] + G
        f = J @ np.linalg.solve(J.T @ J, tau)
        if np.any(np.abs(f) > frac * fmax):
            return False, "forces", ()
    return True, "", (t, q, qd, qdd)


def _draw(rng, ex, duration: float) -> Segment:
    r_lo, r_hi = ex["radius"]
    f_lo, f_hi = ex["frequency"]
    cm, bm = float(ex["center_max"]), float(ex["beta_max"])
    kind = "points" if rng.random() < float(ex["points_fraction"]) else "circle"
    return Segment(kind=kind, center=tuple(float(c) for c in rng.uniform(-cm, cm, 2)),
                   radius=float(rng.uniform(r_lo, r_hi)), frequency=float(rng.uniform(f_lo, f_hi)),
                   phase=float(rng.uniform(0, 2 * np.pi)), beta=float(rng.uniform(-bm, bm)),
                   count=int(rng.integers(3, 9)), move_time=float(rng.uniform(0.25, 0.6)),
                   dwell_time=float(rng.uniform(0.0, 0.1)), duration=duration)


def stacked_condition(model, states, base, fitted_cols, v_eps: float) -> float:
    """Condition number of the stacked base regressor at reference states (see module)."""
    Y = np.concatenate([regressor(model, q, qd, qdd, v_eps)[0] for (_, q, qd, qdd) in states])
    Y[:, 2, :] /= model[L.MODEL_RP3]
    W = Y.reshape(-1, Y.shape[-1])[:, base.independent]
    n = np.linalg.norm(W, axis=0)
    if np.any(n == 0):
        return float("inf")
    return float(np.linalg.cond(W / n))


def design(cfg, model, base, n_segments: int, seed: int, p0, *, candidates: int | None = None,
           v_eps: float = 1e-3, max_draws: int = 40):
    """The best of ``candidates`` random segment sets: ``(segments, condition, tried)``.

    Raises ValueError when no segment within the limits is found in ``max_draws`` draws.
    """
    ex = cfg["identify"]["excitation"]
    candidates = int(ex["candidates"]) if candidates is None else int(candidates)
    rng = np.random.default_rng(seed)
    duration = float(ex["segment_s"])
    best, best_cond = None, float("inf")
    for _ in range(max(1, candidates)):
        segs, states = [], []
        for _ in range(n_segments):
            for _ in range(max_draws):
                seg = _draw(rng, ex, duration)
                ok, _, st = check_segment(cfg, model, seg, p0, ex)
                if ok:
                    segs.append(seg)
                    states.append(st)
                    break
            else:
                raise ValueError(f"identify.excitation: no segment within the limits in "
                                 f"{max_draws} draws (narrow radius / frequency / beta_max)")
        cond = stacked_condition(model, states, base, None, v_eps)
        if cond < best_cond:
            best, best_cond = segs, cond
    return best, best_cond, candidates
