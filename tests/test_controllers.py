"""The controller table (:mod:`rtctl.model.controllers`) against everything that lists the laws,
and the compiled dispatch (``control_law_t``, which ``rtctl.control.core._law`` calls) against
the table: every entry's code runs exactly its kernel, no other code is accepted. The table's
gain declarations (``GAINS``) are the one source of the ``GAIN_*`` slots, the schema's gain
keys, the build of the gains vector and ``sliding.Gains``."""

from __future__ import annotations

import inspect
import itertools
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from rtctl.analysis.compare import CONTROLLERS
from rtctl.analysis.tuning.space import SUPPORTED_TYPES
from rtctl.config.build import CHOICE_CODES, build_core_arrays
from rtctl.config.loader import config_from_dict, load_default
from rtctl.config.schema import SCHEMA
from rtctl.control import laws
from rtctl.control.sliding import Gains, gains_of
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
            assert 0 <= getattr(L, slot.cs) and getattr(L, slot.cs) + slot.size <= L.CS_SIZE
        kernel = getattr(laws, law.kernel)
        assert tuple(inspect.signature(kernel.py_func).parameters) == law.args, law.name
        assert set(law.args) <= set(T.KERNEL_ARGS), law.name
        law.gain_check.label.format(type="t", law="l", sigma="s", switching="w", velocity="v")


#: the gains vector's blocks as recorded (tests/golden, every saved parameter vector)
RECORDED_GAIN_SLOTS = {
    "GAIN_GAMMA": 0, "GAIN_LAMBDA": 3, "GAIN_K": 6, "GAIN_KW": 9, "GAIN_KF": 12,
    "GAIN_ADAPT": 15, "GAIN_PHI": 18, "GAIN_KSW": 21, "GAIN_KP": 24, "GAIN_KD": 27,
    "GAIN_TAUHAT_MAX": 30, "GAIN_VEL_CUTOFF": 33, "GAIN_VEL_BANDWIDTH": 34,
}


def test_the_gain_slots_keep_the_recorded_layout():
    """A new gain is appended: the recorded blocks keep their slots (and GAIN_SIZE covers all)."""
    for name, slot in RECORDED_GAIN_SLOTS.items():
        assert getattr(L, name) == slot, name
    assert L.GAIN_SIZE == sum(g.size for g in T.GAINS) >= 35
    assert L.OFF_LIMITS == L.OFF_GAINS + L.GAIN_SIZE


def test_the_gain_declarations_are_the_one_source():
    decl = {g.key: g for g in T.GAINS}
    assert len(decl) == len(T.GAINS) == len({g.field for g in T.GAINS}) \
        == len({g.const for g in T.GAINS})
    # layout: exactly the declared GAIN_* names, blocks in the declarations' order, no gap
    names = {n for n in vars(L) if n.startswith("GAIN_") and n != "GAIN_SIZE"}
    assert names == {g.const for g in T.GAINS}
    at = 0
    for g in T.GAINS:
        assert getattr(L, g.const) == at, g.key
        at += g.size
    assert at == L.GAIN_SIZE and T.gain_layout() == {**{n: getattr(L, n) for n in names},
                                                     "GAIN_SIZE": L.GAIN_SIZE}
    assert T.GAIN_SLOTS == {g.key: getattr(L, g.const) for g in T.GAINS if g.section == "gains"}
    # Gains: one field per declaration, in order
    assert Gains._fields == tuple(g.field for g in T.GAINS)
    # the schema: controller.gains is exactly the declared keys; each key as declared
    assert tuple(SCHEMA.lookup("controller.gains").entries) == tuple(
        g.key for g in T.GAINS if g.section == "gains")
    for g in T.GAINS:
        key = SCHEMA.lookup(f"controller.{g.section}.{g.key}")
        default = list(g.default) if isinstance(g.default, tuple) else (
            [g.default] * g.size if g.size > 1 else g.default)
        assert (key.default, key.shape, key.unit, key.lo, key.hi, key.lo_open, key.hi_open,
                key.doc) == (default, (g.size,) if g.size > 1 else None, g.unit, g.lo, g.hi,
                             g.lo_open, g.hi_open, g.doc), g.key
    # the build: each declared key's value lands in its block, and gains_of reads it by field
    data = load_default().to_dict()
    want = {}
    for i, g in enumerate(T.GAINS):
        value = np.atleast_1d(np.asarray(g.default, dtype=float)) * (1.0 + (i + 1) / 1000.0)
        value = np.broadcast_to(value, (g.size,)) if g.size > 1 else value
        data["controller"][g.section][g.key] = value.tolist() if g.size > 1 else float(value[0])
        want[g.field] = tuple(float(v) for v in value)
    params = np.asarray(build_core_arrays(config_from_dict(data)).params)
    got = gains_of(params, L.OFF_GAINS)
    for g in T.GAINS:
        slot = L.OFF_GAINS + getattr(L, g.const)
        assert tuple(params[slot:slot + g.size]) == want[g.field], g.key
        value = getattr(got, g.field)
        assert (tuple(value) if g.size > 1 else (value,)) == want[g.field], g.field


#: run in a fresh interpreter: one declaration added to the table reaches every reader
_ADDED_GAIN = textwrap.dedent("""
    from rtctl.model import controllers as T
    T.GAINS = T.GAINS + (T.Gain("k_new", "knew", "GAIN_KNEW", 3, (1.0, 2.0, 3.0), "N/m",
                                lo=0, hi=10, doc="a new law's gain"),)
    T.CTRL_NEW = 4
    from rtctl.model import layout as L
    from rtctl.config.build import build_core_arrays
    from rtctl.config.loader import load_default
    from rtctl.config.schema import SCHEMA
    from rtctl.config.spec import ConfigErrors
    from rtctl.control.sliding import Gains, gains_of
    assert (L.GAIN_VEL_BANDWIDTH, L.GAIN_KNEW, L.GAIN_SIZE, L.CTRL_NEW) == (34, 35, 38, 4)
    assert L.OFF_LIMITS == L.OFF_GAINS + 38
    assert Gains._fields[-2:] == ("vel_bandwidth", "knew")
    key = SCHEMA.lookup("controller.gains.k_new")
    assert (key.default, key.shape, key.unit, key.hi) == ([1.0, 2.0, 3.0], (3,), "N/m", 10)
    params = build_core_arrays(load_default(["controller.gains.k_new[1]=7"])).params
    assert tuple(params[L.OFF_GAINS + 35:L.OFF_GAINS + 38]) == (1.0, 7.0, 3.0)
    assert gains_of(params, L.OFF_GAINS).knew == (1.0, 7.0, 3.0)
    # the golden replay maps its recorded parameter vectors onto the grown layout
    import sys
    import numpy as np
    sys.path.insert(0, "tests")
    from golden.record import CONFIGS, ROOT
    from rtctl.config.loader import load_config
    from test_golden import DATA, _replay_arrays
    with np.load(DATA) as data:
        g = {k: data[k] for k in ("cs_params", "cs_cstate0", "cs_p0", "cs_t0", "cs_lead",
                                  "cs_cfg")}
    built = [build_core_arrays(load_config([ROOT / p for p in c])).params for c in CONFIGS]
    for k in range(g["cs_params"].shape[0]):
        p, cs, n = _replay_arrays(g, k, built)
        assert p.shape == (L.PARAM_SIZE,) and cs.shape == (L.CS_SIZE,)
        assert tuple(p[L.OFF_GAINS + 35:L.OFF_GAINS + 38]) == (1.0, 2.0, 3.0)
    try:
        load_default(["controller.gains.k_new[2]=11"])
    except ConfigErrors as err:
        print(err.errors[0])
    else:
        raise AssertionError("k_new[2] = 11 accepted")
""")


def test_a_gain_declared_in_the_table_reaches_layout_schema_build_and_gains():
    """The table gets one more gain (and code) before anything reads it: the layout, the
    schema, its range errors, the build and ``gains_of`` all have it, and the golden replay
    maps its recorded parameters onto the grown layout (no edit of the replay per gain)."""
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, NUMBA_DISABLE_JIT="1",
               PYTHONPATH=os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")])))
    proc = subprocess.run([sys.executable, "-c", _ADDED_GAIN], cwd=root, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "--set: controller.gains.k_new[2] = 11: must be in [0, 10] " \
                                  "(unit N/m)"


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
        T.law_of(opts[L.OPT_CONTROLLER])
