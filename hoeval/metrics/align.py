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

import numpy as np

from hoeval.metrics.nn import PointTree
from hoeval.metrics.surface import NNDistances

__all__ = ["Similarity", "initial_scale_translation", "fit_scale_translation",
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
        Paired points.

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
    p_mean, q_mean = p.mean(axis=0), q.mean(axis=0)
    pc = p - p_mean
    denom = float(np.einsum("ij,ij->", pc, pc))
    scale = float(np.einsum("ij,ij->", pc, q - q_mean)) / denom if denom > 0 else 0.0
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
        p = np.concatenate([src.points, src.points[idx_ds]])
        q = np.concatenate([dst.points[idx_sd], dst.points])
        new_scale, new_shift = fit_scale_translation(p, q)
        if not new_scale > 0:
            break
        scale, shift = new_scale, new_shift
    return Similarity(best.scale, best.shift, best.rms_m, it, best.matches)
