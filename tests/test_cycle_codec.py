"""The bytes-level cycle codec (:mod:`hal.umac.cycle_codec`) gives what the general path gives.

* Encode: :class:`CycleLine` packs the very request ``%`` and ``getresponse_request`` make, for
  both cycle templates (``#nO%.4f`` percent, ``M1101=%.0f`` DAC units with a factor), on random
  values of every magnitude, exact ties, -0.0, tiny negatives, and values beyond the fast
  path (which then takes the general one).
* Decode: :class:`CycleReply` gives ``float(text)`` bit for bit and ``int(text, 16)`` for
  every line it takes, the affine map gives ``metres_from_counts``' bits, the masks flag what
  the backend's checks flag; every reply it declines (error lines, framing, odd numbers) is
  one the general path parses, and :meth:`CycleReply.from_lines` then gives the same arrays.
* The link: :meth:`Transport.exchange_cycle` against a scripted card on loopback returns
  HAL_OK with the values for a plain reply, and exactly what :meth:`Transport.exchange`
  returns for anything else (split, error, garbage, two replies in one receive). A stale
  reply alone in a receive is the backend's to refuse, on its content (the heartbeat echo:
  ``tests/test_umac_stale_reply.py``).
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from hal.interface import HAL_IO_ERROR, HAL_OK, HAL_TIMEOUT
from hal.umac import card_side
from hal.umac import protocol as P
from hal.umac.cycle_codec import CycleLine, CycleReply
from hal.umac.scaling import SC_M_PER_COUNT, SC_OFFSET, metres_from_counts
from test_umac_transport import ScriptServer, _deadline, _link

PERCENT = "P100=%d #1O%.4f#2O%.4f#3O%.4f#4O%.4f M0 #1P#2P#3P#4P #1?#2?#3?#4?"
DAC = "P100=%d M1101=%.0f M1201=%.0f M1301=%.0f M1401=%.0f M0 #1P#2P#3P#4P P101 #1?#2?#3?#4?"
N_RANDOM = 60_000


def _bits(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64).view(np.int64)


def _random_values(rng, n: int) -> np.ndarray:
    """Values of every magnitude and the cases where rounding is decided by the last bit."""
    v = rng.normal(0.0, 1.0, n) * 10.0 ** rng.uniform(-9, 11, n)
    kind = rng.integers(0, 6, n)
    ties = np.floor(rng.uniform(-1e8, 1e8, n)) / 1e4 + 0.00005              # x.xxxx5
    halves = rng.integers(-10**6, 10**6, n) / 8.0                             # exact .125
    tiny = -rng.uniform(0, 5e-5, n)                                            # -> "-0.0000"
    ints = rng.integers(-10**9, 10**9, n).astype(float)
    v = np.where(kind == 1, ties, v)
    v = np.where(kind == 2, halves, v)
    v = np.where(kind == 3, tiny, v)
    v = np.where(kind == 4, ints, v)
    return v


@pytest.mark.parametrize("fmt, scale", [(PERCENT, None),
                                        (DAC, [1.0, 327.67, 327.67, 251.2, 251.2])])
def test_line_equals_the_percent_operator_and_the_checked_request(fmt, scale):
    line = CycleLine(fmt, scale)
    rng = np.random.default_rng(11)
    vals = _random_values(rng, 4 * N_RANDOM).reshape(N_RANDOM, 4)
    specials = [0.0, -0.0, 0.5, -0.5, 1.5, 2.5, -2.5, 0.125, 0.375, 5e-5, -5e-5, 1e-300,
                2.0 ** 52 / 1e4, 2.0 ** 52, 1e17, np.nan, np.inf, -np.inf]
    vals[:len(specials), 0] = specials
    fast = 0
    for k in range(N_RANDOM):
        line.inputs[0] = rng.integers(1, 10**6)
        line.inputs[1:] = vals[k]
        before = line.n_general
        got = bytes(line.encode())
        fast += line.n_general == before
        assert got == P.getresponse_request(line.line()), (k, vals[k], got)
    assert fast > 0.99 * N_RANDOM          # the general path is the exception


def test_line_refuses_templates_it_cannot_pack():
    for bad in ("P1=%s", "P1=%5.2f", "A%%", "X=%.20f", "two\rlines"):
        with pytest.raises(ValueError):
            CycleLine(bad)


def _texts(rng, n: int) -> list[str]:
    """Decimal texts in the card's forms and many others float() reads."""
    out = []
    for _ in range(n):
        x = float(rng.normal() * 10.0 ** rng.uniform(-8, 12))
        form = int(rng.integers(0, 9))
        if form == 0:
            t = repr(x)
        elif form == 1:
            t = f"{x:.{int(rng.integers(0, 8))}f}"
        elif form == 2:
            t = f"{x:.{int(rng.integers(0, 16))}e}"
        elif form == 3:
            t = f"{x:.{int(rng.integers(1, 17))}g}"
        elif form == 4:
            t = str(int(rng.integers(-2**62, 2**62)))          # beyond 2^53 too
        elif form == 5:
            t = "0" * int(rng.integers(0, 25)) + f"{abs(x):.3f}"  # leading zeros
        elif form == 6:
            t = ("+" if rng.random() < 0.5 else "-") + "".join(
                rng.choice(list("0123456789"), int(rng.integers(1, 22))))
        elif form == 7:
            digits = "".join(rng.choice(list("0123456789"), int(rng.integers(1, 18))))
            pos = int(rng.integers(0, len(digits) + 1))
            t = digits[:pos] + "." + digits[pos:] + f"E{int(rng.integers(-30, 30)):+d}"
        else:
            t = f"{x:.5f}".rstrip("0").rstrip(".")                # the card's trimmed form
        out.append(t)
    return out


def test_reply_equals_float_bit_for_bit():
    rng = np.random.default_rng(5)
    n_lines = 8
    reply = CycleReply("f" * n_lines)
    texts = _texts(rng, 40_000)
    taken = 0
    for k in range(0, len(texts), n_lines):
        lines = texts[k:k + n_lines]
        if len(lines) < n_lines:
            break
        data = card_side.format_text_reply(lines)
        buf = np.frombuffer(data, dtype=np.uint8)
        want = np.array([float(t) for t in lines])
        if reply.decode(buf, len(data)) == 0:
            taken += 1
            np.testing.assert_array_equal(_bits(reply.values), _bits(want), err_msg=str(lines))
        assert reply.from_lines(lines) == 0
        np.testing.assert_array_equal(_bits(reply.values), _bits(want), err_msg=str(lines))
    assert taken > 0
    # the card's own forms always take the fast path
    card = [f"{x:.5f}".rstrip("0").rstrip(".") for x in rng.normal(0, 1e6, 4000)]
    card += [str(int(v)) for v in rng.integers(0, 2**24, 4000)]
    for k in range(0, len(card), n_lines):
        data = card_side.format_text_reply(card[k:k + n_lines])
        assert reply.decode(np.frombuffer(data, np.uint8), len(data)) == 0, card[k:k + n_lines]
        np.testing.assert_array_equal(_bits(reply.values),
                                      _bits([float(t) for t in card[k:k + n_lines]]))


def test_affine_map_and_masks_equal_the_backend_arithmetic():
    rng = np.random.default_rng(9)
    scale = np.zeros(64)
    scale[SC_M_PER_COUNT:SC_M_PER_COUNT + 4] = [1 / 131072.0, -1 / 131072.0, 2.5e-7, -3.1e-7]
    scale[SC_OFFSET:SC_OFFSET + 4] = [0.0, 0.125, -0.01, 0.3]
    reply = CycleReply("fffffxxxx")
    for i in range(4):
        reply.set_affine(1 + i, scale[SC_M_PER_COUNT + i], scale[SC_OFFSET + i])
        reply.set_masks(5 + i, 0x64, 1 << 43)
    zs = np.zeros(4)
    for _ in range(3000):
        counts = [f"{c:.5f}".rstrip("0").rstrip(".") for c in rng.normal(0, 1e6, 4)]
        words = [int(w) for w in rng.integers(0, 1 << 48, 4)]
        lines = [str(int(rng.integers(0, 2**24)))] + counts + [f"{w:012X}" for w in words]
        data = card_side.format_text_reply(lines)
        flags = reply.decode(np.frombuffer(data, np.uint8), len(data))
        metres_from_counts(scale, np.array([float(c) for c in counts]), zs)
        np.testing.assert_array_equal(_bits(reply.values[1:5]), _bits(zs))
        want = sum(1 << (5 + i) for i, w in enumerate(words) if w & 0x64 or not w & (1 << 43))
        assert flags == want
        assert reply.words[5:].tolist() == words
        assert reply.from_lines(lines) == want
        np.testing.assert_array_equal(_bits(reply.values[1:5]), _bits(zs))


@pytest.mark.parametrize("data", [
    b"1\r2\r\x07ERR003\r",                  # an error line
    b"1\r2\r3\r4\r5\r",                     # no ACK
    b"1\r2\r3\r4\r\x06",                    # a line short
    b"1\r2\r3\r4\r5\r6\r\x06",              # a line too many
    b"1\r2\r3\r4\r5\x06",                   # text after the last CR
    b"1\r2\n\r3\r4\r5\r\x06",               # a LF (the parser skips it)
    b"\x021\r2\r3\r4\r5\r6\r\x06",          # an STX line
    b"1\r 2\r3\r4\r5\r\x06",                # float() reads " 2"
    b"1\r2_0\r3\r4\r5\r\x06",               # float() reads "2_0"
    b"1\rnan\r3\r4\r5\r\x06", b"1\rinf\r3\r4\r5\r\x06", b"1\r-\r3\r4\r5\r\x06",
    b"1\r.\r3\r4\r5\r\x06", b"1\r1e\r3\r4\r5\r\x06", b"1\r1e400\r3\r4\r5\r\x06",
    b"1\r\r3\r4\r5\r\x06", b"1\r0x10\r3\r4\r5\r\x06",
    b"1\r2\r3\r4\r5\r\x06\x06",             # a second ACK
])
def test_replies_outside_the_fast_path_are_declined(data):
    reply = CycleReply("fffff")
    assert reply.decode(np.frombuffer(data, np.uint8), len(data)) == -1


def test_kept_is_the_last_whole_reply_and_a_bound_buffer_parses_the_same():
    reply = CycleReply("fff")
    buf = np.zeros(256, dtype=np.uint8)          # a receive buffer, bound as the link's is
    reply.bind(buf)
    other = CycleReply("fff")

    def put(data: bytes) -> int:
        buf[:len(data)] = np.frombuffer(data, np.uint8)
        return len(data)
    n = put(card_side.format_text_reply(["1", "2.5", "-3"]))
    assert reply.decode(buf, n) == 0 and other.decode(buf.copy(), n) == 0
    assert reply.kept.tolist() == [1.0, 2.5, -3.0] == other.kept.tolist()
    for bad in (b"4\r5\r\x07ERR003\r", b"4\r5\rx\r\x06", b"4\r5\r6\r7\r\x06"):
        assert reply.decode(buf, put(bad)) == -1
        assert reply.kept.tolist() == [1.0, 2.5, -3.0], bad    # the last whole reply stays
    n = put(card_side.format_text_reply(["7", "8", "9"]))
    assert reply.decode(buf, n) == 0 and reply.kept.tolist() == [7.0, 8.0, 9.0]
    assert reply.from_lines(["1", "1e3", "2"]) == 0 and reply.kept.tolist() == [1.0, 1e3, 2.0]


def test_line_sets_its_first_field_in_the_kernel():
    line = CycleLine("P100=%d M1=%.2f")
    line.inputs[1] = 1.255
    assert bytes(line.encode(41)) == P.getresponse_request("P100=41 M1=1.25")
    assert line.inputs[0] == 41.0
    assert bytes(line.encode()) == P.getresponse_request("P100=41 M1=1.25")   # NaN: kept


def test_words_outside_the_fast_path_are_declined_and_read_by_int():
    reply = CycleReply("fx")
    for word in ("0x1F", " 1F", "1F ", "", "G0", "1" * 14, "-1", "1_0"):
        data = card_side.format_text_reply(["1", word])
        assert reply.decode(np.frombuffer(data, np.uint8), len(data)) == -1, word
        try:
            expect = int(word, 16)
            if expect < 0:
                raise ValueError("negative: outside the int64 word array's [0, 2^63)")
        except ValueError:
            with pytest.raises(ValueError):
                reply.from_lines(["1", word])
            continue
        reply.from_lines(["1", word])
        assert reply.words[1] == expect


# ----------------------------------------------------------------------------- the link
SPINS = pytest.mark.parametrize("spin_us", [0.0, 2000.0], ids=["block", "poll"])


def _both(server_handler, line="M0 #1P", kinds="ff", spin_us=0.0):
    """(exchange_cycle result, reply values or None, exchange result) on two fresh links.
    With ``spin_us`` the cycle's link polls for the reply first (:mod:`hal.umac.link_io`),
    the request a :class:`CycleLine` view with its array, as the backend sends it."""
    results = []
    for cycle in (True, False):
        srv = ScriptServer(server_handler)
        try:
            tr = _link(srv, receive_spin_us=spin_us if cycle else 0.0)
            parser = P.ReplyParser()
            reply = CycleReply(kinds)
            request = P.getresponse_request(line)
            if cycle:
                cl = CycleLine(line)
                view = cl.encode()
                assert bytes(view) == request
                got = tr.exchange_cycle(view, reply, parser, _deadline(), cl.array)
                results += [got, reply.values.copy() if got == HAL_OK else None]
            else:
                results.append(tr.exchange(request, parser, _deadline()))
            assert parser.pending == 0 or tr.latched
        finally:
            srv.close()
    return results


@SPINS
def test_exchange_cycle_parses_a_plain_reply_in_place(spin_us):
    got, values, general = _both(lambda req, conn: [(0, card_side.format_text_reply(["7", "-12.5"]))],
                                 spin_us=spin_us)
    assert got == HAL_OK and values.tolist() == [7.0, -12.5]
    assert [r.lines for r in general] == [("7", "-12.5")]


SPLIT = [(0, b"7\r-1"), (0.01, b"2.5\r\x06")]


@pytest.mark.parametrize("answer", [
    SPLIT,                                            # split across two receives
    [(0, b"7\r\x07ERR003\r")],                        # an error
    [(0, card_side.format_text_reply(["7", "-12.5", "3"]))],  # a line too many (the backend judges)
    [(0, card_side.format_text_reply(["7", "x"]))],           # not a number (the backend judges)
    [(0, b"12\x00\x81\r\x06")],                       # garbage
    [(0, card_side.format_text_reply(["1"]) * 2)],            # two replies coalesced
])
@SPINS
def test_exchange_cycle_returns_what_exchange_returns_otherwise(answer, spin_us):
    got, values, general = _both(lambda req, conn: answer, spin_us=spin_us)
    if got == HAL_OK and answer is SPLIT:
        # the two segments arrived together (the client ran only after the server's 10 ms):
        # a whole plain reply, parsed in place, with what the general exchange parsed
        assert values.tolist() == [float(x) for x in general[0].lines]
        return
    assert values is None and got == general


def test_a_reply_later_than_the_poll_window_is_taken_by_the_blocking_receive():
    """Window 1 ms. The card answers the first request only once the link has entered its
    blocking receive (the poll ended without the reply: counted), which then takes it and the
    exchange parses it as usual; the second request is never answered: the poll misses again
    and the blocking receive ends at the 50 ms deadline."""
    released = threading.Event()
    never = threading.Event()
    answers = iter([[(released, card_side.format_text_reply(["7", "-12.5"]))],
                    [(never, b"")]])
    srv = ScriptServer(lambda req, conn: next(answers))
    try:
        tr = _link(srv, receive_spin_us=1000.0)
        blocking_receive = tr._recv

        def receive(deadline_ns):
            released.set()                # the reply goes out after the poll gave up
            return blocking_receive(deadline_ns)
        tr._recv = receive
        cl, reply = CycleLine("M0 #1P"), CycleReply("ff")
        assert tr.exchange_cycle(cl.encode(), reply, P.ReplyParser(), _deadline(),
                                 cl.array) == HAL_OK
        assert reply.values.tolist() == [7.0, -12.5] and tr.n_spin_misses == 1
        assert tr.exchange_cycle(cl.encode(), reply, P.ReplyParser(), _deadline(0.05),
                                 cl.array) == HAL_TIMEOUT
        assert tr.n_spin_misses == 2 and "deadline" in tr.latch_reason
    finally:
        never.set()
        srv.close()


@SPINS
def test_a_link_the_card_closed_fails_on_the_cycle_exchange(spin_us):
    """The card closes the link after its first reply (the first exchange has been served, so
    the server holds the connection it then closes): the next cycle exchange, polled or
    blocking, fails, latched as an I/O error (a closed link or a reset, whichever the kernel
    reports first)."""
    srv = ScriptServer(lambda req, conn: [(0, card_side.format_text_reply(["7", "-12.5"]))])
    try:
        tr = _link(srv, receive_spin_us=spin_us)
        cl, reply = CycleLine("M0 #1P"), CycleReply("ff")
        assert tr.exchange_cycle(cl.encode(), reply, P.ReplyParser(), _deadline(),
                                 cl.array) == HAL_OK
        srv.drop()
        got = tr.exchange_cycle(cl.encode(), reply, P.ReplyParser(), _deadline(), cl.array)
        assert got == HAL_IO_ERROR and tr.latched == HAL_IO_ERROR, tr.latch_reason
        assert "closed" in tr.latch_reason or "failed" in tr.latch_reason, tr.latch_reason
    finally:
        srv.close()
