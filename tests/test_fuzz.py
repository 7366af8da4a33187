"""Fuzzing of everything that parses outside input: the card's reply stream, the request
stream the emulated card reads, the emulated card's command interpreter and the configuration
loader.

Properties
----------
* No input crashes a parser, hangs it (a SIGALRM watchdog bounds every input) or grows its
  buffers beyond their caps; memory over a long random stream stays bounded (tracemalloc).
* Well-formed traffic survives any split of the TCP stream: replies and requests come back
  exactly as they were built (framing identity).
* Every bad configuration (wrong type, out of range, NaN/inf, unknown key, bad choice, wrong
  list length, a section given a scalar) is rejected with :class:`ConfigErrors`, and the
  message names the file (or ``--set``), the dotted key path and the bad value.

Each hypothesis example carries a batch of inputs; the counts are asserted, not assumed. The
default run feeds 2500 inputs per parser (and 750 interpreter lines, 250 bad configurations);
``RTCTL_FUZZ_SCALE=4`` (or more) gives the full campaign (10^4 inputs per parser). The inputs
are derandomized: a run with a scale feeds the same inputs as every other run with it.
"""

from __future__ import annotations

import copy
import math
import os
import tracemalloc

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hal.umac import card_side
from hal.umac import protocol as proto
from tests.faults import time_limit

SCALE = float(os.environ.get("RTCTL_FUZZ_SCALE", "1"))
N_INPUTS = int(2_500 * SCALE)
HANG_S = 60.0         # per example: a hang guard, far beyond any machine's load
FUZZ = settings(max_examples=400, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# ----------------------------------------------------------------------------- reply stream
_TOKENS = [b"\x06", b"\r", b"\x07", b"\x07ERR003\r", b"\x07ERR\r", b"\x02", b"\x00", b"\n",
           b"\xff", b"\x40", b"\x18", b"\x7f", b"\x80", b"ERR012", b"1.947", b"-12.5"]
_PRINTABLE = st.text(alphabet=st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=40)
_token = st.one_of(
    st.sampled_from(_TOKENS),
    st.binary(max_size=48),
    _PRINTABLE.map(lambda s: s.encode("ascii")),
    st.integers(1300, 1500).map(lambda n: b"7" * n),          # around the 1400-byte chunk
)
_REPLY_REQUESTS = [proto.VR_PMAC_GETRESPONSE, proto.VR_PMAC_GETBUFFER, proto.VR_CTRL_RESPONSE,
                   proto.VR_PMAC_FLUSH, proto.VR_PMAC_READREADY, proto.VR_PMAC_SENDLINE]


BATCH = 40            # inputs per hypothesis example
EXAMPLES = -(-N_INPUTS // BATCH)


def _mutated(rng, pool: list[bytes], max_tokens: int = 24) -> bytes:
    """A stream of tokens drawn from ``pool`` (the example's material and the fixed tokens),
    with random bytes sprinkled in."""
    parts = []
    for _ in range(int(rng.integers(0, max_tokens + 1))):
        r = rng.random()
        if r < 0.15:
            parts.append(rng.integers(0, 256, size=int(rng.integers(1, 16)), dtype=np.uint8)
                         .tobytes())
        else:
            parts.append(pool[int(rng.integers(len(pool)))])
    return b"".join(parts)


def _cuts(rng, n: int, max_cuts: int = 8) -> list[int]:
    return sorted(int(c) for c in rng.integers(0, n + 1, size=int(rng.integers(0, max_cuts + 1))))


_material = st.tuples(st.integers(0, 2**32 - 1), st.lists(_token, min_size=1, max_size=10))


def _pieces(data: bytes, cuts) -> list[bytes]:
    edges = [0, *cuts, len(data)]
    return [data[a:b] for a, b in zip(edges[:-1], edges[1:])]


def _check_reply_parser_bounds(p: proto.ReplyParser) -> None:
    assert len(p._line) <= p.max_line, len(p._line)
    assert len(p._lines) <= proto.MAX_LINES and len(p._stx) <= proto.MAX_LINES
    assert len(p._fixed) <= 2
    assert p._total <= p.max_reply + proto.MAX_CHUNK
    assert len(p._garbage) < 200


def test_reply_parser_survives_arbitrary_streams():
    count = [0]

    @settings(FUZZ, max_examples=EXAMPLES)
    @given(_material)
    def check(material):
        seed, tokens = material
        pool = tokens + _TOKENS
        for j in range(BATCH):
            rng = np.random.default_rng([seed, j])
            requests = [_REPLY_REQUESTS[int(k)] for k in
                        rng.integers(0, len(_REPLY_REQUESTS), size=int(rng.integers(0, 5)))]
            data = _mutated(rng, pool)
            p = proto.ReplyParser(error_ack=bool(rng.integers(2)))
            for r in requests:
                p.expect(r)
            got = []
            with time_limit(HANG_S):
                for piece in _pieces(data, _cuts(rng, len(data))):
                    out = p.feed(piece)
                    got += out
                    _check_reply_parser_bounds(p)
                    if any(r.kind == proto.ReplyKind.MORE for r in out):
                        p.expect(proto.VR_PMAC_GETBUFFER)
            for r in got:
                assert isinstance(r.kind, proto.ReplyKind)
                assert all(isinstance(x, str) and x.isascii() for x in r.lines)
            finished = [r for r in got if r.kind not in (proto.ReplyKind.MORE,
                                                         proto.ReplyKind.GARBAGE)]
            assert len(finished) <= len(requests)
            count[0] += 1

    check()
    assert count[0] >= N_INPUTS


def _printable(rng, max_len: int) -> str:
    n = int(rng.integers(0, max_len + 1))
    return rng.integers(0x20, 0x7F, size=n, dtype=np.uint8).tobytes().decode("ascii")


def _well_formed_replies(rng):
    """1..4 replies (FLUSH bytes, or text with 0..6 lines and maybe an ERRnnn) and their bytes."""
    error_ack = bool(rng.integers(2))
    replies, data = [], b""
    for _ in range(int(rng.integers(1, 5))):
        if rng.random() < 0.25:
            replies.append(("fixed", proto.VR_PMAC_FLUSH, [], 0))
            data += bytes((proto.FLUSH_ACK,))
            continue
        lines = [_printable(rng, 30) for _ in range(int(rng.integers(0, 7)))]
        err = int(rng.choice([0, 0, 0, 1, 3, 12, 19]))
        replies.append(("text", proto.VR_PMAC_GETRESPONSE, lines, err))
        data += card_side.format_text_reply(lines, error_code=err, error_ack=error_ack)
    return replies, error_ack, data


def test_well_formed_replies_survive_any_split():
    count = [0]

    @settings(FUZZ, max_examples=EXAMPLES)
    @given(st.integers(0, 2**32 - 1), st.integers(0, 12))
    def check(seed, max_cuts):
        for j in range(BATCH):
            rng = np.random.default_rng([seed, j])
            replies, error_ack, data = _well_formed_replies(rng)
            p = proto.ReplyParser(error_ack=error_ack)
            for _, request, _, _ in replies:
                p.expect(request)
            got = []
            with time_limit(HANG_S):
                for piece in _pieces(data, _cuts(rng, len(data), max_cuts)):
                    got += p.feed(piece)
            assert len(got) == len(replies) and p.pending == 0 and not p.busy
            for (kind, request, lines, err), r in zip(replies, got):
                assert r.request == request
                if kind == "fixed":
                    assert r.kind == proto.ReplyKind.BYTES and r.data == bytes((proto.FLUSH_ACK,))
                elif err:
                    assert r.kind == proto.ReplyKind.ERROR and r.error_code == err
                    assert list(r.lines) == lines
                else:
                    assert r.kind == proto.ReplyKind.OK and list(r.lines) == lines
            count[0] += 1

    check()
    assert count[0] >= N_INPUTS


def test_long_reply_continues_with_getbuffer_and_keeps_every_line():
    """The card sends 1400 bytes per chunk and the next only after GETBUFFER; each chunk may
    arrive in any number of TCP segments."""
    rng = np.random.default_rng(7)
    lines = [str(int(v)) for v in rng.integers(-10**9, 10**9, size=proto.MAX_LINES)]
    data = card_side.format_text_reply(lines)
    assert len(data) > 3 * proto.MAX_CHUNK
    for trial in range(20):
        p = proto.ReplyParser()
        p.expect(proto.VR_PMAC_GETRESPONSE)
        final = []
        for start in range(0, len(data), proto.MAX_CHUNK):
            chunk = data[start:start + proto.MAX_CHUNK]
            out = []
            for piece in _pieces(chunk, _cuts(rng, len(chunk), 6 * (trial > 0))):
                out += p.feed(piece)
            if out and out[-1].kind == proto.ReplyKind.MORE:
                p.expect(proto.VR_PMAC_GETBUFFER)
            final += [r for r in out if r.kind != proto.ReplyKind.MORE]
        assert len(final) == 1 and final[0].kind == proto.ReplyKind.OK
        assert list(final[0].lines) == lines


def test_reply_with_too_many_lines_is_garbage_not_growth():
    lines = ["1"] * (proto.MAX_LINES + 50)
    p = proto.ReplyParser()
    p.expect(proto.VR_PMAC_GETRESPONSE)
    out = p.feed(card_side.format_text_reply(lines))
    assert [r.kind for r in out] == [proto.ReplyKind.GARBAGE]
    assert len(out[0].lines) == proto.MAX_LINES and p.pending == 0


# ----------------------------------------------------------------------------- request stream
_REQ_CODES = [proto.VR_PMAC_GETRESPONSE, proto.VR_PMAC_GETBUFFER, proto.VR_PMAC_READREADY,
              proto.VR_PMAC_FLUSH, proto.VR_CTRL_RESPONSE, proto.VR_PMAC_SENDLINE, 0x00, 0xFF]
_header = st.builds(lambda t, c, v, i, n: bytes((t, c)) + v.to_bytes(2, "big")
                    + i.to_bytes(2, "big") + n.to_bytes(2, "big"),
                    st.sampled_from([proto.VR_DOWNLOAD, proto.VR_UPLOAD, 0x00, 0x41, 0xFF]),
                    st.sampled_from(_REQ_CODES), st.integers(0, 0xFFFF), st.integers(0, 0xFFFF),
                    st.one_of(st.integers(0, 64), st.integers(1400, 1500),
                              st.integers(0, 0xFFFF)))
_req_token = st.one_of(_header, st.binary(max_size=64),
                       st.integers(1, 1600).map(lambda n: b"P" * n))
_req_material = st.tuples(st.integers(0, 2**32 - 1), st.lists(_req_token, min_size=1, max_size=8))


def test_request_parser_survives_arbitrary_streams():
    count = [0]

    @settings(FUZZ, max_examples=EXAMPLES)
    @given(_req_material)
    def check(material):
        seed, tokens = material
        for j in range(BATCH):
            rng = np.random.default_rng([seed, j])
            data = _mutated(rng, tokens, 12)
            rp = card_side.RequestParser(byteorder="big" if rng.integers(2) else "little")
            with time_limit(HANG_S):
                for piece in _pieces(data, _cuts(rng, len(data))):
                    for req in rp.feed(piece):
                        if not req.error:
                            assert req.request_type in (proto.VR_DOWNLOAD, proto.VR_UPLOAD)
                            if req.request in (proto.VR_PMAC_GETRESPONSE, proto.VR_PMAC_SENDLINE):
                                assert len(req.payload) == req.wlength <= proto.MAX_REQUEST_DATA
                    assert len(rp._buf) <= rp.max_buffer
            count[0] += 1

    check()
    assert count[0] >= N_INPUTS


def _well_formed_requests(rng):
    order = "big" if rng.integers(2) else "little"
    built = []
    for _ in range(int(rng.integers(1, 6))):
        kind = int(rng.integers(5))
        if kind == 0:
            text = _printable(rng, 200)
            built.append((proto.VR_PMAC_GETRESPONSE, 0, text.encode("ascii"),
                          proto.getresponse_request(text, byteorder=order)))
        elif kind == 1:
            n = int(rng.integers(1, proto.MAX_CHUNK + 1))
            built.append((proto.VR_PMAC_GETBUFFER, 0, b"", proto.getbuffer_request(n)))
        elif kind == 2:
            built.append((proto.VR_PMAC_READREADY, 0, b"", proto.readready_request()))
        elif kind == 3:
            built.append((proto.VR_PMAC_FLUSH, 0, b"", proto.flush_request()))
        else:
            c = int(rng.integers(1, 32))
            built.append((proto.VR_CTRL_RESPONSE, c, b"",
                          proto.ctrl_response_request(c, byteorder=order)))
    return order, built, b"".join(b[3] for b in built)


def test_well_formed_requests_survive_any_split():
    count = [0]

    @settings(FUZZ, max_examples=EXAMPLES)
    @given(st.integers(0, 2**32 - 1), st.integers(0, 12))
    def check(seed, max_cuts):
        for j in range(BATCH):
            rng = np.random.default_rng([seed, j])
            order, built, data = _well_formed_requests(rng)
            rp = card_side.RequestParser(byteorder=order)
            got = []
            for piece in _pieces(data, _cuts(rng, len(data), max_cuts)):
                got += rp.feed(piece)
            assert [(r.request, r.wvalue, r.payload, r.error) for r in got] == \
                   [(code, wv, payload, "") for code, wv, payload, _ in built]
            assert not rp._buf
            count[0] += 1

    check()
    assert count[0] >= N_INPUTS


# ----------------------------------------------------------------------------- memory bound
def test_parsers_memory_stays_bounded_over_a_long_random_stream():
    """Two MB of random bytes in 4 KB segments: both parsers' peak allocation stays small."""
    rng = np.random.default_rng(11)
    stream = rng.integers(0, 256, size=2 * 1024 * 1024, dtype=np.uint8).tobytes()
    printable = (rng.integers(0x20, 0x7F, size=len(stream), dtype=np.uint8)).tobytes()
    p = proto.ReplyParser()
    rp = card_side.RequestParser()
    tracemalloc.start()
    try:
        with time_limit(60.0):
            for data in (stream, printable):
                for i in range(0, len(data), 4096):
                    seg = data[i:i + 4096]
                    if not p.pending:
                        p.expect(proto.VR_PMAC_GETRESPONSE)
                    if p.busy and not p.pending:
                        p.reset()
                    p.feed(seg)
                    rp.feed(seg)
                    assert len(p._line) <= p.max_line and len(rp._buf) <= rp.max_buffer
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 1_000_000, f"peak traced allocation {peak} bytes"


# ----------------------------------------------------------------------------- card interpreter
_CMD_PIECES = ["#1", "#2", "#4", "#33", "#", "P", "V", "F", "O", "O12.5", "O-100", "O1e3", "K",
               "J/", "A", "?", "??", "???", "I10", "I113", "I169=", "P100=", "P100=P100+1",
               "M0", "M0->", "M1->X:$0,0,24,U", "M1..3", "I1..300", "VER", "CID", "TYPE",
               "ENABLE PLC 10", "DISABLE PLC 10", "=", "->", "..", "(", ")", "+", "-", "*", "/",
               " ", "\t", "\x0b", "\x01", "\x02", "\x10", "\x06", "1", "0", "99999999999",
               "1e308", "-1e308", "nan", "inf", ".", "$", ":"]


@pytest.fixture(scope="module")
def card():
    from rtctl.config.loader import load_default
    from sim_hal.emulator_card import Card
    return Card(load_default(["telemetry.path=null"]))


def test_card_interpreter_survives_arbitrary_command_lines(card):
    """The emulated card answers every line with data lines and an error code; it never raises
    (an exception would kill the emulator's client thread and drop the connection)."""
    from sim_hal.emulator_card import Port
    count = [0]
    port = Port("fuzz")

    @settings(max_examples=int(38 * SCALE), deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow])
    @given(st.lists(st.lists(st.one_of(st.sampled_from(_CMD_PIECES), _PRINTABLE), max_size=8)
                    .map("".join), min_size=20, max_size=20))
    def check(lines):
        for line in lines:
            with time_limit(HANG_S):
                out, err = card.execute(line, port)
                reply = card.format_reply(out, err)
            assert isinstance(err, int) and 0 <= err <= 999
            assert all(isinstance(s, str) for s in out) and isinstance(reply, bytes)
            count[0] += 1
        # keep the card usable between batches: motors killed, servo period restored
        card.execute("\x0b I10=3713707 I3=2 I6=1", port)

    check()
    assert count[0] >= int(750 * SCALE)


@pytest.mark.parametrize("value", ["0", "-5"])
def test_card_servo_period_zero_or_negative_is_refused_not_fatal(card, value):
    """``I10=0`` must not brick the emulated card: the following commands still answer."""
    from sim_hal.emulator_card import Port
    port = Port("i10")
    saved = card.vars[("I", 10)]
    try:
        with time_limit(HANG_S):
            card.execute(f"I10={value}", port)
            lines, err = card.execute("I10 #1P", port)
        assert err or len(lines) == 2
    finally:
        card.vars[("I", 10)] = saved


# ----------------------------------------------------------------------------- configuration
def _schema_keys():
    from rtctl.config.schema import SCHEMA
    from rtctl.config.spec import Section, iter_keys

    def sections(sec, path=""):
        for name, entry in sec.entries.items():
            if isinstance(entry, Section):
                sub = f"{path}.{name}" if path else name
                yield sub, entry
                yield from sections(entry, sub)
    return list(iter_keys(SCHEMA)), list(sections(SCHEMA))


KEYS, SECTIONS = _schema_keys()


def _scalar_bad_values(key):
    """Values that ``key`` (a scalar Key, or one item of a list Key) must reject."""
    kind = key.kind
    bad = [{"nested": 1}]
    if kind in (float, int):
        bad += ["12", True]
        if key.choices is not None:
            bad.append(max(c for c in key.choices) + 7)
        if key.lo is not None:
            lo = float(key.lo)
            bad.append(lo if key.lo_open else lo - max(1.0, abs(lo)))
            if kind is float:
                bad.append(-math.inf)
        if key.hi is not None:
            hi = float(key.hi)
            bad.append(hi if key.hi_open else hi + max(1.0, abs(hi)))
            if kind is float:
                bad.append(math.inf)
        if kind is float:
            bad.append(math.nan)
        else:
            bad.append(1.5)
        bad = [int(b) if kind is int and isinstance(b, float) and math.isfinite(b)
               and b.is_integer() else b for b in bad]
    elif kind is bool:
        bad += [1, "yes"]
    else:   # str, path
        bad += [5, 2.5]
        if key.choices is not None:
            bad.append("no_such_choice_" + str(len(key.choices)))
    if not key.nullable:
        bad.append(None)
    return bad


def _bad_cases(key):
    """(value to set, path expected in the error, value expected in the message)."""
    cases = []
    if key.shape is None:
        cases += [(v, "", v) for v in _scalar_bad_values(key)]
        return cases
    n = key.shape[0]
    good = list(key.default) if key.default else []
    cases.append(("not a list", "", "not a list"))
    if n is not None:
        short = good[:-1] if good else []
        cases.append((short, "", short))
    if good and len(key.shape) == 1:
        for v in _scalar_bad_values(key):
            if v is None:
                continue
            i = len(good) - 1
            value = list(good)
            value[i] = v
            cases.append((value, f"[{i}]", v))
    return cases


def _set(data, dotted, value):
    node = data
    parts = dotted.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = value


@st.composite
def _bad_configs(draw):
    """Up to three corruptions of distinct keys (plus maybe an unknown key or a scalar section)."""
    picks = draw(st.lists(st.sampled_from(range(len(KEYS))), min_size=1, max_size=3,
                          unique=True))
    out = []
    for k in picks:
        dotted, key = KEYS[k]
        value, suffix, shown = draw(st.sampled_from(_bad_cases(key)))
        out.append(("value", dotted, value, dotted + suffix, shown))
    extra = draw(st.sampled_from(["none", "unknown", "scalar_section"]))
    if extra == "unknown":
        sec = draw(st.sampled_from([""] + [s for s, _ in SECTIONS]))
        name = "zz_" + draw(st.text(alphabet="abcdefgh_", min_size=1, max_size=8))
        dotted = f"{sec}.{name}" if sec else name
        out.append(("unknown", dotted, 1, dotted, None))
    elif extra == "scalar_section":
        sec = draw(st.sampled_from([s for s, _ in SECTIONS]))
        if not any(d.startswith(sec + ".") or sec.startswith(d + ".") or d == sec
                   for _, d, *_ in out):
            out.append(("value", sec, 42, sec, 42))
    return out


def _assert_named(errors, source, path, shown):
    from rtctl.config.spec import format_value
    hits = [e for e in errors if e.path == path]
    assert hits, f"no error names {path!r}: {[str(e) for e in errors]}"
    text = str(hits[0])
    assert text.startswith(f"{source}: {path}"), text
    if shown is not None:
        assert f"= {format_value(shown)}:" in text, text


@pytest.fixture(scope="module")
def default_dict():
    from rtctl.config.loader import load_default
    return load_default().to_dict()


def test_config_loader_rejects_generated_bad_configs_naming_path_and_value(default_dict):
    from rtctl.config.loader import config_from_dict
    from rtctl.config.spec import ConfigErrors
    count = [0]

    @settings(max_examples=int(63 * SCALE), deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow])
    @given(st.lists(_bad_configs(), min_size=4, max_size=4))
    def check(batch):
        for corruptions in batch:
            data = copy.deepcopy(default_dict)
            for _, dotted, value, _, _ in corruptions:
                _set(data, dotted, value)
            try:
                config_from_dict(data, "fuzz.yaml")
            except ConfigErrors as exc:
                errors = exc.errors
            else:
                raise AssertionError(f"accepted: {corruptions!r}")
            for kind, _, _, path, shown in corruptions:
                _assert_named(errors, "fuzz.yaml", path, shown)
                if kind == "unknown":
                    assert "unknown" in str([e for e in errors if e.path == path][0])
            count[0] += 1

    check()
    assert count[0] >= int(250 * SCALE)


def test_config_overrides_reject_bad_values_naming_the_override(default_dict):
    """``--set key=value`` goes through the same checks; errors are attributed to --set."""
    import json

    from rtctl.config.loader import config_from_dict
    from rtctl.config.spec import ConfigErrors
    count = [0]

    def yaml_text(v):
        if isinstance(v, float) and math.isnan(v):
            return ".nan"
        if isinstance(v, float) and math.isinf(v):
            return ".inf" if v > 0 else "-.inf"
        return "null" if v is None else json.dumps(v)

    @settings(max_examples=int(50 * SCALE), deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow])
    @given(st.lists(st.sampled_from(range(len(KEYS))), min_size=5, max_size=5))
    def check(picks):
        for k in picks:
            dotted, key = KEYS[k]
            for value, suffix, shown in _bad_cases(key)[:3]:
                try:
                    config_from_dict(default_dict, "base.yaml", [f"{dotted}={yaml_text(value)}"])
                except ConfigErrors as exc:
                    _assert_named(exc.errors, "--set", dotted + suffix, shown)
                else:
                    raise AssertionError(f"accepted --set {dotted}={yaml_text(value)}")
                count[0] += 1

    check()
    assert count[0] >= int(250 * SCALE)


def test_config_from_a_yaml_file_reports_the_file_path_and_value(tmp_path, default_dict):
    from rtctl.config.loader import dump_yaml, load_config
    from rtctl.config.spec import ConfigErrors
    rng = np.random.default_rng(3)
    for trial in range(40):
        dotted, key = KEYS[int(rng.integers(len(KEYS)))]
        cases = _bad_cases(key)
        value, suffix, shown = cases[int(rng.integers(len(cases)))]
        data = copy.deepcopy(default_dict)
        _set(data, dotted, value)
        path = tmp_path / f"bad{trial}.yaml"
        path.write_text(dump_yaml(data))
        with pytest.raises(ConfigErrors) as info:
            load_config(path)
        _assert_named(info.value.errors, str(path), dotted + suffix, shown)


@pytest.mark.parametrize("digits", [400, 1000])
def test_config_integer_beyond_float_range_is_a_config_error(default_dict, digits):
    """A float key given an integer too large for a float (YAML ``1000...0``) must be rejected
    as a configuration error naming the key, not crash the loader with OverflowError."""
    from rtctl.config.loader import config_from_dict
    from rtctl.config.spec import ConfigErrors
    with pytest.raises(ConfigErrors) as info:
        config_from_dict(default_dict, "big.yaml", ["loop.rate_hz=1" + "0" * digits])
    assert any(e.path == "loop.rate_hz" for e in info.value.errors)


def test_every_overrun_budget_the_schema_accepts_is_accepted_by_the_loop():
    """A value of ``loop.overrun.max_in_window`` the loader accepts must be accepted by the run
    too, and a fast run (no waiting, so no overrun) with it ends normally (exit 0, no fault);
    the schema refuses 0, naming the key."""
    from rtctl.config.loader import load_default
    from rtctl.config.spec import ConfigErrors
    from rtctl.runtime.runner import run
    with pytest.raises(ConfigErrors, match="loop.overrun.max_in_window"):
        load_default(["loop.overrun.max_in_window=0"])
    for budget in (1, 2, 50):
        cfg = load_default([f"loop.overrun.max_in_window={budget}", "telemetry.path=null",
                            "loop.mode=fast"])
        result = run(cfg, hal="sim", duration=0.01, signals=False)
        assert result.exit_code == 0 and result.fault is None, (budget, result.fault)
