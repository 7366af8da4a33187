"""``rtctl check-config [FILE [OVERLAY ...]] [--set KEY=VALUE ...]``: validate a configuration.

Prints the resolved configuration (every key, defaults filled in) as YAML on stdout and exits
0, or prints every error on stderr and exits 2. The parameter arrays are built as well, so a
file that passes here also configures the controller and the simulated plant.
"""

from __future__ import annotations

import argparse

from rtctl.cli import (EXIT_OK, EXIT_USAGE, add_config_arguments, config_from_args, config_paths,
                       write_err, write_out)

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``check-config`` subcommand."""
    parser = subparsers.add_parser(
        "check-config", help="validate a configuration file and print it resolved",
        description=__doc__.split("\n\n")[1] if __doc__ else None)
    add_config_arguments(parser)
    parser.add_argument("--quiet", "-q", action="store_true",
                        help="print nothing on success (exit code only)")
    return parser


def run(args: argparse.Namespace) -> int:
    """Validate; print the resolved YAML (stdout) or the errors (stderr). Returns 0 or 2."""
    from rtctl.config.build import build_core_arrays, build_plant_arrays
    from rtctl.config.loader import dump_yaml
    from rtctl.config.spec import ConfigErrors

    cfg = config_from_args(args)       # ConfigErrors: rtctl.cli.config_error (exit 2)
    try:
        build_core_arrays(cfg)
        build_plant_arrays(cfg)
    except ConfigErrors:               # the one config-error path (rtctl.cli.run_verb)
        raise
    except ValueError as exc:
        write_err(f"{'+'.join(str(p) for p in config_paths(args))}: {exc}")
        return EXIT_USAGE
    if not args.quiet:
        write_out(f"# resolved from {cfg.source}" + "".join(f" --set {o}" for o in args.overrides))
        write_out(dump_yaml(cfg))
    return EXIT_OK
