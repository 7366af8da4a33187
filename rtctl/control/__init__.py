"""The controller, kernels only: laws, allocation, trajectory, sines, the fused per-cycle step
(:mod:`.core`) and the hold forces (:mod:`.hold`). Imports only :mod:`rtctl.model` (and
:mod:`rtctl.config` to build its arrays)."""
