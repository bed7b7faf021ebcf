"""The manoeuvre of the EKF experiment (``ekf-vs-openloop``), the EKF benchmark and the EKF tests: one definition.

A flight in a local NED frame (gravity [0, 0, 9.80665] m/s²) from rest, level,
at the origin: the body rate (rad/s) of each axis a constant plus a sinusoid of
a few rad/s (every component changes direction, ω_x and ω_z cross zero) and a
navigation-frame acceleration of up to 1 m/s² per axis.  The user-facing
scenario example ``experiments/scenarios/manoeuvre_ned.toml`` is a different
flight of the same kind.
"""

from __future__ import annotations

import numpy as np

from gfnav.motion import Harmonic, HarmonicMotion
from gfnav.state import InitialState

__all__ = ["GRAVITY", "MANOEUVRE", "START"]

#: Gravity of the NED frame, m/s².
GRAVITY = np.array([0.0, 0.0, 9.80665])
#: Body rate and navigation-frame acceleration, each component c + A sin(2π F t + φ).
MANOEUVRE = HarmonicMotion(
    rate=Harmonic(np.array([0.3, 1.0, -0.5]), np.array([2.0, 1.5, 1.5]), np.array([0.05, 0.07, 0.11]),
                  np.array([0.0, 1.0, 2.0])),
    nav_acceleration=Harmonic(np.zeros(3), np.array([1.0, 1.0, 0.5]), np.array([0.03, 0.05, 0.08]), np.zeros(3)))
#: The initial state: at rest at the origin, level, t0 = 0.
START = InitialState(np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), GRAVITY)
