"""Side-by-side closed-loop comparison of the controllers on one configuration.

Each controller (``asmc``, ``smc``, ``pd_gravity``, ``computed_torque``) runs the same offline
closed loop (:func:`rtctl.analysis.simulate.simulate_config`: same plant, trajectory, lead-in, rate,
delay and seed); only ``controller.type`` changes. The table lists the figures of
:class:`rtctl.analysis.simulate.Metrics`: max |e_y| and |e_z| after the transient, RMS contour
error, time to converge within 0.1 mm, peak and RMS slider force, chattering (RMS of the
cycle-to-cycle force change), and the first trip-set status if any.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rtctl.model import layout as L
from rtctl.analysis.simulate import Result, simulate_config

__all__ = ["CONTROLLERS", "compare", "comparison_table", "plot_comparison"]

CONTROLLERS = ("asmc", "smc", "pd_gravity", "computed_torque")

_COLUMNS = (("controller", "{:<16}", 16), ("max|e_y| mm", "{:>12.4f}", 12),
            ("max|e_z| mm", "{:>12.4f}", 12), ("rms e_c mm", "{:>11.4f}", 11),
            ("t_conv s", "{:>9.3f}", 9), ("peak|F| N", "{:>10.1f}", 10),
            ("rms F N", "{:>9.1f}", 9), ("chatter N", "{:>10.2f}", 10), ("first fault", "  {}", 0))


def compare(cfg, controllers=CONTROLLERS, duration_s: float | None = None,
            record: bool = True) -> dict[str, Result]:
    """Run every controller in ``controllers`` on ``cfg``; returns ``{name: Result}``.

    Raises ValueError for an unknown controller name.
    """
    names = list(controllers)
    for name in names:
        if name not in CONTROLLERS:
            raise ValueError(f"controllers entry = {name!r}: allowed {', '.join(CONTROLLERS)}")
    return {name: simulate_config(cfg, duration_s, controller=name, record=record)
            for name in names}


def comparison_table(results: dict[str, Result]) -> str:
    """The comparison as a fixed-width text table (errors in mm, forces in N)."""
    head = "".join(f"{title:>{w}}" if w and i else (f"{title:<{w}}" if w else f"  {title}")
                   for i, (title, _, w) in enumerate(_COLUMNS))
    lines = [head]
    for name, res in results.items():
        m = res.metrics
        fault = "-" if m.first_fault is None else (
            f"{','.join(m.first_fault['names'])} at {m.first_fault['t']:.3f} s")
        values = (name, 1e3 * m.max_abs_ey, 1e3 * m.max_abs_ez, 1e3 * m.rms_ec, m.t_converge,
                  float(np.max(m.peak_force)), float(np.sqrt(np.mean(m.rms_force ** 2))),
                  float(np.sqrt(np.mean(m.chattering ** 2))), fault)
        lines.append("".join(fmt.format(v) for (_, fmt, _), v in zip(_COLUMNS, values)))
    some = next(iter(results.values()), None)
    if some is not None:
        lines.append(f"(after the transient: t >= {some.metrics.transient_s:.3f} s; lead-in "
                     f"{some.lead_time:.3f} s; {some.delay_cycles} cycle(s) of delay; "
                     f"{1.0 / some.dt:g} Hz)")
    return "\n".join(lines)


def plot_comparison(results: dict[str, Result], path) -> Path:
    """Figure of the runs (path, tracking error, contour error, force F1) saved as PNG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    first = True
    for name, r in results.items():
        if r.out is None:
            raise ValueError(f"results[{name!r}] has no record (run with record=True)")
        qd, q = r.out[:, L.SIG_QD:L.SIG_QD + 3], r.q_true[:, 0:3]
        if first:
            ax[0, 0].plot(1e3 * qd[:, 0], 1e3 * qd[:, 1], "k--", lw=1, label="desired")
            first = False
        ax[0, 0].plot(1e3 * q[:, 0], 1e3 * q[:, 1], lw=1, label=name)
        e = r.error_true
        ax[0, 1].semilogy(r.t, 1e3 * np.hypot(e[:, 0], e[:, 1]) + 1e-9, lw=0.8, label=name)
        alpha = r.out[:, L.SIG_ALPHA]
        ax[1, 0].plot(r.t, 1e3 * (-e[:, 0] * np.sin(alpha) + e[:, 1] * np.cos(alpha)), lw=0.8,
                      label=name)
        ax[1, 1].plot(r.t, r.forces[:, 0], lw=0.8, label=name)
    ax[0, 0].set(xlabel="y [mm]", ylabel="z [mm]", title="path", aspect="equal")
    ax[0, 1].set(xlabel="t [s]", ylabel="|(e_y, e_z)| [mm]", title="tracking error")
    ax[1, 0].set(xlabel="t [s]", ylabel="e_c [mm]", title="contour error")
    ax[1, 1].set(xlabel="t [s]", ylabel="F1 [N]", title="slider 1 force")
    for a in ax.flat:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
