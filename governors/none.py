"""``kind = "none"``: the desired reference passes through unchanged."""

from __future__ import annotations

import numpy as np

from .base import Governor, UpdateInfo


class NoGovernor(Governor):
    """Applies the desired reference directly (a step, as in the paper's ungoverned cases)."""

    name = "none"

    def reset(self, t0: float, s0: np.ndarray, r: np.ndarray) -> np.ndarray:
        return np.array(r, dtype=float)

    def update(self, t: float, s: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, UpdateInfo]:
        return np.array(r, dtype=float), UpdateInfo(status="pass-through")
