"""Shared test references, written independently of gfnav's own integrators.

``rk4_truth`` integrates q̇ = ½ q ⊗ [0, ω(t)], v̇ = C(q) f(t) + g, ṗ = v with the
classical fixed-step Runge–Kutta method on Python floats; the quaternion algebra
is written out here, not taken from :mod:`gfnav.rotation`.
"""

from __future__ import annotations

import os

from gfnav.blas import one_thread_by_default

one_thread_by_default()  # as the command line

from collections.abc import Callable  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

VectorField = Callable[[np.ndarray], np.ndarray]  # times (T,) → values (T, 3)


@dataclass(frozen=True)
class ReferenceTruth:
    """Navigation state at the requested times: attitude (T, 4), velocity and position (T, 3)."""

    attitude: np.ndarray
    velocity: np.ndarray
    position: np.ndarray


def _rotate(q: tuple[float, ...], v: tuple[float, ...]) -> tuple[float, float, float]:
    """q ⊗ [0, v] ⊗ q* / |q|², written out (Hamilton, scalar first)."""
    w, x, y, z = q
    vx, vy, vz = v
    n2 = w * w + x * x + y * y + z * z
    c = (
        (w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z),
    )
    return tuple((row[0] * vx + row[1] * vy + row[2] * vz) / n2 for row in c)


def _derivative(state: list[float], w: tuple[float, ...], f: tuple[float, ...],
                g: tuple[float, ...]) -> list[float]:
    qw, qx, qy, qz = state[0:4]
    wx, wy, wz = w
    dq = [0.5 * (-qx * wx - qy * wy - qz * wz), 0.5 * (qw * wx + qy * wz - qz * wy),
          0.5 * (qw * wy + qz * wx - qx * wz), 0.5 * (qw * wz + qx * wy - qy * wx)]
    a = _rotate(tuple(state[0:4]), f)
    return dq + [a[0] + g[0], a[1] + g[1], a[2] + g[2]] + state[4:7]


def rk4_truth(rate: VectorField, force: VectorField, t: np.ndarray, attitude0, velocity0, position0,
              gravity, substeps: int = 1) -> ReferenceTruth:
    """Classical RK4 with ``substeps`` equal steps between consecutive times t."""
    t = np.asarray(t, dtype=float)
    fine = np.concatenate([np.linspace(a, b, substeps, endpoint=False) for a, b in zip(t[:-1], t[1:])]
                          + [t[-1:]])
    h = np.diff(fine)
    nodes = np.concatenate([fine[:-1], fine[:-1] + h / 2, fine[1:]])
    w_all, f_all = rate(nodes).tolist(), force(nodes).tolist()
    m = len(h)
    g = tuple(float(v) for v in gravity)
    state = [float(v) for v in attitude0] + [float(v) for v in velocity0] + [float(v) for v in position0]
    out = [list(state)]
    for k in range(m):
        hk = float(h[k])
        w0, wm, w1 = w_all[k], w_all[m + k], w_all[2 * m + k]
        f0, fm, f1 = f_all[k], f_all[m + k], f_all[2 * m + k]
        k1 = _derivative(state, w0, f0, g)
        k2 = _derivative([s + hk / 2 * d for s, d in zip(state, k1)], wm, fm, g)
        k3 = _derivative([s + hk / 2 * d for s, d in zip(state, k2)], wm, fm, g)
        k4 = _derivative([s + hk * d for s, d in zip(state, k3)], w1, f1, g)
        state = [s + hk / 6 * (a + 2 * b + 2 * c + d) for s, a, b, c, d in zip(state, k1, k2, k3, k4)]
        norm = sum(v * v for v in state[0:4]) ** 0.5
        state[0:4] = [v / norm for v in state[0:4]]
        out.append(list(state))
    arr = np.array(out)[::substeps]
    return ReferenceTruth(arr[:, 0:4], arr[:, 4:7], arr[:, 7:10])


def harmonic(constant, amplitude=(0, 0, 0), frequency=(0, 0, 0), phase=(0, 0, 0)) -> VectorField:
    """c + A sin(2π F t + φ), per component, as an independent vectorised function."""
    c, a, fr, ph = (np.asarray(v, dtype=float) for v in (constant, amplitude, frequency, phase))
    return lambda t: c + a * np.sin(2 * np.pi * fr * np.asarray(t, dtype=float)[:, None] + ph)


def rotation_distance(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation between unit quaternions (..., 4), blind to q ≡ −q.

    For unit quaternions ‖q1 − q2‖ = 2 sin(θ/4), which keeps full precision at small θ.
    """
    q1, q2 = np.asarray(q1, dtype=float), np.asarray(q2, dtype=float)
    chord = np.minimum(np.linalg.norm(q1 - q2, axis=-1), np.linalg.norm(q1 + q2, axis=-1))
    return 4 * np.arcsin(np.clip(chord / 2, 0.0, 1.0))


#: The real array logs beside the repository (../shared/data, see its README); the held-out experiments exp_6 … exp_9
#: are never used in tests.
MIMU4444_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "mimu4444-bcd"
DEVELOPMENT_EXPERIMENTS = ("exp_1", "exp_2", "exp_3", "exp_4", "exp_5")


@pytest.fixture(scope="session")
def mimu4444_data() -> Path:
    """The MIMU4444 log folder; a test that needs it fails (never skips) when it is missing."""
    if not all((MIMU4444_DATA / name / "data.bin").is_file() for name in DEVELOPMENT_EXPERIMENTS):
        pytest.fail(f"the real logs are missing: expected {MIMU4444_DATA}/exp_1 … exp_5/data.bin (../shared/data)")
    return MIMU4444_DATA


@pytest.fixture
def rng() -> np.random.Generator:
    """A fixed-seed generator: every statistical check is reproducible.  ``GFNAV_TEST_SEED=N`` replaces the seed
    (to check that a test holds for other seeds, e.g. ``for s in 0 … 9``)."""
    return np.random.default_rng(int(os.environ.get("GFNAV_TEST_SEED", "20260613")))


@pytest.fixture(scope="session", autouse=True)
def readable_figures():
    """Every figure saved during the tests is titled and labelled on every axes (gfnav.plots.missing_labels)."""
    from matplotlib.figure import Figure

    from gfnav.plots import missing_labels

    savefig = Figure.savefig

    def checked(fig, *args, **kwargs):
        problems = missing_labels(fig)
        assert not problems, f"figure {args[0] if args else ''} is not readable: {problems}"
        return savefig(fig, *args, **kwargs)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(Figure, "savefig", checked)
        yield
