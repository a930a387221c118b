"""The sampled-data verdicts: the controller as sampled, with actuator delay.

:mod:`coopctl.analysis.sampled` (NumPy and SciPy only: ``coopctl run`` checks its sampled loop with
it); every public name of it is a name of this package.  The rod's continuous analysis (the paper's
small-gain argument, the report of ``coopctl analyze``) is the rod's own:
:mod:`coopctl.plants.rod.small_gain`, :mod:`coopctl.plants.rod.report`.
"""

from __future__ import annotations

from .sampled import (
    SampledLoop,
    check_analysable_delay,
    max_stable_sample_time,
    sampled_loop_check,
    sampled_loops,
    sampled_stability_map,
    unstable_delay_samples,
)

__all__ = [
    "SampledLoop", "sampled_loops", "max_stable_sample_time", "unstable_delay_samples", "sampled_stability_map",
    "sampled_loop_check", "check_analysable_delay",
]
