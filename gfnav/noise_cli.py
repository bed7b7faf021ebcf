"""``gfnav noise``: the noise of every sensor from the static intervals of a log, and a filter fragment.

Reads an accel CSV (with ``--array``, checked against the array and in its order), finds the static intervals from
the outputs alone (:mod:`gfnav.static_intervals`; a log that is static throughout is one interval), computes the
pooled overlapping Allan deviation of every sensor over them (:mod:`gfnav.allan`) and reads the noise terms off it
(:mod:`gfnav.noise`).  Writes, together (:func:`gfnav.io.run_outputs`), ``noise.json``, ``filter_noise.toml`` (the
``[sensors] noise_density`` table for ``gfnav navigate --filter``) and ``allan.png``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from gfnav.exceptions import InputError

__all__ = ["OUTPUT_FILES", "add_arguments", "filter_densities", "run"]

#: Every file ``gfnav noise`` writes into ``--out``.
OUTPUT_FILES = ("noise.json", "filter_noise.toml", "allan.png")
#: Largest relative deviation of a sample step from the median before the log counts as having a gap there.
STEP_TOLERANCE = 0.1
FORMAT = "gfnav-noise 1"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``gfnav noise`` (the array options are added by the CLI)."""
    p.add_argument("--accel", required=True, help="accel CSV of the log (static poses, or static throughout)")
    p.add_argument("--out", required=True, help="output directory: noise.json, filter_noise.toml, allan.png")


def _uniform_pieces(t: np.ndarray, start: int, stop: int, tau0: float) -> list[slice]:
    """Samples start..stop split where a sample step is not τ₀ (a gap or jitter: Allan deviations need a grid)."""
    bad = np.flatnonzero(np.abs(np.diff(t[start:stop]) - tau0) > STEP_TOLERANCE * tau0) + start + 1
    edges = [start, *bad.tolist(), stop]
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:]) if b - a >= 4]


def filter_densities(terms: list, tau0: float) -> tuple[np.ndarray, list[str]]:
    """The density (N,) of each sensor for the filter and where it came from.

    The filter models every output as white noise, so its density must cover both what the Allan deviation's
    white-noise line says about averages (the propagation integrates them) and the scatter of single samples
    (every update and the fault screening see single samples; per-sample σ = density/√τ₀).  For white noise
    the two agree; a sensor with extra fast noise (a disturbance at short τ) shows more per-sample scatter.
    Each sensor gets the larger: ``"white-noise line"`` or ``"per-sample sigma"`` (σ √τ₀; also where the curve
    has no slope −½).
    """
    values, sources = [], []
    for term in terms:
        scatter = term.sample_sigma * math.sqrt(tau0)
        if term.white_density is not None and term.white_density >= scatter:
            values.append(term.white_density)
            sources.append("white-noise line")
        else:
            values.append(scatter)
            sources.append("per-sample sigma")
    return np.array(values), sources


def _spread(values: np.ndarray) -> dict:
    return {"median": float(np.median(values)), "min": float(np.min(values)), "max": float(np.max(values))}


def run(args: argparse.Namespace) -> int:
    """Run ``gfnav noise`` (module doc); exit code 0."""
    from gfnav import io
    from gfnav.allan import allan_deviation
    from gfnav.noise import identify_noise
    from gfnav.plots.allan import plot_allan
    from gfnav.progress import step
    from gfnav.static_intervals import find_static_intervals

    io.check_output(args.out, files=(*OUTPUT_FILES, io.RUN_MANIFEST))
    if args.array is not None:
        array = io.load_array(args.array, args.d)
        ids = list(array.ids)
        t, y = io.read_accel_csv(args.accel, array)
    else:
        ids, t, y = io.read_accel_table(args.accel)
    if len(t) < 8:
        raise InputError(f"{len(t)} samples: too few for an Allan deviation (at least 8)", source=args.accel)
    tau0 = float(np.median(np.diff(t)))
    static = find_static_intervals(t, y)
    pieces = [p for s in static.slices() for p in _uniform_pieces(t, s.start, s.stop, tau0)]
    if not pieces:
        raise InputError("no static interval found (at least 2 s at rest on a regular sample grid)",
                         source=args.accel)
    step(f"{static.count} static interval(s), {sum(p.stop - p.start for p in pieces) * tau0:.1f} s at rest, "
         f"in {args.accel}")
    rest = [y[p] for p in pieces]
    ad = allan_deviation(rest, tau0)
    lengths = np.array([len(r) for r in rest])
    sample_sigma = np.sqrt(sum(((r - r.mean(axis=0)) ** 2).sum(axis=0) for r in rest) / (lengths - 1).sum())
    terms = identify_noise(ad, sample_sigma)
    density, sources = filter_densities(terms, tau0)
    white = np.array([np.nan if x.white_density is None else x.white_density for x in terms])
    result = {
        "format": FORMAT, "accel": str(args.accel), "array": None if args.array is None else array.name,
        "sample_rate_hz": 1.0 / tau0, "samples": len(t),
        "static_intervals": {"count": static.count, "pieces": len(pieces), "rest_s": float(lengths.sum() * tau0),
                             "shortest_s": float(lengths.min() * tau0), "longest_s": float(lengths.max() * tau0),
                             "start_s": [float(t[p.start]) for p in pieces],
                             "stop_s": [float(t[p.stop - 1]) for p in pieces]},
        "confidence_level": 0.95, "tau_s": ad.tau.tolist(),
        "summary": {"white_density": _spread(white[np.isfinite(white)]) if np.isfinite(white).any() else None,
                    "sample_sigma": _spread(sample_sigma), "filter_noise_density": _spread(density)},
        "sensors": {sid: {**term.as_dict(), "filter_noise_density": float(d), "filter_noise_density_source": src,
                          "adev": ad.adev[:, j].tolist(), "edf_white": ad.edf(0).tolist()}
                    for j, (sid, term, d, src) in enumerate(zip(ids, terms, density, sources))},
    }
    out = Path(args.out)
    with io.run_outputs(out, "noise", OUTPUT_FILES, [args.accel], args.command_line) as staged:
        stage, staged.record["exit_status"] = staged.dir, 0
        io.write_json(stage / "noise.json", result)
        io.write_toml(stage / "filter_noise.toml", {"sensors": {"noise_density": dict(zip(ids, density.tolist()))}},
                      f"white-noise densities, (m/s²)/√Hz, from gfnav noise on {args.accel} "
                      f"({len(pieces)} static interval(s), {lengths.sum() * tau0:.0f} s): for gfnav navigate --filter")
        plot_allan(stage / "allan.png", ad, ids, terms, f"Allan deviation at rest: {Path(args.accel).name}, "
                   f"{len(pieces)} static interval(s), {lengths.sum() * tau0:.0f} s")
        step(f"noise density for the filter: {_format_spread(density)} (m/s²)/√Hz; wrote {out}")
    return 0


def _format_spread(values: np.ndarray) -> str:
    s = _spread(values)
    return f"median {s['median']:.3g}, range {s['min']:.3g} … {s['max']:.3g}"
