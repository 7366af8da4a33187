"""The machine's model, kernels only: array layout and status bits (:mod:`.layout`), the
kernel decorator (:mod:`._jit`), kinematics, dynamics and the drive train. Imports nothing
of rtctl outside this package."""
