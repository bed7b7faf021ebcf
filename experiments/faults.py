"""Experiment ``faults``: single-sensor faults found, named and handled by the screening and the EKF (issue 10).

Scenario: the EKF experiment's 60 s manoeuvre (:mod:`gfnav.experiments.manoeuvres`, NED, 1 kHz, 1 Hz position
fixes σ 1 m) for ``paper10`` (d = 0.1 m) and ``triad12``; per run sensor errors drawn from the shipped filter's
priors (bias, misalignment, scale) with its noise density, so the filter is told the truth.  Per array and fault
kind, ``runs`` runs each put one fault into one sensor drawn at random at a time drawn in [15, 45] s:

* ``step`` — the output jumps by ± 0.5 m/s²;
* ``stuck`` — the output holds its last value;
* ``spike`` — ten isolated outliers of ± 20σ in random sensors at random times (a fault each);
* ``saturation`` — the array's range is the 99th percentile of every |y| after the onset: each sensor that
  reaches it is clipped there (one fault per such sensor, from its first sample at the range, which may come
  before the onset), and the filter is told the range (``sensors.range``).

Every fault run has a fault-free twin (the same sensor errors, noise and fixes): the twins are the fault-free
runs (false alarms: any fault reported) and the reference of the fault's cost, the ratio of position RMSE from the
onset to the end, and of the ANEES there (the σ stay honest when the faulty run's ANEES is the twin's).

Reported per array and kind (``results.json`` → ``arrays`` → name → kind): detection rate (the right kind found
within 2 s of the onset), isolation rate (and the right sensor), median and worst detection delay, false alarms
(other faults reported), RMSE and ANEES ratios against the twins, health, the runs not survived (RMSE after the
fault above 2× the twin's or an ANEES above 2× the twin's) and of those the silent ones (health not failed); per
array the false-alarm rate of the twins.  Figures ``faults_<array>.png``.  ``fast``: 2 runs per kind and array of
20 s (faults in [8, 12] s).  Run k of a kind draws from ``run_rng(SEED, kind's index, k)``
(:mod:`gfnav.experiments.campaign`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from gfnav.experiments.campaign import IN_PROCESS, Campaign, run_rng
from gfnav.experiments.ekf_vs_openloop import block_nees, position_fixes, rms_norm
from gfnav.experiments.manoeuvres import GRAVITY, MANOEUVRE, START
from gfnav.faults import FAULT_KINDS, Fault, inject_fault
from gfnav.filter.config import FilterConfig, load_filter_config
from gfnav.filter.health import assess
from gfnav.filter.report import navigation_errors
from gfnav.filter.runner import run_filter, screen
from gfnav.geometry import SensorArray, builtin_array
from gfnav.io import write_json
from gfnav.progress import step
from gfnav.sensor_model import SensorErrors
from gfnav.simulation import simulate_outputs, simulate_truth
from gfnav.solvers import ArraySolver
from gfnav.state import InitialState, Kinematics

RATE = 1000.0
ARRAYS = (("paper10", 0.1), ("triad12", 0.1))
STEP_SIZE, SPIKE_SIGMAS, SPIKES_PER_RUN, DETECT_WITHIN = 0.5, 20.0, 10, 2.0
#: The campaign's seed: run k of the i-th kind of FAULT_KINDS draws from ``run_rng(SEED, i, k)`` (every array).
SEED = 20261221


@dataclass(frozen=True)
class Setup:
    """Sizes of one variant: runs per kind and array, run length (s), the window of fault onsets (s)."""

    runs: int
    duration: float
    onsets: tuple[float, float]


@dataclass(frozen=True)
class RunContext:
    """What every run of one array and fault kind shares."""

    arr: SensorArray
    kind: str
    truth: Kinematics
    init: InitialState
    cfg: FilterConfig
    setup: Setup


def _draw_errors(n: int, cfg, rng: np.random.Generator) -> SensorErrors:
    """Sensor errors from the filter's priors (told the truth)."""
    return SensorErrors.none(n).with_values(bias=rng.normal(0, cfg.sensors_bias_sigma, n),
                                            misalignment=rng.normal(0, cfg.sensors_misalignment_sigma, (n, 2)),
                                            scale=rng.normal(0, cfg.sensors_scale_sigma, n),
                                            noise_density=np.full(n, cfg.sensors_noise_density))


def _faults(kind: str, arr, t: np.ndarray, y: np.ndarray, sigma: float, setup: Setup,
            rng: np.random.Generator) -> list[Fault]:
    """The faults of one run of ``kind``."""
    lo, hi = setup.onsets
    if kind == "spike":
        return [Fault(arr.ids[rng.integers(arr.n)], "spike", float(np.round(rng.uniform(lo, hi) * RATE) / RATE),
                      size=float(rng.choice([-1.0, 1.0]) * SPIKE_SIGMAS * sigma)) for _ in range(SPIKES_PER_RUN)]
    k, onset = int(rng.integers(arr.n)), float(np.round(rng.uniform(lo, hi) * RATE) / RATE)
    if kind == "saturation":  # every sensor that reaches the range, from its first clipped sample
        size = float(np.percentile(np.abs(y[t >= onset]), 99))
        return [Fault(arr.ids[j], kind, float(t[np.argmax(np.abs(y[:, j]) >= size)]), size=size)
                for j in range(arr.n) if np.any(np.abs(y[:, j]) >= size)]
    size = float(rng.choice([-1.0, 1.0]) * STEP_SIZE) if kind == "step" else 0.0
    return [Fault(arr.ids[k], kind, onset, size=size)]


def _navigate(arr, truth, y, init, cfg, fixes, onset: float) -> dict:
    """Screen, filter and score one log from ``onset`` (s) to the end."""
    sc = screen(truth.t, y, ArraySolver(arr), cfg)
    res = run_filter(ArraySolver(arr), truth.t, sc.outputs, init, cfg, [fixes], screening=sc)
    n = len(res.trajectory.t)
    err = navigation_errors(res.trajectory, truth.slice(0, n))
    after = truth.t[:n] >= onset
    ek = res.epoch_index
    nees = block_nees(err[ek], res.epoch_cov)[:, :3]
    return {"faults": sc.faults, "health": assess(res, cfg.health_limits()).status,
            "rmse_after": float(rms_norm(err[after, 0:3])) if after.any() else float("nan"),
            "nees_after": nees[truth.t[ek] >= onset].mean(axis=0) if after.any() else np.full(3, np.nan),
            "complete": n == len(truth.t)}


def _score(kind: str, injected: list[Fault], found: list[Fault]) -> dict:
    """Detection, isolation and delay of each injected fault; the faults reported beyond them."""
    rows, used = [], set()
    for f in injected:
        hit = [g for g in found if g.kind == kind and g.t_detect is not None
               and f.t_onset - 1e-3 <= g.t_detect <= f.t_onset + DETECT_WITHIN]
        right = [g for g in hit if g.sensor == f.sensor]
        used.update(id(g) for g in hit)
        rows.append({"detected": bool(hit), "isolated": bool(right),
                     "delay_s": float(min(g.t_detect for g in right) - f.t_onset) if right else None})
    other = [g for g in found if id(g) not in used and not (kind == "saturation" and g.kind == "saturation")]
    return {"faults": rows, "other_faults": len(other)}


def _run_task(ctx: RunContext, k: int) -> dict:
    """Run ``k`` of one array and kind (a Dask task)."""
    rng = run_rng(SEED, FAULT_KINDS.index(ctx.kind), k)
    return _one_run(ctx.arr, ctx.kind, ctx.truth, ctx.init, ctx.cfg, ctx.setup, rng)


def _one_run(arr, kind: str, truth, init, cfg, setup: Setup, rng: np.random.Generator) -> dict:
    errs = _draw_errors(arr.n, cfg, rng)
    y, _ = simulate_outputs(arr, errs, truth, RATE, rng)
    fixes = position_fixes(truth, rng, setup.duration)
    sigma = cfg.sensors_noise_density * np.sqrt(RATE)
    injected = _faults(kind, arr, truth.t, y, sigma, setup, rng)
    faulty = y
    for f in injected:
        faulty = inject_fault(truth.t, faulty, f, arr.ids)
    onset = min(f.t_onset for f in injected)
    run_cfg = replace(cfg, sensors_range=injected[0].size) if kind == "saturation" else cfg
    with_fault = _navigate(arr, truth, faulty, init, run_cfg, fixes, onset)
    twin = _navigate(arr, truth, y, init, cfg, fixes, onset)
    return {"score": _score(kind, injected, with_fault["faults"]), "fault": with_fault, "twin": twin}


def _summary(runs: list[dict]) -> dict:
    """The figures of one array and kind."""
    faults = [f for r in runs for f in r["score"]["faults"]]
    delays = [f["delay_s"] for f in faults if f["delay_s"] is not None]
    ratio = np.array([r["fault"]["rmse_after"] / r["twin"]["rmse_after"] for r in runs])
    mean_square = {side: np.mean([r[side]["rmse_after"] ** 2 for r in runs]) for side in ("fault", "twin")}
    anees = np.array([r["fault"]["nees_after"] for r in runs])
    anees_twin = np.array([r["twin"]["nees_after"] for r in runs])
    health = [r["fault"]["health"] for r in runs]
    worse = (ratio > 2.0) | np.any(anees > 2.0 * anees_twin, axis=1)  # a fault the filter did not survive
    return {
        "runs": len(runs), "faults": len(faults),
        "detection_rate": float(np.mean([f["detected"] for f in faults])),
        "isolation_rate": float(np.mean([f["isolated"] for f in faults])),
        "delay_s": {"median": float(np.median(delays)) if delays else None,
                    "max": float(np.max(delays)) if delays else None},
        "runs_with_other_faults": int(sum(r["score"]["other_faults"] > 0 for r in runs)),
        "rmse_after_ratio_to_twin": {"median": float(np.median(ratio)), "max": float(np.max(ratio)),
                                     "rms_ratio": float(np.sqrt(mean_square["fault"] / mean_square["twin"]))},
        "anees_after": {"faulty": anees.mean(axis=0).tolist(), "twin": anees_twin.mean(axis=0).tolist(),
                        "blocks": ["position", "velocity", "attitude"]},
        "health": {s: health.count(s) for s in ("ok", "warning", "failed")},
        "runs_not_survived": int(worse.sum()),
        "silent_failures": int(sum(w and h != "failed" for w, h in zip(worse, health))),
        "complete_runs": int(sum(r["fault"]["complete"] for r in runs)),
    }


def run(out_dir: Path, fast: bool = False, campaign: Campaign = IN_PROCESS) -> dict:
    """Run the campaign for every array of ARRAYS and kind of FAULT_KINDS (its runs as the ``campaign``'s tasks);
    writes results.json and figures."""
    setup = Setup(2, 20.0, (8.0, 12.0)) if fast else Setup(50, 60.0, (15.0, 45.0))
    setup = replace(setup, runs=campaign.size(setup.runs))
    start = time.monotonic()
    truth = simulate_truth(MANOEUVRE, START, setup.duration, RATE)
    init = truth.initial_state(GRAVITY)
    cfg = load_filter_config()
    res: dict = {"setup": {"runs_per_kind": setup.runs, "duration_s": setup.duration, "onsets_s": setup.onsets,
                           "arrays": [f"{name} d={d:g} m" for name, d in ARRAYS], "sample_rate_hz": RATE,
                           "step_m_s2": STEP_SIZE, "spike_sigmas": SPIKE_SIGMAS, "spikes_per_run": SPIKES_PER_RUN,
                           "detect_within_s": DETECT_WITHIN, "false_alarm_rate_per_h": cfg.faults_false_alarm_rate,
                           "fix_rate_hz": 1.0},
                 "arrays": {}}
    out_dir = Path(out_dir)
    contexts = {f"{name}-{kind}": RunContext(builtin_array(name, d), kind, truth, init, cfg, setup)
                for name, d in ARRAYS for kind in FAULT_KINDS}
    step(f"faults: {setup.runs} runs of each of {len(contexts)} arrays and kinds")
    runs_of = dict(campaign.map_groups(_run_task, contexts, setup.runs, "run"))
    for name, _d in ARRAYS:
        by_kind, twins = {}, []
        for kind in FAULT_KINDS:
            runs = runs_of[f"{name}-{kind}"]
            by_kind[kind] = _summary(runs)
            twins += [r["twin"] for r in runs]
            s = by_kind[kind]
            step(f"{name} {kind}: detected {s['detection_rate']:.0%}, isolated {s['isolation_rate']:.0%}, delay "
                 f"median {s['delay_s']['median']:.3g} s, RMSE after/twin median "
                 f"{s['rmse_after_ratio_to_twin']['median']:.2f}, "
                 f"ANEES after {np.round(s['anees_after']['faulty'], 2).tolist()} (twin "
                 f"{np.round(s['anees_after']['twin'], 2).tolist()}), health "
                 + ", ".join(f"{status} {count}" for status, count in s["health"].items()))
        alarms = sum(bool(r["faults"]) for r in twins)
        res["arrays"][name] = {"kinds": by_kind, "fault_free_runs": len(twins), "fault_free_runs_with_alarm": alarms,
                               "false_alarm_fraction": alarms / len(twins),
                               "false_alarms": [{"kind": f.kind, "sensor": f.sensor, "t_onset": f.t_onset,
                                                 "size": f.size} for r in twins for f in r["faults"]],
                               "fault_free_health": {s: sum(r["health"] == s for r in twins)
                                                     for s in ("ok", "warning", "failed")}}
        step(f"{name}: false alarms in {alarms} of {len(twins)} fault-free runs")
    res["run_time_s"] = time.monotonic() - start
    _figure(out_dir, res)
    write_json(out_dir / "results.json", res)
    step(f"faults: results.json and figures ({res['run_time_s']:.0f} s)")
    return res


def _figure(out_dir: Path, res: dict) -> None:
    """Per array: detection and isolation rates, and the RMSE and ANEES ratios against the twins, by kind."""
    from gfnav.plots import COLORS, UNITS, figure_legend, new_figure, save_figure

    for name, entry in res["arrays"].items():
        kinds = list(entry["kinds"])
        x = np.arange(len(kinds))
        fig, axes = new_figure(1, 2, (13.0, 4.6), f"Single-sensor faults, {name}: {res['setup']['runs_per_kind']} "
                               f"runs per kind, false alarms in {entry['fault_free_runs_with_alarm']} of "
                               f"{entry['fault_free_runs']} fault-free runs")
        ax, ratio = axes[0]
        for off, key, label, color in ((-0.2, "detection_rate", f"detected within {DETECT_WITHIN:g} s", "EKF"),
                                       (0.2, "isolation_rate", "isolated to the right sensor", "smoother")):
            ax.bar(x + off, [100 * entry["kinds"][k][key] for k in kinds], 0.4, color=COLORS[color], label=label)
        ax.axhline(95, color=COLORS["reference"], ls="--", lw=0.8, label="95 % (issue 10)")
        ax.set(title="detection and isolation", xlabel="fault kind", ylabel="share of faults [%]", ylim=(0, 105))
        ax.set_xticks(x, kinds)
        for off, key, label, color in ((-0.2, "rmse", "position RMSE after the fault / twin (median)", "EKF"),
                                       (0.2, "anees", "position ANEES after the fault / twin", "sigma")):
            values = ([entry["kinds"][k]["rmse_after_ratio_to_twin"]["median"] for k in kinds] if key == "rmse" else
                      [entry["kinds"][k]["anees_after"]["faulty"][0] / entry["kinds"][k]["anees_after"]["twin"][0]
                       for k in kinds])
            ratio.bar(x + off, values, 0.4, color=COLORS[color], label=label)
        ratio.axhline(2, color=COLORS["reference"], ls="--", lw=0.8, label="2 (issue 10's RMSE limit)")
        ratio.axhline(1, color=COLORS["sensors"], lw=0.8)
        ratio.set_yscale("log")  # ratios near 1 and an occasional large ANEES ratio on one readable axis
        ratio.set(title="cost against the fault-free twin runs (log scale)", xlabel="fault kind",
                  ylabel=UNITS["ratio"].axis("faulty / fault-free"))
        ratio.set_xticks(x, kinds)
        figure_legend(fig, ncols=3)
        save_figure(fig, out_dir / f"faults_{name}.png")
