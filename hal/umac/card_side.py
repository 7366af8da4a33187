"""The card's side of the Turbo PMAC Ethernet wire codec: requests parsed, replies formatted.

The card emulator (:mod:`sim_hal.emulator`) and the tests speak it; the host's side (request
builders, :class:`hal.umac.protocol.ReplyParser`) and the framing are in
:mod:`hal.umac.protocol`. No sockets, no clock. :class:`RequestParser` accepts any split of
the bytes; its buffer is bounded.
"""

from __future__ import annotations

from dataclasses import dataclass

from hal.umac.protocol import (BYTEORDERS, HEADER_SIZE, MAX_REQUEST_DATA, PAYLOAD_REQUESTS,
                               REQUEST_NAMES, VR_DOWNLOAD, VR_UPLOAD)

__all__ = ["Request", "RequestParser", "format_text_reply", "format_error_reply"]


@dataclass(frozen=True, slots=True)
class Request:
    """One parsed request (card side).

    ``error`` is non-empty when the header could not be framed; the parser then dropped
    everything it had buffered.
    """

    request_type: int
    request: int
    wvalue: int = 0
    windex: int = 0
    wlength: int = 0
    payload: bytes = b""
    error: str = ""

    @property
    def name(self) -> str:
        return REQUEST_NAMES.get(self.request, f"0x{self.request:02x}")


class RequestParser:
    """Stream parser for requests, used by the card emulator.

    Parameters
    ----------
    byteorder : {"big", "little"}
        How this card reads wValue / wIndex.
    max_buffer : int
        Bound on buffered bytes; a header that cannot be framed, or more buffered bytes than
        this, yields a :class:`Request` with ``error`` set and clears the buffer.
    """

    def __init__(self, *, byteorder: str = "big",
                 max_buffer: int = 4 * (HEADER_SIZE + MAX_REQUEST_DATA)) -> None:
        if byteorder not in BYTEORDERS:
            raise ValueError(f"byteorder = {byteorder!r}: must be one of 'big', 'little'")
        self.byteorder = byteorder
        self.max_buffer = int(max_buffer)
        self._buf = bytearray()

    def reset(self) -> None:
        """Drop every buffered byte."""
        self._buf.clear()

    def feed(self, data: bytes | bytearray | memoryview) -> list[Request]:
        """Consume received bytes; return every request they complete."""
        self._buf += data
        out: list[Request] = []
        buf = self._buf
        pos = 0
        while len(buf) - pos >= HEADER_SIZE:
            rtype, code = buf[pos], buf[pos + 1]
            wvalue = int.from_bytes(buf[pos + 2:pos + 4], self.byteorder)
            windex = int.from_bytes(buf[pos + 4:pos + 6], self.byteorder)
            wlength = int.from_bytes(buf[pos + 6:pos + 8], "big")
            problem = ""
            if rtype not in (VR_DOWNLOAD, VR_UPLOAD):
                problem = f"bad RequestType 0x{rtype:02x}"
            elif code in PAYLOAD_REQUESTS and wlength > MAX_REQUEST_DATA:
                problem = f"wLength {wlength} > {MAX_REQUEST_DATA}"
            if problem:
                out.append(Request(rtype, code, wvalue, windex, wlength, error=problem))
                buf.clear()
                return out
            size = HEADER_SIZE + (wlength if code in PAYLOAD_REQUESTS else 0)
            if len(buf) - pos < size:
                break
            payload = bytes(buf[pos + HEADER_SIZE:pos + size])
            out.append(Request(rtype, code, wvalue, windex, wlength, payload))
            pos += size
        del buf[:pos]
        if len(buf) > self.max_buffer:
            buf.clear()
            out.append(Request(0, 0, error=f"more than {self.max_buffer} bytes buffered"))
        return out


def format_text_reply(lines, *, error_code: int = 0, error_ack: bool = False) -> bytes:
    """The card's reply to a command line: data lines, then ACK or the error line.

    Parameters
    ----------
    lines : sequence of str
        Data lines in order.
    error_code : int
        0 for success, else nnn of ``<BELL>ERRnnn<CR>`` appended after the lines.
    error_ack : bool
        Append an ACK after the error line too.
    """
    body = b"".join(str(line).encode("ascii") + b"\r" for line in lines)
    if error_code:
        return body + b"\x07ERR%03d\r" % error_code + (b"\x06" if error_ack else b"")
    return body + b"\x06"


def format_error_reply(error_code: int, *, error_ack: bool = False) -> bytes:
    """``<BELL>ERRnnn<CR>`` (plus ACK when ``error_ack``)."""
    return format_text_reply((), error_code=error_code, error_ack=error_ack)
