"""The paper's plant: a planar quadrotor and a ground vehicle holding a rod (Nguyen, Catoire, Garone).

Everything rod-specific stands in this package, beside the plant definition
(:class:`coopctl.plants.rod.plant.RodPlant`, the ``[plant] kind = "rod"`` of every experiment file):

- :mod:`~coopctl.plants.rod.model`: the physical parameters (``[model]``) and the equations of motion;
- :mod:`~coopctl.plants.rod.control_laws`: the pre-stabilizing controller (``[controller]``);
- :mod:`~coopctl.plants.rod.closed_loop`: the two assembled into the symbolic closed loop;
- :mod:`~coopctl.plants.rod.attainable`: the closed-form attainable interval of inclinations;
- :mod:`~coopctl.plants.rod.constraints`: the named constraint margins (``[constraints]``);
- :mod:`~coopctl.plants.rod.equilibria`: the steady-state map and the admissible steady-state set;
- :mod:`~coopctl.plants.rod.small_gain`: the paper's small-gain bounds;
- :mod:`~coopctl.plants.rod.animation`: the rod's animation and the drawing of the system.

This file imports nothing: the modules above stand in different layers (README, "Layout"), and
importing any of them runs it.
"""
