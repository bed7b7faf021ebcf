"""gfnav.rotation against scipy's ``Rotation``: ``python -m gfnav.experiments.bench_rotation [--repeats R]``.

For each quaternion function of :mod:`gfnav.rotation` and its ``Rotation``
equivalent, prints the median time per call (µs) over ``--repeats`` timeit
repeats, at the sizes gfnav uses: one quaternion (filter updates, initial
states) and a (T, 4) batch of T = 60001 (60 s at 1 kHz), with their ratio and
largest difference; then the time to import ``scipy.spatial.transform``.
BLAS is limited to one thread.  The figures are quoted in the module doc of
:mod:`gfnav.rotation`.
"""

from __future__ import annotations

from gfnav.blas import one_thread_by_default

one_thread_by_default()  # before numpy is imported: one core

import argparse  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import timeit  # noqa: E402

import numpy as np  # noqa: E402

from gfnav import rotation  # noqa: E402

BATCH = 60001


def _cases(size: int | None, rng: np.random.Generator) -> dict:
    """name → (gfnav call, Rotation call) on unit quaternions, rotation vectors and vectors of one size."""
    from scipy.spatial.transform import Rotation

    shape = () if size is None else (size,)
    p, q = (rng.normal(size=shape + (4,)) for _ in range(2))
    p, q = (x / np.linalg.norm(x, axis=-1, keepdims=True) for x in (p, q))
    phi, v = rng.normal(size=shape + (3,)) * 0.5, rng.normal(size=shape + (3,))

    def rot(x: np.ndarray) -> Rotation:
        return Rotation.from_quat(x, scalar_first=True)

    return {
        "quat_multiply": (lambda: rotation.quat_multiply(p, q), lambda: (rot(p) * rot(q)).as_quat(scalar_first=True)),
        "quat_conjugate": (lambda: rotation.quat_conjugate(q), lambda: rot(q).inv().as_quat(scalar_first=True)),
        "quat_from_rotvec": (lambda: rotation.quat_from_rotvec(phi),
                             lambda: Rotation.from_rotvec(phi).as_quat(scalar_first=True)),
        "quat_to_rotvec": (lambda: rotation.quat_to_rotvec(q), lambda: rot(q).as_rotvec()),
        "quat_to_matrix": (lambda: rotation.quat_to_matrix(q), lambda: rot(q).as_matrix()),
        "quat_rotate": (lambda: rotation.quat_rotate(q, v), lambda: rot(q).apply(v)),
        "quat_to_euler": (lambda: rotation.quat_to_euler(q), lambda: rot(q).as_euler("ZYX")[..., ::-1]),
    }


def _median(call, number: int, repeats: int) -> float:
    return float(np.median(timeit.repeat(call, number=number, repeat=repeats))) / number


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15, help="timeit repeats; medians are reported (default 15)")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(1)
    print(f"{'function':18s} {'size':>7s} {'gfnav µs':>10s} {'Rotation µs':>12s} {'ratio':>6s}  max |difference|")
    for size in (None, BATCH):
        number = 2000 if size is None else 5
        for name, (ours, theirs) in _cases(size, rng).items():
            a, b = ours(), theirs()
            diff = float(np.max(np.abs(a - b)))
            if a.shape[-1] == 4:  # q and −q are one rotation
                diff = min(diff, float(np.max(np.abs(a + b))))
            t_ours, t_theirs = _median(ours, number, args.repeats), _median(theirs, number, args.repeats)
            print(f"{name:18s} {1 if size is None else size:7d} {t_ours * 1e6:10.1f} {t_theirs * 1e6:12.1f} "
                  f"{t_theirs / t_ours:6.2f}  {diff:.1e}")
    code = "import time; t = time.perf_counter(); import scipy.spatial.transform; print(time.perf_counter() - t)"
    times = [float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
             for _ in range(5)]
    print(f"import scipy.spatial.transform in a fresh process: median {np.median(times):.2f} s of 5")


if __name__ == "__main__":
    main()
