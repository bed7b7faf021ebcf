"""Aided error-state EKF around the gyro-free mechanization (closed loop).

**Nominal state**: position p and velocity v (navigation frame), attitude q
(body→navigation), body rate ω, and the sensor compensation: per sensor a
bias b̂ and misalignment angles (α̂, β̂) (see :mod:`gfnav.sensor_model`).

**Error state** e (dimension 12 + 3N), every component *estimate minus truth*:
δp, δv (navigation frame); φ the attitude error as a small rotation in the
*navigation* frame on the *left*, Ĉ = (I + [φ]×) C, i.e. q̂ = exp(φ) ⊗ q;
δω (body frame); δb (N); δα (N); δβ (N).

**Process model.**  The unmixed outputs u = [ω̇, f] of the compensated
outputs drive the nominal: ω integrates ω̇ (components the array cannot sense,
paper10's ω̇x, follow a random walk), q, v, p integrate ω and f.  Linearised:
δṗ = δv, δv̇ = Ĉ δf − [Ĉf̂]× φ, φ̇ = Ĉ δω, δω̇ = δ(ω̇), with
δ[ω̇, f] = −U G δs + U n: U the unmixing matrix, G = [I, diag(u1·a), diag(u2·a)]
the output sensitivity to (δb, δα, δβ), a the specific force at each sensor.
The navigation block is nilpotent, so Φ = exp(F T) and Q_d = ∫ e^{Fτ} L Q Lᵀ e^{Fᵀτ}
are closed-form polynomials in T (exact for F constant over the interval,
equal to Van Loan's result).

**Centripetal measurement.**  Every covariance interval, the interval mean of
the unmixed quadratic terms (ωᵢωⱼ, those the array observes) is compared with
the mean of ω̂ω̂ᵀ: a measurement of δω (and of the sensor errors) that keeps
the sign of ω by continuity and loses information gracefully as ω → 0.  Its
noise comes from the same samples as the process noise; the cross-covariance
E[e vᵀ] is carried into the update, and so is the difference between the
interval-mean rate it sees and the interval-end rate the state holds
(:func:`gfnav.ekf_kernel._mean_rate_correction`).  ω is reset after every such update.

**Resets.**  At every aiding epoch (and at least every ``reset_interval``) the
whole error state is fed back: p, v, ω subtracted, q ← exp(−φ̂) ⊗ q, the sensor
compensation b̂ −= δb̂, (α̂, β̂) −= (δα̂, δβ̂), and P ← G P Gᵀ with the reset
Jacobian G = I except ∂φ⁺/∂φ = I − ½[φ̂]×.  Between resets the error state
keeps its mean, propagated with Φ.

**Where the work is done.**  Per stretch between resets, this module unmixes
the compensated outputs (one matrix product) and :func:`gfnav.ekf_kernel.
propagate_stretch` (compiled with numba) does the rest sample by sample: the
nominal mechanization with :func:`gfnav.strapdown.mechanize_step` (the open
loop's rules), per interval the discretisation, P in blocks (only the top 12
rows of Φ = [[Φ_nn, Φ_ns], [0, I]] are formed; P_ss gets just the bias random
walk) and the centripetal update; aiding updates and resets stay here.

Sensor biases (and misalignments, ``sensors.misalignment_random_walk``) may follow
a random walk (``sensors.bias_random_walk``); the bias one's
default, 3·10⁻⁴ (m/s²)/√s, is also stabilising noise that keeps the EKF from
over-trusting weakly observable bias/misalignment/attitude combinations.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields
from importlib import resources

import numpy as np

from gfnav.aiding import (
    KIND_CODES,
    AidingSeries,
    Gate,
    NavPoint,
    joseph_update,
    measurement_model,
)
from gfnav.exceptions import InputError
from gfnav.geometry import SensorArray, design_matrix, identifiable_terms
from gfnav.rotation import quat_from_rotvec, quat_multiply, quat_rotate, skew
from gfnav.sensor_model import misaligned_axes, tangent_basis
from gfnav.solvers import restricted_unmixing
from gfnav.state import InitialState, Trajectory

__all__ = [
    "FilterConfig",
    "FilterResult",
    "StateLayout",
    "continuous_error_model",
    "load_filter_config",
    "reset_jacobian",
    "run_filter",
    "sensitivity_blocks",
]

#: Largest memory (bytes) the smoother's stored covariances may take.
SMOOTHER_MEMORY_LIMIT = 4 * 2**30
_TERM_PAIRS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))  # W11, W22, W33, W12, W13, W23


@dataclass(frozen=True)
class FilterConfig:
    """Filter settings, ``<section>_<key>`` of the filter TOML (see gfnav/data/filter_default.toml)."""

    sensors_noise_density: float = 5e-4
    sensors_bias_sigma: float = 0.03
    sensors_misalignment_sigma: float = 1.5e-3
    sensors_bias_random_walk: float = 3e-4
    sensors_misalignment_random_walk: float = 0.0
    sensors_estimate_misalignment: bool = True
    motion_unobserved_angular_accel_psd: float = 0.3
    initial_position_sigma: float = 0.01
    initial_velocity_sigma: float = 0.01
    initial_attitude_sigma: float = 1e-3
    initial_rate_sigma: float = 0.01
    aiding_position_sigma: float = 1.0
    aiding_velocity_sigma: float = 0.1
    aiding_attitude_sigma: float = 0.01
    aiding_zupt_velocity_sigma: float = 0.01
    aiding_zupt_rate_sigma: float = 0.01
    aiding_zero_rate: bool = True
    aiding_zupt_interval: float = 0.1
    aiding_gate_probability: float = 0.9999
    numerics_covariance_interval: float = 0.01
    numerics_reset_interval: float = 1.0
    numerics_centripetal: bool = True

    @classmethod
    def from_dict(cls, data: dict, source: str = "filter") -> FilterConfig:
        """Settings from a parsed TOML document; unknown keys and bad values are InputErrors."""
        names = {f.name: f for f in fields(cls)}
        values = {}
        for section, table in data.items():
            if not isinstance(table, dict):
                raise InputError("expected a [section] table", source=source, where=section)
            for key, value in table.items():
                name = f"{section}_{key}"
                if name not in names:
                    raise InputError("unknown key", source=source, where=f"{section}.{key}")
                kind = bool if isinstance(getattr(cls, name), bool) else float
                if kind is bool:
                    if not isinstance(value, bool):
                        raise InputError("must be true or false", source=source, where=f"{section}.{key}")
                elif (isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value)
                      or value < 0):
                    raise InputError("must be a non-negative finite number", source=source,
                                     where=f"{section}.{key}")
                values[name] = kind(value)
        cfg = cls(**values)
        for name in ("numerics_covariance_interval", "numerics_reset_interval", "aiding_zupt_interval",
                     "sensors_noise_density", "aiding_position_sigma", "aiding_velocity_sigma",
                     "aiding_attitude_sigma", "aiding_zupt_velocity_sigma", "aiding_zupt_rate_sigma",
                     "aiding_gate_probability"):
            if getattr(cfg, name) <= 0:
                section, _, key = name.partition("_")
                raise InputError("must be positive", source=source, where=f"{section}.{key}")
        return cfg


def load_filter_config(path: str | None = None) -> FilterConfig:
    """The shipped defaults, overridden by the filter TOML at ``path`` when given."""
    from gfnav.io import read_toml

    defaults = tomllib.loads(resources.files("gfnav").joinpath("data/filter_default.toml").read_text("utf-8"))
    cfg = FilterConfig.from_dict(defaults, "filter_default.toml")
    if path is None:
        return cfg
    user = FilterConfig.from_dict(read_toml(path), str(path))
    changed = {f.name: getattr(user, f.name) for f in fields(FilterConfig)
               if getattr(user, f.name) != getattr(FilterConfig(), f.name)}
    return FilterConfig(**{**{f.name: getattr(cfg, f.name) for f in fields(FilterConfig)}, **changed})


@dataclass(frozen=True)
class StateLayout:
    """Indices of the error-state blocks for N sensors."""

    n: int

    p = slice(0, 3)
    v = slice(3, 6)
    att = slice(6, 9)
    w = slice(9, 12)

    @property
    def dim(self) -> int:
        return 12 + 3 * self.n

    @property
    def bias(self) -> slice:
        return slice(12, 12 + self.n)

    @property
    def alpha(self) -> slice:
        return slice(12 + self.n, 12 + 2 * self.n)

    @property
    def beta(self) -> slice:
        return slice(12 + 2 * self.n, 12 + 3 * self.n)

    @property
    def sensors(self) -> slice:
        return slice(12, self.dim)

    def names(self, ids: tuple[str, ...]) -> list[str]:
        """Readable names of the error-state components."""
        nav = [f"{b}{c}" for b in ("dp", "dv", "phi", "dw") for c in "xyz"]
        return nav + [f"{i}_{k}" for k in ("bias", "alpha", "beta") for i in ids]


def reset_jacobian(phi: np.ndarray, dim: int) -> np.ndarray:
    """G = ∂e⁺/∂e of the reset that feeds back the estimate: I except the attitude block I − ½[φ̂]×."""
    g = np.eye(dim)
    g[6:9, 6:9] -= 0.5 * skew(phi)
    return g


@dataclass
class FilterResult:
    """Filter output: per-sample best estimate and σ, sensor-error history, innovations, statistics."""

    trajectory: Trajectory
    sigma: np.ndarray  # (T, 9): σ of δp, δv, φ (m, m/s, rad)
    layout: StateLayout
    reset_t: np.ndarray  # (R,) times of the full resets
    sensor_estimates: np.ndarray  # (R, 3N): bias, α, β after each reset
    sensor_sigma: np.ndarray  # (R, 3N)
    innovations: list  # (t, code, dim, nis, accepted, ν (3), standardised ν (3))
    centripetal_nis: np.ndarray  # NIS of every centripetal update
    centripetal_dim: int
    gate_counts: dict
    prior_sensor_cov: np.ndarray
    final_cov: np.ndarray
    epoch_index: np.ndarray  # (K,) sample index of each covariance epoch
    epoch_cov: np.ndarray  # (K, 9, 9) covariance of [δp, δv, φ] at the epochs, matching the output there
    smoother: dict | None = None
    extra: dict = field(default_factory=dict)


def _unmixing(array: SensorArray, axes: np.ndarray, sigma: np.ndarray, observable: np.ndarray) -> np.ndarray:
    """Weighted least-squares unmixing (12, N) over the observable terms for the given axes."""
    return restricted_unmixing(design_matrix(array.positions, axes), sigma, observable)


def _event_schedule(t: np.ndarray, cfg: FilterConfig, aiding: list[AidingSeries], zupts: np.ndarray):
    """Sample indices of covariance epochs and of stretch ends, and the aiding updates per sample."""
    n = len(t)
    h = float(np.median(np.diff(t))) if n > 1 else 1.0
    updates: dict[int, list] = {}
    unused = 0
    for series in aiding:
        idx = np.searchsorted(t, series.t)
        idx = np.clip(idx, 1, n - 1)
        near = np.where(np.abs(series.t - t[idx - 1]) <= np.abs(series.t - t[idx]), idx - 1, idx)
        inside = (series.t >= t[0] - h / 2) & (series.t <= t[-1] + h / 2)
        unused += int(np.sum(~inside))
        for k in np.flatnonzero(inside):
            updates.setdefault(int(near[k]), []).append((series.kind, series.values[k], float(series.sigma[k]),
                                                         float(series.t[k] - t[near[k]])))
    for t0, t1 in zupts:
        times = np.arange(t0, t1 + 1e-12, cfg.aiding_zupt_interval)
        idx = np.unique(np.clip(np.round(np.interp(times, t, np.arange(n))).astype(int), 0, n - 1))
        idx = idx[(t[idx] >= t0 - h / 2) & (t[idx] <= t1 + h / 2)]
        for k in idx:
            lst = updates.setdefault(int(k), [])
            lst.append(("zero_velocity", np.zeros(3), cfg.aiding_zupt_velocity_sigma, 0.0))
            if cfg.aiding_zero_rate:
                lst.append(("zero_rate", np.zeros(3), cfg.aiding_zupt_rate_sigma, 0.0))
    step = max(1, int(round(cfg.numerics_covariance_interval / h)))
    reset = max(step, int(round(cfg.numerics_reset_interval / h)))
    ends = np.union1d(np.arange(reset, n - 1, reset), [k for k in updates if k > 0])
    ends = np.union1d(ends, [n - 1]).astype(int)
    epochs = np.union1d(np.arange(0, n, step), ends).astype(int)
    return epochs, ends, updates, unused


def run_filter(array: SensorArray, t: np.ndarray, y: np.ndarray, init: InitialState, cfg: FilterConfig,
               aiding: list[AidingSeries] = (), zupts: np.ndarray | None = None,
               bias_sigma: np.ndarray | None = None, misalignment_sigma: np.ndarray | None = None,
               smooth: bool = False, progress=None, nominal: SensorArray | None = None) -> FilterResult:
    """Run the closed-loop error-state EKF over outputs y (T, N) at times t (T,) from ``init``.

    ``aiding`` is any list of position/velocity/attitude series; ``zupts`` (K, 2)
    zero-velocity intervals.  ``bias_sigma``/``misalignment_sigma`` (N,) override
    the configuration's priors (e.g. from a calibration file).  With ``smooth``
    the quantities the RTS smoother needs are kept (``result.smoother``).
    ``nominal`` (a calibrated array's nominal layout) fixes which kinematic terms
    are solved for; the misalignment states tilt ``array``'s axes.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    n_s, n = y.shape
    lay = StateLayout(n)
    dim = lay.dim
    zupts = np.zeros((0, 2)) if zupts is None else np.asarray(zupts, dtype=float)
    h_med = float(np.median(np.diff(t)))
    sigma_y = np.full(n, cfg.sensors_noise_density / math.sqrt(h_med))
    layout_ref = array if nominal is None else nominal
    observable = identifiable_terms(design_matrix(layout_ref.positions, layout_ref.axes))
    obs_w = np.flatnonzero(observable[6:12]) + 6
    use_centripetal = cfg.numerics_centripetal and len(obs_w) > 0
    unobs_dw = ~observable[0:3]
    u1, u2 = tangent_basis(array.axes)
    m12 = np.concatenate([design_matrix(array.positions, u1), design_matrix(array.positions, u2)])  # (2N, 12)
    frozen = np.zeros(dim, dtype=bool)
    if not cfg.sensors_estimate_misalignment:
        frozen[lay.alpha] = frozen[lay.beta] = True

    # Prior covariance.
    p_cov = np.zeros((dim, dim))
    idx = np.arange(dim)
    b_sig = np.full(n, cfg.sensors_bias_sigma) if bias_sigma is None else np.asarray(bias_sigma, float)
    m_sig = np.full(n, cfg.sensors_misalignment_sigma) if misalignment_sigma is None else np.asarray(
        misalignment_sigma, float)
    diag = np.concatenate([np.full(3, cfg.initial_position_sigma), np.full(3, cfg.initial_velocity_sigma),
                           np.full(3, cfg.initial_attitude_sigma), np.full(3, cfg.initial_rate_sigma),
                           b_sig, m_sig, m_sig]) ** 2
    p_cov[idx, idx] = diag
    prior_sensor = p_cov[lay.sensors, lay.sensors].copy()
    x = np.zeros(dim)

    # Nominal state.
    pos, vel = np.array(init.position, float), np.array(init.velocity, float)
    q = np.array(init.attitude, float)
    w = np.array(init.angular_rate, float)
    g = np.asarray(init.gravity, float)
    bias_hat = np.zeros(n)
    mis_hat = np.zeros((n, 2))

    epochs, ends, updates, unused = _event_schedule(t, cfg, list(aiding), zupts)
    if smooth and 3 * len(epochs) * dim * dim * 8 > SMOOTHER_MEMORY_LIMIT:
        need = 3 * len(epochs) * dim * dim * 8 / 2**30
        raise InputError(f"--smooth would keep {need:.1f} GiB of covariances ({len(epochs)} epochs); smooth a "
                         "shorter log or raise numerics.covariance_interval")
    gate = Gate(cfg.aiding_gate_probability)
    innovations: list = []
    cnis: list = []
    out_p = np.empty((n_s, 3))
    out_v = np.empty((n_s, 3))
    out_q = np.empty((n_s, 4))
    out_w = np.empty((n_s, 3))
    out_sig = np.empty((n_s, 9))
    reset_t, sens_hist, sens_sig = [], [], []
    store = {"x_post": [], "p_post": [], "x_pred": [], "p_pred": [], "a": [], "nominal": []} if smooth else None
    eye_dim = np.eye(dim)

    def aiding_updates(k: int, f_body: np.ndarray):
        nonlocal x, p_cov
        f_nav = quat_rotate(q, f_body)
        for kind, value, sig, dt in updates.get(k, ()):
            r, hn, rr = measurement_model(kind, value, sig, NavPoint(pos, vel, q, w, f_nav, g, dt))
            hh = np.zeros((len(r), dim))
            hh[:, :12] = hn
            nu = r - hh @ x
            x, p_cov, nis, std, ok = joseph_update(x, p_cov, nu, hh, rr, frozen=frozen, gate=(gate, kind))
            innovations.append((t[k] + dt, KIND_CODES[kind], len(r), nis, ok, nu, std))

    def full_reset(k: int):
        nonlocal x, p_cov, pos, vel, q, w, bias_hat, mis_hat
        g_reset = reset_jacobian(x[lay.att], dim)
        pos, vel, w = pos - x[lay.p], vel - x[lay.v], w - x[lay.w]
        q = quat_multiply(quat_from_rotvec(-x[lay.att]), q)
        bias_hat = bias_hat - x[lay.bias]
        mis_hat = mis_hat - np.column_stack([x[lay.alpha], x[lay.beta]])
        p_cov = g_reset @ p_cov @ g_reset.T
        x = np.zeros(dim)
        reset_t.append(t[k])
        sens_hist.append(np.concatenate([bias_hat, mis_hat[:, 0], mis_hat[:, 1]]))
        sens_sig.append(np.sqrt(np.diag(p_cov)[lay.sensors]))
        return g_reset

    def record_epoch(nominal):
        if store is not None:
            store["x_post"].append(x.copy())
            store["p_post"].append(p_cov.copy())
            store["nominal"].append(nominal)

    # Epoch 0: updates at the first sample, then reset.
    out_p[0], out_v[0], out_q[0], out_w[0] = pos, vel, q, w
    f0_guess = _unmixing(array, array.axes, sigma_y, observable)[3:6] @ y[0]
    aiding_updates(0, f0_guess)
    record_epoch((pos.copy(), vel.copy(), q.copy(), w.copy()))
    g_prev = full_reset(0)
    out_sig[0] = np.sqrt(np.diag(p_cov)[:9])
    epoch_cov = [p_cov[None, :9, :9].copy()]

    starts = np.concatenate([[0], ends[:-1]])
    n_blocks = len(ends)
    from gfnav import ekf_kernel  # numba: compiled (and cached) on first use, not at import

    rw_var = np.concatenate([np.full(n, cfg.sensors_bias_random_walk**2),
                             np.full(2 * n, cfg.sensors_misalignment_random_walk**2)])
    rw_var[frozen[12:]] = 0.0  # states kept at their prior stay there
    m_obs = len(obs_w) if use_centripetal else 0
    gate_threshold = gate.threshold(m_obs) if use_centripetal else np.inf
    active = ~frozen
    pair_a = np.array([_TERM_PAIRS[i - 6][0] for i in obs_w[:m_obs]], dtype=np.int64)
    pair_b = np.array([_TERM_PAIRS[i - 6][1] for i in obs_w[:m_obs]], dtype=np.int64)
    no_store = (np.empty((0, 12, dim)), np.empty((0, dim)), np.empty((0, dim, dim)), np.empty((0, dim)),
                np.empty((0, dim, dim)))
    for bi, (s0, s1) in enumerate(zip(starts, ends)):
        if progress is not None:
            progress(bi, n_blocks)
        if not np.isfinite(x).all() or not np.isfinite(p_cov).all():
            raise InputError(f"the filter diverged before t = {t[s0]:.6g} s; check the initial state (rate, "
                             "attitude) and the filter configuration")
        ep = epochs[(epochs >= s0) & (epochs <= s1)] - s0  # local epochs, ep[0] = 0, ep[-1] = s1 − s0
        n_int = len(ep) - 1
        umix = _unmixing(array, misaligned_axes(array.axes, mis_hat), sigma_y, observable)
        terms = (y[s0:s1 + 1] - bias_hat) @ umix.T
        cov_terms = (umix * sigma_y**2) @ umix.T
        qc = cov_terms[0:6, 0:6] * h_med
        qc[np.flatnonzero(unobs_dw), np.flatnonzero(unobs_dw)] += cfg.motion_unobserved_angular_accel_psd
        obs = obs_w[:m_obs]
        cov_ends = np.empty((n_int, 9, 9))
        nis, accepted = np.zeros(n_int), np.ones(n_int, dtype=bool)
        nominal_ends = np.empty((n_int, 13))
        kept = ((np.empty((n_int, 12, dim)), np.empty((n_int, dim)), np.empty((n_int, dim, dim)),
                 np.empty((n_int, dim)), np.empty((n_int, dim, dim))) if store is not None else no_store)
        ks = slice(s0, s1 + 1)
        status = ekf_kernel.propagate_stretch(
            q, w, vel, pos, x, p_cov, t[ks], terms, ep, g, qc, cov_terms[0:6][:, obs], umix[0:6], m12,
            np.ascontiguousarray(-umix[obs]), cov_terms[np.ix_(obs, obs)], pair_a, pair_b, obs - 6, rw_var, active,
            gate_threshold, out_p[ks], out_v[ks], out_q[ks], out_w[ks], out_sig[ks], cov_ends, nis, accepted,
            nominal_ends, *kept)
        if status != ekf_kernel.OK:
            raise InputError("the filter diverged: innovation covariance not positive definite; check the initial "
                             "state and the filter configuration")
        if m_obs:
            cnis.extend(nis.tolist())
            c_counts = gate.counts.setdefault("centripetal", {"accepted": 0, "rejected": 0})
            c_counts["accepted"] += int(accepted.sum())
            c_counts["rejected"] += int(n_int - accepted.sum())
        if store is not None:
            phi = np.eye(dim)
            for j in range(n_int):
                phi[:12] = kept[0][j]
                store["a"].append(phi @ g_prev)
                g_prev = eye_dim
                store["x_pred"].append(kept[1][j])
                store["p_pred"].append(kept[2][j])
                if j < n_int - 1:
                    store["x_post"].append(kept[3][j])
                    store["p_post"].append(kept[4][j])
                    nm = nominal_ends[j]
                    store["nominal"].append([nm[0:3], nm[3:6], nm[6:10], nm[10:13]])
        epoch_cov.append(cov_ends[:-1])
        aiding_updates(s1, terms[-1, 3:6])
        record_epoch((pos.copy(), vel.copy(), q.copy(), w.copy()))
        g_prev = full_reset(s1)
        out_p[s1], out_v[s1], out_q[s1], out_w[s1] = pos, vel, q, w
        out_sig[s1] = np.sqrt(np.diag(p_cov)[:9])
        epoch_cov.append(p_cov[None, :9, :9].copy())

    traj = Trajectory(t, out_p, out_v, out_q, out_w)
    return FilterResult(traj, out_sig, lay, np.array(reset_t), np.array(sens_hist), np.array(sens_sig),
                        innovations, np.array(cnis), len(obs_w) if use_centripetal else 0, gate.counts,
                        prior_sensor, p_cov, epochs, np.concatenate(epoch_cov), store, {"unused_aiding": unused})


def sensitivity_blocks(rows: np.ndarray, s1: np.ndarray, s2: np.ndarray) -> np.ndarray:
    """∂(rows · y)/∂(b, α, β) = [rows, rows·diag(u1·a), rows·diag(u2·a)] for unmixing rows (k, N)."""
    return np.concatenate((rows, rows * s1, rows * s2), axis=1)


def continuous_error_model(c: np.ndarray, f_body: np.ndarray, bmat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time F (12+3N square) and noise input L (12+3N, 6) of the error state, for reference.

    ``c`` body→navigation matrix, ``f_body`` specific force (m/s²), ``bmat`` (6, 3N) = ∂[ω̇, f]/∂(−δs).
    The filter uses the closed-form discretisation of this model; tests and the per-sample baseline
    of ``experiments/bench_ekf`` use it directly.
    """
    m = bmat.shape[1]
    f = np.zeros((12 + m, 12 + m))
    f[0:3, 3:6] = np.eye(3)
    f[3:6, 6:9] = -skew(c @ f_body)
    f[6:9, 9:12] = c
    f[3:6, 12:] = -c @ bmat[3:6]
    f[9:12, 12:] = -bmat[0:3]
    ell = np.zeros((12 + m, 6))
    ell[3:6, 3:6] = c
    ell[9:12, 0:3] = np.eye(3)
    return f, ell


def nis_band(n: int, dim: int, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided χ² band of the mean of n NIS values with ``dim`` degrees of freedom each."""
    from scipy.special import chdtri

    tail = (1.0 - probability) / 2
    dof = n * dim
    return float(chdtri(dof, 1.0 - tail) / n), float(chdtri(dof, tail) / n)


def observability_report(result: FilterResult, ids: tuple[str, ...]) -> dict:
    """Which sensor-error combinations the data observed: eigen-analysis of P_post in prior-σ units.

    With D the prior σ, the eigenvalues λ of D⁻¹ P_post D⁻¹ are posterior/prior variance ratios
    along orthogonal combinations: √λ < 0.5 observed, 0.5–0.9 weakly observed, > 0.9 kept at the
    prior.  For the weakest directions the dominant components are listed.
    """
    lay = result.layout
    prior_sd = np.sqrt(np.diag(result.prior_sensor_cov))
    post = result.final_cov[lay.sensors, lay.sensors]
    lam, vec = np.linalg.eigh(post / np.outer(prior_sd, prior_sd))
    ratio = np.sqrt(np.clip(lam, 0.0, None))
    names = lay.names(ids)[12:]
    weakest = []
    for i in np.argsort(ratio)[::-1][:5]:
        order = np.argsort(np.abs(vec[:, i]))[::-1][:4]
        weakest.append({"sigma_ratio": float(ratio[i]),
                        "components": {names[c]: round(float(vec[c, i]), 3) for c in order}})
    return {
        "n_states": len(ratio),
        "observed": int(np.sum(ratio < 0.5)),
        "weakly_observed": int(np.sum((ratio >= 0.5) & (ratio <= 0.9))),
        "at_prior": int(np.sum(ratio > 0.9)),
        "sigma_ratios_sorted": [round(float(r), 4) for r in np.sort(ratio)],
        "weakest_directions": weakest,
        "per_state_sigma_ratio": {nm: float(np.sqrt(post[i, i]) / prior_sd[i]) for i, nm in enumerate(names)},
    }


def filter_summary(result: FilterResult, ids: tuple[str, ...]) -> dict:
    """Innovation and NIS statistics, gate counts, final sensor errors with σ, observability."""
    kinds = {code: kind for kind, code in KIND_CODES.items()}
    by_kind: dict = {}
    for _t, code, dim, nis, ok, _nu, std in result.innovations:
        entry = by_kind.setdefault(kinds[code], {"dim": dim, "nis": [], "std": [], "rejected": 0})
        if ok:
            entry["nis"].append(nis)
            entry["std"].append(std)
        else:
            entry["rejected"] += 1
    stats = {}
    for kind, entry in by_kind.items():
        n = len(entry["nis"])
        stats[kind] = {"accepted": n, "rejected": entry["rejected"], "dim": entry["dim"]}
        if n:
            stats[kind].update({
                "mean_nis": float(np.mean(entry["nis"])), "nis_band_95": nis_band(n, entry["dim"]),
                "standardised_innovation_rms": float(np.sqrt(np.mean(np.square(entry["std"])))),
            })
    if len(result.centripetal_nis):
        c = result.gate_counts.get("centripetal", {"accepted": len(result.centripetal_nis), "rejected": 0})
        nis = result.centripetal_nis
        stats["centripetal"] = {"accepted": c["accepted"], "rejected": c["rejected"], "dim": result.centripetal_dim,
                                "mean_nis": float(np.mean(nis)),
                                "nis_band_95": nis_band(len(nis), result.centripetal_dim)}
    n = result.layout.n
    est, sig = result.sensor_estimates[-1], result.sensor_sigma[-1]
    sensors = {sid: {"bias": float(est[k]), "bias_sigma": float(sig[k]), "alpha": float(est[n + k]),
                     "alpha_sigma": float(sig[n + k]), "beta": float(est[2 * n + k]),
                     "beta_sigma": float(sig[2 * n + k])} for k, sid in enumerate(ids)}
    eig = np.linalg.eigvalsh(result.final_cov)
    return {"innovations": stats, "gated_outliers": {k: v["rejected"] for k, v in result.gate_counts.items()},
            "unused_aiding_outside_time_span": result.extra.get("unused_aiding", 0),
            "final_sensor_errors": sensors, "observability": observability_report(result, ids),
            "covariance": {"min_eigenvalue": float(eig[0]), "max_eigenvalue": float(eig[-1])}}
