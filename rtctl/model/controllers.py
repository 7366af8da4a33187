"""The controller table: one entry per control law, and the gains the laws read.

Each :class:`Law` gives the ``controller.type`` name, the option code the compiled core
dispatches on (``opts[OPT_CONTROLLER]``, a ``CTRL_*`` defined here beside its entry and
re-exported by :mod:`rtctl.model.layout`), the command kernel in :mod:`rtctl.control.laws` and
the arguments it takes, the controller-state slots the law carries from cycle to cycle, the
``controller.gains`` keys it reads, and how the gain check linearises the loop around a hold
for it (:class:`GainCheck`).

Each :class:`Gain` of :data:`GAINS` declares one block of the gains vector: its config key,
the ``sliding.Gains`` field the kernels read, its ``GAIN_*`` name, length, default, unit,
allowed range and meaning. Everything else derives from it: the ``GAIN_*`` slots and
``GAIN_SIZE`` of :mod:`rtctl.model.layout` (:func:`gain_layout`, blocks in the order of
:data:`GAINS`), the schema's keys (``controller.gains`` and the estimator's
``controller.velocity_estimator`` scalars), the build of the gains vector
(:mod:`rtctl.config.build`) and the named tuple ``rtctl.control.sliding.Gains``. A new gain is
appended at the end, so the slots of recorded parameter vectors keep their meaning.

Readers: the schema's ``controller.type`` choices and description
(:mod:`rtctl.config.schema`), ``CHOICE_CODES`` (:mod:`rtctl.config.build`), the comparison's
list of controllers (:mod:`rtctl.analysis.compare`), the gain check
(:mod:`rtctl.analysis.gaincheck`), the tuner's supported types and ``rtctl run --help``.

The compiled core dispatches statically (numba): ``control_law_t`` in :mod:`rtctl.control.laws`
branches on the code. ``tests/test_controllers.py`` checks that dispatch against this table:
every entry's code is accepted and produces exactly its kernel's command, and no other code is.

This module is data only: it imports no project module (the layout derives its gain slots
from it), so the configuration can read it without compiling or importing numba. A new law is
its kernel in ``laws.py`` (plus its branch in ``control_law_t``), one :class:`Law` entry here
(with its :class:`Gain` entries if it needs new gains), and its tests.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["Law", "GainCheck", "StateSlot", "Gain", "LAWS", "NAMES", "BY_NAME", "BY_CODE",
           "GAINS", "GAIN_SLOTS", "gain_layout", "law_of", "KERNEL_ARGS",
           "CTRL_ASMC", "CTRL_SMC", "CTRL_PDG", "CTRL_CTPD"]


class Gain(NamedTuple):
    """One block of the gains vector (``GAIN_*``) and the config key it is read from."""

    key: str                        # the key in ``controller.<section>``
    field: str                      # the ``sliding.Gains`` field the kernels read (``g.lam``)
    const: str                      # the layout name of its first slot (``GAIN_LAMBDA``)
    size: int                       # 3: per axis [y, z, beta]; 1: a scalar
    default: float | tuple          # a value for every axis, or one per axis
    unit: str = ""
    lo: float | None = None         # allowed range (inclusive unless ``*_open``)
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    doc: str = ""
    section: str = "gains"          # ``controller.gains`` or ``controller.velocity_estimator``


_P5, _ASSUME = "paper Sec. 5", "assumption"
_AXES_N, _AXES_NS = "N/m, N m/rad", "N s/m, N m s/rad"

#: the blocks of the gains vector, in slot order (append new ones: recorded vectors keep theirs)
GAINS = (
    Gain("Gamma", "gamma", "GAIN_GAMMA", 3, 0.3, lo=0, hi=1,
         doc=f"synchronisation (contour) error weight ({_P5})"),
    Gain("Lambda", "lam", "GAIN_LAMBDA", 3, 600.0, "1/s", lo=0, lo_open=True,
         doc=f"sliding-surface slope ({_P5})"),
    Gain("k", "k", "GAIN_K", 3, 400.0, _AXES_NS, lo=0, doc=f"reaching gain ({_P5})"),
    Gain("k_w", "kw", "GAIN_KW", 3, 10.0, _AXES_N, lo=0,
         doc=f"weighted-integral switching gain ({_P5})"),
    Gain("k_f", "kf", "GAIN_KF", 3, -5.0, "1/s", hi=0, hi_open=True,
         doc=f"rho leak, < 0 ({_P5})"),
    Gain("gamma", "adapt", "GAIN_ADAPT", 3, (2000.0, 2000.0, 20.0), _AXES_N, lo=0,
         doc=f"adaptation rate of tau_hat ({_ASSUME}: the paper gives none)"),
    Gain("phi", "phi", "GAIN_PHI", 3, 0.005, "m/s, rad/s", lo=0, lo_open=True,
         doc=f"boundary-layer width of sat(s/phi) ({_ASSUME})"),
    Gain("k_sw", "ksw", "GAIN_KSW", 3, (200.0, 200.0, 5.0), "N, N m", lo=0,
         doc=f"switching gain of the conventional SMC ({_ASSUME})"),
    Gain("kp", "kp", "GAIN_KP", 3, (4.0e5, 4.0e5, 2.0e3), _AXES_N, lo=0,
         doc=f"PD baselines: proportional gain ({_ASSUME})"),
    Gain("kd", "kd", "GAIN_KD", 3, (4.0e3, 4.0e3, 40.0), _AXES_NS, lo=0,
         doc=f"PD baselines: derivative gain ({_ASSUME})"),
    Gain("tau_hat_max", "tauhat_max", "GAIN_TAUHAT_MAX", 3, (500.0, 1500.0, 50.0), "N, N m",
         lo=0, doc=f"|tau_hat| clamp, anti-windup ({_ASSUME})"),
    Gain("cutoff_hz", "vel_cutoff", "GAIN_VEL_CUTOFF", 1, 400.0, "Hz", lo=0, lo_open=True,
         doc=f"dirty-derivative cutoff frequency ({_ASSUME})", section="velocity_estimator"),
    Gain("bandwidth_hz", "vel_bandwidth", "GAIN_VEL_BANDWIDTH", 1, 800.0, "Hz", lo=0,
         lo_open=True, doc="tracker bandwidth f_b: triple error pole at z = "
                           f"exp(-2 pi f_b dt) ({_ASSUME})", section="velocity_estimator"),
)


def gain_layout(gains=GAINS) -> dict[str, int]:
    """``{const: first slot}`` of the blocks ``gains`` in order, and ``GAIN_SIZE``."""
    slots, at = {}, 0
    for g in gains:
        slots[g.const] = at
        at += g.size
    slots["GAIN_SIZE"] = at
    return slots


_SLOT = gain_layout()

#: ``controller.gains`` key -> first of its three slots in the gains vector (``GAIN_*``)
GAIN_SLOTS = {g.key: _SLOT[g.const] for g in GAINS if g.section == "gains"}

#: the names a command kernel's arguments are taken from (``control_law_t``'s intermediate
#: values: ``g`` the gains tuple, ``A`` the coupling matrix, ``s`` the sliding surface, ``w``
#: the adaptive switching term, ``law_kind`` / ``switch_kind`` the options)
KERNEL_ARGS = ("g", "law_kind", "switch_kind", "tau_hat", "qd_dot", "qd_ddot", "e", "edot",
               "qdot", "M", "C", "G", "A", "s", "w")


class StateSlot(NamedTuple):
    """A part of the controller state (``cstate``) a law carries between cycles."""

    name: str
    cs: str         # the layout name of its first index in cstate (``CS_*``)
    size: int


class GainCheck(NamedTuple):
    """How :mod:`rtctl.analysis.gaincheck` linearises the loop of a law around a hold.

    Attributes
    ----------
    state : tuple of str
        Controller-state parts (names of :attr:`Law.state`) that are states of the linearised
        loop (the adaptive estimate ``tau_hat``). ``rho`` never is: it enters the command only
        through ``k_w ||rho|| sw(s)``, which has no first-order term at ``rho = 0``.
    zero_with_sgn : tuple of str
        Gains whose term has no linear part with ``controller.switching = sgn`` (a
        discontinuous term: its effect is a limit cycle, not a linear mode); the check sets them
        to zero then, and keeps them through the boundary layer with ``sat``.
    label : str
        The report's label, formatted with the ``controller`` section's ``type``, ``law``,
        ``sigma``, ``switching`` and ``velocity`` (the estimator's kind).
    """

    state: tuple[str, ...] = ()
    zero_with_sgn: tuple[str, ...] = ()
    label: str = "{type} (velocity {velocity})"


class Law(NamedTuple):
    """One control law of the table (module docstring)."""

    name: str
    code: int
    kernel: str
    args: tuple[str, ...]
    state: tuple[StateSlot, ...]
    gains: tuple[str, ...]
    gain_check: GainCheck
    doc: str


_SLIDING = "{type} ({law} law, sigma {sigma}, switching {switching}, velocity {velocity})"

CTRL_ASMC = 0        # synchronized adaptive SMC (the paper)
CTRL_SMC = 1         # conventional SMC: Gamma = 0, no adaptation, constant switching gain
CTRL_PDG = 2         # PD + gravity compensation
CTRL_CTPD = 3        # computed-torque PD

#: the laws, in ``controller.type`` order (the first is the default)
LAWS = (
    Law("asmc", CTRL_ASMC, "asmc_command_t",
        ("g", "law_kind", "tau_hat", "qd_dot", "qd_ddot", "e", "edot", "qdot", "M", "C", "G",
         "A", "s", "w"),
        (StateSlot("rho", "CS_RHO", 3), StateSlot("tau_hat", "CS_TAUHAT", 3)),
        ("Gamma", "Lambda", "k", "k_w", "k_f", "gamma", "phi", "tau_hat_max"),
        GainCheck(state=("tau_hat",), label=_SLIDING),
        "the paper's synchronized adaptive SMC"),
    Law("smc", CTRL_SMC, "smc_command_t",
        ("g", "switch_kind", "qd_dot", "qd_ddot", "e", "edot", "M", "C", "G", "s"),
        (), ("Lambda", "k", "phi", "k_sw"),
        GainCheck(zero_with_sgn=("k_sw",), label=_SLIDING),
        "conventional SMC"),
    Law("pd_gravity", CTRL_PDG, "pd_gravity_command_t", ("g", "e", "edot", "G"),
        (), ("kp", "kd"), GainCheck(), "PD + gravity compensation"),
    Law("computed_torque", CTRL_CTPD, "computed_torque_command_t",
        ("g", "qd_ddot", "e", "edot", "qdot", "M", "C", "G"),
        (), ("kp", "kd"), GainCheck(), "computed-torque PD"),
)

NAMES = tuple(law.name for law in LAWS)
BY_NAME = {law.name: law for law in LAWS}
BY_CODE = {law.code: law for law in LAWS}
assert len(BY_NAME) == len(BY_CODE) == len(LAWS)


def law_of(code) -> Law:
    """The entry of the option code ``code`` (``opts[OPT_CONTROLLER]``); ValueError for a code
    no law has."""
    code = int(code)
    try:
        return BY_CODE[code]
    except KeyError:
        raise ValueError(f"opts[OPT_CONTROLLER] = {code}: not a controller code (allowed "
                         f"{', '.join(f'{law.code} {law.name}' for law in LAWS)})") from None
