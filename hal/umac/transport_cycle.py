"""The cycle's exchange on the link: two system calls, no check of the socket of its own.

:class:`CycleLink` is the part of :class:`hal.umac.transport.Transport` that runs every cycle
(:meth:`CycleLink.exchange_cycle`, :meth:`CycleLink.round_trip`). System calls are what a
round trip costs beyond the card's own time (one takes about 8 us on the development VM, more
than the Python around it), so the usual case makes two, as the plainest client does: one
``send`` and one ``recv_into`` the transport's buffer.

The stale-byte check of :meth:`Transport.exchange` (a ``FIONREAD`` before the send: bytes
waiting then mean the stream is out of step) would be a third, and it cannot see a stale reply
that arrives after the request went out (a reply that came after its deadline; a card one
reply behind). The cycle's check is on the content instead: the backend's cycle line writes
the heartbeat and reads it back, and a reply that does not echo the value its request wrote is
refused (:mod:`hal.umac.cycle`, ``R_ECHO``). Stale bytes followed by the reply in the same
receive are two replies (or garbage) to the parser, a protocol error here already. A caller of
:meth:`exchange_cycle` whose line does not read back something it wrote gets no stale check.
"""

from __future__ import annotations

import socket

from hal.interface import HAL_IO_ERROR, HAL_OK
from hal.umac import protocol as proto
from hal.umac.link_io import POLL_SENT_BASE, send_poll_recv
from rtctl.model._jit import compiled_entry

__all__ = ["CycleLink", "RTT_RING", "RCVTIMEO_STEP_NS"]

_DONTWAIT = socket.MSG_DONTWAIT

RTT_RING = 4096                                # round trips kept for statistics
RCVTIMEO_STEP_NS = 50_000                      # the receive timeout moves in these steps


class CycleLink:
    """The per-cycle exchange (mixed into ``Transport``: its socket, buffer, latch, clock)."""

    def exchange_cycle(self, data, reply, parser: proto.ReplyParser, deadline_ns: int,
                       array=None) -> list[proto.Reply] | int:
        """The cycle's exchange: like :meth:`exchange`, with the reply parsed in place.

        ``reply`` is a :class:`hal.umac.cycle_codec.CycleReply`. When the first receive holds
        the whole plain reply it expects, it is parsed into ``reply.values`` / ``reply.words``
        (and ``reply.flags``) and the result is ``HAL_OK`` (0). Otherwise the bytes go to
        ``parser`` as in :meth:`exchange`, and the result is the same: the list of replies, or
        the ``HAL_*`` status of a failure (latched).

        Two system calls in the usual case (module docstring); the stale check is the
        caller's, on the content of the reply (the backend's heartbeat echo). ``array``: see
        :meth:`round_trip`.
        """
        n = self.round_trip(data, deadline_ns, array)
        if not n:
            return self.latched
        if reply.decode(self._array, n) >= 0:
            self.rtt_ns[self.n_exchanges % RTT_RING] = self.clock() - self._t_sent
            self.n_exchanges += 1
            return HAL_OK
        parser.expect(data[1])
        return self.receive(parser, deadline_ns, self._view[:n])

    def round_trip(self, data, deadline_ns: int, array=None) -> int:
        """The I/O of :meth:`exchange_cycle`: one ``send`` of ``data``, one receive into the
        buffer (``_array`` / ``_view``); the bytes received, or 0 after a failure (then
        latched). Nothing is parsed: the reply may still be incomplete.

        The usual case runs straight through: the send, one clock read (the round trip's
        start and the receive timeout's), one ``recv_into`` under the kernel receive timeout
        already set. A partial send, an expired receive timeout or a receive timeout to move
        take :meth:`_recv`'s loop; a latched or closed link returns at once.

        With a receive window (``spin_ns``) and ``array``, a uint8 array that holds ``data``
        at its start when ``data`` is a memoryview (the cycle line's own buffer), the send and
        the poll for the reply are one compiled call (:mod:`hal.umac.link_io`); what it
        leaves (the rest of a send, a reply later than the window) takes the same paths.
        """
        sock = self.sock
        if self.latched or sock is None:
            self._before_send()           # the latch, or "not connected" latched
            return 0
        if self.spin_ns and array is not None and type(data) is memoryview:
            return self._round_trip_polled(data, deadline_ns, array)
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
            return self._recv(deadline_ns)
        try:
            n = sock.recv_into(self._buf)
        except BlockingIOError:           # the receive timeout expired: check the deadline
            return self._recv(deadline_ns)
        except OSError as exc:
            self.latch(HAL_IO_ERROR, f"receive failed: {exc}")
            return 0
        if not n:
            self.latch(HAL_IO_ERROR, "connection closed by the card")
        return n

    def _round_trip_polled(self, data, deadline_ns: int, array) -> int:
        """:meth:`round_trip` through :func:`hal.umac.link_io.send_poll_recv`: the round
        trip's start is the clock read before the send."""
        poll = self._poll_entry if array is self._poll_bound else self._bind_poll(array)
        self._t_sent = t = self.clock()
        r = poll(self._fd, array, len(data), self._array, min(self.spin_ns, deadline_ns - t),
                 self._ts)
        if r > 0:
            return r
        if r == 0:
            self.latch(HAL_IO_ERROR, "connection closed by the card")
            return 0
        if r <= POLL_SENT_BASE:           # the rest of the send (all of it after an error)
            if self.send(data[POLL_SENT_BASE - r:], deadline_ns):
                return 0
        else:
            self.n_spin_misses += 1       # no reply within the window
        return self._recv(deadline_ns)    # block until the deadline

    def _bind_poll(self, array):
        """The poll kernel's compiled entry for ``array``'s type, bound to ``array`` (the
        caller passes the same array every cycle: compared by identity, no type dispatch)."""
        entry = compiled_entry(send_poll_recv, (self._fd, array, 0, self._array, 0, self._ts))
        if entry is None:
            return send_poll_recv         # another type: the dispatcher checks and compiles
        self._poll_bound, self._poll_entry = array, entry
        return entry
