"""Configuration -> the flat parameter arrays the kernels take (slots from
:mod:`rtctl.model.layout`).

* :func:`build_core_arrays`: the controller's ``params`` = model | gains | limits | traj at
  ``OFF_MODEL``, ``OFF_GAINS``, ``OFF_LIMITS``, ``OFF_TRAJ``; ``opts`` (int64); the trip mask.
* :func:`build_plant_arrays`: the simulated machine's ``model`` (``plant.mass_scale`` applied
  to every mass and to the platform inertia; ``plant.payload_kg`` added to m_p and, as a disc of
  radius r1, 1/2 m r1^2 added to I_p; then ``plant.inertia_scale`` multiplies I_p), ``plant``
  extras and the initial plant state.
* :func:`model_from_config`: the ``model`` array of a ``machine`` section.

Parameter arrays are returned read-only (``flags.writeable = False``). numba compiles read-only
arrays as a type of their own, so the loop must warm up with, and run on, these same arrays.

The run's start (start pose, start time, planned lead-in) is not a parameter: it is set at
activation into the controller state (``cstate[CS_START:]``, :meth:`rtctl.control.core.Core.
activate`). ``TRAJ_LEAD_MIN`` is ``trajectory.lead_in.min_duration`` when the lead-in is
enabled, else 0; the trajectory code lengthens it to respect the slider limits.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from rtctl.model import layout as L
from rtctl.model.controllers import GAINS, LAWS
from rtctl.config.loader import Config, config_from_dict

__all__ = [
    "CoreArrays", "PlantArrays", "build_core_arrays", "build_plant_arrays", "model_from_config",
    "drive_from_config",
    "trip_mask_from_ignore", "CHOICE_CODES",
]

#: config string -> layout code, per option slot.
CHOICE_CODES = {
    L.OPT_CONTROLLER: ("controller.type", {law.name: law.code for law in LAWS}),
    L.OPT_LAW: ("controller.law", {"printed": L.LAW_PRINTED, "reaching": L.LAW_REACHING}),
    L.OPT_SIGMA: ("controller.sigma", {"paper": L.SIGMA_PAPER, "projector": L.SIGMA_PROJECTOR}),
    L.OPT_SWITCH: ("controller.switching", {"sgn": L.SWITCH_SGN, "sat": L.SWITCH_SAT}),
    L.OPT_RHO_NORM: ("controller.rho_norm", {"norm2": L.RHO_NORM2, "per_axis": L.RHO_PER_AXIS}),
    L.OPT_ALLOC: ("allocation.kind", {"min_norm": L.ALLOC_MIN_NORM, "bounded": L.ALLOC_BOUNDED}),
    L.OPT_TRAJ: ("trajectory.kind", {"circle": L.TRAJ_KIND_CIRCLE, "points": L.TRAJ_KIND_POINTS,
                                     "hold": L.TRAJ_KIND_HOLD, "sines": L.TRAJ_KIND_SINES}),
    L.OPT_VEL_EST: ("controller.velocity_estimator.kind", {"dirty": L.VEL_DIRTY,
                                                           "difference": L.VEL_DIFF,
                                                           "tracker": L.VEL_TRACK}),
    L.OPT_ADAPT: ("controller.adaptation", {"diagonal": L.ADAPT_DIAG, "full": L.ADAPT_FULL}),
}


class CoreArrays(NamedTuple):
    """The controller's parameter arrays.

    Attributes
    ----------
    params : ndarray, shape (PARAM_SIZE,), float64, read-only
        model | gains | limits | traj at the ``OFF_*`` offsets of :mod:`rtctl.model.layout`.
    opts : ndarray, shape (OPT_SIZE,), int64, read-only
        Option codes (``CTRL_*``, ``LAW_*``, ...).
    trip_mask : int
        ``ST_TRIP_DEFAULT`` without the bits named in ``supervisor.ignore``.
    rate_hz : float
        Control rate [Hz].
    dt : float
        Control period 1 / rate_hz [s].
    """

    params: npt.NDArray[np.float64]
    opts: npt.NDArray[np.int64]
    trip_mask: int
    rate_hz: float
    dt: float

    @property
    def model(self) -> npt.NDArray[np.float64]:
        """Read-only view (MODEL_SIZE,) of the model part of ``params``."""
        return self.params[L.OFF_MODEL:L.OFF_MODEL + L.MODEL_SIZE]

    @property
    def gains(self) -> npt.NDArray[np.float64]:
        """Read-only view (GAIN_SIZE,) of the gains part of ``params``."""
        return self.params[L.OFF_GAINS:L.OFF_GAINS + L.GAIN_SIZE]

    @property
    def limits(self) -> npt.NDArray[np.float64]:
        """Read-only view (LIM_SIZE,) of the limits part of ``params``."""
        return self.params[L.OFF_LIMITS:L.OFF_LIMITS + L.LIM_SIZE]

    @property
    def traj(self) -> npt.NDArray[np.float64]:
        """Read-only view (TRAJ_SIZE,) of the trajectory part of ``params``."""
        return self.params[L.OFF_TRAJ:L.OFF_TRAJ + L.TRAJ_SIZE]


class PlantArrays(NamedTuple):
    """The simulated machine's arrays.

    Attributes
    ----------
    model : ndarray, shape (MODEL_SIZE,), float64, read-only
        The plant's model (scaled masses, payload, plant gravity, leg rotation flag).
    plant : ndarray, shape (PL_SIZE,), float64, read-only
        Friction, disturbance, encoders, saturation, substep (``PL_*`` slots).
    pstate0 : ndarray, shape (PS_SIZE,), float64, writable
        Initial plant state [q = plant.initial_pose, qd = 0, t = 0]; a fresh array per call.
    seed : int
        Seed of the encoder-noise generator.
    """

    model: npt.NDArray[np.float64]
    plant: npt.NDArray[np.float64]
    pstate0: npt.NDArray[np.float64]
    seed: int


def _as_config(cfg) -> Config:
    if isinstance(cfg, Config):
        return cfg
    if isinstance(cfg, Mapping):
        return config_from_dict(cfg)
    raise ValueError(f"cfg = {type(cfg).__name__}: expected a Config (rtctl.config.load_config) "
                     "or a mapping of sections")


def _put(arr: np.ndarray, at: int, values) -> None:
    values = np.asarray(values, dtype=arr.dtype)
    arr[at:at + values.size] = values.ravel()


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr.flags.writeable = False
    return arr


def model_from_config(machine: Mapping) -> npt.NDArray[np.float64]:
    """The ``model`` array of a ``machine`` section (the controller's model).

    Parameters
    ----------
    machine : Mapping
        The resolved ``machine`` section (``cfg.machine``).

    Returns
    -------
    ndarray, shape (MODEL_SIZE,), float64, read-only
        Masses [kg], I_p [kg m^2], L_i, r_i, R_i [m], g [m/s^2], the reflected rotor
        inertias ``J (2 pi / lead)^2`` of ``machine.drive_train`` [kg]; ``MODEL_LEG_ROT`` = 0.
    """
    try:
        masses = machine["masses"]
        model = np.zeros(L.MODEL_SIZE)
        model[L.MODEL_MP] = masses["platform"]
        _put(model, L.MODEL_MB1, masses["sliders"])
        _put(model, L.MODEL_ML1, masses["legs"])
        model[L.MODEL_IP] = machine["platform_inertia"]
        _put(model, L.MODEL_L1, machine["leg_lengths"])
        _put(model, L.MODEL_RP1, machine["platform_radii"])
        _put(model, L.MODEL_RB1, machine["base_radii"])
        model[L.MODEL_G] = machine["gravity"]
        _put(model, L.MODEL_MR1, _reflected(machine["drive_train"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"machine = {machine!r}: expected a resolved machine section "
                         f"(cfg.machine); {exc}") from None
    model[L.MODEL_LEG_ROT] = 0.0
    return _readonly(model)


def _reflected(dt: Mapping) -> np.ndarray:
    from rtctl.model.drive_train import reflected_inertia
    return reflected_inertia(dt["rotor_inertia"], dt["screw_lead"])


def drive_from_config(dt: Mapping) -> npt.NDArray[np.float64]:
    """The ``DRV_*`` vector (DRV_SIZE,) of a resolved ``drive_train`` section."""
    drv = np.zeros(L.DRV_SIZE)
    _put(drv, L.DRV_VISC, dt["friction"]["viscous"])
    _put(drv, L.DRV_COUL, dt["friction"]["coulomb"])
    drv[L.DRV_VEPS] = dt["friction"]["smoothing_speed"]
    _put(drv, L.DRV_ETA, dt["screw_efficiency"])
    _put(drv, L.DRV_FOFF, dt["force_offset"])
    _put(drv, L.DRV_AMP_BW, dt["amplifier_bandwidth_hz"])
    return drv


def trip_mask_from_ignore(ignore) -> int:
    """``ST_TRIP_DEFAULT`` without the status bits named in ``ignore``.

    Raises
    ------
    ValueError
        If a name is not in ``rtctl.model.layout.STATUS_NAMES``.
    """
    bits = {name: bit for bit, name in L.STATUS_NAMES.items()}
    mask = L.ST_TRIP_DEFAULT
    for name in ignore:
        if name not in bits:
            raise ValueError(f"supervisor.ignore entry = {name!r}: must be one of: "
                             f"{', '.join(bits)}")
        mask &= ~bits[name]
    return int(mask)


def _gains(c: Config) -> np.ndarray:
    """The gains vector: each block declared in the controller table (``GAINS``) from its key
    ``controller.<section>.<key>`` at its ``GAIN_*`` slot."""
    gains = np.zeros(L.GAIN_SIZE)
    for g in GAINS:
        _put(gains, getattr(L, g.const), c.controller[g.section][g.key])
    return gains


def _limits(c: Config) -> np.ndarray:
    a, s, fk = c.allocation, c.supervisor, c.controller.forward_kinematics
    lim = np.zeros(L.LIM_SIZE)
    _put(lim, L.LIM_FMAX, a.force_max)
    _put(lim, L.LIM_FMIN, a.force_min)
    _put(lim, L.LIM_PRELOAD, a.preload)
    _put(lim, L.LIM_FTRIP, s.force_trip)
    _put(lim, L.LIM_QMIN, s.position_min)
    _put(lim, L.LIM_QMAX, s.position_max)
    _put(lim, L.LIM_VMAX, s.velocity_max)
    _put(lim, L.LIM_FE_MAX, s.following_error_max)
    lim[L.LIM_ENC_RES] = s.encoder_residual_max
    lim[L.LIM_MARGIN_MIN] = s.margin_min
    lim[L.LIM_COND_MAX] = s.cond_max
    lim[L.LIM_FK_TOL] = fk.tolerance
    lim[L.LIM_FK_ITER] = float(fk.max_iterations)
    return lim


def _traj(c: Config) -> np.ndarray:
    t = c.trajectory
    traj = np.zeros(L.TRAJ_SIZE)
    _put(traj, L.TRAJ_CENTER, t.center)
    traj[L.TRAJ_RADIUS] = t.radius
    traj[L.TRAJ_FREQ] = t.frequency
    traj[L.TRAJ_PHASE] = t.phase
    traj[L.TRAJ_BETA] = t.beta
    traj[L.TRAJ_NPOINTS] = float(t.points.count)
    traj[L.TRAJ_MOVE_T] = t.points.move_time
    traj[L.TRAJ_DWELL_T] = t.points.dwell_time
    traj[L.TRAJ_LEAD_MIN] = t.lead_in.min_duration if t.lead_in.enabled else 0.0
    sn = t.sines
    traj[L.TRAJ_SINES_T] = sn.duration
    traj[L.TRAJ_SINES_RAMP] = sn.ramp
    n = 3 * L.TRAJ_SINES_N
    for slot, key in ((L.TRAJ_SINES_AMP, "amplitude"), (L.TRAJ_SINES_FREQ, "frequency"),
                      (L.TRAJ_SINES_PHASE, "phase")):
        traj[slot:slot + n] = np.asarray(sn[key], dtype=np.float64).reshape(n)
    return traj


def build_core_arrays(cfg: Config | Mapping) -> CoreArrays:
    """Build the controller's parameter arrays from a configuration.

    Parameters
    ----------
    cfg : Config or Mapping
        A loaded configuration (a plain mapping is validated first).

    Returns
    -------
    CoreArrays
        ``params`` (PARAM_SIZE,) and ``opts`` (OPT_SIZE,), both read-only, the trip mask, the
        rate [Hz] and the period [s].

    Raises
    ------
    ValueError
        If ``cfg`` is not a valid configuration (``ConfigErrors`` lists the problems).
    """
    c = _as_config(cfg)
    params = np.zeros(L.PARAM_SIZE)
    params[L.OFF_MODEL:L.OFF_MODEL + L.MODEL_SIZE] = model_from_config(c.machine)
    params[L.OFF_GAINS:L.OFF_GAINS + L.GAIN_SIZE] = _gains(c)
    params[L.OFF_LIMITS:L.OFF_LIMITS + L.LIM_SIZE] = _limits(c)
    params[L.OFF_TRAJ:L.OFF_TRAJ + L.TRAJ_SIZE] = _traj(c)
    params[L.OFF_DRIVE:L.OFF_DRIVE + L.DRV_SIZE] = drive_from_config(c.machine.drive_train)
    opts = np.zeros(L.OPT_SIZE, dtype=np.int64)
    for slot, (dotted, codes) in CHOICE_CODES.items():
        opts[slot] = codes[c.lookup(dotted)]
    opts[L.OPT_FK_EXCLUDE] = c.controller.forward_kinematics.exclude_slider
    rate = float(c.loop.rate_hz)
    return CoreArrays(_readonly(params), _readonly(opts),
                      trip_mask_from_ignore(c.supervisor.ignore), rate, 1.0 / rate)


def build_plant_arrays(cfg: Config | Mapping) -> PlantArrays:
    """Build the simulated machine's arrays from a configuration.

    The plant model starts from ``machine``; ``plant.mass_scale`` multiplies every mass and
    I_p; ``plant.payload_kg`` is added to m_p and 1/2 payload r1^2 (a disc of radius r1) to
    I_p; ``plant.inertia_scale`` then multiplies I_p; gravity is ``plant.gravity``; the rotor
    inertias, screws, amplifiers and friction are ``plant.drive_train``'s (mass_scale does not
    apply to the rotors). The amplifier state of ``pstate0`` starts at 0 N.

    Parameters
    ----------
    cfg : Config or Mapping
        A loaded configuration (a plain mapping is validated first).

    Returns
    -------
    PlantArrays

    Raises
    ------
    ValueError
        If ``cfg`` is not a valid configuration.
    """
    c = _as_config(cfg)
    p = c.plant
    model = np.array(model_from_config(c.machine))
    scale = p.mass_scale
    for slot in (L.MODEL_MP, L.MODEL_MB1, L.MODEL_MB2, L.MODEL_MB3, L.MODEL_MB4,
                 L.MODEL_ML1, L.MODEL_ML2, L.MODEL_ML3, L.MODEL_IP):
        model[slot] *= scale
    r1 = model[L.MODEL_RP1]
    model[L.MODEL_MP] += p.payload_kg
    model[L.MODEL_IP] = p.inertia_scale * (model[L.MODEL_IP] + 0.5 * p.payload_kg * r1 * r1)
    model[L.MODEL_G] = p.gravity
    model[L.MODEL_LEG_ROT] = 1.0 if p.leg_rotation else 0.0
    _put(model, L.MODEL_MR1, _reflected(p.drive_train))      # the motors: not mass_scale'd

    plant = np.zeros(L.PL_SIZE)
    _put(plant, L.PL_ETA, p.drive_train.screw_efficiency)
    _put(plant, L.PL_FOFF, p.drive_train.force_offset)
    _put(plant, L.PL_AMP_BW, p.drive_train.amplifier_bandwidth_hz)
    fr = p.drive_train.friction
    _put(plant, L.PL_VISC, fr.viscous)
    _put(plant, L.PL_COUL, fr.coulomb)
    plant[L.PL_VEPS] = fr.smoothing_speed
    _put(plant, L.PL_FSAT, p.force_saturation)
    _put(plant, L.PL_CPM, p.encoders.counts_per_metre)
    _put(plant, L.PL_NOISE, p.encoders.noise_counts)
    _put(plant, L.PL_DIST_AMP, p.disturbance.amplitude)
    _put(plant, L.PL_DIST_FREQ, p.disturbance.frequency)
    _put(plant, L.PL_DIST_PHASE, p.disturbance.phase)
    _put(plant, L.PL_DIST_BIAS, p.disturbance.bias)
    plant[L.PL_DT_SUB] = 1.0 / p.substep_hz
    # PL_ENC_OFFSET stays zero: fault injection sets it on a copy.

    pstate0 = np.zeros(L.PS_SIZE)
    _put(pstate0, L.PS_Q, p.initial_pose)
    return PlantArrays(_readonly(model), _readonly(plant), pstate0, int(p.encoders.seed))
