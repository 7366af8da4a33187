"""The controller table (:mod:`rtctl.model.controllers`) against everything that lists the laws,
and the compiled dispatch (``control_law_t``, which ``rtctl.control.core._law`` calls) against
the table: every entry's code runs exactly its kernel, no other code is accepted."""

from __future__ import annotations

import inspect
import itertools
import math

import numpy as np
import pytest

from rtctl.analysis.compare import CONTROLLERS
from rtctl.analysis.tuning.space import SUPPORTED_TYPES
from rtctl.config.build import CHOICE_CODES, build_core_arrays
from rtctl.config.loader import load_default
from rtctl.config.schema import SCHEMA
from rtctl.control import laws
from rtctl.control.sliding import gains_of
from rtctl.model import controllers as T
from rtctl.model import layout as L

OPTION_VALUES = {"law_kind": (L.LAW_PRINTED, L.LAW_REACHING),
                 "sigma_kind": (L.SIGMA_PAPER, L.SIGMA_PROJECTOR),
                 "switch_kind": (L.SWITCH_SGN, L.SWITCH_SAT),
                 "rho_kind": (L.RHO_NORM2, L.RHO_PER_AXIS)}


def test_every_reader_lists_the_laws_of_the_table():
    assert SCHEMA.lookup("controller.type").choices == T.NAMES
    assert SCHEMA.lookup("controller.type").default == T.LAWS[0].name
    assert CHOICE_CODES[L.OPT_CONTROLLER] == ("controller.type",
                                              {law.name: law.code for law in T.LAWS})
    assert CONTROLLERS == T.NAMES
    assert SUPPORTED_TYPES == ("asmc", "smc")


def test_each_entry_names_real_gains_slots_and_kernel_arguments():
    gains = SCHEMA.lookup("controller.gains").entries
    assert set(T.GAIN_SLOTS) == set(gains)
    assert sorted(T.GAIN_SLOTS.values()) == list(range(0, L.GAIN_TAUHAT_MAX + 1, 3))
    for law in T.LAWS:
        assert set(law.gains) <= set(gains), law.name
        assert set(law.gain_check.zero_with_sgn) <= set(law.gains), law.name
        assert set(law.gain_check.state) <= {s.name for s in law.state}, law.name
        for slot in law.state:
            assert 0 <= slot.slot and slot.slot + slot.size <= L.CS_SIZE
        kernel = getattr(laws, law.kernel)
        assert tuple(inspect.signature(kernel.py_func).parameters) == law.args, law.name
        assert set(law.args) <= set(T.KERNEL_ARGS), law.name
        law.gain_check.label.format(type="t", law="l", sigma="s", switching="w", velocity="v")


def _inputs(rng):
    cfg = load_default()
    g = gains_of(np.asarray(build_core_arrays(cfg).params), L.OFF_GAINS)
    v = {n: tuple(rng.normal(scale=0.05, size=3)) for n in
         ("rho", "tau_hat", "qd", "qd_dot", "qd_ddot", "q", "qdot")}
    m = rng.normal(size=(3, 3))
    v["M"] = tuple((m @ m.T + 3 * np.eye(3)).ravel())
    v["C"] = tuple(rng.normal(size=9))
    v["G"] = tuple(rng.normal(scale=50.0, size=3))
    v["alpha"] = float(rng.uniform(-math.pi, math.pi))
    return g, v


def _expected(law, g, v, opts):
    """The law's kernel called with the values ``control_law_t`` gives it, by name."""
    sa, ca = math.sin(v["alpha"]), math.cos(v["alpha"])
    e = tuple(a - b for a, b in zip(v["qd"], v["q"]))
    edot = tuple(a - b for a, b in zip(v["qd_dot"], v["qdot"]))
    if any(s.name == "tau_hat" for s in law.state):     # the synchronised, adaptive law
        A = laws.coupling_matrix(g, laws.sigma_matrix(opts["sigma_kind"], sa, ca)[1])
    else:
        A = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    s = laws.sliding_surface_t(g, A, e, edot)
    w = laws.switching_term_t(g, opts["switch_kind"], opts["rho_kind"], v["rho"], s)[1]
    named = dict(v, g=g, e=e, edot=edot, A=A, s=s, w=w, **opts)
    out = getattr(laws, law.kernel)(*(named[a] for a in law.args))
    return out[1] if isinstance(out[0], (int, np.integer)) else out


@pytest.mark.parametrize("law", T.LAWS, ids=T.NAMES)
def test_the_dispatch_runs_each_entry_kernel_bit_for_bit(law):
    rng = np.random.default_rng(12 + law.code)
    for case in range(20):
        g, v = _inputs(rng)
        for kinds in itertools.product(*OPTION_VALUES.values()):
            opts = dict(zip(OPTION_VALUES, kinds))
            st, _, _, _, tau = laws.control_law_t(
                g, law.code, opts["law_kind"], opts["sigma_kind"], opts["switch_kind"],
                opts["rho_kind"], v["rho"], v["tau_hat"], v["qd"], v["qd_dot"], v["qd_ddot"],
                v["q"], v["qdot"], v["alpha"], math.sin(v["alpha"]), math.cos(v["alpha"]),
                v["M"], v["C"], v["G"])
            assert tuple(tau) == tuple(_expected(law, g, v, opts)), (law.name, case, opts)


def test_the_core_accepts_exactly_the_codes_of_the_table():
    opts = np.array(build_core_arrays(load_default()).opts)
    for code in range(-3, 12):
        opts[L.OPT_CONTROLLER] = code
        ok = laws.options_valid(opts) == L.ST_OK
        assert ok == (code in T.BY_CODE), code
    with pytest.raises(ValueError, match="not a controller code"):
        T.law_of(opts)
