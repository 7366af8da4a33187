"""The TCP link against a scripted card on loopback: deadlines, latching, resync, reconnects."""

from __future__ import annotations

import select
import socket
import threading
import time

import pytest

from hal.interface import HAL_IO_ERROR, HAL_OK, HAL_PROTOCOL, HAL_TIMEOUT, HalError
from hal.umac import card_side
from hal.umac import protocol as P
from hal.umac.transport import Transport


class ScriptServer:
    """A loopback card whose answers come from ``handler(request, conn) -> [(delay_s, bytes)]``.

    The default handler echoes each space-separated token of a GETRESPONSE line as one data
    line, answers FLUSH with '@' and serves GETBUFFER from ``conn['pending']``.
    """

    def __init__(self, handler=None):
        self.handler = handler or self.echo
        self.requests: list[card_side.Request] = []
        self.conns: list[socket.socket] = []
        self.srv = socket.socket()
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(4)
        self.port = self.srv.getsockname()[1]
        self.accepted = 0
        threading.Thread(target=self._accept, daemon=True).start()

    @staticmethod
    def echo(req, conn):
        if req.request == P.VR_PMAC_FLUSH:
            conn["pending"] = b""
            return [(0, b"@")]
        if req.request == P.VR_PMAC_GETBUFFER:
            data, conn["pending"] = conn["pending"][:req.wlength], conn["pending"][req.wlength:]
            return [(0, data or b"\x00")]
        return [(0, card_side.format_text_reply(req.payload.decode().split()))]

    def _accept(self):
        while True:
            try:
                sock, _ = self.srv.accept()
            except OSError:
                return
            self.accepted += 1
            self.conns.append(sock)
            threading.Thread(target=self._serve, args=(sock,), daemon=True).start()

    def _serve(self, sock):
        parser, conn = card_side.RequestParser(), {"pending": b""}
        try:
            while data := sock.recv(4096):
                for req in parser.feed(data):
                    self.requests.append(req)
                    for delay, chunk in self.handler(req, conn):
                        if isinstance(delay, threading.Event):
                            delay.wait(60.0)              # sent when the test says so
                        elif delay:
                            time.sleep(delay)
                        sock.sendall(chunk)
        except OSError:
            pass

    def drop(self):
        for s in self.conns:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()

    def close(self):
        self.srv.close()
        self.drop()


@pytest.fixture
def server():
    srv = ScriptServer()
    yield srv
    srv.close()


_OPEN: list[Transport] = []


@pytest.fixture(autouse=True)
def _close_links():
    yield
    while _OPEN:
        _OPEN.pop().close()


def _link(srv, **kw):
    tr = Transport("127.0.0.1", srv.port, connect_timeout_s=2.0, **kw)
    tr.connect()
    _OPEN.append(tr)
    return tr


def _deadline(s=10.0):
    """A reply deadline ``s`` from now: 10 s unless a test wants a timeout (a reply that never
    comes), far beyond what a loaded machine delays a loopback reply."""
    return time.monotonic_ns() + int(s * 1e9)


def _cmd(text):
    return P.getresponse_request(text)


def test_exchange_returns_the_reply_and_sets_nodelay(server):
    tr = _link(server)
    assert tr.sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0
    parser = P.ReplyParser()
    replies = tr.exchange(_cmd("M0 12.5 -3"), parser, _deadline())
    assert [r.lines for r in replies] == [("M0", "12.5", "-3")]
    assert tr.n_exchanges == 1 and tr.rtt_ns[0] > 0 and parser.pending == 0


def test_reply_dribbling_in_byte_by_byte_is_one_reply():
    def slow(req, conn):
        data = card_side.format_text_reply(["1.947", "602413"])
        return [(0.002, data[i:i + 1]) for i in range(len(data))]
    srv = ScriptServer(slow)
    try:
        tr = _link(srv)
        replies = tr.exchange(_cmd("ver cid"), P.ReplyParser(), _deadline(30.0))
        assert [r.lines for r in replies] == [("1.947", "602413")]
    finally:
        srv.close()


def test_timeout_is_latched_and_stops_traffic():
    srv = ScriptServer(lambda req, conn: [] if req.payload == b"SLOW" else
                       ScriptServer.echo(req, conn))
    try:
        tr = _link(srv)
        t0 = time.monotonic()
        assert tr.exchange(_cmd("SLOW"), P.ReplyParser(), _deadline(0.05)) == HAL_TIMEOUT
        assert time.monotonic() - t0 >= 0.05          # not before its deadline (never answered)
        n = len(srv.requests)
        assert tr.exchange(_cmd("A"), P.ReplyParser(), _deadline()) == HAL_TIMEOUT
        assert tr.latched == HAL_TIMEOUT and "deadline" in tr.latch_reason
        assert len(srv.requests) == n               # nothing sent while latched
        assert tr.n_timeouts == 1
    finally:
        srv.close()


def test_reset_drains_a_late_reply_then_works():
    """The reply comes only after the exchange timed out (released by the test), and is in the
    socket before the reset starts: the reset drains exactly it."""
    release = threading.Event()

    def late(req, conn):
        if req.payload == b"LATE":
            return [(release, card_side.format_text_reply(["late", "reply"]))]
        return ScriptServer.echo(req, conn)
    srv = ScriptServer(late)
    try:
        tr = _link(srv)
        parser = P.ReplyParser()
        assert tr.exchange(_cmd("LATE"), parser, _deadline(0.02)) == HAL_TIMEOUT
        release.set()
        assert select.select([tr.sock], [], [], 60.0)[0]           # the late reply is here
        assert tr.reset(parser, timeout_s=30.0) == HAL_OK and tr.latched == HAL_OK
        assert tr.n_drained == len(card_side.format_text_reply(["late", "reply"]))
        assert srv.requests[-2].request == P.VR_PMAC_FLUSH and srv.requests[-1].payload == b""
        assert tr.exchange(_cmd("fresh"), parser, _deadline())[0].lines == ("fresh",)
    finally:
        srv.close()


def test_coalesced_extra_reply_is_a_protocol_error():
    srv = ScriptServer(lambda req, conn: [(0, card_side.format_text_reply(["1"]) * 2)])
    try:
        tr = _link(srv)
        assert tr.exchange(_cmd("X"), P.ReplyParser(), _deadline()) == HAL_PROTOCOL
        assert "garbage" in tr.latch_reason
    finally:
        srv.close()


def test_stale_bytes_before_a_request_are_a_protocol_error():
    again = threading.Event()

    def twice(req, conn):
        reply = card_side.format_text_reply(["1"])
        return [(0, reply), (again, reply)]          # the copy only after the first exchange
    srv = ScriptServer(twice)
    try:
        tr = _link(srv)
        parser = P.ReplyParser()
        assert tr.exchange(_cmd("X"), parser, _deadline())[0].lines == ("1",)
        again.set()
        assert select.select([tr.sock], [], [], 60.0)[0]          # the stray copy arrives
        n = len(srv.requests)
        assert tr.exchange(_cmd("Y"), parser, _deadline()) == HAL_PROTOCOL
        assert "stale" in tr.latch_reason and len(srv.requests) == n
    finally:
        srv.close()


def test_garbage_is_a_protocol_error():
    srv = ScriptServer(lambda req, conn: [(0, b"12\x00\x81\r\x06")])
    try:
        tr = _link(srv)
        assert tr.exchange(_cmd("X"), P.ReplyParser(), _deadline()) == HAL_PROTOCOL
    finally:
        srv.close()


def test_long_reply_is_fetched_with_getbuffer():
    lines = [f"{i:07d}" for i in range(400)]
    data = card_side.format_text_reply(lines)

    def long(req, conn):
        if req.request == P.VR_PMAC_GETRESPONSE:
            conn["pending"] = data[P.MAX_CHUNK:]
            return [(0, data[:P.MAX_CHUNK])]
        return ScriptServer.echo(req, conn)
    srv = ScriptServer(long)
    try:
        tr = _link(srv)
        replies = tr.exchange(_cmd("P1..400"), P.ReplyParser(), _deadline())
        assert len(replies) == 1 and list(replies[0].lines) == lines
        n_getbuffer = sum(r.request == P.VR_PMAC_GETBUFFER for r in srv.requests)
        assert n_getbuffer == -(-(len(data) - P.MAX_CHUNK) // P.MAX_CHUNK)
    finally:
        srv.close()


def test_lost_link_reconnects_only_when_allowed(server):
    tr = _link(server)
    parser = P.ReplyParser()
    assert tr.exchange(_cmd("a"), parser, _deadline())[0].lines == ("a",)
    server.drop()
    assert tr.exchange(_cmd("b"), parser, _deadline()) & HAL_IO_ERROR
    tr.allow_reconnect = False
    assert tr.reset(parser, timeout_s=30.0) == HAL_IO_ERROR and "not allowed" in tr.latch_reason
    assert server.accepted == 1
    tr.allow_reconnect = True
    assert tr.reset(parser, timeout_s=30.0) == HAL_OK and tr.n_reconnects == 1 and server.accepted == 2
    assert tr.exchange(_cmd("c"), parser, _deadline())[0].lines == ("c",)


def test_wrong_flush_answer_keeps_the_latch():
    srv = ScriptServer(lambda req, conn: [(0, b"X")] if req.request == P.VR_PMAC_FLUSH
                       else ScriptServer.echo(req, conn))
    try:
        tr = _link(srv)
        tr.latch(HAL_PROTOCOL, "test")
        assert tr.reset(P.ReplyParser(), timeout_s=30.0) == HAL_PROTOCOL and "FLUSH answered 0x58" in tr.latch_reason
    finally:
        srv.close()


def test_send_now_ignores_the_latch(server):
    tr = _link(server)
    tr.latch(HAL_PROTOCOL, "test")
    n = len(server.requests)
    assert tr.send(_cmd("X"), _deadline()) == HAL_PROTOCOL
    assert tr.send_now(_cmd("#1K#2K"))
    assert select.select([tr.sock], [], [], 60.0)[0]             # the card answered it
    assert server.requests[n].payload == b"#1K#2K"


def test_connect_failure_names_the_address():
    from tests.faults import refused_port
    with refused_port() as port:
        with pytest.raises(HalError, match=f"127.0.0.1:{port}"):
            Transport("127.0.0.1", port, connect_timeout_s=0.5).connect()
        tr = Transport("127.0.0.1", port)
        assert tr.exchange(_cmd("X"), P.ReplyParser(), _deadline()) == HAL_IO_ERROR


def test_stats_summarise_round_trips(server):
    tr = _link(server)
    parser = P.ReplyParser()
    for i in range(20):
        tr.exchange(_cmd(str(i)), parser, _deadline())
    st = tr.stats()
    assert st["exchanges"] == 20 and 0 < st["rtt_median_us"] <= st["rtt_p99_us"] <= st["rtt_max_us"]
