"""The controller table: one entry per control law, read by everything that lists the laws.

Each :class:`Law` gives the ``controller.type`` name, the option code the compiled core
dispatches on (``opts[OPT_CONTROLLER]``, a ``CTRL_*`` of :mod:`rtctl.model.layout`), the
command kernel in :mod:`rtctl.control.laws` and the arguments it takes, the controller-state
slots the law carries from cycle to cycle, the ``controller.gains`` keys it reads, and how the
gain check linearises the loop around a hold for it (:class:`GainCheck`).

Readers: the schema's ``controller.type`` choices and description
(:mod:`rtctl.config.schema`), ``CHOICE_CODES`` (:mod:`rtctl.config.build`), the comparison's
list of controllers (:mod:`rtctl.analysis.compare`), the gain check
(:mod:`rtctl.analysis.gaincheck`), the tuner's supported types and ``rtctl run --help``.

The compiled core dispatches statically (numba): ``control_law_t`` in :mod:`rtctl.control.laws`
branches on the code. ``tests/test_controllers.py`` checks that dispatch against this table:
every entry's code is accepted and produces exactly its kernel's command, and no other code is.

This module is data only (it imports the layout, no kernel), so the configuration can read it
without compiling or importing numba. A new law is its kernel in ``laws.py`` (plus its branch
in ``control_law_t``), one :class:`Law` entry here, and its tests.
"""

from __future__ import annotations

from typing import NamedTuple

from rtctl.model import layout as L

__all__ = ["Law", "GainCheck", "StateSlot", "LAWS", "NAMES", "BY_NAME", "BY_CODE",
           "GAIN_SLOTS", "law_of", "KERNEL_ARGS"]

#: ``controller.gains`` key -> first of its three slots in the gains vector (``GAIN_*``)
GAIN_SLOTS = {
    "Gamma": L.GAIN_GAMMA, "Lambda": L.GAIN_LAMBDA, "k": L.GAIN_K, "k_w": L.GAIN_KW,
    "k_f": L.GAIN_KF, "gamma": L.GAIN_ADAPT, "phi": L.GAIN_PHI, "k_sw": L.GAIN_KSW,
    "kp": L.GAIN_KP, "kd": L.GAIN_KD, "tau_hat_max": L.GAIN_TAUHAT_MAX,
}

#: the names a command kernel's arguments are taken from (``control_law_t``'s intermediate
#: values: ``g`` the gains tuple, ``A`` the coupling matrix, ``s`` the sliding surface, ``w``
#: the adaptive switching term, ``law_kind`` / ``switch_kind`` the options)
KERNEL_ARGS = ("g", "law_kind", "switch_kind", "tau_hat", "qd_dot", "qd_ddot", "e", "edot",
               "qdot", "M", "C", "G", "A", "s", "w")


class StateSlot(NamedTuple):
    """A part of the controller state (``cstate``) a law carries between cycles."""

    name: str
    slot: int       # first index in cstate (``CS_*``)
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

#: the laws, in ``controller.type`` order (the first is the default)
LAWS = (
    Law("asmc", L.CTRL_ASMC, "asmc_command_t",
        ("g", "law_kind", "tau_hat", "qd_dot", "qd_ddot", "e", "edot", "qdot", "M", "C", "G",
         "A", "s", "w"),
        (StateSlot("rho", L.CS_RHO, 3), StateSlot("tau_hat", L.CS_TAUHAT, 3)),
        ("Gamma", "Lambda", "k", "k_w", "k_f", "gamma", "phi", "tau_hat_max"),
        GainCheck(state=("tau_hat",), label=_SLIDING),
        "the paper's synchronized adaptive SMC"),
    Law("smc", L.CTRL_SMC, "smc_command_t",
        ("g", "switch_kind", "qd_dot", "qd_ddot", "e", "edot", "M", "C", "G", "s"),
        (), ("Lambda", "k", "phi", "k_sw"),
        GainCheck(zero_with_sgn=("k_sw",), label=_SLIDING),
        "conventional SMC"),
    Law("pd_gravity", L.CTRL_PDG, "pd_gravity_command_t", ("g", "e", "edot", "G"),
        (), ("kp", "kd"), GainCheck(), "PD + gravity compensation"),
    Law("computed_torque", L.CTRL_CTPD, "computed_torque_command_t",
        ("g", "qd_ddot", "e", "edot", "qdot", "M", "C", "G"),
        (), ("kp", "kd"), GainCheck(), "computed-torque PD"),
)

NAMES = tuple(law.name for law in LAWS)
BY_NAME = {law.name: law for law in LAWS}
BY_CODE = {law.code: law for law in LAWS}
assert len(BY_NAME) == len(BY_CODE) == len(LAWS)


def law_of(opts) -> Law:
    """The entry of ``opts[OPT_CONTROLLER]``; ValueError for a code no law has."""
    code = int(opts[L.OPT_CONTROLLER])
    try:
        return BY_CODE[code]
    except KeyError:
        raise ValueError(f"opts[OPT_CONTROLLER] = {code}: not a controller code (allowed "
                         f"{', '.join(f'{law.code} {law.name}' for law in LAWS)})") from None
