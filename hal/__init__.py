"""Hardware abstraction layer: the lifecycle contract (interface.py) and the UMAC backend (umac/)."""
