"""Configuration: schema validation messages, loader, default files, the array builder, the CLI."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

import rtctl
from rtctl.model import layout as L
from rtctl.cli.main import main
from rtctl.config.build import (
    build_core_arrays, build_plant_arrays, model_from_config,
    trip_mask_from_ignore,
)
from rtctl.config.loader import (
    Config, config_from_dict, default_config_path, dump_yaml, load_config, load_default,
)
from rtctl.config.schema import SCHEMA
from rtctl.config.spec import ConfigError, ConfigErrors, Key, Section, defaults, iter_keys, validate

REPO = Path(rtctl.__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- helpers
@pytest.fixture()
def in_tmp(tmp_path, monkeypatch):
    """Run in an empty directory with a ``config/`` folder, so sources read ``config/x.yaml``."""
    (tmp_path / "config").mkdir()
    monkeypatch.chdir(tmp_path)
    return tmp_path


def write(text: str, name: str = "config/x.yaml") -> str:
    Path(name).write_text(text, encoding="utf-8")
    return name


def errors_of(text: str, overrides=()) -> list[str]:
    """The error lines produced by loading ``text`` as config/x.yaml (must fail)."""
    with pytest.raises(ConfigErrors) as info:
        load_config(write(text), overrides)
    assert isinstance(info.value, ValueError)
    return [str(e) for e in info.value.errors]


def one_error(text: str, overrides=()) -> str:
    errs = errors_of(text, overrides)
    assert len(errs) == 1, errs
    return errs[0]


# ----------------------------------------------------------------------------- messages
def test_range_error_names_file_path_value_and_bound(in_tmp):
    msg = one_error("controller:\n  gains:\n    Lambda: [600, -600, 600]\n")
    assert msg == "config/x.yaml: controller.gains.Lambda[1] = -600: must be > 0 (unit 1/s)"


def test_type_error_for_a_number(in_tmp):
    assert one_error("loop:\n  rate_hz: fast\n") == \
        "config/x.yaml: loop.rate_hz = 'fast': expected a number"


@pytest.mark.parametrize("text, expected", [
    ("loop:\n  overrun:\n    window_cycles: 2.5\n",
     "config/x.yaml: loop.overrun.window_cycles = 2.5: expected an integer"),
    ("loop:\n  realtime:\n    mlockall: 1\n",
     "config/x.yaml: loop.realtime.mlockall = 1: expected true or false"),
    ("controller:\n  type: 3\n", "config/x.yaml: controller.type = 3: expected a string"),
    ("loop:\n  rate_hz: true\n", "config/x.yaml: loop.rate_hz = true: expected a number"),
])
def test_type_errors_per_kind(in_tmp, text, expected):
    assert one_error(text) == expected


def test_closed_and_open_bounds(in_tmp):
    # closed interval [0, 1]: both ends allowed, outside rejected
    load_config(write("controller:\n  gains:\n    Gamma: [0, 1, 0.5]\n"))
    assert one_error("controller:\n  gains:\n    Gamma: [0, 1.5, 0.5]\n") == \
        "config/x.yaml: controller.gains.Gamma[1] = 1.5: must be in [0, 1]"
    # open upper bound: k_f < 0, so 0 itself is rejected
    assert one_error("controller:\n  gains:\n    k_f: [-5, 0, -5]\n") == \
        "config/x.yaml: controller.gains.k_f[1] = 0: must be < 0 (unit 1/s)"
    # open both ends (0, 1)
    assert one_error("gain_check:\n  max_spectral_radius: 1.0\n") == \
        "config/x.yaml: gain_check.max_spectral_radius = 1: must be in (0, 1)"
    assert one_error("loop:\n  rate_hz: 5\n") == \
        "config/x.yaml: loop.rate_hz = 5: must be in [10, 20000] (unit Hz)"


def test_infinity_only_where_unbounded_and_nan_never(in_tmp):
    cfg = load_config(write("loop:\n  duration_s: .inf\n"))
    assert math.isinf(cfg.loop.duration_s)
    assert one_error("loop:\n  rate_hz: .inf\n") == \
        "config/x.yaml: loop.rate_hz = inf: must be in [10, 20000] (unit Hz)"
    assert "not nan" in one_error("loop:\n  duration_s: .nan\n")


def test_choice_error_lists_choices_and_suggests(in_tmp):
    assert one_error("controller:\n  type: smcc\n") == (
        "config/x.yaml: controller.type = 'smcc': must be one of: asmc, smc, pd_gravity, "
        "computed_torque; did you mean 'smc'?")


def test_shape_errors(in_tmp):
    assert one_error("allocation:\n  force_max: [1, 2, 3]\n") == \
        "config/x.yaml: allocation.force_max = [1, 2, 3]: expected a list of 4 numbers, got 3 items"
    assert one_error("allocation:\n  force_max: 3000\n") == \
        "config/x.yaml: allocation.force_max = 3000: expected a list of 4 numbers"
    assert one_error("gain_check:\n  poses: [[0, 0, 0], [1, 2]]\n") == \
        "config/x.yaml: gain_check.poses[1] = [1, 2]: expected a list of 3 numbers, got 2 items"
    assert one_error("allocation:\n  preload: [0, x, 0, 0]\n") == \
        "config/x.yaml: allocation.preload[1] = 'x': expected a number"


def test_unknown_key_and_unknown_section(in_tmp):
    msg = one_error("controller:\n  typo: 1\n")
    assert msg.startswith("config/x.yaml: controller.typo: unknown key (allowed: type, law, sigma, ")
    assert "gains" in msg and "forward_kinematics" in msg
    msg = one_error("controler:\n  type: smc\n")
    assert msg.startswith("config/x.yaml: controler: unknown section (allowed: machine, controller,")
    assert "did you mean 'controller'?" in msg


def test_section_given_a_scalar(in_tmp):
    assert one_error("loop: 5\n").startswith(
        "config/x.yaml: loop = 5: expected a mapping of keys (allowed: rate_hz, duration_s")


def test_nullable(in_tmp):
    cfg = load_config(write("telemetry:\n  path: null\nhal:\n  sim:\n    pacing: null\n"))
    assert cfg.telemetry.path is None and cfg.hal.sim.pacing is None
    assert load_config(write("hal:\n  sim:\n    pacing: realtime\n")).hal.sim.pacing == "realtime"
    assert one_error("loop:\n  rate_hz: null\n") == \
        "config/x.yaml: loop.rate_hz = null: expected a number (null not allowed)"
    assert one_error("supervisor:\n  force_trip: [1, null, 1, 1]\n") == \
        "config/x.yaml: supervisor.force_trip[1] = null: expected a number (null not allowed)"


def test_status_names_in_ignore_are_validated(in_tmp):
    cfg = load_config(write("supervisor:\n  ignore: [near_singular, following_error]\n"))
    assert cfg.supervisor.ignore == ("near_singular", "following_error")
    msg = one_error("supervisor:\n  ignore: [near_singular, folowing_error]\n")
    assert msg.startswith("config/x.yaml: supervisor.ignore[1] = 'folowing_error': must be one of: ")
    assert "did you mean 'following_error'?" in msg


def test_every_error_is_collected(in_tmp):
    errs = errors_of("loop:\n  rate_hz: fast\n  mode: slow\ncontroller:\n  typo: 1\n"
                     "  gains:\n    Lambda: [-1, -2, 3]\nnope: {}\n")
    assert len(errs) == 6
    paths = [e.split(": ")[1].split(" = ")[0] for e in errs]
    assert set(paths) == {"loop.rate_hz", "loop.mode", "controller.typo",
                          "controller.gains.Lambda[0]", "controller.gains.Lambda[1]", "nope"}
    text = str(ConfigErrors([ConfigError("f.yaml", "a.b", "bad", 1)] * 2))
    assert text.splitlines() == ["2 configuration errors:", "  f.yaml: a.b = 1: bad",
                                 "  f.yaml: a.b = 1: bad"]


def test_bad_yaml_syntax_reports_line_and_column(in_tmp):
    msg = one_error("loop:\n  rate_hz: [1, 2\n  mode: fast\n")
    assert msg.startswith("config/x.yaml: line 3, column ") and "invalid YAML" in msg


def test_duplicate_key_is_an_error(in_tmp):
    msg = one_error("loop:\n  rate_hz: 1000\n  rate_hz: 2000\n")
    assert msg.startswith("config/x.yaml: line 3, column 3: invalid YAML: duplicate key 'rate_hz'")


def test_missing_file(in_tmp):
    with pytest.raises(ConfigErrors) as info:
        load_config("config/none.yaml")
    assert [str(e) for e in info.value.errors] == ["config/none.yaml: file not found"]


def test_top_level_not_a_mapping(in_tmp):
    assert one_error("- 1\n- 2\n").startswith("config/x.yaml = [1, 2]: expected a mapping of sections")


def test_yaml12_floats_without_a_dot(in_tmp):
    cfg = load_config(write("controller:\n  forward_kinematics:\n    tolerance: 1e-9\n"))
    assert cfg.controller.forward_kinematics.tolerance == 1e-9


# ----------------------------------------------------------------------------- overlays
def test_overlays_compose_left_to_right_and_lists_replace_whole(in_tmp):
    base = write("loop:\n  rate_hz: 1000\n  duration_s: 2\ncontroller:\n  type: smc\n"
                 "  gains:\n    Lambda: [10, 20, 30]\n", "config/base.yaml")
    first = write("loop:\n  rate_hz: 500\n", "config/a.yaml")
    second = write("loop:\n  rate_hz: 250\ncontroller:\n  gains:\n    Lambda: [1, 2, 3]\n",
                   "config/b.yaml")
    cfg = load_config([base, first, second], ["loop.duration_s=3"])
    assert cfg.loop.rate_hz == 250.0                   # the last file wins
    assert cfg.loop.duration_s == 3.0                  # --set goes on after every file
    assert cfg.controller.type == "smc"                # the base's keys the overlays leave alone
    assert tuple(cfg.controller.gains.Lambda) == (1.0, 2.0, 3.0)
    assert cfg.source == "config/base.yaml+config/a.yaml+config/b.yaml"
    assert load_config([base]).to_dict() == load_config(base).to_dict()
    assert load_config([base, write("", "config/empty.yaml")]).to_dict() == load_config(base).to_dict()


def test_an_overlay_error_names_the_overlay_that_set_the_key(in_tmp):
    base = write("loop:\n  rate_hz: 1000\n", "config/base.yaml")
    bad = write("loop:\n  rate_hz: -5\ncontroller:\n  typo: 1\n", "config/over.yaml")
    with pytest.raises(ConfigErrors) as info:
        load_config([base, bad])
    text = [str(e) for e in info.value.errors]
    assert any(t.startswith("config/over.yaml: loop.rate_hz = -5") for t in text), text
    assert "config/over.yaml: controller.typo: unknown key" in "\n".join(text)
    with pytest.raises(ConfigErrors) as info:                   # a base error stays the base's
        load_config([write("loop:\n  rate_hz: -5\n", "config/bad_base.yaml"),
                     write("controller:\n  type: smc\n", "config/fine.yaml")])
    assert str(info.value.errors[0]).startswith("config/bad_base.yaml: loop.rate_hz = -5")
    with pytest.raises(ConfigErrors) as info:
        load_config([base, "config/none.yaml"])
    assert [str(e) for e in info.value.errors] == ["config/none.yaml: file not found"]


def test_write_overlay_round_trips_and_refuses_what_the_loader_would(in_tmp):
    from rtctl.config.loader import write_overlay
    base = write("controller:\n  type: smc\n", "config/base.yaml")
    path = write_overlay("runs/over.yaml", {"loop": {"rate_hz": 333.0}},
                         header="written by a test\nVERIFY nothing")
    text = path.read_text(encoding="utf-8")
    assert text.startswith("# written by a test\n# VERIFY nothing\n")
    cfg = load_config([base, path])
    assert cfg.loop.rate_hz == 333.0 and cfg.controller.type == "smc"
    with pytest.raises(ConfigErrors, match=r"loop.rate_hz = -1"):
        write_overlay("runs/bad.yaml", {"loop": {"rate_hz": -1}})
    assert not Path("runs/bad.yaml").exists() and not Path("runs/.bad.yaml.tmp").exists()


def test_cli_config_option_composes_overlays(in_tmp, capsys):
    base = str(REPO / "config" / "disturbed.yaml")
    over = write("controller:\n  type: smc\n", "config/over.yaml")
    assert main(["check-config", base, over, "--set", "loop.duration_s=1.5"]) == 0
    data = yaml.safe_load(capsys.readouterr().out)
    assert data["controller"]["type"] == "smc" and data["plant"]["mass_scale"] == 1.2
    assert data["loop"]["duration_s"] == 1.5
    from rtctl.cli import add_config_option, config_from_args
    import argparse
    parser = argparse.ArgumentParser()
    add_config_option(parser)
    cfg = config_from_args(parser.parse_args(["--config", base, "--config", over]))
    assert cfg.controller.type == "smc" and cfg.plant.mass_scale == 1.2
    assert config_from_args(parser.parse_args([])).to_dict() == load_default().to_dict()


# ----------------------------------------------------------------------------- overrides
def test_overrides_are_applied_and_typed(in_tmp):
    cfg = load_config(write("loop:\n  rate_hz: 1000\n"),
                      ["loop.rate_hz=4e3", "controller.type=smc", "controller.gains.Lambda[2]=50",
                       "telemetry.path=null", "supervisor.ignore=[near_singular]"])
    assert cfg.loop.rate_hz == 4000.0
    assert cfg.controller.type == "smc"
    assert cfg.controller.gains.Lambda == (600.0, 600.0, 50.0)
    assert cfg.telemetry.path is None
    assert cfg.supervisor.ignore == ("near_singular",)


def test_override_errors_name_the_override(in_tmp):
    errs = errors_of("loop:\n  rate_hz: 1000\n", ["controller.gains.Lambda[1]=-600",
                                                  "loop.rate_hz=fast"])
    assert sorted(errs) == sorted([
        "--set: controller.gains.Lambda[1] = -600: must be > 0 (unit 1/s)",
        "--set: loop.rate_hz = 'fast': expected a number"])


@pytest.mark.parametrize("bad", ["controller.type", "=smc", "controller..type=smc",
                                 "controller.gains[0].Lambda=1", "controller.ty pe=smc"])
def test_bad_override_syntax(in_tmp, bad):
    msg = one_error("", [bad])
    assert msg == f"--set: {bad}: expected dotted.key=value " \
        "(e.g. controller.type=smc or controller.gains.Lambda[1]=500)"


def test_override_unknown_key_and_bad_index(in_tmp):
    assert one_error("", ["loop.typo=1"]).startswith("--set: loop.typo: unknown key (allowed: ")
    assert one_error("", ["controller.gains.Lambda[3]=1"]) == \
        "--set: controller.gains.Lambda[3]: index out of range (0..2)"
    assert one_error("", ["loop.rate_hz[0]=1"]).startswith("--set: loop.rate_hz: not a list")
    assert one_error("", ["loop.rate_hz.x=1"]).startswith("--set: loop.rate_hz: not a section")
    assert "invalid YAML" in one_error("", ["loop.rate_hz=[1"])


# ----------------------------------------------------------------------------- cross-key checks
def test_consistency_checks(in_tmp):
    assert one_error("allocation:\n  force_min: [-3000, 3000, -3000, -3000]\n") == (
        "config/x.yaml: allocation.force_min[1] = 3000: must be < allocation.force_max[1] = 3000"
        " (unit N)")
    assert one_error("allocation:\n  preload: [0, 0, 4000, 0]\n").startswith(
        "config/x.yaml: allocation.preload[2] = 4000: must be in [allocation.force_min[2], ")
    assert one_error("plant:\n  initial_pose: [0.2, 0, 0]\n").startswith(
        "config/x.yaml: plant.initial_pose[0] = 0.2: must be inside the supervisor position limits")
    assert one_error("trajectory:\n  radius: 0.125\n").startswith(
        "config/x.yaml: trajectory.radius = 0.125: the circle spans z in [-0.125, 0.125]")
    assert one_error("plant:\n  substep_hz: 1000\n") == \
        "config/x.yaml: plant.substep_hz = 1000: must be >= loop.rate_hz = 2000 (unit Hz)"


# ----------------------------------------------------------------------------- every key, provoked
def _outside(key: Key):
    """A value just outside the key's range (None if unbounded)."""
    if key.lo is not None:
        return key.lo if key.lo_open else key.lo - 1
    if key.hi is not None:
        return key.hi if key.hi_open else key.hi + 1
    return None


def _nest(dotted: str, value) -> dict:
    out: dict = {}
    node = out
    parts = dotted.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value
    return out


@pytest.mark.parametrize("dotted, key", [(p, k) for p, k in iter_keys(SCHEMA)
                                         if k.kind in (float, int)])
def test_every_numeric_key_rejects_out_of_range_and_wrong_type(dotted, key):
    bad = _outside(key)
    if bad is not None:
        if key.shape == (None, 3):
            value, where = [[bad, 0, 0]], f"{dotted}[0][0]"
        elif key.shape is not None and len(key.shape) == 2:      # a fixed matrix
            rows = [list(r) for r in key.default]
            value, where = [[bad] + rows[0][1:]] + rows[1:], f"{dotted}[0][0]"
        elif key.shape is not None:
            value, where = [bad] + list(key.default[1:]), f"{dotted}[0]"
        else:
            value, where = bad, dotted
        _, errs = validate(SCHEMA, _nest(dotted, value), source="f.yaml")
        assert [e.path for e in errs] == [where]
        assert str(errs[0]).startswith(f"f.yaml: {where} = ") and "must be" in str(errs[0])
    _, errs = validate(SCHEMA, _nest(dotted, "text"), source="f.yaml")
    assert [e.path for e in errs] == [dotted] and "expected" in errs[0].message


def test_every_choice_key_rejects_an_unknown_choice():
    def shaped(key, item):
        if key.shape is None:
            return item
        return [item] + list(key.default[1:]) if key.shape[0] is not None else [item]

    for dotted, key in iter_keys(SCHEMA):
        if key.choices is None:
            continue
        bad = "zzz" if key.kind is str else max(key.choices) + 1000
        _, errs = validate(SCHEMA, _nest(dotted, shaped(key, bad)), source="f.yaml")
        assert len(errs) == 1, errs
        assert "must be one of: " + ", ".join(map(str, key.choices)) in errs[0].message
        for choice in key.choices:  # and accepts each allowed one
            assert validate(SCHEMA, _nest(dotted, shaped(key, choice)))[1] == []


# ----------------------------------------------------------------------------- spec declarations
def test_key_declaration_is_checked():
    with pytest.raises(ValueError, match="default"):
        Key(float, -1.0, lo=0)
    with pytest.raises(ValueError, match="kind"):
        Key(list, [])
    with pytest.raises(ValueError, match="shape"):
        Key(float, [1.0], shape=(0,))
    with pytest.raises(ValueError, match="Key or a Section"):
        Section("x", {"a": 1})
    sec = Section("s", {"a": Key(float, 1.0, unit="m", lo=0), "b": Section("t", {})})
    resolved, errs = validate(sec, {"a": 2, "b": {"c": 1}}, "hal.umac", source="u.yaml")
    assert resolved == {"a": 2.0, "b": {}}
    assert [str(e) for e in errs] == ["u.yaml: hal.umac.b.c: unknown key (allowed: none)"]


# ----------------------------------------------------------------------------- defaults and files
def test_defaults_are_the_papers_machine():
    d = defaults(SCHEMA)
    assert config_from_dict({}).to_dict() == d
    m = d["machine"]
    assert m["masses"]["platform"] == 8.103
    assert m["masses"]["sliders"] == [11.815, 11.815, 16.401, 70.318]
    assert m["masses"]["legs"] == [10.875, 10.875, 8.525]
    assert m["platform_inertia"] == pytest.approx(0.5 * 8.103 * 0.09817 ** 2, rel=1e-4)
    assert (m["leg_lengths"], m["platform_radii"], m["base_radii"]) == (
        [0.269, 0.269, 0.216], [0.09817, 0.09817, 0.140], [0.21391, 0.21391, 0.2078])
    g = d["controller"]["gains"]
    assert (g["Gamma"], g["Lambda"], g["k"], g["k_w"], g["k_f"]) == (
        [0.3] * 3, [600.0] * 3, [400.0] * 3, [10.0] * 3, [-5.0] * 3)
    assert d["loop"]["rate_hz"] == 2000 and d["loop"]["mode"] == "fast"
    assert d["allocation"]["kind"] == "bounded" and d["hal"]["sim"]["pacing"] is None
    assert d["gain_check"]["poses"][1] == [0.05, 0.0, 0.0]


def _leaves(data: dict, prefix: str = ""):
    for k, v in data.items():
        p = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            yield from _leaves(v, p)
        else:
            yield p, v


DEFAULT_YAML_DIFFERS = {  # keys where config/default.yaml deliberately leaves the schema default
    "plant.drive_train.friction.viscous": [0.0] * 4,
    "plant.drive_train.friction.coulomb": [0.0] * 4,
    "plant.disturbance.amplitude": [0.0] * 3,
}


def test_default_yaml_states_every_key_with_a_comment_and_equals_the_schema():
    path = default_config_path()
    assert path == REPO / "config" / "default.yaml"
    text = path.read_text()
    raw = yaml.safe_load(text.replace("1e-12", "1.0e-12"))
    schema_paths = {p for p, _ in iter_keys(SCHEMA) if not p.startswith("hal.umac.")}
    stated = {p for p, _ in _leaves(raw) if p != "hal.umac"}
    assert stated == schema_paths
    lines = text.splitlines()
    for i, line in enumerate(lines):  # every key line has a comment, on it or just above it
        if line.strip() and not line.lstrip().startswith(("#", "-")):
            assert "#" in line or lines[i - 1].lstrip().startswith("#"), line
    cfg = load_default()
    resolved, expected = dict(_leaves(cfg.to_dict())), dict(_leaves(defaults(SCHEMA)))
    for p, v in expected.items():
        assert resolved[p] == DEFAULT_YAML_DIFFERS.get(p, v), p


def test_paper_raw_start_yaml():
    c = load_config(REPO / "config" / "paper_raw_start.yaml")
    assert c.trajectory.lead_in.enabled is False
    assert c.plant.initial_pose == (0.02, -0.01, 0.0)
    assert c.allocation.kind == "min_norm"
    assert c.plant.disturbance.amplitude == (0, 0, 0) and c.plant.disturbance.bias == (0, 0, 0)
    assert c.plant.drive_train.friction.viscous == (0,) * 4 and c.plant.drive_train.friction.coulomb == (0,) * 4
    assert c.plant.encoders.noise_counts == (0,) * 4
    assert c.supervisor.force_trip == (1e6,) * 4
    assert c.supervisor.following_error_max == (0.1,) * 3
    assert c.controller.gains.Lambda == (600,) * 3 and c.trajectory.radius == 0.05


def test_disturbed_yaml():
    c = load_config(REPO / "config" / "disturbed.yaml")
    assert c.plant.mass_scale == 1.2
    assert c.plant.disturbance.amplitude == (5, 5, 0.5)
    assert c.plant.disturbance.frequency == (1, 1, 2)
    assert c.plant.disturbance.phase == (0, math.pi / 2, 0)
    assert c.plant.drive_train.friction.viscous == (20,) * 4 and c.plant.drive_train.friction.coulomb == (5,) * 4
    assert c.machine.masses.platform == 8.103  # the controller keeps the nominal model


def test_hal_umac_section_comes_from_the_backend_if_present():
    try:
        from hal.umac.settings import UMAC_SECTION
    except ImportError:
        assert SCHEMA.lookup("hal.umac").entries == {}
        assert validate(SCHEMA, {"hal": {"umac": {"host": "x"}}})[1][0].path == "hal.umac.host"
    else:
        assert SCHEMA.lookup("hal.umac") is UMAC_SECTION


# ----------------------------------------------------------------------------- Config object
def test_no_key_is_shadowed_by_a_config_attribute():
    reserved = {n for n in dir(Config) if not n.startswith("_")}
    names = {p.rsplit(".", 1)[-1] for p, _ in iter_keys(SCHEMA)}
    sections = set()
    stack = [SCHEMA]
    while stack:
        sec = stack.pop()
        for n, e in sec.entries.items():
            if isinstance(e, Section):
                sections.add(n)
                stack.append(e)
    assert not (names | sections) & reserved


def test_config_is_read_only_and_round_trips(default_config):
    c = default_config
    assert c.loop.rate_hz == c["loop"]["rate_hz"] == c.lookup("loop.rate_hz")
    assert isinstance(c.controller.gains.Lambda, tuple)
    with pytest.raises(AttributeError):
        c.loop.rate_hz = 1.0
    with pytest.raises(TypeError):
        c["loop"]["rate_hz"] = 1.0  # type: ignore[index]
    with pytest.raises(AttributeError, match="loop has no key 'rate'"):
        _ = c.loop.rate
    d = c.to_dict()
    d["loop"]["rate_hz"] = 1.0
    assert c.loop.rate_hz == 2000.0
    assert c.source == str(default_config_path())
    again = config_from_dict(yaml.safe_load(dump_yaml(c)))
    assert again.to_dict() == c.to_dict()


# ----------------------------------------------------------------------------- builder
def _distinct_config():
    """A valid configuration in which every numeric slot holds a distinct value."""
    rng = np.random.default_rng(7)
    u = iter(rng.permutation(np.arange(1, 400)) / 1000.0)  # distinct values in (0, 0.4)
    v = lambda n: [float(next(u)) for _ in range(n)]  # noqa: E731
    data = {
        "machine": {"masses": {"platform": 8 + next(u), "sliders": v(4), "legs": v(3)},
                    "platform_inertia": next(u), "leg_lengths": [0.27 + x for x in v(3)],
                    "platform_radii": v(3), "base_radii": v(3), "gravity": 9 + next(u),
                    "drive_train": {"rotor_inertia": [x * 1e-3 for x in v(4)],
                                    "screw_lead": [0.005 + x / 100 for x in v(4)],
                                    "screw_efficiency": [0.6 + x for x in v(4)],
                                    "amplifier_bandwidth_hz": [500 + x for x in v(4)],
                                    "friction": {"viscous": v(4), "coulomb": v(4),
                                                 "smoothing_speed": next(u)},
                                    "force_offset": [-x for x in v(4)]}},
        "controller": {
            "type": "computed_torque", "law": "reaching", "sigma": "projector",
            "switching": "sat", "rho_norm": "per_axis", "adaptation": "full",
            "gains": {"Gamma": v(3), "Lambda": v(3), "k": v(3), "k_w": v(3),
                      "k_f": [-x for x in v(3)], "gamma": v(3), "phi": v(3), "k_sw": v(3),
                      "kp": v(3), "kd": v(3), "tau_hat_max": v(3)},
            "velocity_estimator": {"kind": "difference", "cutoff_hz": 100 + next(u),
                                   "bandwidth_hz": 500 + next(u)},
            "forward_kinematics": {"exclude_slider": 2, "tolerance": next(u) * 1e-9,
                                   "max_iterations": 17}},
        "allocation": {"kind": "min_norm", "force_max": [1000 + x for x in v(4)],
                       "force_min": [-1000 - x for x in v(4)], "preload": v(4)},
        "trajectory": {"kind": "points", "center": [0.01 + next(u) / 100, 0.02],
                       "radius": next(u) / 10, "frequency": next(u), "phase": next(u),
                       "beta": next(u), "points": {"count": 7, "move_time": next(u),
                                                   "dwell_time": next(u)},
                       "lead_in": {"enabled": True, "min_duration": next(u)},
                       "sines": {"duration": 5 + next(u), "ramp": next(u),
                                 "amplitude": [v(3), v(3), v(3)],
                                 "frequency": [v(3), v(3), v(3)], "phase": [v(3), v(3), v(3)]}},
        "loop": {"rate_hz": 1234.0},
        "supervisor": {"force_trip": [4000 + x for x in v(4)],
                       "position_min": [-0.1 - x for x in v(3)],
                       "position_max": [0.1 + x for x in v(3)], "velocity_max": v(3),
                       "following_error_max": v(3), "encoder_residual_max": next(u),
                       "margin_min": next(u), "cond_max": 100 + next(u),
                       "ignore": ["near_singular", "force_saturated"]},
        "plant": {"mass_scale": 1.3, "payload_kg": 2.5, "inertia_scale": 1.1,
                  "leg_rotation": True, "gravity": 9.7,
                  "drive_train": {"rotor_inertia": [x * 1e-3 for x in v(4)],
                                  "screw_lead": [0.005 + x / 100 for x in v(4)],
                                  "screw_efficiency": [0.6 + x for x in v(4)],
                                  "amplifier_bandwidth_hz": [500 + x for x in v(4)],
                                  "friction": {"viscous": v(4), "coulomb": v(4),
                                               "smoothing_speed": next(u)},
                                  "force_offset": v(4)},
                  "disturbance": {"amplitude": v(3), "frequency": v(3), "phase": v(3),
                                  "bias": v(3)},
                  "encoders": {"counts_per_metre": [1e6 + x for x in v(4)],
                               "noise_counts": v(4), "seed": 42},
                  "force_saturation": [5000 + x for x in v(4)], "substep_hz": 8000.0,
                  "initial_pose": [0.01, -0.01, 0.02]},
    }
    return data, config_from_dict(data)


# (layout slot, count, dotted path into the *raw data* above): an independent map of the layout
CORE_SLOTS = [
    (L.OFF_MODEL + L.MODEL_MP, 1, "machine.masses.platform"),
    (L.OFF_MODEL + L.MODEL_MB1, 4, "machine.masses.sliders"),
    (L.OFF_MODEL + L.MODEL_ML1, 3, "machine.masses.legs"),
    (L.OFF_MODEL + L.MODEL_IP, 1, "machine.platform_inertia"),
    (L.OFF_MODEL + L.MODEL_L1, 3, "machine.leg_lengths"),
    (L.OFF_MODEL + L.MODEL_RP1, 3, "machine.platform_radii"),
    (L.OFF_MODEL + L.MODEL_RB1, 3, "machine.base_radii"),
    (L.OFF_MODEL + L.MODEL_G, 1, "machine.gravity"),
    (L.OFF_GAINS + L.GAIN_GAMMA, 3, "controller.gains.Gamma"),
    (L.OFF_GAINS + L.GAIN_LAMBDA, 3, "controller.gains.Lambda"),
    (L.OFF_GAINS + L.GAIN_K, 3, "controller.gains.k"),
    (L.OFF_GAINS + L.GAIN_KW, 3, "controller.gains.k_w"),
    (L.OFF_GAINS + L.GAIN_KF, 3, "controller.gains.k_f"),
    (L.OFF_GAINS + L.GAIN_ADAPT, 3, "controller.gains.gamma"),
    (L.OFF_GAINS + L.GAIN_PHI, 3, "controller.gains.phi"),
    (L.OFF_GAINS + L.GAIN_KSW, 3, "controller.gains.k_sw"),
    (L.OFF_GAINS + L.GAIN_KP, 3, "controller.gains.kp"),
    (L.OFF_GAINS + L.GAIN_KD, 3, "controller.gains.kd"),
    (L.OFF_GAINS + L.GAIN_TAUHAT_MAX, 3, "controller.gains.tau_hat_max"),
    (L.OFF_GAINS + L.GAIN_VEL_CUTOFF, 1, "controller.velocity_estimator.cutoff_hz"),
    (L.OFF_GAINS + L.GAIN_VEL_BANDWIDTH, 1, "controller.velocity_estimator.bandwidth_hz"),
    (L.OFF_LIMITS + L.LIM_FMAX, 4, "allocation.force_max"),
    (L.OFF_LIMITS + L.LIM_FMIN, 4, "allocation.force_min"),
    (L.OFF_LIMITS + L.LIM_PRELOAD, 4, "allocation.preload"),
    (L.OFF_LIMITS + L.LIM_FTRIP, 4, "supervisor.force_trip"),
    (L.OFF_LIMITS + L.LIM_QMIN, 3, "supervisor.position_min"),
    (L.OFF_LIMITS + L.LIM_QMAX, 3, "supervisor.position_max"),
    (L.OFF_LIMITS + L.LIM_VMAX, 3, "supervisor.velocity_max"),
    (L.OFF_LIMITS + L.LIM_FE_MAX, 3, "supervisor.following_error_max"),
    (L.OFF_LIMITS + L.LIM_ENC_RES, 1, "supervisor.encoder_residual_max"),
    (L.OFF_LIMITS + L.LIM_MARGIN_MIN, 1, "supervisor.margin_min"),
    (L.OFF_LIMITS + L.LIM_COND_MAX, 1, "supervisor.cond_max"),
    (L.OFF_LIMITS + L.LIM_FK_TOL, 1, "controller.forward_kinematics.tolerance"),
    (L.OFF_LIMITS + L.LIM_FK_ITER, 1, "controller.forward_kinematics.max_iterations"),
    (L.OFF_TRAJ + L.TRAJ_CENTER, 2, "trajectory.center"),
    (L.OFF_TRAJ + L.TRAJ_RADIUS, 1, "trajectory.radius"),
    (L.OFF_TRAJ + L.TRAJ_FREQ, 1, "trajectory.frequency"),
    (L.OFF_TRAJ + L.TRAJ_PHASE, 1, "trajectory.phase"),
    (L.OFF_TRAJ + L.TRAJ_BETA, 1, "trajectory.beta"),
    (L.OFF_TRAJ + L.TRAJ_NPOINTS, 1, "trajectory.points.count"),
    (L.OFF_TRAJ + L.TRAJ_MOVE_T, 1, "trajectory.points.move_time"),
    (L.OFF_TRAJ + L.TRAJ_DWELL_T, 1, "trajectory.points.dwell_time"),
    (L.OFF_TRAJ + L.TRAJ_LEAD_MIN, 1, "trajectory.lead_in.min_duration"),
    (L.OFF_TRAJ + L.TRAJ_SINES_T, 1, "trajectory.sines.duration"),
    (L.OFF_TRAJ + L.TRAJ_SINES_RAMP, 1, "trajectory.sines.ramp"),
    (L.OFF_TRAJ + L.TRAJ_SINES_AMP, 9, "trajectory.sines.amplitude"),
    (L.OFF_TRAJ + L.TRAJ_SINES_FREQ, 9, "trajectory.sines.frequency"),
    (L.OFF_TRAJ + L.TRAJ_SINES_PHASE, 9, "trajectory.sines.phase"),
    (L.OFF_DRIVE + L.DRV_VISC, 4, "machine.drive_train.friction.viscous"),
    (L.OFF_DRIVE + L.DRV_COUL, 4, "machine.drive_train.friction.coulomb"),
    (L.OFF_DRIVE + L.DRV_VEPS, 1, "machine.drive_train.friction.smoothing_speed"),
    (L.OFF_DRIVE + L.DRV_ETA, 4, "machine.drive_train.screw_efficiency"),
    (L.OFF_DRIVE + L.DRV_FOFF, 4, "machine.drive_train.force_offset"),
    (L.OFF_DRIVE + L.DRV_AMP_BW, 4, "machine.drive_train.amplifier_bandwidth_hz"),
]
def _reflected(dt: dict) -> np.ndarray:
    """m_r = J (2 pi / lead)^2 [kg] of a raw drive_train section (docs/model.md section 8)."""
    return np.array(dt["rotor_inertia"]) * (2 * np.pi / np.array(dt["screw_lead"])) ** 2


def _get(data: dict, dotted: str):
    for p in dotted.split("."):
        data = data[p]
    return data


@pytest.fixture(scope="module")
def distinct():
    data, cfg = _distinct_config()
    return data, cfg, build_core_arrays(cfg), build_plant_arrays(cfg)


def test_core_params_every_slot(distinct):
    data, cfg, core, _ = distinct
    assert core.params.shape == (L.PARAM_SIZE,) and core.params.dtype == np.float64
    covered = set()
    for slot, n, dotted in CORE_SLOTS:
        expected = np.atleast_1d(np.asarray(_get(data, dotted), dtype=float)).ravel()
        np.testing.assert_array_equal(core.params[slot:slot + n], expected, err_msg=dotted)
        covered.update(range(slot, slot + n))
    # the model's rotors are derived, not copied: J (2 pi / lead)^2 of machine.drive_train
    mr = slice(L.OFF_MODEL + L.MODEL_MR1, L.OFF_MODEL + L.MODEL_MR4 + 1)
    np.testing.assert_allclose(core.params[mr], _reflected(data["machine"]["drive_train"]),
                               rtol=1e-15)
    covered.update(range(mr.start, mr.stop))
    rest = sorted(set(range(L.PARAM_SIZE)) - covered)
    assert rest == [L.OFF_MODEL + L.MODEL_LEG_ROT]     # every other slot is configured
    assert np.all(core.params[rest] == 0.0)
    np.testing.assert_array_equal(core.model, core.params[:L.MODEL_SIZE])
    np.testing.assert_array_equal(core.traj, core.params[L.OFF_TRAJ:L.OFF_TRAJ + L.TRAJ_SIZE])


def test_core_opts_trip_mask_and_rate(distinct):
    _, _, core, _ = distinct
    assert core.opts.dtype == np.int64 and core.opts.shape == (L.OPT_SIZE,)
    assert list(core.opts) == [
        L.CTRL_CTPD, L.LAW_REACHING, L.SIGMA_PROJECTOR, L.SWITCH_SAT, L.RHO_PER_AXIS,
        L.ALLOC_MIN_NORM, L.TRAJ_KIND_POINTS, 2, L.VEL_DIFF, L.ADAPT_FULL]
    assert core.trip_mask == L.ST_TRIP_DEFAULT & ~L.ST_NEAR_SINGULAR
    assert core.rate_hz == 1234.0 and core.dt == pytest.approx(1 / 1234.0, rel=1e-15)


def test_default_opts(default_arrays):
    assert list(default_arrays.opts) == [L.CTRL_ASMC, L.LAW_PRINTED, L.SIGMA_PAPER, L.SWITCH_SGN,
                                         L.RHO_NORM2, L.ALLOC_BOUNDED, L.TRAJ_KIND_CIRCLE, 0,
                                         L.VEL_DIRTY, L.ADAPT_DIAG]
    assert default_arrays.trip_mask == L.ST_TRIP_DEFAULT and default_arrays.dt == 5e-4


@pytest.mark.parametrize("dotted, codes", [
    ("controller.type", {"asmc": L.CTRL_ASMC, "smc": L.CTRL_SMC, "pd_gravity": L.CTRL_PDG,
                         "computed_torque": L.CTRL_CTPD}),
    ("trajectory.kind", {"circle": L.TRAJ_KIND_CIRCLE, "points": L.TRAJ_KIND_POINTS,
                         "hold": L.TRAJ_KIND_HOLD, "sines": L.TRAJ_KIND_SINES}),
    ("controller.velocity_estimator.kind", {"dirty": L.VEL_DIRTY, "difference": L.VEL_DIFF,
                                            "tracker": L.VEL_TRACK}),
])
def test_each_choice_code(dotted, codes):
    slot = {"controller.type": L.OPT_CONTROLLER, "trajectory.kind": L.OPT_TRAJ,
            "controller.velocity_estimator.kind": L.OPT_VEL_EST}[dotted]
    for name, code in codes.items():
        assert build_core_arrays(config_from_dict({}, overrides=[f"{dotted}={name}"])).opts[slot] == code


def test_lead_in_disabled_gives_zero_lead_time(default_config):
    cfg = config_from_dict(default_config.to_dict(), overrides=["trajectory.lead_in.enabled=false"])
    assert build_core_arrays(cfg).params[L.OFF_TRAJ + L.TRAJ_LEAD_MIN] == 0.0
    assert build_core_arrays(default_config).params[L.OFF_TRAJ + L.TRAJ_LEAD_MIN] == 0.2


def test_plant_arrays(distinct):
    data, _, _, pa = distinct
    m, p = data["machine"], data["plant"]
    s, pay, r1 = 1.3, 2.5, m["platform_radii"][0]
    assert pa.model[L.MODEL_MP] == pytest.approx(s * m["masses"]["platform"] + pay, rel=1e-15)
    np.testing.assert_allclose(pa.model[L.MODEL_MB1:L.MODEL_MB4 + 1],
                               s * np.array(m["masses"]["sliders"]), rtol=1e-15)
    np.testing.assert_allclose(pa.model[L.MODEL_ML1:L.MODEL_ML3 + 1],
                               s * np.array(m["masses"]["legs"]), rtol=1e-15)
    assert pa.model[L.MODEL_IP] == pytest.approx(
        1.1 * (s * m["platform_inertia"] + 0.5 * pay * r1 ** 2), rel=1e-14)
    np.testing.assert_array_equal(pa.model[L.MODEL_L1:L.MODEL_L3 + 1], m["leg_lengths"])
    np.testing.assert_array_equal(pa.model[L.MODEL_RB1:L.MODEL_RB3 + 1], m["base_radii"])
    assert pa.model[L.MODEL_G] == 9.7 and pa.model[L.MODEL_LEG_ROT] == 1.0
    dt = p["drive_train"]
    # the plant's rotors are its own drive train's, not mass_scale'd
    np.testing.assert_allclose(pa.model[L.MODEL_MR1:L.MODEL_MR4 + 1], _reflected(dt), rtol=1e-15)
    fr = dt["friction"]
    for slot, n, value in [(L.PL_VISC, 4, fr["viscous"]), (L.PL_COUL, 4, fr["coulomb"]),
                           (L.PL_ETA, 4, dt["screw_efficiency"]),
                           (L.PL_FOFF, 4, dt["force_offset"]),
                           (L.PL_AMP_BW, 4, dt["amplifier_bandwidth_hz"]),
                           (L.PL_VEPS, 1, [fr["smoothing_speed"]]),
                           (L.PL_FSAT, 4, p["force_saturation"]),
                           (L.PL_CPM, 4, p["encoders"]["counts_per_metre"]),
                           (L.PL_NOISE, 4, p["encoders"]["noise_counts"]),
                           (L.PL_DIST_AMP, 3, p["disturbance"]["amplitude"]),
                           (L.PL_DIST_FREQ, 3, p["disturbance"]["frequency"]),
                           (L.PL_DIST_PHASE, 3, p["disturbance"]["phase"]),
                           (L.PL_DIST_BIAS, 3, p["disturbance"]["bias"]),
                           (L.PL_DT_SUB, 1, [1 / 8000.0]), (L.PL_ENC_OFFSET, 4, [0.0] * 4)]:
        np.testing.assert_array_equal(pa.plant[slot:slot + n], value)
    # [q, qd, t, F_amp]: the amplifiers' lag state starts at 0 N (motors not yet enabled)
    assert pa.pstate0.shape == (L.PS_SIZE,)
    np.testing.assert_array_equal(pa.pstate0, [0.01, -0.01, 0.02, 0, 0, 0, 0, 0, 0, 0, 0])
    assert pa.seed == 42 and pa.pstate0.flags.writeable


def test_parameter_arrays_are_read_only(distinct, default_config):
    _, _, core, pa = distinct
    for arr in (core.params, core.opts, core.model, pa.model, pa.plant,
                model_from_config(default_config.machine)):
        assert not arr.flags.writeable
        with pytest.raises(ValueError):
            arr[0] = 1


def test_nominal_plant_equals_controller_model(default_arrays, default_config):
    pa = build_plant_arrays(default_config)
    np.testing.assert_array_equal(pa.model, default_arrays.model)


def test_builder_validates_plain_mappings():
    with pytest.raises(ConfigErrors, match="loop.rate_hz"):
        build_core_arrays({"loop": {"rate_hz": 1}})
    with pytest.raises(ValueError, match="cfg = int"):
        build_plant_arrays(3)
    with pytest.raises(ValueError, match="'nope'"):
        trip_mask_from_ignore(["nope"])


# ----------------------------------------------------------------------------- CLI
def test_cli_check_config_ok_prints_the_resolved_yaml(capsys):
    assert main(["check-config", str(REPO / "config" / "disturbed.yaml"),
                 "--set", "controller.type=smc"]) == 0
    out = capsys.readouterr().out
    data = yaml.safe_load(out)
    assert data["controller"]["type"] == "smc" and data["plant"]["mass_scale"] == 1.2
    assert data == load_config(REPO / "config" / "disturbed.yaml",
                               ["controller.type=smc"]).to_dict()


def test_cli_check_config_errors_exit_2(in_tmp, capsys):
    path = write("loop:\n  rate_hz: fast\ncontroller:\n  typo: 1\n")
    assert main(["check-config", path]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "config/x.yaml: loop.rate_hz = 'fast': expected a number" in captured.err
    assert "config/x.yaml: controller.typo: unknown key" in captured.err
    assert main(["check-config", path, "--set", "loop.rate_hz"]) == 2
    assert "--set: loop.rate_hz: expected dotted.key=value" in capsys.readouterr().err
    assert main(["check-config", "config/none.yaml"]) == 2
    assert "config/none.yaml: file not found" in capsys.readouterr().err


def test_cli_usage_errors_exit_2(capsys):
    assert main([]) == 2
    assert main(["no-such-verb"]) == 2
    assert main(["--help"]) == 0
    assert "check-config" in capsys.readouterr().out


def test_cli_subprocess(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("controller:\n  gains:\n    Lambda: [600, -600, 600]\n")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-m", "rtctl.cli.main", "check-config", str(bad)],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert f"{bad}: controller.gains.Lambda[1] = -600: must be > 0 (unit 1/s)" in proc.stderr
    assert proc.stdout == ""
