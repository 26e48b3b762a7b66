"""Per-sample context: the loaded arrays plus everything the families share, computed once.

The metric families are pure functions over arrays; this context is the one place that turns a
loaded GT / prediction pair into those arrays, lazily and cached, so that each surface is
sampled once, each point set gets one k-d tree, the hand ICP runs once, and every family that
needs them reuses them.

A family that cannot compute a metric raises :class:`Unavailable`; :meth:`SampleContext.guard`
turns that into NaN values and a status reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np

from hoeval.io import Mesh, Sample
from hoeval.metrics.align import Similarity, scale_translation_icp
from hoeval.metrics.conventions import Conventions
from hoeval.metrics.surface import NNDistances, nn_distances
from hoeval.metrics.volume import IouSamples, iou_samples
from hoprep.errors import HoprepError
from hoprep.geometry import InsideTest, MeshDistance, PointTree, face_normals, sample_surface
from hoprep.seeding import rng_for

__all__ = ["Unavailable", "Surface", "SampleContext", "sample_points"]

PARTS = ("hand", "obj")
WHO = ("gt", "pred")


class Unavailable(Exception):
    """A metric cannot be computed for this sample.

    ``from_input`` is True when the cause is an unavailable input, whose problem the status
    already names (so the reason is not repeated per metric); ``shared`` when the cause is a
    shared step (the alignment) whose reason is stated once, not once per metric.
    """

    def __init__(self, reason: str, from_input: bool = False, shared: bool = False):
        super().__init__(reason)
        self.reason = reason
        self.from_input = from_input
        self.shared = shared


@dataclass(frozen=True)
class Surface:
    """Area-uniform samples of a mesh: ``tree`` on the (N, 3) points, (N, 3) unit ``normals``."""

    tree: PointTree
    normals: np.ndarray

    @property
    def points(self) -> np.ndarray:
        return self.tree.points


def sample_points(mesh: Mesh, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` area-uniform surface points (N, 3) and the unit normals of their faces (N, 3)."""
    unit, area = face_normals(mesh.vertices, mesh.faces)
    points, face = sample_surface(mesh.vertices, mesh.faces, n, rng, areas=area)
    # In the sampler's order: the k-d tree groups the points by place itself.
    # Zero-area faces are never sampled (inverse-CDF draw), so every normal here is unit.
    return points, unit[face]


class SampleContext:
    """GT and prediction of one sample, with cached shared intermediate results.

    Parameters
    ----------
    id : str
    gt, pred : hoeval.io.Sample
    conventions : Conventions
    """

    def __init__(self, id: str, gt: Sample, pred: Sample, conventions: Conventions):
        self.id = id
        self.gt = gt
        self.pred = pred
        self.conv = conventions
        self.reasons: list[str] = []
        #: Per-part curves left by families for the summary (``{"hand": (K,) array}``).
        self.curves: dict[str, np.ndarray] = {}
        self._cache: dict = {}

    def _cached(self, key, make: Callable):
        if key not in self._cache:
            try:
                self._cache[key] = make()
            except Unavailable as exc:
                self._cache[key] = exc
        value = self._cache[key]
        if isinstance(value, Unavailable):
            raise value
        return value

    # -- inputs -------------------------------------------------------------------------
    def item(self, who: str, name: str):
        """An input array or mesh (``who`` in gt/pred, ``name`` a Sample field)."""
        side = self.gt if who == "gt" else self.pred
        value = getattr(side, name)
        if value is None:
            raise Unavailable(f"{who} {name}", from_input=True)
        return value

    def mesh(self, who: str, part: str) -> Mesh:
        """A mesh with a surface: a zero-area one (every face degenerate) is unavailable to
        every metric, with a reason naming it (its distances and contact would be made up)."""
        mesh = self.item(who, part)

        def area() -> float:
            return float(face_normals(mesh.vertices, mesh.faces)[1].sum())
        if not self._cached(("area", who, part), area) > 0:
            raise Unavailable(f"{who} {part}_mesh: zero surface area (every face is degenerate)",
                              shared=True)
        return mesh

    # -- shared intermediate results ----------------------------------------------------
    def surface(self, who: str, part: str) -> Surface:
        """Surface samples of a mesh, seeded by (seed, id, who, part): reproducible."""
        def make():
            mesh = self.mesh(who, part)
            rng = rng_for(self.conv.seed, f"hoeval/surface/{self.id}/{who}_{part}")
            points, normals = sample_points(mesh, self.conv.n_points, rng)
            return Surface(PointTree(points), normals)
        return self._cached(("surface", who, part), make)

    def _align_source(self, part: str) -> str:
        """Whose ICP transform ``part`` receives: the hand's under scale-translation."""
        return "hand" if self.conv.align == "scale-translation" else part

    def alignment(self, part: str) -> Similarity:
        """The transform applied to the predicted ``part`` under the align convention."""
        if self.conv.align == "none":
            return Similarity.identity()
        source = self._align_source(part)

        def make():
            try:
                pred = self.surface("pred", source)
                gt = self.surface("gt", source)
            except Unavailable as exc:
                why = f"{part} not scored: {self.conv.align} alignment needs the {exc.reason}"
                raise Unavailable(why, from_input=exc.from_input and source == part,
                                  shared=True) from exc
            return scale_translation_icp(pred.tree, gt.tree, self.conv.icp_max_iter,
                                         self.conv.icp_tol_m, self.conv.icp_stop_rms_m,
                                         self.conv.icp_keep)
        return self._cached(("alignment", source), make)

    def contact_frame(self) -> Similarity:
        """The transform the contact family measures the predicted pair in.

        Identity under ``contact_frame="raw"`` or ``align="none"``; else the hand's alignment,
        applied to both meshes (gSDF's ``recon.py`` writes the hand and the object moved by
        the hand's ICP transform, and ``eval_contact.py`` reads those).
        """
        if self.conv.contact_frame == "raw" or self.conv.align == "none":
            return Similarity.identity()
        try:
            return self.alignment("hand")
        except Unavailable as exc:
            raise Unavailable(f"contact not scored in the aligned frame: {exc.reason}",
                              from_input=exc.from_input, shared=True) from exc

    def winding(self, who: str, part: str, points: np.ndarray) -> np.ndarray:
        """(N,) float64 generalised winding numbers of ``points`` on a mesh (the ``libigl``
        inside test's).

        Exact integers on a closed mesh; on an open one the exact solid-angle sum, as
        libigl's default signed distance computes it (its fast approximation differs near
        the surface): :meth:`hoprep.geometry.inside.InsideTest.winding` with ``exact_open``.
        """
        return self.inside_test(who, part).winding(points, exact_open=True)

    def distances(self, part: str) -> NNDistances:
        """Both-way nearest neighbours between GT and aligned predicted surface of ``part``."""
        def make():
            gt, pred = self.surface("gt", part), self.surface("pred", part)
            align = self.alignment(part)
            if align.matches is not None and self._align_source(part) == part:
                return align.matches  # the ICP's matching at its result is this computation
            return nn_distances(gt.tree, pred.tree, align.scale, align.shift)
        return self._cached(("distances", part), make)

    def iou_samples(self, part: str) -> IouSamples:
        """The IoU samples of ``part`` (seeded by (seed, id, part)) in the aligned frame."""
        def make():
            gt, pred = self.mesh("gt", part), self.mesh("pred", part)
            align = self.alignment(part)
            rng = rng_for(self.conv.seed, f"hoeval/iou/{self.id}/{part}")
            return iou_samples(pred.vertices, gt.vertices, align.scale, align.shift,
                               self.conv.iou_points, rng)
        return self._cached(("iou_samples", part), make)

    def inside_test(self, who: str, part: str) -> InsideTest:
        """The reusable inside test of a mesh (exact winding number when it is closed); the GT
        object's is its repaired mesh where the export has one (``Sample.obj_solid``)."""
        def make():
            solid = getattr(self.gt, "obj_solid", None) if (who, part) == ("gt", "obj") else None
            mesh = solid if solid is not None else self.mesh(who, part)
            return InsideTest(mesh.vertices, mesh.faces)
        return self._cached(("inside_test", who, part), make)

    def inside(self, who: str, part: str, points: np.ndarray) -> np.ndarray:
        """(N,) bool: generalised winding number ``|w| >= 0.5`` of ``points`` on a mesh.

        The mesh's :class:`hoprep.geometry.inside.InsideTest`, built once per mesh: the exact
        winding number on a closed mesh, libigl's fast winding number on an open one.
        """
        return self.inside_test(who, part)(points)

    def iou_inside(self, who: str, part: str, points: np.ndarray) -> np.ndarray:
        """(N,) bool: the IoU's inside test of the ``iou_inside`` convention.

        ``winding-number``: :meth:`inside`. ``parity``: an odd number of surface crossings
        along a ray (Occupancy Networks' ``check_mesh_contains``), which on a closed mesh is
        an odd winding number (each crossing adds +-1, so the count and the signed sum have
        the same parity): a region a self-overlapping hand covers twice is outside. On an
        open mesh the crossing count depends on the ray; :meth:`inside` is used there.
        """
        test = self.inside_test(who, part)
        if self.conv.iou_inside == "parity" and test.exact:
            return test.winding_number(points) % 2 != 0
        return self.inside(who, part, points)

    def surface_distance_bound(self, who: str, part: str, points: np.ndarray) -> np.ndarray:
        """(N,) upper bounds of the points' distances to a mesh's surface, metres.

        The distance to the nearest of the mesh's surface samples when they exist (the
        surface families drew them), else to the nearest vertex (a tree built once).
        """
        surface = self._cache.get(("surface", who, part))
        if isinstance(surface, Surface):
            tree = surface.tree
        else:
            tree = self._cached(("vertex_tree", who, part),
                                lambda: PointTree(self.mesh(who, part).vertices))
        sq, _ = tree.query(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        return np.sqrt(sq)

    def mesh_distance(self, who: str, part: str) -> MeshDistance:
        """A reusable distance / inside-test structure on a mesh (NEGATIVE INSIDE).

        Built for few queries: under the inside-test conventions other than the winding
        number, the contact family asks it for the hand vertices and the grid points inside
        the hand, thousands of points at most, where building the faster BVH would cost
        more. (Under the default convention the depth needs no such structure:
        :func:`hoprep.geometry.farthest_surface_distance`.)
        """
        def make():
            mesh = self.mesh(who, part)
            return MeshDistance(mesh.vertices, mesh.faces, sign_method=self.conv.inside_test,
                                few_queries=True)
        return self._cached(("mesh_distance", who, part), make)

    # -- failure handling ---------------------------------------------------------------
    def guard(self, names: Iterable[str], compute: Callable[[], dict]) -> dict:
        """Run ``compute() -> {name: value}``; on failure NaN for ``names`` and a reason.

        ``Unavailable`` (an input is missing), ``ValueError`` and ``HoprepError``
        (degenerate geometry) are per-sample conditions; anything else is a bug and
        propagates (the runner then records the whole sample as failed).
        """
        names = tuple(names)
        try:
            values = compute()
        except Unavailable as exc:
            if exc.from_input:
                pass  # the status already names the unavailable input
            elif exc.shared:
                self.reasons.append(exc.reason)
            else:
                self.reasons.append(f"{'/'.join(names)}: {exc.reason}")
            return {n: float("nan") for n in names}
        except (ValueError, HoprepError) as exc:
            self.reasons.append(f"{'/'.join(names)}: {exc}")
            return {n: float("nan") for n in names}
        return {n: float(values[n]) for n in names}
