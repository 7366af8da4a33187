"""The UMAC (Turbo PMAC2) backend: wire codec, TCP transport, settings, scaling, backend.

* :mod:`hal.umac.protocol`  request headers and stream parsers (no sockets, no clock)
* :mod:`hal.umac.transport` the TCP link: deadlines, latched error, resynchronisation
* :mod:`hal.umac.settings`  the ``hal.umac`` configuration section
* :mod:`hal.umac.scaling`   newtons -> percent of Ixx69, counts -> metres
* :mod:`hal.umac.backend`   :class:`UmacHardware`, the HAL lifecycle on the card
* ``heartbeat.plc``         the PLC program the card runs to kill the motors when the host stops
"""

__all__ = ["UmacHardware"]


def __getattr__(name):
    if name == "UmacHardware":
        from hal.umac.backend import UmacHardware
        return UmacHardware
    raise AttributeError(f"module 'hal.umac' has no attribute {name!r}")
