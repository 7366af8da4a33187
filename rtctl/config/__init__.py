"""Configuration: one declarative schema, a validating YAML loader and the config -> arrays builder.

* :mod:`rtctl.config.spec`: ``Key``, ``Section``, ``validate`` (the declarative API).
* :mod:`rtctl.config.schema`: ``SCHEMA``, the one schema of the product.
* :mod:`rtctl.config.loader`: ``load_config``, ``load_default``, ``Config``, ``ConfigErrors``.
* :mod:`rtctl.config.build`: ``build_core_arrays``, ``build_plant_arrays``, ``model_from_config``.

The names below are imported lazily, so that ``rtctl.config.spec`` can be imported by modules
that the schema itself imports (the backends' settings, through ``hal.registry``) without a
circular import.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Key": "spec", "Section": "spec", "validate": "spec", "ConfigError": "spec",
    "ConfigErrors": "spec",
    "SCHEMA": "schema",
    "Config": "loader", "load_config": "loader", "load_default": "loader",
    "default_config_path": "loader",
    "CoreArrays": "build", "PlantArrays": "build", "build_core_arrays": "build",
    "build_plant_arrays": "build", "model_from_config": "build",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'rtctl.config' has no attribute {name!r}")
    return getattr(importlib.import_module(f"rtctl.config.{module}"), name)


def __dir__():
    return __all__
