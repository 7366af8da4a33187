"""The fused per-cycle kernel ``control_step`` and its Python holder :class:`Core`.

One compiled call per cycle does, in order (arrays and slots of :mod:`rtctl.model.layout`):

1. **Inputs**: ``dt <= 0``, non-finite ``t``/``dt`` or an unknown option -> ``ST_BAD_INPUT``;
   a non-finite slider reading -> ``ST_NONFINITE``. Either gives zero forces at once.
2. **Pose**: forward kinematics from the four sliders (or the three left when
   ``opts[OPT_FK_EXCLUDE] = n``), warm-started from ``cstate[CS_QFK]``, capped at
   ``LIM_FK_ITER`` iterations with tolerance ``LIM_FK_TOL``. The encoder-consistency residual
   ``||IK(q) - zs||`` above ``LIM_ENC_RES`` -> ``ST_ENCODER_FAULT``.
3. **Velocity** (:mod:`rtctl.control.estimators`): ``VEL_DIRTY``: ``qdot+ = a qdot + (1 - a)
   (q - q_prev) / dt`` with ``a = exp(-2 pi f_c dt)``, ``f_c = GAIN_VEL_CUTOFF``; ``VEL_DIFF``:
   the raw backward difference; ``VEL_TRACK``: the alpha-beta-gamma tracker (bandwidth
   ``GAIN_VEL_BANDWIDTH``, state ``CS_QHAT``, ``CS_QDOT``, ``CS_AHAT``). The first cycle after
   a reset has zero velocity (the tracker starts at the measured pose at rest).
4. **Workspace**: margins ``S_i / L_i^2`` and ``cond(J)`` (``ST_NEAR_SINGULAR`` below
   ``LIM_MARGIN_MIN`` / above ``LIM_COND_MAX``).
5. **Reference** ``q_d, qd_dot, qd_ddot`` at ``t`` and its tangent angle ``alpha``.
6. **Model** ``M, C, G`` of the controller's model at ``(q, qdot)``.
7. **Law** (:mod:`rtctl.control.laws`) -> ``tau``; the contour error ``e_c``.
8. **Allocation** ``J^T F = tau`` by ``opts[OPT_ALLOC]`` (min-norm or bounded with preload),
   then the drive-train feedforward: ``F_cmd = (F + F_fric(J qd_dot) - F_off) / eta`` (the
   force bounds apply to ``F_cmd``: the allocation gets them mapped to the sliders).
9. **Limits**: ``|F_i| > LIM_FTRIP`` -> ``ST_FORCE_LIMIT``; pose outside ``[QMIN, QMAX]`` ->
   ``ST_POSITION_LIMIT``; ``|qdot_i| > VMAX`` -> ``ST_VELOCITY_LIMIT``; ``|e_i| > FE_MAX`` ->
   ``ST_FOLLOWING_ERROR``; anything non-finite -> ``ST_NONFINITE``.
10. **Outputs and state**: forces and every ``SIG_*`` into ``out``; the controller state
    (``rho``, ``tau_hat``, velocity filter, FK warm start, ``alpha``) advances only when the
    cycle's values are finite. Non-finite outputs are replaced by 0 (forces then all 0).

The kernel returns the OR of every status; whether a status trips a stop is the supervisor's
decision (``CoreArrays.trip_mask``). It allocates nothing (the intermediate vectors and
matrices are tuples of floats; ``ws`` is the scratch of the infeasible allocation's search),
raises nothing and reads no clock.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from rtctl.model import layout as L
from rtctl.model._jit import compiled_entry, kernel
from rtctl.control.allocation import ALLOC_WS_SIZE
from rtctl.control.estimators import (  # noqa: F401  (re-exported: the estimators' wrappers)
    track_checked, tracker_gains, tracker_gains_checked, tracker_step,
)
from rtctl.control.laws import contour_error_t, control_law_t, gains_of
from rtctl.control.stages import (
    advance_state, allocate, check_inputs, limit_checks, measure, reference_and_model, sanitize,
)
from rtctl.control.trajectory import plan_lead_in, start_vector
from rtctl.model.kinematics import inverse_kinematics
from rtctl.model.layout import (
    CS_QFK, CS_RHO, CS_START, CS_TAUHAT, IN_DT, IN_T, MODEL_SIZE, OFF_GAINS, OFF_MODEL,
    OFF_TRAJ, OPT_CONTROLLER, OPT_LAW, OPT_RHO_NORM, OPT_SIGMA, OPT_SWITCH, OPT_TRAJ, OUT_F,
    OUT_SIZE, SIG_E, SIG_EC, SIG_Q, SIG_QD, SIG_QDOT, SIG_QD_DDOT, SIG_QD_DOT, SIG_RHO, SIG_S,
    SIG_TAU, SIG_TAUHAT, START_SIZE, ST_BAD_INPUT, ST_NONFINITE, ST_OK, ST_SINGULAR,
    TRAJ_LEAD_MIN, TRAJ_SIZE, WS_SIZE,
)

__all__ = ["control_step", "Core", "LeadIn", "CORE_WS_MIN", "tracker_gains", "tracker_step",
           "tracker_gains_checked", "track_checked"]

# The cycle creates no array view and passes no array between its helpers: the stages
# (rtctl.control.stages) and the law below are inlined into control_step
# (kernel(inline="always")) and read and write the six arrays at fixed slots.
CORE_WS_MIN = ALLOC_WS_SIZE   # scratch used by the step (the infeasible allocation's search)
assert CORE_WS_MIN <= WS_SIZE
_GAIN = OFF_GAINS


# ----------------------------------------------------------------------------- the law
@kernel(inline="always")
def _law(params, opts, cstate, out, alpha, M, C, G):
    """The control law (stage 7) into ``out[SIG_E]``, ``out[SIG_S]``, ``out[SIG_TAU]`` and the
    contour error. Returns ``(status, A, tau)``."""
    sa = math.sin(alpha)
    ca = math.cos(alpha)
    st, A, e, s, tau = control_law_t(
        gains_of(params, _GAIN), opts[OPT_CONTROLLER], opts[OPT_LAW], opts[OPT_SIGMA],
        opts[OPT_SWITCH], opts[OPT_RHO_NORM],
        (cstate[CS_RHO], cstate[CS_RHO + 1], cstate[CS_RHO + 2]),
        (cstate[CS_TAUHAT], cstate[CS_TAUHAT + 1], cstate[CS_TAUHAT + 2]),
        (out[SIG_QD], out[SIG_QD + 1], out[SIG_QD + 2]),
        (out[SIG_QD_DOT], out[SIG_QD_DOT + 1], out[SIG_QD_DOT + 2]),
        (out[SIG_QD_DDOT], out[SIG_QD_DDOT + 1], out[SIG_QD_DDOT + 2]),
        (out[SIG_Q], out[SIG_Q + 1], out[SIG_Q + 2]),
        (out[SIG_QDOT], out[SIG_QDOT + 1], out[SIG_QDOT + 2]), alpha, sa, ca, M, C, G)
    for i in range(3):
        out[SIG_E + i] = e[i]
        out[SIG_S + i] = s[i]
        out[SIG_TAU + i] = tau[i]
    out[SIG_EC] = contour_error_t(e, sa, ca)
    return st, A, tau



# ----------------------------------------------------------------------------- the cycle
@kernel
def control_step(params, opts, cstate, inp, ws, out):
    """One control cycle: measured sliders -> slider forces and every telemetry signal.

    Parameters
    ----------
    params : (PARAM_SIZE,) float64, model | gains | limits | traj (``OFF_*`` of rtctl.model.layout).
    opts : (OPT_SIZE,) int64, option codes.
    cstate : (CS_SIZE,) float64, controller state, modified in place.
    inp : (IN_SIZE,) float64, ``[z1..z4 [m], t [s], dt [s]]``.
    ws : (>= CORE_WS_MIN,) float64 scratch (WS_SIZE is enough).
    out : (OUT_SIZE,) float64, modified in place: forces ``F1..F4`` [N] at ``OUT_F`` and the
        ``SIG_*`` signals.

    Returns
    -------
    int : OR of the ``ST_*`` bits met in the cycle (0 = ok). See the module docstring.
    """
    for i in range(OUT_SIZE):
        out[i] = 0.0
    st = check_inputs(opts, cstate, inp)
    if st != ST_OK:
        return sanitize(st, out)
    st_m, lt, trk = measure(params, opts, cstate, inp, out)
    st |= st_m
    if st & (ST_NONFINITE | ST_SINGULAR | ST_BAD_INPUT):
        return sanitize(st, out)   # forces stay zero: no usable pose
    st_r, alpha, M, C, G = reference_and_model(params, opts, cstate, inp, out, lt)
    st_l, A, tau = _law(params, opts, cstate, out, alpha, M, C, G)
    st |= st_r | st_l | allocate(params, opts, ws, out, lt, tau)
    for i in range(3):
        out[SIG_TAUHAT + i] = cstate[CS_TAUHAT + i]
        out[SIG_RHO + i] = cstate[CS_RHO + i]
    st |= limit_checks(params, out)
    st = sanitize(st, out)
    if not st & ST_NONFINITE:
        advance_state(params, opts, cstate, inp, out, alpha, A, trk)
    return st


# ----------------------------------------------------------------------------- Python holder
@dataclass(frozen=True)
class LeadIn:
    """Lead-in settings (``trajectory.lead_in``): enabled, slider limits [m/s, m/s^2], min [s]."""

    enabled: bool = True
    max_slider_speed: float = 0.2
    max_slider_accel: float = 100.0
    min_duration: float = 0.2

    @classmethod
    def from_config(cls, cfg) -> "LeadIn":
        """The ``trajectory.lead_in`` section of a loaded configuration."""
        li = cfg["trajectory"]["lead_in"]
        return cls(bool(li["enabled"]), float(li["max_slider_speed"]),
                   float(li["max_slider_accel"]), float(li["min_duration"]))

    @classmethod
    def from_arrays(cls, arrays) -> "LeadIn":
        """What ``CoreArrays`` tell: ``params[TRAJ_LEAD_MIN]`` is the minimum duration when the
        lead-in is enabled and 0 when it is not; the slider limits are the schema defaults."""
        lead = float(arrays.params[OFF_TRAJ + TRAJ_LEAD_MIN])
        return cls(enabled=lead > 0.0, min_duration=lead if lead > 0.0 else cls.min_duration)


def _pose3(name: str, value) -> np.ndarray:
    arr = np.ascontiguousarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} = {value!r}: must be 3 finite numbers [y m, z m, beta rad]")
    return arr


class Core:
    """The controller as the loop uses it: arrays built once, one compiled call per cycle.

    Parameters
    ----------
    arrays : rtctl.config.build.CoreArrays
        From ``build_core_arrays(cfg)``. ``params`` is copied into a read-only array and
        ``opts`` into a writable one, both owned by this object; nothing writes ``params``
        afterwards (the run's start is controller state: ``cstate[CS_START:]``).
    lead_in : LeadIn, optional
        Lead-in settings; default :meth:`LeadIn.from_arrays` (enabled and minimum duration as
        built from the configuration, slider limits of the schema). :meth:`from_config` takes
        every lead-in key from the configuration.
    pose_guess : (3,) array_like
        FK warm start before the first cycle [m, m, rad].

    Attributes
    ----------
    params, opts, cstate, inp, ws, out : ndarray
        The very arrays passed to :func:`control_step` every cycle; ``out[OUT_F:OUT_F + 4]``
        holds the forces to write [N].
    trip_mask : int; rate_hz : float; dt : float [s]; lead_time : float [s] (after activate).
    start : ndarray
        View (START_SIZE,) of the run's start in ``cstate`` (START_P0, START_T0, START_LEAD).

    Notes
    -----
    Call :meth:`warm_up` (compiles) and :meth:`activate` before the loop; nothing compiles
    afterwards because every later call uses the same arrays (same numba types).
    """

    def __init__(self, arrays, lead_in: LeadIn | None = None, pose_guess=(0.0, 0.0, 0.0)):
        self.params = np.array(arrays.params, dtype=np.float64, copy=True, order="C")
        self.params.flags.writeable = False
        self.opts = np.array(arrays.opts, dtype=np.int64, copy=True, order="C")
        if self.params.shape != (L.PARAM_SIZE,) or self.opts.shape != (L.OPT_SIZE,):
            raise ValueError(f"arrays: params {self.params.shape} / opts {self.opts.shape}, "
                             f"expected ({L.PARAM_SIZE},) / ({L.OPT_SIZE},)")
        self.trip_mask = int(arrays.trip_mask)
        self.rate_hz = float(arrays.rate_hz)
        self.dt = float(arrays.dt)
        self.lead_in = lead_in if lead_in is not None else LeadIn.from_arrays(arrays)
        self.cstate = np.zeros(L.CS_SIZE)
        self.inp = np.zeros(L.IN_SIZE)
        #: the (4,) slider readings the step reads (a view of ``inp``): a loop that reads the
        #: HAL straight into it saves the copy of :meth:`step`
        self.zs_in = self.inp[L.IN_ZS:L.IN_ZS + 4]
        self.ws = np.zeros(WS_SIZE)
        self.out = np.zeros(OUT_SIZE)
        self.lead_time = 0.0
        self.warm_up_s = None
        self._entry = None      # control_step's compiled entry for these arrays (warm_up)
        self.reset(pose_guess)

    @classmethod
    def from_config(cls, cfg) -> "Core":
        """A Core for a loaded configuration (``build_core_arrays`` + ``trajectory.lead_in``)."""
        from rtctl.config.build import build_core_arrays
        return cls(build_core_arrays(cfg), LeadIn.from_config(cfg))

    @property
    def model(self) -> np.ndarray:
        """View (MODEL_SIZE,) of the controller's model in ``params``."""
        return self.params[OFF_MODEL:OFF_MODEL + MODEL_SIZE]

    @property
    def traj(self) -> np.ndarray:
        """View (TRAJ_SIZE,) of the trajectory parameters in ``params``."""
        return self.params[OFF_TRAJ:OFF_TRAJ + TRAJ_SIZE]

    @property
    def start(self) -> np.ndarray:
        """View (START_SIZE,) of the run's start in ``cstate`` (set by :meth:`activate`)."""
        return self.cstate[CS_START:CS_START + START_SIZE]

    @property
    def forces(self) -> np.ndarray:
        """View (4,) of the slider forces of the last cycle [N]."""
        return self.out[OUT_F:OUT_F + 4]

    def reset(self, pose_guess=(0.0, 0.0, 0.0)) -> None:
        """Zero the controller state but the run's start; the next cycle starts the velocity
        estimate afresh."""
        guess = _pose3("pose_guess", pose_guess)
        self.cstate[:CS_START] = 0.0
        self.cstate[CS_QFK:CS_QFK + 3] = guess
        self.out[:] = 0.0

    def warm_up(self) -> float:
        """Compile :func:`control_step` for these arrays and run it once; returns seconds.

        The call uses the slider positions of the FK warm-start pose, then the state is reset.
        """
        guess = self.cstate[CS_QFK:CS_QFK + 3].copy()
        zs = np.zeros(4)
        inverse_kinematics(self.model, guess, zs)
        t0 = time.perf_counter()
        self.step(zs, 0.0, self.dt)
        self.warm_up_s = time.perf_counter() - t0
        # Every later step passes these very arrays (the Core's own, never rebound), so it
        # calls the compiled entry point: no matching of six array types per call (~0.3 us;
        # the read-only parameters would take the dispatcher's slower path).
        self._entry = compiled_entry(control_step, (self.params, self.opts, self.cstate,
                                                    self.inp, self.ws, self.out))
        self.reset(guess)
        return self.warm_up_s

    def step(self, zs, t: float, dt: float) -> int:
        """One cycle: ``zs`` (4,) slider readings [m] at controller time ``t`` [s], ``dt`` [s].

        Returns the kernel's status; forces and signals are in :attr:`out`.
        """
        inp = self.inp
        if zs is not self.zs_in:
            inp[0:4] = zs
        inp[IN_T] = t
        inp[IN_DT] = dt
        entry = self._entry
        if entry is not None:
            return entry(self.params, self.opts, self.cstate, inp, self.ws, self.out)
        return control_step(self.params, self.opts, self.cstate, inp, self.ws, self.out)

    def activate(self, p0, t0: float = 0.0) -> float:
        """Start the trajectory at ``t0`` [s] from the measured pose ``p0`` (3,).

        Sets the run's start (:attr:`start`: ``p0``, ``t0`` and the planned lead-in, 0 when the
        lead-in is disabled: the paper's raw start), resets the state with the FK warm start
        ``p0`` and returns the lead-in duration [s].

        Raises
        ------
        ValueError
            For a bad ``p0`` / ``t0``, or when the trajectory planner refuses the lead-in.
        """
        p0 = _pose3("p0", p0)
        if not math.isfinite(t0):
            raise ValueError(f"t0 = {t0!r}: must be a finite time [s]")
        lead = 0.0
        if self.lead_in.enabled:
            li = self.lead_in
            lead = float(plan_lead_in(self.model, self.traj, int(self.opts[OPT_TRAJ]), p0,
                                      float(t0), li.max_slider_speed, li.max_slider_accel,
                                      li.min_duration))
        self.start[:] = start_vector(p0, float(t0), lead)
        self.lead_time = lead
        self.reset(p0)
        return lead
