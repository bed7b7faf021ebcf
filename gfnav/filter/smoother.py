"""Fixed-interval Rauch–Tung–Striebel smoother for the closed-loop error-state EKF.

The filter resets its error state (feeds the estimate back into the nominal
state), so consecutive epochs use different error coordinates.  At epoch k,
after the update and before the reset, the error e_k is relative to the
nominal N_k.  The reset e'_k = G_k (e_k − Π_k ê_k) (G_k the reset Jacobian,
Π_k the fed-back components) and the propagation e_{k+1} = Φ_k e'_k + w_k
combine into the affine transition e_{k+1} = A_k e_k + c_k + w_k with
A_k = Φ_k G_k.  The filter stores ê_k, P_k (before the reset), A_k and the
prediction ê⁻_{k+1}, P⁻_{k+1} (which already contains c_k); the standard RTS
recursion then runs unchanged in the pre-reset coordinates of every epoch:

    C_k = P_k A_kᵀ (P⁻_{k+1})⁻¹
    ê^s_k = ê_k + C_k (ê^s_{k+1} − ê⁻_{k+1})
    P^s_k = P_k + C_k (P^s_{k+1} − P⁻_{k+1}) C_kᵀ

and the smoothed total state is N_k with ê^s_k removed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from gfnav.filter.error_state import PVA_DIM, ErrorState
from gfnav.rotation import quat_conjugate, quat_from_rotvec, quat_multiply, quat_to_rotvec
from gfnav.state import Trajectory

if TYPE_CHECKING:
    from gfnav.filter.runner import FilterResult

__all__ = ["rts_smooth", "smooth_result"]


def rts_smooth(x_post, p_post, x_pred, p_pred, a, progress=None) -> tuple[np.ndarray, np.ndarray]:
    """RTS pass: filtered x_k, P_k (K), predictions x⁻_{k+1}, P⁻_{k+1} and transitions A_k (K−1).

    Returns the smoothed means (K, n) and covariances (K, n, n); ``progress(j, K − 1)`` is called after step j.
    """
    n_ep = len(x_post)
    xs = np.empty((n_ep, len(x_post[0])))
    ps = np.empty((n_ep,) + np.shape(p_post[0]))
    xs[-1], ps[-1] = x_post[-1], p_post[-1]
    for k in range(n_ep - 2, -1, -1):
        gain = np.linalg.solve(p_pred[k], a[k] @ p_post[k]).T
        xs[k] = x_post[k] + gain @ (xs[k + 1] - x_pred[k])
        pk = p_post[k] + gain @ (ps[k + 1] - p_pred[k]) @ gain.T
        ps[k] = (pk + pk.T) * 0.5
        if progress is not None:
            progress(n_ep - 1 - k, n_ep - 1)
    return xs, ps


def smooth_result(result: FilterResult, progress=None) -> tuple[Trajectory, np.ndarray]:
    """Smoothed per-sample trajectory and σ (T, 9) of a filter run made with ``smooth=True``.

    At the covariance epochs the smoothed state is exact (nominal minus the
    smoothed error).  Between epochs k_i and k_i+1 the correction of the
    filtered output is interpolated linearly from its value after the update
    at k_i to its value against the prediction at k_i+1 (the output is
    continuous there, it jumps only at the updates); the σ is held.  ``progress`` as in :func:`rts_smooth`.
    """
    store = result.smoother
    if store is None:
        raise ValueError("the filter was run without smooth=True")
    xs, ps = rts_smooth(store["x_post"], store["p_post"], store["x_pred"], store["p_pred"], store["a"],
                        progress)
    nominal = store["nominal"]
    nom = [np.array([nm[i] for nm in nominal]) for i in range(4)]
    smoothed_states = _remove_error(nom, xs)
    before_update = _remove_error([v[1:] for v in nom], np.array(store["x_pred"]))
    traj = result.trajectory
    k = result.epoch_index
    after = [traj.position[k], traj.velocity[k], traj.attitude[k], traj.angular_rate[k]]
    # The filter output jumps at each epoch's update: interpolate, over the samples of interval (k_i, k_i+1),
    # between the correction of the output after the update at k_i and that of the prediction at k_i+1.
    c_after = _difference(smoothed_states, after)
    c_before = _difference([v[1:] for v in smoothed_states], before_update)
    samples = np.arange(len(traj.t))
    seg = np.clip(np.searchsorted(k, samples, side="right") - 1, 0, len(k) - 1)
    nxt = np.minimum(seg, len(k) - 2)
    frac = np.where(seg < len(k) - 1, (samples - k[seg]) / np.maximum(k[nxt + 1] - k[nxt], 1), 0.0)[:, None]
    full = (1 - frac) * c_after[seg] + frac * c_before[nxt]
    es = ErrorState
    smoothed = Trajectory(traj.t, traj.position + full[:, es.position], traj.velocity + full[:, es.velocity],
                          quat_multiply(quat_from_rotvec(full[:, es.attitude]), traj.attitude),
                          traj.angular_rate + full[:, es.rate])
    sig = np.sqrt(np.stack([np.diagonal(p)[:PVA_DIM] for p in ps]))
    return smoothed, sig[seg]


def _remove_error(nominal: list, err: np.ndarray) -> list:
    """States [p, v, q, ω] (each (K, ·)) with the errors err (K, ≥12) removed: q ← exp(−φ) ⊗ q."""
    p, v, q, w = nominal
    es = ErrorState
    return [p - err[:, es.position], v - err[:, es.velocity], quat_multiply(quat_from_rotvec(-err[:, es.attitude]), q),
            w - err[:, es.rate]]


def _difference(a: list, b: list) -> np.ndarray:
    """Corrections (K, 12) taking states b to states a, in error-state order: Δp, Δv, rotation vector δ
    (a_q = exp(δ) ⊗ b_q), Δω."""
    d_att = quat_to_rotvec(quat_multiply(a[2], quat_conjugate(b[2])))
    return np.column_stack([a[0] - b[0], a[1] - b[1], d_att, a[3] - b[3]])
