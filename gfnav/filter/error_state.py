"""The error state of the gyro-free EKF: the one definition of its blocks, offsets, labels and units.

Every component is *estimate minus truth*::

    e = [δp (3), δv (3), φ (3), δω (3) | one block of N values per sensor-error kind | δa (A)]

* δp, δv — navigation frame, m and m/s;
* φ — attitude error on the **left**, navigation frame: q̂ = exp(φ) ⊗ q, Ĉ ≈ (I + [φ]×) C, rad;
* δω — body frame, rad/s;
* per-sensor blocks, in the order of :data:`SENSOR_BLOCKS`, each holding one value per sensor in
  array order: δb (m/s²), δα, δβ (rad, the tangent-plane misalignment angles of
  :mod:`gfnav.sensor_model`), δκ (the scale-factor errors, dimensionless: y = (1 + κ) s'·a + b);
* the motion block δa — one angular-acceleration error (rad/s²) per rate component whose ω̇ the
  array cannot sense (``accel_axes``, paper10: x; none for arrays that sense all of ω̇): the nominal
  rate integrates the estimate â there (:mod:`gfnav.filter.model`).

**The right-invariant errors** (``numerics.error_definition = "invariant"``, issue 9; off by default, the
definition above is ``"standard"``; the compiled kernel and the numpy reference of :mod:`gfnav.filter.reference`
have both): the same layout, but δp, δv hold the right-invariant SE₂(3) log coordinates ξ_p, ξ_v of X̂ X⁻¹ with
positions from an origin o (the nominal position after the last reset): J(φ) ξ_v = v̂ − exp(φ) v,
J(φ) ξ_p = (p̂ − o) − exp(φ)(p − o), J the left Jacobian of SO(3); φ and the other blocks are as above.  The
outputs' σ and the epoch covariances stay those of the standard errors
(:func:`gfnav.filter.model.standard_error_map`).

The navigation offsets are module-level integers, so the compiled kernel reads them as
compile-time constants; the per-sensor offsets depend on N and on which blocks a run
estimates and are given by :class:`ErrorState`.  Adding a per-sensor block means adding a
:class:`SensorBlock` here, its terms in :mod:`gfnav.filter.model` (sensitivity, compensation,
true value) and its settings ``sensors.<setting>_sigma`` / ``_random_walk`` in the
configuration; the kernel, runner, reports and files follow from these.

Example
-------
>>> es = ErrorState(n=10)
>>> es.dim, es.block("alpha")
(52, slice(22, 32, None))
>>> es.names(tuple(f"m{k}" for k in range(1, 11)))[12:14]
['m1_bias', 'm2_bias']
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ACCEL_BLOCK", "ATT", "ERROR_DEFINITIONS", "NAV_BLOCKS", "NAV_DIM", "POS", "PVA_DIM", "RATE",
           "SENSOR_BLOCKS", "VEL", "ErrorState", "SensorBlock"]

#: The error definitions (``numerics.error_definition``): the one above, and the right-invariant SE₂(3) errors.
ERROR_DEFINITIONS = ("standard", "invariant")
#: Offsets of the navigation blocks (3 components each).
POS, VEL, ATT, RATE = 0, 3, 6, 9
#: Size of the navigation part of the error state.
NAV_DIM = 12
#: Size of its [δp, δv, φ] part, whose σ and covariance the filter reports per sample and per epoch.
PVA_DIM = 9


@dataclass(frozen=True)
class SensorBlock:
    """One per-sensor error kind: its state name, unit, a readable label and its configuration stem.

    ``setting`` names the filter settings ``sensors.<setting>_sigma`` (prior σ) and
    ``sensors.<setting>_random_walk``; α and β share ``misalignment``.
    """

    name: str
    unit: str
    label: str
    setting: str


#: Navigation blocks: (name, offset, unit, label, component labels).
NAV_BLOCKS = (
    ("position", POS, "m", "position error δp", ("x", "y", "z")),
    ("velocity", VEL, "m/s", "velocity error δv", ("x", "y", "z")),
    ("attitude", ATT, "rad", "attitude error φ", ("x", "y", "z")),
    ("rate", RATE, "rad/s", "rate error δω", ("x", "y", "z")),
)
_NAV_PREFIX = {"position": "dp", "velocity": "dv", "attitude": "phi", "rate": "dw"}

#: Every per-sensor block the filter knows, in state order.
SENSOR_BLOCKS = (
    SensorBlock("bias", "m/s²", "bias", "bias"),
    SensorBlock("alpha", "rad", "misalignment α", "misalignment"),
    SensorBlock("beta", "rad", "misalignment β", "misalignment"),
    SensorBlock("scale", "1", "scale-factor error κ", "scale"),
)
_BY_NAME = {b.name: b for b in SENSOR_BLOCKS}

#: The motion block after the sensor blocks: (name, unit, label, component-name prefix).
ACCEL_BLOCK = ("angular_accel", "rad/s²", "angular-acceleration error δa", "da")


def _describe(name: str) -> tuple[str, str]:
    """(unit, label) of a navigation, per-sensor or motion block."""
    nav = {block: (unit, label) for block, _o, unit, label, _c in NAV_BLOCKS}
    if name in nav:
        return nav[name]
    if name == ACCEL_BLOCK[0]:
        return ACCEL_BLOCK[1], ACCEL_BLOCK[2]
    return _BY_NAME[name].unit, _BY_NAME[name].label


@dataclass(frozen=True)
class ErrorState:
    """Layout of the error state for ``n`` sensors and the per-sensor blocks a run estimates.

    ``blocks`` names the per-sensor blocks in state order (a subsequence of
    :data:`SENSOR_BLOCKS`); by default all of them.  ``accel_axes`` are the rate components
    (0 x, 1 y, 2 z) with an angular-acceleration state, in state order after the sensor blocks.
    """

    n: int
    blocks: tuple[str, ...] = tuple(b.name for b in SENSOR_BLOCKS)
    accel_axes: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        order = [b.name for b in SENSOR_BLOCKS]
        unknown = [b for b in self.blocks if b not in _BY_NAME]
        if unknown:
            raise ValueError(f"unknown sensor-error block(s) {unknown}; known: {order}")
        if list(self.blocks) != sorted(self.blocks, key=order.index):
            raise ValueError(f"sensor-error blocks must follow the order {order}")
        if list(self.accel_axes) != sorted(set(self.accel_axes)) or not set(self.accel_axes) <= {0, 1, 2}:
            raise ValueError(f"accel_axes must be increasing rate components 0…2, got {self.accel_axes}")

    # ---- sizes and slices
    @property
    def dim(self) -> int:
        """Length of the error state, 12 + N · (number of per-sensor blocks) + len(accel_axes)."""
        return NAV_DIM + self.n * len(self.blocks) + len(self.accel_axes)

    position = slice(POS, POS + 3)
    velocity = slice(VEL, VEL + 3)
    attitude = slice(ATT, ATT + 3)
    rate = slice(RATE, RATE + 3)
    nav = slice(0, NAV_DIM)

    @property
    def sensors(self) -> slice:
        """All per-sensor blocks."""
        return slice(NAV_DIM, NAV_DIM + self.n * len(self.blocks))

    @property
    def angular_accel(self) -> slice:
        """The angular-acceleration block δa (one component per entry of ``accel_axes``)."""
        return slice(self.sensors.stop, self.dim)

    def has(self, name: str) -> bool:
        """Whether the per-sensor block ``name`` is part of this state."""
        return name in self.blocks

    def offset(self, name: str) -> int:
        """Index of sensor 0's component of block ``name`` (KeyError if not estimated)."""
        if name not in self.blocks:
            raise KeyError(f"sensor-error block {name!r} is not part of this error state")
        return NAV_DIM + self.blocks.index(name) * self.n

    def block(self, name: str) -> slice:
        """Slice of block ``name`` (N components, one per sensor in array order)."""
        start = self.offset(name)
        return slice(start, start + self.n)

    def offsets(self) -> np.ndarray:
        """Offsets of every known block in :data:`SENSOR_BLOCKS` order, −1 where not estimated (int64).

        The form the compiled kernel takes the per-sensor layout in.
        """
        return np.array([self.offset(b.name) if b.name in self.blocks else -1 for b in SENSOR_BLOCKS],
                        dtype=np.int64)

    # ---- names and labels
    def names(self, ids: tuple[str, ...]) -> list[str]:
        """Component names: ``dpx … dwz``, then ``<id>_<block>`` per block and sensor, then ``dax`` …."""
        nav = [f"{_NAV_PREFIX[name]}{c}" for name, _o, _u, _l, comps in NAV_BLOCKS for c in comps]
        return (nav + [f"{sid}_{b}" for b in self.blocks for sid in ids]
                + [f"{ACCEL_BLOCK[3]}{'xyz'[c]}" for c in self.accel_axes])

    @staticmethod
    def unit(name: str) -> str:
        """Unit of a navigation, per-sensor or motion block."""
        return _describe(name)[0]

    @staticmethod
    def label(name: str) -> str:
        """Readable label of a navigation, per-sensor or motion block."""
        return _describe(name)[1]

    @staticmethod
    def setting(name: str) -> str:
        """Configuration stem of the per-sensor block ``name`` (see :class:`SensorBlock`)."""
        return _BY_NAME[name].setting

    # ---- pack and unpack the sensor part
    def unpack_sensors(self, values: np.ndarray) -> dict[str, np.ndarray]:
        """``values`` (..., N·B) in state order → {block name: (..., N)}."""
        values = np.asarray(values)
        return {b: values[..., k * self.n:(k + 1) * self.n] for k, b in enumerate(self.blocks)}

    def pack_sensors(self, blocks: dict[str, np.ndarray]) -> np.ndarray:
        """{block name: (..., N)} → (..., N·B) in state order (every estimated block required)."""
        return np.concatenate([np.asarray(blocks[b], dtype=float) for b in self.blocks], axis=-1)
