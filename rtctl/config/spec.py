"""A tiny declarative schema: :class:`Key`, :class:`Section` and :func:`validate`.

Every configuration key of the product is declared once, with its kind, default, unit,
description and allowed values::

    LOOP = Section("The fixed-rate loop.", {
        "rate_hz": Key(float, 2000.0, unit="Hz", doc="cycle rate", lo=10, hi=20000),
        "mode": Key(str, "fast", doc="pacing", choices=("fast", "realtime")),
    })

:func:`validate` checks a nested mapping (as loaded from YAML) against a section and returns
the resolved mapping (missing keys take their defaults) and the list of every problem found,
each a :class:`ConfigError` naming the file, the dotted key path, the bad value and what is
allowed, e.g.::

    config/x.yaml: controller.gains.Lambda[1] = -600: must be > 0 (unit 1/s)
    config/x.yaml: controller.typo: unknown key (allowed: type, law, sigma, ...)
    config/x.yaml: loop.rate_hz = 'fast': expected a number

Rules
-----
* Unknown keys are rejected; missing keys take their defaults; every error is collected.
* ``float`` accepts YAML integers and floats (not booleans); NaN is never allowed; ``inf``
  (YAML ``.inf``) is allowed only where ``hi`` is None (``-inf`` only where ``lo`` is None).
* ``int`` accepts integers and integral floats (``1.0e3``), not booleans.
* ``bool`` accepts only ``true`` / ``false``; ``str`` and ``"path"`` accept strings.
* ``lo`` / ``hi`` are inclusive unless ``lo_open`` / ``hi_open``; ``choices`` lists the allowed
  strings (or numbers).
* ``shape=(n,)`` declares a list of exactly ``n`` items of ``kind``; ``shape=(None,)`` a list of
  any length; ``shape=(None, 3)`` a list of 3-vectors. Bounds and choices apply to each item,
  and errors name the item (``Lambda[1]``, ``poses[2][0]``).
* ``nullable=True`` allows YAML ``null`` (None).
* ``assumption=True`` marks a value that must be verified on the machine (documentation only).
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from typing import Any, Iterator, Mapping

__all__ = [
    "Key", "Section", "ConfigError", "ConfigErrors", "validate", "defaults", "iter_keys",
    "format_value", "KINDS",
]

KINDS = (float, int, bool, str, "path")
_NO_VALUE = object()
_KIND_WORDS = {float: "number", int: "integer", bool: "boolean", str: "string", "path": "path"}


def format_value(value: Any) -> str:
    """Render a config value the way a YAML author would recognise it."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        text = repr(value)
        return text[:-2] if text.endswith(".0") else text
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k}: {format_value(v)}" for k, v in value.items()) + "}"
    return repr(value)


@dataclass(frozen=True)
class ConfigError:
    """One problem in a configuration.

    Attributes
    ----------
    source : str
        The file (or ``--set`` override) the value came from.
    path : str
        Dotted key path, with ``[i]`` for list items (``controller.gains.Lambda[1]``).
    message : str
        What is wrong and what is allowed.
    value : Any
        The offending value; omitted from the text when the problem is not about a value
        (an unknown key).
    """

    source: str
    path: str
    message: str
    value: Any = _NO_VALUE

    def __str__(self) -> str:
        where = f"{self.source}: {self.path}" if self.path else f"{self.source}"
        if self.value is _NO_VALUE:
            return f"{where}: {self.message}"
        return f"{where} = {format_value(self.value)}: {self.message}"

    def with_source(self, source: str) -> "ConfigError":
        """A copy of this error attributed to ``source``."""
        return ConfigError(source, self.path, self.message, self.value)


class ConfigErrors(ValueError):
    """Raised when a configuration has problems; ``.errors`` lists every one of them."""

    def __init__(self, errors: list[ConfigError] | tuple[ConfigError, ...]):
        self.errors = list(errors)
        n = len(self.errors)
        head = f"{n} configuration error{'s' if n != 1 else ''}:"
        super().__init__("\n".join([head] + [f"  {e}" for e in self.errors]))


def _choice_list(choices) -> str:
    return ", ".join(c if isinstance(c, str) else format_value(c) for c in choices)


def _fmt_num(x: float) -> str:
    return format_value(float(x)) if not isinstance(x, int) else str(x)


class Key:
    """One configuration value.

    Parameters
    ----------
    kind : {float, int, bool, str, "path"}
        Type of the value (of each item when ``shape`` is given).
    default : Any
        Value used when the key is absent (a list for shaped keys; None if nullable).
    unit : str
        SI unit, e.g. ``"m"``, ``"N s/m"``, ``"1/s"`` (empty when dimensionless).
    doc : str
        One line: what the value means and where it comes from.
    lo, hi : float, optional
        Bounds (inclusive unless ``lo_open`` / ``hi_open``).
    choices : sequence, optional
        Allowed values.
    shape : tuple, optional
        ``(n,)``, ``(None,)`` or ``(None, n)``: a list (of lists) of ``kind``.
    nullable : bool
        Allow YAML ``null``.
    assumption : bool
        The value is an assumption to verify on the machine.

    Raises
    ------
    ValueError
        If the declaration is inconsistent or the default violates it.
    """

    __slots__ = ("kind", "default", "unit", "doc", "lo", "hi", "lo_open", "hi_open",
                 "choices", "shape", "nullable", "assumption")

    def __init__(self, kind, default, *, unit: str = "", doc: str = "", lo=None, hi=None,
                 lo_open: bool = False, hi_open: bool = False, choices=None, shape=None,
                 nullable: bool = False, assumption: bool = False):
        if kind not in KINDS:
            raise ValueError(f"Key kind = {kind!r}: must be one of float, int, bool, str, 'path'")
        if shape is not None:
            shape = tuple(shape)
            if not shape or any(d is not None and (not isinstance(d, int) or d < 1) for d in shape):
                raise ValueError(f"Key shape = {shape!r}: dimensions must be positive ints or None")
        self.kind = kind
        self.unit = unit
        self.doc = doc
        self.lo = lo
        self.hi = hi
        self.lo_open = bool(lo_open)
        self.hi_open = bool(hi_open)
        self.choices = tuple(choices) if choices is not None else None
        self.shape = shape
        self.nullable = bool(nullable)
        self.assumption = bool(assumption)
        value, errors = self.check(default, "default", "<schema>")
        if errors:
            raise ValueError("invalid Key default: " + "; ".join(str(e) for e in errors))
        self.default = value

    def __repr__(self) -> str:
        kind = self.kind if isinstance(self.kind, str) else self.kind.__name__
        return f"Key({kind}, {format_value(self.default)}, unit={self.unit!r})"

    # ------------------------------------------------------------------ description
    def allowed(self) -> str:
        """Human-readable statement of the allowed values (used in messages and docs)."""
        if self.choices is not None:
            text = "one of: " + _choice_list(self.choices)
        elif self.kind in (float, int):
            text = self._range_text()
        else:
            text = ""
        if self.shape is not None:
            text = f"{self._shape_text()} ({text})" if text else self._shape_text()
        elif not text:
            text = self._type_text()
        if self.nullable:
            text += ", or null"
        return text

    def _range_text(self) -> str:
        lo, hi = self.lo, self.hi
        if lo is not None and hi is not None:
            a = "(" if self.lo_open else "["
            b = ")" if self.hi_open else "]"
            return f"in {a}{_fmt_num(lo)}, {_fmt_num(hi)}{b}"
        if lo is not None:
            return f"{'>' if self.lo_open else '>='} {_fmt_num(lo)}"
        if hi is not None:
            return f"{'<' if self.hi_open else '<='} {_fmt_num(hi)}"
        return ""

    def _shape_text(self, dims=None) -> str:
        dims = self.shape if dims is None else dims
        text = "numbers" if self.kind in (float, int) else f"{_KIND_WORDS[self.kind]}s"
        for d in reversed(dims[1:]):
            text = f"lists of {'' if d is None else f'{d} '}{text}"
        return f"a list of {'' if dims[0] is None else f'{dims[0]} '}{text}"

    def _type_text(self) -> str:
        if self.shape is not None:
            return self._shape_text()
        return "an integer" if self.kind is int else f"a {_KIND_WORDS[self.kind]}"

    def _unit_suffix(self) -> str:
        return f" (unit {self.unit})" if self.unit else ""

    # ------------------------------------------------------------------ checking
    def check(self, value, path: str, source: str) -> tuple[Any, list[ConfigError]]:
        """Validate ``value``; return (normalised value, errors)."""
        if value is None:
            if self.nullable:
                return None, []
            return None, [ConfigError(source, path, f"expected {self._type_text()} (null not allowed)",
                                      value)]
        if self.shape is None:
            return self._check_scalar(value, path, source)
        errors: list[ConfigError] = []
        return self._check_list(value, self.shape, path, source, errors), errors

    def _check_list(self, value, dims, path, source, errors):
        n = dims[0]
        if not isinstance(value, (list, tuple)):
            errors.append(ConfigError(source, path, f"expected {self._shape_text(dims)}", value))
            return None
        if n is not None and len(value) != n:
            errors.append(ConfigError(
                source, path, f"expected {self._shape_text(dims)}, got {len(value)} item"
                f"{'s' if len(value) != 1 else ''}", value))
            return None
        out = []
        for i, item in enumerate(value):
            sub = f"{path}[{i}]"
            if len(dims) > 1:
                out.append(self._check_list(item, dims[1:], sub, source, errors))
            else:
                if item is None:
                    errors.append(ConfigError(source, sub, f"expected a {_KIND_WORDS[self.kind]} "
                                              "(null not allowed)", item))
                    out.append(None)
                    continue
                v, errs = self._check_scalar(item, sub, source)
                errors.extend(errs)
                out.append(v)
        return out

    def _check_scalar(self, value, path, source):
        kind = self.kind
        err = []
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return value, [ConfigError(source, path, "expected a number", value)]
            try:
                value = float(value)
            except OverflowError:
                return value, [ConfigError(source, path, "number too large: " + self._bound_msg()
                                           if (self.lo is not None or self.hi is not None)
                                           else "number too large for a float", value)]
            if math.isnan(value):
                return value, [ConfigError(source, path, "must be a number, not nan", value)]
            if math.isinf(value) and ((value > 0 and self.hi is not None)
                                      or (value < 0 and self.lo is not None)):
                return value, [ConfigError(source, path, self._bound_msg(), value)]
        elif kind is int:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or (
                    isinstance(value, float) and not value.is_integer()):
                return value, [ConfigError(source, path, "expected an integer", value)]
            value = int(value)
        elif kind is bool:
            if not isinstance(value, bool):
                return value, [ConfigError(source, path, "expected true or false", value)]
        else:  # str or path
            if not isinstance(value, str):
                return value, [ConfigError(source, path, f"expected a {_KIND_WORDS[kind]}", value)]
        if self.choices is not None and value not in self.choices:
            err.append(ConfigError(source, path, self._choice_msg(value), value))
        if kind in (float, int) and not self._in_range(value):
            err.append(ConfigError(source, path, self._bound_msg(), value))
        return value, err

    def _in_range(self, x) -> bool:
        if self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo):
            return False
        if self.hi is not None and (x >= self.hi if self.hi_open else x > self.hi):
            return False
        return True

    def _bound_msg(self) -> str:
        return f"must be {self._range_text() or 'finite'}{self._unit_suffix()}"

    def _choice_msg(self, value) -> str:
        text = "must be one of: " + _choice_list(self.choices)
        if isinstance(value, str):
            close = difflib.get_close_matches(value, [c for c in self.choices if isinstance(c, str)], 1)
            if close:
                text += f"; did you mean {close[0]!r}?"
        return text


class Section:
    """A named group of keys and subsections.

    Parameters
    ----------
    doc : str
        What the section configures.
    entries : dict[str, Key | Section]
        The members, in documentation order.
    """

    __slots__ = ("doc", "entries")

    def __init__(self, doc: str, entries: Mapping[str, "Key | Section"] | None = None):
        entries = dict(entries or {})
        for name, entry in entries.items():
            if not isinstance(name, str) or not name:
                raise ValueError(f"Section entry name = {name!r}: must be a non-empty string")
            if not isinstance(entry, (Key, Section)):
                raise ValueError(f"Section entry {name!r} = {entry!r}: must be a Key or a Section")
        self.doc = doc
        self.entries = entries

    def __repr__(self) -> str:
        return f"Section({self.doc!r}, {list(self.entries)})"

    def __getitem__(self, name: str) -> "Key | Section":
        return self.entries[name]

    def __contains__(self, name: object) -> bool:
        return name in self.entries

    def lookup(self, dotted: str) -> "Key | Section":
        """The entry at a dotted path (``"controller.gains.Lambda"``); KeyError if none."""
        node: Key | Section = self
        for part in dotted.split("."):
            if not isinstance(node, Section) or part not in node.entries:
                raise KeyError(dotted)
            node = node.entries[part]
        return node


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else str(name)


def validate(section: Section, data: Any, path: str = "", *,
             source: str = "<config>") -> tuple[dict, list[ConfigError]]:
    """Check ``data`` against ``section``.

    Parameters
    ----------
    section : Section
        The schema.
    data : Mapping or None
        Values as loaded from YAML; None (an empty file or section) means all defaults.
    path : str
        Dotted key path of ``section`` inside the whole configuration (``""`` at the top,
        ``"hal.umac"`` for a subsection); it prefixes every error's key path.
    source : str
        The file the data came from, named in every error.

    Returns
    -------
    resolved : dict
        Every key of the schema, with defaults for missing keys (plain dicts and lists).
    errors : list of ConfigError
        Every problem found (empty when the data is valid).
    """
    errors: list[ConfigError] = []
    resolved = _validate(section, data, path, source, errors)
    return resolved, errors


def _validate(section: Section, data, path, source, errors) -> dict:
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        errors.append(ConfigError(source, path, "expected a mapping of keys (allowed: "
                                  f"{', '.join(section.entries) or 'none'})", data))
        data = {}
    for name in data:
        if name not in section.entries:
            errors.append(_unknown(section, name, path, source))
    out: dict = {}
    for name, entry in section.entries.items():
        sub = _join(path, name)
        if isinstance(entry, Section):
            out[name] = _validate(entry, data.get(name), sub, source, errors)
        elif name in data:
            value, errs = entry.check(data[name], sub, source)
            errors.extend(errs)
            out[name] = value if not errs else _copy(entry.default)
        else:
            out[name] = _copy(entry.default)
    return out


def _unknown(section: Section, name, path, source) -> ConfigError:
    entries = list(section.entries)
    what = "unknown section" if entries and all(
        isinstance(e, Section) for e in section.entries.values()) else "unknown key"
    msg = f"{what} (allowed: {', '.join(entries) if entries else 'none'})"
    close = difflib.get_close_matches(str(name), entries, 1)
    if close:
        msg += f"; did you mean {close[0]!r}?"
    return ConfigError(source, _join(path, name), msg)


def _copy(value):
    if isinstance(value, list):
        return [_copy(v) for v in value]
    return value


def defaults(section: Section) -> dict:
    """The resolved configuration of an empty file: every default of ``section``."""
    return validate(section, {})[0]


def iter_keys(section: Section, path: str = "") -> Iterator[tuple[str, Key]]:
    """Yield ``(dotted_path, key)`` for every key under ``section``, depth first."""
    for name, entry in section.entries.items():
        sub = _join(path, name)
        if isinstance(entry, Section):
            yield from iter_keys(entry, sub)
        else:
            yield sub, entry
