"""``rtctl run``: run the controller against the simulated plant or the UMAC card.

Usage::

    rtctl run --hal sim|umac [--config FILE] [--duration S] [--controller NAME]
              [--trajectory NAME] [--record PATH] [--realtime|--fast] [--set KEY=VALUE ...]
              [--unsafe-ignore] [--status] [--csv] [--log-json]
              [--stream udp://HOST:PORT [--stream-hz HZ]]

The default configuration is config/default.yaml. The record is written to ``--record`` (or
``telemetry.path``); the summary table (tracking, timing, faults) goes to stdout, the log to
stderr. Exit code 0: the run ended without a fault; 128 + signal number (130 SIGINT, 143
SIGTERM, 129 SIGHUP, 131 SIGQUIT, 148 SIGTSTP): it was stopped by that signal and the safe stop
was clean; 1: a fault tripped the safe stop, or the hardware failed; 2: bad arguments or
configuration, or the gain check refused the gains; 3: the safe stop's kill was not confirmed
(the amplifiers may still be enabled: check the machine).
"""

from __future__ import annotations

import argparse

from rtctl.cli import (EXIT_FAULT, EXIT_OK, EXIT_STOP_UNCONFIRMED, EXIT_USAGE, add_config_option,
                       add_hal_option, config_error, config_from_args, write_err, write_out)
from rtctl.model.controllers import NAMES

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``run`` subcommand."""
    p = subparsers.add_parser(
        "run", help="run the controller (simulated plant or UMAC card)",
        description="Run the controller against the simulated plant or the UMAC card; "
        "the summary table goes to stdout, the log to stderr.",
        epilog="exit codes: 0 ended without a fault, 128 + signal (130 Ctrl-C, 143 SIGTERM, "
        "129 SIGHUP, 131 SIGQUIT, 148 SIGTSTP) stopped by that signal, 1 a fault tripped the "
        "safe stop or the hardware failed, 2 bad arguments, configuration or gains, 3 the safe "
        "stop's kill was not confirmed")
    add_hal_option(p)
    add_config_option(p)
    p.add_argument("--duration", metavar="S", type=float, default=None,
                   help="run length in seconds, lead-in included (default: loop.duration_s)")
    p.add_argument("--controller", metavar="NAME", default=None,
                   help="controller.type: " + ", ".join(NAMES))
    p.add_argument("--trajectory", metavar="NAME", default=None,
                   help="trajectory.kind: circle, points or hold")
    p.add_argument("--record", metavar="PATH", default=None,
                   help="record file (.npz; default: telemetry.path)")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--realtime", dest="mode", action="store_const", const="realtime",
                      default=None, help="pace the loop on the wall clock")
    pace.add_argument("--fast", dest="mode", action="store_const", const="fast",
                      help="no waiting: the simulated plant runs in lockstep")
    p.add_argument("--unsafe-ignore", dest="unsafe_ignore", action="store_true", default=False,
                   help="allow supervisor.ignore to switch off a trip that guards against "
                   "corrupt state (nonfinite, encoder_fault, not_converged, singular, "
                   "bad_input); logged and recorded")
    p.add_argument("--status", action="store_true", default=None,
                   help="live status line on stderr in real-time mode even if not a TTY")
    p.add_argument("--csv", action="store_true", default=None,
                   help="also write the record as CSV (default: telemetry.csv)")
    p.add_argument("--stream", metavar="udp://HOST:PORT", default=None,
                   help="send a live stream of the run as JSON over UDP (PlotJuggler's UDP "
                   "server, JSON parser)")
    p.add_argument("--stream-hz", metavar="HZ", type=float, default=50.0,
                   help="messages per second of run time for --stream (default: 50)")
    # same destination as the top-level option, without overwriting it when absent
    p.add_argument("--log-json", dest="log_json", action="store_true", default=argparse.SUPPRESS,
                   help="log one JSON object per line")
    return p


def run(args: argparse.Namespace) -> int:
    """Load the configuration, run, print the summary; returns the exit code."""
    from rtctl.config.spec import ConfigErrors

    # logging is configured by rtctl.cli.main (``--log-json`` here sets the same option)
    if args.duration is not None and not (args.duration > 0 and args.duration < float("inf")):
        write_err(f"rtctl run: --duration = {args.duration!r}: must be > 0 and finite (unit s)")
        return EXIT_USAGE
    overrides = list(args.overrides)
    if getattr(args, "unsafe_ignore", False):
        overrides.append("supervisor.unsafe_ignore=true")
    cfg = config_from_args(args, overrides)   # ConfigErrors: rtctl.cli.config_error (exit 2)
    if args.stream is not None:
        from rtctl.runtime.stream import check_stream_hz, parse_stream_url
        try:
            parse_stream_url(args.stream, "--stream")
            check_stream_hz(args.stream_hz, float(cfg["loop"]["rate_hz"]), "--stream-hz")
        except ValueError as exc:
            write_err(f"rtctl run: {exc}")
            return EXIT_USAGE
    try:
        from rtctl.analysis.gaincheck import GainCheckError
    except ImportError:
        GainCheckError = ()            # noqa: N806 - no gain check installed: nothing to catch
    from hal.interface import HalError
    from rtctl.runtime.runner import format_summary
    from rtctl.runtime.runner import run as run_controller

    try:
        result = run_controller(cfg, hal=args.hal, duration=args.duration,
                                controller=args.controller, trajectory=args.trajectory,
                                record_path=args.record, mode=args.mode, status=args.status,
                                csv=args.csv, stream=args.stream, stream_hz=args.stream_hz)
    except BaseException as exc:
        if getattr(exc, "rtctl_stop_confirmed", True) is False:
            write_err(f"rtctl run: {type(exc).__name__}: {exc}; the safe stop was NOT "
                      "confirmed (the amplifiers may still be enabled)")
            return EXIT_STOP_UNCONFIRMED
        if isinstance(exc, ConfigErrors):
            return config_error(exc)
        if GainCheckError and isinstance(exc, GainCheckError):
            write_err(f"rtctl run: gain check failed: {exc}")
            return EXIT_USAGE
        if isinstance(exc, HalError):
            write_err(f"rtctl run: hardware: {exc}")
            return EXIT_FAULT
        if isinstance(exc, ValueError):
            write_err(f"rtctl run: {exc}")
            return EXIT_USAGE
        raise
    write_out(format_summary(result.summary))
    if result.exit_code == EXIT_STOP_UNCONFIRMED:
        return EXIT_STOP_UNCONFIRMED
    if result.exit_code > 128:                  # stopped by a signal: 128 + its number
        return result.exit_code
    return EXIT_OK if result.exit_code == 0 else EXIT_FAULT
