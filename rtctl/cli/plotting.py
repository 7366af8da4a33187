"""Figures of a run record, after the paper's Figs. 5-10, plus the loop-timing histogram.

========================  ================================================================
file                      content
========================  ================================================================
``fig05_path.png``        desired and measured path in the Y-Z plane (paper Fig. 5)
``fig06_errors.png``      tracking errors e_y, e_z [mm] and e_beta [mrad] (Fig. 6)
``fig07_forces.png``      the four slider forces written [N] (Fig. 7 a-d)
``fig08_surface_s1.png``  sliding surface s_1 (Y) (Fig. 8)
``fig09_control.png``     controller output of branch 1: tau_y [N] and F1 [N] (Fig. 9)
``fig10_tauhat.png``      estimate of tau_d1 and, for a simulated run, the plant's tau_d1 (Fig. 10)
``fig11_timing.png``      histograms of the wake-up lateness and the stage times [us]
========================  ================================================================

Matplotlib is used through its object API with the Agg canvas (no display, no pyplot state).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rtctl.runtime.telemetry import Record

__all__ = ["plot_record", "FIGURES", "disturbance_from_meta"]

FIGURES = ("fig05_path.png", "fig06_errors.png", "fig07_forces.png", "fig08_surface_s1.png",
           "fig09_control.png", "fig10_tauhat.png", "fig11_timing.png")


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _title(rec: Record) -> str:
    cfg = rec.meta.get("config", {})
    ctrl = cfg.get("controller", {}).get("type", "?")
    return f"{ctrl}, {rec.meta.get('hal', '?')}, {rec.meta.get('rate_hz', '?')} Hz"


def disturbance_from_meta(meta: dict, t: np.ndarray, axis: int = 0) -> np.ndarray | None:
    """The simulated plant's tau_d component ``axis`` at times ``t`` (None unless a sim run).

    tau_d = amplitude sin(2 pi frequency t + phase) + bias (``plant.disturbance``), the plant's
    time being the controller's time in a simulated run.
    """
    if meta.get("hal") != "sim":
        return None
    d = meta.get("config", {}).get("plant", {}).get("disturbance")
    if not d:
        return None
    a, f, p, b = (float(d[k][axis]) for k in ("amplitude", "frequency", "phase", "bias"))
    return a * np.sin(2.0 * math.pi * f * t + p) + b


def _fig_path(rec: Record, out: Path) -> Path:
    fig = Figure(figsize=(5.5, 5.0))
    ax = fig.add_subplot()
    ax.plot(rec["qd_y_m"] * 1e3, rec["qd_z_m"] * 1e3, "--", lw=1.0, label="desired")
    ax.plot(rec["q_y_m"] * 1e3, rec["q_z_m"] * 1e3, lw=1.0, label="measured (FK)")
    ax.set_xlabel("y [mm]")
    ax.set_ylabel("z [mm]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best")
    ax.set_title("path, " + _title(rec))
    return _save(fig, out / FIGURES[0])


def _fig_errors(rec: Record, out: Path) -> Path:
    t = rec["t_s"]
    fig = Figure(figsize=(7.0, 6.5))
    for k, (col, scale, label) in enumerate((("e_y_m", 1e3, "e_y [mm]"),
                                             ("e_z_m", 1e3, "e_z [mm]"),
                                             ("e_b_rad", 1e3, "e_beta [mrad]"))):
        ax = fig.add_subplot(3, 1, k + 1)
        ax.plot(t, rec[col] * scale, lw=0.8)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    ax.set_xlabel("t [s]")
    fig.suptitle("tracking error, " + _title(rec))
    return _save(fig, out / FIGURES[1])


def _fig_forces(rec: Record, out: Path) -> Path:
    t = rec["t_s"]
    fig = Figure(figsize=(8.0, 6.0))
    for i in range(4):
        ax = fig.add_subplot(2, 2, i + 1)
        ax.plot(t, rec[f"F{i + 1}_cmd_n"], lw=0.8)
        ax.set_title(f"slider {i + 1}")
        ax.set_ylabel("F [N]")
        ax.set_xlabel("t [s]")
        ax.grid(True, alpha=0.3)
    fig.suptitle("slider forces written, " + _title(rec))
    return _save(fig, out / FIGURES[2])


def _fig_single(rec: Record, out: Path, name: str, cols, ylabel: str, title: str,
                extra=None) -> Path:
    t = rec["t_s"]
    fig = Figure(figsize=(7.0, 3.8))
    ax = fig.add_subplot()
    for col, label in cols:
        ax.plot(t, rec[col], lw=0.8, label=label)
    if extra is not None:
        ax.plot(t, extra[0], "--", lw=1.0, label=extra[1])
    ax.set_xlabel("t [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    ax.set_title(title + ", " + _title(rec))
    return _save(fig, out / name)


def _fig_timing(rec: Record, out: Path) -> Path:
    fig = Figure(figsize=(7.0, 4.0))
    ax = fig.add_subplot()
    for col, label in (("lateness_ns", "lateness"), ("read_ns", "read"),
                       ("compute_ns", "compute"), ("write_ns", "write + checks")):
        x = rec[col] * 1e-3
        x = x[np.isfinite(x)]
        if x.size and np.ptp(x) > 0:
            ax.hist(x, bins=100, histtype="step", label=f"{label} (p99 {np.percentile(x, 99):.1f})")
    ax.set_yscale("log")
    ax.set_xlabel("time [us]")
    ax.set_ylabel("cycles")
    period_us = 1e6 / float(rec.meta.get("rate_hz", float("nan")) or float("nan"))
    ax.set_title(f"loop timing (period {period_us:.0f} us, mode {rec.meta.get('mode', '?')})")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best")
    return _save(fig, out / FIGURES[6])


def plot_record(rec: Record, out_dir: str | Path) -> list[Path]:
    """Write the figures of :data:`FIGURES` for ``rec`` into ``out_dir``; returns their paths.

    Raises
    ------
    ValueError
        If the record has no rows.
    """
    if len(rec) == 0:
        raise ValueError(f"record {rec.path}: has no rows to plot")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t = rec["t_s"]
    tau_d1 = disturbance_from_meta(rec.meta, t, 0)
    paths = [_fig_path(rec, out), _fig_errors(rec, out), _fig_forces(rec, out)]
    paths.append(_fig_single(rec, out, FIGURES[3], [("s_y_m_s", "s_1")], "s_1 [m/s]",
                             "sliding surface s_1"))
    paths.append(_fig_single(rec, out, FIGURES[4], [("tau_y_n", "tau_y (task space)"),
                                                    ("F1_ctrl_n", "F1 (slider 1)")],
                             "[N]", "controller output, branch 1"))
    paths.append(_fig_single(rec, out, FIGURES[5], [("tauhat_y_n", "estimate of tau_d1")],
                             "[N]", "estimate of the uncertainty tau_d1",
                             extra=None if tau_d1 is None else (tau_d1, "plant tau_d1")))
    paths.append(_fig_timing(rec, out))
    return paths
