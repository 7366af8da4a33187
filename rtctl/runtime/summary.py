"""A run's figures: :func:`summarize` (tracking after the lead-in, timing, forces, statuses
of a record), :func:`format_summary` (the end-of-run table) and the live status line the loop
prints between cycles (:func:`status_printer`)."""

from __future__ import annotations

import math
from typing import IO, Any, Callable

import numpy as np

from hal.interface import HAL_CLIPPED
from rtctl.model import layout as L
from rtctl.runtime.telemetry import COL, Record, Telemetry

__all__ = ["summarize", "format_summary", "status_printer", "TRANSIENT_S"]

#: tracking statistics skip the lead-in and this much more [s]
TRANSIENT_S = 0.5


def status_printer(tel: Telemetry, stream: IO[str], period_s: float) -> Callable:
    c_late, c_ey, c_ez = COL["lateness_ns"], COL["e_y_m"], COL["e_z_m"]
    c_f = COL["F1_cmd_n"]

    def show(n: int, grid: int, overruns: int, missed: int) -> None:
        lo = max(0, n - 1000)
        block = tel.data[lo:n]
        late99 = float(np.percentile(block[:, c_late], 99)) * 1e-3
        e = math.hypot(block[-1, c_ey], block[-1, c_ez]) * 1e3
        f = ", ".join(f"{v:7.1f}" for v in block[-1, c_f:c_f + 4])
        stream.write(f"\rcycle {n:8d}  t {grid * period_s:8.3f} s  late p99 {late99:7.1f} us  "
                     f"|e| {e:7.3f} mm  F [{f}] N  overruns {overruns} missed {missed}  ")
        stream.flush()
    return show


def _pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if x.size else float("nan")


def summarize(rec: Record, lead_time_s: float, period_s: float,
              transient_s: float = TRANSIENT_S) -> dict:
    """Tracking (after the lead-in + ``transient_s``), timing and status figures of a record."""
    n = len(rec)
    out: dict[str, Any] = {"cycles": n}
    if n == 0:
        return out
    t = rec["t_s"]
    after = t >= lead_time_s + transient_s
    track: dict[str, Any] = {"from_s": lead_time_s + transient_s, "samples": int(after.sum())}
    for col, unit, scale in (("e_y_m", "mm", 1e3), ("e_z_m", "mm", 1e3),
                             ("e_b_rad", "mrad", 1e3), ("ec_m", "mm", 1e3)):
        if after.any():
            e = rec[col][after] * scale
            track[col] = {"max_abs": float(np.max(np.abs(e))),
                          "rms": float(np.sqrt(np.mean(e * e))), "unit": unit}
    out["tracking"] = track
    timing: dict[str, Any] = {}
    for col in ("lateness_ns", "read_ns", "compute_ns", "write_ns"):
        x = rec[col] * 1e-3
        timing[col] = {"p50_us": _pct(x, 50), "p99_us": _pct(x, 99),
                       "max_us": float(np.max(x)), "mean_us": float(np.mean(x))}
    out["clipped_cycles"] = int(np.count_nonzero(rec["hal_write_status"].astype(np.int64)
                                                 & HAL_CLIPPED))
    timing["overruns"] = int(rec["overruns_total"][-1])
    timing["missed"] = int(rec["missed_total"][-1])
    timing["period_us"] = period_s * 1e6
    out["timing"] = timing
    f = rec.cols("F", "_cmd_n")
    out["forces"] = {"max_abs_n": [float(v) for v in np.max(np.abs(f), axis=0)]}
    st = rec["core_status"].astype(np.int64)
    seen = 0
    for v in np.unique(st):
        seen |= int(v)
    out["core_status_seen"] = L.status_names(seen)
    return out


def format_summary(s: dict) -> str:
    """Render :func:`summarize`'s dict (plus ``fault`` / ``stop_reason`` keys) as a table."""
    lines = [f"{'run summary':-^72}"]
    lines.append(f"cycles {s.get('cycles', 0)}   stop: {s.get('stop_reason', '?')}   "
                 f"record: {s.get('record_path') or '(memory only)'}")
    tr = s.get("tracking")
    if tr:
        lines.append(f"tracking after t = {tr['from_s']:.3f} s ({tr['samples']} samples):")
        for col in ("e_y_m", "e_z_m", "e_b_rad", "ec_m"):
            if col in tr:
                d = tr[col]
                lines.append(f"  {col:<10} max |.| {d['max_abs']:10.4f} {d['unit']:<5}"
                             f"rms {d['rms']:10.4f} {d['unit']}")
    tm = s.get("timing")
    if tm:
        lines.append(f"timing (period {tm['period_us']:.1f} us): overruns {tm['overruns']}, "
                     f"missed cycles {tm['missed']}")
        lines.append(f"  {'stage':<12}{'p50 us':>10}{'p99 us':>10}{'max us':>10}{'mean us':>10}")
        for col in ("lateness_ns", "read_ns", "compute_ns", "write_ns"):
            d = tm[col]
            lines.append(f"  {col[:-3]:<12}{d['p50_us']:10.1f}{d['p99_us']:10.1f}"
                         f"{d['max_us']:10.1f}{d['mean_us']:10.1f}")
    if "forces" in s:
        lines.append("max |F_cmd| N: " + "  ".join(f"{v:.1f}" for v in s["forces"]["max_abs_n"])
                     + f"   clipped by the backend in {s.get('clipped_cycles', 0)} cycles")
    st = s.get("stream")
    if st and "error" in st:
        lines.append(f"stream: stopped with an error: {st['error']}")
    elif st:
        lines.append(f"stream {st['url']}: {st['sent']} sent, {st['dropped']} dropped "
                     f"(every {st['decimation']} cycles, {st['effective_hz']:g} Hz)")
    if s.get("unsafe_ignore"):
        lines.append("UNSAFE: corrupt-state trips ignored: " + ", ".join(s["unsafe_ignore"]))
    fault = s.get("fault")
    lines.append(f"fault: {fault['message'] if fault else 'none'}")
    stop = s.get("stop")
    if stop:
        lines.append("safe stop: confirmed (kill acknowledged, amplifiers off)"
                     if stop.get("confirmed") else
                     f"safe stop: UNCONFIRMED: {stop.get('unconfirmed_reason')}")
    for p in s.get("stop_problems", []):
        lines.append(f"safe-stop problem: {p}")
    lines.append("-" * 72)
    return "\n".join(lines)

