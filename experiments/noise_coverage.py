"""Experiment ``noise-coverage``: do the 95 % intervals of ``gfnav noise`` cover the simulated noise?

Set-up like the real MIMU4444 logs: 20 static poses of 20 s at 62.5 Hz, white noise of densities 4, 6, 8 and
12 mm/s²/√Hz (the range of the real sensors), pooled as ``gfnav noise`` pools them (:mod:`gfnav.allan`).  Over
``runs`` independent simulations it counts how often

* the 95 % interval of every Allan-deviation point (χ², edf of white noise) holds the closed form N/√τ;
* the 95 % interval of the white-noise density (:mod:`gfnav.noise`) holds N;

and reports the density's relative error (median, 95th percentile, worst).  ``results.json`` and
``noise_coverage.png`` (coverage per τ with the binomial 95 % band of a true 95 % coverage).  ``fast``: 40 runs
(the full campaign: 1000).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gfnav.allan import allan_deviation, chi2_interval
from gfnav.io import write_json
from gfnav.noise import identify_noise
from gfnav.progress import step

RATE = 62.5
POSES, POSE_SAMPLES = 20, 1250
DENSITIES = np.array([4e-3, 6e-3, 8e-3, 12e-3])
LEVEL = 0.95


def coverage(runs: int, seed: int = 20261221) -> dict:
    """Coverage of the Allan-deviation points (per τ and overall) and of the white-noise density over ``runs``
    simulations (module doc), with the density's relative errors."""
    rng = np.random.default_rng(seed)
    tau0 = 1.0 / RATE
    point_hits, density_hits, errors = [], [], []
    for _ in range(runs):
        rest = [9.8 + rng.standard_normal((POSE_SAMPLES, len(DENSITIES))) * DENSITIES / np.sqrt(tau0)
                for _ in range(POSES)]
        ad = allan_deviation(rest, tau0)
        low, high = chi2_interval(ad.adev, ad.edf(0)[:, None], LEVEL)
        truth = DENSITIES[None, :] / np.sqrt(ad.tau)[:, None]
        point_hits.append((low < truth) & (truth < high))
        terms = identify_noise(ad, np.std(np.vstack(rest), axis=0))
        density_hits += [t.white_interval[0] < n < t.white_interval[1] for t, n in zip(terms, DENSITIES)]
        errors += [t.white_density / n - 1 for t, n in zip(terms, DENSITIES)]
    points = np.array(point_hits)  # (runs, K, N)
    errors = np.abs(np.array(errors))
    return {"runs": runs, "tau_s": ad.tau.tolist(), "adev_coverage_per_tau": points.mean(axis=(0, 2)).tolist(),
            "adev_coverage": float(points.mean()), "white_density_coverage": float(np.mean(density_hits)),
            "white_density_median_error": float(np.median(errors)),
            "white_density_p95_error": float(np.quantile(errors, 0.95)),
            "white_density_max_error": float(errors.max())}


def _figure(path: Path, res: dict) -> None:
    from gfnav.plots import COLORS, UNITS, new_figure, save_figure

    n = res["runs"] * len(DENSITIES)
    half = 1.96 * np.sqrt(LEVEL * (1 - LEVEL) / n)  # binomial share of n intervals, normal approximation
    band = (LEVEL - half, LEVEL + half)
    fig, axes = new_figure(1, 1, (7.0, 4.0), f"Coverage of the 95 % intervals over {res['runs']} simulations "
                                             f"({POSES} poses × {POSE_SAMPLES / RATE:g} s at {RATE:g} Hz)")
    ax = axes[0, 0]
    ax.semilogx(res["tau_s"], res["adev_coverage_per_tau"], "o-", label="Allan deviation point (χ², white edf)")
    ax.axhline(res["white_density_coverage"], color=COLORS["EKF"], ls="--",
               label=f"white-noise density: {res['white_density_coverage']:.3f}")
    ax.axhspan(*band, color=COLORS["reference"], alpha=0.12, label="binomial 95 % band of a true 0.95")
    ax.axhline(LEVEL, color=COLORS["reference"], lw=0.8)
    ax.set(title="share of intervals holding the true value", xlabel=UNITS["time"].axis("averaging time τ"),
           ylabel="coverage [dimensionless]", ylim=(0.85, 1.0))
    ax.legend(loc="lower left")
    save_figure(fig, path)


def run(out_dir: Path, fast: bool = False) -> dict:
    """Run the campaign; writes results.json and noise_coverage.png into ``out_dir``."""
    out_dir = Path(out_dir)
    res = coverage(40 if fast else 1000)
    step(f"noise-coverage: Allan points {res['adev_coverage']:.3f}, white density {res['white_density_coverage']:.3f}"
         f" (nominal {LEVEL}); density error median {res['white_density_median_error']:.2%}, 95th percentile "
         f"{res['white_density_p95_error']:.2%}")
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "results.json", res)
    _figure(out_dir / "noise_coverage.png", res)
    return res
