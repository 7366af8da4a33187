"""Gain design for a rate and a delay (``rtctl tune``, docs/tuning.md).

* :mod:`rtctl.analysis.tuning.space`: the searched gains, the log-spaced grid and the refinement
  steps;
* :mod:`rtctl.analysis.tuning.robust`: the uncertainty set and the gain check over it;
* :mod:`rtctl.analysis.tuning.search`: evaluation, scoring, the choice, the parallel search, the
  table.
"""

from rtctl.analysis.tuning.search import choose, evaluate, make_setup, overlay_data, tune

__all__ = ["tune", "evaluate", "choose", "make_setup", "overlay_data"]
