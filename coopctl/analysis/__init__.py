"""Stability analysis, by job: continuous small gain, sampled data, and the report of both.

- :mod:`coopctl.plants.rod.small_gain`: the paper's small-gain argument with
  python-control (loop gains, margins, eigenvalues, the analytic bound).
- :mod:`coopctl.analysis.sampled`: the sampled controller with actuator delay
  (NumPy and SciPy only: ``coopctl run`` checks its sampled loop with it).
- :mod:`coopctl.analysis.report`: ``analysis.json`` of ``coopctl analyze``.

Every public name of the three is a name of this package.  The sampled-data
names are imported at once; the others (whose module imports python-control,
about 1.8 s) on first use, through the module ``__getattr__``.
"""

from __future__ import annotations

import importlib
from typing import Any

from .sampled import (
    SampledLoop,
    check_analysable_delay,
    max_stable_sample_time,
    sampled_loop_check,
    sampled_loops,
    sampled_stability_map,
    unstable_delay_samples,
)

_LAZY = {
    **dict.fromkeys(("closed_loop_system", "linearized_closed_loop", "eigenvalue_check", "inner_loop", "gamma_in",
                     "gamma_in_closed_form", "outer_loop", "gamma_out_linearized", "loop_transfer_functions",
                     "loop_margins", "delay_margin", "analytic_bounds", "gain_sweep"), "coopctl.plants.rod.small_gain"),
    **dict.fromkeys(("sampled_analysis", "analyze"), "coopctl.analysis.report"),
}
"""Name to the module that defines it, for the names imported on first use."""

__all__ = [
    "SampledLoop", "sampled_loops", "max_stable_sample_time", "unstable_delay_samples", "sampled_stability_map",
    "sampled_loop_check", "check_analysable_delay", *_LAZY,
]


def __getattr__(name: str) -> Any:
    """A small-gain or report name, importing its module on first use."""
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    # lazy: python-control takes about 1.8 s to import, which a run's sampled check does not need
    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value
    return value
