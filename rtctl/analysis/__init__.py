"""Offline analysis on top of the kernels: the gain check, the offline closed loop
(:mod:`.simulate`), the comparison of controllers, gain tuning and identification. Never
imported by the kernels."""
