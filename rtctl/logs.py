"""Structured logging for rtctl (structlog), configured once by the command line.

* People get a console renderer on stderr; ``--log-json`` gives one JSON object per line.
* The logger is a :func:`structlog.make_filtering_bound_logger`: calls below the level cost
  well under a microsecond, but even so **nothing is logged inside the control cycle**. The
  loop keeps counters and the telemetry record; the runner logs summaries before and after.
* ``cache_logger_on_first_use`` is on in production (the CLI) and off in tests, so that
  :func:`structlog.testing.capture_logs` can intercept events.

Example::

    from rtctl.runtime.logs import configure_logging, get_logger
    configure_logging(json=False, level="info")
    log = get_logger("rtctl.runtime.runner", backend="sim")
    log.info("safe_stop", reason="end")
"""

from __future__ import annotations

import logging
import sys
from typing import IO, Any

import structlog

__all__ = ["configure_logging", "get_logger", "LEVELS"]

LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING,
          "error": logging.ERROR, "critical": logging.CRITICAL}

_configured: dict[str, Any] = {}


class _CurrentStderr:
    """Writes to whatever ``sys.stderr`` is at the time (it may be replaced, e.g. by pytest)."""

    def write(self, text: str) -> int:
        return sys.stderr.write(text)

    def flush(self) -> None:
        sys.stderr.flush()


def configure_logging(*, json: bool = False, level: str = "info", cache: bool = True,
                      stream: IO[str] | None = None, force: bool = False) -> None:
    """Configure structlog for the whole process (once; later calls are ignored unless ``force``).

    Parameters
    ----------
    json : bool
        One JSON object per line instead of the human console renderer.
    level : str
        Minimum level: ``debug``, ``info``, ``warning``, ``error`` or ``critical``.
    cache : bool
        ``cache_logger_on_first_use`` (True in production; tests pass False).
    stream : file-like, optional
        Where events go; default ``sys.stderr`` (stdout carries the command's own output).
    force : bool
        Reconfigure even if already configured with ``cache=True`` (a configuration made
        with ``cache=False``, as in tests, is always replaced).

    Raises
    ------
    ValueError
        If ``level`` is not one of :data:`LEVELS`.
    """
    if level not in LEVELS:
        raise ValueError(f"level = {level!r}: must be one of {', '.join(LEVELS)}")
    if _configured and _configured.get("cache") and not force:
        return                         # production: once per process
    renderer: Any
    if json:
        renderer = structlog.processors.JSONRenderer(sort_keys=False)
    else:
        renderer = structlog.dev.ConsoleRenderer(colors=False)
    processors = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
        structlog.processors.format_exc_info if json else structlog.dev.set_exc_info,
        renderer,
    ]
    structlog.configure(
        processors=processors,
        wrapper_class=structlog.make_filtering_bound_logger(LEVELS[level]),
        logger_factory=structlog.PrintLoggerFactory(file=stream if stream is not None
                                                    else _CurrentStderr()),
        cache_logger_on_first_use=cache,
    )
    _configured.update(json=json, level=level, cache=cache)


def get_logger(name: str | None = None, **context: Any) -> Any:
    """A bound structlog logger with ``logger=name`` and the given context bound."""
    log = structlog.get_logger()
    if name is not None:
        context = {"logger": name, **context}
    return log.bind(**context) if context else log
