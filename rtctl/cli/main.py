"""``rtctl``: the command-line entry point (console script ``rtctl = rtctl.cli.main:main``).

Usage::

    rtctl [--log-level LEVEL] [--log-json] <verb> [verb arguments]
    rtctl check-config config/default.yaml --set controller.type=smc

Each verb is a module ``rtctl/cli/<verb>.py`` with ``add_parser(subparsers)`` and
``run(args) -> int``; the command name is the module name with ``_`` -> ``-``. Verbs whose
module is not installed are skipped.

Exit codes: 0 ok, 1 runtime fault, 2 usage or configuration error.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from types import ModuleType

from rtctl.cli import EXIT_OK, EXIT_USAGE, run_verb

__all__ = ["main", "build_parser", "load_verbs", "VERBS"]

VERBS = ["run", "check_config", "plot", "compare", "emulate", "gain_check", "soak", "recover", "latency",
         "probe", "commission", "identify", "tune"]


def load_verbs(names: list[str] | None = None) -> dict[str, ModuleType]:
    """Import ``rtctl.cli.<verb>`` for each verb that exists (a missing module is skipped).

    An import error *inside* an existing verb module is not hidden: it propagates.
    """
    modules = {}
    for name in VERBS if names is None else names:
        qualified = f"rtctl.cli.{name}"
        try:
            modules[name] = importlib.import_module(qualified)
        except ModuleNotFoundError as exc:
            if exc.name != qualified:
                raise
    return modules


def build_parser(verbs: dict[str, ModuleType] | None = None) -> argparse.ArgumentParser:
    """The top-level parser with one subcommand per available verb."""
    verbs = load_verbs() if verbs is None else verbs
    parser = argparse.ArgumentParser(
        prog="rtctl", description="Real-time controller for a 3-DOF redundantly actuated "
        "parallel manipulator (simulated plant or Delta Tau UMAC).")
    parser.add_argument("--log-level", default="info",
                        choices=("debug", "info", "warning", "error", "critical"),
                        help="minimum level of the structured log on stderr (default: info)")
    parser.add_argument("--log-json", action="store_true", help="log one JSON object per line")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    sub.required = True
    for module in verbs.values():
        before = set(sub.choices)
        module.add_parser(sub)
        for name in set(sub.choices) - before:
            sub.choices[name].set_defaults(_verb_run=module.run)
    return parser


def _configure_logging(args: argparse.Namespace, cache: bool) -> None:
    try:
        from rtctl.logs import configure_logging
    except ImportError:  # logging falls back to structlog's defaults
        return
    configure_logging(json=args.log_json, level=args.log_level, cache=cache)


def main(argv: list[str] | None = None) -> int:
    """Run the ``rtctl`` command line.

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name; default ``sys.argv[1:]``. When given explicitly
        (tests, scripts), structlog's logger cache stays off so logs can be captured.

    Returns
    -------
    int
        Exit code: 0 ok, 1 runtime fault, 2 usage or configuration error.
    """
    cache = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        code = exc.code
        return code if isinstance(code, int) else (EXIT_OK if code is None else EXIT_USAGE)
    _configure_logging(args, cache)
    return run_verb(args._verb_run, args, args.verb, debug=args.log_level == "debug")


if __name__ == "__main__":
    sys.exit(main())
