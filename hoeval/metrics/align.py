"""Scale-translation ICP: one isotropic scale and a 3-D translation, no rotation.

The alignment of the gSDF paper text, Grasping Field and AlignSDF (docs/metrics.md): the
predicted hand's sampled points ``P`` are mapped by ``x -> s * x + t`` onto the GT hand's
points ``G``:

1. initialise by matching the centroids and the RMS radii;
2. match every point of ``s P + t`` to its nearest point of ``G`` and every point of ``G`` to
   its nearest point of ``s P + t`` (both directions);
3. solve the 4-parameter linear least-squares problem over all those pairs in closed form;
4. stop when the RMS pair distance improves by less than ``tol_m`` or after ``max_iter``
   iterations; the best transform seen is returned.

The trees are built once on the untransformed point sets (see :mod:`hoeval.metrics.nn`), and
each iteration's exact searches start from the previous iteration's matches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from hoeval.metrics.nn import PointTree
from hoeval.metrics.surface import NNDistances

__all__ = ["Similarity", "initial_scale_translation", "fit_scale_translation", "fit_matched",
           "scale_translation_icp"]


@dataclass(frozen=True)
class Similarity:
    """``x -> scale * x + shift`` with its fitting record.

    Attributes
    ----------
    scale : float
        Positive isotropic scale.
    shift : (3,) float64
        Translation, metres.
    rms_m : float
        RMS distance over the matched pairs at this transform, metres (NaN if not fitted).
    iterations : int
        ICP iterations run (0 for an identity or a pure initialisation).
    matches : NNDistances or None
        The both-way nearest neighbours at this transform (GT = the fixed set), as
        :func:`hoeval.metrics.surface.nn_distances` computes them, when the ICP found them.
    """

    scale: float
    shift: np.ndarray
    rms_m: float = float("nan")
    iterations: int = 0
    matches: NNDistances | None = None

    @staticmethod
    def identity() -> "Similarity":
        return Similarity(1.0, np.zeros(3))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map ``(N, 3)`` points (metres)."""
        return np.asarray(points, dtype=np.float64) * self.scale + self.shift


def initial_scale_translation(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray]:
    """Scale and shift matching the centroid and the RMS radius of ``src`` to ``dst``.

    Parameters
    ----------
    src, dst : (N, 3), (M, 3) float64
        Point sets, metres.

    Raises
    ------
    ValueError
        When ``src`` has zero spread (all points equal): no scale can be defined.
    """
    c_src, c_dst = src.mean(axis=0), dst.mean(axis=0)
    r_src = np.sqrt(np.mean(np.sum((src - c_src) ** 2, axis=1)))
    r_dst = np.sqrt(np.mean(np.sum((dst - c_dst) ** 2, axis=1)))
    if not r_src > 0:
        raise ValueError("source points have zero spread; cannot fit a scale")
    scale = float(r_dst / r_src)
    return scale, c_dst - scale * c_src


def fit_scale_translation(p: np.ndarray, q: np.ndarray) -> tuple[float, np.ndarray]:
    """Closed-form least squares ``min_{s,t} sum |s p_i + t - q_i|^2`` over paired points.

    Parameters
    ----------
    p, q : (K, 3) float64
        Paired points, K >= 1.

    Returns
    -------
    scale : float
        ``sum((p - p_mean) . (q - q_mean)) / sum |p - p_mean|^2`` (may be <= 0 for
        degenerate pairings; the caller decides).
    shift : (3,) float64
        ``q_mean - scale * p_mean``.

    Examples
    --------
    >>> p = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> s, t = fit_scale_translation(p, 2 * p + [0, 0, 1])
    >>> round(s, 12), t.round(12).tolist()
    (2.0, [0.0, 0.0, 1.0])
    """
    p = np.ascontiguousarray(p, dtype=np.float64)
    q = np.ascontiguousarray(q, dtype=np.float64)
    if p.shape != q.shape or p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"p and q must be equal non-empty (K, 3) arrays, got {p.shape}, {q.shape}")
    return fit_matched(p, q, np.arange(len(p)), np.zeros(0, dtype=np.int64))


def fit_matched(src: np.ndarray, dst: np.ndarray, idx_sd: np.ndarray,
                idx_ds: np.ndarray) -> tuple[float, np.ndarray]:
    """:func:`fit_scale_translation` over both-way matches, without gathering the pairs.

    The pairs are ``(src[i], dst[idx_sd[i]])`` for every ``i`` and ``(src[idx_ds[j]], dst[j])``
    for every ``j``: one ICP iteration's matches. Sums are taken in blocks of 256 terms
    (float64 error like numpy's pairwise sums).
    """
    scale, shift = _fit_kernel(src, dst, np.asarray(idx_sd, dtype=np.int64),
                               np.asarray(idx_ds, dtype=np.int64))
    return float(scale), shift


_BLOCK = 256


@numba.njit(cache=True)
def _pair(src, dst, idx_sd, idx_ds, k):
    """Row indices (into src, dst) of pair ``k``."""
    n1 = idx_sd.shape[0]
    if k < n1:
        return k, idx_sd[k]
    return idx_ds[k - n1], k - n1


@numba.njit(cache=True)
def _fit_kernel(src, dst, idx_sd, idx_ds):
    n = idx_sd.shape[0] + idx_ds.shape[0]
    total = np.zeros(6)          # sum p (3), sum q (3)
    part = np.zeros(6)
    for k in range(n):
        i, j = _pair(src, dst, idx_sd, idx_ds, k)
        for c in range(3):
            part[c] += src[i, c]
            part[3 + c] += dst[j, c]
        if (k + 1) % _BLOCK == 0 or k == n - 1:
            total += part
            part[:] = 0.0
    p_mean, q_mean = total[:3] / n, total[3:] / n
    pp = pq = pp_part = pq_part = 0.0
    for k in range(n):
        i, j = _pair(src, dst, idx_sd, idx_ds, k)
        for c in range(3):
            a = src[i, c] - p_mean[c]
            pp_part += a * a
            pq_part += a * (dst[j, c] - q_mean[c])
        if (k + 1) % _BLOCK == 0 or k == n - 1:
            pp += pp_part
            pq += pq_part
            pp_part = pq_part = 0.0
    scale = pq / pp if pp > 0 else 0.0
    return scale, q_mean - scale * p_mean


def scale_translation_icp(src: PointTree, dst: PointTree, max_iter: int = 100,
                          tol_m: float = 1e-5) -> Similarity:
    """Align ``src`` onto ``dst`` by a scale and a translation (ICP, both-way matches).

    Parameters
    ----------
    src : PointTree
        The predicted points (moved).
    dst : PointTree
        The GT points (fixed).
    max_iter : int
        Iteration cap (100 in the reference procedure).
    tol_m : float
        Stop when the RMS pair distance improves by less than this, metres.

    Returns
    -------
    Similarity
        The transform with the lowest RMS seen, its RMS and the iteration count.
    """
    scale, shift = initial_scale_translation(src.points, dst.points)
    best = Similarity(scale, shift)
    prev = np.inf
    n_pairs = len(src.points) + len(dst.points)
    idx_sd = idx_ds = None
    for it in range(1, int(max_iter) + 1):
        # The previous iteration's matches warm-start the exact searches (same answer).
        sq_sd, idx_sd = dst.query_moved(src, scale, shift, init=idx_sd)
        sq_ds, idx_ds = src.query(dst, scale, shift, init=idx_ds)
        rms = float(np.sqrt((sq_sd.sum() + sq_ds.sum()) / n_pairs))
        if rms < best.rms_m or not np.isfinite(best.rms_m):
            best = Similarity(scale, shift, rms, it, NNDistances(sq_ds, idx_ds, sq_sd, idx_sd))
        if prev - rms < tol_m:
            break
        prev = rms
        new_scale, new_shift = fit_matched(src.points, dst.points, idx_sd, idx_ds)
        if not new_scale > 0:
            break
        scale, shift = new_scale, new_shift
    return Similarity(best.scale, best.shift, best.rms_m, it, best.matches)
