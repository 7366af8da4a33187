"""The per-cycle exchange in bytes: the command line packed into a preallocated request, the
reply parsed into preallocated arrays. Two numba kernels; a Python fallback for the rest.

The cycle line is a fixed template (``P100=%d #1O%.4f...`` or ``P100=%d M1101=%.0f ...``):
literal text and numeric fields, ``%d`` (an integral value) or ``%.Nf`` (fixed point). The
reply is a fixed number of lines, each a decimal number (``f``) or a hexadecimal word (``x``).

Both fast paths give exactly what the general path gives, or decline:

* :class:`CycleLine` formats each ``%.Nf`` field by rounding the exact binary value of the
  number to N decimals, ties to even (what ``%`` does): the product ``|x| 10^N`` is formed
  exactly as a double plus its rounding error (Dekker's two-product), and the error decides the
  ties. It declines (and ``%`` formats the line) for a non-finite value, ``|x| 10^N >= 2^52``,
  a non-integral ``%d`` value or more than 15 decimals.
* :class:`CycleReply` parses a decimal line ``[+-]digits[.digits][(e|E)[+-]digits]`` as
  ``M * 10^k`` or ``M / 10^-k`` with the digits as an integer ``M < 2^53`` and ``|k| <= 22``:
  both operands are exact doubles and IEEE multiplication and division round correctly, so
  the result is bit for bit ``float(text)`` (Clinger's fast path). A hexadecimal word is
  ``[0-9A-Fa-f]{1,15}``. The kernel takes only a whole plain reply (printable lines, each
  ended by CR, then ACK) with the expected number of lines; it declines anything else (an
  error reply, a split or unusual reply, a number outside the fast path), and the caller
  then feeds the bytes to :class:`hal.umac.protocol.ReplyParser` and calls
  :meth:`CycleReply.from_lines`, which uses ``float()`` and ``int(text, 16)`` themselves.

Per cycle nothing is allocated that outlives the call: the request is a slice of a
preallocated buffer (one memoryview per length, made once), the values land in arrays.
``tests/test_cycle_codec.py`` checks both kernels against ``%`` and ``float()`` on random
and edge values.
"""

from __future__ import annotations

import math
import re

import numpy as np

from hal.umac import protocol as proto
from rtctl.model._jit import compiled_entry, kernel

__all__ = ["CycleLine", "CycleReply", "encode_line", "decode_reply"]

_FIELD = re.compile(r"%(?:d|\.(\d{1,2})f)")
_POW10 = np.array([10.0 ** k for k in range(23)])          # exact doubles up to 10^22
_TWO52 = 4503599627370496.0
_TWO53 = 9007199254740992
_SPLIT = 134217729.0                                        # 2^27 + 1 (Dekker)
_MAX_CHUNK = proto.MAX_CHUNK
# field kinds in CycleLine.fields[:, 2]
INT_FIELD = -1
END_FIELD = -2


# ----------------------------------------------------------------------------- encode
@kernel
def _put_uint(q, out, pos):
    """Decimal digits of the integer ``q >= 0`` at ``out[pos:]``; returns the new position."""
    if q == 0:
        out[pos] = 48
        return pos + 1
    start = pos
    while q > 0:
        out[pos] = 48 + q % 10
        q //= 10
        pos += 1
    i, j = start, pos - 1
    while i < j:
        out[i], out[j] = out[j], out[i]
        i += 1
        j -= 1
    return pos


@kernel
def encode_line(out, table, first):
    """Pack the cycle line into ``out[:cap]`` (a GETRESPONSE request: header, then the line);
    the template's literal text sits in ``out[cap:]``. ``first`` (unless NaN) is the first
    field's value, stored in ``table[0, 0]`` first (the cycle's heartbeat).

    ``table`` (5, nf + 1) float64, per field: the value, the factor it is multiplied by first,
    the decimals (``INT_FIELD`` for ``%d``), and the (start, end) of the literal text before
    it, relative to ``cap``; column nf holds the trailing literal (``END_FIELD``). Row 0 col nf
    holds ``cap``. Returns the request's length, or -1 when a value is outside the fast path
    (the caller formats the line with ``%``).
    """
    nf = table.shape[1] - 1
    if nf > 0 and first == first:
        table[0, 0] = first
    cap = np.int64(table[0, nf])
    pos = 8
    for f in range(nf + 1):
        dec = np.int64(table[2, f])
        a = cap + np.int64(table[3, f])
        b = cap + np.int64(table[4, f])
        if pos + (b - a) + 40 > cap:
            return -1
        for i in range(a, b):
            out[pos] = out[i]
            pos += 1
        if dec == END_FIELD:
            break
        x = table[0, f] * table[1, f]
        if not math.isfinite(x):
            return -1
        neg = math.copysign(1.0, x) < 0.0
        ax = abs(x)
        if dec == INT_FIELD:
            if ax >= _TWO52 or ax != math.floor(ax):
                return -1
            if neg and ax != 0.0:
                out[pos] = 45
                pos += 1
            pos = _put_uint(np.int64(ax), out, pos)
            continue
        c = _POW10[dec]
        p = ax * c
        if p >= _TWO52:
            return -1
        # exact error of the product: ax * c = p + e (Dekker)
        t = _SPLIT * ax
        ahi = t - (t - ax)
        alo = ax - ahi
        t = _SPLIT * c
        chi = t - (t - c)
        clo = c - chi
        e = ((ahi * chi - p) + ahi * clo + alo * chi) + alo * clo
        r0 = math.floor(p)
        frac = p - r0
        r = np.int64(r0)
        if frac > 0.5 or (frac == 0.5 and (e > 0.0 or (e == 0.0 and r % 2 == 1))):
            r += 1
        if neg:
            out[pos] = 45
            pos += 1
        ci = np.int64(c)
        pos = _put_uint(r // ci, out, pos)
        if dec > 0:
            out[pos] = 46
            pos += 1
            q = r % ci
            for k in range(dec - 1, -1, -1):
                out[pos + k] = 48 + q % 10
                q //= 10
            pos += dec
    n = pos - 8
    out[6] = (n >> 8) & 0xFF
    out[7] = n & 0xFF
    return pos


class CycleLine:
    """One cycle command line from a ``%d`` / ``%.Nf`` template, packed without allocating.

    Parameters
    ----------
    fmt : str
        The template: ASCII, one line, no other ``%`` conversion.
    scale : sequence of float, optional
        Per field, the factor the value is multiplied by before formatting (default 1), e.g.
        DAC units per percent.

    Attributes
    ----------
    inputs : ndarray (nf,)
        The field values, in template order (write them in place; a view of it can be the
        backend's own buffer).
    scale : ndarray (nf,)
        The factors (writable: set from the card's settings at configure time).
    array : ndarray uint8
        The request buffer: every memoryview :meth:`encode` returns is its start.
    """

    def __init__(self, fmt: str, scale=None) -> None:
        if not fmt.isascii() or "\r" in fmt or "\n" in fmt:
            raise ValueError(f"fmt = {fmt[:40]!r}: must be one line of ASCII")
        rows, parts, decimals, pos, lit = [], [], [], 0, bytearray()
        for m in _FIELD.finditer(fmt):
            text = fmt[pos:m.start()]
            if "%" in text:
                raise ValueError(f"fmt = {fmt!r}: only %d and %.Nf fields are supported")
            rows.append((len(lit), len(lit) + len(text),
                         INT_FIELD if m.group(1) is None else int(m.group(1))))
            lit += text.encode("ascii")
            decimals.append(rows[-1][2])
            pos = m.end()
        tail = fmt[pos:]
        if "%" in tail:
            raise ValueError(f"fmt = {fmt!r}: only %d and %.Nf fields are supported")
        if any(d > 15 for d in decimals):
            raise ValueError(f"fmt = {fmt!r}: at most 15 decimals per field")
        rows.append((len(lit), len(lit) + len(tail), END_FIELD))
        lit += tail.encode("ascii")
        nf = len(rows) - 1
        cap = proto.HEADER_SIZE + proto.MAX_REQUEST_DATA
        self.fmt = fmt
        self.decimals = tuple(decimals)
        self._table = np.zeros((5, nf + 1))
        self._table[1, :nf] = 1.0 if scale is None else np.asarray(scale, dtype=np.float64)
        self._table[2:5] = np.array(rows, dtype=np.float64)[:, [2, 0, 1]].T
        self._table[0, nf] = cap
        self.inputs = self._table[0, :nf]
        self.scale = self._table[1, :nf]
        self.request = bytearray(cap + len(lit))
        self.request[0:6] = bytes((proto.VR_DOWNLOAD, proto.VR_PMAC_GETRESPONSE, 0, 0, 0, 0))
        self.request[cap:] = lit
        self.array = np.frombuffer(self.request, dtype=np.uint8)
        whole = memoryview(self.request)
        self._views = tuple(whole[:k] for k in range(cap + 1))
        self.n_general = 0
        # compile (or load) the kernel now, not in the cycle; then call it without the dispatch
        encode_line(self.array, self._table, math.nan)
        self._encode = compiled_entry(encode_line, (self.array, self._table, 0.0)) or encode_line

    def encode(self, first: float = math.nan):
        """The request for the current ``inputs``, the first field set to ``first`` unless
        that is NaN (a memoryview into the preallocated buffer, valid until the next call;
        bytes from the general path)."""
        n = self._encode(self.array, self._table, first)
        if n < 0:
            self.n_general += 1
            return self.general()
        return self._views[n]

    def line(self) -> str:
        """The line the ``%`` operator makes of the current inputs (the reference)."""
        args = []
        for v, s, d in zip(self.inputs, self.scale, self.decimals):
            x = float(v) * float(s)
            args.append(int(x) if d == INT_FIELD else x)
        return self.fmt % tuple(args)

    def general(self) -> bytes:
        """The request built by ``%`` and :func:`hal.umac.protocol.getresponse_request`."""
        return proto.getresponse_request(self.line())


# ----------------------------------------------------------------------------- decode
# CycleReply table rows
_KIND, _VALUE, _MUL, _ADD, _FAULT, _NEED, _KEPT = range(7)
_DECIMAL, _HEX, _AFFINE = 0.0, 1.0, 2.0


@kernel
def decode_reply(buf, n, table, words):
    """Parse a whole plain reply ``buf[:n]`` of ``table.shape[1]`` lines in place.

    Per line ``i`` (column of ``table``, rows ``_KIND`` ... ``_NEED``): a decimal (``_DECIMAL``)
    goes to ``table[_VALUE, i]``, or ``value * table[_MUL, i] + table[_ADD, i]`` for
    ``_AFFINE``; a hexadecimal word (``_HEX``) to ``words[i]``, and its bit ``i`` of the result
    is set when ``word & table[_FAULT, i]`` is non-zero or ``word & table[_NEED, i]`` misses a
    bit of it. A reply that parses is also copied to ``table[_KEPT]`` (the values of the last
    reply taken whole). Returns those flags (>= 0), or a negative code when the reply is not
    one the fast path takes (-1: not a whole plain reply, -2: wrong line count, -3: a decimal outside
    the fast path, -4: a hexadecimal word outside it).
    """
    if n < 1 or n > _MAX_CHUNK or buf[n - 1] != 6:
        return -1
    nl = table.shape[1]
    flags = np.int64(0)
    line = 0
    i = 0
    end = n - 1
    while i < end:
        j = i
        while j < end and buf[j] != 13:
            c = buf[j]
            if c < 0x20 or c > 0x7E:
                return -1
            j += 1
        if j == end:
            return -1                    # text after the last CR
        if line >= nl:
            return -2
        kind = table[_KIND, line]
        if kind == _HEX:
            if j == i or j - i > 13:
                return -4
            w = np.int64(0)
            for k in range(i, j):
                c = buf[k]
                if 48 <= c <= 57:
                    d = c - 48
                elif 65 <= c <= 70:
                    d = c - 55
                elif 97 <= c <= 102:
                    d = c - 87
                else:
                    return -4
                w = w * 16 + d
            words[line] = w
            need = np.int64(table[_NEED, line])
            if w & np.int64(table[_FAULT, line]) or (w & need) != need:
                flags |= np.int64(1) << line
        else:
            k = i
            neg = False
            if k < j and (buf[k] == 43 or buf[k] == 45):
                neg = buf[k] == 45
                k += 1
            m = np.int64(0)
            ndig = 0
            shift = 0
            big = False
            while k < j and 48 <= buf[k] <= 57:
                m = m * 10 + (buf[k] - 48)
                ndig += 1
                if m >= _TWO53:
                    big = True
                    break
                k += 1
            if k < j and buf[k] == 46 and not big:
                k += 1
                while k < j and 48 <= buf[k] <= 57:
                    m = m * 10 + (buf[k] - 48)
                    ndig += 1
                    shift += 1
                    if m >= _TWO53:
                        big = True
                        break
                    k += 1
            if big or ndig == 0:
                return -3
            exp = 0
            if k < j and (buf[k] == 101 or buf[k] == 69):
                k += 1
                eneg = False
                if k < j and (buf[k] == 43 or buf[k] == 45):
                    eneg = buf[k] == 45
                    k += 1
                if k == j or j - k > 4:
                    return -3
                while k < j and 48 <= buf[k] <= 57:
                    exp = exp * 10 + (buf[k] - 48)
                    k += 1
                if eneg:
                    exp = -exp
            if k != j:
                return -3
            exp -= shift
            x = float(m)
            if exp >= 0:
                if exp > 22:
                    return -3
                x = x * _POW10[exp]
            else:
                if exp < -22:
                    return -3
                x = x / _POW10[-exp]
            if neg:
                x = -x
            if kind == _AFFINE:
                x = x * table[_MUL, line] + table[_ADD, line]
                if not math.isfinite(x):
                    return -3
            table[_VALUE, line] = x
        line += 1
        i = j + 1
    if line != nl:
        return -2
    for i in range(nl):
        table[_KEPT, i] = table[_VALUE, i]
    return flags


class CycleReply:
    """The cycle's reply: ``len(kinds)`` lines, ``f`` decimal or ``x`` hexadecimal.

    Per decimal line an affine map ``value * mul + add`` can be set (:meth:`set_affine`,
    e.g. counts to metres, the very arithmetic of ``metres_from_counts``); per word two masks
    (:meth:`set_masks`): bits that must be clear and bits that must be set.

    Attributes
    ----------
    values : ndarray float64 (n,)
        The decimal lines, mapped (at their line index), as far as the last parse got.
    kept : ndarray float64 (n,)
        ``values`` of the last reply taken whole by :meth:`decode` or :meth:`from_lines`
        (views of it can be the backend's buffers: a reply that does not parse leaves it).
    words : ndarray int64 (n,)
        The hexadecimal lines (at their line index).
    flags : int
        The word flags of the last reply parsed (bit i: word i failed its masks).
    """

    def __init__(self, kinds: str) -> None:
        if not kinds or set(kinds) - {"f", "x"} or len(kinds) > 62:
            raise ValueError(f"kinds = {kinds!r}: must be 1..62 of 'f' and 'x'")
        self.kinds_text = kinds
        self.n = len(kinds)
        self._table = np.zeros((7, self.n))
        self._table[_KIND] = [_HEX if k == "x" else _DECIMAL for k in kinds]
        self.values = self._table[_VALUE]
        self.kept = self._table[_KEPT]
        self.words = np.zeros(self.n, dtype=np.int64)
        self.n_general = 0
        self.flags = 0
        self._bound = None
        self._fast = decode_reply
        # compile (or load) the kernel now, for read-only bytes and for a receive buffer
        text = b"0\r" * self.n + bytes((proto.ACK,))      # n lines "0", then ACK
        for probe in (np.frombuffer(text, dtype=np.uint8),
                      np.frombuffer(bytearray(text), dtype=np.uint8)):
            self.decode(probe, probe.shape[0])

    def bind(self, buf: np.ndarray) -> None:
        """Parse ``buf`` (the link's receive buffer, a writable uint8 array) without the
        kernel's type dispatch: :meth:`decode` of that very array calls the compiled entry."""
        entry = compiled_entry(decode_reply, (buf, 0, self._table, self.words))
        self._bound, self._fast = (buf, entry) if entry is not None else (None, decode_reply)

    def set_affine(self, line: int, mul: float, add: float) -> None:
        """Decimal ``line`` is stored as ``value * mul + add``."""
        if self.kinds_text[line] != "f":
            raise ValueError(f"line {line} is not a decimal line ({self.kinds_text!r})")
        self._table[_KIND, line] = _AFFINE
        self._table[_MUL, line] = mul
        self._table[_ADD, line] = add

    def set_masks(self, line: int, fault: int, need: int) -> None:
        """Word ``line`` is flagged when a ``fault`` bit is set or a ``need`` bit is clear."""
        if self.kinds_text[line] != "x":
            raise ValueError(f"line {line} is not a word line ({self.kinds_text!r})")
        for name, mask in (("fault", fault), ("need", need)):
            if not 0 <= int(mask) < 1 << 52:
                raise ValueError(f"{name} = {mask!r}: must be in [0, 2^52)")
        self._table[_FAULT, line] = int(fault)
        self._table[_NEED, line] = int(need)

    def decode(self, buf: np.ndarray, n: int) -> int:
        """Parse ``buf[:n]`` (uint8 array) in place: the word flags (>= 0), or -1 when the
        general path must take the reply (nothing is then guaranteed about the arrays)."""
        if buf is self._bound:
            r = self._fast(buf, n, self._table, self.words)
        else:
            r = decode_reply(buf, n, self._table, self.words)
        if r < 0:
            return -1
        self.flags = r
        return r

    def from_lines(self, lines) -> int:
        """The general path: ``float()`` / ``int(text, 16)`` of each line of a parsed reply,
        mapped and flagged as :meth:`decode` does; returns the flags.

        Raises
        ------
        ValueError
            If the count is wrong, a line is not a number (the text of ``float`` / ``int``),
            or a word is outside [0, 2^63) (it must fit the int64 array).
        """
        if len(lines) != self.n:
            raise ValueError(f"{len(lines)} reply lines, expected {self.n}")
        self.n_general += 1
        t = self._table
        flags = 0
        for i, text in enumerate(lines):
            kind = t[_KIND, i]
            if kind == _HEX:
                word = int(text, 16)
                if not 0 <= word < 1 << 63:
                    raise ValueError(f"status word {text!r} out of range")
                self.words[i] = word
                need = int(t[_NEED, i])
                if word & int(t[_FAULT, i]) or (word & need) != need:
                    flags |= 1 << i
            elif kind == _AFFINE:
                t[_VALUE, i] = float(text) * float(t[_MUL, i]) + float(t[_ADD, i])
            else:
                t[_VALUE, i] = float(text)
        t[_KEPT] = t[_VALUE]
        self.flags = flags
        return flags
