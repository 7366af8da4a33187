"""Offline closed-loop simulation: the controller against the simulated plant, no wall clock.

One compiled call runs every cycle of the loop the product runs, in the same order::

    for k in 0 .. n-1:                       t_k = k dt
        zs_k   = plant_measure(plant state at t_k)        (noise, quantisation, offsets)
        zs_use = zs_{k-d}                                  (delay line of d cycles; zs_0 before)
        F_k    = control_step(params, opts, cstate, [zs_use, t_k, dt])
        plant_step(F_k held over [t_k, t_{k+1}])           (RK4 substeps, friction, tau_d)

Every cycle's ``out`` row (forces and ``SIG_*``), the status and the true plant pose at ``t_k``
go into a preallocated record. :func:`simulate` returns them with the figures of
:class:`Metrics`: tracking errors are measured on the *true* pose (``q_d(t_k) - q(t_k)``), so a
measurement delay is not hidden.

"After the transient" means ``t >= transient_s``; by default ``transient_s`` = lead-in
duration + 0.5 s (``settle_s``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rtctl.model import layout as L
from rtctl.model._jit import kernel
from rtctl.control.core import Core, LeadIn, control_step
from rtctl.model.kinematics import forward_kinematics
from sim_hal.plant import plant_measure, plant_step, rng_seed

__all__ = ["simulate", "simulate_config", "Result", "Metrics", "compute_metrics", "closed_loop",
           "CONVERGE_TOL_M", "SETTLE_S", "replace_opts"]

CONVERGE_TOL_M = 1e-4   # "converged": |e_y| and |e_z| stay within 0.1 mm
SETTLE_S = 0.5          # default transient after the lead-in [s]


@kernel
def closed_loop(params, opts, pmodel, plant, cstate, pstate, rng, delay_buf, dt, delay,
                stop_mask, ws, pws, inp, out, rec_out, rec_status, rec_q):
    """Run ``rec_status.shape[0]`` cycles of controller + plant; returns the cycles run.

    Parameters
    ----------
    params, opts : the controller's arrays (see :func:`rtctl.control.core.control_step`).
    pmodel, plant : the plant's MODEL_* and PL_* vectors.
    cstate : (CS_SIZE,) controller state, modified in place.
    pstate : (PS_SIZE,) plant state, modified in place (its time is the loop time).
    rng : (2,) uint64 encoder-noise generator state, advanced in place.
    delay_buf : (delay + 1, 4) float64 delay line, pre-filled with the first reading.
    dt : float, period [s]; delay : int, measurement delay [cycles].
    stop_mask : int, stop after the first cycle whose status has one of these bits (0: never).
    ws, pws : (WS_SIZE,) scratch of the controller and the plant.
    inp : (IN_SIZE,), out : (OUT_SIZE,) the controller's input and output of the cycle.
    rec_out : (n, OUT_SIZE), rec_status : (n,) int64, rec_q : (n, 6) record, filled in place
        (``rec_q`` = true plant pose and velocity at ``t_k``).

    A plant failure (ST_SINGULAR / ST_NONFINITE from the plant) ends the run; its bits are
    ORed into that cycle's status.
    """
    n = rec_status.shape[0]
    nslots = delay + 1
    zs = ws[L.WS_SIZE - 4:L.WS_SIZE]
    t_start = pstate[L.PS_T]
    for k in range(n):
        t = t_start + k * dt
        for i in range(6):
            rec_q[k, i] = pstate[i]
        st = plant_measure(pmodel, plant, pstate, rng, pws, zs) & ~L.ST_BAD_INPUT
        slot = k % nslots
        for i in range(4):
            delay_buf[slot, i] = zs[i]
        used = (k + 1) % nslots
        for i in range(4):
            inp[L.IN_ZS + i] = delay_buf[used, i]
        inp[L.IN_T] = t
        inp[L.IN_DT] = dt
        st = control_step(params, opts, cstate, inp, ws, out)
        for i in range(L.OUT_SIZE):
            rec_out[k, i] = out[i]
        pst = plant_step(pmodel, plant, pstate, out[L.OUT_F:L.OUT_F + 4], t + dt, pws)
        st |= pst
        rec_status[k] = st
        if pst != 0 or (st & stop_mask) != 0:
            return k + 1
    return n


@dataclass
class Metrics:
    """Figures of one closed-loop run (SI units; per-slider arrays have shape (4,)).

    Attributes
    ----------
    transient_s : float, start of the evaluation window [s].
    max_abs_ey, max_abs_ez, max_abs_ebeta : float, max |q_d - q| after the transient [m, m, rad].
    rms_ec : float, RMS contour error after the transient [m].
    t_converge : float, first time after which |e_y| and |e_z| stay within 0.1 mm [s]
        (``inf``: never).
    peak_force, rms_force : (4,) float, over the whole run [N].
    chattering : (4,) float, RMS of the cycle-to-cycle force change after the transient [N].
    first_fault : dict or None, ``{"cycle", "t", "status", "names"}`` of the first cycle whose
        status has a bit of the trip mask.
    cycles : int, cycles run.
    """

    transient_s: float
    max_abs_ey: float
    max_abs_ez: float
    max_abs_ebeta: float
    rms_ec: float
    t_converge: float
    peak_force: np.ndarray
    rms_force: np.ndarray
    chattering: np.ndarray
    first_fault: dict | None
    cycles: int

    def as_row(self) -> dict:
        """Flat dictionary for tables (mm, N)."""
        return {
            "max|e_y| [mm]": 1e3 * self.max_abs_ey, "max|e_z| [mm]": 1e3 * self.max_abs_ez,
            "rms e_c [mm]": 1e3 * self.rms_ec, "t_conv [s]": self.t_converge,
            "peak |F| [N]": float(np.max(self.peak_force)),
            "rms F [N]": float(np.sqrt(np.mean(self.rms_force ** 2))),
            "chatter [N]": float(np.sqrt(np.mean(self.chattering ** 2))),
            "fault": "-" if self.first_fault is None else ",".join(self.first_fault["names"]),
        }


@dataclass
class Result:
    """A closed-loop run: record (or None when ``record=False``) and metrics.

    Attributes
    ----------
    t : (n,) cycle times [s]; out : (n, OUT_SIZE) controller outputs (``layout.OUT_NAMES``);
    status : (n,) int64; q_true : (n, 6) true plant pose and velocity at each ``t``;
    dt : float [s]; lead_time : float [s]; delay_cycles : int; trip_mask : int;
    metrics : Metrics.
    """

    t: np.ndarray | None
    out: np.ndarray | None
    status: np.ndarray | None
    q_true: np.ndarray | None
    dt: float
    lead_time: float
    delay_cycles: int
    trip_mask: int
    metrics: Metrics = field(repr=False)

    @property
    def error_true(self) -> np.ndarray:
        """(n, 3) ``q_d(t_k) - q_true(t_k)`` [m, m, rad]."""
        return self.out[:, L.SIG_QD:L.SIG_QD + 3] - self.q_true[:, 0:3]

    @property
    def forces(self) -> np.ndarray:
        """(n, 4) commanded slider forces [N]."""
        return self.out[:, L.OUT_F:L.OUT_F + 4]


def compute_metrics(t, out, status, q_true, trip_mask: int, transient_s: float,
                    delay_cycles: int = 0) -> Metrics:
    """The :class:`Metrics` of a record (see :func:`closed_loop` for the arrays).

    The tracking error is the reference minus the *true* plant pose at the time the reference
    refers to: with ``delay_cycles`` of measurement delay the reference of cycle k is that of
    the reading's time ``t_(k - delay)`` (see :meth:`rtctl.control.core.Core.activate`), so it is
    compared with the plant pose recorded ``delay_cycles`` rows earlier.
    """
    d = int(delay_cycles)
    q_at = np.empty_like(q_true[:, 0:3])
    q_at[d:] = q_true[:q_true.shape[0] - d, 0:3]
    q_at[:d] = q_true[:1, 0:3]
    e = out[:, L.SIG_QD:L.SIG_QD + 3] - q_at
    alpha = out[:, L.SIG_ALPHA]
    ec = -e[:, 0] * np.sin(alpha) + e[:, 1] * np.cos(alpha)
    after = t >= transient_s
    F = out[:, L.OUT_F:L.OUT_F + 4]

    def _max(x):
        return float(np.max(np.abs(x))) if x.size else float("nan")

    big = np.maximum(np.abs(e[:, 0]), np.abs(e[:, 1])) > CONVERGE_TOL_M
    if not big.any():
        t_conv = float(t[0]) if t.size else float("nan")
    elif big[-1]:
        t_conv = float("inf")
    else:
        t_conv = float(t[np.nonzero(big)[0][-1] + 1])
    dF = np.diff(F[after], axis=0)
    faults = np.nonzero(status & trip_mask)[0]
    first = None
    if faults.size:
        k = int(faults[0])
        first = {"cycle": k, "t": float(t[k]), "status": int(status[k]),
                 "names": L.status_names(int(status[k]) & trip_mask)}
    return Metrics(
        transient_s=float(transient_s), max_abs_ey=_max(e[after, 0]), max_abs_ez=_max(e[after, 1]),
        max_abs_ebeta=_max(e[after, 2]),
        rms_ec=float(np.sqrt(np.mean(ec[after] ** 2))) if after.any() else float("nan"),
        t_converge=t_conv, peak_force=np.max(np.abs(F), axis=0) if F.size else np.zeros(4),
        rms_force=np.sqrt(np.mean(F ** 2, axis=0)) if F.size else np.zeros(4),
        chattering=np.sqrt(np.mean(dF ** 2, axis=0)) if dF.size else np.zeros(4),
        first_fault=first, cycles=int(t.size))


def _start_pose(core: Core, pmodel, plant, pstate, rng, zs) -> np.ndarray:
    """Measured start pose: FK of the first reading (as the runner does at activation)."""
    ws = np.zeros(L.WS_SIZE)
    plant_measure(pmodel, plant, pstate, rng, ws, zs)
    pose, info = np.zeros(3), np.zeros(2)
    weights = np.ones(4)
    st = forward_kinematics(core.model, zs, weights, np.zeros(3), 50, 1e-13, ws, pose, info)
    if st & (L.ST_SINGULAR | L.ST_NONFINITE | L.ST_BAD_INPUT):
        raise ValueError(f"initial plant pose {pstate[0:3].tolist()}: forward kinematics failed "
                         f"({', '.join(L.status_names(st))})")
    return pose


def simulate(core_arrays, plant_arrays, duration_s: float, delay_cycles: int = 0,
             lead_in: bool | LeadIn = True, record: bool = True, *, stop_on_fault: bool = False,
             settle_s: float = SETTLE_S, transient_s: float | None = None) -> Result:
    """Run the closed loop offline for ``duration_s`` seconds of simulated time.

    Parameters
    ----------
    core_arrays : rtctl.config.build.CoreArrays
    plant_arrays : rtctl.config.build.PlantArrays
    duration_s : float > 0, simulated time [s] (``round(duration_s / dt)`` cycles).
    delay_cycles : int in 0..10, measurement delay [cycles].
    lead_in : bool or LeadIn; True: as ``core_arrays`` say (:meth:`LeadIn.from_arrays`: the
        configured enable flag and minimum duration, the schema's slider limits); False: the
        paper's raw start (the trajectory starts at t = 0 wherever the plant is); a LeadIn:
        exactly those settings.
    record : bool, keep the per-cycle arrays in the result (metrics are computed either way).
    stop_on_fault : bool, end the run at the first cycle whose status meets the trip mask.
    settle_s : float, transient after the lead-in (default 0.5 s).
    transient_s : float or None, explicit start of the evaluation window [s].

    Returns
    -------
    Result

    Raises
    ------
    ValueError
        For a bad duration or delay, or an initial pose where FK fails.
    """
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s = {duration_s!r}: must be > 0 (unit s)")
    if not (isinstance(delay_cycles, (int, np.integer)) and 0 <= delay_cycles <= 10):
        raise ValueError(f"delay_cycles = {delay_cycles!r}: must be an integer in 0..10")
    if lead_in is True:
        spec = LeadIn.from_arrays(core_arrays)
    elif lead_in is False:
        spec = LeadIn(enabled=False)
    else:
        spec = lead_in
    core = Core(core_arrays, spec)
    dt = core.dt
    n = int(round(duration_s / dt))
    pmodel = np.array(plant_arrays.model, dtype=np.float64)
    plant = np.array(plant_arrays.plant, dtype=np.float64)
    pstate = np.array(plant_arrays.pstate0, dtype=np.float64)
    rng = rng_seed(int(plant_arrays.seed))
    zs0 = np.zeros(4)
    p0 = _start_pose(core, pmodel, plant, pstate.copy(), rng.copy(), zs0)
    # readings are delay_cycles old: the reference starts that much later, so the error
    # compares pose and reference at the same (measurement) time, as the runner does
    lead = core.activate(p0, delay_cycles * dt)
    delay_buf = np.tile(zs0, (delay_cycles + 1, 1))
    rec_out = np.zeros((n, L.OUT_SIZE))
    rec_status = np.zeros(n, dtype=np.int64)
    rec_q = np.zeros((n, 6))
    stop_mask = core.trip_mask if stop_on_fault else 0
    ran = closed_loop(core.params, core.opts, pmodel, plant, core.cstate, pstate, rng, delay_buf,
                      dt, int(delay_cycles), int(stop_mask), core.ws, np.zeros(L.WS_SIZE),
                      core.inp, core.out, rec_out, rec_status, rec_q)
    t = np.arange(ran) * dt
    rec_out, rec_status, rec_q = rec_out[:ran], rec_status[:ran], rec_q[:ran]
    window = lead + settle_s if transient_s is None else transient_s
    metrics = compute_metrics(t, rec_out, rec_status, rec_q, core.trip_mask, window, delay_cycles)
    if not record:
        t = rec_out = rec_status = rec_q = None
    return Result(t, rec_out, rec_status, rec_q, dt, lead, int(delay_cycles), core.trip_mask,
                  metrics)


def simulate_config(cfg, duration_s: float | None = None, controller: str | None = None,
                    **kwargs) -> Result:
    """:func:`simulate` for a loaded configuration: its arrays, lead-in, delay and duration.

    ``controller`` (asmc, smc, pd_gravity, computed_torque) replaces ``controller.type``.
    Other keyword arguments go to :func:`simulate`.
    """
    from rtctl.config.build import CHOICE_CODES, build_core_arrays, build_plant_arrays
    arrays = build_core_arrays(cfg)
    if controller is not None:
        codes = CHOICE_CODES[L.OPT_CONTROLLER][1]
        if controller not in codes:
            raise ValueError(f"controller = {controller!r}: allowed {', '.join(codes)}")
        opts = np.array(arrays.opts)
        opts[L.OPT_CONTROLLER] = codes[controller]
        arrays = replace_opts(arrays, opts)
    kwargs.setdefault("delay_cycles", int(cfg["hal"]["sim"]["delay_cycles"]))
    kwargs.setdefault("lead_in", LeadIn.from_config(cfg))
    duration = float(cfg["loop"]["duration_s"]) if duration_s is None else duration_s
    return simulate(arrays, build_plant_arrays(cfg), duration, **kwargs)


def replace_opts(arrays, opts):
    """A CoreArrays with ``opts`` replaced (read-only copy)."""
    opts = np.array(opts, dtype=np.int64)
    opts.flags.writeable = False
    return arrays._replace(opts=opts)

