"""The per-cycle codec's fast paths give the very bytes and replies of the checked, general paths.

* Encode: :func:`hal.umac.protocol.getresponse_cycle_request` of the backend's cycle line equals
  :func:`getresponse_request` (every check) on many random cycles (heartbeats, forces at and
  beyond saturation, -0.0, tiny values).
* Decode: a reply fed in one chunk (the one-step path for a plain ACK-terminated reply) gives
  the same :class:`Reply` as the byte-wise state machine (the same bytes fed one at a time), and
  the same as the one-step parse it replaced (``_plain_v1`` below, the previous code), on many
  random replies: the card's well-formed cycle replies, and mutations of them (control bytes,
  non-ASCII, missing ACK, error lines, over-long lines, too many lines).
"""

from __future__ import annotations

import os
import re

import numpy as np
import pytest

from hal.umac import card_side
from hal.umac import protocol as proto

#: 2000 cycles and 1500 replies in the default run (half of them mutated: ~75 per mutation
#: class); ``RTCTL_FUZZ_SCALE=4`` gives 8000 and 6000.
SCALE = float(os.environ.get("RTCTL_FUZZ_SCALE", "1"))
N_CYCLES = int(2000 * SCALE)
N_REPLIES = int(1500 * SCALE)


def _plain_v1(data: bytes, max_reply: int, max_line: int, request: int):
    """The one-step parse of the previous code (a plain reply, or None for the general path)."""
    n = len(data)
    if n > proto.MAX_CHUNK or n > max_reply or re.compile(
            rb"(?:[\x20-\x7e]*\r)*\x06").fullmatch(data) is None:
        return None
    lines = bytes(data[:-1]).decode("ascii").split("\r")[:-1]
    if len(lines) > proto.MAX_LINES or (lines and max(map(len, lines)) > max_line):
        return None
    return proto.Reply(proto.ReplyKind.OK, request, tuple(lines))


def _fmt_write():
    from rtctl.config import load_default
    from hal.umac.backend import UmacHardware
    from rtctl.config import build_core_arrays
    cfg = load_default()
    hw = UmacHardware.from_config(cfg, build_core_arrays(cfg).model, 1.0 / 2000.0)
    return hw._fmt_write


def test_cycle_request_bytes_equal_the_checked_request():
    fmt = _fmt_write()
    rng = np.random.default_rng(1)
    specials = [0.0, -0.0, 100.0, -100.0, 1e-9, -1e-9, 0.00005, -0.00005, 99.99995, 12.34565]
    for k in range(N_CYCLES):
        if k < len(specials):
            p = [specials[k]] * 4
        else:
            p = list(rng.uniform(-120.0, 120.0, 4) * rng.choice([1.0, 1e-3, 1e-6], 4))
        hb = int(rng.integers(1, 1_000_000))
        line = fmt % (hb, p[0], p[1], p[2], p[3])
        assert proto.getresponse_cycle_request(line) == proto.getresponse_request(line), line


def _card_reply(rng) -> list[str]:
    lines = [str(int(rng.integers(0, 2**24)))]
    for _ in range(4):
        c = rng.normal(0.0, 1e5)
        lines.append(f"{c:.5f}".rstrip("0").rstrip("."))
    lines += [f"{int(rng.integers(0, 2**48)):012X}" for _ in range(4)]
    return lines


def _mutate(rng, data: bytes) -> bytes:
    b = bytearray(data)
    r = rng.random()
    if r < 0.2:
        b[int(rng.integers(0, len(b)))] = int(rng.integers(0, 256))     # any byte anywhere
    elif r < 0.3:
        b = b[:-1]                                                       # no ACK yet
    elif r < 0.4:
        b[-1:] = b"\x07ERR003\r"                                          # an error line
    elif r < 0.5:
        b[0:0] = b"7" * int(rng.integers(1300, 1500)) + b"\r"             # a very long line
    elif r < 0.6:
        b[0:0] = b"1\r" * int(rng.integers(500, 700))                     # many lines
    elif r < 0.7:
        b[0:0] = b"\x02SEND text\r"                                       # a PLC SEND line
    elif r < 0.8:
        b = b"\x06"                                                      # no data lines
    elif r < 0.9:
        b[int(rng.integers(0, len(b)))] = 0x0A                           # a LF (skipped)
    return bytes(b)


@pytest.mark.parametrize("max_line", [proto.MAX_CHUNK, 8])
def test_one_step_reply_parse_equals_the_bytewise_parse_and_the_previous_code(max_line):
    rng = np.random.default_rng(2 + max_line)
    fast, slow = proto.ReplyParser(max_line=max_line), proto.ReplyParser(max_line=max_line)
    n_plain = 0
    for k in range(N_REPLIES):
        data = card_side.format_text_reply(_card_reply(rng))
        if k % 2:
            data = _mutate(rng, data)
        fast.reset()
        slow.reset()
        fast.expect(proto.VR_PMAC_GETRESPONSE)
        slow.expect(proto.VR_PMAC_GETRESPONSE)
        old = _plain_v1(data, fast.max_reply, max_line, proto.VR_PMAC_GETRESPONSE)
        new = fast._plain(data)
        assert new == old, data                      # the same reply, or both decline
        if new is None:
            got = fast.feed(data)                    # (the general path, unchanged)
        else:
            n_plain += 1
            got = [new]
        want = []
        for i in range(len(data)):
            want += slow.feed(data[i:i + 1])
        # bytes nobody asked for come back as one GARBAGE per feed call: compare the rest
        if not any(r.kind == proto.ReplyKind.GARBAGE for r in want):
            assert got == want, data
            assert (fast.pending, fast.busy) == (slow.pending, slow.busy), data
    assert n_plain > N_REPLIES // 20, n_plain       # the one-step path was exercised
