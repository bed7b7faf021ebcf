"""Filter configuration: :class:`FilterConfig` from gfnav/data/filter_default.toml and a user TOML.

The shipped file is the one source of the defaults (and documents every key); a user
file (``--filter FILE``) needs only the keys it changes.  Unknown keys and bad values
are InputErrors naming the file and the key.  ``sensors.noise_density`` is one number or a table
sensor id → density (:class:`PerSensor`, checked against the array's ids by :meth:`FilterConfig.noise_density`).
"""

from __future__ import annotations

import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, fields
from importlib import resources

import numpy as np

from gfnav import validation as check
from gfnav.exceptions import InputError
from gfnav.filter.error_state import ERROR_DEFINITIONS, NAV_BLOCKS, SENSOR_BLOCKS, ErrorState
from gfnav.filter.health import HealthLimits

__all__ = ["FilterConfig", "PerSensor", "load_filter_config"]

#: Settings that must be strictly positive (the others are non-negative or booleans).
#: Settings that are probabilities (at most 1; a gate probability of 1 disables the gate).
_PROBABILITIES = ("aiding_gate_probability", "health_band_probability")
_POSITIVE = ("numerics_covariance_interval", "numerics_reset_interval", "aiding_zupt_interval",
             "sensors_noise_density", "aiding_position_sigma", "aiding_velocity_sigma", "aiding_attitude_sigma",
             "aiding_zupt_velocity_sigma", "aiding_zupt_rate_sigma", "aiding_gate_probability",
             "aiding_recover_after", "health_band_probability", "health_window", "faults_false_alarm_rate",
             "faults_stuck_window")


#: Settings that are one of a few names.
_CHOICES = {"numerics_error_definition": ERROR_DEFINITIONS}
#: Settings that may be a table sensor id → value instead of one number.
_PER_SENSOR = ("sensors_noise_density",)


@dataclass(frozen=True)
class PerSensor:
    """A setting given per sensor: ``values`` (id, value) pairs as in the filter TOML ``source``."""

    values: tuple[tuple[str, float], ...]
    source: str

    def for_ids(self, ids: Sequence[str], where: str) -> np.ndarray:
        """The values (N,) in the order of ``ids``; InputError at ``where`` unless the ids are exactly ``ids``."""
        table = dict(self.values)
        check.sensor_ids(table, ids, where, self.source)
        return np.array([table[i] for i in ids], dtype=float)


@dataclass(frozen=True)
class FilterConfig:
    """Filter settings, ``<section>_<key>`` of the filter TOML (meaning and units: filter_default.toml)."""

    sensors_noise_density: float | PerSensor
    sensors_bias_sigma: float
    sensors_misalignment_sigma: float
    sensors_bias_random_walk: float
    sensors_misalignment_random_walk: float
    sensors_estimate_misalignment: bool
    sensors_scale_sigma: float
    sensors_scale_random_walk: float
    sensors_range: float
    motion_unobserved_angular_accel_psd: float
    motion_unobserved_angular_jerk_psd: float
    initial_position_sigma: float
    initial_velocity_sigma: float
    initial_attitude_sigma: float
    initial_rate_sigma: float
    initial_angular_accel_sigma: float
    aiding_position_sigma: float
    aiding_velocity_sigma: float
    aiding_attitude_sigma: float
    aiding_zupt_velocity_sigma: float
    aiding_zupt_rate_sigma: float
    aiding_zero_rate: bool
    aiding_zupt_interval: float
    aiding_gate_probability: float
    aiding_recover_after: float
    numerics_covariance_interval: float
    numerics_reset_interval: float
    numerics_centripetal: bool
    numerics_error_definition: str
    faults_screen: bool
    faults_false_alarm_rate: float
    faults_stuck_window: float
    health_band_probability: float
    health_nis_fail_ratio: float
    health_centripetal_tolerance: float
    health_window: float
    health_settle_time: float
    health_gated_warning: float
    health_gated_failure: float
    health_sigma_growth: float
    health_attitude_warning: float
    health_attitude_failure: float
    health_sign_warning: float
    health_sign_failure: float

    def health_limits(self) -> HealthLimits:
        """The limits of the run's health checks (``[health]``, and ``aiding.recover_after``)."""
        values = {f.name.removeprefix("health_"): getattr(self, f.name) for f in fields(self)
                  if f.name.startswith("health_")}
        return HealthLimits(recover_after=int(self.aiding_recover_after), gate_probability=self.aiding_gate_probability,
                            **values)

    def noise_density(self, ids: Sequence[str]) -> np.ndarray:
        """White-noise density (N,) of the sensors ``ids``, (m/s²)/√Hz (``sensors.noise_density``: one number for
        all, or a table per id, whose ids must be ``ids``: InputError naming the file and the key otherwise)."""
        value = self.sensors_noise_density
        if isinstance(value, PerSensor):
            return value.for_ids(ids, "sensors.noise_density")
        return np.full(len(ids), value)

    def error_state(self, n: int) -> ErrorState:
        """The error state of a run with ``n`` sensors: every per-sensor block, but the scale factors
        only when ``sensors.scale_sigma`` > 0."""
        return ErrorState(n, tuple(b.name for b in SENSOR_BLOCKS if b.name != "scale" or self.sensors_scale_sigma > 0))

    def sensor_sigma(self, block: str) -> float:
        """Prior σ of the per-sensor block ``block`` (``sensors.<setting>_sigma``)."""
        return getattr(self, f"sensors_{ErrorState.setting(block)}_sigma")

    def prior_sigma(self, state: ErrorState, overrides: dict[str, np.ndarray | None] | None = None) -> np.ndarray:
        """Prior σ (dim,) in state order: ``initial.<block>_sigma``, then per sensor ``sensors.<setting>_sigma``
        or, where ``overrides`` holds an array (N,) for that setting (e.g. a calibration's), that array,
        then ``initial.angular_accel_sigma`` for the angular-acceleration states."""
        overrides = overrides or {}
        sensors = {}
        for block in state.blocks:
            given = overrides.get(state.setting(block))
            sensors[block] = np.full(state.n, self.sensor_sigma(block)) if given is None else np.asarray(given, float)
        nav = [np.full(3, getattr(self, f"initial_{name}_sigma")) for name, *_ in NAV_BLOCKS]
        accel = np.full(len(state.accel_axes), self.initial_angular_accel_sigma)
        return np.concatenate(nav + [state.pack_sensors(sensors), accel])

    def random_walk_variance(self, state: ErrorState) -> np.ndarray:
        """Variance rates (dim − 12,) per s of the non-navigation states: ``sensors.<setting>_random_walk``
        squared, then ``motion.unobserved_angular_jerk_psd`` for the angular-acceleration states."""
        sensors = state.pack_sensors({b: np.full(state.n, getattr(self, f"sensors_{state.setting(b)}_random_walk")
                                                 ** 2) for b in state.blocks})
        return np.concatenate([sensors, np.full(len(state.accel_axes), self.motion_unobserved_angular_jerk_psd)])

    def frozen_blocks(self) -> tuple[str, ...]:
        """Per-sensor blocks kept at their prior (consider states): the misalignments unless estimated."""
        return tuple(b.name for b in SENSOR_BLOCKS
                     if b.setting == "misalignment" and not self.sensors_estimate_misalignment)


def _settings(data: dict, source: str) -> dict:
    """The ``<section>_<key>`` values of a parsed filter TOML, each checked (InputError naming the key)."""
    kinds = {f.name: f.type for f in fields(FilterConfig)}
    sections = sorted({name.partition("_")[0] for name in kinds})
    check.known_keys(data, sections, source=source, what="section")
    values = {}
    for section, entries in data.items():
        entries = check.table(entries, section, source, "a [section] table")
        check.known_keys(entries, [n.partition("_")[2] for n in kinds if n.startswith(section + "_")], section, source)
        for key, value in entries.items():
            name, where = f"{section}_{key}", f"{section}.{key}"
            if name in _PER_SENSOR and isinstance(value, dict):
                values[name] = PerSensor(tuple((sid, check.number(v, f"{where}.{sid}", source, positive=True))
                                               for sid, v in value.items()), source)
            elif kinds[name] == "bool":
                values[name] = check.boolean(value, where, source)
            elif name in _CHOICES:
                values[name] = check.choice(value, _CHOICES[name], where, source)
            else:
                values[name] = check.number(value, where, source, nonnegative=True, positive=name in _POSITIVE)
            if name in _PROBABILITIES and values[name] > 1.0:
                raise InputError("must be a probability, at most 1", source=source, where=where)
    return values


def load_filter_config(path: str | None = None) -> FilterConfig:
    """The shipped defaults, overridden by the filter TOML at ``path`` when given."""
    from gfnav.io import read_toml

    text = resources.files("gfnav").joinpath("data/filter_default.toml").read_text("utf-8")
    values = _settings(tomllib.loads(text), "filter_default.toml")
    if path is not None:
        values.update(_settings(read_toml(path), str(path)))
    return FilterConfig(**values)
