"""``rtctl emulate [--config FILE] [--port N] [--bind ADDR] [--inject SPEC ...]``: the card emulator.

Serves the Turbo PMAC Ethernet protocol on loopback TCP with the simulated plant behind it
(``plant``, ``machine``) and the card described by ``hal.umac`` (its ``emulator`` section:
servo rate, identity, latency, faults, background tick). Runs until Ctrl-C /
SIGTERM. Point the controller at it with ``rtctl run --hal umac --set hal.umac.port=N``.
"""

from __future__ import annotations

import argparse
import gc
import signal

from rtctl.cli import EXIT_OK, EXIT_USAGE, add_config_option, config_from_args, write_err

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``emulate`` subcommand."""
    parser = subparsers.add_parser(
        "emulate", help="run the UMAC card emulator on loopback TCP",
        description=__doc__.split("\n\n")[1] if __doc__ else None)
    add_config_option(parser)
    parser.add_argument("--port", type=int, default=None,
                        help="TCP port (default hal.umac.port; 0 = any free port)")
    parser.add_argument("--bind", default=None,
                        help="listen address (default hal.umac.emulator.bind, loopback only "
                             "unless hal.umac.emulator.allow_non_loopback)")
    parser.add_argument("--inject", metavar="SPEC", action="append", default=[],
                        help="fault kind[:arg...][@t_s], e.g. amp_fault:2@1.5 (repeatable; see "
                             "docs/umac.md)")
    return parser


def run(args: argparse.Namespace) -> int:
    """Start the emulator and serve until interrupted. Returns 0, or 2 on a bad argument."""
    from sim_hal.emulator import Emulator, parse_fault

    cfg = config_from_args(args)
    if args.port is not None and not 0 <= args.port <= 65535:
        write_err(f"--port = {args.port}: must be in 0..65535")
        return EXIT_USAGE
    try:
        for spec in args.inject:
            parse_fault(spec)
        emu = Emulator(cfg, host=args.bind, port=args.port, inject=args.inject)
    except ValueError as exc:
        write_err(f"rtctl emulate: {exc}")
        return EXIT_USAGE
    # the handlers go in before the port is announced: a SIGTERM right after it stops cleanly
    previous = {sig: signal.signal(sig, lambda *a: emu.stop())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    emu.start()
    gc.collect()
    gc.freeze()          # start-up objects (numba, numpy) are never scanned again
    try:
        emu.serve_forever()
    finally:
        emu.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return EXIT_OK
