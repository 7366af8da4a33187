"""Excitation segments: runs of the configured controller on ``trajectory.kind: sines``, a
sum of sines per task axis (y, z and beta) about the start pose in a window that starts and
ends at rest (:mod:`rtctl.control.sines`).

Design (:func:`design`): ``candidates`` random sets of ``segments`` segments. Each segment
draws ``TRAJ_SINES_N`` frequencies per axis uniformly in ``identify.excitation.frequency`` and
phases uniformly in [0, 2 pi), with amplitudes ``amplitude_a / TRAJ_SINES_N`` (the axis' sum
peaks at most at ``amplitude_a``). Its reference (lead-in included, as the core plans it) is
checked against the limits of the configuration: pose inside the supervisor's position limits
(minus ``position_margin``), workspace margins and cond J, task speeds below
``supervisor.velocity_max``, slider speeds and accelerations below
``trajectory.lead_in.max_slider_speed`` / ``max_slider_accel``, and the inverse-dynamics forces
of the nominal model (rotors included, min-norm allocation) below ``force_fraction`` of the
force bounds and trips. A segment over a limit is shrunk (every amplitude times 0.95 / the
worst ratio, at most 12 times). The set whose stacked base regressor (reference states, rows
y, z in N and beta in N m divided by r3, columns scaled to unit norm) has the smallest
condition number wins.
"""

from __future__ import annotations

from collections import namedtuple
from dataclasses import asdict, dataclass, field

import numpy as np

from rtctl.model import layout as L
from rtctl.analysis.identification.regressor import regressor

__all__ = ["Segment", "design", "reference_states", "segment_overrides", "check_segment"]

_N = L.TRAJ_SINES_N


def _mat(x) -> str:
    return "[" + ", ".join("[" + ", ".join(repr(float(v)) for v in row) + "]" for row in x) + "]"


@dataclass
class Segment:
    """One excitation run: the sines about ``center`` / ``beta`` and the run length [s]."""

    center: tuple = (0.0, 0.0)
    beta: float = 0.0
    amplitude: list = field(default_factory=lambda: [[0.0] * _N] * 3)
    frequency: list = field(default_factory=lambda: [[1.0] * _N] * 3)
    phase: list = field(default_factory=lambda: [[0.0] * _N] * 3)
    window: float = 6.0
    ramp: float = 0.8
    duration: float = 6.5

    def to_dict(self) -> dict:
        d = asdict(self)
        d["center"] = [float(c) for c in self.center]
        for k in ("amplitude", "frequency", "phase"):
            d[k] = np.asarray(d[k], dtype=float).tolist()
        return d

    def scaled(self, s: float) -> "Segment":
        d = asdict(self)
        d["amplitude"] = (np.asarray(self.amplitude) * s).tolist()
        return Segment(**d)


def segment_overrides(seg: Segment) -> list[str]:
    """``--set`` overrides that make a configuration run ``seg``."""
    return ["trajectory.kind=sines",
            f"trajectory.center=[{float(seg.center[0])!r}, {float(seg.center[1])!r}]",
            f"trajectory.beta={float(seg.beta)!r}",
            f"trajectory.sines.duration={seg.window!r}", f"trajectory.sines.ramp={seg.ramp!r}",
            f"trajectory.sines.amplitude={_mat(seg.amplitude)}",
            f"trajectory.sines.frequency={_mat(seg.frequency)}",
            f"trajectory.sines.phase={_mat(seg.phase)}", f"loop.duration_s={seg.duration!r}"]


def reference_states(cfg, seg: Segment, p0, sample_hz: float):
    """The reference the core will follow in ``seg`` from ``p0``: ``(t, q, qd, qdd)``."""
    from rtctl.config.loader import config_from_dict
    from rtctl.control.trajectory import reference
    from rtctl.control.core import Core

    c = config_from_dict(cfg.to_dict(), getattr(cfg, "source", "<dict>"), segment_overrides(seg))
    core = Core.from_config(c)
    core.activate(np.asarray(p0, dtype=np.float64), 0.0)
    t = np.arange(0.0, seg.duration, 1.0 / sample_hz)
    q, qd, qdd = (np.zeros((t.size, 3)) for _ in range(3))
    kind = int(core.opts[L.OPT_TRAJ])
    traj, start = core.traj.copy(), core.start.copy()
    st = 0
    for k, tk in enumerate(t):
        st |= reference(traj, start, kind, float(tk), q[k], qd[k], qdd[k])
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


def check_segment(cfg, model, seg: Segment, p0, ex) -> tuple[float, str, tuple]:
    """The worst ratio of ``seg``'s reference to the limits (module docstring; <= 1: within
    them): ``(ratio, which, (t, q, qd, qdd))``. ``ex`` is ``identify.excitation``."""
    from rtctl.model.dynamics import dynamics_terms
    from rtctl.model.kinematics import jacobian, jacobian_dot, workspace_margins

    t, q, qd, qdd = reference_states(cfg, seg, p0, float(ex["sample_hz"]))
    qmin, qmax, vmax, smax, amax, fmax, margin_min, cond_max = _limits(cfg)
    pm = float(ex["position_margin"])
    c = np.array([seg.center[0], seg.center[1], seg.beta])
    room = np.maximum(np.minimum(qmax - pm - c, c - qmin - pm), 1e-12)
    ratios = {"pose limits": float(np.max(np.abs(q - c) / room)),
              "task speed": float(np.max(np.abs(qd) / vmax))}
    M, C, G = np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    J, Jd, ws, mg = np.empty((4, 3)), np.empty((4, 3)), np.zeros(L.WS_SIZE), np.zeros(4)
    frac = float(ex["force_fraction"])
    sv = sa = fr = 0.0
    for k in range(t.size):
        if workspace_margins(model, q[k], margin_min, cond_max, ws, mg):
            ratios["workspace margins"] = 2.0
            break
        jacobian(model, q[k], J)
        jacobian_dot(model, q[k], qd[k], Jd)
        sv = max(sv, float(np.max(np.abs(J @ qd[k]))) / smax)
        sa = max(sa, float(np.max(np.abs(J @ qdd[k] + Jd @ qd[k]))) / amax)
        dynamics_terms(model, q[k], qd[k], M, C, G)
        f = J @ np.linalg.solve(J.T @ J, M @ qdd[k] + C @ qd[k] + G)
        fr = max(fr, float(np.max(np.abs(f) / (frac * fmax))))
    ratios.update({"slider speed": sv, "slider acceleration": sa, "forces": fr})
    which = max(ratios, key=ratios.get)
    return ratios[which], which, (t, q, qd, qdd)


def _draw(rng, ex, p0, window: float, ramp: float, run_s: float) -> Segment:
    f_lo, f_hi = ex["frequency"]
    amp = np.asarray(ex["amplitude"], dtype=float)[:, None] / _N * np.ones((3, _N))
    return Segment(center=(float(p0[0]), float(p0[1])), beta=float(p0[2]),
                   amplitude=amp.tolist(), frequency=rng.uniform(f_lo, f_hi, (3, _N)).tolist(),
                   phase=rng.uniform(0.0, 2 * np.pi, (3, _N)).tolist(), window=window,
                   ramp=ramp, duration=run_s)


def stacked_condition(model, states, base, fitted_cols, v_eps: float) -> float:
    """Condition number of the stacked base regressor at reference states (see module)."""
    Y = np.concatenate([regressor(model, q, qd, qdd, v_eps)[0] for (_, q, qd, qdd) in states])
    Y[:, 2, :] /= model[L.MODEL_RP3]
    W = Y.reshape(-1, Y.shape[-1])[:, base.independent]
    n = np.linalg.norm(W, axis=0)
    if np.any(n == 0):
        return float("inf")
    return float(np.linalg.cond(W / n))


def within_limits(cfg, model, seg: Segment, p0, ex, max_shrink: int = 12):
    """``seg`` shrunk until its reference is within the limits: ``(segment, states)``."""
    for _ in range(max_shrink + 1):
        ratio, which, st = check_segment(cfg, model, seg, p0, ex)
        if ratio <= 1.0:
            return seg, st
        seg = seg.scaled(min(0.95 / ratio, 0.95))
    raise ValueError(f"identify.excitation: no amplitude keeps the sines within the {which} "
                     f"(ratio {ratio:.3g}; lower identify.excitation.amplitude / frequency)")


#: :func:`design`'s result: the best ``segments``, their ``condition`` number and how many
#: sets were ``tried``
Design = namedtuple("Design", "segments condition tried")


def design(cfg, model, base, n_segments: int, seed: int, p0, *, candidates: int | None = None,
           v_eps: float = 1e-3) -> Design:
    """The best of ``candidates`` random segment sets: the :data:`Design`."""
    ex = cfg["identify"]["excitation"]
    candidates = int(ex["candidates"]) if candidates is None else int(candidates)
    rng = np.random.default_rng(seed)
    window, ramp = float(ex["segment_s"]), float(ex["ramp_s"])
    if not window >= 2.0 * ramp:
        raise ValueError(f"identify.excitation.segment_s = {window}: must be >= 2 * "
                         f"identify.excitation.ramp_s = {2.0 * ramp:g} (unit s)")
    # the lead-in (from rest at p0 onto a reference at rest at p0) and a short hold after
    run_s = window + float(cfg["trajectory"]["lead_in"]["min_duration"]) + 0.2
    best, best_cond = None, float("inf")
    for _ in range(max(1, candidates)):
        segs, states = [], []
        for _ in range(n_segments):
            seg, st = within_limits(cfg, model, _draw(rng, ex, p0, window, ramp, run_s), p0, ex)
            segs.append(seg)
            states.append(st)
        cond = stacked_condition(model, states, base, None, v_eps)
        if cond < best_cond:
            best, best_cond = segs, cond
    return Design(best, best_cond, candidates)
