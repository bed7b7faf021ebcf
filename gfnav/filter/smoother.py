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

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from gfnav.filter.error_state import PVA_DIM, ErrorState
from gfnav.rotation import quat_conjugate, quat_from_rotvec, quat_multiply, quat_to_rotvec
from gfnav.state import Trajectory

if TYPE_CHECKING:
    from gfnav.filter.runner import FilterResult

__all__ = ["Following", "rts_smooth", "smooth_batches", "smooth_result"]


@dataclass(frozen=True)
class Following:
    """What the part of a run after a span of epochs hands back to it (a run smoothed in parts, last part first:
    :func:`smooth_batches`): the transition A, prediction ê⁻, P⁻ of the interval from the span's last epoch to the
    next epoch, the smoothed ê^s, P^s and the nominal (p, v, q, ω) at that next epoch, its sample index, and the
    filter's output at the samples between the two epochs (a :class:`~gfnav.state.Trajectory`)."""

    a: np.ndarray
    x_pred: np.ndarray
    p_pred: np.ndarray
    xs: np.ndarray
    ps: np.ndarray
    nominal: tuple
    sample: int
    trajectory: Trajectory


def rts_smooth(x_post, p_post, x_pred, p_pred, a, progress=None, following: tuple | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """RTS pass: filtered x_k, P_k (K), predictions x⁻_{k+1}, P⁻_{k+1} and transitions A_k (K−1, or K with
    ``following`` = (ê^s, P^s) of the epoch after the last one).

    Returns the smoothed means (K, n) and covariances (K, n, n); ``progress(j, K − 1)`` is called after step j.
    """
    n_ep = len(x_post)
    xs = np.empty((n_ep, len(x_post[0])))
    ps = np.empty((n_ep,) + np.shape(p_post[0]))
    if following is None:
        xs[-1], ps[-1] = x_post[-1], p_post[-1]
    top = n_ep - 2 if following is None else n_ep - 1
    for k in range(top, -1, -1):
        x_next, p_next = (xs[k + 1], ps[k + 1]) if k + 1 < n_ep else following
        gain = np.linalg.solve(p_pred[k], a[k] @ p_post[k]).T
        xs[k] = x_post[k] + gain @ (x_next - x_pred[k])
        pk = p_post[k] + gain @ (p_next - p_pred[k]) @ gain.T
        ps[k] = (pk + pk.T) * 0.5
        if progress is not None:
            progress(top + 1 - k, top + 1)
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
    return _smooth_span(store, store["a"], result.epoch_index, result.trajectory, None, progress)[1:3]


def smooth_batches(run, batches, progress=None):
    """The smoothed trajectory of a :class:`~gfnav.filter.runner.FilterRun` kept in batches, last batch first:
    for every batch of ``batches`` (its :class:`~gfnav.filter.runner.Checkpoints`) the filter is run again from
    its snapshot keeping the smoother's quantities of that batch only, and the RTS pass continues through it from
    the batch after it.  Yields (first sample, :class:`~gfnav.state.Trajectory`, σ (S, 9)) in reverse order of
    time; together they cover the log, and they equal :func:`smooth_result` of the run made whole.
    ``progress(i, n)`` after batch i of n."""
    following = None
    for i, (chunk, store) in enumerate(batches.rerun(run)):
        own = chunk.epoch_index  # the epochs whose posterior the batch holds (the first batch's from epoch 0)
        first = chunk.start == 0  # later batches' first interval starts at the batch before's last epoch
        start, smoothed, sigma, xs0, ps0 = _smooth_span(store, store["a"] if first else store["a"][1:], own,
                                                        chunk.trajectory.slice(int(own[0]) - chunk.start),
                                                        following)
        yield start, smoothed, sigma
        k = int(own[0])
        following = Following(store["a"][0], store["x_pred"][0], store["p_pred"][0], xs0, ps0, store["nominal"][0],
                              k, chunk.trajectory.slice(0, k - chunk.start))
        if progress is not None:
            progress(i + 1, len(batches))


def _smooth_span(store: dict, a: list, epochs: np.ndarray, trajectory: Trajectory, following: Following | None,
                 progress=None) -> tuple[int, Trajectory, np.ndarray, np.ndarray, np.ndarray]:
    """Smooth the epochs ``epochs`` (J,) (sample indices; their ê, P, nominal in ``store``'s x_post, p_post,
    nominal; the intervals from them in ``a`` and store's x_pred, p_pred, with the last one's in ``following``
    unless the span ends the run) and the samples from the first epoch to the next epoch after the span (to the
    last epoch when it ends the run), whose filter output is ``trajectory`` (the samples up to the last epoch) and
    ``following.trajectory``.  Returns the first sample, the smoothed trajectory and σ (S, 9), and ê^s, P^s at the
    first epoch."""
    x_pred, p_pred = store["x_pred"], store["p_pred"]
    if following is not None:
        x_pred, p_pred = [*x_pred[len(x_pred) - len(a):], following.x_pred], [*p_pred[len(p_pred) - len(a):],
                                                                               following.p_pred]
        a = [*a, following.a]
        trajectory = Trajectory.concatenate([trajectory, following.trajectory])
    else:
        x_pred, p_pred = x_pred[len(x_pred) - len(a):], p_pred[len(p_pred) - len(a):]
    xs, ps = rts_smooth(store["x_post"], store["p_post"], x_pred, p_pred, a, progress,
                        None if following is None else (following.xs, following.ps))
    nominal = store["nominal"]
    nom = [np.array([nm[i] for nm in nominal]) for i in range(4)]
    k, start = np.asarray(epochs), int(epochs[0])
    if following is not None:
        nom_next = [np.vstack([v[1:], np.asarray(following.nominal[i])[None]]) for i, v in enumerate(nom)]
        xs_next, k_all = np.vstack([xs[1:], following.xs[None]]), np.append(k, following.sample)
    else:
        nom_next, xs_next, k_all = [v[1:] for v in nom], xs[1:], k
    smoothed_states = _remove_error(nom, xs)
    before_update = _remove_error(nom_next, np.array(x_pred))
    local = k - start
    after = [trajectory.position[local], trajectory.velocity[local], trajectory.attitude[local],
             trajectory.angular_rate[local]]
    # The filter output jumps at each epoch's update: interpolate, over the samples of interval (k_i, k_i+1),
    # between the correction of the output after the update at k_i and that of the prediction at k_i+1.
    c_after = _difference(smoothed_states, after)
    c_before = _difference(_remove_error(nom_next, xs_next), before_update)
    samples = start + np.arange(len(trajectory.t))
    seg = np.clip(np.searchsorted(k, samples, side="right") - 1, 0, len(k) - 1)
    nxt = np.minimum(seg, len(c_before) - 1)
    frac = np.where(seg < len(c_before), (samples - k[seg]) / np.maximum(k_all[nxt + 1] - k_all[nxt], 1), 0.0)
    full = (1 - frac[:, None]) * c_after[seg] + frac[:, None] * c_before[nxt]
    es, traj = ErrorState, trajectory
    smoothed = Trajectory(traj.t, traj.position + full[:, es.position], traj.velocity + full[:, es.velocity],
                          quat_multiply(quat_from_rotvec(full[:, es.attitude]), traj.attitude),
                          traj.angular_rate + full[:, es.rate])
    sig = np.sqrt(np.stack([np.diagonal(p)[:PVA_DIM] for p in ps]))
    return start, smoothed, sig[seg], xs[0], ps[0]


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
