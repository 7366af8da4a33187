"""Slow, readable plain-NumPy / SciPy twins of the kernels, used only by the tests.

:func:`paper_model` builds the MODEL vector of the paper's Section 5 machine.
"""

from reference.model_twin import paper_model  # noqa: F401
