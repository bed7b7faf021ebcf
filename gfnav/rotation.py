"""Quaternion and rotation helpers.

Convention (used everywhere in gfnav): quaternions are scalar-first Hamilton
``[w, x, y, z]`` and describe the rotation from the body frame to the navigation
frame, so that ``v_nav = q ⊗ v_body ⊗ q*``.  The attitude kinematics are
``q̇ = ½ q ⊗ [0, ω]`` with ω the body angular rate (rad/s, body frame).

Every function accepts stacked inputs (leading axes are samples) and is
vectorised over them.  The ``*_components`` variants take component-first
arrays (4, n) or (3, n), the layout of the vectorised solver and mechanization:
each component is then one contiguous array.

**Why not scipy's Rotation.**  ``scipy.spatial.transform.Rotation`` was timed
against each function here (``python -m gfnav.experiments.bench_rotation``:
medians, µs per call, one quaternion / a (60001, 4) batch; Rotation's time
over ours): ``quat_multiply`` 5.4× / 8–11×, ``quat_conjugate`` 90× / 5–9×,
``quat_from_rotvec`` 2.1× / 1.4–1.6×, ``quat_to_rotvec`` 1.4× / 2.9–3.0×,
``quat_rotate`` 1.7× / 1.1–1.3×, ``quat_to_euler`` 0.9–1.2× / 1.6×: slower,
so these stay.  Only ``quat_to_matrix`` on a batch is faster in Rotation
(0.4–0.7×, about 2.5 ms against 3.6 ms for 60001 quaternions; 2.2× slower for
one), but gfnav converts a batch at most a few times per run (Euler angles
for a figure, the EKF benchmark's baseline) and importing
``scipy.spatial.transform`` costs 0.4–0.6 s, more than it would save; it
stays too.  The results agree within 3e-14 (Rotation normalises its input
and differs in the last bits; ``tests/test_rotation.py`` checks the
agreement).  The compiled kernels keep their own quaternion code.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "QuaternionChain",
    "chain_block",
    "cumulative_quat_product",
    "cumulative_quat_product_components",
    "quat_conjugate",
    "quat_from_rotvec",
    "quat_from_two_vectors",
    "quat_multiply",
    "quat_normalize",
    "quat_rotate",
    "quat_to_euler",
    "quat_to_matrix",
    "quat_to_rotvec",
    "rotate_components",
    "rotvec_to_quat_components",
    "skew",
]

#: Samples per chunk in the element-wise vectorised steps (keeps temporaries in the cache).
CHUNK = 8192


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``[v]×`` of shape (..., 3, 3), so ``[v]× u = v × u``."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def quat_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton product ``p ⊗ q`` (scalar first), broadcast over leading axes."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    return np.stack(_hamilton((p[..., 0], p[..., 1], p[..., 2], p[..., 3]),
                              (q[..., 0], q[..., 1], q[..., 2], q[..., 3])), axis=-1)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (inverse of a unit quaternion)."""
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with a non-negative scalar part (the same rotation)."""
    q = np.asarray(q, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0.0, -q, q)


def quat_from_rotvec(phi: np.ndarray) -> np.ndarray:
    """Exact exponential map: rotation vector φ (rad) to unit quaternion."""
    phi = np.asarray(phi, dtype=float)
    return rotvec_to_quat_components(phi.reshape(-1, 3).T).T.reshape(phi.shape[:-1] + (4,))


def quat_from_two_vectors(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The smallest rotation q (4,) with q ⊗ û ⊗ q* = v̂ for 3-vectors u, v (any length; not opposite).

    E.g. levelling at rest: ``quat_from_two_vectors(f_body, -gravity)`` is a body → navigation attitude whose
    heading is whatever the smallest rotation gives.

    >>> np.round(quat_rotate(quat_from_two_vectors([1, 0, 0], [0, 2, 0]), np.array([1.0, 0, 0])), 12)
    array([0., 1., 0.])
    """
    a = np.asarray(u, dtype=float) / np.linalg.norm(u)
    b = np.asarray(v, dtype=float) / np.linalg.norm(v)
    axis = np.cross(a, b)
    norm = np.linalg.norm(axis)
    if norm < 1e-15:
        if float(a @ b) < 0:
            raise ValueError("opposite vectors: the smallest rotation is not unique")
        return np.array([1.0, 0.0, 0.0, 0.0])
    return quat_from_rotvec(axis / norm * np.arctan2(norm, float(a @ b)))


def rotvec_to_quat_components(phi: np.ndarray) -> np.ndarray:
    """:func:`quat_from_rotvec` on component-first arrays: φ (3, n) → q (4, n).

    The working form of the vectorised code: each component is one contiguous array.
    """
    phi = np.asarray(phi, dtype=float)
    out = np.empty((4,) + phi.shape[1:])
    angle = np.sqrt(phi[0] * phi[0] + phi[1] * phi[1] + phi[2] * phi[2])
    half = 0.5 * angle
    np.cos(half, out=out[0])
    # sin(θ/2)/θ, with its Taylor series below 1e-4 rad (error < 1e-18).
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.sin(half) / angle
    small = angle < 1e-4
    if small.any():
        k[small] = 0.5 - angle[small] ** 2 / 48.0
    np.multiply(k, phi, out=out[1:])
    return out


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Logarithm map: unit quaternion to rotation vector (rad), angle in [0, π]."""
    q = quat_normalize(q)
    vec = q[..., 1:]
    sin_half = np.linalg.norm(vec, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(sin_half, q[..., :1])
    small = sin_half < 1e-8
    scale = np.where(small, 2.0 / np.maximum(q[..., :1], 1e-300), angle / np.where(small, 1.0, sin_half))
    return scale * vec


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices C (..., 3, 3) with ``v_nav = C v_body``."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate body-frame vectors v into the navigation frame: ``C(q) v``."""
    q = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    v = np.moveaxis(np.asarray(v, dtype=float), -1, 0)
    return np.moveaxis(rotate_components(q, v), 0, -1)


def rotate_components(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """:func:`quat_rotate` on component-first arrays: q (4, ...), v (3, ...) → C(q) v (3, ...).

    With u the vector part of q: t = 2 u × v, C v = v + w t + u × t.
    """
    w, x, y, z = q
    vx, vy, vz = v
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return np.stack((vx + w * tx + (y * tz - z * ty),
                     vy + w * ty + (z * tx - x * tz),
                     vz + w * tz + (x * ty - y * tx)))


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (rad) of the aerospace z-y-x sequence, for plots and reports."""
    c = quat_to_matrix(q)
    roll = np.arctan2(c[..., 2, 1], c[..., 2, 2])
    pitch = -np.arcsin(np.clip(c[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(c[..., 1, 0], c[..., 0, 0])
    return np.stack((roll, pitch, yaw), axis=-1)


def cumulative_quat_product(q0: np.ndarray, increments: np.ndarray, block: int | None = None) -> np.ndarray:
    """Attitudes ``q_k = q0 ⊗ Δq_1 ⊗ … ⊗ Δq_k`` for k = 0..n (n = len(increments)).

    The chain is sequential, but quaternion products are associative: the
    increments are cut into blocks (default size about √(n/8), :func:`chain_block`), each block is
    scanned in ``block`` vectorised steps across all blocks at once, then the
    block totals are chained and applied.  Cost: about ``block + n/block``
    small vectorised operations instead of n Python-level steps.  Round-off is
    that of the plain sequential product; the result is renormalised.
    """
    increments = np.asarray(increments, dtype=float)
    return cumulative_quat_product_components(q0, increments.T, block).T


def cumulative_quat_product_components(q0: np.ndarray, increments: np.ndarray,
                                       block: int | None = None) -> np.ndarray:
    """:func:`cumulative_quat_product` on component-first arrays: Δq (4, n) → q (4, n+1); the one-piece case of
    :class:`QuaternionChain`."""
    n = increments.shape[1]
    out = np.empty((4, n + 1))
    out[:, 0] = q0
    out[:, 1:] = QuaternionChain(q0, chain_block(n, block)).extend(increments)
    return out


def chain_block(n: int, block: int | None = None) -> int:
    """The block size of a chain of ``n`` increments: ``block`` if given (at most n), else about √(n/8)."""
    return max(1, min(block or int(np.sqrt(n / 8)), n)) if n else 1


class QuaternionChain:
    """The attitudes of :func:`cumulative_quat_product` with the increments given piece by piece.

    The blocks are those of the whole chain (``block``, :func:`chain_block` of its length) and the block totals
    are chained on, so the attitudes are the same to the last bit however the increments are cut, provided every
    piece but the last holds whole blocks (a piece after one that ended inside a block is refused).
    """

    def __init__(self, q0: np.ndarray, block: int):
        self.block = block
        self.acc = tuple(float(v) for v in np.asarray(q0, dtype=float))  # q0 ⊗ every block so far (not renormalised)
        self.open = True  # no piece has ended inside a block yet

    def extend(self, increments: np.ndarray) -> np.ndarray:
        """The attitudes after each of the next increments Δq (4, n): q (4, n), renormalised."""
        n, block = increments.shape[1], self.block
        if n == 0:
            return np.empty((4, 0))
        if not self.open:
            raise ValueError("a piece of a quaternion chain after one that ended inside a block")
        self.open = n % block == 0
        n_blocks = -(-n // block)
        # The output is written in place, padded to whole blocks, and returned as a view of n samples.
        padded = np.empty((4, n_blocks * block))
        # grid[c, j, b] = component c of increment j of block b (identity padding at the end).
        grid = np.empty((4, block, n_blocks))
        whole = n // block
        grid[:, :, :whole] = increments[:, : whole * block].reshape(4, whole, block).transpose(0, 2, 1)
        if whole < n_blocks:
            rest = n - whole * block
            grid[:, :rest, whole] = increments[:, whole * block:]
            grid[:, rest:, whole] = np.array([[1.0], [0.0], [0.0], [0.0]])
        # Prefix products inside each block, all blocks at once (each step on contiguous rows).
        for j in range(1, block):
            grid[:, j] = _hamilton(grid[:, j - 1], grid[:, j])
        # Chain the block totals (a short sequential loop over blocks, on Python floats).
        starts = np.empty((4, 1, n_blocks))
        acc = self.acc
        for b, total in enumerate(grid[:, -1].T.tolist()):
            starts[:, 0, b] = acc
            acc = _hamilton(acc, total)
        self.acc = acc
        # Apply each block's start to its prefix products, renormalise and write back in sample
        # order, a few blocks at a time so that the temporaries stay in the cache.
        dest = padded.reshape(4, n_blocks, block)
        step = max(1, CHUNK // block)
        for b in range(0, n_blocks, step):
            cols = slice(b, b + step)
            q = np.array(_hamilton(starts[:, :, cols], grid[:, :, cols]))
            q /= np.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
            dest[:, cols] = q.transpose(0, 2, 1)
        return padded[:, :n]


def _hamilton(p, q) -> tuple:
    """Hamilton product p ⊗ q from the four components of each (floats or broadcastable arrays)."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw)
