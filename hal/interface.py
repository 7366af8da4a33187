"""The hardware abstraction layer: one lifecycle contract for every backend.

State machine (``HalState``)::

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE
         ^                          |  ^                      |
         |                          |  +----deactivate()------+
         +--------close()-----------+                         |
    any state --fault in read/write/activate--> ERROR --deactivate()--> INACTIVE / close() --> FINALIZED

* ``configure()``: connect and check the hardware. Afterwards state is readable (``read``
  works) but commands are refused (``write`` returns ``HAL_NOT_ACTIVE`` and outputs stay zero).
* ``activate(hold_forces=None)``: enable the amplifiers. The enable carries ``hold_forces`` (4,)
  [N] (the forces that hold the measured start pose; zero when ``None``), so the first servo
  cycle after it already holds the platform. Only now does ``write`` drive forces.
* ``read(t_ns, out_zs)``: fill ``out_zs`` (4,) with the slider positions in metres, as the
  encoders see them, and ``sample_time_s[0]`` with the time [s] at which they were sampled,
  on the backend's own clock, 0 at the activation's first reading; returns a ``HAL_*``
  status (0 = ok). ``sample_time_s`` is a (1,) float64 array the backend owns (written in
  place: no allocation); a reading that is not new (``HAL_STALE``, a fault) leaves it
  unchanged. The UMAC backend dates by the card's servo counter, the simulated plant by its
  own grid. The loop uses it for the reference's time, the velocity estimate's ``dt`` and
  the record's ``t_s``; an object without the attribute is dated by the loop's grid.
* ``write(t_ns, forces)``: command the four slider forces in newtons; returns a status.
* ``deactivate()``: zero the outputs, disable (kill) the amplifiers. Never raises, callable in
  any state, idempotent: it is the last thing every exit path does before ``close()``. It sets
  ``stop_confirmed`` (True: the kill was acknowledged and the amplifiers read back off; False:
  not confirmed, with the reason in ``stop_unconfirmed_reason``).
* ``close()``: release the link. Never raises, idempotent.

``configure`` and ``activate`` run before the loop and may raise :class:`HalError` with a clear
message. ``read`` and ``write`` run inside the cycle: they never raise and never allocate on the
normal path; a failure is returned as a status, latched in ``error`` and moves the backend to
``ERROR``, where ``write`` only ever sends zero.

Units: SI at this interface (m, N). Counts, percent output and volts exist only inside a backend.
"""

from __future__ import annotations

import abc
import enum

import numpy as np

N_SLIDERS = 4


class HalState(enum.IntEnum):
    UNCONFIGURED = 0
    INACTIVE = 1   # configured: readable, commands refused
    ACTIVE = 2     # amplifiers enabled, commands accepted
    ERROR = 3      # latched fault: outputs zero, commands refused until deactivate()
    FINALIZED = 4  # closed


# status bits returned by read / write (OR-able)
HAL_OK = 0
HAL_NOT_ACTIVE = 1 << 0     # write refused: backend not ACTIVE
HAL_IO_ERROR = 1 << 1       # link lost or socket error
HAL_TIMEOUT = 1 << 2        # the exchange missed its deadline
HAL_PROTOCOL = 1 << 3       # malformed, partial, garbage or mismatched reply
HAL_DEVICE_ERROR = 1 << 4   # the device answered ERRnnn
HAL_AMP_FAULT = 1 << 5      # an amplifier reports a fault or was disabled by the card
HAL_BAD_VALUE = 1 << 6      # a NaN/inf or out-of-range value was given or received
HAL_STALE = 1 << 7          # no new measurement since the last read (e.g. the card's servo counter did not move)
HAL_CLIPPED = 1 << 8        # write: a force was clipped to the backend's output range (reported, not a trip)

HAL_STATUS_NAMES = {
    HAL_NOT_ACTIVE: "not_active",
    HAL_IO_ERROR: "io_error",
    HAL_TIMEOUT: "timeout",
    HAL_PROTOCOL: "protocol",
    HAL_DEVICE_ERROR: "device_error",
    HAL_AMP_FAULT: "amp_fault",
    HAL_BAD_VALUE: "bad_value",
    HAL_STALE: "stale",
    HAL_CLIPPED: "clipped",
}

# statuses that mean the hardware can no longer be trusted: the loop trips a safe stop
HAL_FAULT_MASK = HAL_IO_ERROR | HAL_TIMEOUT | HAL_PROTOCOL | HAL_DEVICE_ERROR | HAL_AMP_FAULT | HAL_BAD_VALUE


def hal_status_names(status: int) -> list[str]:
    return [name for bit, name in HAL_STATUS_NAMES.items() if status & bit]


class HalError(RuntimeError):
    """Raised by configure()/activate() (never by read/write) with a message for people."""


class Hardware(abc.ABC):
    """Base class of every backend (``sim_hal.SimHardware``, ``hal.umac.UmacHardware``)."""

    #: number of samples between a measurement and the first cycle whose output it influences,
    #: beyond the ideal zero-order hold; used by the gain check
    measurement_delay_cycles: int = 0
    #: the largest delay [cycles] the link accepts before it reports a timeout (a reply deadline
    #: of f periods accepts ceil(f)); the gain check must cover every delay up to this one
    max_delay_cycles: int = 0

    def __init__(self) -> None:
        self.state = HalState.UNCONFIGURED
        self.error: str | None = None      # latched reason for ERROR, for people
        self.error_status: int = HAL_OK    # latched HAL_* bits
        # how the last deactivate() went: None = not stopped yet; True = confirmed (kill
        # acknowledged, amplifiers read back off); False = unconfirmed, reason below
        self.stop_confirmed: bool | None = None
        self.stop_unconfirmed_reason: str | None = None
        #: the sample time [s] of the last reading (see the module docstring), written by read
        self.sample_time_s = np.zeros(1)

    # -- lifecycle ---------------------------------------------------------------------
    @abc.abstractmethod
    def configure(self) -> None: ...

    @abc.abstractmethod
    def activate(self, hold_forces: np.ndarray | None = None) -> None: ...

    @abc.abstractmethod
    def read(self, t_ns: int, out_zs: np.ndarray) -> int: ...

    @abc.abstractmethod
    def write(self, t_ns: int, forces: np.ndarray) -> int: ...

    @abc.abstractmethod
    def deactivate(self) -> None: ...

    @abc.abstractmethod
    def close(self) -> None: ...

    # -- helpers for backends ------------------------------------------------------------
    def _latch(self, status: int, reason: str) -> int:
        """Record the first fault and move to ERROR; returns ``status`` for convenience."""
        if self.error is None:
            self.error = reason
        self.error_status |= status
        self.state = HalState.ERROR
        return status

    def info(self) -> dict:
        """Metadata for the run record (backend name, versions, settings)."""
        return {"backend": type(self).__name__, "state": self.state.name}

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.deactivate()
        self.close()
