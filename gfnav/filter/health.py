"""Health of a filtered run: the checks that say when its estimated errors cannot be trusted.

Every filtered run ends with a verdict, ``"ok"``, ``"warning"`` or ``"failed"`` (the worst of its
checks), written to ``summary.json`` as
``{"status", "checks": [{"name", "status", "value", "limit", "message", "t"}]}``.  A check's
``limit`` is the one its status was decided by (a band as ``[low, high]``); ``t`` (s) is the
first time the check was violated, or null.

The rules, each with the reason a *correct* filter passes it (a false alarm per check and
run of about 10⁻³ or less):

* ``nis_<kind>`` — mean NIS of the accepted updates of one aiding kind inside the two-sided
  χ² band of probability ``band_probability`` for the mean of n values of ``dim`` degrees of
  freedom (exact for a consistent filter).  Outside: warning; above ``nis_fail_ratio``·dim
  (σ too small by √3 or more): failed, ``t`` where the mean of five consecutive accepted
  updates first exceeds that.
* ``nis_centripetal`` — the centripetal rate measurement sees thousands of updates, so a plain
  χ² band (width ∝ 1/√n) would fail on any small modelling error of its noise.  Its band is the
  χ² band widened to ``[dim·(1 − tol), dim·(1 + tol)]`` (``centripetal_tolerance``), and every
  window of ``window`` s is checked too, rejected updates included (a gate hides a divergence
  from the accepted mean): a window mean above ``nis_fail_ratio``·dim fails the run.
* ``gated_fraction_<kind>`` — rejected share of the updates after ``settle_time`` s.  A consistent
  filter's gate rejects each update with probability 1 − ``gate_probability``, so the count is
  Binomial: more rejections than that allows at ``band_probability`` (and more than
  ``gated_warning`` of the updates): warning; above ``gated_failure``: failed.
* ``consecutive_gated_<kind>`` — longest run of consecutive rejections: at ``recover_after`` the
  filter recovers (warning), at 3 × ``recover_after`` the recovery did not help (failed).
* ``position_sigma_growth`` — σ of position at a rejected aiding update over its σ at the last
  accepted one: growth without bound while fixes are rejected.  Above ``sigma_growth`` failed.
* ``attitude_sigma`` — largest attitude σ: beyond ``attitude_warning`` rad the small-angle error
  model loses accuracy (warning), beyond ``attitude_failure`` rad it is no longer valid (failed).
* ``faults`` — the sensor faults the outputs showed (:mod:`gfnav.faults`): none ok; every one handled
  (excluded, bias re-estimated, flagged) warning; one not handled failed.  ``value`` is their number.
* ``rate_sign`` — share of covariance intervals after ``settle_time`` in which an observed rate
  product ωᵢωⱼ and the filter's ω̂ᵢω̂ⱼ are both significant (> 3σ of the measurement) and of
  opposite sign: the filter holds a rate of the wrong sign.  Above ``sign_warning`` warning,
  above ``sign_failure`` failed.

Example
-------
>>> import numpy as np
>>> from gfnav.filter.config import load_filter_config
>>> lim = load_filter_config().health_limits()
>>> t = np.arange(1.0, 61.0)
>>> check = nis_check("position", t, np.full(60, 3.0), np.ones(60, bool), 3, lim)
>>> check.status, check.limit[0] < 3.0 < check.limit[1]
('ok', True)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = [
    "AttitudeTally",
    "CentripetalTally",
    "Check",
    "Health",
    "HealthLimits",
    "allowed_rejections",
    "assess",
    "attitude_sigma_check",
    "attitude_tally_check",
    "centripetal_check",
    "centripetal_tally_check",
    "consecutive_gated_check",
    "divergence_check",
    "fault_check",
    "gated_count_check",
    "gated_fraction_check",
    "nis_check",
    "rate_sign_check",
    "rate_sign_tally_check",
    "sigma_growth_check",
    "tallies",
]

_ORDER = {"ok": 0, "warning": 1, "failed": 2}


@dataclass(frozen=True)
class HealthLimits:
    """Limits of the health checks: the ``[health]`` table of the filter TOML and ``aiding.recover_after``
    (:meth:`gfnav.filter.config.FilterConfig.health_limits`)."""

    band_probability: float
    gate_probability: float
    nis_fail_ratio: float
    centripetal_tolerance: float
    window: float
    settle_time: float
    gated_warning: float
    gated_failure: float
    recover_after: int
    sigma_growth: float
    attitude_warning: float
    attitude_failure: float
    sign_warning: float
    sign_failure: float


@dataclass(frozen=True)
class Check:
    """One health check: name, status, measured value, the limit that decided, a message, first time."""

    name: str
    status: str
    value: float | list[float] | None
    limit: float | list[float]
    message: str
    t: float | None = None

    def as_dict(self) -> dict:
        """JSON-ready form."""
        return asdict(self)


@dataclass(frozen=True)
class Health:
    """The verdict of a run: its checks and the worst status."""

    checks: tuple[Check, ...]

    @property
    def status(self) -> str:
        return max((c.status for c in self.checks), key=_ORDER.__getitem__, default="ok")

    def problems(self) -> list[Check]:
        """Checks that did not pass, worst first."""
        return sorted((c for c in self.checks if c.status != "ok"), key=lambda c: -_ORDER[c.status])

    def as_dict(self) -> dict:
        return {"status": self.status, "checks": [c.as_dict() for c in self.checks]}


def _first(t: np.ndarray, mask: np.ndarray) -> float | None:
    return float(t[np.argmax(mask)]) if mask.any() else None


def nis_check(kind: str, t: np.ndarray, nis: np.ndarray, accepted: np.ndarray, dim: int,
              lim: HealthLimits) -> Check:
    """``nis_<kind>``: mean NIS of the accepted updates (times t (M,), s) against the χ² band."""
    name = f"nis_{kind}"
    ok = nis[accepted]
    if len(ok) == 0:
        return Check(name, "failed", None, [0.0, 0.0], f"{kind}: no update was accepted ({len(nis)} rejected): "
                     "check the set-up (gravity vector, initial state, array or --d, calibration)",
                     _first(t, ~accepted))
    from gfnav.filter.kalman import nis_band  # imported on use: the Kalman module loads numba

    band = nis_band(len(ok), dim, lim.band_probability)
    mean = float(np.mean(ok))
    if mean > lim.nis_fail_ratio * dim:
        recent = np.convolve(ok, np.ones(5) / 5)[:len(ok)]  # mean of the last five accepted updates
        return Check(name, "failed", mean, lim.nis_fail_ratio * dim,
                     f"{kind}: mean NIS {mean:.3g} for {dim} degrees of freedom: the estimated errors are far too "
                     "small for these measurements (diverged filter, wrong set-up or faulty aiding)",
                     _first(t[accepted], recent > lim.nis_fail_ratio * dim))
    if not band[0] <= mean <= band[1]:
        side = "above" if mean > band[1] else "below"
        meaning = "σ too small (overconfident)" if side == "above" else "σ too large (conservative)"
        return Check(name, "warning", mean, list(band), f"{kind}: mean NIS {mean:.3g} {side} its "
                     f"{lim.band_probability:.1%} band [{band[0]:.3g}, {band[1]:.3g}]: {meaning}")
    return Check(name, "ok", mean, list(band), f"{kind}: mean NIS {mean:.3g} inside [{band[0]:.3g}, {band[1]:.3g}]")


class CentripetalTally:
    """A run's centripetal updates reduced, chunk by chunk (:meth:`add`), to what ``nis_centripetal``,
    ``gated_fraction_centripetal``, ``rate_sign`` and the summary read: per window of ``lim.window`` s from the
    first update the sum and number of NIS values (rejected ones included), the sum and number of all and of the
    accepted ones, the updates and rejections after ``lim.settle_time`` with the first rejection, and the intervals
    after it whose rate has the wrong sign with the first.  The sums are sequential (``np.add.at``), so every
    chunking of a run gives the same numbers."""

    def __init__(self, lim: HealthLimits):
        self.lim = lim
        self.t0: float | None = None
        self.window_sum, self.window_count = np.zeros(0), np.zeros(0, dtype=np.int64)
        self.total, self.accepted_total = np.zeros(1), np.zeros(1)
        self.n = self.n_accepted = self.late = self.late_rejected = self.wrong_sign = 0
        self.first_late_rejected: float | None = None
        self.first_wrong_sign: float | None = None

    def add(self, t: np.ndarray, nis: np.ndarray, accepted: np.ndarray, measured: np.ndarray,
            predicted: np.ndarray, sigma: np.ndarray) -> CentripetalTally:
        """Add the intervals ending at t (K,) s: NIS (K,), gate decisions (K,), measured and predicted observed
        products (K, m) and the measurement σ (m,) or (K, m)."""
        if not len(t):
            return self
        lim = self.lim
        if self.t0 is None:
            self.t0 = float(t[0])
        which = np.floor((t - self.t0) / lim.window).astype(np.int64)
        if which[-1] >= len(self.window_sum):
            grow = int(which[-1]) + 1 - len(self.window_sum)
            self.window_sum = np.concatenate([self.window_sum, np.zeros(grow)])
            self.window_count = np.concatenate([self.window_count, np.zeros(grow, dtype=np.int64)])
        np.add.at(self.window_sum, which, np.minimum(nis, 1e12))
        np.add.at(self.window_count, which, 1)
        np.add.at(self.total, np.zeros(len(nis), dtype=np.int64), nis)
        ok = nis[accepted]
        np.add.at(self.accepted_total, np.zeros(len(ok), dtype=np.int64), ok)
        self.n, self.n_accepted = self.n + len(nis), self.n_accepted + len(ok)
        late = t >= self.t0 + lim.settle_time
        rejected = late & ~accepted
        wrong = ((np.abs(measured) > 3 * sigma) & (np.abs(predicted) > 3 * sigma)
                 & (np.sign(measured) != np.sign(predicted))).any(axis=1) & late
        self.late += int(late.sum())
        self.late_rejected += int(rejected.sum())
        self.wrong_sign += int(wrong.sum())
        if self.first_late_rejected is None:
            self.first_late_rejected = _first(t, rejected)
        if self.first_wrong_sign is None:
            self.first_wrong_sign = _first(t, wrong)
        return self

    @property
    def mean(self) -> float:
        """Mean NIS of all the updates (rejected ones included)."""
        return float(self.total[0] / self.n) if self.n else math.nan


def centripetal_check(t: np.ndarray, nis: np.ndarray, accepted: np.ndarray, dim: int, lim: HealthLimits) -> Check:
    """``nis_centripetal`` of the updates at times t (K,) s with NIS (K,) and gate decisions (K,)."""
    none = np.zeros((len(t), 0))
    return centripetal_tally_check(CentripetalTally(lim).add(t, nis, accepted, none, none, none), dim)


def centripetal_tally_check(tally: CentripetalTally, dim: int) -> Check:
    """``nis_centripetal``: mean NIS in the widened band, and no window mean (gated included) above the fail ratio."""
    name, lim = "nis_centripetal", tally.lim
    fail = lim.nis_fail_ratio * dim
    means = np.where(tally.window_count > 0, tally.window_sum / np.maximum(tally.window_count, 1), 0.0)
    if (means > fail).any():
        start = tally.t0 + int(np.argmax(means > fail)) * lim.window
        return Check(name, "failed", float(means.max()), fail,
                     f"centripetal rate measurement: mean NIS {means.max():.3g} over {lim.window:g} s windows from "
                     f"t = {start:.6g} s for {dim} degrees of freedom: the rate estimate lost the data (rate sign "
                     "or magnitude wrong, wrong array size --d, a calibration file of other sensors, or a faulty "
                     "sensor)", float(start))
    mean = float(tally.accepted_total[0] / tally.n_accepted) if tally.n_accepted else math.inf
    from gfnav.filter.kalman import nis_band

    chi = nis_band(max(tally.n_accepted, 1), dim, lim.band_probability)
    band = [min(chi[0], dim * (1 - lim.centripetal_tolerance)), max(chi[1], dim * (1 + lim.centripetal_tolerance))]
    if not band[0] <= mean <= band[1]:
        return Check(name, "warning", mean, band, f"centripetal rate measurement: mean NIS {mean:.3g} outside "
                     f"[{band[0]:.3g}, {band[1]:.3g}] for {dim} degrees of freedom: its noise model does not fit")
    return Check(name, "ok", mean, band, f"centripetal: mean NIS {mean:.3g} inside [{band[0]:.3g}, {band[1]:.3g}]")


def allowed_rejections(n: int, rate: float, probability: float) -> int:
    """Most rejections of n updates a consistent filter shows with ``probability``: the gate rejects each with
    ``rate`` = 1 − gate probability, so k ~ Binomial(n, rate); the smallest k with P(K > k) ≤ 1 − probability."""
    if rate <= 0.0 or n == 0:
        return 0
    if rate >= 1.0:
        return n
    log_p, log_q = math.log(rate), math.log1p(-rate)
    cdf, k = 0.0, 0
    while k <= n:
        cdf += math.exp(math.lgamma(n + 1) - math.lgamma(k + 1) - math.lgamma(n - k + 1) + k * log_p
                        + (n - k) * log_q)
        if 1.0 - cdf <= 1.0 - probability:
            return k
        k += 1
    return n


def gated_fraction_check(kind: str, t: np.ndarray, accepted: np.ndarray, lim: HealthLimits) -> Check:
    """``gated_fraction_<kind>`` of the updates at times t (M,) s with gate decisions (M,)."""
    late = t >= t[0] + lim.settle_time if len(t) else np.zeros(0, bool)
    return gated_count_check(kind, int(late.sum()), int(np.sum(~accepted[late])), _first(t[late], ~accepted[late]),
                             lim)


def gated_count_check(kind: str, n: int, rejected: int, first: float | None, lim: HealthLimits) -> Check:
    """``gated_fraction_<kind>``: share of rejected updates after the settling time (``n`` updates, ``rejected``
    of them rejected, the first at ``first`` s)."""
    name = f"gated_fraction_{kind}"
    if not n:
        return Check(name, "ok", 0.0, lim.gated_warning, f"{kind}: no update after the first {lim.settle_time:g} s")
    frac = rejected / n
    msg = f"{kind}: {rejected} of {n} updates rejected by the gate after {lim.settle_time:g} s ({frac:.1%})"
    if frac > lim.gated_failure:
        return Check(name, "failed", frac, lim.gated_failure, msg + ": the filter no longer agrees with this aiding "
                     "(a wrong set-up — gravity vector, initial state, array or --d, calibration — or a diverged "
                     "filter)", first)
    allowed = max(allowed_rejections(n, 1.0 - lim.gate_probability, lim.band_probability), lim.gated_warning * n)
    if rejected > allowed:
        return Check(name, "warning", frac, allowed / n, msg + f", more than the {allowed:g} a consistent filter "
                     "shows: outliers in the aiding, or σ too small", first)
    return Check(name, "ok", frac, allowed / n, msg, first)


def _longest_run(mask: np.ndarray) -> tuple[int, int]:
    """Length and start index of the longest run of True in ``mask``."""
    best, start, run = 0, 0, 0
    for k, flag in enumerate(mask):
        run = run + 1 if flag else 0
        if run > best:
            best, start = run, k - run + 1
    return best, start


def consecutive_gated_check(kind: str, t: np.ndarray, accepted: np.ndarray, lim: HealthLimits) -> Check:
    """``consecutive_gated_<kind>``: longest run of consecutive rejections against the recovery count."""
    name = f"consecutive_gated_{kind}"
    run, start = _longest_run(~accepted)
    at = float(t[start]) if run else None
    if run >= 3 * lim.recover_after:
        return Check(name, "failed", float(run), float(3 * lim.recover_after),
                     f"{kind}: {run} consecutive updates rejected from t = {at:.6g} s; recovery after "
                     f"{lim.recover_after} did not bring the filter back", at)
    if run >= lim.recover_after:
        return Check(name, "warning", float(run), float(lim.recover_after),
                     f"{kind}: {run} consecutive updates rejected from t = {at:.6g} s; the filter recovered from this "
                     "aiding (outliers or a jump in the aiding, or a drifting filter)", at)
    return Check(name, "ok", float(run), float(lim.recover_after), f"{kind}: at most {run} consecutive rejections")


def sigma_growth_check(t_updates: np.ndarray, accepted: np.ndarray, sigma_at_update: np.ndarray,
                       lim: HealthLimits) -> Check:
    """``position_sigma_growth``: position σ at rejected updates over σ at the last accepted one.

    Updates of every aiding kind in time order: times (M,), gate decisions (M,), position σ (M,) in m."""
    name = "position_sigma_growth"
    worst, at, last = 1.0, None, None
    for tk, ok, sig in zip(t_updates, accepted, sigma_at_update):
        if ok:
            last = sig
        elif last is not None and last > 0 and sig / last > worst:
            worst, at = float(sig / last), float(tk)
    if worst > lim.sigma_growth:
        return Check(name, "failed", worst, lim.sigma_growth,
                     f"position σ grew {worst:.3g}× while aiding was rejected (until t = {at:.6g} s): the filter is "
                     "navigating open loop without bound", at)
    return Check(name, "ok", worst, lim.sigma_growth, f"position σ grew at most {worst:.3g}× while aiding was rejected")


class AttitudeTally:
    """The largest attitude σ of a run and the first times it exceeds ``lim``'s warning and failure limits, added
    chunk by chunk (:meth:`add`)."""

    def __init__(self, lim: HealthLimits):
        self.lim, self.worst = lim, -math.inf
        self.first: dict[str, float | None] = {"warning": None, "failed": None}

    def add(self, t: np.ndarray, attitude_sigma: np.ndarray) -> AttitudeTally:
        """Add the samples at t (S,) s with attitude σ (S, 3) rad."""
        if not len(t):
            return self
        per_t = np.max(attitude_sigma, axis=1)
        self.worst = max(self.worst, float(np.max(per_t)))
        for status, limit in (("failed", self.lim.attitude_failure), ("warning", self.lim.attitude_warning)):
            if self.first[status] is None:
                self.first[status] = _first(t, per_t > limit)
        return self


def attitude_sigma_check(t: np.ndarray, attitude_sigma: np.ndarray, lim: HealthLimits) -> Check:
    """``attitude_sigma`` of the samples at t (S,) s with attitude σ (S, 3) rad."""
    return attitude_tally_check(AttitudeTally(lim).add(t, attitude_sigma))


def attitude_tally_check(tally: AttitudeTally) -> Check:
    """``attitude_sigma``: the largest attitude σ (rad) of the run against the linear range."""
    name, lim, worst = "attitude_sigma", tally.lim, tally.worst
    for status, limit in (("failed", lim.attitude_failure), ("warning", lim.attitude_warning)):
        if worst > limit:
            return Check(name, status, worst, limit,
                         f"attitude σ reaches {worst:.3g} rad (from t = {tally.first[status]:.6g} s): beyond "
                         f"{limit:g} rad the small-angle error model is "
                         f"{'not valid' if status == 'failed' else 'poor'}", tally.first[status])
    return Check(name, "ok", worst, lim.attitude_warning, f"attitude σ at most {worst:.3g} rad")


def rate_sign_check(t: np.ndarray, measured: np.ndarray, predicted: np.ndarray, sigma: np.ndarray,
                    lim: HealthLimits) -> Check:
    """``rate_sign`` of the intervals ending at t (K,) s: measured and predicted products (K, m), measurement σ
    (m,) or (K, m)."""
    accepted = np.ones(len(t), dtype=bool)
    return rate_sign_tally_check(CentripetalTally(lim).add(t, np.zeros(len(t)), accepted, measured, predicted, sigma))


def rate_sign_tally_check(tally: CentripetalTally) -> Check:
    """``rate_sign``: share of intervals with significant products of opposite sign."""
    name, lim = "rate_sign", tally.lim
    frac = float(tally.wrong_sign / max(tally.late, 1))
    first = tally.first_wrong_sign
    for status, limit in (("failed", lim.sign_failure), ("warning", lim.sign_warning)):
        if frac > limit:
            return Check(name, status, frac, limit,
                         f"the filter's rate has the wrong sign in {frac:.1%} of the intervals (first at t = "
                         f"{first:.6g} s): a rate component lost its sign near zero rate", first)
    return Check(name, "ok", frac, lim.sign_warning, f"rate sign wrong in {frac:.2%} of the intervals")


def divergence_check(diverged: dict | None) -> Check:
    """``divergence``: the filter's equations stopped holding (S not positive definite, non-finite state)."""
    if diverged is None:
        return Check("divergence", "ok", 0.0, 0.0, "the filter ran to the end of the log")
    return Check("divergence", "failed", diverged["t"], 0.0,
                 f"the filter diverged after t = {diverged['t']:.6g} s ({diverged['reason']}); outputs stop there: "
                 "check the initial state (rate, attitude, gravity), the array (--array, --d) and the calibration",
                 diverged["t"])


def fault_check(faults: list) -> Check:
    """``faults``: the sensor faults (:class:`gfnav.faults.Fault`) of the run, by kind and sensor."""
    if not faults:
        return Check("faults", "ok", 0, 0, "no sensor fault found in the outputs")
    kinds: dict[str, set] = {}
    for f in faults:
        kinds.setdefault(f.kind, set()).add(f.sensor)
    text = "; ".join(f"{kind}: {', '.join(sorted(ids))}" for kind, ids in kinds.items())
    unhandled = [f for f in faults if not f.handled]
    first = min(f.t_detect if f.t_detect is not None else f.t_onset for f in (unhandled or faults))
    if unhandled:
        return Check("faults", "failed", len(faults), 0, f"{len(unhandled)} of {len(faults)} sensor faults not "
                     f"handled ({text})", first)
    return Check("faults", "warning", len(faults), 0, f"{len(faults)} sensor fault(s) found and handled ({text})",
                 first)


def tallies(result, lim: HealthLimits) -> tuple[CentripetalTally, AttitudeTally]:
    """The centripetal and attitude tallies of a whole :class:`gfnav.filter.runner.FilterResult`."""
    log = result.log
    centripetal = CentripetalTally(lim).add(log.centripetal_t, result.centripetal_nis, log.centripetal_accepted,
                                            log.products_measured, log.products_predicted, log.products_sigma)
    return centripetal, AttitudeTally(lim).add(result.trajectory.t, result.sigma[:, 6:9])


def assess(result, lim: HealthLimits, centripetal: CentripetalTally | None = None,
           attitude: AttitudeTally | None = None) -> Health:
    """The verdict of a filter run (:class:`gfnav.filter.runner.FilterResult`) under the limits ``lim``; its
    per-interval and per-sample parts from the tallies when given (a run in chunks), else from ``result``."""
    from gfnav.filter.measurements import KIND_CODES

    if centripetal is None or attitude is None:
        centripetal, attitude = tallies(result, lim)
    names = {code: kind for kind, code in KIND_CODES.items()}
    log = result.log
    checks = [divergence_check(log.diverged), fault_check(log.faults)]
    rows = result.innovations  # rows of gfnav.filter.measurements.INNOVATION_COLUMNS
    t_all, ok_all, codes = rows[:, 0], rows[:, 4] == 1, rows[:, 1].astype(int)
    for code in sorted(set(codes.tolist())):
        sel = codes == code
        kind, dim = names[code], int(rows[int(np.argmax(sel)), 2])
        t, ok = t_all[sel], ok_all[sel]
        checks += [nis_check(kind, t, rows[sel, 3], ok, dim, lim), gated_fraction_check(kind, t, ok, lim),
                   consecutive_gated_check(kind, t, ok, lim)]
    if len(rows):
        order = np.argsort(t_all, kind="stable")
        checks.append(sigma_growth_check(t_all[order], ok_all[order], log.update_sigma_p[order], lim))
    if centripetal.n:
        checks.append(centripetal_tally_check(centripetal, result.centripetal_dim))
        checks.append(gated_count_check("centripetal", centripetal.late, centripetal.late_rejected,
                                        centripetal.first_late_rejected, lim))
        checks.append(rate_sign_tally_check(centripetal))
    checks.append(attitude_tally_check(attitude))
    return Health(tuple(checks))
