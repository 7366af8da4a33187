"""The ``hal.sim`` configuration section: the simulated backend (the plant is ``plant.*``)."""

from __future__ import annotations

from rtctl.config.spec import Key, Section

__all__ = ["SIM_SECTION"]

SIM_SECTION = Section("The simulated backend.", {
    "delay_cycles": Key(int, 0, lo=0, hi=10, doc="measurement/command delay in cycles"),
    "enable_latency_cycles": Key(int, 0, lo=0, hi=1000,
                                 doc="periods the plant runs on the enable's forces (the hold "
                                     "forces) before the first write, as a card does "
                                     "between the enable and the first command landing"),
    "pacing": Key(str, None, nullable=True, choices=("lockstep", "realtime"),
                  doc="lockstep or realtime; null follows loop.mode"),
})
