"""Quaternion and rotation helpers.

Convention (used everywhere in gfnav): quaternions are scalar-first Hamilton
``[w, x, y, z]`` and describe the rotation from the body frame to the navigation
frame, so that ``v_nav = q ⊗ v_body ⊗ q*``.  The attitude kinematics are
``q̇ = ½ q ⊗ [0, ω]`` with ω the body angular rate (rad/s, body frame).

Every function accepts stacked inputs (leading axes are samples) and is
vectorised over them.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "cumulative_quat_product",
    "quat_conjugate",
    "quat_from_rotvec",
    "quat_multiply",
    "quat_normalize",
    "quat_rotate",
    "quat_to_euler",
    "quat_to_matrix",
    "quat_to_rotvec",
    "skew",
]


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
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        (
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ),
        axis=-1,
    )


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
    angle = np.linalg.norm(phi, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(θ/2)/θ, with its Taylor series below 1e-4 rad (error < 1e-18).
    small = angle < 1e-4
    safe = np.where(small, 1.0, angle)
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / safe)
    return np.concatenate((np.cos(half), k * phi), axis=-1)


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
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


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
    increments are cut into blocks (default size √n), each block is scanned in
    ``block`` vectorised steps across all blocks at once, then the block totals
    are chained and applied.  Cost: about ``block + n/block`` small vectorised
    operations instead of n Python-level steps.  Round-off is that of the plain sequential product;
    the result is renormalised.
    """
    increments = np.asarray(increments, dtype=float)
    n = len(increments)
    out = np.empty((n + 1, 4))
    out[0] = q0
    if n == 0:
        return out
    block = max(1, min(block or int(np.sqrt(n)), n))
    n_blocks = -(-n // block)
    padded = np.zeros((n_blocks * block, 4))
    padded[:, 0] = 1.0
    padded[:n] = increments
    grid = padded.reshape(n_blocks, block, 4)
    # Prefix products inside each block, all blocks at once.
    for j in range(1, block):
        grid[:, j] = quat_multiply(grid[:, j - 1], grid[:, j])
    # Chain the block totals (a short sequential loop over blocks).
    starts = np.empty((n_blocks, 4))
    acc = np.asarray(q0, dtype=float)
    for b in range(n_blocks):
        starts[b] = acc
        acc = quat_multiply(acc, grid[b, -1])
    result = quat_multiply(starts[:, None, :], grid).reshape(-1, 4)[:n]
    out[1:] = result / np.linalg.norm(result, axis=-1, keepdims=True)
    return out
