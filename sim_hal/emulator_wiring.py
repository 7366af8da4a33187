"""Wiring injections of the card emulator: the machine differs from what the host's
configuration says about its motors and encoders, as a mis-wired or mis-measured machine does.

Specs (``hal.umac.emulator.inject``, ``rtctl emulate --inject``), applied at power-on and kept
across ``EMU RESET`` (they are the machine, not a fault)::

    sign:motor           the motor's direction is reversed: its output pushes its slider the
                         other way and its encoder counts the other way (what a wrong
                         hal.umac.motors.sign looks like to the host)
    swap:a,b             motors a and b sit on each other's sliders, encoder and output (what
                         swapped entries of hal.umac.motors.numbers look like)
    scale:motor:factor   the motor's encoder gives ``factor`` times the configured counts per
                         metre (hal.umac.motors.counts_per_metre off by that factor)
    offset:motor:metres  the encoder's zero sits ``metres`` further along the slider: the host
                         reads the slider that much short (hal.umac.motors.offset_m off by it)

They change the card's motor-to-slider mapping and its per-slider encoder parameters
(:mod:`sim_hal.emulator_servo` ``SP_SIGN``, ``SP_CPM``, ``SP_OFFSET``); the plant is unchanged.
"""

from __future__ import annotations

__all__ = ["WIRING_KINDS", "parse_wiring", "apply_wiring"]

WIRING_KINDS = ("sign", "swap", "scale", "offset")


def _motor(spec: str, text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise ValueError(f"wiring {spec!r}: motor {text!r} must be a number in 1..32") from None
    if not 1 <= n <= 32:
        raise ValueError(f"wiring {spec!r}: motor {n} must be in 1..32")
    return n


def parse_wiring(spec: str) -> tuple[str, tuple]:
    """``(kind, args)`` of a wiring spec; ValueError naming the spec and what is allowed."""
    kind, _, rest = str(spec).strip().partition(":")
    parts = rest.split(":") if rest else []
    if kind not in WIRING_KINDS:
        raise ValueError(f"wiring {spec!r}: kind must be one of {', '.join(WIRING_KINDS)}")
    if kind == "sign" and len(parts) == 1:
        return kind, (_motor(spec, parts[0]),)
    if kind == "swap" and len(parts) == 1 and len(parts[0].split(",")) == 2:
        a, b = (_motor(spec, x) for x in parts[0].split(","))
        if a == b:
            raise ValueError(f"wiring {spec!r}: swap needs two different motors")
        return kind, (a, b)
    if kind in ("scale", "offset") and len(parts) == 2:
        try:
            value = float(parts[1])
        except ValueError:
            raise ValueError(f"wiring {spec!r}: {parts[1]!r} must be a number") from None
        if kind == "scale" and not 0.5 <= value <= 2.0:
            raise ValueError(f"wiring {spec!r}: factor must be in [0.5, 2]")
        if kind == "offset" and not abs(value) <= 0.1:
            raise ValueError(f"wiring {spec!r}: offset must be within +-0.1 m")
        return kind, (_motor(spec, parts[0]), value)
    raise ValueError(f"wiring {spec!r}: expected sign:motor, swap:a,b, scale:motor:factor or "
                     "offset:motor:metres")


def apply_wiring(card, wiring) -> None:
    """Apply ``(kind, args)`` items to a freshly built :class:`sim_hal.emulator_card.Card`."""
    from sim_hal import emulator_servo as S
    if not wiring:
        return
    sp = card.sp
    for kind, args in wiring:
        n = int(args[0])
        if n not in card.numbers:
            raise ValueError(f"wiring {kind}:{args}: motor {n} drives no slider "
                             f"(hal.umac.motors.numbers = {card.numbers})")
        i = card.motors[n].slider
        if kind == "sign":
            sp[S.SP_SIGN + i] = -sp[S.SP_SIGN + i]
        elif kind == "scale":
            sp[S.SP_CPM + i] *= float(args[1])
        elif kind == "offset":
            sp[S.SP_OFFSET + i] += float(args[1])
        elif kind == "swap":
            b = int(args[1])
            if b not in card.numbers:
                raise ValueError(f"wiring swap: motor {b} drives no slider")
            j = card.motors[b].slider
            card.motors[n].slider, card.motors[b].slider = j, i
            card.sliders[i], card.sliders[j] = b, n
    card._measure()
    for m in card.motors.values():
        m.target = m.counts
