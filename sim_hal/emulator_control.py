"""The emulator's control surface: fault specs (:func:`parse_fault`) and the ``EMU`` control
commands (:func:`control_reply`), apart from the card and the server
(:class:`sim_hal.emulator.Emulator`) they act on.

Faults (``hal.umac.emulator.inject``, ``rtctl emulate --inject``, or at run time with the
control command ``EMU INJECT <spec>``); a spec is ``kind[:arg[:arg]][@t_s]`` with ``t_s``
seconds after start (at run time: after the command); a timed fault lands at the first request
or tick after its time::

    drop                      close every client connection (the card resets the link)
    stall[:s]                 stop answering for s seconds (default: until EMU CLEAR)
    garbage[:n]               put n bytes 0xFF before the next reply (default 3)
    err[:code]                answer the next command line <BELL>ERRcode<CR>, unexecuted
    amp_fault:motor           the motor's amplifier faults: killed, fault bit set
    encoder_jump:motor[:cnt]  the motor's position jumps by cnt counts (default 1000)
    count_mismatch[:delta]    the next reply has delta data lines more (default -1: fewer)
    lag                       from the next command line on, every reply is the one due to the
                              line before (the card a reply behind) until EMU CLEAR

Wiring injections (sign:motor, swap:a,b, scale:motor:factor, offset:motor:metres: the machine
differs from the host's hal.umac.motors) are applied at power-on: :mod:`sim_hal.emulator_wiring`.

Faults that act on "the next" reply skip empty command lines (the link's sync probe).

Control commands (a GETRESPONSE line starting with ``EMU``, any connection): ``EMU STATE``
(one JSON line: servo cycle, outputs, amplifiers, heartbeat kill, ...), ``EMU INJECT spec``,
``EMU CLEAR`` (clear faults, stalls and the heartbeat-kill record; restart the service-time
statistics), ``EMU RESET [LOCKSTEP period_us [JITTER us SEED n]]``, ``EMU ADVANCE n``,
``EMU SHUTDOWN``. ``EMU STATE`` includes the emulator's service time per receive
(receive to reply ready: ``service_median_us``, ``service_p99_us``, ``service_max_us``).
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass

from hal.umac import card_side
from sim_hal.emulator_wiring import WIRING_KINDS, parse_wiring

__all__ = ["FAULT_KINDS", "Fault", "parse_fault", "control_reply"]

FAULT_KINDS = {  # kind: (min args, max args, defaults)
    "drop": (0, 0, ()), "stall": (0, 1, (float("inf"),)), "garbage": (0, 1, (3,)),
    "err": (0, 1, (3,)), "amp_fault": (1, 1, ()), "encoder_jump": (1, 2, (None, 1000.0)),
    "count_mismatch": (0, 1, (-1,)), "lag": (0, 0, ()),
}


@dataclass(frozen=True)
class Fault:
    """A parsed fault spec: ``kind``, numeric ``args``, ``at_s`` (None = now)."""

    kind: str
    args: tuple
    at_s: float | None = None


def parse_fault(spec: str) -> Fault:
    """Parse ``kind[:arg[:arg]][@t_s]``; ValueError naming the spec and what is allowed."""
    text, _, at = str(spec).strip().partition("@")
    kind, *raw = text.split(":")
    if kind in WIRING_KINDS and not at:          # machine wiring (sim_hal.emulator_wiring)
        return Fault(*parse_wiring(text))
    if kind not in FAULT_KINDS:
        raise ValueError(f"fault {spec!r}: kind must be one of {', '.join(FAULT_KINDS)}")
    lo, hi, defaults = FAULT_KINDS[kind]
    if not lo <= len(raw) <= hi:
        raise ValueError(f"fault {spec!r}: {kind} takes {lo}..{hi} argument(s)")
    try:
        args = [float(a) for a in raw]
        at_s = float(at) if at else None
    except ValueError:
        raise ValueError(f"fault {spec!r}: arguments and @time must be numbers") from None
    if at_s is not None and not at_s >= 0:
        raise ValueError(f"fault {spec!r}: @time must be >= 0 s")
    args += list(defaults[len(args):])
    if kind in ("amp_fault", "encoder_jump") and not 1 <= args[0] <= 32:
        raise ValueError(f"fault {spec!r}: motor must be in 1..32")
    return Fault(kind, tuple(args), at_s)


def control_reply(emu, line: str, c) -> bytes:
    """The reply to the control command ``line`` (``EMU ...``) sent on connection ``c`` of the
    emulator ``emu`` (:class:`sim_hal.emulator.Emulator`); an unknown or malformed command
    answers ``ERR003``."""
    words = line.split(None, 2)
    verb = words[1].upper() if len(words) > 1 else ""
    if verb == "STATE":
        return card_side.format_text_reply([json.dumps(emu.state(), separators=(",", ":"))])
    if verb == "INJECT" and len(words) == 3:
        try:
            emu.apply_fault(parse_fault(words[2]), keep=c)
        except ValueError:
            return card_side.format_error_reply(3)
        return card_side.format_text_reply([])
    if verb == "CLEAR":
        emu.clear_faults()
        return card_side.format_text_reply([])
    if verb == "RESET" or verb == "ADVANCE":
        args = words[2].split() if len(words) == 3 else []
        try:
            if verb == "ADVANCE" and len(args) == 1:
                emu.advance(int(args[0]))
            elif verb == "RESET" and not args:
                emu.reset()
            elif verb == "RESET" and len(args) == 2 and args[0].upper() == "LOCKSTEP":
                emu.reset(float(args[1]) * 1e-6)
            elif (verb == "RESET" and len(args) == 6 and args[0].upper() == "LOCKSTEP"
                  and args[2].upper() == "JITTER" and args[4].upper() == "SEED"):
                emu.reset(float(args[1]) * 1e-6, float(args[3]) * 1e-6, int(args[5]))
            else:
                return card_side.format_error_reply(3)
        except ValueError:
            return card_side.format_error_reply(3)
        return card_side.format_text_reply([])
    if verb == "SHUTDOWN":
        threading.Timer(0.05, emu.stop).start()
        return card_side.format_text_reply([])
    return card_side.format_error_reply(3)
