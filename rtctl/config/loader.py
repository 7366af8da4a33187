"""Load a YAML configuration, apply ``--set`` overrides, validate it against the schema.

>>> cfg = load_default(["controller.type=smc"])
>>> cfg.controller.type, cfg["loop"]["rate_hz"]
('smc', 2000.0)

Every problem (YAML syntax, unknown keys, wrong types, out-of-range values, bad overrides,
inconsistent keys) is collected and raised together as :class:`ConfigErrors`, each line naming
the file, the dotted key path, the bad value and what is allowed.

YAML notes: ``1e-3`` (no dot) is read as a float, as YAML 1.2 does (PyYAML alone would read a
string); ``.inf`` is infinity; duplicate keys in one mapping are an error.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Iterator

import yaml

import rtctl
from rtctl.config.schema import SCHEMA, check_consistency, check_screw_lead
from rtctl.config.spec import ConfigError, ConfigErrors, Key, Section, validate

__all__ = [
    "Config", "ConfigError", "ConfigErrors", "load_config", "load_default", "config_from_dict",
    "default_config_path", "parse_yaml", "dump_yaml", "merge_overlay", "write_overlay",
]

OVERRIDE_SOURCE = "--set"


# ----------------------------------------------------------------------------- YAML
class _Loader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2 floats (``1e-3``) and duplicate-key detection."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?(?:[eE][-+]?[0-9]+)
                |[-+]?(?:[0-9][0-9_]*)\.[0-9_]*
                |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                |[-+]?\.(?:inf|Inf|INF)
                |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def _construct_mapping(loader: _Loader, node: yaml.MappingNode, deep: bool = False):
    loader.flatten_mapping(node)
    seen: dict = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        if key in seen:
            mark = key_node.start_mark
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r} (first at line {seen[key] + 1})", mark)
        seen[key] = key_node.start_mark.line
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)


def parse_yaml(text: str, source: str) -> tuple[Any, list[ConfigError]]:
    """Parse YAML text; return (data, errors) with a syntax error reported as a ConfigError."""
    try:
        return yaml.load(text, Loader=_Loader), []
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        return None, [ConfigError(source, where, f"invalid YAML: {problem}")]


def dump_yaml(data: Mapping) -> str:
    """Render a resolved configuration as YAML (keys in schema order)."""
    return yaml.safe_dump(_plain(data), sort_keys=False, default_flow_style=None, width=100)


# ----------------------------------------------------------------------------- Config
class Config(Mapping):
    """A read-only nested mapping: ``cfg.loop.rate_hz`` or ``cfg["loop"]["rate_hz"]``.

    Lists are stored as tuples. ``source`` is the file the configuration came from;
    :meth:`to_dict` returns plain dicts and lists (a deep copy). A key that shares its name
    with an attribute of this class (``source``, ``lookup``, ``to_dict``, ``keys``, ``items``,
    ``values``, ``get``) is reached by item access only; the schema has none.
    """

    __slots__ = ("_data", "_source", "_path")

    def __init__(self, data: Mapping, source: str = "<dict>", path: str = ""):
        frozen = {}
        for k, v in data.items():
            sub = f"{path}.{k}" if path else str(k)
            frozen[k] = Config(v, source, sub) if isinstance(v, Mapping) else _freeze(v)
        object.__setattr__(self, "_data", frozen)
        object.__setattr__(self, "_source", str(source))
        object.__setattr__(self, "_path", path)

    @property
    def source(self) -> str:
        """The file (or ``<dict>``) this configuration was loaded from."""
        return self._source

    def __getitem__(self, key: str) -> Any:
        return self._data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._data)

    def __len__(self) -> int:
        return len(self._data)

    def __getattr__(self, name: str) -> Any:
        try:
            return self._data[name]
        except KeyError:
            where = self._path or "the configuration"
            raise AttributeError(f"{where} has no key {name!r} (keys: {', '.join(self._data)})") from None

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("Config is read-only")

    def __delattr__(self, name: str) -> None:
        raise AttributeError("Config is read-only")

    def __repr__(self) -> str:
        return f"Config({self._path or '<root>'} from {self._source}: {', '.join(self._data)})"

    def lookup(self, dotted: str) -> Any:
        """The value at a dotted path, e.g. ``cfg.lookup("controller.gains.Lambda")``."""
        node: Any = self
        for part in dotted.split("."):
            node = node[part]
        return node

    def to_dict(self) -> dict:
        """Plain nested dicts and lists (safe to modify)."""
        return _plain(self)


def _freeze(value):
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v) for v in value)
    return value


def _plain(value):
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


# ----------------------------------------------------------------------------- overrides
_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?$")


def _parse_override(text: str) -> tuple[list[str], int | None, Any, list[ConfigError]]:
    """Split ``"a.b.c[1]=value"`` into (["a", "b", "c"], 1, value, errors)."""
    bad = [ConfigError(OVERRIDE_SOURCE, str(text), "expected dotted.key=value "
                       "(e.g. controller.type=smc or controller.gains.Lambda[1]=500)")]
    if not isinstance(text, str) or "=" not in text:
        return [], None, None, bad
    key, _, raw = text.partition("=")
    parts = key.strip().split(".")
    index = None
    for i, part in enumerate(parts):
        m = _SEGMENT.match(part)
        if m is None or (m.group(2) is not None and i != len(parts) - 1):
            return [], None, None, bad
        parts[i] = m.group(1)
        if m.group(2) is not None:
            index = int(m.group(2))
    value, errors = parse_yaml(raw, f"{OVERRIDE_SOURCE} {key.strip()}")
    return parts, index, value, errors


def _apply_override(data: dict, parts: list[str], index: int | None, value: Any,
                    text: str) -> list[ConfigError]:
    node: Any = data
    schema: Any = SCHEMA
    for depth, part in enumerate(parts[:-1]):
        schema = schema.entries.get(part) if isinstance(schema, Section) else None
        if isinstance(schema, Key):
            return [ConfigError(OVERRIDE_SOURCE, ".".join(parts[:depth + 1]),
                                f"not a section, cannot set {text!r}")]
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        if not isinstance(child, dict):
            return [ConfigError(OVERRIDE_SOURCE, ".".join(parts[:depth + 1]),
                                f"not a section, cannot set {text!r}")]
        node = child
    last = parts[-1]
    if index is None:
        node[last] = value
        return []
    key = schema.entries.get(last) if isinstance(schema, Section) else None
    dotted = ".".join(parts)
    if not isinstance(key, Key) or key.shape is None:
        return [ConfigError(OVERRIDE_SOURCE, dotted, f"not a list, cannot set {text!r}")]
    current = node.get(last, key.default)
    if not isinstance(current, list):
        current = list(current) if isinstance(current, tuple) else list(key.default)
    if not 0 <= index < len(current):
        return [ConfigError(OVERRIDE_SOURCE, f"{dotted}[{index}]",
                            f"index out of range (0..{len(current) - 1})")]
    current = list(current)
    current[index] = value
    node[last] = current
    return []


def _overridden(path: str, prefixes: list[str]) -> bool:
    return any(path == p or path.startswith(p + ".") or path.startswith(p + "[") for p in prefixes)


# ----------------------------------------------------------------------------- loading
def config_from_dict(data: Any, source: str = "<dict>", overrides: Iterable[str] = ()) -> Config:
    """Validate already-parsed data (a nested mapping) and return a :class:`Config`.

    Parameters
    ----------
    data : Mapping or None
        Values as a YAML file would give them; None means all defaults.
    source : str
        Named in error messages and kept as ``Config.source``.
    overrides : iterable of str
        ``"dotted.key=value"`` strings, applied on top of ``data`` (values parsed as YAML).

    Raises
    ------
    ConfigErrors
        Listing every problem found.
    """
    errors: list[ConfigError] = []
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigErrors([ConfigError(source, "", "expected a mapping of sections (allowed: "
                                        f"{', '.join(SCHEMA.entries)})", data)])
    work = _plain(data)
    prefixes: list[str] = []
    if isinstance(overrides, str):
        overrides = [overrides]
    for text in overrides:
        parts, index, value, errs = _parse_override(text)
        errors.extend(errs)
        if errs:
            continue
        errs = _apply_override(work, parts, index, value, text)
        errors.extend(errs)
        if not errs:
            prefixes.append(".".join(parts) + (f"[{index}]" if index is not None else ""))
    resolved, errs = validate(SCHEMA, work, "", source=source)
    errs = [e.with_source(OVERRIDE_SOURCE) if _overridden(e.path, prefixes) else e for e in errs]
    errors.extend(errs)
    if not errors:
        errors.extend(check_consistency(resolved, source))
        errors.extend(check_screw_lead(work, resolved, source))
    if errors:
        raise ConfigErrors(errors)
    return Config(resolved, source)


def merge_overlay(base: Mapping, overlay: Mapping) -> dict:
    """``base`` with ``overlay`` on top: mappings merge key by key, any other value replaces.

    A list is one value (an overlay's ``gains.Lambda: [..]`` replaces the base's whole list);
    neither argument is modified.
    """
    out = _plain(base)
    for key, value in overlay.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge_overlay(out[key], value)
        else:
            out[key] = _plain(value)
    return out


def _leaf_paths(data: Any, prefix: str = "") -> list[str]:
    """Dotted paths of the leaves of a nested mapping (a list is a leaf)."""
    if not isinstance(data, Mapping) or not data:
        return [prefix] if prefix else []
    paths = []
    for key, value in data.items():
        paths.extend(_leaf_paths(value, f"{prefix}.{key}" if prefix else str(key)))
    return paths


def _read_yaml_file(path: str | Path) -> Any:
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigErrors([ConfigError(source, "", "file not found")]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigErrors([ConfigError(source, "", f"cannot read: {exc}")]) from None
    data, errors = parse_yaml(text, source)
    if errors:
        raise ConfigErrors(errors)
    if data is not None and not isinstance(data, Mapping):
        raise ConfigErrors([ConfigError(source, "", "expected a mapping of sections (allowed: "
                                        f"{', '.join(SCHEMA.entries)})", data)])
    return {} if data is None else data


def load_config(path: str | Path | Sequence[str | Path], overrides: Iterable[str] = ()) -> Config:
    """Load, compose, override and validate YAML configuration files.

    Parameters
    ----------
    path : str or Path, or a sequence of them
        The YAML file, or a base file followed by overlays (``--config base.yaml --config
        overlay.yaml``): each later file is merged on top of the ones before it
        (:func:`merge_overlay`), and only the composed result is validated, so an overlay may
        hold a single key. An empty file gives the schema defaults (or changes nothing).
    overrides : iterable of str
        ``"dotted.key=value"`` strings (the CLI's ``--set``), applied last, validated like the
        files.

    Returns
    -------
    Config
        The resolved, read-only configuration (``.source`` = the file names joined by ``+``).

    Raises
    ------
    ConfigErrors
        Listing every problem (file missing or unreadable, YAML syntax, schema, overrides).
        A problem with a key is reported against the last file that set it.
    """
    paths = [path] if isinstance(path, (str, Path)) else list(path)
    if not paths:
        raise ValueError("load_config: no configuration file given")
    data: dict = {}
    setters: list[tuple[str, list[str]]] = []     # (file, leaf paths it set), in order
    for one in paths:
        layer = _read_yaml_file(one)
        data = merge_overlay(data, layer)
        setters.append((str(one), _leaf_paths(layer)))
    source = "+".join(str(p) for p in paths)
    try:
        return config_from_dict(data, source, overrides)
    except ConfigErrors as exc:
        if len(paths) == 1:
            raise
        raise ConfigErrors([_blame(e, setters, source) for e in exc.errors]) from None


def _blame(error: ConfigError, setters: list[tuple[str, list[str]]], source: str) -> ConfigError:
    """Report ``error`` against the last file that set its key (or a key under it)."""
    if error.source != source:
        return error                                    # --set, or already a single file
    for file, leaves in reversed(setters):
        if any(_overridden(leaf, [error.path]) or _overridden(error.path, [leaf])
               for leaf in leaves):
            return error.with_source(file)
    return error


def write_overlay(path: str | Path, data: Mapping, header: str = "") -> Path:
    """Write ``data`` as a YAML overlay (for ``--config base.yaml --config PATH``), atomically.

    The overlay is validated on top of the defaults first, so a tool never writes a file the
    loader would refuse. ``header`` becomes ``#`` comment lines at the top (what wrote the
    overlay, from what, and what to verify). The file appears complete or not at all.
    """
    path = Path(path)
    config_from_dict(_plain(data), str(path))          # raises ConfigErrors naming the key
    lines = [f"# {line}".rstrip() for line in header.splitlines()] if header else []
    text = ("\n".join(lines) + "\n" if lines else "") + dump_yaml(data)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    return path


def default_config_path() -> Path:
    """``config/default.yaml`` at the repository root (next to the ``rtctl`` package)."""
    return Path(rtctl.__file__).resolve().parents[1] / "config" / "default.yaml"


def load_default(overrides: Iterable[str] = ()) -> Config:
    """Load ``config/default.yaml`` (see :func:`default_config_path`) with optional overrides."""
    return load_config(default_config_path(), overrides)
