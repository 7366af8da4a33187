"""The one configuration schema of rtctl.

Every key the product reads is declared here (or, for ``hal.<backend>``, in the backend's
settings section, found through :mod:`hal.registry`) with its kind, default, unit, meaning and
allowed values.
Defaults are the paper's machine (Section 5 of the paper) in simulation; values the paper does
not give are marked "assumption" in their description. Units are SI throughout.

``SCHEMA`` is the top-level :class:`~rtctl.config.spec.Section`; :func:`check_consistency`
performs the checks that involve several keys (bounds ordered, preload inside the force
bounds, start pose inside the position limits).
"""

from __future__ import annotations

from hal import registry as backend_registry
from rtctl.config.schema_identify import IDENTIFY, SINES, check_sines
from rtctl.config.schema_tools import COMMISSION, PROBE, TUNE
from rtctl.config.spec import ConfigError, Key, Section, format_value
from rtctl.model.controllers import GAINS, LAWS
from rtctl.model.layout import STATUS_NAMES

#: trips that guard against corrupt state: ignoring one needs ``supervisor.unsafe_ignore``
#: (``rtctl run --unsafe-ignore``), which the run logs and records
CORRUPT_STATE_NAMES = ("nonfinite", "encoder_fault", "not_converged", "singular", "bad_input")

__all__ = ["SCHEMA", "check_consistency", "check_screw_lead"]

_P5 = "paper Sec. 5"
_ASSUME = "assumption"


def _v(kind, value, n, **kw) -> Key:
    """A fixed-length vector key."""
    return Key(kind, list(value) if isinstance(value, (list, tuple)) else [value] * n,
               shape=(n,), **kw)


# ----------------------------------------------------------------------------- drive train
# Sources of the defaults (each VERIFY on the machine; docs/model.md section 8):
_MOTOR = ("Mitsubishi HF-KP73B (750 W, with brake), MR-J3 catalogue: 1.43e-4 kg m^2 without "
          "brake + 0.20e-4 brake, VERIFY")
_AMP = ("Mitsubishi MR-J3-70A, catalogue speed frequency response 900 Hz; the torque loop is "
        "faster, so this is a lower bound, VERIFY")


def _drive_train(title: str, viscous: float, coulomb: float, whose: str) -> Section:
    """The ``drive_train`` section (``machine.drive_train`` and ``plant.drive_train``)."""
    return Section(title, {
        "rotor_inertia": _v(float, 1.63e-4, 4, unit="kg m^2", lo=0,
                            doc=f"motor rotor inertia J_rotor per slider ({_MOTOR}); reflected "
                                "to the slider as J_rotor (2 pi / lead)^2"),
        "screw_lead": _v(float, 0.01, 4, unit="m", lo=1e-4, hi=0.1,
                         doc=f"ball-screw lead per slider ({_ASSUME}: 10 mm, VERIFY)"),
        "screw_efficiency": _v(float, 0.9, 4, lo=0.1, hi=1,
                               doc="ball-screw efficiency eta: slider force = eta * motor torque "
                                   f"* 2 pi / lead ({_ASSUME}: 0.9, VERIFY)"),
        "amplifier_bandwidth_hz": _v(float, 900.0, 4, unit="Hz", lo=1,
                                     doc="torque-loop bandwidth of the amplifier, a first-order "
                                         f"lag on the force; .inf = no lag ({_AMP})"),
        "friction": Section(f"Slider friction F_v v + F_c tanh(v / v_eps) {whose}.", {
            "viscous": _v(float, viscous, 4, unit="N s/m", lo=0,
                          doc=f"viscous coefficient ({_ASSUME}, VERIFY)"),
            "coulomb": _v(float, coulomb, 4, unit="N", lo=0,
                          doc=f"Coulomb level ({_ASSUME}, VERIFY)"),
            "smoothing_speed": Key(float, 1e-3, unit="m/s", lo=0, lo_open=True,
                                   doc=f"tanh smoothing speed v_eps ({_ASSUME})"),
        }),
        "force_offset": _v(float, 0.0, 4, unit="N",
                           doc="constant force added at the slider (amplifier offset, "
                               f"unbalanced load) ({_ASSUME}: 0)"),
    })


# ----------------------------------------------------------------------------- machine
MACHINE = Section("The manipulator's model as the controller sees it (paper Sec. 5).", {
    "masses": Section("Rigid-body masses.", {
        "platform": Key(float, 8.103, unit="kg", lo=0, lo_open=True,
                        doc=f"moving platform mass m_p ({_P5})"),
        "sliders": _v(float, [11.815, 11.815, 16.401, 70.318], 4, unit="kg", lo=0,
                      doc=f"slider masses m_b1..m_b4 ({_P5})"),
        "legs": _v(float, [10.875, 10.875, 8.525], 3, unit="kg", lo=0,
                   doc=f"leg masses m_l1..m_l3 ({_P5})"),
    }),
    "platform_inertia": Key(float, 0.039046, unit="kg m^2", lo=0,
                            doc="platform inertia about the beta axis I_p = 1/2 m_p r1^2 "
                                f"({_ASSUME}: the paper gives none)"),
    "leg_lengths": _v(float, [0.269, 0.269, 0.216], 3, unit="m", lo=0, lo_open=True,
                      doc=f"leg lengths L1..L3 ({_P5})"),
    "platform_radii": _v(float, [0.09817, 0.09817, 0.140], 3, unit="m", lo=0, lo_open=True,
                         doc=f"platform joint radii r1..r3 = |P_i O'| ({_P5})"),
    "base_radii": _v(float, [0.21391, 0.21391, 0.2078], 3, unit="m", lo=0, lo_open=True,
                     doc=f"base joint radii R1..R3 = |B_i O| ({_P5})"),
    "gravity": Key(float, 9.81, unit="m/s^2", lo=0,
        doc="gravitational acceleration along -Z (paper eq. 20)"),
    "drive_train": _drive_train(
        "Servo motor, ball screw and amplifier of each slider as the controller models them "
        "(reflected inertia, efficiency and force offset in the model and feedforward, friction "
        "compensated; docs/model.md section 8).", 0.0, 0.0,
        "compensated by the feedforward (0 = none until identified)"),
})

# ----------------------------------------------------------------------------- controller
def _gain_keys(section: str) -> dict[str, Key]:
    """The keys of ``controller.<section>`` declared in the controller table (``GAINS``): a
    vector of ``size`` values, or a scalar for size 1."""
    keys = {}
    for g in (g for g in GAINS if g.section == section):
        kw = dict(unit=g.unit, lo=g.lo, hi=g.hi, lo_open=g.lo_open, hi_open=g.hi_open, doc=g.doc)
        keys[g.key] = _v(float, g.default, g.size, **kw) if g.size > 1 else Key(float, g.default,
                                                                                 **kw)
    return keys


_GAINS = Section("Controller gains, per axis [y, z, beta].", _gain_keys("gains"))

CONTROLLER = Section("The control law and its options.", {
    "type": Key(str, LAWS[0].name, choices=tuple(law.name for law in LAWS),
                doc="; ".join(f"{law.name}: {law.doc}" for law in LAWS)),   # the controller table
    "law": Key(str, "printed", choices=("printed", "reaching"),
               doc="printed: eq. (35) as printed; reaching: the form that enforces the reaching "
                   "law (33) (see docs/model.md)"),
    "sigma": Key(str, "paper", choices=("paper", "projector"),
                 doc="paper: eq. (29) as printed; projector: n n^T (corrected eq. 27)"),
    "switching": Key(str, "sgn", choices=("sgn", "sat"),
                     doc="sgn(s) as in eq. (35), or sat(s/phi) with boundary layer phi"),
    "rho_norm": Key(str, "norm2", choices=("norm2", "per_axis"),
                    doc="norm2: k_w ||rho||_2 sgn(s) as printed; per_axis: k_w |rho_i| sgn(s_i)"),
    "adaptation": Key(str, "diagonal", choices=("diagonal", "full"),
                      doc="diagonal: the paper's (I + Gamma sigma)_ii s_i; full: (I + Gamma sigma)^T s"),
    "gains": _GAINS,
    "velocity_estimator": Section("Task-space velocity from the measured pose.", {
        "kind": Key(str, "dirty", choices=("dirty", "difference", "tracker"),
                    doc="dirty: first-order filtered difference; difference: raw backward "
                        "difference; tracker: alpha-beta-gamma tracker (constant acceleration)"),
        **_gain_keys("velocity_estimator"),
    }),
    "forward_kinematics": Section("Pose from the slider encoders.", {
        "exclude_slider": Key(int, 0, choices=(0, 1, 2, 4),
                              doc="0: FK from all four sliders; n in 1, 2, 4: from the other three "
                                  "(slider 3 is the only one that sees beta, so it cannot be left out)"),
        "tolerance": Key(float, 1e-12, unit="m", lo=0, lo_open=True,
                         doc=f"convergence tolerance on the pose step ({_ASSUME})"),
        "max_iterations": Key(int, 10, lo=1, hi=1000, doc=f"Newton iteration cap ({_ASSUME})"),
    }),
})

# ----------------------------------------------------------------------------- allocation
ALLOCATION = Section("Task-space command tau -> four slider forces F (J^T F = tau).", {
    "kind": Key(str, "bounded", choices=("min_norm", "bounded"),
                doc="min_norm: F = J (J^T J)^-1 tau (eq. 24), no limits; bounded: minimum-norm F "
                    "inside [force_min, force_max] (+ preload)"),
    "force_max": _v(float, 3000.0, 4, unit="N", doc=f"upper force bound per slider ({_ASSUME})"),
    "force_min": _v(float, -3000.0, 4, unit="N", doc=f"lower force bound per slider ({_ASSUME})"),
    "preload": _v(float, 0.0, 4, unit="N",
                  doc="signed preload per slider: +p keeps F >= p, -p keeps F <= -p, 0 none"),
})

# ----------------------------------------------------------------------------- trajectory
TRAJECTORY = Section("The reference trajectory.", {
    "kind": Key(str, "circle", choices=("circle", "points", "hold", "sines"),
                doc="circle (paper Sec. 5), points (12 test points, paper Sec. 6), hold (hold the "
                    "start pose), sines (sums of sines about centre and beta: excitation)"),
    "center": _v(float, [0.0, 0.0], 2, unit="m", doc=f"circle centre (y, z) ({_P5})"),
    "radius": Key(float, 0.05, unit="m", lo=0, doc=f"circle radius ({_P5})"),
    "frequency": Key(float, 1.0, unit="Hz", lo=0, doc=f"revolutions per second ({_P5}: 2 pi t)"),
    "phase": Key(float, 0.0, unit="rad",
        doc="angle at t = 0 (the paper's circle starts at (r, 0))"),
    "beta": Key(float, 0.0, unit="rad", lo=-1.5, hi=1.5, doc=f"constant beta reference ({_P5})"),
    "points": Section("Test points on the circle (paper Sec. 6).", {
        "count": Key(int, 12, lo=1, hi=1000, doc="number of test points (12 in paper Sec. 6)"),
        "move_time": Key(float, 0.5, unit="s", lo=0, lo_open=True,
                         doc=f"time between neighbouring points ({_ASSUME})"),
        "dwell_time": Key(float, 0.5, unit="s", lo=0, doc=f"dwell at each point ({_ASSUME})"),
    }),
    "lead_in": Section("Smooth move from the start pose onto the trajectory.", {
        "enabled": Key(bool, True, doc="false reproduces the paper's raw start"),
        "max_slider_speed": Key(float, 0.2, unit="m/s", lo=0, lo_open=True,
                                doc="slider speed limit during the lead-in (paper Sec. 6)"),
        "max_slider_accel": Key(float, 100.0, unit="m/s^2", lo=0, lo_open=True,
                                doc="slider acceleration limit during the lead-in (paper Sec. 6)"),
        "min_duration": Key(float, 0.2, unit="s", lo=0, doc=f"shortest lead-in ({_ASSUME})"),
    }),
    "sines": SINES,
})

# ----------------------------------------------------------------------------- loop
LOOP = Section("The fixed-rate control loop.", {
    "rate_hz": Key(float, 2000.0, unit="Hz", lo=10, hi=20000,
        doc="control rate; the printed law needs > ~1.0 kHz, > ~2.3 kHz with a one-cycle delay "
            "(docs/model.md, sampling)"),
    "duration_s": Key(float, 5.0, unit="s", lo=0, lo_open=True,
        doc=f"run length, .inf = until stopped ({_ASSUME})"),
    "mode": Key(str, "fast", choices=("fast", "realtime"),
                doc="fast: as fast as possible on the simulated clock; realtime: wall-clock deadlines"),
    "spin_window_us": Key(float, 300.0, unit="us", lo=0, hi=10000,
                          doc="sleep until deadline - window, then spin (ur_rtde uses 300 us)"),
    "overrun": Section("Overrun policy: too many overruns in a window trips a safe stop.", {
        "max_in_window": Key(int, 20, lo=1, hi=100_000,
                             doc=f"overruns within the window that trip a safe stop ({_ASSUME})"),
        "window_cycles": Key(int, 2000, lo=1, hi=10_000_000, doc="window length in cycles"),
    }),
    "realtime": Section("Best-effort real-time setup (each step logged).", {
        "fifo_priority": Key(int, 0, lo=0, hi=99, doc="SCHED_FIFO priority; 0 = off"),
        "cpu": Key(int, -1, lo=-1, doc="CPU to pin the loop to; -1 = none"),
        "mlockall": Key(bool, False, doc="lock all memory (MCL_CURRENT | MCL_FUTURE)"),
        "timer_slack_ns": Key(int, 1, unit="ns", lo=0, doc="PR_SET_TIMERSLACK; 0 = leave as is"),
        "gc": Key(str, "disable", choices=("disable", "freeze", "none"),
                  doc="cyclic garbage collector from the real-time set-up to the end of the run "
                      "(restored on every exit path): disable = gc.collect(), gc.freeze(), "
                      "gc.disable(): no collection runs in the loop; freeze = gc.collect(), "
                      "gc.freeze() only: the collector stays enabled and collects objects made "
                      "after the freeze; none = left alone"),
    }),
    "status_interval_s": Key(float, 0.5, unit="s", lo=0, lo_open=True,
                             doc="period of the live status line"),
})

# ----------------------------------------------------------------------------- supervisor
SUPERVISOR = Section("Limits and safe stop.", {
    "force_trip": _v(float, 3500.0, 4, unit="N", lo=0, lo_open=True,
                     doc=f"trip when |F_i| exceeds this ({_ASSUME})"),
    "position_min": _v(float, [-0.13, -0.12, -0.5], 3, unit="m, m, rad",
        doc=f"pose lower limit; legs 1-2 reach |y| < 0.153 m ({_ASSUME})"),
    "position_max": _v(float, [0.13, 0.12, 0.5], 3, unit="m, m, rad",
        doc=f"pose upper limit ({_ASSUME})"),
    "velocity_max": _v(float, [1.0, 1.0, 5.0], 3, unit="m/s, m/s, rad/s", lo=0, lo_open=True,
                       doc=f"task-space speed limit ({_ASSUME})"),
    "following_error_max": _v(float, [0.01, 0.01, 0.1], 3, unit="m, m, rad", lo=0, lo_open=True,
                              doc=f"|q_d - q| limit per axis ({_ASSUME})"),
    "encoder_residual_max": Key(float, 5e-4, unit="m", lo=0, lo_open=True,
                                doc=f"redundant-encoder consistency residual limit ({_ASSUME})"),
    "margin_min": Key(float, 0.02, lo=0, hi=1,
        doc=f"minimum normalised root argument S_i / L_i^2 ({_ASSUME})"),
    "cond_max": Key(float, 200.0, lo=1, doc=f"maximum condition number of J ({_ASSUME})"),
    "stop": Section("How the forces are removed on a trip.", {
        "mode": Key(str, "zero", choices=("zero", "ramp"), doc="zero at once, or ramp to zero"),
        "ramp_time_s": Key(float, 0.02, unit="s", lo=0,
            doc=f"ramp length for mode ramp ({_ASSUME})"),
    }),
    "ignore": Key(str, [], shape=(None,), choices=tuple(STATUS_NAMES.values()),
                  doc="status names that do not trip (rtctl.model.layout.STATUS_NAMES); the trips "
                      "that guard against corrupt state (" + ", ".join(CORRUPT_STATE_NAMES)
                      + ") only with unsafe_ignore"),
    "unsafe_ignore": Key(bool, False,
                         doc="acknowledge that supervisor.ignore switches off a trip that guards "
                             "against corrupt state (set by rtctl run --unsafe-ignore; logged "
                             "and recorded)"),
    "hal_stale_max_cycles": Key(int, 3, lo=0, doc=f"consecutive stale reads tolerated ({_ASSUME})"),
})

# ----------------------------------------------------------------------------- plant
PLANT = Section("The simulated machine (its own model may differ from the controller's).", {
    "mass_scale": Key(float, 1.0, lo=0.1, hi=10, doc="multiplies every mass and inertia"),
    "payload_kg": Key(float, 0.0, unit="kg", lo=0,
                      doc="added to m_p; its inertia 1/2 m r1^2 (disc of radius r1) to I_p"),
    "inertia_scale": Key(float, 1.0, lo=0.1, hi=10, doc="multiplies I_p (after mass_scale)"),
    "leg_rotation": Key(bool, False, doc="include the legs' rotational inertia (not in the paper)"),
    "gravity": Key(float, 9.81, unit="m/s^2", lo=0, doc="plant gravity along -Z (paper eq. 20)"),
    "drive_train": _drive_train(
        "Servo motor, ball screw and amplifier of each simulated slider (may differ from "
        "machine.drive_train).", 20.0, 5.0, "of the simulated machine"),
    "disturbance": Section("Task-space disturbance tau_d = bias + amplitude sin(2 pi f t + phase).", {
        "amplitude": _v(float, [5.0, 5.0, 0.5], 3, unit="N, N, N m", lo=0,
            doc=f"sine amplitude ({_ASSUME})"),
        "frequency": _v(float, [1.0, 1.0, 2.0], 3, unit="Hz", lo=0,
            doc=f"sine frequency ({_ASSUME})"),
        "phase": _v(float, [0.0, 1.5707963267948966, 0.0], 3, unit="rad",
            doc=f"sine phase ({_ASSUME})"),
        "bias": _v(float, 0.0, 3, unit="N, N, N m", doc=f"constant part ({_ASSUME})"),
    }),
    "encoders": Section("Slider encoders.", {
        "counts_per_metre": _v(float, 13107200.0, 4, unit="1/m", lo=0,
                               doc=f"quantisation; 0 = none ({_ASSUME})"),
        "noise_counts": _v(float, 0.5, 4, lo=0,
            doc=f"noise standard deviation in counts ({_ASSUME})"),
        "seed": Key(int, 1, lo=0, doc="noise RNG seed"),
    }),
    "force_saturation": _v(float, 4000.0, 4, unit="N", lo=0, lo_open=True,
                           doc=f"actuator force saturation ({_ASSUME})"),
    "substep_hz": Key(float, 10000.0, unit="Hz", lo=10, hi=1e6,
        doc=f"integrator substep rate ({_ASSUME})"),
    "initial_pose": _v(float, 0.0, 3, unit="m, m, rad",
        doc="plant pose at t = 0 (paper Sec. 5 starts at [0.02, -0.01, 0])"),
})


# ----------------------------------------------------------------------------- hal
#: ``hal.<name>`` for every backend of the registry (:mod:`hal.registry`), from its settings
HAL = Section("Hardware backends (hal.registry).", backend_registry.settings_sections())

# ----------------------------------------------------------------------------- telemetry, gain check
TELEMETRY = Section("Recording of the per-cycle signals.", {
    "path": Key("path", "runs/latest.npz", nullable=True,
                doc="output .npz; null = no recording; with per_run, a symlink to the latest run"),
    "per_run": Key(bool, True,
                   doc="each run writes its own <dir of path>/run-<UTC time>.npz and path "
                       "links to it (an explicit --record PATH is written as given)"),
    "csv": Key(bool, False, doc="also write a CSV next to the .npz"),
    "block_cycles": Key(int, 4096, lo=16, hi=1 << 22, doc="ring-buffer block length in cycles"),
})

GAIN_CHECK = Section("Sampled-data stability check of the gains at the loop rate.", {
    "enabled": Key(bool, True, doc="refuse to run when the check fails"),
    "poses": Key(float, [[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [-0.05, 0.0, 0.0],
                         [0.0, 0.05, 0.0], [0.0, -0.05, 0.0]], shape=(None, 3),
                 unit="m, m, rad", doc="poses at which the linearised loop is checked"),
    "max_spectral_radius": Key(float, 0.999, lo=0, lo_open=True, hi=1, hi_open=True,
                               doc=f"largest allowed spectral radius of the sampled loop ({_ASSUME})"),
})

SCHEMA = Section("rtctl configuration.", {
    "machine": MACHINE,
    "controller": CONTROLLER,
    "allocation": ALLOCATION,
    "trajectory": TRAJECTORY,
    "loop": LOOP,
    "supervisor": SUPERVISOR,
    "plant": PLANT,
    "hal": HAL,
    "telemetry": TELEMETRY,
    "gain_check": GAIN_CHECK,
    "probe": PROBE,
    "commission": COMMISSION,
    "tune": TUNE,
    "identify": IDENTIFY,
})


def _stated(data, path: str) -> bool:
    """Whether the raw (unresolved) ``data`` states the dotted ``path``."""
    for part in path.split("."):
        if not (isinstance(data, dict) and part in data):
            return False
        data = data[part]
    return True


def check_screw_lead(data, cfg: dict, source: str = "<config>") -> list[ConfigError]:
    """The screw lead is stated twice, for the model (``machine.drive_train.screw_lead``) and
    for the card's force scaling (``hal.umac.drive.screw_lead_m``): when the configuration's
    data (files and overrides, before the defaults) states both, they must agree per slider.
    ``cfg`` is the resolved configuration."""
    keys = ("machine.drive_train.screw_lead", "hal.umac.drive.screw_lead_m")
    if not all(_stated(data, k) for k in keys):
        return []
    model = list(cfg["machine"]["drive_train"]["screw_lead"])
    card = list(cfg["hal"]["umac"]["drive"]["screw_lead_m"])
    if all(abs(a - b) <= 1e-12 + 1e-9 * abs(b) for a, b in zip(model, card)):
        return []
    return [ConfigError(source, keys[0], f"must equal {keys[1]} = {format_value(card)} (unit m; "
                        "the same ball screws: the model's reflected inertia and the card's "
                        "force scaling would disagree)", model)]


def check_consistency(cfg: dict, source: str = "<config>") -> list[ConfigError]:
    """Checks that involve several keys of a resolved configuration.

    Parameters
    ----------
    cfg : dict
        A configuration resolved by :func:`rtctl.config.spec.validate` against ``SCHEMA``.
    source : str
        Named in the errors.

    Returns
    -------
    list of ConfigError
    """
    errors: list[ConfigError] = []
    alloc, sup = cfg["allocation"], cfg["supervisor"]
    for i, (lo, hi, p) in enumerate(zip(alloc["force_min"], alloc["force_max"], alloc["preload"])):
        if not lo < hi:
            errors.append(ConfigError(source, f"allocation.force_min[{i}]", "must be < "
                                      f"allocation.force_max[{i}] = {hi:g} (unit N)", lo))
        elif not lo <= p <= hi:
            errors.append(ConfigError(source, f"allocation.preload[{i}]", "must be in "
                                      f"[allocation.force_min[{i}], allocation.force_max[{i}]] = "
                                      f"[{lo:g}, {hi:g}] (unit N)", p))
    ov = cfg["loop"]["overrun"]
    if ov["max_in_window"] > ov["window_cycles"]:
        errors.append(ConfigError(source, "loop.overrun.max_in_window", "must be <= "
                                  f"loop.overrun.window_cycles = {ov['window_cycles']}",
                                  ov["max_in_window"]))
    qmin, qmax = sup["position_min"], sup["position_max"]
    for i, (lo, hi) in enumerate(zip(qmin, qmax)):
        if not lo < hi:
            errors.append(ConfigError(source, f"supervisor.position_min[{i}]", "must be < "
                                      f"supervisor.position_max[{i}] = {hi:g}", lo))
    for i, x in enumerate(cfg["plant"]["initial_pose"]):
        if qmin[i] < qmax[i] and not qmin[i] <= x <= qmax[i]:
            errors.append(ConfigError(source, f"plant.initial_pose[{i}]", "must be inside the "
                                      f"supervisor position limits [{qmin[i]:g}, {qmax[i]:g}]", x))
    traj = cfg["trajectory"]
    if traj["kind"] in ("circle", "points"):
        for i, axis in enumerate("yz"):
            c, r = traj["center"][i], traj["radius"]
            if qmin[i] < qmax[i] and not (qmin[i] <= c - r and c + r <= qmax[i]):
                errors.append(ConfigError(
                    source, "trajectory.radius", f"the circle spans {axis} in [{c - r:g}, {c + r:g}]"
                    f", outside the supervisor position limits [{qmin[i]:g}, {qmax[i]:g}] (unit m)", r))
    errors += check_sines(traj, qmin, qmax, source)
    for i, name in enumerate(sup["ignore"]):
        if name in CORRUPT_STATE_NAMES and not sup["unsafe_ignore"]:
            errors.append(ConfigError(
                source, f"supervisor.ignore[{i}]", "guards against corrupt state ("
                + ", ".join(CORRUPT_STATE_NAMES) + "); ignoring it needs the explicit "
                "rtctl run --unsafe-ignore (supervisor.unsafe_ignore: true)", name))
    if alloc["kind"] == "bounded":
        for i, (lo, hi, trip) in enumerate(zip(alloc["force_min"], alloc["force_max"],
                                               sup["force_trip"])):
            if hi > trip:
                errors.append(ConfigError(source, f"allocation.force_max[{i}]", "must be <= "
                                          f"supervisor.force_trip[{i}] = {trip:g} (unit N): "
                                          "the allocation would command forces that trip", hi))
            if lo < -trip:
                errors.append(ConfigError(source, f"allocation.force_min[{i}]", "must be >= "
                                          f"-supervisor.force_trip[{i}] = {-trip:g} (unit N): "
                                          "the allocation would command forces that trip", lo))
    if sup["stop"]["mode"] == "ramp" and sup["stop"]["ramp_time_s"] <= 0:
        errors.append(ConfigError(source, "supervisor.stop.ramp_time_s", "must be > 0 when "
                                  "supervisor.stop.mode is ramp (unit s)", sup["stop"]["ramp_time_s"]))
    if cfg["plant"]["substep_hz"] < cfg["loop"]["rate_hz"]:
        errors.append(ConfigError(source, "plant.substep_hz", "must be >= loop.rate_hz = "
                                  f"{cfg['loop']['rate_hz']:g} (unit Hz)", cfg["plant"]["substep_hz"]))
    return errors
