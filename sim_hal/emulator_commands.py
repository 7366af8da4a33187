"""The emulated card's on-line command interpreter: a line is compiled once, then replayed.

A command line (upper case) is tokenized into commands (``#1O5``, ``P100=3``, ``M0``,
``#2?``, ``I10``, control characters, ...) and each becomes an *op*, a small function
``op(port, out, values) -> error code or None`` that acts on the card when called. Ops run in
order; the first error stops the line (the commands before it have acted), as the card does.

Lines that differ only in their numbers share one program. Before compiling, every plain number
that is a *value* (right after ``=`` in an assignment, or after ``O``, and not continued by an
operator) is cut out of the line and replaced by a hole; the line with holes is the cache key
and the numbers are the values the ops read. So the controller's cycle line
``P100=17 #1O1.5#2O-2.0#3O0.25#4O0 M0 #1P#2P#3P#4P #1?#2?#3?#4?`` compiles once and
replays with new values each cycle. Where a hole lands anywhere else (inside an M-variable
definition), the line is compiled as it is and not cached. Every number that is not a value
(motor and variable numbers, ranges, expressions) stays in the key, so a program never depends
on anything but its key and the values.
"""

from __future__ import annotations

import re
from typing import Callable

from sim_hal.emulator_plc import PlcError, parse_expression
from sim_hal.emulator_servo import MS_COUNTS

__all__ = ["Commands", "ERR_SYNTAX", "MAX_RANGE", "HOLE"]

ERR_SYNTAX = 3          # ERR003: unrecognised command or bad data
MAX_RANGE = 256         # values one range query may report
MAX_PROGRAMS = 512      # cached programs (the cache is cleared when full)
HOLE = "\ue000"         # a cut-out value (a private-use character; never sent by a host)

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)"
# a value: after '=' or 'O', a plain number that no operator continues
_SLOT = re.compile(r"(?<=[=O])(-?(?>\d+\.?\d*|\.\d+))(?!\s*+[-+*/])")
_PLAIN_VALUE = re.compile(r"(-?)((?>\d+\.?\d*|\.\d+))(?!\s*+[-+*/])")
_PLC_KW = re.compile(r"(ENABLE|DISABLE)\s*PLC\s*(\d+)")


def _token_regex(num: str) -> re.Pattern:
    # one command; each alternative is one named group (``lastgroup`` dispatches). ``mcmd`` is
    # a motor selection fused with the command after it (#1P, #2?, #3O5, #4K, #1J/)
    return re.compile(
        rf"(?P<mcmd>#(?P<mn>\d+)(?P<mc>\?(?!\?)|P(?!\d)|O{num}|K|J/))"
        r"|(?P<q3>\?\?\?)|(?P<q2>\?\?)|(?P<q1>\?)|(?P<sel>[#&]\d*)"
        r"|(?P<kw>VERSION|VERS|VER|CID|TYPE|DATE|(?:ENABLE|DISABLE)\s*PLC\s*\d+)"
        rf"|(?P<var>[IPQM]\d+(?:\.\.\d+)?)|(?P<out>O(?:{num})?)|(?P<jog>J/)"
        r"|(?P<one>[PVFKA])")


_TOKEN = _token_regex(_NUM)
_TOKEN_HOLES = _token_regex(f"(?:{_NUM}|{HOLE})")

Op = Callable[[object, list, tuple], "int | None"]


class _Uncacheable(Exception):
    """A hole where no value can be (inside a definition): compile the line as it is."""


def _error(code: int) -> Op:
    return lambda port, out, values: code


class Commands:
    """The interpreter of one card (:class:`sim_hal.emulator_card.Card`).

    Parameters
    ----------
    card : Card
        The card the ops act on (its motors, variables, outputs and formatting helpers).
    cache : bool
        Compile each line shape once (default). False compiles every line as it is (the
        reference behaviour the cache must reproduce).
    """

    def __init__(self, card, *, cache: bool = True) -> None:
        self.card = card
        self.cache = cache
        self._programs: dict[str, tuple] = {}

    def run(self, text: str, port, out: list[str]) -> int:
        """Execute one upper-case line; data lines go to ``out``; returns 0 or the error code."""
        values: tuple | list = ()
        ops = None
        if self.cache and HOLE not in text:
            pieces = _SLOT.split(text)
            shape, values = HOLE.join(pieces[0::2]), pieces[1::2]
            ops = self._programs.get(shape)
            if ops is None:
                try:
                    ops = self._compile(shape, bool(values))
                except _Uncacheable:
                    values = ()
                else:
                    if len(self._programs) >= MAX_PROGRAMS:
                        self._programs.clear()
                    self._programs[shape] = ops
        if ops is None:
            ops = self._compile(text, False)
        try:
            for op in ops:
                err = op(port, out, values)
                if err:
                    return err
        except (PlcError, ValueError, OverflowError):
            return ERR_SYNTAX
        return 0

    # ------------------------------------------------------------------ compiling
    def _compile(self, text: str, holes: bool) -> tuple:
        """The ops of ``text``; a syntax error becomes a final op returning its code."""
        ops: list[Op] = []
        pos, n, slot = 0, len(text), ([0] if holes else None)
        match = (_TOKEN_HOLES if holes else _TOKEN).match
        while pos < n:
            c = text[pos]
            if c == " " or c == "\t":
                pos += 1
                continue
            if c < " ":
                ops.append(self._control_op(ord(c)))
                pos += 1
                continue
            tok = match(text, pos)
            if tok is None:
                ops.append(_error(ERR_SYNTAX))
                break
            try:
                op, pos = getattr(self, "_c_" + tok.lastgroup)(tok, text, slot)
            except (PlcError, ValueError, OverflowError):
                op, pos = _error(ERR_SYNTAX), -1
            ops.append(op)
            if pos < 0:
                break
        return tuple(ops)

    @staticmethod
    def _value(word: str, slot: list) -> Callable[[tuple], float]:
        """A number from the line, or the next hole's value."""
        if word == HOLE:
            k = slot[0]
            slot[0] += 1
            return lambda values: float(values[k])
        x = float(word)
        return lambda values: x

    def _control_op(self, code: int) -> Op:
        control = self.card._control
        return lambda port, out, values: control(code, out)

    # each _c_<token> returns (op, next position); a negative position ends the line
    def _c_mcmd(self, tok, text, slot):
        card = self.card
        number, cmd = tok.group("mn", "mc")
        m = card.motors.get(int(number))
        if m is None:
            return _error(ERR_SYNTAX), -1
        n, c = m.number, cmd[0]
        if c == "P":
            counts, fmt = card.mst, card.format_counts

            def op(port, out, values):
                port.motor = n
                out.append(fmt(counts[MS_COUNTS, n]))
        elif c == "?":
            status = card.motor_status

            def op(port, out, values):
                port.motor = n
                out.append(status(m))
        elif c == "O":
            value, output = self._value(cmd[1:], slot), card.output

            def op(port, out, values):
                port.motor = n
                output(m, value(values))
        elif c == "K":
            def op(port, out, values):
                port.motor = n
                m.kill()
        else:
            close = card.close_loop

            def op(port, out, values):
                port.motor = n
                close(m)
        return op, tok.end()

    def _c_q3(self, tok, text, slot):
        return (lambda port, out, values: out.append("000000000000")), tok.end()

    def _c_q2(self, tok, text, slot):
        return (lambda port, out, values: out.append("000000000000000000")), tok.end()

    def _c_q1(self, tok, text, slot):
        card = self.card
        return (lambda port, out, values:
                out.append(card.motor_status(card.motors[port.motor]))), tok.end()

    def _c_sel(self, tok, text, slot):
        word = tok.group()
        if len(word) == 1:
            if word == "#":
                return (lambda port, out, values: out.append(str(port.motor))), tok.end()
            return (lambda port, out, values: out.append(str(port.cs))), tok.end()
        value = int(word[1:])
        if word[0] == "&":
            def op(port, out, values):
                port.cs = value
            return op, tok.end()
        if value not in self.card.motors:
            return _error(ERR_SYNTAX), -1

        def select(port, out, values):
            port.motor = value
        return select, tok.end()

    def _c_kw(self, tok, text, slot):
        card, word = self.card, tok.group()
        if word.startswith("VER"):
            return (lambda port, out, values: out.append(card.firmware)), tok.end()
        if word == "CID":
            return (lambda port, out, values: out.append(str(card.cid))), tok.end()
        if word == "TYPE":
            return (lambda port, out, values: out.append(card.card_type)), tok.end()
        if word == "DATE":
            return (lambda port, out, values: out.append("01/01/2010")), tok.end()
        verb, number = _PLC_KW.match(word).groups()
        plc = int(number)
        if verb == "ENABLE":
            return (lambda port, out, values: card.plcs_enabled.add(plc)), tok.end()
        return (lambda port, out, values: card.plcs_enabled.discard(plc)), tok.end()

    def _c_var(self, tok, text, slot):
        card, word = self.card, tok.group()
        letter = word[0]
        first, _, last = word[1:].partition("..")
        a = int(first)
        b = int(last) if last else a
        if b < a or b - a >= MAX_RANGE:
            return _error(ERR_SYNTAX), -1
        pos, span = tok.end(), range(a, b + 1)
        if text.startswith("->", pos):
            return self._definition(letter, span, text, pos + 2, slot)
        if pos < len(text) and text[pos] == "=":
            if slot is not None and text.startswith(HOLE, pos + 1):
                value, end = self._value(HOLE, slot), pos + 2
            elif (plain := _PLAIN_VALUE.match(text, pos + 1)) is not None:
                x = -float(plain.group(2)) if plain.group(1) else float(plain.group(2))
                value, end = (lambda values: x), plain.end()
            else:   # an expression (it cannot reach a hole: holes follow only '=' or 'O')
                fn, end = parse_expression(text, pos + 1)
                value = (lambda values: fn(card))
            setter = card.set_var

            def assign(port, out, values):
                v = value(values)
                for i in span:
                    setter(letter, i, v)
            return assign, end
        getter, fmt = card.get_var, card.format_value
        return (lambda port, out, values:
                out.extend(fmt(getter(letter, i)) for i in span)), pos

    def _definition(self, letter, span, text, start, slot):
        card = self.card
        if letter != "M":
            return _error(ERR_SYNTAX), -1
        d = re.match(r"[^\s]*", text[start:]).group()
        if slot is not None and HOLE in d:
            raise _Uncacheable
        if not d:
            return (lambda port, out, values:
                    out.extend(card.mdefs.get(i, "*") for i in span)), start

        def define(port, out, values):
            for i in span:
                card.define(i, d)
        return define, start + len(d)

    def _c_out(self, tok, text, slot):
        word = tok.group()
        if len(word) == 1:
            return _error(ERR_SYNTAX), -1
        card, value = self.card, self._value(word[1:], slot)
        return (lambda port, out, values:
                card.output(card.motors[port.motor], value(values))), tok.end()

    def _c_jog(self, tok, text, slot):
        card = self.card
        return (lambda port, out, values:
                card.close_loop(card.motors[port.motor])), tok.end()

    def _c_one(self, tok, text, slot):
        card, c = self.card, tok.group()
        if c == "A":
            return (lambda port, out, values: card.abort_all()), tok.end()
        if c == "K":
            return (lambda port, out, values: card.motors[port.motor].kill()), tok.end()
        read = {"P": card.read_position, "V": card.read_velocity,
                "F": card.read_following_error}[c]
        return (lambda port, out, values: out.append(read(card.motors[port.motor]))), tok.end()
