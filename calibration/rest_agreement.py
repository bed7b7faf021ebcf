"""How well the sensors of an array agree at rest: the check of a static calibration on poses it did not use.

At rest (ω = 0) every sensor senses the same specific force f_p.  Per pose the common f_p is solved from all sensors
by least squares over the array (ŷ_kp = s_k·f_p, axes s_k of the array given); then per sensor the RMS over the poses
of ȳ_kp − s_k·f_p, and the spread of |f_p| about the gravity magnitude G.  Before calibration: raw mean outputs and
the nominal axes; after: outputs corrected by a ``cal.json`` and its calibrated axes (numpy only).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gfnav.calibration.calfile import Calibration, apply_calibration
from gfnav.geometry import SensorArray

__all__ = ["Agreement", "rest_agreement"]


@dataclass(frozen=True)
class Agreement:
    """Per sensor the RMS residual (N,) m/s² against the common specific force, the solved force per pose
    (P, 3) m/s² (array frame), and the RMS of |f_p| − G (m/s²)."""

    residual_rms: np.ndarray
    force: np.ndarray
    magnitude_spread: float

    @property
    def median_residual(self) -> float:
        """Median over the sensors of the RMS residual, m/s²."""
        return float(np.median(self.residual_rms))


def rest_agreement(array: SensorArray, means: np.ndarray, gravity_magnitude: float,
                   calibration: Calibration | None = None) -> Agreement:
    """The agreement of the mean outputs at rest ``means`` (P, N) m/s² of ``array``, corrected by ``calibration``
    when given (else raw, nominal axes), with ``gravity_magnitude`` G m/s²."""
    axes, values = array.axes, np.asarray(means, dtype=float)
    if calibration is not None:
        calibrated, correct = apply_calibration(array, calibration)
        axes, values = calibrated.axes, correct(values)
    force = np.linalg.lstsq(axes, values.T, rcond=None)[0].T
    residual = values - force @ axes.T
    spread = np.linalg.norm(force, axis=1) - gravity_magnitude
    return Agreement(np.sqrt(np.mean(residual**2, axis=0)), force, float(np.sqrt(np.mean(spread**2))))
