"""Recorded runs -> identification samples: filtered pose, velocity, acceleration, forces.

How the signals are filtered (``identify.filter``):

* the pose is the controller's forward kinematics of the encoder readings (``q_*`` of the
  record), shifted back by the backend's measurement delay so that row k is the pose at the
  time row k's force was written;
* the command ``F*_cmd_n`` of row k is held over the period after row k (zero-order hold) and
  reaches the slider through the amplifier's first-order lag and the screw (docs/model.md
  section 8). The force paired with row k's pose is the force the pose's second difference
  ``q_k+1 - 2 q_k + q_k-1`` sees: the acting force weighted by the triangle of width 2 dt
  about t_k. With the configured bandwidth ``f_a`` (``machine.drive_train.
  amplifier_bandwidth_hz``) the amplifier's output over period k is
  ``F_k + e_k exp(-x u)``, u in [0, 1], with ``x = 2 pi f_a dt``, ``e_k = F_amp,k - F_k``
  and ``F_amp,k+1 = F_k + e_k exp(-x)`` (:func:`rtctl.model.drive_train.lag_factor`), so the
  force at sample k is::

      (F_k-1 + F_k) / 2 + e_k-1 I2 + e_k I1,
      I1 = int_0^1 (1 - u) exp(-x u) du,  I2 = int_0^1 u exp(-x u) du

  (without a lag, ``.inf``: the mean of the commands of rows k - 1 and k). The amplifier's
  state at t_k, ``F_amp,k``, is not it: it lags the acting force by about a quarter period
  at 900 Hz and 2 kHz, and that shift made the viscous friction 4-7 % high. The force is
  multiplied by the configured screw efficiency ``eta`` (``machine.drive_train.
  screw_efficiency``): the samples' forces are the screw's output (the offset and the
  friction are in the regressor);
* pose and forces pass through the same zero-phase low pass (Butterworth of order
  ``order``, cutoff ``cutoff_hz``, run forwards and backwards: no phase shift, the magnitude
  squared); velocity and acceleration are central differences of the filtered pose. Using
  the same filter on both sides keeps the two sides of ``J^T F = Y theta`` consistent;
  the cutoff sits well above the excitation's frequencies and well below the chattering of
  the switching law;
* the Coulomb term ``tanh(v_i / v_eps)`` of the slider speeds ``v = J qd`` is formed at the
  loop rate and passed through the same filter (its switching is faster than the cutoff: the
  filtered forces carry it smoothed, so the regressor must too);
* ``trim_s`` at both ends of each run (the filter's edge transients) and every row that is not
  a running cycle (stop ramp, faults) are dropped; the rest is decimated to ``sample_hz``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rtctl.analysis.identification.regressor import task_forces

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
    coulomb: np.ndarray | None = None    # filtered tanh(v_i / v_eps) (n, 4), see module

    def __len__(self) -> int:
        return int(self.t.size)


def concat(parts: list) -> Samples:
    """Several runs' samples as one set (rows stacked)."""
    out = Samples(*(np.concatenate([getattr(p, k) for p in parts])
                    for k in ("t", "q", "qd", "qdd", "forces", "tau")))
    if all(p.coulomb is not None for p in parts):
        out.coulomb = np.concatenate([p.coulomb for p in parts])
    return out


def _lowpass(x: np.ndarray, fs: float, fc: float, order: int) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt
    if not 0 < fc < 0.5 * fs:
        raise ValueError(f"identify.filter.cutoff_hz = {fc}: must be in (0, {0.5 * fs:g}) "
                         "(below half the loop rate; unit Hz)")
    sos = butter(order, fc, fs=fs, output="sos")
    return sosfiltfilt(sos, x, axis=0)


def _lag_weights(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(I1, I2)`` of the module text for ``x = 2 pi f_a dt`` (4,): the triangle-weighted
    shares of a lag transient ``e exp(-x u)``, u in [0, 1], on the falling (I1) and the rising
    (I2) side of the triangle (0 for an infinite bandwidth)."""
    i1, i2 = np.zeros_like(x), np.zeros_like(x)
    ok = np.isfinite(x)
    xo = x[ok]
    e = np.exp(-xo)
    i1[ok] = (xo + np.expm1(-xo)) / xo ** 2          # int_0^1 (1 - u) exp(-x u) du
    i2[ok] = (-np.expm1(-xo) - xo * e) / xo ** 2     # int_0^1 u exp(-x u) du
    return i1, i2


def amplifier_output(f: np.ndarray, dt: float, amp_bw) -> np.ndarray:
    """The force at the sliders at each sample time k as the pose's second difference sees it
    (rows of the held commands ``f`` (n, 4) through the amplifiers' lag of bandwidths
    ``amp_bw`` (4,) [Hz], module text; the lag starts settled on the first command)."""
    from rtctl.model.drive_train import lag_factor
    bw = np.broadcast_to(np.asarray(amp_bw, dtype=np.float64), (4,))
    lam = np.array([lag_factor(float(b), dt) for b in bw])
    amp = np.empty_like(f)              # the amplifiers' state at the period boundaries
    amp[0] = f[0]
    for k in range(f.shape[0] - 1):
        amp[k + 1] = f[k] + (amp[k] - f[k]) * lam
    i1, i2 = _lag_weights(2.0 * np.pi * bw * dt)
    err = amp - f                       # the lag's error at the start of each period
    out = np.empty_like(f)
    out[0] = f[0]
    out[1:] = 0.5 * (f[1:] + f[:-1]) + err[:-1] * i2 + err[1:] * i1
    return out


def samples_from_record(rec, model, fs: FilterSettings, eta=1.0, amp_bw=np.inf,
                        v_eps: float | None = None) -> Samples:
    """The samples of one run record (:class:`rtctl.runtime.telemetry.Record`), see the module text.

    ``model`` is the controller's MODEL_* vector (for ``J^T F``); ``eta`` (4,) and ``amp_bw``
    (4,) [Hz] the configured screw efficiency and amplifier bandwidth. Raises ValueError when
    the run has too few running cycles for the filter.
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
    f_mid = amplifier_output(f, dt, amp_bw) * np.broadcast_to(np.asarray(eta, float), (4,))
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
    out = Samples(t[sl], qs, qd[sl], qdd[sl], fs_, task_forces(model, qs, fs_))
    if v_eps is not None:
        # the Coulomb term switches faster than the filter passes: its regressor signal goes
        # through the same filter as the forces (at the loop rate), so both sides match
        from rtctl.model.kinematics import jacobian
        m, J, v = np.array(model, dtype=np.float64), np.empty((4, 3)), np.empty((qf.shape[0], 4))
        for k in range(qf.shape[0]):
            jacobian(m, qf[k], J)
            v[k] = J @ qd[k]
        out.coulomb = _lowpass(np.tanh(v / v_eps), rate, fs.cutoff_hz, fs.order)[sl]
    return out
