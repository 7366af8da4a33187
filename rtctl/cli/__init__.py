"""The ``rtctl`` command line: ``rtctl <verb> ...`` (see :mod:`rtctl.cli.main`).

Each verb is a module ``rtctl/cli/<verb>.py`` exposing ``add_parser(subparsers)`` and
``run(args) -> int``. This package holds the few helpers the verbs share: exit codes, the
config-file arguments (``FILE``, ``--set dotted.key=value``) and output to stdout / stderr.
"""

from __future__ import annotations

import argparse
import sys

EXIT_OK = 0        # success
EXIT_FAULT = 1     # runtime fault (a trip, a hardware error, an unexpected exception)
EXIT_USAGE = 2     # usage or configuration error
EXIT_STOP_UNCONFIRMED = 3   # rtctl run: the safe stop's kill was not confirmed by the backend

__all__ = ["EXIT_OK", "EXIT_FAULT", "EXIT_USAGE", "EXIT_STOP_UNCONFIRMED", "add_config_arguments",
           "add_config_option", "add_hal_option", "config_from_args", "config_paths",
           "config_error", "run_verb", "write_out", "write_err"]


CONFIG_HELP = ("YAML configuration (default: config/default.yaml); repeat it to compose "
               "overlays on top of a base: --config base.yaml --config overlay.yaml")
SET_HELP = ("override a key, e.g. --set controller.type=smc or --set controller.gains.Lambda[1]=500 "
            "(repeatable; applied after every file)")


def add_config_option(parser: argparse.ArgumentParser, *, set_help: str = SET_HELP) -> None:
    """Add repeatable ``--config FILE`` (base, then overlays) and repeatable ``--set K=V``.

    Every verb that reads a configuration uses this and :func:`config_from_args`.
    """
    parser.add_argument("--config", metavar="FILE", action="append", default=None,
                        help=CONFIG_HELP)
    parser.add_argument("--set", dest="overrides", metavar="KEY=VALUE", action="append",
                        default=[], help=set_help)


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """Positional ``FILE ...`` (base, then overlays; default config/default.yaml) and ``--set``."""
    parser.add_argument("config", metavar="FILE", nargs="*", default=None,
                        help="YAML configuration (default: config/default.yaml); more files "
                        "are overlays composed on top of the first")
    parser.add_argument("--set", dest="overrides", metavar="KEY=VALUE", action="append",
                        default=[], help=SET_HELP)


def add_hal_option(parser: argparse.ArgumentParser, *, only: tuple[str, ...] | None = None,
                   help: str | None = None) -> None:
    """Add ``--hal NAME``: the backends of :mod:`hal.registry` (``only``: the ones this verb
    supports, then required; else optional, default the registry's first, the sim)."""
    from hal import registry

    choices = registry.names() if only is None else tuple(only)
    for name in choices:
        registry.get(name)             # a verb cannot name a backend the registry lacks
    if help is None:
        help = "backend: " + "; ".join(f"{n} ({registry.get(n).doc})" for n in choices)
    if only is None:
        parser.add_argument("--hal", choices=choices, default=choices[0],
                            help=f"{help} (default: {choices[0]})")
    else:
        parser.add_argument("--hal", choices=choices, required=True, help=help)


def config_paths(args: argparse.Namespace) -> list:
    """The configuration files named on the command line, base first (default.yaml if none)."""
    from rtctl.config.loader import default_config_path

    paths = getattr(args, "config", None)
    if paths is None or paths == []:
        return [default_config_path()]
    return [paths] if isinstance(paths, str) else list(paths)


def config_from_args(args: argparse.Namespace, overrides=None):
    """Load the configuration named by :func:`add_config_option` (or ``add_config_arguments``).

    ``overrides`` replaces ``args.overrides`` when given (a verb that adds its own ``--set``).

    Raises
    ------
    rtctl.config.ConfigErrors
        On any configuration problem (the CLI turns it into exit code 2).
    """
    from rtctl.config.loader import load_config

    if overrides is None:
        overrides = list(getattr(args, "overrides", None) or [])
    return load_config(config_paths(args), overrides)


def config_error(exc) -> int:
    """The one configuration-error path of every verb: the errors (each names the key, the
    value and what is allowed) on stderr; returns :data:`EXIT_USAGE`. ``rtctl.cli.main`` calls
    it for a ``ConfigErrors`` a verb lets through."""
    write_err(str(exc))
    return EXIT_USAGE


def run_verb(fn, args: argparse.Namespace, verb: str, *, debug: bool = False) -> int:
    """Run a verb's ``run(args)`` through the one error path of the command line.

    ``ConfigErrors`` -> :func:`config_error` (exit 2); Ctrl-C -> exit 1; any other exception
    is a runtime fault: ``rtctl VERB: Type: message`` on stderr (the traceback too when
    ``debug``), exit 1.
    """
    from rtctl.config.spec import ConfigErrors

    try:
        return int(fn(args))
    except ConfigErrors as exc:
        return config_error(exc)
    except KeyboardInterrupt:
        write_err("rtctl: interrupted")
        return EXIT_FAULT
    except Exception as exc:  # a runtime fault: report it, do not dump a traceback on users
        write_err(f"rtctl {verb}: {type(exc).__name__}: {exc}")
        if debug:
            import traceback
            write_err(traceback.format_exc())
        return EXIT_FAULT


def write_out(text: str) -> None:
    """Write ``text`` (plus a newline if missing) to standard output."""
    sys.stdout.write(text if text.endswith("\n") else text + "\n")


def write_err(text: str) -> None:
    """Write ``text`` (plus a newline if missing) to standard error."""
    sys.stderr.write(text if text.endswith("\n") else text + "\n")
