"""The backend registry: the one table of HAL backends (name, factory, settings section).

Every place that needs to know the backends reads this table: the runner builds the backend
with :func:`create`, the CLI's ``--hal`` choices are :func:`names`, and the configuration
schema takes ``hal.<name>`` from each entry's settings section (:func:`settings_sections`).
Nothing else names a backend.

The table holds *names* of modules, not modules: a factory or a settings section is imported
only when it is asked for, so building the sim backend never imports the TCP stack, and this
module imports no backend (``hal`` does not depend on ``sim_hal``; the entry is data).

Every factory has the signature of ``from_config``::

    factory(cfg, model, period_s, **options) -> hal.interface.Hardware

``cfg`` the loaded configuration, ``model`` the controller's MODEL vector
(``build_core_arrays(cfg).model``), ``period_s`` the loop period [s]; ``options`` are the
keyword options the entry lists (``faults``, ``pacing`` for the sim). The backend is UNCONFIGURED.

Adding a backend: its package (a class with that ``from_config``, optionally a
:class:`rtctl.config.spec.Section` for ``hal.<name>``), one :class:`Backend` entry in
:data:`BUILTIN`, and its tests. A backend known only at run time (a plug-in, a test double)
calls :func:`register`; it can carry no configuration keys of its own (the schema is built
once, from the entries present when it is imported) and reads what it needs from the rest of
the configuration.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any, Callable

__all__ = ["Backend", "BUILTIN", "register", "unregister", "names", "get", "create",
           "settings_sections"]


def _resolve(ref: str) -> Any:
    """``"package.module:attr.attr"`` -> the object."""
    module, _, attrs = ref.partition(":")
    obj: Any = importlib.import_module(module)
    for part in attrs.split(".") if attrs else ():
        obj = getattr(obj, part)
    return obj


@dataclass(frozen=True)
class Backend:
    """One backend of the table.

    Attributes
    ----------
    name : str
        The ``--hal`` name and the ``hal.<name>`` configuration section.
    factory : str or callable
        ``"module:Class.from_config"`` (imported on first use) or the callable itself, with
        the signature ``(cfg, model, period_s, **options)``.
    settings : str, Section or None
        ``"module:SECTION"``, the :class:`rtctl.config.spec.Section` of ``hal.<name>``, or None
        (no keys of its own).
    doc : str
        One line for ``--help`` and the schema.
    options : tuple of str
        The keyword options the factory accepts (e.g. ``("faults",)``); any other option given
        a value other than None is refused with a ValueError.
    """

    name: str
    factory: str | Callable[..., Any]
    settings: Any = None
    doc: str = ""
    options: tuple[str, ...] = ()

    def load_factory(self) -> Callable[..., Any]:
        """The factory callable (imports its module)."""
        return _resolve(self.factory) if isinstance(self.factory, str) else self.factory

    def load_settings(self):
        """The settings Section, or None (imports its module)."""
        return _resolve(self.settings) if isinstance(self.settings, str) else self.settings


#: the backends of the product, in ``--hal`` order (the first is the default)
BUILTIN = (
    Backend("sim", "sim_hal.backend:SimHardware.from_config", "sim_hal.settings:SIM_SECTION",
            "the simulated plant", options=("faults", "pacing")),
    Backend("umac", "hal.umac.backend:UmacHardware.from_config", "hal.umac.settings:UMAC_SECTION",
            "the Delta Tau UMAC card over TCP"),
)

_TABLE: dict[str, Backend] = {b.name: b for b in BUILTIN}


def register(backend: Backend, *, replace: bool = False) -> Backend:
    """Add ``backend`` to the table (``replace`` allows a name already present)."""
    if not isinstance(backend, Backend):
        raise ValueError(f"backend = {backend!r}: must be a hal.registry.Backend")
    if not (isinstance(backend.name, str) and backend.name.isidentifier()):
        raise ValueError(f"backend name = {backend.name!r}: must be an identifier (it names "
                         "the hal.<name> section)")
    if backend.name in _TABLE and not replace:
        raise ValueError(f"backend {backend.name!r} is already registered")
    _TABLE[backend.name] = backend
    return backend


def unregister(name: str) -> None:
    """Remove a backend added by :func:`register` (the built-in ones stay)."""
    if any(b.name == name for b in BUILTIN):
        raise ValueError(f"backend {name!r} is built in and cannot be removed")
    _TABLE.pop(name, None)


def names() -> tuple[str, ...]:
    """The backend names, built-in first (the ``--hal`` choices)."""
    return tuple(_TABLE)


def get(name: str) -> Backend:
    """The entry of ``name``; ValueError naming the allowed names if there is none."""
    try:
        return _TABLE[name]
    except (KeyError, TypeError):
        raise ValueError(f"hal = {name!r}: must be one of {', '.join(_TABLE)}") from None


def create(name: str, cfg, model, period_s: float, **options):
    """Build backend ``name`` from the configuration (UNCONFIGURED).

    Options the entry does not list must be None: ``create("umac", ..., faults=f)`` raises
    ValueError (fault injection belongs to the sim).
    """
    entry = get(name)
    given = {k: v for k, v in options.items() if v is not None}
    for key in given:
        if key not in entry.options:
            takers = [b.name for b in _TABLE.values() if key in b.options]
            raise ValueError(f"{key}: not an option of --hal {name} (only of "
                             f"{', '.join('--hal ' + t for t in takers) or 'no backend'})")
    return entry.load_factory()(cfg, model, period_s, **given)


def settings_sections() -> dict[str, Any]:
    """``{name: Section}`` for every entry with a settings section (imports those modules).

    A backend whose settings module is not installed gets an empty section (its keys are then
    refused as unknown); an import error inside an existing module propagates.
    """
    from rtctl.config.spec import Section
    out = {}
    for entry in _TABLE.values():
        try:
            section = entry.load_settings()
        except ModuleNotFoundError as exc:
            module = entry.settings.partition(":")[0] if isinstance(entry.settings, str) else ""
            if not (exc.name and (module == exc.name or module.startswith(exc.name + "."))):
                raise
            section = Section(f"{entry.name} backend settings (not available in this "
                              "installation).", {})
        if section is not None:
            out[entry.name] = section
    return out
