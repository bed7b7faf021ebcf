"""Board definitions: where a board's IMUs sit, how their axes lie in the array frame, and their output scales.

A board has K IMUs, each a 3-axis accelerometer and a 3-axis gyroscope sharing one set of axes.  The *array frame*
is the board's body frame; ``imu_axes[k]`` is the rotation IMU k → array frame (its columns are the IMU's x, y, z
axes in the array frame).  The accelerometer outputs become the array's single-axis sensors ``a<k><axis>``
(``a1x, a1y, a1z, a2x, …``), all three of an IMU at that IMU's position.  Adding a board is adding one entry to
:data:`BOARDS`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gfnav.geometry import SensorArray

__all__ = ["BOARDS", "STANDARD_GRAVITY", "Board"]

#: The g of the accelerometers' LSB-per-g scale, m/s².
STANDARD_GRAVITY = 9.80665
_AXES = ("x", "y", "z")


@dataclass(frozen=True)
class Board:
    """K IMUs: positions (K, 3) m and axis rotations (K, 3, 3) in the array frame; scales and ranges of the outputs."""

    name: str
    description: str
    imu_positions: np.ndarray
    imu_axes: np.ndarray
    accel_lsb_per_g: float
    accel_range_g: float
    gyro_lsb_per_dps: float
    gyro_range_dps: float

    @property
    def imus(self) -> int:
        """Number of IMUs."""
        return len(self.imu_positions)

    @property
    def accel_ids(self) -> tuple[str, ...]:
        """Ids of the single-axis accelerometers, IMU by IMU: ``a1x, a1y, a1z, a2x, …``."""
        return tuple(f"a{k}{axis}" for k in range(1, self.imus + 1) for axis in _AXES)

    @property
    def gyro_ids(self) -> tuple[str, ...]:
        """Ids of the gyroscope axes, IMU by IMU: ``g1x, g1y, g1z, g2x, …``."""
        return tuple(f"g{k}{axis}" for k in range(1, self.imus + 1) for axis in _AXES)

    @property
    def accel_scale(self) -> float:
        """m/s² per accelerometer count."""
        return STANDARD_GRAVITY / self.accel_lsb_per_g

    @property
    def gyro_scale(self) -> float:
        """rad/s per gyroscope count."""
        return math.radians(1.0) / self.gyro_lsb_per_dps

    def array(self) -> SensorArray:
        """The nominal accelerometer array: each output at its IMU's position along its IMU axis (array frame)."""
        positions = np.repeat(self.imu_positions, 3, axis=0)
        axes = np.concatenate([rotation.T for rotation in self.imu_axes])  # row j of Rᵀ: IMU axis j in the array
        return SensorArray(self.name, self.accel_ids, positions, axes)


_TOP = np.eye(3)
#: A bottom-side MIMU4444 IMU: its x axis along the array's −y, y along −x, z along −z (a proper rotation: 180°
#: about the array's (1, −1, 0)/√2).
_BOTTOM = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_MIMU4444_CORNER = 0.00945  # m, x and y of the corner IMUs
_MIMU4444_SIDE = 0.001      # m, z of the top (+) and bottom (−) side

BOARDS = {
    "mimu4444-corners": Board(
        name="mimu4444-corners",
        description="MIMU4444 (OpenShoe): the 8 corner MPU-9150s, odd on the top side (their axes define the array "
                    "frame), even on the bottom side, flipped; ±16 g at 2048 LSB/g, ±2000 °/s at 16.4 LSB/(°/s)",
        imu_positions=np.array([[-_MIMU4444_CORNER, _MIMU4444_CORNER, _MIMU4444_SIDE],
                                [-_MIMU4444_CORNER, _MIMU4444_CORNER, -_MIMU4444_SIDE],
                                [-_MIMU4444_CORNER, -_MIMU4444_CORNER, _MIMU4444_SIDE],
                                [-_MIMU4444_CORNER, -_MIMU4444_CORNER, -_MIMU4444_SIDE],
                                [_MIMU4444_CORNER, _MIMU4444_CORNER, _MIMU4444_SIDE],
                                [_MIMU4444_CORNER, _MIMU4444_CORNER, -_MIMU4444_SIDE],
                                [_MIMU4444_CORNER, -_MIMU4444_CORNER, _MIMU4444_SIDE],
                                [_MIMU4444_CORNER, -_MIMU4444_CORNER, -_MIMU4444_SIDE]]),
        imu_axes=np.array([_TOP, _BOTTOM] * 4),
        accel_lsb_per_g=2048.0, accel_range_g=16.0, gyro_lsb_per_dps=16.4, gyro_range_dps=2000.0),
}
