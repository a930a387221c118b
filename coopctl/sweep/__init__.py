"""Parameter sweeps: a grid over any experiment keys, run in parallel, resumable.

An experiment file may carry a ``[sweep]`` section::

    [sweep]
    max_points = 5000            # a larger grid needs --yes
    save_trajectories = false    # write trajectory.csv of every point

    [sweep.grid]
    "model.T_max" = [0.6, 0.85, 1.2]
    "reference.alpha" = { linspace = [0.2, 2.9416, 41] }
    "initial.alpha" = { linspace = ["alpha_min", "alpha_max", 41], inset = 0.025 }
    "governor.kind" = ["none", "bisection"]

    [sweep.plot]                 # optional figure of the table
    kind = "heatmap"             # or "lines", "overlay"
    x = "initial.alpha"
    y = "reference.alpha"        # heatmap only
    values = ["success", "violated", "fell"]
    facet = "governor.kind"      # one panel row per value of this key

``"alpha_min"`` / ``"alpha_max"`` stand for the attainable interval of the
base experiment's model.  Every point is the base experiment with the grid
values applied, resolved once and validated like any experiment file.

The modules, by job:

- :mod:`.spec`: the ``[sweep]`` / ``[sweep.plot]`` schema and :func:`parse_sweep`;
- :mod:`.grid`: grid values, cases, resolved points;
- :mod:`.keys`: cache keys (resolved config + fingerprint of the code that computes a point);
- :mod:`.store`: the validated point files and the folder lock;
- :mod:`.runner`: :func:`run_sweep` and the one executor code path;
- :mod:`.worker`: what a worker receives and runs (:func:`run_point`);
- :mod:`.outputs`: the table, the figure and ``sweep.json``.
"""

from .outputs import write_outputs
from .runner import EXECUTORS, SweepRows, run_sweep
from .spec import METRIC_NAMES, TIMING_COLUMNS, PlotSpec, SweepOptions, SweepSpec, parse_sweep
from .store import SweepBusyError
from .worker import run_point

__all__ = ["SweepSpec", "SweepOptions", "PlotSpec", "SweepRows", "SweepBusyError", "parse_sweep", "run_sweep",
           "run_point", "write_outputs", "TIMING_COLUMNS", "METRIC_NAMES", "EXECUTORS"]
