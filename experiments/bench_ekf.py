"""Benchmark of the aided EKF: 1 h of 1 kHz ``paper10`` data with 1 Hz position fixes, on one core.

``python -m gfnav.experiments.bench_ekf [--minutes 60] [--repeats 3] [--baseline-seconds 60]
[--covariance-interval S] [--filter FILE] [--out DIR] [--block-costs]``

Prints samples/s of the whole filter (nominal propagation, covariance every
``covariance_interval``, centripetal and position updates, resets, per-sample
outputs) as the median of the repeats, and a baseline that propagates the
same error-state covariance with filterpy's ``KalmanFilter.predict`` at
every sample (and updates with ``KalmanFilter.update``), run on a shorter
slice of the same data in the same process and extrapolated by samples/s.
The difference in results (final σ of the two on the slice) is printed.
BLAS threads are limited to one before numpy is imported.

``--block-costs`` instead times the filter with each set of per-sensor blocks the configuration can switch
(:data:`BLOCK_SETS`), the repeats interleaved, and prints samples/s and the time against the default set.
The bias and misalignment blocks cannot be removed by configuration (``sensors.estimate_misalignment = false``
keeps the misalignment states as consider states, ``bias_sigma = 0`` keeps the bias states with a zero prior);
only the scale block can (``sensors.scale_sigma = 0``).
"""

from __future__ import annotations

from gfnav.blas import one_thread_by_default

one_thread_by_default()  # before numpy is imported: one core

import argparse  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from gfnav.experiments.manoeuvres import GRAVITY, MANOEUVRE, START  # noqa: E402
from gfnav.filter.config import load_filter_config  # noqa: E402
from gfnav.filter.error_state import NAV_BLOCKS, NAV_DIM  # noqa: E402
from gfnav.filter.measurements import AidingSeries  # noqa: E402
from gfnav.filter.model import (  # noqa: E402
    QUADRATIC_PAIRS,
    centripetal_jacobian,
    continuous_error_model,
    sensitivity_blocks,
    sensitivity_map,
    sensor_sensitivity,
)
from gfnav.filter.runner import run_filter  # noqa: E402
from gfnav.geometry import builtin_array, design_matrix, identifiable_terms  # noqa: E402
from gfnav.rotation import quat_to_matrix  # noqa: E402
from gfnav.sensor_model import SensorErrors  # noqa: E402
from gfnav.simulation import simulate  # noqa: E402
from gfnav.solvers import ArraySolver  # noqa: E402

RATE = 1000.0
#: Block sets of ``--block-costs``: (label, filter settings changed from the loaded configuration).
BLOCK_SETS = (
    ("bias + misalignment + scale (default)", {}),
    ("bias + misalignment", {"sensors_scale_sigma": 0.0}),
    ("bias + misalignment as consider states", {"sensors_scale_sigma": 0.0, "sensors_estimate_misalignment": False}),
)


def make_data(minutes: float, rng: np.random.Generator):
    """Simulated 1 kHz paper10 log of the experiment's manoeuvre, in 60 s chunks (continuous truth)."""
    arr = builtin_array("paper10", 0.1)
    n = arr.n
    errs = SensorErrors.none(n).with_values(bias=rng.normal(0, 0.03, n), misalignment=rng.normal(0, 1.5e-3, (n, 2)),
                                            noise_density=np.full(n, 5e-4))
    t_parts, y_parts, p_parts = [], [], []
    start, first = START, None
    for c in range(int(np.ceil(minutes))):
        sim = simulate(arr, errs, MANOEUVRE, start, min(60.0, minutes * 60 - 60 * c), RATE, rng)
        skip = 0 if c == 0 else 1
        t_parts.append(sim.truth.t[skip:])
        y_parts.append(sim.outputs[skip:])
        p_parts.append(sim.truth.position[skip:])
        first = first or sim.init
        start = sim.truth.initial_state(GRAVITY, len(sim.truth.t) - 1)
    t, y, pos = np.concatenate(t_parts), np.concatenate(y_parts), np.concatenate(p_parts)
    tf = np.arange(1.0, t[-1] + 1e-9, 1.0)
    idx = np.round(tf * RATE).astype(int)
    fixes = AidingSeries("position", tf, pos[idx] + rng.normal(0, 1.0, (len(tf), 3)), np.ones(len(tf)))
    return arr, t, y, fixes, first


def baseline(arr, t, y, fixes, cfg, result) -> np.ndarray:
    """Per-sample covariance propagation with filterpy (same model, Φ ≈ I + Fh + (Fh)²/2, Q ≈ L Q Lᵀ h).

    Linearised along the main filter's output; the same centripetal (every covariance interval,
    without the noise cross-covariance and second-order terms) and position updates.  Returns P.
    """
    from filterpy.kalman import KalmanFilter

    n = arr.n
    state = result.state
    dim = state.dim
    h = float(np.median(np.diff(t)))
    sigma = np.full(n, cfg.sensors_noise_density / np.sqrt(h))
    obs = identifiable_terms(design_matrix(arr.positions, arr.axes))
    m = design_matrix(arr.positions, arr.axes)[:, obs]
    umix = np.zeros((12, n))
    umix[obs] = np.linalg.pinv(m / sigma[:, None]) / sigma[None, :]
    terms = y @ umix.T
    cov = (umix * sigma**2) @ umix.T
    qc = cov[0:6, 0:6] * h
    qc[0, 0] += cfg.motion_unobserved_angular_accel_psd * (not obs[0])
    obs_w = np.flatnonzero(obs[6:12]) + 6
    pairs = np.array([QUADRATIC_PAIRS[i - 6] for i in obs_w])
    smap = sensitivity_map(arr)
    kf = KalmanFilter(dim_x=dim, dim_z=3)
    kf.x = np.zeros((dim, 1))
    kf.P = np.diag(cfg.prior_sigma(state) ** 2)
    step = int(round(cfg.numerics_covariance_interval / h))
    fix_at = set(np.round((fixes.t - t[0]) / h).astype(int).tolist())
    h_pos = np.zeros((3, dim))
    h_pos[:, state.position] = -np.eye(3)
    eye = np.eye(dim)
    sensor_idx = np.arange(NAV_DIM, dim)  # sensor blocks, then the angular-acceleration states (their jerk)
    walk = cfg.random_walk_variance(state)
    no_mean_rate = np.zeros((3, dim))  # the baseline treats the interval mean as the interval-end rate
    rates = result.trajectory.angular_rate
    mats = quat_to_matrix(result.trajectory.attitude)
    for k in range(1, len(t)):
        w = rates[k]
        x12 = np.concatenate([terms[k, 0:6], [w[0] ** 2, w[1] ** 2, w[2] ** 2, w[0] * w[1], w[0] * w[2],
                                              w[1] * w[2]]])
        sens = sensor_sensitivity(smap, x12)
        f, ell = continuous_error_model(mats[k], terms[k, 3:6], sensitivity_blocks(umix[0:6], sens, state),
                                        state.accel_axes)
        fh = f * h
        kf.F = eye + fh + fh @ fh / 2
        kf.Q = ell @ qc @ ell.T * h
        kf.Q[sensor_idx, sensor_idx] += walk * h
        kf.predict()
        if k % step == 0:
            hh = centripetal_jacobian(w, pairs, umix[obs_w], sens, state, no_mean_rate)
            kf.dim_z = len(obs_w)
            kf.update(np.zeros((len(obs_w), 1)), R=cov[np.ix_(obs_w, obs_w)] / step, H=hh)
        if k in fix_at:
            kf.dim_z = 3
            kf.update(np.zeros((3, 1)), R=np.eye(3), H=h_pos)
    return kf.P


def block_costs(solver, t, y, init, cfg, fixes, repeats: int) -> list[dict]:
    """samples/s of the filter for each of :data:`BLOCK_SETS` (median of ``repeats``, interleaved)."""
    from dataclasses import replace

    configs = [replace(cfg, **changes) for _label, changes in BLOCK_SETS]
    times = [[] for _ in configs]
    dims = [0] * len(configs)
    for _ in range(repeats):
        for i, c in enumerate(configs):
            t1 = time.perf_counter()
            dims[i] = run_filter(solver, t, y, init, c, [fixes]).state.dim
            times[i].append(time.perf_counter() - t1)
    medians = [float(np.median(ts)) for ts in times]
    rows = [{"blocks": label, "dim": dims[i], "median_s": medians[i], "samples_per_s": len(t) / medians[i],
             "time_vs_default": medians[i] / medians[0]} for i, (label, _c) in enumerate(BLOCK_SETS)]
    for r in rows:
        print(f"{r['blocks']:42s} dim {r['dim']:3d}: median {r['median_s']:.2f} s of {repeats} -> "
              f"{r['samples_per_s']:.3g} samples/s, time x{r['time_vs_default']:.3f} of the default")
    return rows


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=60.0)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--baseline-seconds", type=float, default=60.0)
    p.add_argument("--covariance-interval", type=float, help="override numerics.covariance_interval, s")
    p.add_argument("--filter", help="filter TOML (e.g. sensors.scale_sigma = 0: without the scale states)")
    p.add_argument("--out", help="directory for bench_ekf.json")
    p.add_argument("--block-costs", action="store_true",
                   help="time each configurable set of per-sensor blocks instead (no baseline)")
    args = p.parse_args(argv)
    cfg = load_filter_config(args.filter)
    if args.covariance_interval:
        from dataclasses import replace

        cfg = replace(cfg, numerics_covariance_interval=args.covariance_interval)
    rng = np.random.default_rng(1)
    t0 = time.perf_counter()
    arr, t, y, fixes, init = make_data(args.minutes, rng)
    print(f"data: {len(t)} samples ({t[-1] - t[0]:.0f} s at {RATE:g} Hz), {len(fixes.t)} position fixes, "
          f"simulated in {time.perf_counter() - t0:.1f} s")
    solver = ArraySolver(arr)
    if args.block_costs:
        rows = block_costs(solver, t, y, init, cfg, fixes, args.repeats)
        out = {"samples": len(t), "repeats": args.repeats, "block_costs": rows}
        if args.out:
            from gfnav.io import write_json

            write_json(Path(args.out) / "bench_ekf_blocks.json", out)
        return out
    times = []
    for _ in range(args.repeats):
        t1 = time.perf_counter()
        res = run_filter(solver, t, y, init, cfg, [fixes])
        times.append(time.perf_counter() - t1)
    el = float(np.median(times))
    eig = np.linalg.eigvalsh(res.final_cov)
    asym = float(np.abs(res.final_cov - res.final_cov.T).max())
    rate_main = len(t) / el
    print(f"EKF (covariance every {cfg.numerics_covariance_interval * 1e3:g} ms): median {el:.2f} s of "
          f"{args.repeats} -> {rate_main:.3g} samples/s ({rate_main / RATE:.0f}x real time); "
          f"final P min eigenvalue {eig[0]:.3g}, max |P - P^T| {asym:.1e}")
    ns = int(round(args.baseline_seconds * RATE)) + 1
    sl_fix = fixes.t <= t[ns - 1]
    sl_fixes = AidingSeries("position", fixes.t[sl_fix], fixes.values[sl_fix], fixes.sigma[sl_fix])
    t1 = time.perf_counter()
    res_sl = run_filter(solver, t[:ns], y[:ns], init, cfg, [sl_fixes])
    el_sl = time.perf_counter() - t1
    t1 = time.perf_counter()
    p_base = baseline(arr, t[:ns], y[:ns], sl_fixes, cfg, res_sl)
    el_base = time.perf_counter() - t1
    rate_base = ns / el_base
    sig_main = np.sqrt(np.diag(res_sl.final_cov))
    sig_base = np.sqrt(np.diag(p_base))
    state = res_sl.state
    groups = {name: np.arange(offset, offset + 3) for name, offset, *_ in NAV_BLOCKS}
    for b in state.blocks:  # per-sensor blocks by setting (α and β together: "misalignment")
        groups[state.setting(b)] = np.concatenate([groups.get(state.setting(b), []),
                                                   np.arange(state.dim)[state.block(b)]]).astype(int)
    diff = {g: float(np.max(np.abs(sig_main[s] / sig_base[s] - 1.0))) for g, s in groups.items()}
    print(f"baseline (filterpy predict every sample, {args.baseline_seconds:g} s slice): {rate_base:.3g} samples/s; "
          f"main filter on the same slice {ns / el_sl:.3g} samples/s; speed ratio main(1 h)/baseline "
          f"{rate_main / rate_base:.1f}")
    print("difference in results, max |σ_main/σ_baseline − 1| at the end of the slice: "
          + ", ".join(f"{g} {v:.3f}" for g, v in diff.items()))
    out = {"samples": len(t), "repeats": args.repeats, "median_s": el, "samples_per_s": rate_main,
           "covariance_interval_s": cfg.numerics_covariance_interval, "final_min_eigenvalue": float(eig[0]),
           "final_max_asymmetry": asym, "baseline_slice_s": args.baseline_seconds,
           "baseline_samples_per_s": rate_base, "main_on_slice_samples_per_s": ns / el_sl,
           "ratio": rate_main / rate_base, "sigma_relative_difference": diff}
    if args.out:
        from gfnav.io import write_json

        write_json(Path(args.out) / "bench_ekf.json", out)
    return out


if __name__ == "__main__":
    main()
