"""Fixed-interval Rauch–Tung–Striebel smoother for the closed-loop error-state EKF.

The filter resets its error state (feeds the estimate back into the nominal
state), so consecutive epochs use different error coordinates.  At epoch k,
after the update and before the reset, the error e_k is relative to the
nominal N_k.  The reset e'_k = G_k (e_k − Π_k ê_k) (G_k the reset Jacobian,
Π_k the fed-back components) and the propagation e_{k+1} = Φ_k e'_k + w_k
combine into the affine transition e_{k+1} = A_k e_k + c_k + w_k with
A_k = Φ_k G_k.  The filter stores ê_k, P_k (before the reset), the first 12 rows
of A_k (the sensor states' rows of Φ_k and G_k are those of the identity) and the
prediction ê⁻_{k+1}, P⁻_{k+1} (which already contains c_k); the standard RTS
recursion then runs unchanged in the pre-reset coordinates of every epoch:

    C_k = P_k A_kᵀ (P⁻_{k+1})⁻¹
    ê^s_k = ê_k + C_k (ê^s_{k+1} − ê⁻_{k+1})
    P^s_k = P_k + C_k (P^s_{k+1} − P⁻_{k+1}) C_kᵀ

and the smoothed total state is N_k with ê^s_k removed (for the right-invariant errors exp(−ξ̂^s_k) N_k, positions
from the epoch's origin, and the σ those of the standard errors, T P^s_k Tᵀ at the smoothed state:
:func:`gfnav.filter.model.invariant_correction`, :func:`~gfnav.filter.model.standard_covariance`; G_k is then the
invariant reset's with its origin shift, which the filter puts into A_k).  The means alone need
no covariance: C_k d = P_k A_kᵀ y with P⁻_{k+1} y = d, one solve of a vector
(about a fifth of the time of the pass with the covariances).  The pass is
compiled (numba); :func:`rts_smooth_reference` is its specification in numpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np

from gfnav.compile_cache import announce_compile
from gfnav.filter.error_state import PVA_DIM, ErrorState
from gfnav.filter.model import invariant_correction, standard_covariance
from gfnav.rotation import quat_conjugate, quat_from_rotvec, quat_multiply, quat_to_rotvec
from gfnav.state import Trajectory

if TYPE_CHECKING:
    from gfnav.filter.runner import FilterResult

__all__ = ["Following", "rts_smooth", "rts_smooth_reference", "smooth_batches", "smooth_result"]

#: Epochs per call of the compiled recursion (``progress`` is called between calls).
_BLOCK = 500
#: Time numba takes to compile :func:`_backward_covariances` and :func:`_backward_means` (s; measured on the 2-core
#: machine, issue 13: numba's LU solve is most of it).
COMPILE_SECONDS, MEANS_COMPILE_SECONDS = 9.0, 2.0
_jit = numba.njit(cache=True, nogil=True)


@dataclass(frozen=True)
class Following:
    """What the part of a run after a span of epochs hands back to it (a run smoothed in parts, last part first:
    :func:`smooth_batches`): the transition A (its first rows, as :func:`rts_smooth`), prediction ê⁻, P⁻ of the
    interval from the span's last epoch to the next epoch, the smoothed ê^s, P^s, the nominal [p, v, q, ω] (13,)
    and the origin (3,) of the invariant errors' positions at that next epoch, its sample index, and the filter's
    output at the samples between the two epochs (a :class:`~gfnav.state.Trajectory`)."""

    a: np.ndarray
    x_pred: np.ndarray
    p_pred: np.ndarray
    xs: np.ndarray
    ps: np.ndarray
    nominal: tuple
    origin: np.ndarray
    sample: int
    trajectory: Trajectory


def rts_smooth(x_post, p_post, x_pred, p_pred, a, progress=None, following: Following | None = None,
               covariances: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """RTS pass over K epochs: filtered x_k (K, n), P_k (K, n, n), and for the interval from each epoch to the next
    the prediction x⁻_{k+1} (K − 1, n), P⁻_{k+1} (K − 1, n, n) and the first r rows of the transition A_k
    (K − 1, r, n; its other rows are those of the identity, r = n for any A).  With ``following`` the last epoch's
    interval and the smoothed ê^s, P^s after it are ``following``'s (the run continues).

    Returns the smoothed means (K, n) and covariances (K, n, n), these None without ``covariances`` (the means do
    not need them).  ``progress(j, J)`` is called as the J steps go.  Compiled (:func:`_backward_covariances`,
    :func:`_backward_means`); the specification is :func:`rts_smooth_reference`, which the result equals to
    rounding (a different order of the same exact algebra), not bit for bit.
    """
    x_post, p_post, x_pred, p_pred, a = (np.ascontiguousarray(v, dtype=float) for v in (x_post, p_post, x_pred,
                                                                                        p_pred, a))
    n_ep, n = x_post.shape
    xs, ps = np.empty((n_ep, n)), np.empty((n_ep, n, n)) if covariances else None
    steps = n_ep - 1 if following is None else n_ep
    if following is None:
        xs[-1] = x_post[-1]
        if covariances:
            ps[-1] = p_post[-1]
    else:  # the last epoch, against the part of the run after it
        last = slice(n_ep - 1, n_ep)
        _steps(x_post[last], p_post[last], following.x_pred[None], following.p_pred[None],
               np.ascontiguousarray(following.a[None]), following.xs, following.ps, xs[last],
               None if ps is None else ps[last])
    for hi in range(n_ep - 2, -1, -_BLOCK):  # epoch hi + 1 is smoothed
        block = slice(max(hi + 1 - _BLOCK, 0), hi + 1)
        _steps(x_post[block], p_post[block], x_pred[block], p_pred[block], a[block], xs[hi + 1],
               None if ps is None else ps[hi + 1], xs[block], None if ps is None else ps[block])
        if progress is not None:
            progress(steps - block.start, steps)
    return xs, ps


def _steps(x_post, p_post, x_pred, p_pred, a, x_next, p_next, xs, ps) -> None:
    """RTS steps over J epochs (arrays as :func:`rts_smooth`, each interval's from its epoch, J rows) from the
    smoothed x_next (n,), p_next (n, n) of the epoch after them: xs (J, n) and ps (J, n, n) in place, or the means
    only when ps is None (then p_next is not read)."""
    if ps is None:
        with announce_compile(_backward_means, "the RTS smoother (means)", MEANS_COMPILE_SECONDS):
            _backward_means(x_post, p_post, x_pred, p_pred, a, x_next, xs)
    else:
        with announce_compile(_backward_covariances, "the RTS smoother", COMPILE_SECONDS):
            _backward_covariances(x_post, p_post, x_pred, p_pred, a, x_next, p_next, xs, ps)


@_jit
def _backward_covariances(x_post: np.ndarray, p_post: np.ndarray, x_pred: np.ndarray, p_pred: np.ndarray,
                          a: np.ndarray, x_next: np.ndarray, p_next: np.ndarray, xs: np.ndarray,
                          ps: np.ndarray) -> None:
    """RTS steps k = J − 1 … 0 (arguments as :func:`_steps`): Cᵀ = (P⁻)⁻¹ (A P) by one LU solve (A P from A's
    first r rows), x^s = x + C (x^s_next − x⁻) and P^s = P + C (P^s_next − P⁻) Cᵀ, symmetrised."""
    n_ep, n = x_post.shape
    r = a.shape[1]
    ap = np.empty((n, n))
    for k in range(n_ep - 1, -1, -1):
        x_s, p_s = (xs[k + 1], ps[k + 1]) if k + 1 < n_ep else (x_next, p_next)
        ap[:r] = a[k] @ p_post[k]
        ap[r:] = p_post[k, r:]
        gain_t = np.linalg.solve(p_pred[k], ap)
        gain = np.ascontiguousarray(gain_t.T)
        xs[k] = x_post[k] + gain @ (x_s - x_pred[k])
        pk = p_post[k] + gain @ ((p_s - p_pred[k]) @ gain_t)
        ps[k] = (pk + pk.T) * 0.5


@_jit
def _backward_means(x_post: np.ndarray, p_post: np.ndarray, x_pred: np.ndarray, p_pred: np.ndarray, a: np.ndarray,
                    x_next: np.ndarray, xs: np.ndarray) -> None:
    """RTS steps k = J − 1 … 0 for the means alone (arguments as :func:`_steps`): x^s = x + C d with
    d = x^s_next − x⁻ and C d = P Aᵀ y, y = (P⁻)⁻¹ d by the Cholesky factor L Lᵀ = P⁻ and two triangular solves
    of a vector; no matrix product."""
    n_ep, n = x_post.shape
    r = a.shape[1]
    y, z = np.empty(n), np.empty(n)
    for k in range(n_ep - 1, -1, -1):
        x_s, low = xs[k + 1] if k + 1 < n_ep else x_next, np.linalg.cholesky(p_pred[k])
        for i in range(n):  # L u = d
            acc = x_s[i] - x_pred[k, i]
            for j in range(i):
                acc -= low[i, j] * y[j]
            y[i] = acc / low[i, i]
        for i in range(n - 1, -1, -1):  # Lᵀ y = u
            acc = y[i]
            for j in range(i + 1, n):
                acc -= low[j, i] * y[j]
            y[i] = acc / low[i, i]
        for j in range(n):  # z = Aᵀ y: the first r rows' part, and y itself from the identity rows
            z[j] = y[j] if j >= r else 0.0
        for i in range(r):
            for j in range(n):
                z[j] += a[k, i, j] * y[i]
        for i in range(n):  # x^s = x + P z
            acc = x_post[k, i]
            for j in range(n):
                acc += p_post[k, i, j] * z[j]
            xs[k, i] = acc


def rts_smooth_reference(x_post, p_post, x_pred, p_pred, a) -> tuple[np.ndarray, np.ndarray]:
    """The RTS recursion of the module's docstring, step by step in numpy: the specification of
    :func:`rts_smooth` (arguments as there, without ``following``); the smoothed means (K, n) and covariances
    (K, n, n)."""
    n_ep, n = np.shape(x_post)
    xs, ps = np.empty((n_ep, n)), np.empty((n_ep, n, n))
    xs[-1], ps[-1] = x_post[-1], p_post[-1]
    for k in range(n_ep - 2, -1, -1):
        a_k = np.eye(n)
        a_k[:len(a[k])] = a[k]
        gain = np.linalg.solve(p_pred[k], a_k @ p_post[k]).T
        xs[k] = x_post[k] + gain @ (xs[k + 1] - x_pred[k])
        pk = p_post[k] + gain @ (ps[k + 1] - p_pred[k]) @ gain.T
        ps[k] = (pk + pk.T) * 0.5
    return xs, ps


def smooth_result(result: FilterResult, progress=None, sigma: bool = True) -> tuple[Trajectory, np.ndarray | None]:
    """Smoothed per-sample trajectory and σ (T, 9) of a filter run made with ``smooth=True``.

    At the covariance epochs the smoothed state is exact (nominal minus the
    smoothed error).  Between epochs k_i and k_i+1 the correction of the
    filtered output is interpolated linearly from its value after the update
    at k_i to its value against the prediction at k_i+1 (the output is
    continuous there, it jumps only at the updates); the σ is held.  ``progress`` as in :func:`rts_smooth`.
    Without ``sigma`` the smoothed covariances are not computed (a fraction of the time) and σ is None.
    """
    store = result.smoother
    if store is None:
        raise ValueError("the filter was run without smooth=True")
    return _smooth_span(store, 0, result.epoch_index, result.trajectory, None, progress, sigma)[1:3]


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
        start, smoothed, sigma, xs0, ps0 = _smooth_span(store, 0 if first else 1, own,
                                                        chunk.trajectory.slice(int(own[0]) - chunk.start),
                                                        following)
        yield start, smoothed, sigma
        k = int(own[0])
        following = Following(*(np.copy(v) for v in (store["a"][0], store["x_pred"][0], store["p_pred"][0], xs0,
                                                      ps0, store["nominal"][0], store["origin"][0])),  # not views:
                              # the batch is freed
                              k, chunk.trajectory.slice(0, k - chunk.start))
        del chunk, store  # freed before the next batch's are made
        if progress is not None:
            progress(i + 1, len(batches))


def _smooth_span(store: dict, skip: int, epochs: np.ndarray, trajectory: Trajectory, following: Following | None,
                 progress=None, covariances: bool = True
                 ) -> tuple[int, Trajectory, np.ndarray | None, np.ndarray, np.ndarray | None]:
    """Smooth the epochs ``epochs`` (J,) (sample indices; their ê, P, nominal in ``store``'s x_post, p_post,
    nominal; the intervals from them in store's a, x_pred, p_pred after its first ``skip`` rows, with the last
    one's in ``following`` unless the span ends the run) and the samples from the first epoch to the next epoch
    after the span (to the last epoch when it ends the run), whose filter output is ``trajectory`` (the samples up
    to the last epoch) and ``following.trajectory``.  Returns the first sample, the smoothed trajectory and σ
    (S, 9), and ê^s, P^s at the first epoch (σ and P^s None without ``covariances``)."""
    a, x_pred, p_pred = store["a"][skip:], store["x_pred"][skip:], store["p_pred"][skip:]
    xs, ps = rts_smooth(store["x_post"], store["p_post"], x_pred, p_pred, a, progress, following, covariances)
    nominal, origin, invariant = store["nominal"], store["origin"], store["invariant"]
    k, start = np.asarray(epochs), int(epochs[0])
    if following is not None:
        trajectory = Trajectory.concatenate([trajectory, following.trajectory])
        x_pred, nominal_next = np.vstack([x_pred, following.x_pred[None]]), np.vstack([nominal[1:],
                                                                                      following.nominal[None]])
        origin_next = np.vstack([origin[1:], following.origin[None]])
        xs_next, k_all = np.vstack([xs[1:], following.xs[None]]), np.append(k, following.sample)
    else:
        nominal_next, origin_next, xs_next, k_all = nominal[1:], origin[1:], xs[1:], k
    nom, nom_next = _split(nominal), _split(nominal_next)
    smoothed_states = _remove_error(nom, xs, origin, invariant)
    before_update = _remove_error(nom_next, x_pred, origin_next, invariant)
    local = k - start
    after = [trajectory.position[local], trajectory.velocity[local], trajectory.attitude[local],
             trajectory.angular_rate[local]]
    # The filter output jumps at each epoch's update: interpolate, over the samples of interval (k_i, k_i+1),
    # between the correction of the output after the update at k_i and that of the prediction at k_i+1.
    c_after = _difference(smoothed_states, after)
    c_before = _difference(_remove_error(nom_next, xs_next, origin_next, invariant), before_update)
    samples = start + np.arange(len(trajectory.t))
    seg = np.clip(np.searchsorted(k, samples, side="right") - 1, 0, len(k) - 1)
    nxt = np.minimum(seg, len(c_before) - 1)
    frac = np.where(seg < len(c_before), (samples - k[seg]) / np.maximum(k_all[nxt + 1] - k_all[nxt], 1), 0.0)
    full = (1 - frac[:, None]) * c_after[seg] + frac[:, None] * c_before[nxt]
    es, traj = ErrorState, trajectory
    smoothed = Trajectory(traj.t, traj.position + full[:, es.position], traj.velocity + full[:, es.velocity],
                          quat_multiply(quat_from_rotvec(full[:, es.attitude]), traj.attitude),
                          traj.angular_rate + full[:, es.rate])
    if ps is None:
        return start, smoothed, None, xs[0], None
    if invariant:  # the standard errors' σ at the smoothed state
        p_s, v_s = smoothed_states[0], smoothed_states[1]
        variances = np.array([np.diag(standard_covariance(ps[i], v_s[i], p_s[i] - origin[i])) for i in range(len(k))])
    else:
        variances = np.diagonal(ps, axis1=1, axis2=2)
    sig = np.sqrt(variances[:, :PVA_DIM])
    return start, smoothed, sig[seg], xs[0], ps[0]


def _split(nominal: np.ndarray) -> list:
    """The rows [p, v, q, ω] (K, 13) of nominal states as [p, v, q, ω] (each (K, ·))."""
    return [nominal[:, 0:3], nominal[:, 3:6], nominal[:, 6:10], nominal[:, 10:13]]


def _remove_error(nominal: list, err: np.ndarray, origin: np.ndarray, invariant: bool) -> list:
    """States [p, v, q, ω] (each (K, ·)) with the errors err (K, ≥12) removed: q ← exp(−φ) ⊗ q; for the
    ``invariant`` errors (positions from ``origin`` (K, 3)) exp(−ξ) X
    (:func:`~gfnav.filter.model.invariant_correction`)."""
    p, v, q, w = nominal
    es = ErrorState
    if not invariant:
        return [p - err[:, es.position], v - err[:, es.velocity],
                quat_multiply(quat_from_rotvec(-err[:, es.attitude]), q), w - err[:, es.rate]]
    q_c, v_c, p_c = np.empty_like(q), np.empty_like(v), np.empty_like(p)
    for i in range(len(p)):
        q_c[i], v_c[i], p_rel = invariant_correction(q[i], v[i], p[i] - origin[i], err[i, :PVA_DIM])
        p_c[i] = origin[i] + p_rel
    return [p_c, v_c, q_c, w - err[:, es.rate]]


def _difference(a: list, b: list) -> np.ndarray:
    """Corrections (K, 12) taking states b to states a, in error-state order: Δp, Δv, rotation vector δ
    (a_q = exp(δ) ⊗ b_q), Δω."""
    d_att = quat_to_rotvec(quat_multiply(a[2], quat_conjugate(b[2])))
    return np.column_stack([a[0] - b[0], a[1] - b[1], d_att, a[3] - b[3]])
