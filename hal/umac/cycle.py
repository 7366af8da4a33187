"""The UMAC backend's per-cycle path: one exchange, its checks, the reading and its date.

:class:`CyclePath` is the part of :class:`hal.umac.backend.UmacHardware` that runs inside the
loop (``read``, ``write`` and what they call). The line goes out packed by
:class:`hal.umac.cycle_codec.CycleLine` into a preallocated request, the reply is parsed in
place by :class:`hal.umac.cycle_codec.CycleReply` (counts mapped to metres, status words
checked against the fault and amplifier-enabled bits in the same compiled pass), so a normal
cycle allocates nothing that outlives it. Whatever the kernels decline (an error reply, a
split or unusual reply, a value outside their fast path) takes the general path: the bytes go
to :class:`hal.umac.protocol.ReplyParser` and the lines are parsed with ``float`` / ``int``
(:meth:`CyclePath._parse`). Both paths end in the same checks (:meth:`CyclePath._check`), with
the same messages.

Sample time: every reply carries the card's servo counter (``M0``, 24 bits, wrapping at
:data:`SERVO_COUNTER_WRAP`), the servo cycle in which the card latched the positions. In
ACTIVE each reading is dated by it: the counter's advance since the previous reply, taken
modulo the wrap (unwrapped into a running count), times the servo period from the card's I10,
from the first reply of the activation (t = 0 there). ``read`` writes that date [s] into
``sample_time_s[0]`` (:mod:`hal.interface`). A reply whose counter did not move is
``HAL_STALE`` and keeps the date; a jump larger than the heartbeat timeout is a card kill
(a trip), so every date the loop uses comes from an advance the card's watchdog allows.

Stale replies: the line writes the heartbeat and reads it back (``R_ECHO``), so every reply
names the request it answers. A reply whose echo is not the value this request wrote (a reply
that came late, after its own deadline; a card one reply behind; bytes that were waiting
before the request) is ``HAL_PROTOCOL``: the backend latches ERROR and kills. The check
is on the content, so it costs no system call (the transport's cycle path makes two, a send and
a receive, as the plainest client does) and it catches what a check of the socket before the
send cannot: a stale reply that arrives after the request went out.
"""

from __future__ import annotations

import math

import numpy as np

from hal.interface import (HAL_AMP_FAULT, HAL_BAD_VALUE, HAL_CLIPPED, HAL_DEVICE_ERROR,
                           HAL_NOT_ACTIVE, HAL_OK, HAL_PROTOCOL, HAL_STALE, HAL_TIMEOUT, HalState)
from hal.umac import protocol as proto
from hal.umac.cycle_codec import CycleLine, CycleReply
from hal.umac.scaling import (SC_M_PER_COUNT, SC_OFFSET, metres_from_counts,
                              percent_from_force)
from rtctl.model._jit import compiled_entry
from rtctl.model.layout import ST_NONFINITE

__all__ = ["CyclePath", "STATUS_AMP_ENABLED", "STATUS_OPEN_LOOP", "STATUS_FAULT_BITS",
           "FAULT_MASK", "HEARTBEAT_WRAP", "SERVO_COUNTER_WRAP", "R_SERVO", "R_POSITIONS",
           "R_TRIPPED", "R_ECHO", "R_WORDS", "cycle_fields"]

# the cycle reply's lines (hal.umac.backend builds the reads in this order)
R_SERVO = 0                    # the servo counter M0
R_POSITIONS = slice(1, 5)      # #1P..#4P [counts]
R_TRIPPED = 5                  # the heartbeat PLC's kill latch (P101)
R_ECHO = 6                     # the heartbeat this request wrote, read back (P100)
R_WORDS = 7                    # first of the four status words #n? (with read_status)

# `#n?` = word 1 (bits 47..24 here) and word 2 (bits 23..0)
STATUS_AMP_ENABLED = 1 << (24 + 19)
STATUS_OPEN_LOOP = 1 << (24 + 18)
STATUS_FAULT_BITS = {1 << 6: "integrated fatal following error", 1 << 5: "I2T amplifier fault",
                     1 << 3: "amplifier fault", 1 << 2: "fatal following error"}
FAULT_MASK = sum(STATUS_FAULT_BITS)
HEARTBEAT_WRAP = 1_000_000
SERVO_COUNTER_WRAP = 1 << 24
_HB_MOD = HEARTBEAT_WRAP - 1
_ACTIVE, _INACTIVE, _ERROR = HalState.ACTIVE, HalState.INACTIVE, HalState.ERROR
_OK = proto.ReplyKind.OK


def cycle_fields(lines) -> tuple[int, tuple, float, float, list[int]]:
    """The cycle reply's text lines (``R_*`` order) parsed with ``float`` / ``int``: servo
    counter, positions [counts], the PLC's kill latch, the heartbeat read back, the status
    words. ValueError (or OverflowError) for a line that does not parse or a word out of range;
    the caller checks the line count first."""
    servo = int(float(lines[R_SERVO]))
    counts = tuple(float(text) for text in lines[R_POSITIONS])
    tripped, echo = float(lines[R_TRIPPED]), float(lines[R_ECHO])
    words = [int(text, 16) for text in lines[R_WORDS:]]
    if any(not 0 <= w < 1 << 63 for w in words):
        raise ValueError("status word out of range")
    return servo, counts, tripped, echo, words


class CyclePath:
    """``read`` / ``write`` of the UMAC backend (mixed into ``UmacHardware``).

    Expects from the backend: ``transport``, ``parser``, ``scale``, ``_dac_per_pct``,
    ``n_reply``, ``_fmt_write`` / ``_fmt_read``, ``_deadline_ns``, ``_stall_ns``, ``clock``,
    ``u`` (the ``hal.umac`` section), ``numbers`` and ``_emergency``.
    """

    def _build_codec(self) -> None:
        """The cycle's preallocated line, reply and buffers (after ``_build_lines``)."""
        self._line_write = CycleLine(self._fmt_write)
        self._line_read = CycleLine(self._fmt_read)
        self._reply = CycleReply("f" * R_WORDS + "x" * (self.n_reply - R_WORDS))
        for i in range(R_WORDS, self.n_reply):
            self._reply.set_masks(i, FAULT_MASK, STATUS_AMP_ENABLED)
        # the percent outputs the next exchange carries ARE the line's inputs (a view)
        self._pct = self._line_write.inputs[1:5]
        self._values = self._reply.values
        self._status = self._reply.words[R_WORDS:self.n_reply]
        # the last reading that parsed (kept across a bad one): the reply's own copy
        self._zs = self._reply.kept[R_POSITIONS]
        self._reply.bind(self.transport._array)     # the receive buffer, parsed in place
        self._forces_bound = None       # the caller's force array, once seen (see write)
        self._put_forces = percent_from_force
        self._counts = np.zeros(4)
        self._servo_s = 0.0             # the card's servo period [s] (from I10 at configure)
        self._ticks = -1                # servo cycles since the activation's first reply
        self.n_general = 0              # cycle replies the general path parsed
        self._hb_timeout = int(self.u["heartbeat"]["timeout_servo_cycles"])
        self._set_codec_scale()

    def _set_codec_scale(self) -> None:
        """The line's DAC units per percent and the reply's counts-to-metres map, from the
        current ``scale`` and ``_dac_per_pct`` (at start and after the card's Ixx69 is read)."""
        self._line_write.scale[1:5] = self._dac_per_pct
        for i in range(4):
            self._reply.set_affine(R_POSITIONS.start + i, float(self.scale[SC_M_PER_COUNT + i]),
                                   float(self.scale[SC_OFFSET + i]))

    def _next_heartbeat(self) -> int:
        self._hb = self._hb % _HB_MOD + 1
        return self._hb

    def _fail(self, status: int, reason: str) -> int:
        if self.state == _ACTIVE:
            self.transport.send_now(self._emergency)
            self._killed = True
        self._stopped = False
        self.transport.latch(status, reason)
        return self._latch(status, reason)

    def _exchange_read(self) -> int:
        """One cycle exchange: the outputs (when ACTIVE), the heartbeat and the reads."""
        t_send = self.clock()
        if self.state == _ACTIVE:
            # never send into a stall: past the heartbeat timeout (less a margin) since the last
            # confirmed exchange, the card's PLC may have killed the motors, or is about to
            age = t_send - self._last_ok_ns
            if age > self._stall_ns:
                return self._fail(HAL_TIMEOUT, f"host stalled: {age * 1e-6:.1f} ms since the last "
                                  f"confirmed exchange, more than the heartbeat timeout less its "
                                  f"margin ({self._stall_ns * 1e-6:.1f} ms); no output sent")
            line = self._line_write
        else:
            line = self._line_read
        self._hb = hb = self._hb % _HB_MOD + 1          # _next_heartbeat(), inline
        got = self.transport.exchange_cycle(line.encode(hb), self._reply, self.parser,
                                            t_send + self._deadline_ns, line.array)
        if isinstance(got, int):
            if got:
                return self._fail(got, self.transport.latch_reason)
            status = self._accept()
        else:
            reply = got[-1]
            if len(got) != 1 or reply.kind != _OK:
                if reply.kind == proto.ReplyKind.ERROR:
                    return self._fail(HAL_DEVICE_ERROR, f"the card answered "
                                      f"ERR{reply.error_code:03d} to the cycle line")
                return self._fail(HAL_PROTOCOL, f"cycle reply {reply.kind.name}")
            status = self._parse(reply.lines)
        if self.state != _ERROR:
            self._last_ok_ns = t_send
        return status

    def _accept(self) -> int:
        """The reply the kernel parsed in place (every value finite, the positions in
        ``_zs``, the word flags set): the checks of :meth:`_check`; a ``HAL_*`` status."""
        v = self._values
        return self._check(int(v.item(R_SERVO)), v.item(R_TRIPPED), v.item(R_ECHO))

    def _parse(self, lines) -> int:
        """The general path: the reply's text lines parsed with ``float`` / ``int``, then the
        checks of :meth:`_check`; a ``HAL_*`` status."""
        self.n_general += 1
        if len(lines) != self.n_reply:
            return self._fail(HAL_PROTOCOL, f"{len(lines)} reply lines, expected {self.n_reply}")
        try:
            servo, counts, tripped, echo, words = cycle_fields(lines)
        except (ValueError, OverflowError):
            return self._fail(HAL_PROTOCOL, f"unreadable cycle reply {list(lines)!r}")
        self._counts[:] = counts
        if metres_from_counts(self.scale, self._counts, self._zs) & ST_NONFINITE:
            return self._fail(HAL_BAD_VALUE, f"non-finite position {self._counts.tolist()}")
        if not math.isfinite(tripped):
            return self._fail(HAL_BAD_VALUE, f"non-finite {self.u['heartbeat']['tripped_variable']}"
                              f" = {tripped!r}")
        flags = 0
        for i, w in enumerate(words):
            self._status[i] = w
            if w & FAULT_MASK or not w & STATUS_AMP_ENABLED:
                flags |= 1 << (R_WORDS + i)     # the line's bit, as the kernel sets it
        self._reply.flags = flags
        return self._check(servo, tripped, echo)

    def _check(self, servo: int, tripped: float, echo: float) -> int:
        """The checks of every cycle reply (either path): the heartbeat echo (a stale reply),
        the servo counter (stale, a jump past the heartbeat timeout), the PLC's kill latch, the
        amplifier status words; dates the reading (module docstring). A ``HAL_*`` status."""
        if echo != self._hb:
            return self._fail(HAL_PROTOCOL, f"stale reply: it reads back heartbeat {echo:g} where "
                              f"this request wrote {self._hb} (a late reply, or the card a reply "
                              "behind)")
        active = self.state == _ACTIVE
        status = HAL_OK
        if servo == self._servo:
            status |= HAL_STALE
            self.n_stale += 1
        elif active and self._servo_active:
            # a jump of the card's clock larger than the heartbeat timeout: the host was away
            # long enough for the heartbeat PLC to kill the motors
            gap = (servo - self._servo) % SERVO_COUNTER_WRAP
            if gap > self._hb_timeout:
                self._servo = servo
                return self._fail(HAL_TIMEOUT, f"card kill: the servo counter advanced {gap} "
                                  "servo cycles since the last reply, more than the heartbeat "
                                  f"timeout ({self.u['heartbeat']['timeout_servo_cycles']}): the "
                                  "host stalled")
            if self._ticks < 0:
                self._ticks = 0           # the activation's first reply: t = 0
            else:
                self._ticks += gap
            self.sample_time_s[0] = self._ticks * self._servo_s
        self._servo = servo
        self.n_cycles += 1
        if active and tripped != 0.0:
            return self._fail(HAL_AMP_FAULT, f"card kill: the heartbeat PLC killed the motors "
                              f"({self.u['heartbeat']['tripped_variable']} = {tripped:g})")
        if self.read_status and self._reply.flags:
            faults = 0
            for w in self._status:
                faults |= int(w) & FAULT_MASK
                if active and not w & STATUS_AMP_ENABLED:
                    faults |= 1 << 24
            if faults:
                if active:
                    return self._fail(HAL_AMP_FAULT, "card kill: " + self._kill_cause())
                status |= HAL_AMP_FAULT
        return status

    def _kill_cause(self) -> str:
        """Names what disabled the amplifiers, from the status words of the last reply."""
        parts = []
        words = [int(w) for w in self._status]
        for n, w in zip(self.numbers, words):
            names = [name for bit, name in STATUS_FAULT_BITS.items() if w & bit]
            if names:
                parts.append(f"motor {n}: " + ", ".join(names))
            elif not w & STATUS_AMP_ENABLED:
                parts.append(f"motor {n}: amplifier disabled without a fault bit (a kill from "
                             "another connection or the card)")
        return "; ".join(parts) + " (status " + " ".join(f"{w:012X}" for w in words) + ")"

    def read(self, t_ns: int, out_zs: np.ndarray) -> int:
        """Exchange the cycle line; slider positions [m] into ``out_zs`` (4,), the reading's
        date [s] on the card's clock into ``sample_time_s[0]``; a ``HAL_*`` status. Never
        raises."""
        try:
            state = self.state
            if state != _INACTIVE and state != _ACTIVE:
                out_zs[:] = self._zs
                return self.error_status if state == _ERROR else HAL_NOT_ACTIVE
            status = self._exchange_read()
            out_zs[:] = self._zs
            return status
        except Exception as exc:  # never raise inside the cycle
            return self._fail(HAL_PROTOCOL, f"read failed: {exc!r}")

    def _bind_forces(self, forces) -> int:
        """``percent_from_force`` of a force array not seen before; the loop passes the same
        array every cycle, so its next writes call the compiled entry (no type dispatch)."""
        st = percent_from_force(self.scale, forces, self._pct)
        entry = (compiled_entry(percent_from_force, (self.scale, forces, self._pct))
                 if type(forces) is np.ndarray else None)
        if entry is not None:
            self._forces_bound, self._put_forces = forces, entry
        return st

    def write(self, t_ns: int, forces: np.ndarray) -> int:
        """Hold the four slider forces [N] for the next exchange. Never raises."""
        try:
            if self.state != _ACTIVE:
                return HAL_NOT_ACTIVE | (self.error_status if self.state == _ERROR else 0)
            if forces is self._forces_bound:
                st = self._put_forces(self.scale, forces, self._pct)
            else:
                st = self._bind_forces(forces)
            if st & ST_NONFINITE:
                self._pct[:] = 0.0
                return self._fail(HAL_BAD_VALUE, f"non-finite force command {list(forces)!r}")
            if st:
                self.n_saturated += 1
                return HAL_CLIPPED
            return HAL_OK
        except Exception as exc:  # never raise inside the cycle
            return self._fail(HAL_BAD_VALUE, f"write failed: {exc!r}")
