"""The Turbo PMAC Ethernet wire codec: request headers and stream parsers. No sockets, no clock.

Framing
-------
Every request is an 8-byte header followed by an optional payload::

    byte 0    RequestType   0x40 host -> card (VR_DOWNLOAD), 0xC0 card -> host (VR_UPLOAD)
    byte 1    Request       the request code (below)
    bytes 2-3 wValue        request argument (the control character of CTRL_RESPONSE)
    bytes 4-5 wIndex        second argument, 0 for every request used here
    bytes 6-7 wLength       BIG-endian: payload length, or the reply length asked for
    bytes 8.. payload       the ASCII command line of GETRESPONSE (no CR needed)

The byte order of wValue/wIndex differs between published clients (UNCONFIRMED which one the
firmware expects); every builder takes ``byteorder`` ("big" or "little"). It only matters for
CTRL_RESPONSE: GETRESPONSE, GETBUFFER, READREADY and FLUSH carry wValue = wIndex = 0.

==============  ====  =====  ===========================================================
request          code  type   reply
==============  ====  =====  ===========================================================
GETRESPONSE      0xBF  0x40   text (below), at most 1400 bytes per chunk
GETBUFFER        0xC5  0xC0   the next chunk of a long text reply; a leading NUL = empty
READREADY        0xC2  0xC0   2 bytes; first byte non-zero = reply data waiting
FLUSH            0xB3  0x40   1 byte (0x40 reported in practice; the manual says Ctrl-X)
CTRL_RESPONSE    0xC4  0xC0   text, framed as GETRESPONSE (UNCONFIRMED for Ctrl-K)
==============  ====  =====  ===========================================================

Text replies need the card settings **I3=2** (acknowledge with ACK, no LF) and **I6=1**
(errors as ``<BELL>ERRnnn<CR>``); **I4=0** is recommended (no checksums). Then::

    v1<CR>v2<CR>...vn<CR><ACK>                 n data lines (n may be 0)
    v1<CR><BELL>ERR003<CR>                     an error; the data lines before it are kept
    <STX>text<CR>                              a line sent by a PLC SEND (I64=1), kept apart

Whether an ACK follows the error line on Ethernet is UNCONFIRMED (``error_ack``). A LF is
skipped (I3=1/3 framing), a NUL at the start of a reply means "nothing to send" (GETBUFFER) or
"card busy". Any other control or non-ASCII byte is garbage: the reply is still framed, but
marked :attr:`ReplyKind.GARBAGE`. A chunk of 1400 bytes without a terminator is reported as
:attr:`ReplyKind.MORE`: send GETBUFFER and call :meth:`ReplyParser.expect` for it; the final
reply then carries every line of the whole answer.

TCP is a byte stream: the parser accepts any split of the bytes (one byte at a time, several
replies in one segment). Buffers are bounded; overflow is a protocol error, never growth. The
card's side of the codec (parsing requests, formatting replies) is :mod:`hal.umac.card_side`.
"""

from __future__ import annotations

import enum
import re
from collections import deque
from typing import NamedTuple

__all__ = [
    "VR_DOWNLOAD", "VR_UPLOAD", "VR_PMAC_SENDLINE", "VR_PMAC_FLUSH", "VR_PMAC_GETRESPONSE",
    "VR_PMAC_READREADY", "VR_CTRL_RESPONSE", "VR_PMAC_GETBUFFER", "REQUEST_NAMES",
    "ACK", "CR", "LF", "BELL", "STX", "NUL", "CTRL_K", "CTRL_X", "FLUSH_ACK",
    "HEADER_SIZE", "MAX_CHUNK", "MAX_REQUEST_DATA",
    "build_header", "getresponse_request", "getbuffer_request", "readready_request",
    "flush_request", "ctrl_response_request",
    "ReplyKind", "Reply", "ReplyParser",
]

# ----------------------------------------------------------------------------- constants
VR_DOWNLOAD = 0x40          # RequestType: host -> card
VR_UPLOAD = 0xC0            # RequestType: card -> host

VR_PMAC_SENDLINE = 0xB0
VR_PMAC_FLUSH = 0xB3
VR_PMAC_GETRESPONSE = 0xBF
VR_PMAC_READREADY = 0xC2
VR_CTRL_RESPONSE = 0xC4
VR_PMAC_GETBUFFER = 0xC5

REQUEST_NAMES = {
    VR_PMAC_SENDLINE: "SENDLINE", VR_PMAC_FLUSH: "FLUSH", VR_PMAC_GETRESPONSE: "GETRESPONSE",
    VR_PMAC_READREADY: "READREADY", VR_CTRL_RESPONSE: "CTRL_RESPONSE",
    VR_PMAC_GETBUFFER: "GETBUFFER",
}
# the RequestType each request is sent with
REQUEST_TYPES = {
    VR_PMAC_SENDLINE: VR_DOWNLOAD, VR_PMAC_FLUSH: VR_DOWNLOAD, VR_PMAC_GETRESPONSE: VR_DOWNLOAD,
    VR_PMAC_READREADY: VR_UPLOAD, VR_CTRL_RESPONSE: VR_UPLOAD, VR_PMAC_GETBUFFER: VR_UPLOAD,
}
# requests followed by a payload of wLength bytes (the others ask wLength bytes back)
PAYLOAD_REQUESTS = frozenset({VR_PMAC_SENDLINE, VR_PMAC_GETRESPONSE})   # header + payload
# fixed-length binary replies: request -> number of bytes
_FIXED_REPLIES = {VR_PMAC_FLUSH: 1, VR_PMAC_READREADY: 2, VR_PMAC_SENDLINE: 1}

ACK = 0x06
CR = 0x0D
LF = 0x0A
BELL = 0x07
STX = 0x02
NUL = 0x00
CTRL_K = 0x0B
CTRL_X = 0x18
FLUSH_ACK = 0x40            # the byte cards are reported to answer FLUSH with

HEADER_SIZE = 8
MAX_CHUNK = 1400            # reply bytes per packet (GETRESPONSE / GETBUFFER)
MAX_REQUEST_DATA = 1492     # payload bytes per request
MAX_REPLY = 16 * MAX_CHUNK  # one logical reply across GETBUFFER chunks
MAX_LINES = 512             # data lines in one logical reply

BYTEORDERS = ("big", "little")


# ----------------------------------------------------------------------------- requests
def build_header(request_type: int, request: int, wvalue: int = 0, windex: int = 0,
                 wlength: int = 0, *, byteorder: str = "big") -> bytes:
    """The 8-byte request header.

    Parameters
    ----------
    request_type : int
        ``VR_DOWNLOAD`` (0x40) or ``VR_UPLOAD`` (0xC0).
    request : int
        Request code, 0..255 (``VR_PMAC_*``).
    wvalue, windex : int
        16-bit arguments, packed in ``byteorder``.
    wlength : int
        16-bit length, always big-endian.
    byteorder : {"big", "little"}
        Byte order of wValue and wIndex (UNCONFIRMED on the card; configurable).

    Returns
    -------
    bytes
        8 bytes.

    Raises
    ------
    ValueError
        If a field is out of range or ``byteorder`` is unknown.
    """
    if byteorder not in BYTEORDERS:
        raise ValueError(f"byteorder = {byteorder!r}: must be one of 'big', 'little'")
    for name, value, hi in (("request_type", request_type, 0xFF), ("request", request, 0xFF),
                            ("wvalue", wvalue, 0xFFFF), ("windex", windex, 0xFFFF),
                            ("wlength", wlength, 0xFFFF)):
        if not isinstance(value, int) or not 0 <= value <= hi:
            raise ValueError(f"{name} = {value!r}: must be an integer in [0, {hi}]")
    return (bytes((request_type, request)) + wvalue.to_bytes(2, byteorder)
            + windex.to_bytes(2, byteorder) + wlength.to_bytes(2, "big"))


def getresponse_request(command: str | bytes, *, byteorder: str = "big") -> bytes:
    """A GETRESPONSE request carrying one ASCII command line (no CR needed).

    Raises
    ------
    ValueError
        If the line is longer than ``MAX_REQUEST_DATA`` (1492) bytes, is not ASCII, or
        contains a CR/LF (one request carries one line).
    """
    data = command.encode("ascii") if isinstance(command, str) else bytes(command)
    if len(data) > MAX_REQUEST_DATA:
        raise ValueError(f"command length = {len(data)}: must be <= {MAX_REQUEST_DATA} bytes")
    if not data.isascii() or b"\r" in data or b"\n" in data:
        raise ValueError(f"command = {data[:40]!r}: must be one line of ASCII without CR/LF")
    return build_header(VR_DOWNLOAD, VR_PMAC_GETRESPONSE, 0, 0, len(data),
                        byteorder=byteorder) + data


_GETRESPONSE_HEAD = bytes((VR_DOWNLOAD, VR_PMAC_GETRESPONSE, 0, 0, 0, 0))
_WLENGTH = tuple(n.to_bytes(2, "big") for n in range(MAX_REQUEST_DATA + 1))   # wLength fields


def getresponse_cycle_request(line: str) -> bytes:
    """:func:`getresponse_request` for the per-cycle line, without its checks.

    The cycle line is built from a format checked once at configure time (ASCII, one line,
    short), so the hot path only packs it: wValue = wIndex = 0 (no byte-order question),
    wLength big-endian. ``tests/test_umac_protocol.py`` checks it equals the checked form.
    """
    return _GETRESPONSE_HEAD + _WLENGTH[len(line)] + line.encode("ascii")


def getbuffer_request(max_len: int = MAX_CHUNK) -> bytes:
    """A GETBUFFER request asking for at most ``max_len`` (1..1400) further reply bytes."""
    if not isinstance(max_len, int) or not 1 <= max_len <= MAX_CHUNK:
        raise ValueError(f"max_len = {max_len!r}: must be an integer in [1, {MAX_CHUNK}]")
    return build_header(VR_UPLOAD, VR_PMAC_GETBUFFER, 0, 0, max_len)


def readready_request() -> bytes:
    """A READREADY request (2-byte answer; first byte non-zero = data waiting)."""
    return build_header(VR_UPLOAD, VR_PMAC_READREADY, 0, 0, 2)


def flush_request() -> bytes:
    """A FLUSH request (the card empties its queues and answers one byte)."""
    return build_header(VR_DOWNLOAD, VR_PMAC_FLUSH, 0, 0, 0)


def ctrl_response_request(char: int, *, byteorder: str = "big") -> bytes:
    """A CTRL_RESPONSE request for control character ``char`` (1..31), e.g. ``CTRL_K``.

    The character travels in wValue; ``byteorder`` decides in which byte it lands
    (UNCONFIRMED on the card).
    """
    if not isinstance(char, int) or not 1 <= char <= 0x1F:
        raise ValueError(f"char = {char!r}: must be a control character code in [1, 31]")
    return build_header(VR_UPLOAD, VR_CTRL_RESPONSE, char, 0, 1, byteorder=byteorder)


# ----------------------------------------------------------------------------- replies
class ReplyKind(enum.IntEnum):
    """How a reply ended."""

    OK = 0        # text reply terminated by ACK
    ERROR = 1     # text reply ending in <BELL>ERRnnn<CR>; ``error_code`` = nnn
    MORE = 2      # 1400-byte chunk without terminator: send GETBUFFER for the rest
    BYTES = 3     # fixed-length binary reply (FLUSH, READREADY); ``data`` holds it
    EMPTY = 4     # a leading NUL: nothing buffered (GETBUFFER) or card busy
    GARBAGE = 5   # protocol error: bytes that fit no frame, unexpected data or overflow


class Reply(NamedTuple):
    """One parsed reply (an immutable named tuple: built in one C call on the per-cycle path).

    Attributes
    ----------
    kind : ReplyKind
        How the reply ended.
    request : int
        Request code it answers (``VR_*``); 0 for bytes nobody asked for.
    lines : tuple of str
        Data lines in order (for MORE: the lines complete so far).
    error_code : int
        nnn of ``ERRnnn`` (0 when none; -1 for a BELL without a readable code).
    stx_lines : tuple of str
        Lines tagged with STX (PLC ``SEND`` messages), not counted as data.
    data : bytes
        The bytes of a fixed-length reply, or the first bytes of garbage.
    detail : str
        Why a reply is GARBAGE, for people.
    """

    kind: ReplyKind
    request: int
    lines: tuple = ()
    error_code: int = 0
    stx_lines: tuple = ()
    data: bytes = b""
    detail: str = ""


_OK = ReplyKind.OK


# a byte that needs attention in text mode: any control or non-ASCII byte
_SPECIAL = re.compile(rb"[\x00-\x1f\x7f-\xff]")
# a whole plain reply in one chunk: printable lines, each ended by CR, then ACK
_PLAIN_REPLY = re.compile(rb"(?:[\x20-\x7e]*\r)*\x06")
_ERR_RE = re.compile(r"ERR(\d{3})")


class ReplyParser:
    """Stream parser for the card's replies.

    Call :meth:`expect` once per request sent (the reply form depends on the request), then
    :meth:`feed` every received chunk of bytes; it returns the replies completed so far.

    Parameters
    ----------
    error_ack : bool
        True if an ACK follows ``<BELL>ERRnnn<CR>`` (UNCONFIRMED on Ethernet; default False).
    max_reply : int
        Bound on one logical reply (bytes, across GETBUFFER chunks).
    max_line : int
        Bound on one data line (bytes).
    """

    def __init__(self, *, error_ack: bool = False, max_reply: int = MAX_REPLY,
                 max_line: int = MAX_CHUNK) -> None:
        self.error_ack = bool(error_ack)
        self.max_reply = int(max_reply)
        self.max_line = int(max_line)
        self._queue: deque[int] = deque()
        self._line, self._fixed, self._side = bytearray(), bytearray(), bytearray()
        self._lines: list[str] = []
        self._stx: list[str] = []
        self.reset()

    # -- state ---------------------------------------------------------------------
    def reset(self) -> None:
        """Forget every expectation and partial reply (after a resynchronisation)."""
        self._queue.clear()
        self._paused = False
        self._side.clear()
        self._new_reply()

    def _new_reply(self) -> None:
        self._line.clear()
        self._lines.clear()
        self._stx.clear()
        self._fixed.clear()
        self._line_stx = False
        self._in_bell = False
        self._err_code = 0
        self._await_ack = False
        self._garbage = ""
        self._chunk = 0
        self._total = 0

    @property
    def pending(self) -> int:
        """Number of replies still expected."""
        return len(self._queue)

    @property
    def busy(self) -> bool:
        """True while a reply is partly received or a long reply waits for GETBUFFER."""
        return self._paused or self._total > 0

    def expect(self, request: int) -> None:
        """Register that a reply to ``request`` (a ``VR_*`` code) is due next.

        After a MORE reply, ``expect(VR_PMAC_GETBUFFER)`` continues the same logical reply;
        a READREADY may be asked (and answered) before that.
        """
        if self._paused and request == VR_PMAC_GETBUFFER:
            self._paused = False
            self._chunk = 0
            return
        self._queue.append(int(request))

    # -- feeding ---------------------------------------------------------------------
    def feed(self, data: bytes | bytearray | memoryview) -> list[Reply]:
        """Consume received bytes; return every reply they complete (possibly none)."""
        if (self._queue and not self._total and not self._paused
                and self._queue[0] not in _FIXED_REPLIES):
            reply = self._plain(data)
            if reply is not None:
                return [reply]
        out: list[Reply] = []
        mv = memoryview(data)
        i, n = 0, len(mv)
        while i < n:
            if self._paused and len(self._queue) > 1 and self._queue[1] in _FIXED_REPLIES:
                i = self._feed_side(mv, i, out)
                continue
            if not self._queue or self._paused:
                out.append(Reply(ReplyKind.GARBAGE, 0, data=bytes(mv[i:i + 64]),
                                 detail=f"{n - i} unexpected byte(s) with no reply due"))
                break
            request = self._queue[0]
            fixed = _FIXED_REPLIES.get(request)
            if fixed is not None:
                i = self._feed_fixed(mv, i, fixed, request, out)
            else:
                i = self._feed_text(mv, i, request, out)
        return out

    def _plain(self, data) -> Reply | None:
        """The common case in one step: ``data`` is exactly one plain reply (lines, ACK) to the
        text request at the head of the queue, within every bound; its Reply is the one the
        byte-wise path would give. None for anything else (the byte-wise path takes it)."""
        n = len(data)
        if n > MAX_CHUNK or n > self.max_reply or _PLAIN_REPLY.fullmatch(data) is None:
            return None
        lines = str(data, "ascii").split("\r")
        lines.pop()                                  # the ACK after the last CR
        # (n bytes hold at most n lines of at most n - 1 bytes: the bounds need no check then)
        if (n > MAX_LINES and len(lines) > MAX_LINES) or (
                n > self.max_line and lines and max(map(len, lines)) > self.max_line):
            return None
        return Reply(_OK, self._queue.popleft(), tuple(lines))

    def _finish(self, reply: Reply, out: list[Reply]) -> None:
        self._queue.popleft()
        self._new_reply()
        out.append(reply)

    def _feed_fixed(self, mv, i, size, request, out) -> int:
        take = min(size - len(self._fixed), len(mv) - i)
        self._fixed += mv[i:i + take]
        self._total += take
        if len(self._fixed) == size:
            self._finish(Reply(ReplyKind.BYTES, request, data=bytes(self._fixed)), out)
        return i + take

    def _feed_side(self, mv, i, out) -> int:
        """A fixed-length reply (READREADY) while a long reply waits for GETBUFFER."""
        request = self._queue[1]
        size = _FIXED_REPLIES[request]
        take = min(size - len(self._side), len(mv) - i)
        self._side += mv[i:i + take]
        if len(self._side) == size:
            del self._queue[1]
            out.append(Reply(ReplyKind.BYTES, request, data=bytes(self._side)))
            self._side.clear()
        return i + take

    def _feed_text(self, mv, i, request, out) -> int:
        n = len(mv)
        while True:
            if self._chunk >= MAX_CHUNK:
                return self._chunk_full(request, i, out)
            if i >= n:
                return i
            end = min(n, i + MAX_CHUNK - self._chunk)
            m = _SPECIAL.search(mv, i, end)
            stop = m.start() if m else end
            if stop > i:
                self._take_printable(mv[i:stop])
                i = stop
                continue
            byte = mv[i]
            i += 1
            self._chunk += 1
            self._total += 1
            if self._control(byte, request, out):
                return i
            if self._total > self.max_reply:
                self._finish(self._reply(ReplyKind.GARBAGE, request,
                                         f"reply longer than {self.max_reply} bytes"), out)
                return i

    def _take_printable(self, chunk) -> None:
        size = len(chunk)
        self._chunk += size
        self._total += size
        if self._await_ack:
            self._garbage = self._garbage or "text after an error line"
        elif len(self._line) + size > self.max_line:
            self._garbage = self._garbage or f"line longer than {self.max_line} bytes"
        else:
            self._line += chunk

    def _chunk_full(self, request, i, out) -> int:
        self._chunk = 0
        if self._garbage or self._total >= self.max_reply:
            self._finish(self._reply(ReplyKind.GARBAGE, request,
                                     self._garbage or f"reply longer than {self.max_reply} bytes"),
                         out)
            return i
        self._paused = True
        out.append(self._reply(ReplyKind.MORE, request))
        return i

    def _reply(self, kind: ReplyKind, request: int, detail: str = "") -> Reply:
        if self._garbage and kind != ReplyKind.MORE:
            kind, detail = ReplyKind.GARBAGE, detail or self._garbage
        return Reply(kind, request, tuple(self._lines), self._err_code, tuple(self._stx),
                     detail=detail or self._garbage)

    def _control(self, byte: int, request: int, out: list[Reply]) -> bool:
        """Handle one control byte; True when it completed the current reply."""
        if byte == ACK:
            if self._line and not self._await_ack:
                self._end_line()
            kind = ReplyKind.ERROR if self._await_ack else ReplyKind.OK
            self._finish(self._reply(kind, request), out)
            return True
        if self._await_ack:
            self._garbage = self._garbage or f"byte 0x{byte:02x} after an error line"
            return False
        if byte == CR:
            if self._in_bell:
                match = _ERR_RE.search(self._line.decode("ascii", "replace"))
                self._err_code = int(match.group(1)) if match else -1
                self._line.clear()
                self._in_bell = False
                if self.error_ack:
                    self._await_ack = True
                    return False
                self._finish(self._reply(ReplyKind.ERROR, request), out)
                return True
            self._end_line()
        elif byte == BELL:
            if self._line:
                self._end_line()
            self._in_bell = True
        elif byte == STX and not self._line:
            self._line_stx = True
        elif byte == LF:
            pass
        elif byte == NUL and self._total == 1:
            self._finish(Reply(ReplyKind.EMPTY, request), out)
            return True
        else:
            self._garbage = self._garbage or f"unexpected byte 0x{byte:02x}"
        return False

    def _end_line(self) -> None:
        text = self._line.decode("ascii")
        if self._line_stx:
            if len(self._stx) < MAX_LINES:
                self._stx.append(text)
        elif len(self._lines) < MAX_LINES:
            self._lines.append(text)
        else:
            self._garbage = self._garbage or f"more than {MAX_LINES} lines"
        self._line.clear()
        self._line_stx = False
