"""``rtctl probe --hal umac [--config FILE ...] [--rates LIST] [--seconds S] [--out PATH]``.

Measures the card's reply time to the backend's own cycle line at several rates with the
amplifiers off (:mod:`rtctl.bringup.probe`), prints p50 / p99 / max, the fraction past the deadline
and the recommended rate, and writes an overlay with ``loop.rate_hz`` and the deadline keys
(only when a rate passed): ``rtctl run --hal umac --config config/umac.yaml --config
runs/probe.yaml``. Exit code 0 when a rate passed, 1 when none did or the card failed, 2 on
bad arguments or configuration, 128 + n when stopped by signal n (the link is closed through
the safe stop: zero outputs, kill, amplifiers read back off).
"""

from __future__ import annotations

import argparse
import math
import sys

from rtctl.cli import (EXIT_FAULT, EXIT_OK, EXIT_USAGE, add_config_option, config_from_args,
                       write_err, write_out)

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``probe`` subcommand."""
    p = subparsers.add_parser(
        "probe", help="measure the card's reply time to the cycle line (amplifiers off)",
        description=__doc__.split("\n\n")[1])
    p.add_argument("--hal", choices=("umac",), required=True, help="the backend to probe")
    add_config_option(p)
    p.add_argument("--rates", metavar="LIST", default=None,
                   help="comma-separated rates in Hz (default: probe.rates_hz)")
    p.add_argument("--seconds", metavar="S", type=float, default=None,
                   help="seconds per rate (default: probe.seconds_per_rate)")
    p.add_argument("--out", metavar="PATH", default="runs/probe.yaml",
                   help="overlay to write when a rate passed (default: runs/probe.yaml)")
    return p


def _rates(text: str | None, default) -> list[float]:
    if text is None:
        return [float(r) for r in default]
    try:
        rates = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--rates = {text!r}: must be comma-separated numbers (Hz)") from None
    if not rates or not all(math.isfinite(r) and 1.0 <= r <= 20000.0 for r in rates):
        raise ValueError(f"--rates = {text!r}: each rate must be in [1, 20000] Hz")
    return rates


def run(args: argparse.Namespace, *, clock=None, sleep=None) -> int:
    """Probe the link; returns the exit code."""
    from hal.interface import HalError
    from rtctl.bringup.bringup_link import Stopped, amplifiers_on, guarded
    from rtctl.config.build import build_core_arrays
    from rtctl.config.loader import write_overlay
    from rtctl.bringup.probe import (format_table, heartbeat_needed, measure_rate, overlay_data,
                                     summarize)
    from hal.umac.backend import UmacHardware

    cfg = config_from_args(args)
    pc = cfg["probe"]
    try:
        rates = _rates(args.rates, pc["rates_hz"])
        seconds = pc["seconds_per_rate"] if args.seconds is None else float(args.seconds)
        if not (math.isfinite(seconds) and 0 < seconds <= 3600):
            raise ValueError(f"--seconds = {seconds!r}: must be in (0, 3600] s")
    except ValueError as exc:
        write_err(f"rtctl probe: {exc}")
        return EXIT_USAGE
    u = cfg["hal"]["umac"]
    model = build_core_arrays(cfg).model
    hw = UmacHardware.from_config(cfg, model, 1.0 / cfg["loop"]["rate_hz"])
    samples = {}
    try:
        with guarded(hw, signals=_main_thread()):
            hw.configure()
            on = amplifiers_on(hw)
            if on:
                write_err(f"rtctl probe: the amplifiers of motors {on} are enabled: the probe "
                          "runs with the amplifiers off only (kill them first)")
                return EXIT_FAULT
            for i, rate in enumerate(rates):
                sys.stderr.write(f"probe: {rate:g} Hz for {seconds:g} s ({i + 1}/{len(rates)})"
                                 "...\n")
                sys.stderr.flush()
                samples[rate] = measure_rate(hw, rate, seconds,
                                             read_only=pc["line"] == "read_only",
                                             clock=clock, sleep=sleep)
            servo_s = hw.card["servo_period_s"]
        if not hw.stop_confirmed:
            write_err(f"rtctl probe: the stop was not confirmed: {hw.stop_unconfirmed_reason}")
            return EXIT_FAULT
    except Stopped as exc:
        write_err(f"rtctl probe: {exc}; no overlay written")
        return 128 + exc.signum
    except HalError as exc:
        write_err(f"rtctl probe: {exc}")
        return EXIT_FAULT
    res = summarize(samples, u["exchange_timeout_fraction"], pc["past_fraction_max"])
    write_out(format_table(res))
    if res.rate_hz is None:
        return EXIT_FAULT
    hb = u["heartbeat"]
    timeout = heartbeat_needed(res.rate_hz, res.fraction, servo_s, hb["timeout_servo_cycles"],
                               hb["send_margin_servo_cycles"])
    path = write_overlay(args.out, overlay_data(res, timeout), header=(
        f"rtctl probe --hal umac: {', '.join(f'{r:g}' for r in rates)} Hz, {seconds:g} s each, "
        f"against {u['host']}:{u['port']}\n"
        f"recommended rate {res.rate_hz:g} Hz; delay to plan with {res.delay_cycles} cycle(s); "
        f"the gain check covers 1..{res.max_delay_cycles}\n"
        "use: --config config/umac.yaml --config <this file>; run rtctl gain-check with it"))
    write_out(f"overlay written: {path}")
    return EXIT_OK


def _main_thread() -> bool:
    import threading
    return threading.current_thread() is threading.main_thread()
