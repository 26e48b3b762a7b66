"""Nearest-neighbour queries on a sampled surface, one tree per point set, reused.

The tree is built once on a point set; the ICP queries it again under a changing scale and
translation without rebuilding it, because for ``s > 0``

    argmin_j |s * p_j + t - x| = argmin_j |p_j - (x - t) / s|

(distances are scaled by ``s``, the ordering is unchanged).

Queries are exact. When the queries are themselves a :class:`PointTree`'s points (every
Chamfer match is), they are answered a leaf at a time (:mod:`hoprep.geometry._kdtree`), and
a previous match can be passed as a warm start (``init``): the ICP's next iteration moves
every point a little, so last iteration's partner bounds the search tightly.
"""

from __future__ import annotations

from contextlib import nullcontext

import numpy as np

from hoprep.geometry import _kdtree

try:  # optional: without it, OpenMP libraries run on their default thread count
    from threadpoolctl import ThreadpoolController
except ImportError:  # pragma: no cover - depends on the environment
    ThreadpoolController = None

__all__ = ["PointTree", "one_thread"]

_OPENMP = None
_DEPTH = [0]  # open one-thread contexts (the scorer runs one sample at a time per process)


def one_thread():
    """A context limiting the loaded OpenMP libraries to one thread (cheap when nested).

    ``hoeval score --workers N`` runs one sample per core, where threads inside a library
    call would only oversubscribe the cores (an OpenMP library's queries on two threads are
    slower than on one when every core already runs a sample).
    The toolkit's own kernels are single-threaded; the context stays for the libraries
    loaded beside them. The scorer holds one over a whole sample, so the calls inside it do
    not set it again.
    """
    global _OPENMP
    if ThreadpoolController is None or _DEPTH[0]:
        return nullcontext()
    if _OPENMP is None:  # scanning the loaded libraries once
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
    """A k-d tree on ``(N, 3)`` float64 points with scale-translation aware queries.

    Parameters
    ----------
    points : (N, 3) float64
        The point set (metres), finite. N >= 1.
    leaf_size : int
        Points per leaf at most; a leaf is also the block of queries this set's points are
        answered in when they query another tree (default 16).

    Examples
    --------
    >>> tree = PointTree(np.array([[0.0, 0, 0], [1.0, 0, 0]]))
    >>> sq, idx = tree.query(np.array([[0.9, 0, 0]]))
    >>> int(idx[0]), round(float(sq[0]), 6)
    (1, 0.01)
    """

    def __init__(self, points: np.ndarray, leaf_size: int = 16):
        pts = np.ascontiguousarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise ValueError(f"points must be a non-empty (N, 3) array, got {pts.shape}")
        if not np.isfinite(pts).all():
            raise ValueError("points must be finite (NaN or inf found)")
        if leaf_size < 1:
            raise ValueError(f"leaf_size must be >= 1, got {leaf_size}")
        self.points = pts
        (self._tree_points, self._order, self._lo, self._hi, self._start, self._end,
         self._left, self._depth) = _kdtree.build(pts, int(leaf_size))
        self._rank = np.empty_like(self._order)
        self._rank[self._order] = np.arange(len(self._order))
        self._blocks = _kdtree.query_blocks(self._start, self._end, self._left)

    def query(self, queries: "np.ndarray | PointTree", scale: float = 1.0,
              shift: np.ndarray | None = None, *,
              init: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Nearest tree point of each query, the tree being mapped by ``scale * p + shift``.

        Parameters
        ----------
        queries : (M, 3) float64 or PointTree
            Query points (metres), or a tree whose points are the queries (faster: its
            leaves are the query blocks; an array is given a tree of its own first).
        scale : float
            Positive scale applied to the tree's points.
        shift : (3,) float64 or None
            Translation applied after the scale.
        init : (M,) int64 or None
            Optional warm start: any index into ``points`` per query (a previous match).
            It only bounds the search, so the answer is the same with or without it.

        Returns
        -------
        sq_dist : (M,) float64
            Squared distance (m^2) to the nearest transformed tree point.
        index : (M,) int64
            Index of that point in ``points``.
        """
        qtree = queries if isinstance(queries, PointTree) else PointTree(queries)
        init_t = self._init_in_tree_order(qtree, init)
        return self.in_input_order(qtree, *self.query_tree_order(qtree, scale, shift, init_t))

    def query_moved(self, queries: "PointTree", scale: float = 1.0,
                    shift: np.ndarray | None = None, *,
                    init: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Nearest tree point of each point of ``queries`` mapped by ``scale * q + shift``.

        The mirror of :meth:`query`: here the queries move and the tree stays. Parameters
        and returns as there; distances are measured to the moved queries.
        """
        init_t = self._init_in_tree_order(queries, init)
        return self.in_input_order(
            queries, *self.query_moved_tree_order(queries, scale, shift, init_t))

    def query_tree_order(self, queries: "PointTree", scale: float = 1.0,
                         shift: np.ndarray | None = None,
                         init: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`query` with every array in tree order: no reordering on either side.

        ``init`` and the returned indices are positions in this tree's :attr:`tree_points`;
        ``init`` and both returned arrays run over ``queries.tree_points``. For a loop that
        passes each answer back as the next warm start (the ICP).
        """
        scale, shift = _check_similarity(scale, shift)
        # Searched in the tree's frame at (x - t) / s (exact for the identity); distances
        # reported in the query frame, |(s p + t) - x|, so they equal those of a tree built
        # on the transformed points (to the last bit of the subtraction), not a rescaled value.
        return self._match(queries, 1.0, -shift, scale, scale, shift, 1.0, _ZERO, init)

    def query_moved_tree_order(self, queries: "PointTree", scale: float = 1.0,
                               shift: np.ndarray | None = None,
                               init: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`query_moved` with every array in tree order (as :meth:`query_tree_order`)."""
        scale, shift = _check_similarity(scale, shift)
        return self._match(queries, scale, shift, 1.0, 1.0, _ZERO, scale, shift, init)

    @property
    def tree_points(self) -> np.ndarray:
        """The points in tree order: ``tree_points[k] == points[order[k]]``."""
        return self._tree_points

    @property
    def order(self) -> np.ndarray:
        """``(N,)`` int64: the input index of each point in tree order."""
        return self._order

    def _init_in_tree_order(self, qtree: "PointTree", init) -> np.ndarray | None:
        """A warm start in input order (query -> point) as tree positions on both sides."""
        if init is None:
            return None
        init = np.asarray(init, dtype=np.int64)
        if init.shape != (len(qtree.points),) or init.min() < 0 \
                or init.max() >= len(self.points):
            raise ValueError(f"init must be {len(qtree.points)} indices into "
                             f"{len(self.points)} points")
        return self._rank[init[qtree._order]]

    def in_input_order(self, qtree: "PointTree", sq_t: np.ndarray,
                       found_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tree-order answers for ``qtree``'s points as :meth:`query` returns them."""
        sq = np.empty_like(sq_t)
        sq[qtree._order] = sq_t
        index = np.empty_like(found_t)
        index[qtree._order] = self._order[found_t]
        return sq, index

    def _match(self, qtree: "PointTree", mul, add, div, tree_scale, tree_shift, q_scale,
               q_shift, init) -> tuple[np.ndarray, np.ndarray]:
        """Search at ``(q * mul + add) / div``; report ``|(p s_t + t_t) - (q s_q + t_q)|^2``."""
        if not (mul == 1.0 and div == 1.0 and not add.any()):
            lo, hi = qtree._lo[0], qtree._hi[0]   # the queries' box bounds every query
            with np.errstate(over="ignore", invalid="ignore"):
                corners = (np.stack([lo, hi]) * mul + add) / div
            if not np.isfinite(corners).all():
                raise ValueError("transformed queries are not finite (scale or shift too large)")
        if init is None:
            init = _NO_INIT
        elif (init := np.asarray(init)).shape != (len(qtree.points),) \
                or init.dtype != np.int64 or init.min() < 0 or init.max() >= len(self.points):
            raise ValueError(f"init must be {len(qtree.points)} int64 tree positions into "
                             f"{len(self.points)} points")
        return _kdtree.match(self._tree_points, self._lo, self._hi, self._start, self._end,
                             self._left, self._depth, qtree._tree_points, *qtree._blocks,
                             float(mul), add, float(div), float(tree_scale), tree_shift,
                             float(q_scale), q_shift, init)


_ZERO = np.zeros(3)
_NO_INIT = np.zeros(0, dtype=np.int64)


def _check_similarity(scale: float, shift: np.ndarray | None) -> tuple[float, np.ndarray]:
    scale = float(scale)
    if not (scale > 0 and np.isfinite(scale)):
        raise ValueError(f"scale must be finite and > 0, got {scale}")
    shift = np.zeros(3) if shift is None else np.asarray(shift, dtype=np.float64).reshape(3)
    if not np.isfinite(shift).all():
        raise ValueError(f"shift must be finite, got {shift}")
    return scale, shift
