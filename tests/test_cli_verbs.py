"""One command-line path for every verb: the same configuration arguments, the same
``--hal`` option (from :mod:`hal.registry`) and the same configuration-error path
(:func:`rtctl.cli.config_error`: the errors on stderr, exit code 2)."""

from __future__ import annotations

import argparse

import pytest

from hal import registry
from rtctl.cli import EXIT_USAGE
from rtctl.cli.main import VERBS, build_parser, main
from rtctl.config.loader import load_default
from rtctl.config.spec import ConfigErrors

#: verbs that read no configuration (they read a record)
NO_CONFIG = {"plot", "recover"}
#: the least each verb needs on its command line besides the configuration
REQUIRED = {"commission": ["--hal", "umac"], "probe": ["--hal", "umac"]}
BAD = "loop.rate_hz=fast"


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _options(p: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {o: a for a in p._actions for o in a.option_strings}


def test_every_verb_is_installed():
    assert set(_subparsers()) == {v.replace("_", "-") for v in VERBS}


@pytest.mark.parametrize("verb", sorted(v.replace("_", "-") for v in VERBS))
def test_every_verb_builds_its_config_arguments_with_the_one_builder(verb):
    p = _subparsers()[verb]
    opts = _options(p)
    if verb in NO_CONFIG:
        assert "--set" not in opts and "--config" not in opts
        return
    assert opts["--set"].dest == "overrides" and opts["--set"].default == []
    assert isinstance(opts["--set"], argparse._AppendAction)
    if verb == "check-config":                 # positional FILE ... (add_config_arguments)
        assert any(a.dest == "config" and a.nargs == "*" for a in p._actions)
    else:                                      # --config FILE ... (add_config_option)
        assert isinstance(opts["--config"], argparse._AppendAction)
        assert opts["--config"].metavar == "FILE"


@pytest.mark.parametrize("verb", sorted(v.replace("_", "-") for v in VERBS))
def test_every_verb_takes_hal_from_the_registry(verb):
    hal = _options(_subparsers()[verb]).get("--hal")
    if hal is None:
        return
    assert set(hal.choices) <= set(registry.names())
    if not hal.required:
        assert tuple(hal.choices) == registry.names() and hal.default == registry.names()[0]


@pytest.mark.parametrize("verb", sorted(v.replace("_", "-") for v in VERBS
                                        if v.replace("_", "-") not in NO_CONFIG))
def test_every_verb_reports_a_config_error_the_same_way(verb, capsys):
    with pytest.raises(ConfigErrors) as info:
        load_default([BAD])
    expected = str(info.value)
    code = main([verb, *REQUIRED.get(verb, []), "--set", BAD])
    err = capsys.readouterr().err
    assert code == EXIT_USAGE
    assert err == expected + ("" if expected.endswith("\n") else "\n"), err
    assert "loop.rate_hz = 'fast'" in err
