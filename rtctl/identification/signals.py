"""Recorded runs -> identification samples: filtered pose, velocity, acceleration, forces.

How the signals are filtered (``identify.filter``):

* the pose is the controller's forward kinematics of the encoder readings (``q_*`` of the
  record), shifted back by the backend's measurement delay so that row k is the pose at the
  time row k's force was written;
* the force acting over the period after row k is the written command ``F*_cmd_n`` (zero-order
  hold); the pose samples sit at the period boundaries, so the force at sample k is the mean
  of the commands of rows k - 1 and k (the hold's half-period delay, removed);
* pose and forces pass through the same zero-phase low pass (Butterworth of order
  ``order``, cutoff ``cutoff_hz``, run forwards and backwards: no phase shift, the magnitude
  squared); velocity and acceleration are central differences of the filtered pose. Using
  the same filter on both sides keeps the two sides of ``J^T F = Y theta`` consistent;
  the cutoff sits well above the excitation's frequencies and well below the chattering of
  the switching law;
* ``trim_s`` at both ends of each run (the filter's edge transients) and every row that is not
  a running cycle (stop ramp, faults) are dropped; the rest is decimated to ``sample_hz``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rtctl.identification.regressor import task_forces

__all__ = ["Samples", "FilterSettings", "samples_from_record", "concat"]


@dataclass
class FilterSettings:
    """``identify.filter``: cutoff [Hz], order, trim [s], decimated rate [Hz]."""

    cutoff_hz: float = 25.0
    order: int = 4
    trim_s: float = 0.15
    sample_hz: float = 200.0

    @classmethod
    def from_config(cls, section) -> "FilterSettings":
        return cls(float(section["cutoff_hz"]), int(section["order"]), float(section["trim_s"]),
                   float(section["sample_hz"]))


@dataclass
class Samples:
    """Identification samples: t (n,), q, qd, qdd (n, 3), forces (n, 4), tau = J^T F (n, 3)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    forces: np.ndarray
    tau: np.ndarray

    def __len__(self) -> int:
        return int(self.t.size)


def concat(parts: list) -> Samples:
    """Several runs' samples as one set (rows stacked)."""
    return Samples(*(np.concatenate([getattr(p, k) for p in parts])
                     for k in ("t", "q", "qd", "qdd", "forces", "tau")))


def _lowpass(x: np.ndarray, fs: float, fc: float, order: int) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt
    if not 0 < fc < 0.5 * fs:
        raise ValueError(f"identify.filter.cutoff_hz = {fc}: must be in (0, {0.5 * fs:g}) "
                         "(below half the loop rate; unit Hz)")
    sos = butter(order, fc, fs=fs, output="sos")
    return sosfiltfilt(sos, x, axis=0)


def samples_from_record(rec, model, fs: FilterSettings) -> Samples:
    """The samples of one run record (:class:`rtctl.telemetry.Record`), see the module text.

    ``model`` is the controller's MODEL_* vector (for ``J^T F``). Raises ValueError when the
    run has too few running cycles for the filter.
    """
    rate = float(rec.meta.get("rate_hz", 0.0))
    if not rate > 0:
        raise ValueError("record: no rate_hz in its metadata")
    dt = 1.0 / rate
    delay = int(rec.meta.get("measurement_delay_cycles", 0) or 0)
    running = (rec["stop_state"] == 0) & (rec["valid"] != 0)
    # the longest run of consecutive running cycles from the start
    n = int(np.argmin(running)) if not running.all() else running.size
    q = np.column_stack([rec["q_y_m"], rec["q_z_m"], rec["q_b_rad"]])[:n]
    f = rec.cols("F", "_cmd_n")[:n]
    if delay:                     # row k's reading is the pose of row k - delay
        q, f = q[delay:], f[:-delay]
    f_mid = np.empty_like(f)
    f_mid[0] = f[0]
    f_mid[1:] = 0.5 * (f[1:] + f[:-1])
    trim = int(round(fs.trim_s * rate))
    step = max(1, int(round(rate / fs.sample_hz)))
    if q.shape[0] <= 2 * trim + 3 * step + 8:
        raise ValueError(f"record: {q.shape[0]} running cycles, too few for identify.filter."
                         f"trim_s = {fs.trim_s} s at {rate:g} Hz")
    qf = _lowpass(q, rate, fs.cutoff_hz, fs.order)
    ff = _lowpass(f_mid, rate, fs.cutoff_hz, fs.order)
    qd = np.gradient(qf, dt, axis=0)
    qdd = np.gradient(qd, dt, axis=0)
    sl = slice(trim, q.shape[0] - trim, step)
    t = np.arange(q.shape[0]) * dt
    qs, fs_ = qf[sl], ff[sl]
    return Samples(t[sl], qs, qd[sl], qdd[sl], fs_, task_forces(model, qs, fs_))
