"""The PMAC Ethernet codec: headers, the reply stream parser and the request stream parser.

The parsers are fed byte by byte, in random splits and with coalesced frames; every split of
a stream must give the same replies as the whole stream.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs

from hal.umac import card_side
from hal.umac import protocol as P

K = P.ReplyKind


# ----------------------------------------------------------------------------- headers
def test_header_fields_and_wlength_is_big_endian():
    h = P.build_header(0x40, 0xBF, 0x1234, 0x5678, 0x0102, byteorder="little")
    assert len(h) == P.HEADER_SIZE == 8
    assert h[0] == 0x40 and h[1] == 0xBF
    assert h[2:4] == bytes([0x34, 0x12]) and h[4:6] == bytes([0x78, 0x56])
    assert h[6:8] == bytes([0x01, 0x02])            # wLength: big-endian in both orders
    hb = P.build_header(0x40, 0xBF, 0x1234, 0x5678, 0x0102, byteorder="big")
    assert hb[2:4] == bytes([0x12, 0x34]) and hb[6:8] == h[6:8]


@pytest.mark.parametrize("kwargs, name", [
    (dict(request_type=256, request=0xBF), "request_type"),
    (dict(request_type=0x40, request=-1), "request"),
    (dict(request_type=0x40, request=0xBF, wvalue=70000), "wvalue"),
    (dict(request_type=0x40, request=0xBF, wlength=1 << 16), "wlength"),
])
def test_header_rejects_out_of_range_fields(kwargs, name):
    with pytest.raises(ValueError, match=name):
        P.build_header(**kwargs)
    with pytest.raises(ValueError, match="byteorder"):
        P.build_header(0x40, 0xBF, byteorder="middle")


def test_request_builders_use_the_documented_types_codes_and_lengths():
    cmd = P.getresponse_request("#1P#2P")
    assert cmd[:2] == bytes([P.VR_DOWNLOAD, 0xBF]) and cmd[8:] == b"#1P#2P"
    assert int.from_bytes(cmd[6:8], "big") == 6 and cmd[2:6] == bytes(4)
    assert P.getbuffer_request()[:2] == bytes([P.VR_UPLOAD, 0xC5])
    assert int.from_bytes(P.getbuffer_request()[6:8], "big") == 1400
    assert P.readready_request() == bytes([0xC0, 0xC2, 0, 0, 0, 0, 0, 2])
    assert P.flush_request() == bytes([0x40, 0xB3, 0, 0, 0, 0, 0, 0])
    big, little = (P.ctrl_response_request(0x0B, byteorder=o) for o in ("big", "little"))
    assert big[:2] == little[:2] == bytes([0xC0, 0xC4])
    assert big[2:4] == b"\x00\x0b" and little[2:4] == b"\x0b\x00"
    for req in (cmd, P.getbuffer_request(), P.readready_request(), P.flush_request(), big):
        assert P.REQUEST_TYPES[req[1]] == req[0]


def test_getresponse_rejects_bad_lines():
    with pytest.raises(ValueError, match="length"):
        P.getresponse_request("P" * (P.MAX_REQUEST_DATA + 1))
    with pytest.raises(ValueError, match="CR/LF"):
        P.getresponse_request("ver\rcid")
    with pytest.raises(ValueError, match="ASCII"):
        P.getresponse_request("P1=\u00e9".encode("latin-1"))
    with pytest.raises(ValueError, match="max_len"):
        P.getbuffer_request(0)
    with pytest.raises(ValueError, match="char"):
        P.ctrl_response_request(0x41)


# ----------------------------------------------------------------------------- replies
# one stream: (request, reply bytes, expected kind, expected lines, expected error code)
STREAM = [
    (P.VR_PMAC_GETRESPONSE, b"25\r50\r75\r\x06", K.OK, ("25", "50", "75"), 0),
    (P.VR_PMAC_FLUSH, b"@", K.BYTES, (), 0),
    (P.VR_PMAC_GETRESPONSE, b"1.947\r\x07ERR003\r", K.ERROR, ("1.947",), 3),
    (P.VR_PMAC_READREADY, b"\x01\x00", K.BYTES, (), 0),
    (P.VR_PMAC_GETRESPONSE, b"\x06", K.OK, (), 0),
    (P.VR_PMAC_GETRESPONSE, b"\x02PLC says hi\r7\r\x06", K.OK, ("7",), 0),
    (P.VR_CTRL_RESPONSE, b"1 2 3 4 5 6 7 8\r\x06", K.OK, ("1 2 3 4 5 6 7 8",), 0),
    (P.VR_PMAC_GETBUFFER, b"\x00", K.EMPTY, (), 0),
    (P.VR_PMAC_GETRESPONSE, b"\n12\r\n-3.5\r\x06", K.OK, ("12", "-3.5"), 0),
]


def _parse_in_pieces(pieces, stream=STREAM, **kw):
    parser = P.ReplyParser(**kw)
    for request, *_ in stream:
        parser.expect(request)
    out = []
    for piece in pieces:
        out.extend(parser.feed(piece))
    return out, parser


def _check_stream(replies):
    assert [(r.kind, r.lines, r.error_code) for r in replies] == [
        (kind, lines, code) for _, _, kind, lines, code in STREAM]
    assert replies[1].data == b"@" and replies[3].data == b"\x01\x00"
    assert replies[5].stx_lines == ("PLC says hi",)
    assert [r.request for r in replies] == [req for req, *_ in STREAM]


def test_whole_stream_in_one_segment():
    replies, parser = _parse_in_pieces([b"".join(s[1] for s in STREAM)])
    _check_stream(replies)
    assert parser.pending == 0 and not parser.busy


def test_stream_fed_byte_by_byte():
    data = b"".join(s[1] for s in STREAM)
    replies, _ = _parse_in_pieces([data[i:i + 1] for i in range(len(data))])
    _check_stream(replies)


def test_stream_in_seeded_random_splits():
    data = b"".join(s[1] for s in STREAM)
    rng = np.random.default_rng(7)
    for _ in range(200):
        cuts = np.sort(rng.choice(np.arange(1, len(data)), size=rng.integers(1, 12),
                                  replace=False))
        pieces = [data[a:b] for a, b in zip([0, *cuts], [*cuts, len(data)])]
        replies, _ = _parse_in_pieces(pieces)
        _check_stream(replies)


_line = hs.text(alphabet=hs.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=30)


@settings(max_examples=60, deadline=None)
@given(lines=hs.lists(_line, max_size=8), err=hs.sampled_from([0, 1, 3, 19]),
       cuts=hs.lists(hs.integers(0, 400), max_size=6))
def test_formatted_replies_parse_back_in_any_split(lines, err, cuts):
    data = card_side.format_text_reply(lines, error_code=err)
    pieces, last = [], 0
    for c in sorted(set(min(c, len(data)) for c in cuts)):
        pieces.append(data[last:c])
        last = c
    pieces.append(data[last:])
    parser = P.ReplyParser()
    parser.expect(P.VR_PMAC_GETRESPONSE)
    replies = [r for p in pieces for r in parser.feed(p)]
    assert len(replies) == 1
    assert replies[0].kind == (K.ERROR if err else K.OK)
    assert replies[0].lines == tuple(lines) and replies[0].error_code == err


def test_error_followed_by_ack_when_configured():
    data = b"5\r\x07ERR012\r\x06" + b"9\r\x06"
    stream = [(P.VR_PMAC_GETRESPONSE,), (P.VR_PMAC_GETRESPONSE,)]
    replies, parser = _parse_in_pieces([data], stream, error_ack=True)
    assert [(r.kind, r.lines, r.error_code) for r in replies] == [
        (K.ERROR, ("5",), 12), (K.OK, ("9",), 0)]
    # without error_ack the same bytes leave a stray ACK: an extra empty reply (a desync
    # that the backend's reply-count check catches)
    replies, _ = _parse_in_pieces([data], stream + [(P.VR_PMAC_GETRESPONSE,)])
    assert [r.kind for r in replies] == [K.ERROR, K.OK, K.OK]
    assert replies[1].lines == ()


def test_garbage_inside_a_reply_is_framed_and_flagged():
    replies, parser = _parse_in_pieces([b"12\xff\xfe\r\x06"], [(P.VR_PMAC_GETRESPONSE,)])
    assert len(replies) == 1 and replies[0].kind == K.GARBAGE
    assert "0xff" in replies[0].detail and parser.pending == 0


def test_bytes_nobody_asked_for_are_garbage():
    parser = P.ReplyParser()
    replies = parser.feed(b"\x06stale\r\x06")
    assert len(replies) == 1 and replies[0].kind == K.GARBAGE and replies[0].request == 0


def test_long_reply_continues_with_getbuffer():
    lines = [f"{i:09d}" for i in range(300)]               # 3000 bytes with CRs
    data = card_side.format_text_reply(lines)
    parser = P.ReplyParser()
    parser.expect(P.VR_PMAC_GETRESPONSE)
    out = parser.feed(data[:P.MAX_CHUNK])
    assert [r.kind for r in out] == [K.MORE] and parser.busy
    assert list(out[0].lines) == lines[:len(out[0].lines)]
    rest, final = data[P.MAX_CHUNK:], []
    while rest:
        parser.expect(P.VR_PMAC_GETBUFFER)
        chunk, rest = rest[:P.MAX_CHUNK], rest[P.MAX_CHUNK:]
        got = [r for i in range(len(chunk)) for r in parser.feed(chunk[i:i + 1])]
        final.extend(got)
    assert [r.kind for r in final] == [K.MORE, K.OK]
    assert list(final[-1].lines) == lines and not parser.busy


def test_readready_may_be_asked_while_a_long_reply_waits():
    lines = [f"{i:06d}" for i in range(250)]
    data = card_side.format_text_reply(lines)
    parser = P.ReplyParser()
    parser.expect(P.VR_PMAC_GETRESPONSE)
    assert parser.feed(data[:P.MAX_CHUNK])[0].kind == K.MORE
    parser.expect(P.VR_PMAC_READREADY)
    ready = parser.feed(b"\x01")                              # split 2-byte answer
    ready += parser.feed(b"\x00")
    assert [(r.kind, r.data) for r in ready] == [(K.BYTES, b"\x01\x00")]
    parser.expect(P.VR_PMAC_GETBUFFER)
    final = parser.feed(data[P.MAX_CHUNK:])
    assert final[-1].kind == K.OK and list(final[-1].lines) == lines


def test_bytes_before_getbuffer_is_asked_for_are_garbage():
    parser = P.ReplyParser()
    parser.expect(P.VR_PMAC_GETRESPONSE)
    out = parser.feed(b"A" * 10 + b"\r" + b"B" * (P.MAX_CHUNK - 11) + b"C\r\x06")
    assert [r.kind for r in out] == [K.MORE, K.GARBAGE]


def test_garbage_flood_is_bounded_and_reported():
    parser = P.ReplyParser(max_reply=4 * P.MAX_CHUNK)
    parser.expect(P.VR_PMAC_GETRESPONSE)
    flood = bytes(np.random.default_rng(3).integers(0x80, 0x100, 200_000, dtype=np.uint8))
    out, feeds = [], 0
    for i in range(0, len(flood), 4096):
        out.extend(parser.feed(flood[i:i + 4096]))
        feeds += 1
        assert len(parser._line) <= parser.max_line
    assert out and all(r.kind == K.GARBAGE for r in out)
    # the expected reply ends as GARBAGE within its first chunk; later bytes are reported
    # once per feed, never stored
    assert out[0].request == P.VR_PMAC_GETRESPONSE and parser.pending == 0
    assert len(out) <= feeds + 1 and all(len(r.data) <= 64 for r in out)
    # a printable flood without terminator: a full chunk asks for GETBUFFER; the continued
    # line then exceeds the line bound and the reply ends as GARBAGE
    parser.expect(P.VR_PMAC_GETRESPONSE)
    out = parser.feed(b"7" * 50_000)
    assert [r.kind for r in out] == [K.MORE, K.GARBAGE] and len(parser._line) <= parser.max_line
    parser.reset()
    parser.expect(P.VR_PMAC_GETRESPONSE)
    assert parser.feed(b"7" * P.MAX_CHUNK)[0].kind == K.MORE
    parser.expect(P.VR_PMAC_GETBUFFER)
    out = parser.feed(b"7" * P.MAX_CHUNK)
    assert out[0].kind == K.GARBAGE and "line longer" in out[0].detail


def test_reset_forgets_partial_replies():
    parser = P.ReplyParser()
    parser.expect(P.VR_PMAC_GETRESPONSE)
    assert parser.feed(b"12\r3") == [] and parser.busy
    parser.reset()
    assert parser.pending == 0 and not parser.busy
    parser.expect(P.VR_PMAC_GETRESPONSE)
    assert parser.feed(b"4\r\x06")[0].lines == ("4",)


# ----------------------------------------------------------------------------- requests
def _requests():
    return [P.getresponse_request("I3=2 I6=1 ver"), P.flush_request(), P.readready_request(),
            P.getbuffer_request(700), P.ctrl_response_request(0x10, byteorder="little"),
            P.getresponse_request(""), P.getresponse_request("#1O12.5#2O-3 M0 #1P#2P#3P#4P")]


def _check_requests(reqs):
    assert [r.request for r in reqs] == [0xBF, 0xB3, 0xC2, 0xC5, 0xC4, 0xBF, 0xBF]
    assert reqs[0].payload == b"I3=2 I6=1 ver" and reqs[5].payload == b""
    assert reqs[3].wlength == 700 and reqs[4].wvalue == 0x10
    assert reqs[6].payload.endswith(b"#4P") and not any(r.error for r in reqs)


def test_request_parser_whole_and_byte_by_byte():
    data = b"".join(_requests())
    _check_requests(card_side.RequestParser(byteorder="little").feed(data))
    parser = card_side.RequestParser(byteorder="little")
    _check_requests([r for i in range(len(data)) for r in parser.feed(data[i:i + 1])])


def test_request_parser_random_splits():
    data = b"".join(_requests())
    rng = np.random.default_rng(11)
    for _ in range(100):
        parser = card_side.RequestParser(byteorder="little")
        pos, reqs = 0, []
        while pos < len(data):
            step = int(rng.integers(1, 40))
            reqs.extend(parser.feed(data[pos:pos + step]))
            pos += step
        _check_requests(reqs)


def test_request_parser_byteorder_decides_wvalue():
    req = P.ctrl_response_request(0x0B, byteorder="big")
    assert card_side.RequestParser(byteorder="big").feed(req)[0].wvalue == 0x0B
    assert card_side.RequestParser(byteorder="little").feed(req)[0].wvalue == 0x0B00


def test_request_parser_rejects_garbage_and_recovers():
    parser = card_side.RequestParser()
    out = parser.feed(b"\x11\x22garbage!" + P.flush_request())
    assert len(out) == 1 and "RequestType" in out[0].error
    assert parser.feed(P.flush_request())[0].request == P.VR_PMAC_FLUSH
    too_long = P.build_header(0x40, 0xBF, 0, 0, P.MAX_REQUEST_DATA + 1)
    assert "wLength" in parser.feed(too_long)[0].error


def test_request_parser_buffer_is_bounded():
    parser = card_side.RequestParser(max_buffer=1000)
    header = P.build_header(0x40, 0xBF, 0, 0, 1400)       # a frame larger than the bound
    assert parser.feed(header + b"x" * 900) == [] and len(parser._buf) == 908
    out = parser.feed(b"x" * 200)
    assert len(out) == 1 and "buffered" in out[0].error and len(parser._buf) == 0
    assert parser.feed(P.flush_request())[0].request == P.VR_PMAC_FLUSH


def test_cycle_request_equals_the_checked_request():
    rng = np.random.default_rng(7)
    for _ in range(200):
        vals = rng.uniform(-100, 100, size=4)
        line = (f"P100={int(rng.integers(1, 10**6))} M0 "
                + "".join(f"#{n}O{v:.4f}" for n, v in zip((1, 2, 3, 4), vals)) + " #1P#2P#3P#4P")
        assert P.getresponse_cycle_request(line) == P.getresponse_request(line)
