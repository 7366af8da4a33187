"""The card link the bring-up tools (``rtctl probe``, ``rtctl commission``) share.

Both connect through :class:`hal.umac.backend.UmacHardware` (``configure()``: I3/I6/I4, ver,
cid, I10, each motor's settings, the output M-variable definitions, the heartbeat PLC, the
amplifiers, the encoders) and then speak to the card on its link directly: the backend's own
cycle line (:func:`cycle_line`) and a few start-up queries (:func:`query`). Their exit paths go
through :func:`guarded`: the stop signals (SIGINT, SIGTERM, SIGHUP, SIGQUIT, SIGTSTP) raise
:class:`Stopped` wherever the tool is, and every exit (a normal end, a fault, an exception, a
signal, a lost link) closes the backend, which zeroes the outputs, kills the motors (``#nK``)
and reads the amplifiers back off (``stop_confirmed``).
"""

from __future__ import annotations

import contextlib
import signal
import time
from collections import namedtuple
from collections.abc import Iterator

from hal.interface import HalError
from hal.umac import protocol as proto
from hal.umac.backend import STATUS_AMP_ENABLED, UmacHardware
from hal.umac.cycle import cycle_fields
from rtctl.runtime.loop import STOP_SIGNALS

__all__ = ["Stopped", "guarded", "query", "query_numbers", "amplifiers_on", "cycle_line",
           "cycle_reply", "exchange", "connect"]


class Stopped(Exception):
    """A stop signal arrived: the tool ends through the safe stop (exit 128 + ``signum``)."""

    def __init__(self, signum: int) -> None:
        self.signum = int(signum)
        super().__init__(f"stopped by {signal.Signals(signum).name}")


def _raise(signum, frame) -> None:  # noqa: ARG001 - signal handler signature
    raise Stopped(signum)


@contextlib.contextmanager
def guarded(hw: UmacHardware, signals: bool = True) -> Iterator[UmacHardware]:
    """Stop signals raise :class:`Stopped`; on every exit ``hw.close()`` (zero, ``#nK``,
    amplifiers read back off). ``signals`` only in the main thread."""
    old = {}
    if signals:
        old = {s: signal.signal(s, _raise) for s in STOP_SIGNALS}
    try:
        yield hw
    finally:
        try:
            # a second signal during the stop must not cut it short
            for s in old:
                signal.signal(s, signal.SIG_IGN)
            hw.close()
        finally:
            for s, h in old.items():
                signal.signal(s, h)


def connect(cfg, model, period_s: float) -> UmacHardware:
    """``UmacHardware.from_config(...)`` configured (INACTIVE: nothing enabled)."""
    hw = UmacHardware.from_config(cfg, model, period_s)
    hw.configure()
    return hw


def exchange(hw: UmacHardware, request: bytes, timeout_s: float):
    """One request on the backend's link; the replies, or an int ``HAL_*`` status."""
    return hw.transport.exchange(request, hw.parser,
                                 hw.clock() + int(timeout_s * 1e9))


def _resync(hw: UmacHardware, what: str) -> None:
    """Resynchronise a latched link before a start-up query (HalError if it fails)."""
    if hw.transport.latched and hw.transport.reset(hw.parser, timeout_s=hw._setup_s):
        raise HalError(f"{what}: no sync with the card ({hw.transport.latch_reason})")


def query(hw: UmacHardware, line: str, n_lines: int | None, what: str) -> list[str]:
    """One start-up query through the backend's checked exchange; HalError unless the card
    answers OK with ``n_lines`` lines."""
    _resync(hw, what)
    return hw._query(line, n_lines, what)


def query_numbers(hw: UmacHardware, names: list[str], what: str) -> list[float]:
    """The values of card variables ``names`` (one query)."""
    _resync(hw, what)
    return hw._query_numbers(names, what)


def amplifiers_on(hw: UmacHardware) -> list[int]:
    """Motor numbers whose amplifier reads back enabled (``#n?``)."""
    _resync(hw, "amplifier status")
    words = hw._read_statuses("amplifier status")
    return [n for n, w in zip(hw.numbers, words) if w & STATUS_AMP_ENABLED]


def cycle_line(hw: UmacHardware, dac=None) -> str:
    """The backend's per-cycle line with a new heartbeat: with the outputs ``dac`` (4 DAC
    values, the write form), or the read-only form (``dac`` None)."""
    if dac is None:
        return hw._fmt_read % hw._next_heartbeat()
    return hw._fmt_write % ((hw._next_heartbeat(),) + tuple(float(d) for d in dac))


#: :func:`cycle_reply`'s fields: ``counts`` (positions [counts]), the PLC's kill latch
#: ``tripped`` and the status ``words`` ([] without ``read_status``)
CycleRead = namedtuple("CycleRead", "counts tripped words")


def cycle_reply(hw: UmacHardware, reply, what: str) -> CycleRead:
    """The :data:`CycleRead` of the reply to the last :func:`cycle_line`. HalError naming
    ``what`` for a reply that is not a whole cycle reply, or not this line's (the heartbeat it
    reads back is not the one the line wrote: a stale reply)."""
    lines = reply.lines
    if reply.kind != proto.ReplyKind.OK or len(lines) != hw.n_reply:
        raise HalError(f"{what}: unexpected cycle reply {reply.kind.name} {list(lines)!r}")
    try:
        _, counts, tripped, echo, words = cycle_fields(lines)
    except (ValueError, OverflowError) as exc:
        raise HalError(f"{what}: unreadable cycle reply {list(lines)!r}") from exc
    if echo != hw._hb:
        raise HalError(f"{what}: stale reply: it reads back heartbeat {echo:g} where the line "
                       f"wrote {hw._hb}")
    return CycleRead(list(counts), tripped, words)


def wall_sleep(seconds: float) -> None:
    """``time.sleep`` for positive durations (the default sleeper)."""
    if seconds > 0:
        time.sleep(seconds)
