"""The uncertainty set of ``rtctl tune`` and the gain check over it.

Plants. ``tune.uncertainty`` gives a range per plant key; the *corners* are every combination
of the range ends (a range with equal ends gives one value). Each corner is a patch of the
``plant`` section (:func:`corner_patches`) that replaces the configured value of those keys;
everything else of the configured plant (disturbance, encoder noise and quantisation,
saturation, substeps) stays.

Gain check over the set (:func:`robust_check`). The sampled loop of
:mod:`rtctl.analysis.gaincheck` is linearised with the controller on the nominal ``machine``
model and the *plant* of the corner (:func:`perturbed_loop`): its model (masses,
``plant.mass_scale``, the legs' rotation, the reflected rotor inertia
``plant.drive_train.rotor_inertia``) and its plant vector (screw efficiency, amplifier
bandwidth with its lag states, viscous friction) without the parts the gain check leaves out
(Coulomb friction, encoder noise and quantisation, the disturbance, force saturation, and the
force offset: a constant force, which has no linear term). Coulomb friction's linearisation
at rest, the slope ``F_c / v_eps`` of the smoothed sign, is a large damping that a moving
slider does not have, so it enters the simulations only. The check runs at the rate for every
delay from the given one to ``tune.margin.extra_delay_cycles`` more, at every
``gain_check.poses`` entry (and, for the adaptive SMC, every tangent angle of
``gaincheck.ALPHAS``), and passes when every fast mode is inside
``tune.margin.max_spectral_radius`` and every slow mode inside the unit circle.
It stops at the first failure (the largest delay first, then the lightest plant and the
slowest amplifier).
"""

from __future__ import annotations

import itertools
from collections import namedtuple
from dataclasses import dataclass

import numpy as np

from rtctl.model import layout as L
from rtctl.config.build import build_plant_arrays
from rtctl.analysis.gaincheck import ALPHAS, LoopModel, classify_modes, loop_jacobian

__all__ = ["corner_patches", "check_corners", "robust_check", "RobustVerdict", "corner_label"]

#: one uncertain parameter: its ``tune.uncertainty`` key ``name``, its ``path`` in ``plant``,
#: whether it is ``broadcast`` to the 4 sliders and whether it enters the gain ``check``
Uncertain = namedtuple("Uncertain", "name path broadcast check")
UNCERTAIN_KEYS = (Uncertain("mass_scale", ("mass_scale",), False, True),
                  Uncertain("rotor_inertia", ("drive_train", "rotor_inertia"), True, True),
                  Uncertain("amplifier_bandwidth", ("drive_train", "amplifier_bandwidth_hz"),
                            True, True),
                  Uncertain("viscous", ("drive_train", "friction", "viscous"), True, True),
                  Uncertain("coulomb", ("drive_train", "friction", "coulomb"), True, False))


def _ends(cfg, name: str) -> list[float]:
    lo, hi = (float(v) for v in cfg["tune"]["uncertainty"][name])
    if lo > hi:
        raise ValueError(f"tune.uncertainty.{name} = [{lo:g}, {hi:g}]: the low end must be <= "
                         "the high end")
    return [lo] if lo == hi else [lo, hi]


def _patch(values: dict) -> dict:
    plant: dict = {}
    for key in UNCERTAIN_KEYS:
        if key.name not in values:
            continue
        node = plant
        for part in key.path[:-1]:
            node = node.setdefault(part, {})
        value = values[key.name]
        node[key.path[-1]] = [value] * 4 if key.broadcast else value
    return {"plant": plant}


# plant slots the check leaves as gaincheck.LoopModel sets them (zero, its saturation, or the
# machine's force offset, which the feedforward cancels: a constant force has no linear term)
_LEFT_OUT = ((L.PL_COUL, 4), (L.PL_VEPS, 1), (L.PL_FSAT, 4), (L.PL_CPM, 4), (L.PL_NOISE, 4),
             (L.PL_DIST_AMP, 3), (L.PL_DIST_FREQ, 3), (L.PL_DIST_PHASE, 3), (L.PL_DIST_BIAS, 3),
             (L.PL_DT_SUB, 1), (L.PL_ENC_OFFSET, 4), (L.PL_FOFF, 4))


def corner_values(cfg, for_check: bool = False) -> list[dict]:
    """The corners as ``{key: value}`` (only the keys of the gain check when ``for_check``)."""
    names = [k.name for k in UNCERTAIN_KEYS if k.check or not for_check]
    ends = [_ends(cfg, n) for n in names]
    return [dict(zip(names, combo)) for combo in itertools.product(*ends)]


def corner_patches(cfg, for_check: bool = False) -> list[dict]:
    """One ``{"plant": {...}}`` patch per corner (see the module docstring)."""
    return [_patch(v) for v in corner_values(cfg, for_check)]


def corner_label(values: dict) -> str:
    """Short text of a corner: ``mass x1.3, rotor 0.000163, visc 20, coul 5``."""
    parts = {"mass_scale": "mass x{:g}", "rotor_inertia": "rotor {:.3g}",
             "amplifier_bandwidth": "amp {:g} Hz", "viscous": "visc {:g}", "coulomb": "coul {:g}"}
    return ", ".join(parts[k].format(v) for k, v in values.items())


@dataclass
class RobustVerdict:
    """Result of :func:`robust_check`.

    Attributes
    ----------
    ok : every corner, delay and pose passed.
    radius_fast : the largest fast-mode radius seen (over what was checked).
    radius_slow : the largest slow-mode radius seen.
    limit : tune.margin.max_spectral_radius.
    failed : text naming the first failing corner, delay and pose ("" when ok).
    checks : number of (corner, delay, pose, angle) linearisations made.
    """

    ok: bool
    radius_fast: float
    radius_slow: float
    limit: float
    failed: str = ""
    checks: int = 0

    @property
    def margin(self) -> float:
        """``limit - radius_fast`` (> 0 when the fast modes pass)."""
        return self.limit - self.radius_fast


def perturbed_loop(cfg, plant_cfg) -> LoopModel:
    """The linearised loop of ``cfg`` (controller, gains, rate) with the plant of ``plant_cfg``.

    The controller keeps ``cfg``'s nominal model; the plant takes the model and the plant
    vector of ``plant_cfg`` (:func:`rtctl.config.build.build_plant_arrays`: the rigid-body
    masses, the legs' rotation, the reflected rotor inertia, the screw efficiency, the
    amplifier bandwidth, viscous friction) except the slots of ``_LEFT_OUT`` (module
    docstring). The amplifier-lag states follow the plant's bandwidth, not the machine's.
    """
    lm = LoopModel(cfg)
    pa = build_plant_arrays(plant_cfg)
    lm.model = np.array(pa.model, dtype=np.float64)
    keep = lm.plant.copy()                      # the check's own saturation, v_eps, substep
    lm.plant[:] = pa.plant
    for slot, n in _LEFT_OUT:
        lm.plant[slot:slot + n] = keep[slot:slot + n]
    lm.lag = bool(np.any(np.isfinite(lm.plant[L.PL_AMP_BW:L.PL_AMP_BW + 4])))
    lm.pstate[L.PS_FAMP:L.PS_FAMP + 4] = 0.0
    return lm


def check_corners(cfgs: list, labels: list, rate_hz: float, delays: list[int], poses,
                  limit: float) -> RobustVerdict:
    """Gain check of the loop over the plants ``cfgs`` (first failure ends it).

    ``cfgs`` are loaded configurations that differ only in their ``plant`` section (the
    corners), each with the candidate's gains; ``labels`` names them in the verdict.
    """
    rf_max = rs_max = 0.0
    n = 0
    for delay in sorted(delays, reverse=True):
        for cfg, label in zip(cfgs, labels):
            lm = perturbed_loop(cfg, cfg)
            for pose in poses:
                for alpha in (ALPHAS if lm.adaptive else (0.0,)):
                    _, rf, rs = classify_modes(loop_jacobian(lm, pose, alpha, rate_hz, delay))
                    n += 1
                    rf_max, rs_max = max(rf_max, rf), max(rs_max, rs)
                    if not (rf < limit and rs < 1.0):
                        what = (f"fast-mode radius {rf:.5f} >= {limit:g}" if rf >= limit
                                else f"slow-mode radius {rs:.5f} >= 1")
                        pose_txt = "[" + ", ".join(f"{v:g}" for v in pose) + "]"
                        return RobustVerdict(False, rf_max, rs_max, limit,
                                             f"{what} at {label}, delay {delay}, pose {pose_txt}",
                                             n)
    return RobustVerdict(True, rf_max, rs_max, limit, "", n)


def robust_check(cfg, rate_hz: float, delay: int) -> RobustVerdict:
    """:func:`check_corners` over the gain-check corners of ``cfg``'s ``tune.uncertainty``.

    ``cfg`` is a loaded configuration with the candidate's gains; delays ``delay`` ..
    ``delay + tune.margin.extra_delay_cycles`` (capped at 10), the poses of ``gain_check``.
    """
    from rtctl.config.loader import config_from_dict, merge_overlay
    base = cfg.to_dict()
    values = sorted(corner_values(cfg, for_check=True),
                    key=lambda v: (v["mass_scale"], v["rotor_inertia"], v["amplifier_bandwidth"]))
    cfgs = [config_from_dict(merge_overlay(base, _patch(v)), cfg.source) for v in values]
    extra = int(cfg["tune"]["margin"]["extra_delay_cycles"])
    delays = list(range(delay, min(delay + extra, 10) + 1))
    return check_corners(cfgs, [corner_label(v) for v in values], float(rate_hz), delays,
                         list(cfg["gain_check"]["poses"]),
                         float(cfg["tune"]["margin"]["max_spectral_radius"]))
