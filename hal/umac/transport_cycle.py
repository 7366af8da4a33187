"""The cycle's exchange on the link: two system calls, the stale-byte check by receive time.

:class:`CycleLink` is the part of :class:`hal.umac.transport.Transport` that runs every cycle
(:meth:`CycleLink.exchange_cycle`, :meth:`CycleLink.round_trip`). System calls are what a
round trip costs beyond the card's own time (one takes about 8 us on the development VM, more
than the Python around it), so the usual case makes two, as the plainest client does: one
``send`` and one receive (``recvmsg_into``).

The stale-byte check of :meth:`Transport.exchange` (a ``FIONREAD`` before the send: bytes
waiting then mean the stream is out of step) would be a third. Here it is made from the
kernel's receive time of the received bytes (``SO_TIMESTAMPNS``, the time of the last segment
read, CLOCK_REALTIME): bytes received before the request was sent are stale and latch
``HAL_PROTOCOL`` before anything is parsed; stale bytes with the reply behind them in the same
receive are two replies (or garbage) to the parser, a protocol error too. Unlike the check
before the send, this request has then gone out (the backend's kill follows it at once). A
step of the wall clock backwards by more than a round trip during an exchange reads as stale
bytes (a trip, never a missed check). Where the kernel gives no receive time, the ``FIONREAD``
check runs before the send as in :meth:`Transport.exchange`.
"""

from __future__ import annotations

import socket
import struct
import time

from hal.interface import HAL_IO_ERROR, HAL_OK, HAL_PROTOCOL, HAL_TIMEOUT
from hal.umac import protocol as proto

__all__ = ["CycleLink", "enable_receive_times", "SO_TIMESTAMPNS", "RTT_RING", "RCVTIMEO_STEP_NS"]

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)   # Linux: 35 (= SCM_TIMESTAMPNS)
_ANC_SIZE = socket.CMSG_SPACE(16)              # one struct timespec
_TIMESPEC = struct.Struct("@qq").unpack_from   # struct timespec (64-bit Linux)
_DONTWAIT = socket.MSG_DONTWAIT
_wall_ns = time.time_ns                        # the clock of SO_TIMESTAMPNS
RTT_RING = 4096                                # round trips kept for statistics
RCVTIMEO_STEP_NS = 50_000                      # the receive timeout moves in these steps


def enable_receive_times(sock: socket.socket) -> bool:
    """Ask the kernel for each segment's receive time; True if it will give them."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        return sock.getsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS) == 1
    except OSError:
        return False


class CycleLink:
    """The per-cycle exchange (mixed into ``Transport``: its socket, buffer, latch, clock)."""

    def exchange_cycle(self, data, reply, parser: proto.ReplyParser,
                       deadline_ns: int) -> list[proto.Reply] | int:
        """The cycle's exchange: like :meth:`exchange`, with the reply parsed in place.

        ``reply`` is a :class:`hal.umac.cycle_codec.CycleReply`. When the first receive holds
        the whole plain reply it expects, it is parsed into ``reply.values`` / ``reply.words``
        (and ``reply.flags``) and the result is ``HAL_OK`` (0). Otherwise the bytes go to
        ``parser`` as in :meth:`exchange`, and the result is the same: the list of replies, or
        the ``HAL_*`` status of a failure (latched).

        System calls are what a round trip costs beyond the card's own time (one takes about
        8 us on a virtual machine), so the usual case makes two, as the plainest client does:
        one ``send`` and one receive. The stale-byte check of :meth:`exchange` (a ``FIONREAD``
        before the send, a third call) is made instead from the kernel's receive time of the
        received bytes (``SO_TIMESTAMPNS``, the time of the last segment read): bytes received
        before the request was sent are stale, and latch ``HAL_PROTOCOL`` before anything is
        parsed; stale bytes followed by the reply in the same receive are two replies (or
        garbage) to the parser, a protocol error too. Where the kernel gives no receive time,
        the ``FIONREAD`` check runs before the send as in :meth:`exchange`.
        """
        n = self.round_trip(data, deadline_ns)
        if not n:
            return self.latched
        if reply.decode(self._array, n) >= 0:
            self.rtt_ns[self.n_exchanges % RTT_RING] = self.clock() - self._t_sent
            self.n_exchanges += 1
            return HAL_OK
        parser.expect(data[1])
        return self.receive(parser, deadline_ns, self._view[:n])

    def round_trip(self, data, deadline_ns: int) -> int:
        """The I/O of :meth:`exchange_cycle`: the stale-byte check, one ``send`` of ``data``,
        one receive into the buffer (``_array`` / ``_view``); the bytes received, or 0 after a
        failure (then latched). Nothing is parsed: the reply may still be incomplete.

        The usual case runs straight through: two clock reads (the wall clock before the send,
        for the stale-byte check; the link's clock after it, the round trip's start and the
        receive timeout's), the send, one receive with the kernel's receive time. A partial
        send, an expired receive timeout or a receive timeout to move take
        :meth:`_recv_stamped`'s loop.
        """
        sock = self.sock
        if self.latched or sock is None or not self._stamped:
            return self._round_trip_unstamped(data, deadline_ns)
        t_wall = _wall_ns()
        try:
            sent = sock.send(data, _DONTWAIT)
        except BlockingIOError:
            sent = 0
        except OSError as exc:
            self.latch(HAL_IO_ERROR, f"send failed: {exc}")
            return 0
        self._t_sent = t = self.clock()
        if sent != len(data):
            if self.send(data[sent:], deadline_ns):
                return 0
            t = self.clock()
        steps = (deadline_ns - t) // RCVTIMEO_STEP_NS
        if steps != self._rcv_steps or steps <= 0:
            n, t_rx = self._recv_stamped(deadline_ns)
        else:
            try:
                n, anc, _, _ = sock.recvmsg_into(self._bufs, _ANC_SIZE)
            except BlockingIOError:       # the receive timeout expired: check the deadline
                n, t_rx = self._recv_stamped(deadline_ns)
            except OSError as exc:
                self.latch(HAL_IO_ERROR, f"receive failed: {exc}")
                return 0
            else:
                if not n:
                    self.latch(HAL_IO_ERROR, "connection closed by the card")
                    return 0
                if not anc:
                    self._stamped = False
                    return n              # no time given: accepted this once (module docstring)
                sec, nsec = _TIMESPEC(anc[0][2])
                t_rx = sec * 1_000_000_000 + nsec
        if t_rx < t_wall and n:
            self.latch(HAL_PROTOCOL, f"{n} stale byte(s) before the cycle's reply (received "
                       f"{(t_wall - t_rx) * 1e-3:.0f} us before the request was sent)")
            return 0
        return n

    def _round_trip_unstamped(self, data, deadline_ns: int) -> int:
        """:meth:`round_trip` where the kernel gives no receive time (the ``FIONREAD`` check
        before the send, as in :meth:`Transport.exchange`), or on a latched or closed link."""
        if self._before_send():
            return 0
        self._t_sent = self.clock()
        try:
            sent = self.sock.send(data, _DONTWAIT)
        except BlockingIOError:
            sent = 0
        except OSError as exc:
            self.latch(HAL_IO_ERROR, f"send failed: {exc}")
            return 0
        if sent != len(data) and self.send(data[sent:], deadline_ns):
            return 0
        return self._recv(deadline_ns)

    def _recv_stamped(self, deadline_ns: int) -> tuple[int, int]:
        """:meth:`_recv` with the kernel's receive time [ns, CLOCK_REALTIME] of the last
        segment read: (bytes, time); (0, 0) after a failure (then latched). A receive without
        the time stops these checks (the next exchanges check with ``FIONREAD``)."""
        sock = self.sock
        while True:
            remaining = deadline_ns - self.clock()
            if remaining <= 0:
                self.latch(HAL_TIMEOUT, "reply missed its deadline")
                return 0, 0
            try:
                steps = remaining // RCVTIMEO_STEP_NS
                if steps != self._rcv_steps or steps == 0:
                    self._set_rcvtimeo(remaining, steps)
                n, anc, _, _ = sock.recvmsg_into(self._bufs, _ANC_SIZE)
            except BlockingIOError:
                continue                  # the receive timeout expired: check the deadline
            except OSError as exc:
                self.latch(HAL_IO_ERROR, f"receive failed: {exc}")
                return 0, 0
            if n == 0:
                self.latch(HAL_IO_ERROR, "connection closed by the card")
                return 0, 0
            if not anc:
                self._stamped = False
                return n, 1 << 62         # no time given: accepted this once (see above)
            sec, nsec = _TIMESPEC(anc[0][2])
            return n, sec * 1_000_000_000 + nsec

