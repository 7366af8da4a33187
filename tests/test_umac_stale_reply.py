"""A stale cycle reply is refused on its content: the heartbeat it reads back.

The backend's cycle line writes the heartbeat and reads it back (``R_ECHO`` in
:mod:`hal.umac.cycle`), so a reply names the request it answers. A reply that reads back
another value (a reply that came after its deadline, a card one reply behind, bytes that were
waiting before the request) trips with ``HAL_PROTOCOL`` on both paths: the compiled decode
(``_accept``) and the general one (``_parse``). End to end, the emulator's ``lag`` fault (every
reply the one due to the line before) is in ``tests/test_fault_matrix_umac.py``; here the
check itself, and a stale reply that arrives after the request went out, which no check of the
socket before the send can see.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from hal.interface import HAL_FAULT_MASK, HAL_PROTOCOL, HalState
from hal.umac import card_side
from hal.umac import protocol as P
from hal.umac.backend import UmacHardware
from hal.umac.cycle import R_ECHO, R_TRIPPED, R_WORDS
from rtctl.config.build import build_core_arrays
from rtctl.config.loader import load_default
from test_umac_transport import ScriptServer, _link

STATUS_OK = f"{(1 << 23) | (1 << 19) | (1 << 18):06X}{0:06X}"   # activated, enabled, open loop


@pytest.fixture
def hw():
    cfg = load_default()
    hw = UmacHardware.from_config(cfg, build_core_arrays(cfg).model, 0.01)
    hw.state, hw._servo, hw._servo_active = HalState.ACTIVE, 100, True
    return hw


def _lines(servo: int, echo: int) -> list[str]:
    lines = [str(servo), "1000", "-2000", "3000", "-4000", "0", str(echo)]
    return lines + [STATUS_OK] * (R_WORDS + 4 - len(lines))


def test_the_reply_layout_reads_back_the_heartbeat_variable(hw):
    """Each reply line at its index: the line's queries after the heartbeat assignment, one
    reply line each (``#1P#2P`` are two queries)."""
    for fmt in (hw._fmt_read, hw._fmt_write):
        words = fmt.split()
        assert words[0] == "P100=%d"
        queries = [q for w in words[1:] if "=" not in w
                   for q in w.replace("#", " #").split()]
        assert len(queries) == hw.n_reply == R_WORDS + 4
        assert queries[R_TRIPPED] == "P101" and queries[R_ECHO] == "P100"
        assert queries[0] == "M0" and queries[R_WORDS:] == ["#1?", "#2?", "#3?", "#4?"]


def _feed(hw, lines, path: str) -> int:
    """One cycle reply through the general path (``_parse``) or the compiled one (the decode
    kernel on a bound buffer, then ``_accept``)."""
    if path == "general":
        return hw._parse(lines)
    data = np.frombuffer(card_side.format_text_reply(lines), dtype=np.uint8)
    buf = np.zeros(4096, dtype=np.uint8)
    buf[:data.shape[0]] = data
    hw._reply.bind(buf)
    assert hw._reply.decode(buf, data.shape[0]) >= 0, "the reply left the fast path"
    return hw._accept()


@pytest.mark.parametrize("path", ["general", "compiled"])
def test_a_reply_that_reads_back_another_heartbeat_trips(hw, path):
    hw._hb = 41

    def feed(lines) -> int:
        return _feed(hw, lines, path)
    assert feed(_lines(101, 41)) & HAL_FAULT_MASK == 0 and hw.state == HalState.ACTIVE
    hw._hb = 42
    assert feed(_lines(102, 41)) == HAL_PROTOCOL        # the previous request's reply
    assert hw.state == HalState.ERROR
    assert "stale reply" in hw.error and "heartbeat 41" in hw.error and "wrote 42" in hw.error


def test_both_decode_paths_flag_the_same_status_lines(hw):
    """A status word without the amplifier-enabled bit, on motor 3: the same flag bit (its
    reply line's) from the kernel and from the general path, and the same trip."""
    hw._hb = 5
    lines = _lines(101, 5)
    lines[R_WORDS + 2] = f"{1 << 23:06X}{0:06X}"             # activated, amplifier off
    flags = []
    for path in ("compiled", "general"):
        hw.state, hw._servo, hw.error = HalState.ACTIVE, 100, None
        assert _feed(hw, lines, path) & HAL_FAULT_MASK
        flags.append(hw._reply.flags)
    assert flags[0] == flags[1] == 1 << (R_WORDS + 2), flags


def test_a_stale_reply_that_arrives_after_the_request_is_refused():
    """A card a reply behind: it answers the second line, once that has reached it, with a
    late copy of its reply to the first (the socket was empty when the request was sent, so
    no check before the send could see it). The backend refuses it and latches. The reply
    deadline is 4 s (period 2 s, fraction 2): nothing a loaded machine does to a loopback
    exchange reaches it."""
    cfg = load_default(["hal.umac.exchange_timeout_fraction=2.0"])
    hw = UmacHardware.from_config(cfg, build_core_arrays(cfg).model, 2.0)
    second = threading.Event()
    seen = []

    def handler(req, conn):
        if req.request != P.VR_PMAC_GETRESPONSE or not req.payload.startswith(b"P100="):
            return ScriptServer.echo(req, conn)
        seen.append(req.payload)
        echo = req.payload.split()[0].split(b"=")[1].decode()
        if len(seen) == 1:
            return [(0, card_side.format_text_reply(_lines(201, int(echo))))]
        second.set()
        first_echo = seen[0].split()[0].split(b"=")[1].decode()
        late = card_side.format_text_reply(_lines(201, int(first_echo)))
        return [(0, late)]                        # the late copy, and nothing else
    srv = ScriptServer(handler)
    try:
        hw.transport = _link(srv)
        hw._reply.bind(hw.transport._array)
        hw.state = HalState.INACTIVE
        assert hw._deadline_ns >= 4 * 10**9
        assert hw._exchange_read() & HAL_FAULT_MASK == 0, hw.error
        assert hw._exchange_read() == HAL_PROTOCOL
        assert second.is_set() and hw.state == HalState.ERROR
        assert "stale reply" in hw.error, hw.error
    finally:
        srv.close()


def test_the_bring_up_tools_refuse_a_stale_cycle_reply(hw):
    """``rtctl probe`` and ``rtctl commission`` read their cycle replies through
    ``cycle_reply``: the same echo check, a HalError naming the tool."""
    from hal.interface import HalError
    from rtctl.bringup.bringup_link import cycle_line, cycle_reply

    def reply(lines):
        (r,) = _parsed(lines)
        return r
    cycle_line(hw)
    counts, tripped, words = cycle_reply(hw, reply(_lines(5, hw._hb)), "probe")
    assert counts == [1000.0, -2000.0, 3000.0, -4000.0] and tripped == 0.0 and len(words) == 4
    with pytest.raises(HalError, match=r"probe: stale reply: it reads back heartbeat"):
        cycle_reply(hw, reply(_lines(5, hw._hb - 1)), "probe")


def _parsed(lines):
    parser = P.ReplyParser()
    parser.expect(P.VR_PMAC_GETRESPONSE)
    return parser.feed(card_side.format_text_reply(lines))
