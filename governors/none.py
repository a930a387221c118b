"""``kind = "none"``: the desired reference passes through unchanged."""

from __future__ import annotations

import numpy as np

from .base import Governor, Status, UpdateInfo


class NoGovernor(Governor):
    """Applies the desired reference directly (a step, as in the paper's ungoverned cases).

    The pass-through bypasses the template: no start check, no projection, and no
    period (:attr:`period` is ``None``), so the simulator never calls :meth:`update`.
    """

    name = "none"

    @property
    def period(self) -> float | None:
        """``None``: the applied reference is the desired one for the whole run."""
        return None

    def reset(self, t0: float, s0: np.ndarray, r: np.ndarray) -> np.ndarray:
        self.v = np.array(r, dtype=float)
        return self.v.copy()

    def update(self, t: float, s: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, UpdateInfo]:
        self.v = np.array(r, dtype=float)
        return self.v.copy(), UpdateInfo(status=Status.PASS_THROUGH)
