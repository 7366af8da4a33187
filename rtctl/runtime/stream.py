"""Live view of a run: a decimated stream of named signals as JSON over UDP.

``rtctl run --stream udp://HOST:PORT --stream-hz 50`` sends one JSON object per datagram, the
form PlotJuggler's "UDP Server" reads with its JSON parser (nested objects become the series
``/pose/y_m``, ``/error/contour_m``, ...; the top-level ``timestamp`` field [s] is the run time
of the cycle, so with "use field as timestamp" the plot's time axis is the controller's)::

    {"timestamp": 1.2345, "cycle": 2469, "seq": 61,
     "pose": {"y_m": ..., "z_m": ..., "beta_rad": ...},
     "reference": {"y_m": ..., "z_m": ..., "beta_rad": ...},
     "error": {"y_m": ..., "z_m": ..., "beta_rad": ..., "contour_m": ...},
     "force_cmd_n": {"F1": ..., "F2": ..., "F3": ..., "F4": ...},
     "status": {"core": ..., "hal_read": ..., "hal_write": ..., "stop_state": ...,
                "overruns": ..., "missed": ...},
     "timing_us": {"lateness": ..., "read": ..., "compute": ..., "write": ...}}

One message per block of ``decimation = round(rate_hz / stream_hz)`` grid cycles is sent:
the first row of the block (cycles 0, k, 2k, ... when no deadline was skipped), so the stream
runs at ``rate_hz / k`` messages per second of run time, in fast and real-time mode alike;
``seq`` = cycle // k, so a receiver sees a dropped message as a gap in ``seq``. Non-finite
values are sent as ``null``.

How it stays out of the cycle
    The loop knows nothing of the stream. It writes each cycle's row into the preallocated
    telemetry buffer (:class:`rtctl.runtime.telemetry.Telemetry`, ``data[n]``, then ``n += 1``), as
    it does without a stream. A sender thread wakes ``stream_hz`` times a second (of wall time),
    reads ``tel.n``, and formats and sends the due rows below it: rows the loop has finished
    and never writes again. The bounded queue is the span between the sender's next row and the loop's
    write head: when more than ``queue_rows`` messages are pending (the sender was starved),
    the oldest are skipped and counted as ``dropped``; a send the socket refuses (non-blocking,
    full buffer, unreachable host) is counted in ``send_errors`` and ``dropped``. The loop never
    waits for the sender, shares no lock with it, and allocates nothing for it.

    The runner starts the thread before the real-time set-up, so it keeps the default
    scheduling policy and CPU set (SCHED_FIFO and the CPU pinning are per thread on Linux and
    are applied to the loop's thread afterwards).
"""

from __future__ import annotations

import json
import math
import socket
import threading
from collections import namedtuple
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from rtctl.runtime import telemetry as T

__all__ = ["parse_stream_url", "check_stream_hz", "TelemetryStream", "message_fields"]

#: signals sent, as (group, [(name, record column, scale)]); groups whose columns exist only
GROUPS = (
    ("pose", (("y_m", "q_y_m"), ("z_m", "q_z_m"), ("beta_rad", "q_b_rad"))),
    ("reference", (("y_m", "qd_y_m"), ("z_m", "qd_z_m"), ("beta_rad", "qd_b_rad"))),
    ("error", (("y_m", "e_y_m"), ("z_m", "e_z_m"), ("beta_rad", "e_b_rad"),
               ("contour_m", "ec_m"))),
    ("force_cmd_n", tuple((f"F{i}", f"F{i}_cmd_n") for i in range(1, 5))),
    ("status", (("core", "core_status"), ("hal_read", "hal_read_status"),
                ("hal_write", "hal_write_status"), ("stop_state", "stop_state"),
                ("overruns", "overruns_total"), ("missed", "missed_total"))),
)
STREAM_HZ_MAX = 1000.0


def parse_stream_url(url: str, name: str = "--stream") -> tuple[str, int, Any]:
    """``udp://HOST:PORT`` -> (host, port, socket address); HOST a name or an IP literal.

    Raises
    ------
    ValueError
        Naming ``name`` and the value: not a udp URL, no host, a port outside 1..65535, or a
        host that does not resolve.
    """
    def bad(why: str) -> ValueError:
        return ValueError(f"{name} = {url!r}: {why} (expected udp://HOST:PORT, "
                          "e.g. udp://127.0.0.1:9870)")
    if not isinstance(url, str) or "://" not in url:
        raise bad("not a URL")
    parts = urlsplit(url)
    if parts.scheme != "udp":
        raise bad(f"scheme {parts.scheme!r} is not udp")
    if parts.username or parts.password or parts.path not in ("", "/") or parts.query \
            or parts.fragment:
        raise bad("only a host and a port are allowed")
    host = parts.hostname
    if not host:
        raise bad("no host")
    try:
        port = parts.port
    except ValueError:
        raise bad("the port must be an integer in 1..65535") from None
    if port is None or not 1 <= port <= 65535:
        raise bad("the port must be an integer in 1..65535")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise bad(f"host {host!r} does not resolve ({exc})") from None
    family, _, _, _, addr = infos[0]
    return host, port, (family, addr)


def check_stream_hz(stream_hz: float, rate_hz: float, name: str = "--stream-hz") -> float:
    """``stream_hz`` as a float in (0, min(rate_hz, STREAM_HZ_MAX)]; ValueError naming ``name``."""
    hi = min(float(rate_hz), STREAM_HZ_MAX)
    if not (isinstance(stream_hz, (int, float)) and math.isfinite(stream_hz)
            and 0 < stream_hz <= hi):
        raise ValueError(f"{name} = {stream_hz!r}: must be > 0 and <= {hi:g} (unit Hz; at most "
                         f"the loop rate and {STREAM_HZ_MAX:g})")
    return float(stream_hz)


#: one value of the message: its ``group`` (None: top level), field ``name``, record
#: ``column`` index and ``scale``
Field = namedtuple("Field", "group name column scale")


def message_fields(columns=T.COLUMNS) -> list[Field]:
    """The message layout: one :data:`Field` per value."""
    col = {c: i for i, c in enumerate(columns)}
    fields = [Field(None, "timestamp", col["t_s"], 1.0), Field(None, "cycle", col["cycle"], 1.0)]
    for group, items in GROUPS:
        for fname, c in items:
            if c in col:
                fields.append(Field(group, fname, col[c], 1.0))
    for c in columns:                           # every stage timing of the record, in us
        if c.endswith("_ns"):
            fields.append(Field("timing_us", c[:-3], col[c], 1e-3))
    return fields


def _template(fields) -> str:
    """A %-format string of the message: ``%.10g`` per value (``%.12g`` for the timestamp, in
    the order of ``fields``), ``%d`` for seq.

    The groups of ``fields`` are contiguous (as :func:`message_fields` builds them).
    """
    top: list[str] = []
    groups: dict[str, list[str]] = {}
    for f in fields:
        g, fname = f.group, f.name
        if g is None:
            top.append(f'"{fname}": %.12g' if fname == "timestamp" else f'"{fname}": %.10g')
            if fname == "cycle":
                top.append('"seq": %d')
        else:
            groups.setdefault(g, []).append(f'"{fname}": %.10g')
    parts = top + [f'"{g}": {{{", ".join(items)}}}' for g, items in groups.items()]
    return "{" + ", ".join(parts) + "}"


class TelemetryStream:
    """Sends every ``decimation``-th telemetry row as a JSON datagram, from its own thread.

    Parameters
    ----------
    tel : rtctl.runtime.telemetry.Telemetry
        The run's record (``data``, ``n``), written by the loop.
    url : str
        ``udp://HOST:PORT`` (:func:`parse_stream_url`).
    rate_hz : float
        The loop rate [Hz].
    stream_hz : float
        Messages per second of run time [Hz] (:func:`check_stream_hz`).
    queue_rows : int
        Most messages pending before the oldest are dropped (>= 1).
    """

    def __init__(self, tel, url: str, *, rate_hz: float, stream_hz: float = 50.0,
                 queue_rows: int = 256, url_name: str = "stream",
                 hz_name: str = "stream_hz") -> None:
        self.url = url
        self.host, self.port, (self._family, self._addr) = parse_stream_url(url, url_name)
        self.stream_hz = check_stream_hz(stream_hz, rate_hz, hz_name)
        if int(queue_rows) < 1:
            raise ValueError(f"queue_rows = {queue_rows!r}: must be >= 1")
        self.tel = tel
        self.rate_hz = float(rate_hz)
        self.decimation = max(1, int(round(self.rate_hz / self.stream_hz)))
        self.queue_rows = int(queue_rows)
        self.fields = message_fields()
        self._idx = np.array([f.column for f in self.fields], dtype=np.intp)
        self._scale = np.array([f.scale for f in self.fields])
        self._template = _template(self.fields)
        self._interval = 1.0 / self.stream_hz
        self.sent = self.dropped = self.send_errors = 0
        self._next = 0
        self._last_block = -1
        self._c_cycle = T.COL["cycle"]
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sock: socket.socket | None = None

    # -- formatting (sender thread) ------------------------------------------------------
    def message(self, row_index: int) -> bytes:
        """The datagram of telemetry row ``row_index``."""
        vals = self.tel.data[row_index, self._idx] * self._scale
        seq = int(self.tel.data[row_index, self._c_cycle]) // self.decimation
        if np.isfinite(vals).all():
            v = vals.tolist()
            return (self._template % (v[0], v[1], seq, *v[2:])).encode()
        doc: dict = {}
        for f, x in zip(self.fields, vals.tolist()):
            group, fname = f.group, f.name
            x = x if math.isfinite(x) else None
            (doc if group is None else doc.setdefault(group, {}))[fname] = x
            if fname == "cycle" and group is None:
                doc["seq"] = seq
        return json.dumps(doc, separators=(", ", ": ")).encode()

    # -- the thread --------------------------------------------------------------------
    def open(self) -> None:
        """Open the (non-blocking) socket; :meth:`pump` can then be called by hand."""
        if self._sock is None:
            sock = socket.socket(self._family, socket.SOCK_DGRAM)
            sock.setblocking(False)
            self._sock = sock

    def start(self) -> None:
        """Open the socket and start the sender thread (call before the real-time set-up)."""
        if self._thread is not None:
            return
        self.open()
        self._thread = threading.Thread(target=self._run, name="rtctl-stream", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        wait = self._stop.wait
        while not wait(self._interval):
            self.pump()

    def pump(self) -> int:
        """Send the decimated rows finished since the last call; returns how many were sent.

        A row is due when its grid cycle enters a new block of ``decimation`` cycles (in fast
        mode rows and cycles coincide; in real-time mode a skipped deadline leaves a cycle out
        of the record, and the block's message is then the first row inside it).
        """
        n = self.tel.n                  # rows below n are complete and never written again
        nxt = self._next
        if nxt >= n:
            return 0
        block = (self.tel.data[nxt:n, self._c_cycle] // self.decimation).astype(np.int64)
        prev = np.empty_like(block)
        prev[0] = self._last_block
        prev[1:] = block[:-1]
        due = np.flatnonzero(block != prev) + nxt
        self._last_block = int(block[-1])
        self._next = n
        if due.size > self.queue_rows:
            self.dropped += int(due.size - self.queue_rows)
            due = due[due.size - self.queue_rows:]
        sock, addr, sent = self._sock, self._addr, 0
        for r in due.tolist():
            try:
                sock.sendto(self.message(r), addr)
                sent += 1
            except OSError:             # full buffer (non-blocking), unreachable, refused
                self.send_errors += 1
                self.dropped += 1
        self.sent += sent
        return sent

    def stop(self) -> dict:
        """Stop the thread, send what is pending, close the socket; returns :meth:`stats`.

        Idempotent; call it before the telemetry record is finalised.
        """
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        if self._sock is not None:
            self.pump()
            self._sock.close()
            self._sock = None
        return self.stats()

    def stats(self) -> dict:
        """URL, rates, decimation and the counts (for the summary and the record)."""
        return {"url": self.url, "stream_hz": self.stream_hz,
                "effective_hz": self.rate_hz / self.decimation, "decimation": self.decimation,
                "queue_rows": self.queue_rows, "sent": self.sent, "dropped": self.dropped,
                "send_errors": self.send_errors}
