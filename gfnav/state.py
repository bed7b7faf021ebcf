"""Navigation-state containers shared by the simulator, the mechanization and the filter.

Frames: position (m) and velocity (m/s) in the non-rotating navigation frame;
attitude a unit quaternion body→navigation, scalar first; angular rate (rad/s)
and specific force (m/s²) in the body frame.  Gravity is a navigation-frame
vector given by the user ([0, 0, 0] for the paper's inertial case).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["InitialState", "Kinematics", "Trajectory"]


@dataclass(frozen=True)
class InitialState:
    """Initial navigation state and the environment (gravity).

    ``angular_rate`` is None when not known (``gfnav navigate`` then estimates it from the log:
    :mod:`gfnav.filter.initial_rate`).
    """

    position: np.ndarray
    velocity: np.ndarray
    attitude: np.ndarray
    angular_rate: np.ndarray | None
    gravity: np.ndarray
    t0: float = 0.0


@dataclass(frozen=True)
class Trajectory:
    """A trajectory sampled at times t (T,): the columns of the trajectory CSV."""

    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    attitude: np.ndarray
    angular_rate: np.ndarray

    def initial_state(self, gravity: np.ndarray, index: int = 0) -> InitialState:
        """The state at sample ``index`` as an initial state."""
        return InitialState(self.position[index], self.velocity[index], self.attitude[index],
                            self.angular_rate[index], np.asarray(gravity, dtype=float), float(self.t[index]))

    @staticmethod
    def concatenate(parts: list[Trajectory]) -> Trajectory:
        """The trajectories ``parts`` (at least one) one after the other (the first one itself when alone)."""
        if len(parts) == 1:
            return parts[0]
        return Trajectory(*(np.concatenate([getattr(p, name) for p in parts])
                            for name in ("t", "position", "velocity", "attitude", "angular_rate")))

    def slice(self, start: int, stop: int | None = None) -> Trajectory:
        """Samples start..stop (Python slice semantics)."""
        s = slice(start, stop)
        return Trajectory(self.t[s], self.position[s], self.velocity[s], self.attitude[s], self.angular_rate[s])


@dataclass(frozen=True)
class Kinematics(Trajectory):
    """A truth trajectory plus the body-frame quantities the array senses."""

    angular_accel: np.ndarray = None  # (T, 3) rad/s², body frame
    specific_force: np.ndarray = None  # (T, 3) m/s², body frame, at the body reference point

    def trajectory(self) -> Trajectory:
        return Trajectory(self.t, self.position, self.velocity, self.attitude, self.angular_rate)
