"""Simulated hardware: the manipulator's plant, the sim backend and the UMAC card emulator."""
