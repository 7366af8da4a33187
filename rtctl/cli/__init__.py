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
           "config_from_args", "write_out", "write_err"]


def add_config_arguments(parser: argparse.ArgumentParser, *, file_required: bool = False) -> None:
    """Add ``FILE`` (default: config/default.yaml) and repeatable ``--set dotted.key=value``."""
    parser.add_argument("config", metavar="FILE", nargs=None if file_required else "?",
                        default=None, help="YAML configuration (default: config/default.yaml)")
    parser.add_argument("--set", dest="overrides", metavar="KEY=VALUE", action="append",
                        default=[], help="override a key, e.g. --set controller.type=smc "
                        "or --set controller.gains.Lambda[1]=500 (repeatable)")


def config_from_args(args: argparse.Namespace):
    """Load the configuration named by :func:`add_config_arguments`'s arguments.

    Raises
    ------
    rtctl.config.ConfigErrors
        On any configuration problem (the CLI turns it into exit code 2).
    """
    from rtctl.config.loader import load_config, load_default

    overrides = list(getattr(args, "overrides", None) or [])
    path = getattr(args, "config", None)
    return load_default(overrides) if path is None else load_config(path, overrides)


def write_out(text: str) -> None:
    """Write ``text`` (plus a newline if missing) to standard output."""
    sys.stdout.write(text if text.endswith("\n") else text + "\n")


def write_err(text: str) -> None:
    """Write ``text`` (plus a newline if missing) to standard error."""
    sys.stderr.write(text if text.endswith("\n") else text + "\n")
