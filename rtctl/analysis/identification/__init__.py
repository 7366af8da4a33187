"""Identification of the machine's dynamic parameters (``rtctl identify``).

* :mod:`.regressor`: the linear-in-parameters model ``J^T F = Y(q, qd, qdd) theta``, its columns
  evaluated with the dynamics kernels of :mod:`rtctl.model.dynamics`, and the base parameters (the
  combinations the data can tell apart) by QR of a structural regressor.
* :mod:`.excitation`: excitation segments (``trajectory.kind: sines``) within the configured
  limits, frequencies and phases chosen for the conditioning of the stacked base regressor by
  a small random search.
* :mod:`.signals`: the recorded runs turned into filtered pose, velocity, acceleration and
  task-space force samples.
* :mod:`.fit`: weighted least squares, standard errors, validation, checks and the overlay.

The whole procedure on a backend (through :func:`rtctl.runtime.runner.run`) is a bring-up
step, :mod:`rtctl.bringup.identify`. ``docs/identification.md`` has the method and the figures.
"""
