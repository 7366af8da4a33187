"""The subset of Turbo PMAC expressions and PLC programs the card emulator executes.

Expressions: numbers (decimal or ``$`` hex), I/P/Q/M variables, ``+ - * /``, unary minus and
parentheses. Conditions: ``=  !=  <>  <  >  !<  !>  <=  >=``, ``AND``, ``OR``, parentheses.
PLC programs: ``OPEN PLC n [CLEAR]`` ... ``CLOSE`` holding assignments, ``IF (cond)`` /
``ELSE`` / ``ENDIF`` and ``CMD"text"`` / ``CMD^K``; every other line outside a PLC buffer is
an on-line command given to the card when the file is downloaded (``M0->...``, ``I5=2``,
``ENABLE PLC 10``). Comments start with ``;``.

The emulator downloads the very file the machine gets (``hal/umac/heartbeat.plc``), so the
PLC logic that protects the machine is the logic the tests exercise.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Callable, Protocol

__all__ = ["PlcError", "VarAccess", "parse_expression", "parse_condition", "PlcProgram"]


class PlcError(ValueError):
    """A line the interpreter cannot parse."""


class VarAccess(Protocol):
    def get_var(self, letter: str, number: int) -> float: ...

    def set_var(self, letter: str, number: int, value: float) -> None: ...


Expr = Callable[[VarAccess], float]

_TOKEN = re.compile(r"\s*(?:(\$[0-9A-Fa-f]+|\d+\.?\d*|\.\d+)|([IPQM])(\d+)|(!=|<>|!<|!>|<=|>=|[-+*/()=<>]))",
                    re.I)
_WORD = re.compile(r"\s*(AND|OR)\b", re.I)


class _Scanner:
    def __init__(self, text: str, pos: int = 0) -> None:
        self.text, self.pos = text, pos

    def peek(self):
        m = _TOKEN.match(self.text, self.pos)
        return m

    def take(self, m) -> None:
        self.pos = m.end()


def _number(text: str) -> float:
    return float(int(text[1:], 16)) if text.startswith("$") else float(text)


def _factor(sc: _Scanner) -> Expr:
    m = sc.peek()
    if m is None:
        raise PlcError(f"expected a value at {sc.text[sc.pos:]!r}")
    if m.group(1):
        sc.take(m)
        value = _number(m.group(1))
        return lambda v: value
    if m.group(2):
        sc.take(m)
        letter, number = m.group(2).upper(), int(m.group(3))
        return lambda v: v.get_var(letter, number)
    op = m.group(4)
    if op == "-":
        sc.take(m)
        inner = _factor(sc)
        return lambda v: -inner(v)
    if op == "(":
        sc.take(m)
        inner = _expr(sc)
        m = sc.peek()
        if m is None or m.group(4) != ")":
            raise PlcError(f"missing ')' at {sc.text[sc.pos:]!r}")
        sc.take(m)
        return inner
    raise PlcError(f"unexpected {op!r} at {sc.text[m.start():]!r}")


def _binary(sc: _Scanner, sub, ops) -> Expr:
    left = sub(sc)
    while True:
        m = sc.peek()
        if m is None or m.group(4) not in ops:
            return left
        sc.take(m)
        right = sub(sc)
        left = _APPLY[m.group(4)](left, right)


_APPLY = {
    "+": lambda a, b: (lambda v: a(v) + b(v)),
    "-": lambda a, b: (lambda v: a(v) - b(v)),
    "*": lambda a, b: (lambda v: a(v) * b(v)),
    "/": lambda a, b: (lambda v: (a(v) / d) if (d := b(v)) != 0 else 0.0),
}


def _term(sc: _Scanner) -> Expr:
    return _binary(sc, _factor, ("*", "/"))


def _expr(sc: _Scanner) -> Expr:
    return _binary(sc, _term, ("+", "-"))


def parse_expression(text: str, pos: int = 0) -> tuple[Expr, int]:
    """Compile the expression starting at ``text[pos]``; returns (callable, end position).

    The expression ends at the first character that cannot continue it (a space-separated
    next command, ``#``, ...). Division by zero gives 0, as the card does not stop on it.
    """
    sc = _Scanner(text, pos)
    fn = _expr(sc)
    return fn, sc.pos


_REL = {
    "=": lambda a, b: a == b, "!=": lambda a, b: a != b, "<>": lambda a, b: a != b,
    "<": lambda a, b: a < b, ">": lambda a, b: a > b, "!<": lambda a, b: a >= b,
    "!>": lambda a, b: a <= b, "<=": lambda a, b: a <= b, ">=": lambda a, b: a >= b,
}


def _simple(sc: _Scanner):
    save = sc.pos
    m = sc.peek()
    if m is not None and m.group(4) == "(":
        sc.take(m)
        try:
            inner = _cond(sc)
            m2 = sc.peek()
            if m2 is not None and m2.group(4) == ")":
                sc.take(m2)
                return inner
        except PlcError:
            pass
        sc.pos = save
    left = _expr(sc)
    m = sc.peek()
    if m is None or m.group(4) not in _REL:
        raise PlcError(f"expected a comparison at {sc.text[sc.pos:]!r}")
    sc.take(m)
    right = _expr(sc)
    rel = _REL[m.group(4)]
    return lambda v: rel(left(v), right(v))


def _cond(sc: _Scanner):
    left = _simple(sc)
    while True:
        m = _WORD.match(sc.text, sc.pos)
        if m is None:
            return left
        sc.pos = m.end()
        right = _simple(sc)
        if m.group(1).upper() == "AND":
            left = (lambda a, b: (lambda v: a(v) and b(v)))(left, right)
        else:
            left = (lambda a, b: (lambda v: a(v) or b(v)))(left, right)


def parse_condition(text: str) -> Callable[[VarAccess], bool]:
    """Compile a whole condition such as ``(P106>P103 AND P101=0)``."""
    sc = _Scanner(text)
    fn = _cond(sc)
    if text[sc.pos:].strip():
        raise PlcError(f"unexpected text after the condition: {text[sc.pos:]!r}")
    return fn


# ----------------------------------------------------------------------------- programs
@dataclass
class _If:
    cond: Callable
    then: list = field(default_factory=list)
    orelse: list = field(default_factory=list)


_ASSIGN = re.compile(r"^([IPQM])(\d+)\s*=\s*(.+)$", re.I)
_OPEN = re.compile(r"^OPEN\s+PLC\s*(\d+)(\s+CLEAR)?$", re.I)
_IF = re.compile(r"^IF\s*(\(.*\))$", re.I)
_CMD = re.compile(r'^CMD\s*(?:"([^"]*)"|\^([A-Za-z]))$', re.I)


class PlcProgram:
    """A downloaded PLC file: on-line lines to run once, and PLC buffers to scan.

    Parameters
    ----------
    text : str
        The file's contents.

    Attributes
    ----------
    online : list of str
        Lines outside PLC buffers, in file order (given to the card on download).
    plcs : dict[int, list]
        Compiled statements of each PLC buffer.
    """

    def __init__(self, text: str) -> None:
        self.online: list[str] = []
        self.plcs: dict[int, list] = {}
        self._parse(text)

    def _parse(self, text: str) -> None:
        body: list | None = None
        stack: list[tuple[_If, bool]] = []
        for lineno, raw in enumerate(text.splitlines(), 1):
            line = raw.split(";", 1)[0].strip()
            if not line:
                continue
            try:
                if body is None:
                    m = _OPEN.match(line)
                    if m:
                        body = self.plcs.setdefault(int(m.group(1)), [])
                        if m.group(2):
                            body.clear()
                    elif line.upper() != "CLOSE":
                        self.online.append(line)
                    continue
                if line.upper() == "CLOSE":
                    if stack:
                        raise PlcError("CLOSE inside an IF")
                    body = None
                    continue
                target = body if not stack else (stack[-1][0].orelse if stack[-1][1]
                                                  else stack[-1][0].then)
                self._statement(line, target, stack)
            except PlcError as exc:
                raise PlcError(f"line {lineno}: {raw.strip()!r}: {exc}") from None
        if body is not None:
            raise PlcError("PLC buffer not closed (missing CLOSE)")

    @staticmethod
    def _statement(line: str, target: list, stack: list) -> None:
        upper = line.upper()
        m = _IF.match(line)
        if m:
            node = _If(parse_condition(m.group(1)))
            target.append(node)
            stack.append((node, False))
        elif upper == "ELSE":
            if not stack:
                raise PlcError("ELSE without IF")
            stack[-1] = (stack[-1][0], True)
        elif upper == "ENDIF":
            if not stack:
                raise PlcError("ENDIF without IF")
            stack.pop()
        elif (m := _CMD.match(line)) is not None:
            text = m.group(1) if m.group(1) is not None else chr(ord(m.group(2).upper()) - 64)
            target.append(("cmd", text))
        elif (m := _ASSIGN.match(line)) is not None:
            fn, end = parse_expression(m.group(3))
            if m.group(3)[end:].strip():
                raise PlcError(f"unexpected text {m.group(3)[end:]!r}")
            target.append(("set", m.group(1).upper(), int(m.group(2)), fn))
        else:
            raise PlcError("not a statement this interpreter knows")

    def scan(self, number: int, vars: VarAccess, command: Callable[[str], None]) -> None:
        """Run one scan of PLC ``number``; ``command(text)`` receives each CMD."""
        self._run(self.plcs.get(number, ()), vars, command)

    def _run(self, stmts, vars: VarAccess, command) -> None:
        for st in stmts:
            if isinstance(st, _If):
                self._run(st.then if st.cond(vars) else st.orelse, vars, command)
            elif st[0] == "set":
                vars.set_var(st[1], st[2], st[3](vars))
            else:
                command(st[1])
