"""Nearest-neighbour queries on a sampled surface, one tree per point set, reused.

The tree is built once on a point set; the ICP queries it again under a changing scale and
translation without rebuilding it, because for ``s > 0``

    argmin_j |s * p_j + t - x| = argmin_j |p_j - (x - t) / s|

(distances are scaled by ``s``, the ordering is unchanged).
"""

from __future__ import annotations

from contextlib import nullcontext

import numpy as np
from pykdtree.kdtree import KDTree

try:  # optional: without it, queries run on pykdtree's default OpenMP thread count
    from threadpoolctl import ThreadpoolController
except ImportError:  # pragma: no cover - depends on the environment
    ThreadpoolController = None

__all__ = ["PointTree", "one_thread"]

_OPENMP = None
_DEPTH = [0]  # open one-thread contexts (the scorer runs one sample at a time per process)


def one_thread():
    """A context running pykdtree's OpenMP queries on one thread (cheap when nested).

    Measured on the shared 2-core machine (docs/benchmarks.md): a 30k x 30k query takes
    17-23 ms on one thread and 33 ms on two, because OpenMP's spinning threads compete with
    the machine's other work; and ``hoeval score --workers N`` already runs one sample per
    core, where threads inside a query would only oversubscribe the cores. The scorer holds
    one such context over a whole sample, so the queries inside it do not set it again.
    """
    global _OPENMP
    if ThreadpoolController is None or _DEPTH[0]:
        return nullcontext()
    if _OPENMP is None:  # scanning the loaded libraries once (pykdtree's libgomp is loaded)
        _OPENMP = ThreadpoolController().select(user_api="openmp")
    return _Limited(_OPENMP)


class _Limited:
    """``_OPENMP.limit(limits=1)``, counting the nesting depth."""

    def __init__(self, controller):
        self._controller = controller
        self._limit = None

    def __enter__(self):
        self._limit = self._controller.limit(limits=1)
        _DEPTH[0] += 1
        return self

    def __exit__(self, *exc):
        _DEPTH[0] -= 1
        self._limit.restore_original_limits()
        return False


class PointTree:
    """A k-d tree on ``(N, 3)`` float64 points with a scale-translation aware query.

    Parameters
    ----------
    points : (N, 3) float64
        The point set (metres). N >= 1.

    Examples
    --------
    >>> tree = PointTree(np.array([[0.0, 0, 0], [1.0, 0, 0]]))
    >>> sq, idx = tree.query(np.array([[0.9, 0, 0]]))
    >>> int(idx[0]), round(float(sq[0]), 6)
    (1, 0.01)
    """

    def __init__(self, points: np.ndarray):
        pts = np.ascontiguousarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise ValueError(f"points must be a non-empty (N, 3) array, got {pts.shape}")
        self.points = pts
        # pykdtree: exact queries, faster than scipy's cKDTree on one thread for 30k x 30k
        # points (docs/benchmarks.md).
        self._tree = KDTree(pts, leafsize=16)

    def query(self, queries: np.ndarray, scale: float = 1.0,
              shift: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Nearest tree point of each query, the tree being mapped by ``scale * p + shift``.

        Parameters
        ----------
        queries : (M, 3) float64
            Query points (metres).
        scale : float
            Positive scale applied to the tree's points.
        shift : (3,) float64 or None
            Translation applied after the scale.

        Returns
        -------
        sq_dist : (M,) float64
            Squared distance (m^2) to the nearest transformed tree point.
        index : (M,) int64
            Index of that point in ``points``.
        """
        q = np.ascontiguousarray(queries, dtype=np.float64)
        if shift is None and scale == 1.0:
            with one_thread():
                sq, idx = self._tree.query(q, k=1, sqr_dists=True)
            return np.asarray(sq, dtype=np.float64), idx.astype(np.int64)
        if not scale > 0:
            raise ValueError(f"scale must be > 0, got {scale}")
        shift = np.zeros(3) if shift is None else np.asarray(shift, dtype=np.float64)
        with one_thread():
            _, idx = self._tree.query(np.ascontiguousarray((q - shift) / scale), k=1)
        idx = idx.astype(np.int64)
        # Distances recomputed in the query frame, so they equal those of a tree built on the
        # transformed points (to the last bit of the subtraction), not a rescaled value.
        diff = (self.points[idx] * scale + shift) - q
        return np.einsum("ij,ij->i", diff, diff), idx
