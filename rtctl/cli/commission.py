"""``rtctl commission --hal umac [--config FILE ...] [--out PATH]``.

A guided check before the first powered run (:mod:`rtctl.bringup.commission`,
:mod:`rtctl.bringup.commission_run`): the card's settings next to the configuration, then small
bounded pushes on each motor (one each way, the platform held, guards armed) that check the
motor-to-slider mapping, the signs, the encoder scales and the offsets. It stops at the first
mismatch (the motors killed) with the key to change and its value; it writes an overlay of
what it measured only when everything passed. Exit code 0 passed, 1 a mismatch or a card
failure, 2 bad arguments or configuration, 3 the final stop was not confirmed, 128 + n stopped
by signal n. Every exit zeroes the outputs, kills the motors and reads the amplifiers back off.
"""

from __future__ import annotations

import argparse
import sys

from rtctl.cli import (EXIT_FAULT, EXIT_OK, EXIT_STOP_UNCONFIRMED, add_config_option,
                       add_hal_option, config_from_args, write_err, write_out)

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``commission`` subcommand."""
    p = subparsers.add_parser(
        "commission", help="check settings, mapping, signs, encoder scales and offsets",
        description=__doc__.split("\n\n")[1])
    add_hal_option(p, only=("umac",), help="the backend (the card is commissioned)")
    add_config_option(p)
    p.add_argument("--out", metavar="PATH", default="runs/commission.yaml",
                   help="overlay to write when every check passed (default: "
                        "runs/commission.yaml)")
    return p


def _table(rows) -> str:
    out = ["| setting | card | expected | |", "|---|---|---|---|"]
    out += [f"| {a} | {b} | {c} | {'ok' if ok else 'MISMATCH'} |" for a, b, c, ok in rows]
    return "\n".join(out)


def run(args: argparse.Namespace, *, clock=None, sleep=None) -> int:
    """Commission the machine; returns the exit code."""
    import threading

    from hal.interface import HalError
    from hal.umac.backend import UmacHardware
    from rtctl.bringup.bringup_link import Stopped, amplifiers_on, guarded, wall_sleep
    from rtctl.bringup.commission_run import Aborted, commission, read_settings
    from rtctl.config.build import build_core_arrays
    from rtctl.config.loader import write_overlay

    cfg = config_from_args(args)
    arrays = build_core_arrays(cfg)
    hw = UmacHardware.from_config(cfg, arrays.model, 1.0 / cfg["loop"]["rate_hz"])
    clock = hw.clock if clock is None else clock
    sleep = wall_sleep if sleep is None else sleep

    def progress(text: str) -> None:
        sys.stderr.write(f"commission: {text}\n")
        sys.stderr.flush()

    findings, overlay, code = [], None, EXIT_FAULT
    try:
        with guarded(hw, signals=threading.current_thread() is threading.main_thread()):
            progress("configure and read the card's settings")
            try:
                hw.configure()
            except HalError as exc:
                # readings that give no pose fail only the backend's last check (the encoders,
                # after the card's settings): the rest check below names the wiring
                from hal.interface import HalState
                if hw.state != HalState.INACTIVE:
                    raise
                progress(f"the backend's encoder check: {exc}")
            if amplifiers_on(hw):
                write_err("rtctl commission: amplifiers enabled at the start: kill them first")
                return EXIT_FAULT
            rows = read_settings(hw, cfg)
            write_out(_table(rows))
            if not all(ok for *_, ok in rows):
                write_err("rtctl commission: the card's settings differ from the configuration "
                          "(MISMATCH rows): correct them first")
                return EXIT_FAULT
            findings, overlay = commission(hw, cfg, arrays, clock=clock, sleep=sleep,
                                           progress=progress)
    except Stopped as exc:
        write_err(f"rtctl commission: {exc}; the motors were killed, no overlay written")
        return 128 + exc.signum
    except (Aborted, HalError, ValueError) as exc:
        write_err(f"rtctl commission: {exc}")
        return EXIT_STOP_UNCONFIRMED if hw.stop_confirmed is False else EXIT_FAULT
    if hw.stop_confirmed is False:
        write_err(f"rtctl commission: the stop was not confirmed: {hw.stop_unconfirmed_reason}")
        return EXIT_STOP_UNCONFIRMED
    out = ["", "| check | result | detail |", "|---|---|---|"]
    out += [f"| {f.check} | {'pass' if f.ok else 'FAIL'} | {f.detail} |" for f in findings]
    write_out("\n".join(out))
    failed = [f for f in findings if not f.ok]
    if failed:
        write_err("rtctl commission: " + failed[0].message())
        return EXIT_FAULT
    path = write_overlay(args.out, overlay, header=(
        "rtctl commission --hal umac: mapping, signs, encoder scales and offsets as measured\n"
        "verify by hand: slider 3's counts_per_metre and offset_m (the consistency check cannot "
        "see them), the travel direction of each slider, the end stops\n"
        "use: --config config/umac.yaml --config <probe overlay> --config <this file>"))
    write_out(f"overlay written: {path}")
    code = EXIT_OK
    return code
