"""rtctl: real-time controller for a 3-DOF parallel manipulator with actuation redundancy.

Units are SI everywhere inside the package (m, rad, kg, N, N m, s). Conversions to counts,
percent output and volts happen only at the HAL boundary (``hal/``), from config.
"""

__version__ = "0.1.0"
