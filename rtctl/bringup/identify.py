"""The identification procedure on a backend: design, run, record, fit, validate, overlay.

Every excitation and validation segment is one :func:`rtctl.runtime.runner.run` of the configured
controller on ``--hal sim`` or ``--hal umac`` (the path ``rtctl run`` takes: gain check,
warm-up, hold at the enable, loop, safe stop, record); a run that does not end normally stops
the procedure. The design assumes each run starts at rest at ``plant.initial_pose`` (where
the simulated plant starts; on the card, the core plans the lead-in again from the measured
pose and the limits hold all the same).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rtctl.analysis.identification import excitation as X
from rtctl.analysis.identification.fit import (Fit, fit, full_parameters, overlay_data, run_checks,
                                      validate)
from rtctl.analysis.identification.regressor import (PARAM_NAMES, BaseStructure, base_structure,
                                            nominal_theta, param_groups)
from rtctl.analysis.identification.signals import FilterSettings, concat, samples_from_record

__all__ = ["Result", "identify", "conclude", "run_segments", "IdentifyError",
           "nominal_from_config"]


class IdentifyError(RuntimeError):
    """A run of the procedure did not end normally (its result is attached)."""

    def __init__(self, message: str, run_result=None):
        super().__init__(message)
        self.run_result = run_result


@dataclass
class Result:
    """What :func:`identify` found: the fit, the segments, the full parameters, the overlay."""

    fit: Fit
    base: BaseStructure
    excitation: list
    validation: list
    design_condition: float
    theta_full: np.ndarray
    overlay: dict
    overlay_path: Path | None = None
    records: list = field(default_factory=list)
    samples: object = None             # the excitation's samples (signals.Samples)
    validation_samples: object = None

    def table(self) -> str:
        lines = [self.fit.table(), "", f"{'standard parameter':<10} {'value':>12}"]
        for n, v in zip(PARAM_NAMES, self.theta_full):
            lines.append(f"{n:<10} {v:12.5g}")
        return "\n".join(lines)


def nominal_from_config(cfg) -> np.ndarray:
    """The configuration's standard parameters (machine.*, drive-train terms when present)."""
    from rtctl.config.build import model_from_config
    m = cfg["machine"]
    dt = m.get("drive_train") if hasattr(m, "get") else None
    model = model_from_config(m)
    if not dt:
        return nominal_theta(model)
    fr = dt.get("friction", {})
    return nominal_theta(model, fr.get("viscous", [0.0] * 4), fr.get("coulomb", [0.0] * 4),
                         offsets=dt.get("force_offset", [0.0] * 4))


def _run_segment(cfg, hal: str, seg, path, signals: bool):
    from rtctl.config.loader import config_from_dict
    from rtctl.runtime.runner import run
    over = X.segment_overrides(seg)
    if path is None:
        over.append("telemetry.path=null")
    c = config_from_dict(cfg.to_dict(), getattr(cfg, "source", "<dict>"), over)
    res = run(c, hal, record_path=path, signals=signals)
    if res.exit_code != 0:
        raise IdentifyError(f"identify: the run of segment {seg.to_dict()} ended with exit "
                            f"code {res.exit_code} ({res.stop_reason})", res)
    return res


def run_segments(cfg, hal: str, segments, name: str = "exc", *, signals: bool = True):
    """Each segment as one run on ``hal``, its record turned into samples (the configured
    filter, screw efficiency, amplifier lag): ``(samples list, record paths)``. Records go to
    ``identify.record_dir / <name>-<i>.npz`` (none when it is null)."""
    from rtctl.config.build import build_core_arrays
    ic = cfg["identify"]
    model = np.array(build_core_arrays(cfg).model)
    v_eps = float(ic["coulomb_smoothing_speed"])
    rdir = None if ic["record_dir"] is None else Path(ic["record_dir"])
    fs = FilterSettings.from_config(ic["filter"])
    dtr = cfg["machine"]["drive_train"]
    parts, paths = [], []
    for i, seg in enumerate(segments):
        path = None if rdir is None else rdir / f"{name}-{i}.npz"
        res = _run_segment(cfg, hal, seg, path, signals)
        paths.append(res.record_path)
        parts.append(samples_from_record(res.record, model, fs, dtr["screw_efficiency"],
                                         dtr["amplifier_bandwidth_hz"], v_eps))
    return parts, paths


def identify(cfg, hal: str = "sim", *, signals: bool = True, write: bool = True,
             log=None) -> Result:
    """The whole procedure (module docstring); the overlay goes to ``identify.output`` when
    the fit passes its checks and ``write`` is true."""
    from rtctl.config.build import build_core_arrays

    ic = cfg["identify"]
    model = np.array(build_core_arrays(cfg).model)
    v_eps = float(ic["coulomb_smoothing_speed"])
    base = _structure(cfg, model)
    p0 = np.asarray(cfg["plant"]["initial_pose"], dtype=np.float64)
    ex, va = ic["excitation"], ic["validation"]
    best = X.design(cfg, model, base, int(ex["segments"]), int(ex["seed"]), p0, v_eps=v_eps)
    segs, cond = best.segments, best.condition
    vsegs = X.design(cfg, model, base, int(va["segments"]), int(va["seed"]), p0, candidates=1,
                     v_eps=v_eps).segments
    if log is not None:
        log.info("identify_design", segments=[s.to_dict() for s in segs],
                 condition=round(cond, 2), validation=[s.to_dict() for s in vsegs])
    parts, paths = run_segments(cfg, hal, segs, "exc", signals=signals)
    vparts, vpaths = run_segments(cfg, hal, vsegs, "val", signals=signals)
    result = Result(None, base, segs, vsegs, cond, None, {}, None, paths + vpaths,
                    concat(parts), concat(vparts))
    return conclude(cfg, result, hal, write=write)


def residual_lags(fs: FilterSettings) -> int:
    """The samples over which the low pass correlates the residuals (two of its time
    constants ``1 / cutoff`` at the decimated rate): the lags of the standard errors."""
    return int(np.ceil(2.0 * fs.sample_hz / fs.cutoff_hz))


def _structure(cfg, model):
    ic, sup = cfg["identify"], cfg["supervisor"]
    return base_structure(model, param_groups(set(ic["parameters"])),
                          float(ic["coulomb_smoothing_speed"]), sup["position_min"],
                          sup["position_max"], margin_min=float(sup["margin_min"]),
                          cond_max=float(sup["cond_max"]))


def conclude(cfg, result: Result, hal: str = "sim", *, write: bool = True) -> Result:
    """Fit ``result``'s samples with ``cfg``'s identify settings (parameters, rank tolerance,
    checks), validate, check, and write the overlay when every check passes and ``write``:
    fills and returns ``result`` (the runs are not repeated)."""
    from rtctl.config.build import build_core_arrays
    from rtctl.config.loader import write_overlay
    from rtctl.config.schema import MACHINE

    ic = cfg["identify"]
    model = np.array(build_core_arrays(cfg).model)
    fitted = param_groups(set(ic["parameters"]))
    v_eps = float(ic["coulomb_smoothing_speed"])
    nominal = nominal_from_config(cfg)
    dtr = cfg["machine"]["drive_train"]
    f, base = fit(model, result.samples, fitted, float(ic["rank_tolerance"]), nominal, v_eps,
                  residual_lags(FilterSettings.from_config(ic["filter"])))
    validate(f, model, result.validation_samples, base, v_eps, fitted, nominal)
    run_checks(f, ic["checks"])
    theta = full_parameters(base, f.theta, nominal, fitted)
    masses_ok = theta[:9].min() >= 0.0 and theta[0] > 0.0
    f.checks["smallest_mass"] = {"value": float(theta[:9].min()), "limit": 0.0, "op": ">=",
                                 "ok": bool(masses_ok)}
    fr = theta[9:17][fitted[9:17]]           # the fitted friction coefficients
    f.checks["smallest_friction"] = {"value": float(fr.min()) if fr.size else 0.0, "limit": 0.0,
                                     "op": ">=", "ok": bool(fr.size == 0 or fr.min() >= 0.0)}
    result.fit, result.base, result.theta_full = f, base, theta
    result.overlay = overlay_data(theta, MACHINE, v_eps, dtr["screw_lead"],
                                  "reflected" in set(ic["parameters"]))
    result.overlay_path = None
    if f.passed and write and ic["output"] is not None:
        header = (f"rtctl identify --hal {hal}: identified machine parameters\n"
                  f"from {getattr(cfg, 'source', '<dict>')}; condition {f.condition:.1f}, "
                  f"residual {100 * f.residual:.2f} %, validation {100 * f.validation:.2f} %\n"
                  "use: --config <base> --config <this file>")
        result.overlay_path = write_overlay(ic["output"], result.overlay, header=header)
    return result
