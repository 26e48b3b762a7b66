"""Scale-translation ICP: one isotropic scale and a 3-D translation, no rotation.

The alignment of the gSDF paper text, Grasping Field and AlignSDF (docs/metric-definitions.md#alignment): the
predicted hand's sampled points ``P`` are mapped by ``x -> s * x + t`` onto the GT hand's
points ``G``:

1. initialise by matching the centroids and the RMS radii;
2. match every point of ``s P + t`` to its nearest point of ``G`` and every point of ``G`` to
   its nearest point of ``s P + t`` (both directions);
3. solve the 4-parameter linear least-squares problem over all those pairs in closed form;
4. stop when the RMS pair distance improves by less than ``tol_m``, or (``stop_rms_m > 0``)
   is below ``stop_rms_m``, or after ``max_iter`` iterations; the best transform seen is
   returned, or (``keep="last"``) the one the loop ends with.

gSDF's ``common/utils/solver.py`` (``icp_ts.run_icp_f``, called with ``max_iter=100``) is this
loop with ``stop_rms_m = 0.001`` and ``keep="last"``: its error check comes before the fit of
each iteration, so a prediction whose RMS is below 1 mm at the initialisation keeps the
initialisation, and after the 100th fit the loop ends without measuring it.

The trees are built once on the untransformed point sets (see :mod:`hoprep.geometry.nn`), and
each iteration's exact searches start from the previous iteration's matches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from hoeval.metrics.surface import NNDistances
from hoprep.geometry import PointTree

__all__ = ["Similarity", "initial_scale_translation", "fit_scale_translation", "fit_matched",
           "scale_translation_icp"]

# Terms per partial sum in the compiled reductions (float64 error like numpy's pairwise sums).
_BLOCK = 256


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
    c_src, r_src = _centroid_rms(np.ascontiguousarray(src, dtype=np.float64))
    c_dst, r_dst = _centroid_rms(np.ascontiguousarray(dst, dtype=np.float64))
    if not r_src > 0:
        raise ValueError("source points have zero spread; cannot fit a scale")
    scale = float(r_dst / r_src)
    return scale, c_dst - scale * c_src


def _centroid_rms(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Centroid (3,) and RMS distance to it of (N, 3) points (the fit's blocked sums)."""
    n = len(points)
    mean, _, pp, _ = _fit_sums(points, points, np.arange(n), _NO_PAIRS)
    return mean, float(np.sqrt(pp / n))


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
    p_mean, q_mean, pp, pq = _fit_sums(src, dst, np.asarray(idx_sd, dtype=np.int64),
                                       np.asarray(idx_ds, dtype=np.int64))
    scale = pq / pp if pp > 0 else 0.0
    return float(scale), q_mean - scale * p_mean


_NO_PAIRS = np.zeros(0, dtype=np.int64)


@numba.njit(cache=True)
def _fit_sums(src, dst, idx_sd, idx_ds):
    """Means of both sides of the pairs, and the centred sums ``sum |p - p_mean|^2`` and
    ``sum (p - p_mean) . (q - q_mean)``, over the pairs of :func:`fit_matched`."""
    n1, n2 = idx_sd.shape[0], idx_ds.shape[0]
    n = n1 + n2
    # Pass 1: the means. Pair k is (src[i], dst[j]) with (i, j) = (k, idx_sd[k]) for
    # k < n1, else (idx_ds[k - n1], k - n1).
    total = np.zeros(6)
    for b0 in range(0, n, _BLOCK):
        s0 = s1 = s2 = t0 = t1 = t2 = 0.0
        for k in range(b0, min(b0 + _BLOCK, n)):
            i, j = (k, idx_sd[k]) if k < n1 else (idx_ds[k - n1], k - n1)
            s0 += src[i, 0]
            s1 += src[i, 1]
            s2 += src[i, 2]
            t0 += dst[j, 0]
            t1 += dst[j, 1]
            t2 += dst[j, 2]
        total[0] += s0
        total[1] += s1
        total[2] += s2
        total[3] += t0
        total[4] += t1
        total[5] += t2
    p_mean, q_mean = total[:3] / n, total[3:] / n
    pm0, pm1, pm2 = p_mean[0], p_mean[1], p_mean[2]
    qm0, qm1, qm2 = q_mean[0], q_mean[1], q_mean[2]
    # Pass 2: the centred sums.
    pp = pq = 0.0
    for b0 in range(0, n, _BLOCK):
        bpp = bpq = 0.0
        for k in range(b0, min(b0 + _BLOCK, n)):
            i, j = (k, idx_sd[k]) if k < n1 else (idx_ds[k - n1], k - n1)
            a0, a1, a2 = src[i, 0] - pm0, src[i, 1] - pm1, src[i, 2] - pm2
            bpp += a0 * a0 + a1 * a1 + a2 * a2
            bpq += a0 * (dst[j, 0] - qm0) + a1 * (dst[j, 1] - qm1) + a2 * (dst[j, 2] - qm2)
        pp += bpp
        pq += bpq
    return p_mean, q_mean, pp, pq


def scale_translation_icp(src: PointTree, dst: PointTree, max_iter: int = 100,
                          tol_m: float = 1e-5, stop_rms_m: float = 0.0,
                          keep: str = "best") -> Similarity:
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
    stop_rms_m : float
        Stop when the RMS pair distance is below this, metres (0: never).
    keep : str
        ``best``: the transform of lowest RMS seen; ``last``: the one the loop ends with
        (after ``max_iter`` fits, the last fit, whose matches are then computed once more).

    Returns
    -------
    Similarity
        The kept transform, its RMS and the iteration count.
    """
    scale, shift = initial_scale_translation(src.points, dst.points)
    best_scale, best_shift, best_rms, best_t = scale, shift, np.inf, None
    prev = np.inf
    n_pairs = len(src.points) + len(dst.points)

    def measure(scale, shift, f_sd, f_ds):
        """The both-way matches at ``(scale, shift)`` and their RMS distance."""
        sq_sd, f_sd = dst.query_moved_tree_order(src, scale, shift, f_sd)
        sq_ds, f_ds = src.query_tree_order(dst, scale, shift, f_ds)
        return float(np.sqrt((sq_sd.sum() + sq_ds.sum()) / n_pairs)), (sq_sd, f_sd, sq_ds, f_ds)

    # Everything in the trees' own orders: each iteration's matches warm-start the next
    # searches (same answer), and only the best iteration's are put back in input order.
    f_sd = f_ds = None
    for it in range(1, int(max_iter) + 1):
        rms, matches = measure(scale, shift, f_sd, f_ds)
        _, f_sd, _, f_ds = matches
        if keep == "last" or rms < best_rms or best_t is None:
            best_scale, best_shift, best_rms, best_t = scale, shift, rms, matches
        if prev - rms < tol_m or rms < stop_rms_m:
            break
        prev = rms
        new_scale, new_shift = fit_matched(src.tree_points, dst.tree_points, f_sd, f_ds)
        if not new_scale > 0:
            break
        scale, shift = new_scale, new_shift
    else:
        if keep == "last":  # the loop ran out after a fit it did not measure
            best_rms, best_t = measure(scale, shift, f_sd, f_ds)
            best_scale, best_shift = scale, shift
    sq_sd, f_sd, sq_ds, f_ds = best_t
    sq_pg, idx_pg = dst.in_input_order(src, sq_sd, f_sd)
    sq_gp, idx_gp = src.in_input_order(dst, sq_ds, f_ds)
    return Similarity(best_scale, best_shift, best_rms, it,
                      NNDistances(sq_gp, idx_gp, sq_pg, idx_pg))
