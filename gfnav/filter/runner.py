"""Running the closed-loop error-state EKF over a log: :func:`run_filter` and its :class:`FilterResult`.

**Where the work is done.**  The log is cut into stretches between resets (every aiding
epoch ends one, and at most ``numerics.reset_interval`` passes).  Per stretch the
:class:`_Stepper` compensates and unmixes the outputs (:func:`gfnav.filter.model.compensation`,
one matrix product) and the compiled :func:`gfnav.filter.kernel.propagate_stretch` does the
rest sample by sample: nominal mechanization, per covariance interval the discretisation,
P in blocks and the centripetal update.  At the stretch's end the stepper applies the aiding
updates (:func:`gfnav.filter.kalman.joseph_update`) and the **reset**: the whole error state
is fed back (p, v, ω subtracted, q ← exp(−φ̂) ⊗ q, the sensor estimates updated) and
P ← G P Gᵀ (:func:`gfnav.filter.model.reset_jacobian`).

With ``numerics.error_definition = "invariant"`` (the compiled :class:`gfnav.filter.kernel.CompiledPropagator` or
the numpy reference of :mod:`gfnav.filter.reference` with that ``error_definition``) the stepper's prior, aiding
Jacobians and reset are those of the right-invariant errors.

Sensor errors are random constants unless ``sensors.bias_random_walk``,
``sensors.misalignment_random_walk`` or ``sensors.scale_random_walk`` is set.

**Faults** found by :func:`gfnav.faults.screen_outputs` (``screening``) act at stretch ends placed at
their samples: a step moves the sensor's bias estimate by the jump and adds its variance to P (the bias
re-estimated); an excluded sensor's bias follows a random walk of the exclusion's PSD over the stretches
inside the exclusion (its misalignment and scale frozen), its compensation predicts the error as a ramp
from the estimate's change over the previous stretch, and every sample is a covariance epoch, so the filter
takes what that sensor no longer measures from its other states.
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import pickle
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from gfnav.compile_cache import announce_compile
from gfnav.exceptions import InputError
from gfnav.faults import Screening, screen_outputs
from gfnav.filter import kernel
from gfnav.filter.config import FilterConfig
from gfnav.filter.error_state import NAV_DIM, PVA_DIM, ErrorState
from gfnav.filter.kalman import OK, DivergenceError, Gate, joseph_update
from gfnav.filter.measurements import AidingSeries, InnovationLog, NavPoint, measurement_model
from gfnav.filter.model import (
    QUADRATIC_PAIRS,
    compensation,
    estimated_design,
    invariant_correction,
    invariant_reset_jacobian,
    reset_jacobian,
    sensitivity_map,
    standard_covariance,
    standard_error_map,
    term_noise,
    unsensed_leakage,
)
from gfnav.filter.schedule import Schedule, event_schedule
from gfnav.geometry import design_matrix
from gfnav.rotation import quat_from_rotvec, quat_multiply, rotate_components
from gfnav.sensor_model import tangent_basis
from gfnav.solvers import ArraySolver
from gfnav.state import InitialState, Trajectory
from gfnav.validation import sample_interval

__all__ = ["RECOVERY_BLOCK", "SMOOTHER_MEMORY_LIMIT", "FilterLog", "FilterResult", "run_filter", "screen"]

#: The error-state block an aiding kind measures: re-opened when that aiding is rejected too often.
RECOVERY_BLOCK = {"position": "position", "velocity": "velocity", "attitude": "attitude", "zero_velocity": "velocity",
                  "zero_rate": "rate"}
#: Baseline (s) over which an excluded sensor's error slope is taken from its estimates (see _excluded_ramps).
RAMP_BASELINE = 0.1
#: Largest memory (bytes) the smoother's stored covariances may take.
SMOOTHER_MEMORY_LIMIT = 4 * 2**30


@dataclass(frozen=True)
class FilterLog:
    """What the health checks and the summary read besides the innovations: centripetal update times (K,) and gate
    decisions, position σ (m) before each aiding update, recoveries (t, kind, NIS), per interval the measured and
    predicted observed products ωₐω_b (K, m) with the measurement noise σ (K, m), the divergence (t, reason) or
    None, the number of aiding values outside the log's time span (not used), and the sensor faults
    (:class:`gfnav.faults.Fault`) the run handled."""

    centripetal_t: np.ndarray
    centripetal_accepted: np.ndarray
    update_sigma_p: np.ndarray
    recoveries: list
    products_measured: np.ndarray
    products_predicted: np.ndarray
    products_sigma: np.ndarray
    diverged: dict | None
    unused_aiding: int
    faults: list


@dataclass
class FilterResult:
    """Filter output: per-sample best estimate and σ, sensor-error history, innovations, statistics."""

    trajectory: Trajectory
    sigma: np.ndarray  # (T, 9): σ of δp, δv, φ (m, m/s, rad)
    state: ErrorState
    reset_t: np.ndarray  # (R,) times of the full resets
    sensor_estimates: np.ndarray  # (R, N·B): sensor-error estimates after each reset, in state order
    sensor_sigma: np.ndarray  # (R, N·B)
    innovations: np.ndarray  # (U, 11): the aiding updates, rows of measurements.INNOVATION_COLUMNS
    centripetal_nis: np.ndarray  # NIS of every centripetal update
    centripetal_dim: int
    gate_counts: dict
    prior_sensor_cov: np.ndarray
    final_cov: np.ndarray
    epoch_index: np.ndarray  # (K,) sample index of each covariance epoch
    epoch_cov: np.ndarray  # (K, 12, 12) covariance of [δp, δv, φ, δω] at the epochs, matching the output there
    smoother: dict | None
    log: FilterLog


class _Stepper:
    """The filter between stretches: error state x, P, the nominal, the sensor estimates and the logs.

    ``epochs`` the sample indices of the covariance epochs (:mod:`gfnav.filter.schedule`): the per-epoch and
    per-interval logs are allocated for all of them at once and filled stretch by stretch.
    """

    def __init__(self, solver: ArraySolver, h: float, init: InitialState, cfg: FilterConfig, state: ErrorState,
                 prior_sigma: np.ndarray, updates: dict, epochs: np.ndarray, propagator=None,
                 screening: Screening | None = None):
        self.solver, self.cfg, self.state, self.updates = solver, cfg, state, updates
        self.epochs, self.screening = epochs, screening
        self.propagate = kernel.CompiledPropagator(cfg.numerics_error_definition) if propagator is None else propagator
        definition = getattr(self.propagate, "error_definition", "standard")
        if definition != cfg.numerics_error_definition:
            raise ValueError(f"the propagator's error definition {definition!r} is not numerics.error_definition "
                             f"{cfg.numerics_error_definition!r}")
        self.invariant = definition == "invariant"  # the right-invariant errors: x and P hold ξ
        dim = state.dim
        self.h = h
        self.sigma_y = cfg.noise_density(solver.array.ids) / math.sqrt(self.h)
        observable = solver.observable
        self.unobserved_accel = ~observable[0:3]
        obs = np.flatnonzero(observable[6:12]) + 6
        self.obs = obs if cfg.numerics_centripetal else obs[:0]  # the observed quadratic terms used
        self.frozen = np.zeros(dim, dtype=bool)
        for block in cfg.frozen_blocks():
            if state.has(block):
                self.frozen[state.block(block)] = True
        self.frozen_now = self.frozen  # this stretch's (an exclusion freezes more, see _exclusions)
        self.ramp_memory: dict = {}  # exclusion → [(t, its sensor's bias estimate)] at the last stretches' starts
        self.p = np.diag(prior_sigma**2)
        self.prior_sensor = self.p[state.sensors, state.sensors].copy()
        self.x = np.zeros(dim)
        self.nominal = kernel.Nominal(np.array(init.attitude, float), np.array(init.angular_rate, float),
                                      np.array(init.velocity, float), np.array(init.position, float), np.zeros(3))
        self.gravity = np.asarray(init.gravity, float)
        self.origin = self.nominal.p.copy()  # of the invariant errors' positions: the nominal's after the last reset
        if self.invariant:  # the prior of the standard errors in ξ = T⁻¹ e_std
            t_inv = np.eye(dim)
            t_inv[:NAV_DIM, :NAV_DIM] = np.linalg.inv(standard_error_map(self.nominal.v, np.zeros(3)))
            self.p = t_inv @ self.p @ t_inv.T
        self.sensor_hat = np.zeros(state.sensors.stop - NAV_DIM)
        self.accel_axes = np.array(state.accel_axes, dtype=np.int64)
        self.gate = Gate(cfg.aiding_gate_probability)
        self.rw_var = cfg.random_walk_variance(state)
        self.rw_var[self.frozen[NAV_DIM:]] = 0.0  # states kept at their prior stay there
        self.sens_map, self.sens_offsets = sensitivity_map(solver.array), state.offsets()
        self.basis = tangent_basis(solver.array.axes)  # of the nominal axes, which the misalignments tilt
        m = len(self.obs)
        self.threshold = self.gate.threshold(m) if m else np.inf
        self.recover_after = max(int(cfg.aiding_recover_after), 1)
        self.pairs = np.array([(*QUADRATIC_PAIRS[i - 6], i - 6) for i in self.obs], dtype=np.int64).reshape(-1, 3)
        self.obs_cov = np.ix_(self.obs, self.obs)
        unsensed = np.flatnonzero(~observable)  # the terms of unsensed_leakage; its products leak in the kernel
        self.leak_pairs = np.array([QUADRATIC_PAIRS[c - 6] for c in unsensed[unsensed >= 6]],
                                   dtype=np.int64).reshape(-1, 2)
        self.innovations = InnovationLog()
        self.update_sigma_p: list = []  # position σ (m, norm) before each aiding update
        self.streak: dict[str, int] = {}  # updates of each kind rejected by the gate since its last accepted one
        self.recoveries: list = []  # (t, kind, NIS) of every recovery
        self.intervals = 0  # covariance intervals done (global count)
        self.reset_t: list = []  # the current batch's full resets: times, sensor-error estimates and σ after them
        self.sens_hist: list = []
        self.sens_sig: list = []
        self.store = None  # the smoother's quantities of the current batch (begin_batch(…, smooth=True))
        self.post_base = 0  # the epoch of the store's first posterior
        self.no_smoother = kernel.SmootherLog(np.empty((0, NAV_DIM, dim)), np.empty((0, dim)),
                                              np.empty((0, dim, dim)), np.empty((0, dim)), np.empty((0, dim, dim)))
        self.g_prev = np.eye(dim)

    #: What a stretch reads and changes (a snapshot of these restarts the filter at a batch: :meth:`snapshot`) …
    STATE = ("x", "p", "nominal", "sensor_hat", "streak", "ramp_memory", "g_prev", "frozen_now", "intervals",
             "origin")
    #: … and what it only adds to (the run's logs).
    LOGS = ("innovations", "update_sigma_p", "recoveries", "reset_t", "sens_hist", "sens_sig", "gate")

    def snapshot(self) -> dict:
        """A copy of the filter's state (:data:`STATE`) to restart a batch from (:meth:`restore`)."""
        return copy.deepcopy({name: getattr(self, name) for name in self.STATE})

    def restore(self, snapshot: dict) -> None:
        """Restart from a :meth:`snapshot` (a copy of it: the snapshot can be restored again)."""
        for name, value in copy.deepcopy(snapshot).items():
            setattr(self, name, value)

    def begin_batch(self, base: int, t: np.ndarray, y: np.ndarray, smooth: bool = False) -> None:
        """Take the samples base … base + S − 1 (global indices; t (S,) s, y (S, N)) for the stretches that follow,
        which must lie inside them: this batch's per-sample outputs (local index = global − base) and the logs of
        its epochs (local index = global epoch − ``e_base``) and of the intervals between them are allocated here;
        with ``smooth`` the smoother's quantities are kept too (``store``)."""
        self.base, self.t, self.y = base, t, y
        self.reset_t, self.sens_hist, self.sens_sig = [], [], []
        n_s, m = len(t), len(self.obs)
        self.out = kernel.Outputs(np.empty((n_s, 3)), np.empty((n_s, 3)), np.empty((n_s, 4)), np.empty((n_s, 3)),
                                  np.empty((n_s, PVA_DIM)))
        self.e_base = int(np.searchsorted(self.epochs, base))
        n_ep = int(np.searchsorted(self.epochs, base + n_s - 1, side="right")) - self.e_base
        self.epoch_cov = np.empty((n_ep, NAV_DIM, NAV_DIM))
        n_int = max(n_ep - 1, 0)  # per interval: centripetal NIS, gate decision, measured and predicted observed
        self.cnis = np.zeros(n_int)  # products and their noise σ
        self.c_accepted = np.ones(n_int, dtype=bool)
        self.products = (np.empty((n_int, m)), np.empty((n_int, m)), np.empty((n_int, m)))
        self.post_base = self.e_base + (base > 0)  # the epoch of the smoother store's first posterior
        self.store = None  # the last batch's store is freed before the next is allocated
        self.store = self._smoother_store(n_ep - (base > 0), n_ep) if smooth else None

    def _smoother_store(self, n_post: int, n_ep: int) -> dict:
        """The smoother's quantities of a batch of ``n_ep`` epochs, allocated once and filled in place by the
        kernel and :meth:`record_epoch`: per epoch from ``post_base`` (``n_post`` of them: the batch's first epoch
        only in the first batch, later batches start at the previous batch's last epoch) ``x_post`` (·, dim),
        ``p_post`` (·, dim, dim), ``nominal`` (·, 13) = [p, v, q, ω] and ``origin`` (·, 3) of the invariant errors'
        positions there (the stretch's); per interval from each of the batch's epochs to the next ``x_pred``
        (n_ep − 1, dim), ``p_pred`` (n_ep − 1, dim, dim) and ``a`` (n_ep − 1, 12, dim), the transition's first rows
        (its other rows are those of the identity); ``invariant`` whether x and P hold the invariant errors."""
        dim, n_int = self.state.dim, max(n_ep - 1, 0)
        return {"x_post": np.empty((n_post, dim)), "p_post": np.empty((n_post, dim, dim)),
                "nominal": np.empty((n_post, 13)), "origin": np.empty((n_post, 3)), "x_pred": np.empty((n_int, dim)),
                "p_pred": np.empty((n_int, dim, dim)), "a": np.empty((n_int, NAV_DIM, dim)),
                "invariant": self.invariant}

    # ---- at a sample: aiding updates, the reset, the outputs
    def aiding_updates(self, k: int, f_body: np.ndarray) -> None:
        """The aiding updates at sample k, with the body specific force ``f_body`` there."""
        if k not in self.updates:
            return
        nom = self.nominal
        f_nav = rotate_components(nom.q, f_body)  # C f (3,): quat_rotate without its axis moves
        for kind, value, sig, dt in self.updates[k]:
            r, hn, rr = measurement_model(kind, value, sig, NavPoint(nom.p, nom.v, nom.q, nom.w, f_nav, self.gravity,
                                                                     dt))
            if self.invariant:  # over ξ: H_std T
                hn = hn @ standard_error_map(nom.v, nom.p - self.origin)
            hh = np.zeros((len(r), self.state.dim))
            hh[:, :NAV_DIM] = hn
            nu = r - hh @ self.x
            self.update_sigma_p.append(math.sqrt(np.trace(self._reported()[self.state.position, self.state.position])))
            self.x, self.p, nis, std, ok = joseph_update(self.x, self.p, nu, hh, rr, frozen=self.frozen_now,
                                                         gate=(self.gate, kind))
            self.streak[kind] = 0 if ok else self.streak.get(kind, 0) + 1
            if not ok and self.streak[kind] % self.recover_after == 0:
                self._recover(kind, nis, nu, hh, rr, self.t[k - self.base] + dt)
            self.innovations.append(self.t[k - self.base] + dt, kind, nis, ok, nu, std)

    def _recover(self, kind: str, nis: float, nu: np.ndarray, hh: np.ndarray, rr: np.ndarray, t: float) -> None:
        """After ``aiding.recover_after`` consecutive rejections of ``kind``: re-open the block it measures
        (its error scaled by √λ, λ = NIS/dim: P ← D P D, D = I but √λ on the block) and apply the update."""
        block = getattr(self.state, RECOVERY_BLOCK[kind])
        scale = np.ones(self.state.dim)
        scale[block] = math.sqrt(max(nis / len(nu), 1.0))
        self.p = self.p * np.outer(scale, scale)
        self.x, self.p, *_ = joseph_update(self.x, self.p, nu, hh, rr, frozen=self.frozen_now)
        self.recoveries.append((t, kind, nis))

    def record_epoch(self, epoch: int) -> None:
        """Keep x, P and the nominal after the updates and before the reset at the covariance epoch ``epoch`` (for
        the smoother)."""
        if self.store is not None:
            nom, row = self.nominal, epoch - self.post_base
            self.store["x_post"][row] = self.x
            self.store["p_post"][row] = self.p
            self.store["nominal"][row] = np.concatenate([nom.p, nom.v, nom.q, nom.w])
            self.store["origin"][row] = self.origin

    def reset(self, k: int, epoch: int) -> None:
        """Feed the error state back into the nominal and the sensor estimates at sample k, the covariance
        epoch ``epoch``; σ of row k."""
        state, x, nom = self.state, self.x, self.nominal
        if self.invariant:  # X̂ ← exp(−ξ̂) X̂, then the origin moves to the new position
            nom.q[:], nom.v[:], p_rel = invariant_correction(nom.q, nom.v, nom.p - self.origin, x[:PVA_DIM])
            nom.p[:] = self.origin + p_rel
            g_reset = invariant_reset_jacobian(x[:PVA_DIM], p_rel, state.dim)
            self.origin = nom.p.copy()
        else:
            g_reset = reset_jacobian(x[state.attitude], state.dim)
            nom.p[:] = nom.p - x[state.position]
            nom.v[:] = nom.v - x[state.velocity]
            nom.q[:] = quat_multiply(quat_from_rotvec(-x[state.attitude]), nom.q)
        nom.w[:] = nom.w - x[state.rate]
        nom.a[self.accel_axes] -= x[state.angular_accel]
        self.sensor_hat = self.sensor_hat - x[state.sensors]
        self.p = g_reset @ self.p @ g_reset.T
        self.x = np.zeros(state.dim)
        self.reset_t.append(self.t[k - self.base])
        self.sens_hist.append(self.sensor_hat.copy())
        self.sens_sig.append(np.sqrt(np.diag(self.p)[state.sensors]))
        self.g_prev = g_reset
        reported = self._reported()
        self.out.sigma[k - self.base] = np.sqrt(np.diag(reported)[:PVA_DIM])
        self.epoch_cov[epoch - self.e_base] = reported

    def _reported(self) -> np.ndarray:
        """The covariance (12, 12) of the standard errors [δp, δv, φ, δω] of the nominal now: P's navigation block, or
        for the invariant errors T P Tᵀ (:func:`gfnav.filter.model.standard_covariance`)."""
        nom = self.nominal
        return standard_covariance(self.p, nom.v, nom.p - self.origin) if self.invariant else self.p[:NAV_DIM, :NAV_DIM]

    def first_epoch(self) -> None:
        """Sample 0: its output (the initial state), its updates (specific force from the uncompensated
        outputs), then a reset."""
        out, nom = self.out, self.nominal
        out.p[0], out.v[0], out.q[0], out.w[0] = nom.p, nom.v, nom.q, nom.w
        offset, umix = compensation(self.solver, self.state, self.sensor_hat, self.sigma_y)
        self.aiding_updates(0, umix[3:6] @ (self.y[0] - offset))
        self.record_epoch(0)
        self.reset(0, 0)

    # ---- a stretch between resets
    def _jumps(self, k: int) -> None:
        """Re-open the bias of every sensor with a step at sample k: its estimate moves by the jump, P gains
        the jump's variance (after the reset at k)."""
        bias = self.state.offset("bias")
        for jump in (self.screening.jumps if self.screening is not None else ()):
            if jump.sample == k:
                self.sensor_hat[bias - NAV_DIM + jump.sensor] += jump.size
                self.p[bias + jump.sensor, bias + jump.sensor] += jump.variance

    def _excluded_ramps(self, s0: int, s1: int) -> np.ndarray:
        """(S+1, N) the change of each excluded sensor's error over the stretch s0…s1, predicted as a ramp from the
        change of its estimate over the last RAMP_BASELINE s (its error is one: y_stuck − y(t)); zero elsewhere."""
        ramps = np.zeros((s1 - s0 + 1, self.state.n))
        bias = self.state.offset("bias") - NAV_DIM
        for ex in (self.screening.exclusions if self.screening is not None else ()):
            if ex.start <= s0 and s1 <= ex.stop:
                past = self.ramp_memory.setdefault(ex, [])
                past.append((self.t[s0 - self.base], self.sensor_hat[bias + ex.sensor]))
                while past[-1][0] - past[0][0] > RAMP_BASELINE:
                    past.pop(0)
                (t_old, b_old), (t_now, b_now) = past[0], past[-1]
                if t_now - t_old >= 0.5 * RAMP_BASELINE:
                    times = self.t[s0 - self.base:s1 - self.base + 1]
                    ramps[:, ex.sensor] = (b_now - b_old) / (t_now - t_old) * (times - t_now)
        return ramps

    def _exclusions(self, s0: int, s1: int) -> tuple[np.ndarray, np.ndarray]:
        """The random-walk variance rates (dim − 12,) and the frozen mask (dim,) over the stretch s0…s1: the
        configured ones, but for every sensor excluded there its bias follows the exclusion's random walk and its
        other errors (misalignment, scale) are frozen: an output that no longer follows the motion says nothing
        about how it would."""
        exclusions = self.screening.exclusions if self.screening is not None else ()
        inside = [ex for ex in exclusions if ex.start <= s0 and s1 <= ex.stop]
        if not inside:
            return self.rw_var, self.frozen
        rw, frozen, state = self.rw_var.copy(), self.frozen.copy(), self.state
        for ex in inside:
            for block in state.blocks:
                frozen[state.offset(block) + ex.sensor] = block != "bias"
            bias = state.offset("bias") + ex.sensor
            rw[bias - NAV_DIM] = max(rw[bias - NAV_DIM], ex.psd)
            rw[frozen[NAV_DIM:]] = 0.0
        return rw, frozen

    def _stretch_model(self, umix: np.ndarray, leak: np.ndarray, cols: np.ndarray, rw_var: np.ndarray
                       ) -> kernel.StretchModel:
        """The kernel's :class:`~gfnav.filter.kernel.StretchModel` for the unmixing ``umix`` (12, N), the
        leak (12, U) of the unsensed terms ``cols`` (:func:`gfnav.filter.model.unsensed_leakage`), the
        random-walk variance rates ``rw_var`` and the stretch's frozen states."""
        obs = self.obs
        products = cols >= 6
        cov_terms, qc = term_noise(umix, self.sigma_y, self.h, self.unobserved_accel,
                                   self.cfg.motion_unobserved_angular_accel_psd)
        return kernel.StretchModel(
            qc, cov_terms[0:6][:, obs], umix[0:6], self.sens_map, self.sens_offsets,
            np.ascontiguousarray(-umix[obs]), cov_terms[self.obs_cov], self.pairs, rw_var, ~self.frozen_now,
            self.threshold, self.accel_axes, np.ascontiguousarray(leak[:, products]), self.leak_pairs)

    def stretch(self, s0: int, s1: int) -> None:
        """Propagate from sample s0 to s1 (the covariance epochs inside), then update and reset at s1."""
        if not np.isfinite(self.x).all() or not np.isfinite(self.p).all():
            raise DivergenceError("the error state or its covariance is not finite")
        # the stretch's epochs e0 … e1 (searched: a mask over every epoch of 1 h took ≈ 1 ms a stretch), local
        # ep[0] = 0, ep[-1] = s1 − s0; its intervals are e0 … e1 − 1 of the run
        e0, e1 = np.searchsorted(self.epochs, s0), np.searchsorted(self.epochs, s1, side="right") - 1
        ep = self.epochs[e0:e1 + 1] - s0
        n_int = len(ep) - 1
        rw_var, self.frozen_now = self._exclusions(s0, s1)
        design = estimated_design(self.solver, self.state, self.sensor_hat, self.basis)
        offset, umix = compensation(self.solver, self.state, self.sensor_hat, self.sigma_y, design)
        ramps = self._excluded_ramps(s0, s1)
        b, eb = self.base, self.e_base
        terms = (self.y[s0 - b:s1 - b + 1] - offset - ramps) @ umix.T
        cols, leak = unsensed_leakage(self.solver, self.state, self.sensor_hat, umix, design)
        accel = cols < 3
        terms -= leak[:, accel] @ self.nominal.a[cols[accel]]  # the leak of â (the products': in the kernel)
        # P at the interval ends, the last one replaced by the reset's
        measured, predicted, products_sigma = (a[e0 - eb:e1 - eb] for a in self.products)
        log = kernel.IntervalLog(self.epoch_cov[e0 + 1 - eb:e1 + 1 - eb], self.cnis[e0 - eb:e1 - eb],
                                 self.c_accepted[e0 - eb:e1 - eb],
                                 np.empty((n_int, 13)), measured, predicted)
        kept = self.no_smoother if self.store is None else self._smoother_rows(e0, e1)
        ks = slice(s0 - b, s1 - b + 1)
        out = kernel.Outputs(self.out.p[ks], self.out.v[ks], self.out.q[ks], self.out.w[ks], self.out.sigma[ks])
        status = self.propagate(self.nominal, self.x, self.p,
                                kernel.Stretch(self.t[ks], terms, ep, self.gravity, self.origin),
                                self._stretch_model(umix, leak, cols, rw_var), out, log, kept)
        if status != OK:
            raise DivergenceError("centripetal innovation covariance not positive definite")
        self.intervals = e1
        if len(self.obs):
            rows = umix[6 + self.pairs[:, 2]]
            noise = np.sqrt(np.einsum("ij,j,ij->i", rows, self.sigma_y**2, rows))  # per sample
            products_sigma[:] = noise[None, :] / np.sqrt(np.diff(ep))[:, None]
            c_counts = self.gate.counts.setdefault("centripetal", {"accepted": 0, "rejected": 0})
            c_counts["accepted"] += int(log.accepted.sum())
            c_counts["rejected"] += int(n_int - log.accepted.sum())
        if self.store is not None:
            self._keep_for_smoother(kept, log.nominal_end, e0)
        self.aiding_updates(s1, terms[-1, 3:6])
        self.record_epoch(e1)
        self.sensor_hat[self.state.offset("bias") - NAV_DIM:][:self.state.n] += ramps[-1]  # the estimates at s1
        self.reset(s1, e1)
        self._jumps(s1)
        nom = self.nominal
        self.out.p[s1 - b], self.out.v[s1 - b], self.out.q[s1 - b], self.out.w[s1 - b] = nom.p, nom.v, nom.q, nom.w

    def _smoother_rows(self, e0: int, e1: int) -> kernel.SmootherLog:
        """The store's rows of the intervals e0 … e1 − 1 (run's epochs), for the kernel to fill: Φ's top rows, the
        predictions and the posteriors at their ends (the last one replaced after the aiding updates,
        :meth:`record_epoch`)."""
        store, i0, i1 = self.store, e0 - self.e_base, e1 - self.e_base
        return kernel.SmootherLog(store["a"][i0:i1], store["x_pred"][i0:i1], store["p_pred"][i0:i1],
                                  store["x_post"][e0 + 1 - self.post_base:e1 + 1 - self.post_base],
                                  store["p_post"][e0 + 1 - self.post_base:e1 + 1 - self.post_base])

    def _keep_for_smoother(self, kept: kernel.SmootherLog, nominal_end: np.ndarray, e0: int) -> None:
        """Complete what the kernel wrote into the store (:meth:`_smoother_rows` of the stretch from epoch e0): the
        first interval's transition A = Φ G (G the reset before it; the other intervals' G is I), the nominals
        (J, 13) at the epochs inside and their origin (the stretch's)."""
        kept.phi[0] = kept.phi[0] @ self.g_prev
        row = e0 + 1 - self.post_base
        self.store["nominal"][row:row + len(nominal_end) - 1] = nominal_end[:-1]
        self.store["origin"][row:row + len(nominal_end) - 1] = self.origin


def screen(t: np.ndarray, y: np.ndarray, solver: ArraySolver, cfg: FilterConfig) -> Screening:
    """The outputs y (T, N) of ``solver``'s array screened for sensor faults with the configuration's noise, range
    and ``[faults]`` settings (:func:`gfnav.faults.screen_outputs`, given the design columns of the terms the solver
    solves for); nothing found when ``faults.screen`` is false."""
    if not cfg.faults_screen or len(t) < 2:
        return Screening(outputs=np.asarray(y, dtype=float))
    sigma = cfg.noise_density(solver.array.ids) / math.sqrt(sample_interval(t))
    arr = solver.array
    return screen_outputs(t, y, sigma, arr.ids, cfg.faults_false_alarm_rate, cfg.sensors_range, cfg.faults_stuck_window,
                          design_matrix(arr.positions, arr.axes)[:, solver.observable])


@dataclass(frozen=True)
class FilterChunk:
    """The filter's output over the samples ``start`` … ``start`` + S − 1 of a log: the estimate and σ (S, 9) at
    each, the covariance (E, 12, 12) of [δp, δv, φ, δω] at the covariance epochs among them (global sample indices
    ``epoch_index`` (E,)), per covariance interval ending among them (K) its end time, centripetal NIS, gate
    decision, measured and predicted observed products ωₐω_b (K, m) and their noise σ (K, m), and per full reset
    among them (R) its time (s), the sensor-error estimates and their σ after it (R, N·B, in state order)."""

    start: int
    trajectory: Trajectory
    sigma: np.ndarray
    epoch_index: np.ndarray
    epoch_cov: np.ndarray
    centripetal_t: np.ndarray
    centripetal_nis: np.ndarray
    centripetal_accepted: np.ndarray
    products_measured: np.ndarray
    products_predicted: np.ndarray
    products_sigma: np.ndarray
    reset_t: np.ndarray
    sensor_estimates: np.ndarray
    sensor_sigma: np.ndarray


class Checkpoints:
    """A filter run's batches kept for the smoother (:meth:`FilterRun.chunks` with ``keep``): the filter's state
    before each batch and the batch's samples, in ``directory`` (a ``.npz`` and a pickle file per batch, so memory
    does not grow with the log)."""

    def __init__(self, directory: str | os.PathLike):
        self.directory = Path(directory)
        self.batches: list[tuple[int, int, Path]] = []

    def __len__(self) -> int:
        return len(self.batches)

    def add(self, done: int, b_new: int, snapshot: dict, t: np.ndarray, y: np.ndarray) -> None:
        """Keep the batch after sample ``done`` to ``b_new``: the state before it and its samples t (S,), y (S, N)."""
        path = self.directory / f"batch{len(self.batches):06d}"
        np.savez(path.with_suffix(".npz"), t=t, y=y)
        path.with_suffix(".pickle").write_bytes(pickle.dumps(snapshot, protocol=pickle.HIGHEST_PROTOCOL))
        self.batches.append((done, b_new, path))

    def rerun(self, run: FilterRun):
        """Each batch, last first, run again by ``run`` (:meth:`FilterRun.rerun`): (chunk, smoother quantities)."""
        for done, b_new, path in reversed(self.batches):
            with np.load(path.with_suffix(".npz")) as data:
                t, y = data["t"], data["y"]
            snapshot = pickle.loads(path.with_suffix(".pickle").read_bytes())  # written by this run just before
            yield run.rerun(done, b_new, snapshot, t, y)


class FilterRun:
    """The closed-loop error-state EKF run over a log given in chunks (:meth:`chunks`), in memory bounded by the
    chunks' size: per chunk only its samples and its epochs' logs are held.  Arguments as :func:`run_filter`,
    with the log's :class:`Schedule` (from all its sample times) instead of the times, aiding and ZUPTs."""

    def __init__(self, solver: ArraySolver, schedule: Schedule, init: InitialState, cfg: FilterConfig,
                 bias_sigma: np.ndarray | None = None, misalignment_sigma: np.ndarray | None = None,
                 scale_sigma: np.ndarray | None = None, rate_cov: np.ndarray | None = None, propagator=None,
                 screening: Screening | None = None):
        n = solver.array.n
        state = replace(cfg.error_state(n), accel_axes=tuple(int(c) for c in np.flatnonzero(~solver.observable[0:3])))
        prior_sigma = cfg.prior_sigma(state, {"bias": bias_sigma, "misalignment": misalignment_sigma,
                                              "scale": scale_sigma})
        self.schedule, self.screening = schedule, screening
        self.step = _Stepper(solver, schedule.h, init, cfg, state, prior_sigma, schedule.updates, schedule.epochs,
                             propagator, screening)
        if rate_cov is not None:
            self.step.p[state.rate, state.rate] = rate_cov
        self.diverged: dict | None = None
        self.stretches_done = 0
        self.smoother_store: dict | None = None  # a one-batch run's smoother quantities (chunks(…, smooth=True))
        self.last_reset: tuple | None = None  # (t, sensor-error estimates, σ) after the run's last full reset
        self.seconds = 0.0  # time spent filtering (s; reruns for the smoother included)

    def chunks(self, samples, progress=None, smooth: bool = False, keep: Checkpoints | None = None):
        """Run over ``samples``, an iterable of (start, t (S,), y (S, N)) in order covering the log, yielding a
        :class:`FilterChunk` for the samples of every run of whole stretches the input reaches; ``progress(i, n)``
        after stretch i of n.  After a divergence the last chunk ends at the last reset and nothing follows.  With
        ``smooth`` the smoother's quantities of one batch are kept (``smoother_store``: for a log given whole); with
        ``keep`` every batch's samples and the filter's state before it are kept there instead, for
        :func:`gfnav.filter.smoother.smooth_batches`."""
        ends, step = self.schedule.ends, self.step
        done = -1  # the last sample of the last batch (its reset done)
        t_buf, y_buf, first = np.zeros(0), np.zeros((0, step.solver.array.n)), 0
        for _start, t, y in samples:  # consecutive: the start is where the buffer ends
            t_buf = np.concatenate([t_buf, t]) if len(t_buf) else np.asarray(t, dtype=float)
            y_buf = np.concatenate([y_buf, y]) if len(y_buf) else np.asarray(y, dtype=float)
            last = first + len(t_buf) - 1
            reach = ends[(ends > done) & (ends <= last)]
            if not len(reach):
                continue
            b_new = int(reach[-1])
            if keep is not None:
                keep.add(done, b_new, step.snapshot(), t_buf[:b_new - first + 1], y_buf[:b_new - first + 1])
            chunk = self._batch(done, b_new, t_buf[:b_new - first + 1], y_buf[:b_new - first + 1], progress, smooth)
            yield chunk
            if self.diverged is not None:
                return
            t_buf, y_buf, first, done = t_buf[b_new - first:], y_buf[b_new - first:], b_new, b_new

    def rerun(self, done: int, b_new: int, snapshot: dict, t: np.ndarray, y: np.ndarray) -> tuple[FilterChunk, dict]:
        """The batch after sample ``done`` to ``b_new`` run again from ``snapshot`` (:meth:`_Stepper.snapshot`
        taken before it) keeping its smoother's quantities: (its chunk, those quantities).  The run's state and
        logs are left as they were."""
        step = self.step
        now, logs = step.snapshot(), {name: getattr(step, name) for name in step.LOGS}
        counters = self.diverged, self.stretches_done, self.smoother_store, self.seconds, self.last_reset
        step.restore(snapshot)
        for name, value in logs.items():  # what the batch adds to the logs is thrown away
            setattr(step, name, copy.deepcopy(value) if name == "gate" else type(value)())
        try:
            chunk = self._batch(done, b_new, t, y, None, True)
            return chunk, step.store
        finally:
            step.restore(now)
            for name, value in logs.items():
                setattr(step, name, value)
            self.diverged, self.stretches_done, self.smoother_store, self.seconds, self.last_reset = counters

    def result(self, chunks: list[FilterChunk]) -> FilterResult:
        """The run as one :class:`FilterResult`, from all its chunks (none: a result without the per-sample,
        per-interval and per-reset outputs but the last reset's, for a run whose chunks were written and reduced as
        they came)."""
        step, join = self.step, np.concatenate
        if not chunks:
            m, none = len(step.obs), np.zeros((0, 3))
            n_sensors = step.sensor_hat.size
            t_last, est_last, sig_last = ((np.zeros(0), np.zeros((0, n_sensors)), np.zeros((0, n_sensors)))
                                          if self.last_reset is None else (np.array([v]) for v in self.last_reset))
            chunks = [FilterChunk(0, Trajectory(np.zeros(0), none, none, np.zeros((0, 4)), none), np.zeros((0, 9)),
                                  np.zeros(0, dtype=np.int64), np.zeros((0, NAV_DIM, NAV_DIM)), np.zeros(0),
                                  np.zeros(0), np.zeros(0, dtype=bool), *(np.zeros((0, m)) for _ in range(3)),
                                  t_last, est_last, sig_last)]
        return FilterResult(Trajectory.concatenate([c.trajectory for c in chunks]), join([c.sigma for c in chunks]),
                            step.state, *(join([getattr(c, name) for c in chunks]) for name in
                                          ("reset_t", "sensor_estimates", "sensor_sigma")),
                            step.innovations.rows, join([c.centripetal_nis for c in chunks]), len(step.obs),
                            step.gate.counts, step.prior_sensor, step.p, join([c.epoch_index for c in chunks]),
                            join([c.epoch_cov for c in chunks]), self.smoother_store,
                            FilterLog(join([c.centripetal_t for c in chunks]),
                                      join([c.centripetal_accepted for c in chunks]), np.array(step.update_sigma_p),
                                      step.recoveries, *(join([getattr(c, name) for c in chunks]) for name in
                                                         ("products_measured", "products_predicted", "products_sigma")),
                                      self.diverged, self.schedule.unused,
                                      list(self.screening.faults) if self.screening is not None else []))

    def _batch(self, done: int, b_new: int, t: np.ndarray, y: np.ndarray, progress, smooth: bool) -> FilterChunk:
        """The stretches from sample max(done, 0) to b_new (t, y from there), as one :class:`FilterChunk` of the
        samples after ``done`` (from 0 when done is −1)."""
        began = time.perf_counter()
        try:
            return self._stretches(done, b_new, t, y, progress, smooth)
        finally:
            self.seconds += time.perf_counter() - began

    def _stretches(self, done: int, b_new: int, t: np.ndarray, y: np.ndarray, progress, smooth: bool) -> FilterChunk:
        step, ends = self.step, self.schedule.ends
        base = max(done, 0)
        step.begin_batch(base, t, y, smooth)
        compiling = announce_compile(kernel.propagate_stretch, "the filter kernel", kernel.COMPILE_SECONDS) if (
            isinstance(step.propagate, kernel.CompiledPropagator) and self.stretches_done == 0
        ) else contextlib.nullcontext()
        s0, last = base, b_new + 1
        try:
            if done < 0:
                step.first_epoch()
            for s1 in ends[(ends > done) & (ends <= b_new)]:
                with compiling if self.stretches_done == 0 else contextlib.nullcontext():
                    step.stretch(s0, int(s1))
                s0 = int(s1)
                self.stretches_done += 1
                if progress is not None:
                    progress(self.stretches_done, len(ends))
        except DivergenceError as exc:  # keep what is valid, up to the last reset, for diagnosis (health: failed)
            last = int(s0) + 1 if done >= 0 or step.reset_t else 1
            self.diverged = {"t": float(t[last - 1 - base]), "reason": str(exc)}
            step.store = None
        self.smoother_store = step.store
        n_sensors = step.sensor_hat.size
        resets = (np.array(step.reset_t), np.reshape(step.sens_hist, (-1, n_sensors)),
                  np.reshape(step.sens_sig, (-1, n_sensors)))
        if len(resets[0]):
            self.last_reset = tuple(r[-1] for r in resets)
        lo = base if done < 0 else base + 1
        out, ks = step.out, slice(lo - base, last - base)
        epochs = self.schedule.epochs
        e_lo = step.e_base if done < 0 else step.e_base + 1
        e_hi = int(np.searchsorted(epochs, last - 1, side="right"))
        n_int = max(min(step.intervals, step.e_base + len(step.cnis)) - step.e_base, 0) if len(step.obs) else 0
        ints = slice(0, n_int)
        return FilterChunk(lo, Trajectory(t[ks], out.p[ks], out.v[ks], out.q[ks], out.w[ks]), out.sigma[ks],
                           epochs[e_lo:e_hi], step.epoch_cov[e_lo - step.e_base:e_hi - step.e_base],
                           t[epochs[step.e_base + 1:step.e_base + 1 + n_int] - base], step.cnis[ints],
                           step.c_accepted[ints], *(a[ints] for a in step.products), *resets)

def run_filter(solver: ArraySolver, t: np.ndarray, y: np.ndarray, init: InitialState, cfg: FilterConfig,
               aiding: list[AidingSeries] = (), zupts: np.ndarray | None = None,
               bias_sigma: np.ndarray | None = None, misalignment_sigma: np.ndarray | None = None,
               scale_sigma: np.ndarray | None = None, smooth: bool = False, progress=None,
               rate_cov: np.ndarray | None = None, propagator=None, screening: Screening | None = None
               ) -> FilterResult:
    """Run the closed-loop error-state EKF over outputs y (T, N) at times t (T,) from ``init``.

    ``solver`` is the open loop's :class:`~gfnav.solvers.ArraySolver`: its array (possibly
    calibrated; the misalignment states tilt its axes) and the observable terms of its nominal
    layout.  ``aiding`` is any list of position/velocity/attitude series; ``zupts`` (K, 2)
    zero-velocity intervals.  ``bias_sigma``/``misalignment_sigma``/``scale_sigma`` (N,) override
    the configuration's priors (e.g. from a calibration file; ``scale_sigma`` only where the
    configuration estimates the scale factors, ``sensors.scale_sigma`` > 0).  With ``smooth`` the quantities the
    RTS smoother needs are kept (``result.smoother``).  ``progress(i, n)`` is called after stretch i of n.
    ``init.angular_rate`` must be known (else see :mod:`gfnav.filter.initial_rate`); ``rate_cov``
    (3, 3) rad²/s² is its prior covariance (default ``initial.rate_sigma``² I).  ``propagator`` replaces
    the compiled :class:`gfnav.filter.kernel.CompiledPropagator` (same call), e.g. by the plain numpy reference or
    the truth-linearised oracle of :mod:`gfnav.filter.reference`; its ``error_definition`` (``"standard"`` if it has
    none) must be ``numerics.error_definition``.  ``screening`` (:func:`gfnav.faults.screen_outputs`
    of ``y``) gives the sensor faults to handle; ``y`` should then be its ``outputs`` (spikes replaced).
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    schedule = event_schedule(t, cfg, aiding, zupts, screening)
    run = FilterRun(solver, schedule, init, cfg, bias_sigma, misalignment_sigma, scale_sigma, rate_cov, propagator,
                    screening)
    dim = run.step.state.dim
    per_epoch = (2 * dim + NAV_DIM) * dim * 8  # the smoother store: P and P⁻, and the navigation rows of A
    if smooth and len(schedule.epochs) * per_epoch > SMOOTHER_MEMORY_LIMIT:
        need = len(schedule.epochs) * per_epoch / 2**30
        raise InputError(f"--smooth would keep {need:.1f} GiB of covariances ({len(schedule.epochs)} epochs); smooth "
                         "a shorter log or raise numerics.covariance_interval")
    chunks = list(run.chunks([(0, t, y)], progress, smooth))
    return run.result(chunks)
