"""TCP link to the card: one socket, deadlines, a latched error and resynchronisation.

The transport moves bytes; framing is :mod:`hal.umac.protocol`'s job. Rules:

* ``TCP_NODELAY`` (no Nagle delay on the short per-cycle requests); every wait bounded by an
  absolute deadline on the monotonic clock (``deadline_ns``). The socket is in blocking mode
  with a kernel receive timeout (``SO_RCVTIMEO``, set from the time left, changed only when
  that moves by more than a step), so waiting for a reply is one ``recv`` system call, as in
  the plainest client; sends never block (``MSG_DONTWAIT``, then a bounded wait).
* The stale-byte check before each request of :meth:`exchange` asks the kernel how many bytes
  are waiting (``FIONREAD``): one system call and no exception in the usual case of none. The
  cycle's exchange (:mod:`hal.umac.transport_cycle`) leaves it out: its stale check is on the
  reply's content, in the backend.
* The first failure (socket error, closed link, missed deadline, garbage, stale bytes before a
  request) is **latched**: from then on no byte is sent or read until :meth:`reset`. The only
  exception is :meth:`send_now`, the best-effort path of a safe stop.
* :meth:`reset` resynchronises: reconnects if the link is down (only when ``allow_reconnect``,
  i.e. the backend is not ACTIVE), drains stale input, sends FLUSH, waits for the stream to go
  quiet and checks the link with a sync command line (``sync_command``), which must answer a
  bare ACK.
* Long text replies continue with GETBUFFER automatically.
"""

from __future__ import annotations

import array
import fcntl
import select
import socket
import struct
import termios
import time
from typing import Callable

import numpy as np
import structlog

from hal.interface import HAL_IO_ERROR, HAL_OK, HAL_PROTOCOL, HAL_TIMEOUT, HalError
from hal.umac import link_io
from hal.umac import protocol as proto
from hal.umac.transport_cycle import RCVTIMEO_STEP_NS, RTT_RING, CycleLink

__all__ = ["Transport", "FLUSH_ACKS"]

log = structlog.get_logger("hal.umac.transport")

FLUSH_ACKS = (proto.FLUSH_ACK, proto.CTRL_X)   # bytes accepted as the FLUSH answer
_DONTWAIT = socket.MSG_DONTWAIT
_OK = proto.ReplyKind.OK


class Transport(CycleLink):
    """A TCP client for the card's Ethernet port.

    Parameters
    ----------
    host : str
        Card address.
    port : int
        TCP port (1025 on the card).
    connect_timeout_s : float
        Bound on one connection attempt [s].
    clock : callable
        Monotonic clock in integer nanoseconds (``time.monotonic_ns``); deadlines use it.
    recv_size : int
        Size of the preallocated receive buffer [bytes].
    sync_command : str
        The command line of the sync probe in :meth:`reset`; it must answer a bare ACK. The
        backend uses its start-up settings (``I3=2 I6=1 I4=0``), which also restore the
        framing the parser needs.
    receive_spin_us : float
        Window [us] in which the cycle's exchange polls for its reply without blocking, in
        compiled code without the GIL, before it blocks (:mod:`hal.umac.link_io`); 0 = block
        at once.

    Attributes
    ----------
    latched : int
        ``HAL_*`` bits of the latched failure (0 = healthy).
    latch_reason : str
        What went wrong first, for people.
    allow_reconnect : bool
        Whether :meth:`reset` may open a new connection (the backend clears it while ACTIVE).
    rtt_ns : numpy.ndarray, int64 (RTT_RING,)
        Ring of exchange round-trip times [ns]; ``n_exchanges`` counts every entry written.
    """

    def __init__(self, host: str, port: int, *, connect_timeout_s: float = 1.0,
                 clock: Callable[[], int] = time.monotonic_ns, recv_size: int = 8192,
                 sync_command: str = "", receive_spin_us: float = 0.0) -> None:
        self.host = host
        self.port = int(port)
        self.connect_timeout_s = float(connect_timeout_s)
        self.clock = clock
        self.sock: socket.socket | None = None
        self.latched = HAL_OK
        self.latch_reason = ""
        self.allow_reconnect = True
        self._buf = bytearray(recv_size)
        self._view = memoryview(self._buf)
        self._array = np.frombuffer(self._buf, dtype=np.uint8)   # the same bytes, for kernels
        self._getbuffer = proto.getbuffer_request()
        self._sync = proto.getresponse_request(sync_command)
        self.rtt_ns = np.zeros(RTT_RING, dtype=np.int64)
        self.n_exchanges = 0
        self.n_timeouts = 0
        self.n_resyncs = 0
        self.n_reconnects = 0
        self.n_drained = 0
        self._t_sent = 0
        self._nread = array.array("i", [0])       # FIONREAD answer
        self._rcv_steps = -1                       # SO_RCVTIMEO set, in RCVTIMEO_STEP_NS
        if not receive_spin_us >= 0.0:
            raise ValueError(f"receive_spin_us = {receive_spin_us!r}: must be >= 0 us")
        self.spin_ns = int(round(receive_spin_us * 1e3))
        self._fd = -1
        self._ts = np.zeros(2, dtype=np.int64)     # the poll's timespec workspace
        self._poll_bound = None                    # the request array the poll is bound to
        self.n_spin_misses = 0                     # polled exchanges that then had to block
        if self.spin_ns:
            link_io.warm_up(self._array, self._ts)

    # ------------------------------------------------------------------ link
    @property
    def connected(self) -> bool:
        return self.sock is not None

    def connect(self) -> None:
        """Open the connection (closing any previous one).

        Raises
        ------
        HalError
            If the card cannot be reached within ``connect_timeout_s``.
        """
        self.close()
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout_s)
        except OSError as exc:
            raise HalError(f"cannot connect to the card at {self.host}:{self.port} "
                           f"(timeout {self.connect_timeout_s} s): {exc}") from exc
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(None)          # blocking; receives are bounded by SO_RCVTIMEO
        self.sock = sock
        self._fd = sock.fileno()
        self._rcv_steps = -1
        log.debug("umac_connected", host=self.host, port=self.port)

    def close(self, linger_s: float = 0.2) -> None:
        """Close the socket. Never raises; idempotent.

        A socket closed with unread input is reset (RST), and the peer may then drop what it
        has not yet processed, such as the kill sent just before. So the close first shuts
        down the sending side and reads (and discards) until the card closes its side or
        ``linger_s`` has passed.
        """
        sock, self.sock = self.sock, None
        self._fd = -1
        if sock is None:
            return
        try:
            sock.shutdown(socket.SHUT_WR)
            t_end = time.monotonic() + linger_s
            while True:
                left = t_end - time.monotonic()
                if left <= 0 or not select.select([sock], [], [], left)[0]:
                    break
                if not sock.recv(65536):
                    break
        except OSError:
            pass
        try:
            sock.close()
        except OSError:
            pass

    def latch(self, status: int, reason: str) -> int:
        """Record a failure (the first reason is kept); returns ``status``."""
        if not self.latched:
            self.latch_reason = reason
        self.latched |= status
        if status & HAL_TIMEOUT:
            self.n_timeouts += 1
        return status

    # ------------------------------------------------------------------ traffic
    def send(self, data: bytes, deadline_ns: int) -> int:
        """Send every byte of ``data`` before ``deadline_ns``; returns a ``HAL_*`` status."""
        if self.latched:
            return self.latched
        sock = self.sock
        if sock is None:
            return self.latch(HAL_IO_ERROR, "not connected")
        view = memoryview(data)
        try:
            while view:
                try:
                    sent = sock.send(view, _DONTWAIT)
                except BlockingIOError:
                    sent = 0
                view = view[sent:]
                if view:
                    remaining = deadline_ns - self.clock()
                    if remaining <= 0:
                        return self.latch(HAL_TIMEOUT, "send missed its deadline")
                    select.select([], [sock], [], remaining * 1e-9)
        except OSError as exc:
            return self.latch(HAL_IO_ERROR, f"send failed: {exc}")
        return HAL_OK

    def request(self, data: bytes, parser: proto.ReplyParser, deadline_ns: int) -> int:
        """Check that no stale byte is waiting, then send one request and register its reply.

        Returns a ``HAL_*`` status; the reply is collected by :meth:`receive`.
        """
        status = self._before_send()
        if status:
            return status
        parser.expect(data[1])
        self._t_sent = self.clock()
        return self.send(data, deadline_ns)

    def _before_send(self) -> int:
        """The latch, the link and the stale-byte check before a request (a ``HAL_*`` status)."""
        if self.latched:
            return self.latched
        if self.sock is None:
            return self.latch(HAL_IO_ERROR, "not connected")
        try:
            fcntl.ioctl(self.sock, termios.FIONREAD, self._nread)
        except OSError as exc:
            return self.latch(HAL_IO_ERROR, f"receive failed: {exc}")
        if self._nread[0]:
            stale = self._read_available()
            if stale < 0:
                return self.latched
            return self.latch(HAL_PROTOCOL, f"{stale} stale byte(s) before a request")
        return HAL_OK

    def _recv(self, deadline_ns: int) -> int:
        """One receive into the buffer before the deadline: bytes received, or 0 after a
        failure (then latched)."""
        sock = self.sock
        while True:
            remaining = deadline_ns - self.clock()
            if remaining <= 0:
                self.latch(HAL_TIMEOUT, "reply missed its deadline")
                return 0
            try:
                steps = remaining // RCVTIMEO_STEP_NS
                if steps != self._rcv_steps or steps == 0:
                    self._set_rcvtimeo(remaining, steps)
                n = sock.recv_into(self._buf)
            except BlockingIOError:
                continue                  # the receive timeout expired: check the deadline
            except OSError as exc:
                self.latch(HAL_IO_ERROR, f"receive failed: {exc}")
                return 0
            if n == 0:
                self.latch(HAL_IO_ERROR, "connection closed by the card")
            return n

    def receive(self, parser: proto.ReplyParser, deadline_ns: int,
                first=None) -> list[proto.Reply] | int:
        """Wait until every reply ``parser`` expects has arrived.

        ``first``: bytes already received for it (fed before any further receive).

        Returns
        -------
        list of Reply, or int
            The replies (a long reply continued by GETBUFFER comes back once, complete), or
            the ``HAL_*`` status of a failure (then latched).
        """
        if self.latched:
            return self.latched
        if self.sock is None:
            return self.latch(HAL_IO_ERROR, "not connected")
        replies: list[proto.Reply] | None = None
        data = first
        while data is not None or parser.pending:
            if data is None:
                n = self._recv(deadline_ns)
                if not n:
                    return self.latched
                data = self._view[:n]
            got = parser.feed(data)
            data = None
            if replies is None and len(got) == 1 and got[0].kind == _OK:
                replies = got             # the usual case: one reply, complete
                continue
            if replies is None:
                replies = []
            for reply in got:
                if reply.kind == proto.ReplyKind.GARBAGE:
                    return self.latch(HAL_PROTOCOL, f"garbage from the card: {reply.detail}")
                if reply.kind == proto.ReplyKind.MORE:
                    parser.expect(proto.VR_PMAC_GETBUFFER)
                    status = self.send(self._getbuffer, deadline_ns)
                    if status:
                        return status
                    continue
                replies.append(reply)
        self._record_rtt()
        return [] if replies is None else replies

    def _record_rtt(self) -> None:
        self.rtt_ns[self.n_exchanges % RTT_RING] = self.clock() - self._t_sent
        self.n_exchanges += 1

    def _set_rcvtimeo(self, remaining_ns: int, steps: int) -> None:
        """Kernel receive timeout: whole steps below ``remaining_ns`` (so the deadline is never
        overshot by a step; the loop re-checks it), or ``remaining_ns`` itself when that is
        less than one step (0 would mean no timeout at all)."""
        ns = steps * RCVTIMEO_STEP_NS if steps else max(remaining_ns, 1000)
        us = ns // 1000
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO,
                             struct.pack("ll", us // 1_000_000, us % 1_000_000))
        self._rcv_steps = steps if steps else -1

    def exchange(self, data: bytes, parser: proto.ReplyParser,
                 deadline_ns: int) -> list[proto.Reply] | int:
        """Send one request and wait for its reply (see :meth:`request`, :meth:`receive`)."""
        status = self.request(data, parser, deadline_ns)
        if status:
            return status
        return self.receive(parser, deadline_ns)

    def send_now(self, data: bytes) -> bool:
        """Best-effort send that ignores the latch (the safe-stop path); True if all sent."""
        sock = self.sock
        if sock is None:
            return False
        try:
            return sock.send(data, _DONTWAIT) == len(data)
        except OSError:
            return False

    def _read_available(self) -> int:
        """Read and discard what is already received; bytes read, or -1 on a failure."""
        sock = self.sock
        total = 0
        while sock is not None:
            try:
                n = sock.recv_into(self._buf, 0, _DONTWAIT)
            except BlockingIOError:
                return total
            except OSError as exc:
                self.latch(HAL_IO_ERROR, f"receive failed: {exc}")
                return -1
            if n == 0:
                self.latch(HAL_IO_ERROR, "connection closed by the card")
                return -1
            total += n
        return total

    # ------------------------------------------------------------------ recovery
    def reset(self, parser: proto.ReplyParser, timeout_s: float = 0.5,
              quiet_s: float = 0.005) -> int:
        """Clear the latch and resynchronise the stream; returns a ``HAL_*`` status.

        Reconnects when the link is down and ``allow_reconnect`` is set; drains stale input;
        sends FLUSH and reads until the stream has been quiet for ``quiet_s``; the last byte
        must be a FLUSH answer; finally the sync command line must answer a bare ACK.
        On failure the transport stays latched.
        """
        parser.reset()
        self.n_resyncs += 1
        reason = self.latch_reason
        link_down = self.sock is None or bool(self.latched & HAL_IO_ERROR)
        self.latched, self.latch_reason = HAL_OK, ""
        if link_down:
            if not self.allow_reconnect:
                return self.latch(HAL_IO_ERROR, "link down and reconnecting is not allowed now")
            try:
                self.connect()
            except HalError as exc:
                return self.latch(HAL_IO_ERROR, str(exc))
            self.n_reconnects += 1
        deadline = self.clock() + int(timeout_s * 1e9)
        drained = self._read_available()
        if drained < 0:
            return self.latched
        status = self.send(proto.flush_request(), deadline)
        if status:
            return status
        last, count = self._read_until_quiet(deadline, int(quiet_s * 1e9))
        if last < 0:
            return self.latched
        self.n_drained += drained + max(count - 1, 0)
        if last not in FLUSH_ACKS:
            return self.latch(HAL_PROTOCOL, f"FLUSH answered 0x{max(last, 0):02x} "
                              f"after {count} byte(s)")
        replies = self.exchange(self._sync, parser, deadline)
        if isinstance(replies, int):
            return replies
        if len(replies) != 1 or replies[0].kind != proto.ReplyKind.OK or replies[0].lines:
            parser.reset()
            return self.latch(HAL_PROTOCOL, f"sync probe answered {replies!r}")
        log.info("umac_resynchronised", drained=drained + max(count - 1, 0), reason=reason)
        return HAL_OK

    def _read_until_quiet(self, deadline_ns: int, quiet_ns: int) -> tuple[int, int]:
        """Read until nothing arrives for ``quiet_ns`` after at least one byte.

        Returns (last byte or -1 on failure/timeout, bytes read).
        """
        sock = self.sock
        last, count = -1, 0
        while sock is not None:
            now = self.clock()
            if now >= deadline_ns:
                if count == 0:
                    self.latch(HAL_TIMEOUT, "no answer to FLUSH")
                    return -1, 0
                return last, count
            wait = min(deadline_ns - now, quiet_ns) if count else deadline_ns - now
            try:
                ready, _, _ = select.select([sock], [], [], wait * 1e-9)
                if not ready:
                    if count:
                        return last, count
                    continue
                n = sock.recv_into(self._buf)
            except BlockingIOError:
                continue
            except OSError as exc:
                self.latch(HAL_IO_ERROR, f"receive failed: {exc}")
                return -1, count
            if n == 0:
                self.latch(HAL_IO_ERROR, "connection closed by the card")
                return -1, count
            last, count = self._buf[n - 1], count + n
        return -1, count

    def stats(self) -> dict:
        """Counters and round-trip statistics (median, p99, max) [µs] of the last exchanges."""
        n = min(self.n_exchanges, RTT_RING)
        out = {"exchanges": self.n_exchanges, "timeouts": self.n_timeouts,
               "resyncs": self.n_resyncs, "reconnects": self.n_reconnects,
               "drained_bytes": self.n_drained}
        if n:
            rtt = self.rtt_ns[:n] * 1e-3
            out.update(rtt_median_us=float(np.median(rtt)),
                       rtt_p99_us=float(np.percentile(rtt, 99)), rtt_max_us=float(rtt.max()))
        return out
