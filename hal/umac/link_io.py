"""The cycle's send and a bounded poll for its reply, in one compiled call without the GIL.

A blocking receive sleeps until the reply arrives and then waits for the scheduler to wake the
thread: on the development VM that wake-up is tens of microseconds, about a fifth of a
loopback round trip to the card emulator. :func:`send_poll_recv` sends the request and then polls the
socket without blocking (``MSG_DONTWAIT``) for up to a window (``hal.umac.receive_spin_us``),
so a reply that comes within the window is taken as soon as it is there; the transport then
blocks for the rest of the deadline as usual (:meth:`hal.umac.transport_cycle.CycleLink.
round_trip`). The poll runs in compiled code, calling the C library's ``send``, ``recv`` and
``clock_gettime`` directly (numba ``ExternalFunction``: symbols of the process's libc, so the
kernel caches like any other), and holds no GIL: other threads (the live stream's sender) run
while it waits. It costs a busy core for up to the window per cycle: use it where the loop has
a core of its own (``isolcpus``) and the card answers within the window (``rtctl probe``
measures the card's reply time).

Errors are not decoded here (no ``errno``): a send that did not complete, or a window without
a reply (a receive error included), hands over to the Python path, which repeats the call
where the error, if any, is raised and latched with its message.
"""

from __future__ import annotations

import socket
import time

import numpy as np
from numba.core import types as nbt

from rtctl.model._jit import kernel

__all__ = ["send_poll_recv", "warm_up", "POLL_NO_REPLY", "POLL_SENT_BASE"]

_SEND_FLAGS = socket.MSG_DONTWAIT | socket.MSG_NOSIGNAL   # never block, never SIGPIPE
_RECV_FLAGS = socket.MSG_DONTWAIT
_CLOCK = time.CLOCK_MONOTONIC
POLL_NO_REPLY = -1             # sent; nothing received within the window (or a receive error)
POLL_SENT_BASE = -2            # the send did not complete: -2 - (bytes sent, 0 after an error)

_IO = nbt.intp(nbt.int32, nbt.voidptr, nbt.uintp, nbt.int32)
_c_send = nbt.ExternalFunction("send", _IO)
_c_recv = nbt.ExternalFunction("recv", _IO)
_c_clock_gettime = nbt.ExternalFunction("clock_gettime", nbt.int32(nbt.int32, nbt.voidptr))


@kernel
def _now_ns(ts):
    _c_clock_gettime(_CLOCK, ts.ctypes.data)
    return ts[0] * 1_000_000_000 + ts[1]


@kernel
def send_poll_recv(fd, req, nreq, buf, window_ns, ts):
    """Send ``req[:nreq]`` on socket ``fd``, then poll a receive into ``buf`` for up to
    ``window_ns`` [ns, CLOCK_MONOTONIC]; ``ts`` is an int64 (2,) workspace (a timespec).

    Returns
    -------
    int
        ``n > 0``: bytes received into ``buf``; ``0``: the peer closed the connection;
        ``POLL_NO_REPLY``: sent, nothing received within the window (or a receive error);
        ``POLL_SENT_BASE - k``: the send did not complete, ``k`` bytes went out (0 after an
        error or a full send buffer).
    """
    sent = _c_send(fd, req.ctypes.data, nreq, _SEND_FLAGS)
    if sent != nreq:
        return POLL_SENT_BASE - max(sent, 0)
    t_end = _now_ns(ts) + window_ns
    while True:
        n = _c_recv(fd, buf.ctypes.data, buf.shape[0], _RECV_FLAGS)
        if n >= 0:
            return n
        if _now_ns(ts) >= t_end:
            return POLL_NO_REPLY


def warm_up(buf: np.ndarray, ts: np.ndarray) -> None:
    """Compile (or load) the kernel for the transport's arrays (a bad descriptor: the send
    fails at once, nothing is sent)."""
    send_poll_recv(-1, np.zeros(1, dtype=np.uint8), 0, buf, 0, ts)
