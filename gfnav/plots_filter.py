"""Navigation errors against a truth trajectory (the figures are in :mod:`gfnav.plots.filter`)."""

from __future__ import annotations

import numpy as np

from gfnav.rotation import quat_conjugate, quat_multiply, quat_to_rotvec
from gfnav.state import Trajectory

__all__ = ["navigation_errors"]


def navigation_errors(est: Trajectory, truth: Trajectory) -> np.ndarray:
    """Errors (T, 9), estimate minus truth: position (m), velocity (m/s), attitude φ (rad, navigation frame)."""
    phi = quat_to_rotvec(quat_multiply(est.attitude, quat_conjugate(truth.attitude)))
    return np.column_stack([est.position - truth.position, est.velocity - truth.velocity, phi])
