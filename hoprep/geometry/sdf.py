"""Exact signed distance from points to a triangle mesh (NEGATIVE INSIDE), and inside tests.

Method (chosen by measurement, see docs/geometry.md):

1. closest triangle: fcpw's vectorised BVH query (float32, on coordinates centred on the
   mesh so that float32 spacing stays small), on the points sorted along a Morton curve,
   from one Python thread (fcpw's binding holds the GIL: Python threads gain nothing; the
   call itself runs fcpw's threads on the process's cores), the triangle
   indices read from the ``primitive_index`` of each result (the binding has no array
   output);
   (or, given a :class:`hoprep.geometry.TriangleTree` as ``closest_triangles``, that
   tree's exact float64 closest triangle: ``build-sdf-samples`` does so for object models);
2. closest point and distance: recomputed exactly in float64 on that triangle;
3. sign: for a closed, edge-manifold, consistently oriented mesh, the angle-weighted
   pseudo-normal of the closest feature (face, edge or vertex; Baerentzen & Aanaes 2005),
   which is exact for such meshes and nearly free ("pseudonormal"). If such a mesh
   intersects itself or has nested/overlapping shells, points whose closest face is on or
   next to a crossing or buried sheet take the winding-number sign instead
   ("pseudonormal+winding-number"). An open mesh whose boundary loops close with fans
   (:func:`hoprep.geometry._topology.cap_faces`) takes the capped mesh's pseudo-normal sign
   where the caps provably cannot move its winding number across the threshold
   (:meth:`MeshDistance._cap_certain`), and the winding number elsewhere
   ("capped-pseudonormal+winding-number"). For any other mesh (non-manifold, double-sided
   faces), the generalised winding number (libigl's fast winding number; inside where
   ``|w| >= 0.5``; "winding-number").

The method actually used is reported in ``SignedDistance.method`` so that output metadata
can state it. Note trimesh's ``signed_distance`` is positive inside; this module's is not.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from operator import attrgetter

import fcpw
import igl
import numpy as np

from hoprep.errors import InputError
from hoprep.geometry import _topology
from hoprep.geometry._arrays import as_mesh, as_points, bounds, face_normals, morton_order
from hoprep.geometry._triangle import TriangleTable

__all__ = ["CAPPED", "HYBRID", "PSEUDONORMAL", "WINDING_NUMBER", "FastWindingNumber", "MeshDistance",
           "SignedDistance", "WINDING_MARGIN", "Welding", "contains", "signed_distance",
           "winding_number"]

PSEUDONORMAL = "pseudonormal"
WINDING_NUMBER = "winding-number"
HYBRID = "pseudonormal+winding-number"
CAPPED = "capped-pseudonormal+winding-number"
_SIGN_METHODS = ("auto", PSEUDONORMAL, WINDING_NUMBER)
# Points per chunk of a query. Chunks of 8,192 keep every temporary small enough for the
# allocator to recycle: with 16,384 or more, each 40,000-point query took ~1,200-2,100
# fresh pages from the kernel (minor page faults), 3-7 ms of system time on the bench.
_CHUNK_POINTS = 8192
#: Distance of a guessed winding number from the inside threshold (0.5) below which
#: :meth:`MeshDistance.contains` asks the mesh's own winding number instead.
WINDING_MARGIN = 0.25


@dataclass(frozen=True)
class SignedDistance:
    """Signed distances of N points to a mesh.

    Attributes
    ----------
    distance : (N,) float64
        Signed distance, in the mesh's units; NEGATIVE INSIDE, positive outside, 0 on it.
    closest_point : (N, 3) float64
        The closest point on the surface.
    face : (N,) int64
        Index of the triangle holding the closest point. On a closed mesh, where that point
        is a vertex or an edge (every triangle touching it is then equally near), the
        lowest-numbered triangle touching it, whichever the closest-triangle query found
        (:meth:`MeshDistance.signed_distance`).
    method : str
        How the sign was decided: ``"pseudonormal"``, ``"pseudonormal+winding-number"``,
        ``"capped-pseudonormal+winding-number"`` or ``"winding-number"`` (see the module
        docstring).
    """

    distance: np.ndarray
    closest_point: np.ndarray
    face: np.ndarray
    method: str


class MeshDistance:
    """Distance queries against one triangle mesh, built once and queried many times.

    Parameters
    ----------
    vertices : (V, 3) float
        Vertex positions (metres, or normalised units; results are in the same unit).
    faces : (F, 3) int
        Triangles, counter-clockwise seen from outside.
    sign_method : {"auto", "pseudonormal", "winding-number"}
        ``"auto"`` (default) uses the pseudo-normal when the mesh is closed and consistently
        oriented (after welding vertices at equal positions), the capped mesh's where an
        open mesh's boundary loops close with fans and the caps cannot change the side,
        else the winding number;
        ``"winding-number"`` forces the winding number. The method finally used (with the
        self-intersection fallback) is in :attr:`sign_method` and in every result.
    few_queries : bool
        Build for a few hundred query points rather than tens of thousands: fcpw's BVH is
        split at the centre of the longest axis (built 2-3x faster than the surface-area
        heuristic, queried a little slower), and the float64 triangle table is made at each
        query for the faces found only. The same distances either way, but for the last
        bit where a point is equally near two faces and the other BVH picks the other one
        (``hoeval`` uses it for the hand vertices inside an object).
    suspect : (F,) bool or None
        The faces near which the winding number decides the sign of a closed mesh, as
        :attr:`suspect` gave them for this mesh before (a cache: finding them is most of the
        build, pymeshlab's self-intersection search); None (default) finds them.
    topology : Welding or None
        The welding and edge twins of a mesh with the same faces, as :attr:`topology` gave
        them before (a cache for many poses of one model). Used only if it welds *these*
        vertices exactly as :func:`numpy.unique` would (every vertex equal to its
        representative, the representatives distinct), else recomputed: the results are
        bit for bit those of a build without it.
    winding_guess : callable or None
        A winding number of *another* copy of this mesh ((N, 3) points in this mesh's frame
        -> (N,) float64; one model's hierarchy reused across its poses, the points mapped into
        its frame). The inside test takes its answer where it is at least
        :data:`WINDING_MARGIN` from the threshold, and this mesh's own winding number (built
        on the first such point) elsewhere: the same answers as without it, as long as the
        two approximations differ by less than the margin (``build-sdf-samples`` evaluates
        its guess a little coarser: the two differed by at most 0.036 on the pipeline
        benchmark's open meshes, docs/benchmarks.md).
    closest_triangles : TriangleTree or None
        An exact closest-triangle tree of *these* vertices and faces
        (:class:`hoprep.geometry.TriangleTree`, e.g. ``moved`` from another pose of the
        same model, as ``build-sdf-samples`` does for an object model's pairs): the queries
        use it instead of fcpw, and no fcpw hierarchy is built. Its closest triangle is the
        float64 least distance, where fcpw's float32 pick can take a triangle up to ~1e-7
        farther (docs/geometry.md).

    Examples
    --------
    >>> import trimesh
    >>> box = trimesh.creation.box(extents=(2, 2, 2))
    >>> md = MeshDistance(box.vertices, box.faces)
    >>> res = md.signed_distance([[0, 0, 0.5], [0, 0, 3.0]])
    >>> res.distance.round(6).tolist(), res.method
    ([-0.5, 2.0], 'pseudonormal')
    """

    def __init__(self, vertices, faces, sign_method: str = "auto", few_queries: bool = False,
                 suspect: np.ndarray | None = None, topology: Welding | None = None,
                 winding_guess=None, closest_triangles=None):
        if sign_method not in _SIGN_METHODS:
            raise InputError(None, f"sign_method must be one of {_SIGN_METHODS}, got {sign_method!r}")
        self.vertices, self.faces = as_mesh(vertices, faces)
        self._suspect = None
        # the faces that cross another or are buried (a closed mesh's own build), and their
        # welded vertices: the sign of a point is checked where its closest feature touches one
        self._flagged = self._flagged_vertex = None
        self._topology = None
        self._winding = None  # built on the first winding-number query
        self._winding_guess = winding_guess
        #: True when the welded mesh is closed, edge-manifold and consistently oriented;
        #: None when not examined (a forced winding-number sign does not need the topology).
        self.closed = None
        self.sign_method = WINDING_NUMBER
        self._caps = None   # (centres (L, 3), radii (L,), areas (L,)) of a capped open mesh
        self._outward = False   # a closed mesh of positive volume
        if sign_method != WINDING_NUMBER:
            self._topology = _welding(self.vertices, self.faces, topology)
            welded_vertices = self.vertices[self._topology.representative]
            self._welded, twins = self._topology.faces, self._topology.twins
            self.closed = twins is not None
            if sign_method == PSEUDONORMAL and not self.closed:
                raise InputError(None, "the pseudo-normal sign needs a closed, consistently "
                                 "oriented mesh; use sign_method='winding-number' or 'auto'")
            if self.closed:
                self._prepare_pseudonormals(welded_vertices, twins, suspect)
            elif self._topology.caps is not None:
                self._prepare_capped(welded_vertices, suspect)
        self._tree = closest_triangles
        if closest_triangles is None:
            self._build_scene(few_queries)
        elif closest_triangles.n_faces != len(self.faces):
            raise InputError(None, f"closest_triangles has {closest_triangles.n_faces} faces, "
                                   f"the mesh {len(self.faces)}")
        #: None with ``few_queries``: each query tabulates the faces it found.
        self._triangles = None if few_queries and closest_triangles is None \
            else TriangleTable(self.vertices, self.faces)

    def _build_scene(self, few_queries: bool) -> None:
        """fcpw's hierarchy of the mesh (float32, on coordinates centred on the mesh so that
        their spacing stays small)."""
        lo, hi = bounds(self.vertices)
        self._center = 0.5 * (lo + hi)
        self._scene = fcpw.scene_3D()
        self._scene.set_object_count(1)
        self._scene.set_object_vertices(
            np.asfortranarray(self.vertices - self._center, dtype=np.float32), 0)
        self._scene.set_object_triangles(np.asfortranarray(self.faces, dtype=np.int32), 0)
        self._scene.build(fcpw.aggregate_type.bvh_longest_axis_center if few_queries
                          else fcpw.aggregate_type.bvh_surface_area, True)

    def _prepare_pseudonormals(self, welded_vertices: np.ndarray, twins: np.ndarray,
                               suspect: np.ndarray | None, capped: tuple | None = None) -> None:
        """The feature normals and the faces signed by the winding number instead; with
        ``capped`` (the open mesh's vertices and faces with its caps, welded, and the
        capped mesh's winding number), those of the capped mesh, for this mesh's faces."""
        n_faces = len(self.faces)
        if capped is None:
            normal_v, normal_f = welded_vertices, self._welded
            # the volume of the unwelded copy: equal positions, the same sums
            volume = _topology.signed_volume(self.vertices, self.faces)
        else:
            normal_v, normal_f, capped_winding = capped
            volume = _topology.signed_volume(normal_v, normal_f)
        face_n, edge_n, vertex_n = _topology.pseudo_normals(normal_v, normal_f, twins)
        # A closed mesh whose faces all point inwards: the enclosed region is still inside,
        # so the normals are turned to point outwards.
        self._flip = -1.0 if volume < 0 else 1.0
        self._outward = volume > 0
        # the sign test reads the pseudo-normal of each point's closest feature from these
        self._normals = face_n, edge_n, vertex_n
        if suspect is None and capped is not None:
            suspect = _topology.suspect_faces(normal_v, normal_f, normal_f, self._flip,
                                              winding=capped_winding, twins=twins)[:n_faces]
        elif suspect is None:
            # its probes build the mesh's winding-number hierarchy, kept for the sign queries
            flagged = _topology.flagged_faces(self.vertices, self.faces, self._welded, self._flip,
                                              winding=self.winding_number, twins=twins)
            suspect = _topology.one_ring(flagged, self._welded)
            if flagged.any():
                self._flagged = flagged
                self._flagged_vertex = _topology.corners_of(flagged, self._welded)
        elif np.shape(suspect) != (len(self.faces),):
            raise InputError(None, f"suspect must be ({len(self.faces)},) bool, got {np.shape(suspect)}")
        suspect = np.asarray(suspect, dtype=bool)
        #: Faces (bool (F,)) near which the winding number decides the sign instead.
        self._suspect = suspect if suspect.any() else None
        self.sign_method = PSEUDONORMAL if self._suspect is None else HYBRID
        if capped is not None:
            self.sign_method = CAPPED

    def _prepare_capped(self, welded_vertices: np.ndarray, suspect: np.ndarray | None) -> None:
        """An open mesh whose boundary loops close with fans (:func:`~hoprep.geometry.
        _topology.cap_faces`): the capped mesh's pseudo-normals and its faces signed by
        the winding number, and each cap's bound (centre, radius, area) for the points
        whose sign the capped mesh decides (:meth:`_cap_certain`)."""
        loops, caps = self._topology.loops, self._topology.caps
        centres = _topology.cap_centres(welded_vertices, loops)
        vertices = np.concatenate([welded_vertices, centres])
        faces = np.concatenate([self._welded, caps])
        winding = None

        def capped_winding(points):
            nonlocal winding
            if winding is None:
                winding = FastWindingNumber(vertices, faces)
            return winding(np.ascontiguousarray(points, dtype=np.float64))
        self._prepare_pseudonormals(welded_vertices, self._topology.cap_twins, suspect,
                                    capped=(vertices, faces, capped_winding))
        radii = np.array([np.sqrt(((welded_vertices[loop] - c) ** 2).sum(axis=1)).max()
                          for loop, c in zip(loops, centres)])
        area = face_normals(vertices, caps)[1]
        loop_of = np.repeat(np.arange(len(loops)), [len(loop) for loop in loops])
        self._caps = centres, radii, np.bincount(loop_of, area, len(loops))

    def _cap_certain(self, points: np.ndarray, distance: np.ndarray) -> np.ndarray:
        """(N,) bool: where the capped mesh's sign is the open mesh's winding-number sign.

        The winding number of the open mesh is the capped mesh's (an integer) minus its caps'.
        A cap of area ``A`` inside a ball of radius ``r`` about ``c`` subtends at ``p`` a solid
        angle of at most ``A / (|p - c| - r)^2``, so where those sum to at most pi (a quarter of
        a turn: the caps' winding number within 0.25) and every cap is farther than the
        mesh's closest point, the open mesh's winding number is within 0.25 of the capped
        one's, whose side the pseudo-normal of that closest point gives."""
        centres, radii, areas = self._caps
        certain = np.ones(len(points), bool)
        angle = np.zeros(len(points))
        for c, r, a in zip(centres, radii, areas):
            gap = np.sqrt(((points - c) ** 2).sum(axis=1)) - r
            certain &= gap > distance
            angle += a / np.maximum(gap, 1e-150) ** 2   # where gap <= 0, certain is False
        return certain & (angle <= np.pi)

    @property
    def topology(self) -> Welding | None:
        """The mesh's :class:`Welding` (None with a forced winding-number sign)."""
        return self._topology

    @property
    def embedded(self) -> bool:
        """True when the welded mesh is closed, consistently oriented with its normals
        outwards (positive volume), and no face crosses another or lies buried inside
        another part (``sign_method == "pseudonormal"``: none flagged by this build, or
        none in a given ``suspect``): the boundary of a solid, which a ray from outside
        always meets first from a face's front."""
        return bool(self.closed) and self.sign_method == PSEUDONORMAL and self._outward

    @property
    def suspect(self) -> np.ndarray | None:
        """(F,) bool: the flagged faces (crossing another or buried) and their one-ring;
        None where none or not closed. A mesh built with it as ``suspect`` gives the points
        whose closest face is in it the winding number's sign; this build's own points take
        it only where their closest feature touches a flagged face (the same signs)."""
        return self._suspect

    def closest(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unsigned closest-point query.

        Parameters
        ----------
        points : (N, 3) float
            Query points, in the mesh's units.

        Returns
        -------
        distance : (N,) float64
            Unsigned distance, exact in float64 on the triangle that fcpw found closest.
        closest_point : (N, 3) float64
        face : (N,) int64
        """
        distance, closest, face = self._query(as_points(points), signed=False)[:3]
        return distance, closest, face

    def signed_distance(self, points, visit=None) -> SignedDistance:
        """Signed distance of each point (NEGATIVE INSIDE), closest point and face.

        Parameters
        ----------
        points : (N, 3) float
            Query points, in the mesh's units.
        visit : (N,) int or None
            The points' Morton order (:func:`~hoprep.geometry.morton_order` of
            ``points.T``), when the caller queries one point set against several meshes and
            sorts it once. Only the speed depends on it.

        Returns
        -------
        SignedDistance
            Its ``face`` follows one rule on a closed mesh: where the closest point is a
            vertex or an edge, the lowest-numbered triangle touching it (the triangles that
            touch it are equally near, and the query's pick among them depends on rounding);
            on other meshes, the triangle the query found.
        """
        pts = as_points(points)
        pseudonormal = self.sign_method != WINDING_NUMBER
        distance, closest, face, outside, found, region = self._query(pts, signed=pseudonormal,
                                                                       visit=visit)
        if not pseudonormal:
            outside = ~self.contains(pts)
        else:
            if self._flagged is not None:
                check = self._touches_flagged(found, region)
            else:
                check = np.zeros(len(pts), bool) if self._suspect is None else self._suspect[face]
            if self._caps is not None:
                check |= ~self._cap_certain(pts, distance)
            check = np.flatnonzero(check)
            if len(check):
                outside[check] = ~self.contains(pts[check])
        return SignedDistance(np.where(outside, distance, -distance), closest, face,
                              self.sign_method)

    def _touches_flagged(self, face: np.ndarray, region: np.ndarray) -> np.ndarray:
        """(N,) bool: whether the closest feature (``region`` of ``face``, as the query found
        them) touches a flagged face: the face itself, either face of the edge, any face
        around the vertex. Elsewhere no other sheet comes between a point and its closest
        feature, whose faces are neither crossed nor buried, so the pseudo-normal's side is
        the winding number's (docs/geometry.md)."""
        check = self._flagged[face]
        at_vertex, corner, at_edge, across = self._topology.features(face, region)
        check[at_vertex] |= self._flagged_vertex[corner]
        check[at_edge] |= self._flagged[across]
        return check

    def _query(self, pts: np.ndarray, signed: bool, visit=None) -> tuple[np.ndarray, ...]:
        """Distance, closest point, face (the lowest touching one at a vertex or edge of a
        closed mesh), (if ``signed``) pseudo-normal side, and the face the query found with
        the region of its closest point, in order."""
        n = len(pts)
        if n == 0:
            return (np.zeros(0), np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, bool),
                    np.zeros(0, np.int64), np.zeros(0, np.int8))
        if self._tree is not None:
            # the tree's walk ends with the exact float64 step on the face it found
            face, closest_t, region, offset = self._tree.closest(pts, visit=visit)
            distance = np.sqrt(offset[0] ** 2 + offset[1] ** 2 + offset[2] ** 2)
            outside = self._pseudonormal_outside(offset, face, region) if signed else np.empty(n, bool)
        else:
            pts_t = np.ascontiguousarray(pts.T)
            face = self._closest_faces(pts_t, visit)
            distance, closest_t, outside = np.empty(n), np.empty((3, n)), np.empty(n, bool)
            region = np.empty(n, np.int8)
            # The exact float64 step, in the points' own order (its small per-face tables
            # need no coherence) and after all fcpw queries (which would evict its arrays
            # from cache).
            table, local = self._triangles, face
            if table is None:
                found, local = np.unique(face, return_inverse=True)
                table = TriangleTable(self.vertices, self.faces[found])
            for start in range(0, n, _CHUNK_POINTS):
                span = slice(start, min(start + _CHUNK_POINTS, n))
                closest_t[:, span], region[span], offset = table.closest(pts_t[:, span], local[span])
                distance[span] = np.sqrt(offset[0] ** 2 + offset[1] ** 2 + offset[2] ** 2)
                if signed:
                    outside[span] = self._pseudonormal_outside(offset, face[span], region[span])
        found = face
        if self._topology is not None and self._topology.twins is not None:
            face = self._topology.lowest_touching(face, region)
        return distance, closest_t.T, face, outside, found, region

    def _closest_faces(self, pts_t: np.ndarray, order: np.ndarray | None = None) -> np.ndarray:
        """(N,) int64: the triangle fcpw finds closest (in float32) to each point (3, N).

        Queries in Morton order walk the BVH coherently: faster than random order
        (``fcpw_z`` against ``fcpw`` in bench/bench_sdf.py). One Python thread: fcpw's binding holds the GIL during a query
        (two threads' query calls never overlap; docs/benchmarks.md); the query itself runs
        on fcpw's own threads, one per core the process may use.
        """
        n = pts_t.shape[1]
        if order is None:
            order = morton_order(pts_t)
        face = np.empty(n, np.int64)
        # one result list, resized by fcpw for every chunk
        hits = fcpw.interaction_3D_list()
        radius = np.full(min(n, _CHUNK_POINTS), np.inf, np.float32)
        for start in range(0, n, _CHUNK_POINTS):
            chunk = order[start:start + _CHUNK_POINTS]
            query = np.empty((3, len(chunk)), np.float32)
            np.subtract(np.take(pts_t, chunk, axis=1), self._center[:, None], out=query,
                        casting="same_kind")
            # query.T is the (M, 3) Fortran-ordered float32 array fcpw expects, not a copy
            self._scene.find_closest_points(query.T, radius[:len(chunk)], hits)
            face[chunk] = _primitive_indices(hits, len(chunk))
        return face

    def winding_number(self, points) -> np.ndarray:
        """Generalised winding number (N,) float64: ~1 inside, ~0 outside (fast, approximate)."""
        pts = as_points(points)
        if len(pts) == 0:
            return np.zeros(0)
        if self._winding is None:
            self._winding = FastWindingNumber(self.vertices, self.faces)
        return self._winding(pts)

    def contains(self, points) -> np.ndarray:
        """Inside test (N,) bool by the winding number, ``|w| >= 0.5``.

        Robust for open and non-manifold meshes; ``|w|`` makes it independent of a global
        orientation flip. Points on the surface may fall either way. With a
        ``winding_guess``, the mesh's own winding number is evaluated only where the guess is
        within :data:`WINDING_MARGIN` of the threshold.
        """
        if self._winding_guess is None:
            return _inside(self.winding_number(points))
        pts = as_points(points)
        if len(pts) == 0:
            return np.zeros(0, bool)
        guess = np.abs(self._winding_guess(pts))
        inside = guess >= 0.5
        near = np.flatnonzero(np.abs(guess - 0.5) < WINDING_MARGIN)
        if len(near):
            inside[near] = _inside(self.winding_number(pts[near]))
        return inside

    def _pseudonormal_outside(self, offset, face, region) -> np.ndarray:
        """True where ``offset`` (point minus closest point, (3, N)) leaves the surface."""
        return _topology.feature_side(offset, face, region, *self._normals, self._welded,
                                      self._flip) > 0


@dataclass(frozen=True)
class Welding:
    """Vertices at equal positions merged, and the edge twins of the welded faces.

    Attributes
    ----------
    representative : (U,) int64
        One input vertex per welded vertex (its first occurrence).
    inverse : (V,) int64
        The welded vertex of each input vertex.
    faces : (F, 3) int64
        The welded faces.
    twins : (3F,) int64 or None
        :func:`hoprep.geometry._topology.edge_twins` of the welded faces (None: not closed).
    loops, caps, cap_twins : list of (n_i,) int64, (C, 3) int64, (3 (F + C),) int64, or None
        An open mesh whose boundary loops close with fans
        (:func:`hoprep.geometry._topology.cap_faces`): the loops, the fan faces (the centre
        of loop i is welded vertex ``U + i``) and the edge twins of the capped faces.
    """

    representative: np.ndarray
    inverse: np.ndarray
    faces: np.ndarray
    twins: np.ndarray | None
    loops: list | None = None
    caps: np.ndarray | None = None
    cap_twins: np.ndarray | None = None

    def welds(self, vertices: np.ndarray, faces: np.ndarray) -> bool:
        """Whether ``numpy.unique`` would merge exactly these ``vertices`` ((V, 3) float64),
        and ``faces`` are the ones welded here. O(V log V), a few times cheaper than welding."""
        if len(vertices) != len(self.inverse) or not len(vertices) or \
                not np.array_equal(self.inverse[faces], self.faces):
            return False
        rep = vertices[self.representative]
        if not np.array_equal(rep[self.inverse].view(np.uint64), vertices.view(np.uint64)):
            return False   # a vertex moved apart from its representative (bit for bit)
        return _distinct_rows(rep)

    @cached_property
    def _vertex_first_face(self) -> np.ndarray:
        """(U,) int64: the lowest-numbered face touching each welded vertex."""
        first = np.full(len(self.representative), len(self.faces), np.int64)
        np.minimum.at(first, self.faces.reshape(-1), np.repeat(np.arange(len(self.faces)), 3))
        return first

    def lowest_touching(self, face: np.ndarray, region: np.ndarray) -> np.ndarray:
        """The lowest-numbered face touching each closest feature (closed meshes).

        Parameters
        ----------
        face : (N,) int64
            A face holding each point's closest point.
        region : (N,) int8
            Which feature of that face (:mod:`hoprep.geometry._triangle`'s codes: 0 the
            face, 1-3 its vertex k, 4-6 its edge from vertex k to k + 1).

        Returns
        -------
        (N,) int64: ``face`` where the feature is the face itself; else the lowest index
        among the faces sharing that vertex or edge (welded).
        """
        out = face.copy()
        at_vertex, corner, at_edge, across = self.features(face, region)
        if len(at_vertex):
            out[at_vertex] = self._vertex_first_face[corner]
        out[at_edge] = np.minimum(face[at_edge], across)
        return out

    def features(self, face: np.ndarray, region: np.ndarray) -> tuple[np.ndarray, ...]:
        """The closest features that are vertices or edges (closed meshes; ``face`` and
        ``region`` as :meth:`lowest_touching` takes them): ``(at_vertex, corner, at_edge,
        across)``, the points whose feature is a vertex and that welded vertex, the points
        whose feature is an edge and the face on the edge's other side."""
        at_vertex = np.flatnonzero((region >= 1) & (region <= 3))
        corner = self.faces[face[at_vertex], region[at_vertex].astype(np.int64) - 1]
        at_edge = np.flatnonzero(region >= 4)
        across = self.twins[3 * face[at_edge] + region[at_edge] - 4] // 3
        return at_vertex, corner, at_edge, across


def _distinct_rows(rows: np.ndarray) -> bool:
    """Whether no two rows of ``rows`` (U, 3) are equal: one sort of a scalar key of each row
    (equal rows have equal keys), the rows themselves sorted only if two keys collide."""
    key = np.sort(rows @ np.array([1.0, np.pi, np.e]))
    if not (key[1:] == key[:-1]).any():
        return True
    order = np.lexsort(rows.T[::-1])
    return not (rows[order[1:]] == rows[order[:-1]]).all(axis=1).any()


def _welding(vertices: np.ndarray, faces: np.ndarray, cached: Welding | None) -> Welding:
    """``cached`` if it welds ``vertices`` exactly, else the welding of these vertices."""
    if cached is not None and cached.faces.shape == faces.shape and cached.welds(vertices, faces):
        return cached
    representative, inverse = _topology.weld_by_position(vertices)
    welded = inverse[faces]
    twins = _topology.edge_twins(welded)
    capped = None if twins is not None else _topology.cap_faces(welded, len(representative))
    if capped is None:
        return Welding(representative, inverse, welded, twins)
    return Welding(representative, inverse, welded, None, *capped)


_PRIMITIVE = attrgetter("primitive_index")


def _primitive_indices(hits, n: int) -> np.ndarray:
    """(n,) int64 ``primitive_index`` of fcpw's ``n`` query results (one attribute each:
    fcpw 1.2, its latest release, has no array output)."""
    return np.fromiter(map(_PRIMITIVE, hits), np.int64, n)


class FastWindingNumber:
    """libigl's fast winding number with its hierarchy built once for many queries.

    The one cached winding-number structure of the toolkit (:class:`MeshDistance` and
    :class:`hoprep.geometry.inside.InsideTest` hold one). Same values as
    ``igl.fast_winding_number(vertices, faces, points)``, bit for bit and whatever the batch
    of points, which rebuilds the hierarchy on every call (1.4 ms on the 1552-face hand, 25 ms
    at 20k faces); libigl builds without ``FastWindingNumberBVH`` fall back to that call.

    Parameters
    ----------
    vertices : (V, 3) float64, C-contiguous
    faces : (F, 3) int64, C-contiguous
        As :func:`hoprep.geometry.as_mesh` returns them.

    Call it with (N, 3) float64 points: (N,) float64 winding numbers, ~1 inside, ~0 outside.
    Batches of more than :data:`_COHERENT_POINTS` points are queried along a Morton curve
    (neighbouring points walk the same branches of the hierarchy; the values are the same,
    each point's sum being independent of the others).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self._mesh = vertices, faces
        self._bvh = None
        if hasattr(igl, "FastWindingNumberBVH"):
            self._bvh = igl.FastWindingNumberBVH()
            self._bvh.init(vertices, faces)

    def __call__(self, points: np.ndarray, accuracy: float = 2.0) -> np.ndarray:
        """Winding numbers at ``points``; ``accuracy`` is libigl's ``accuracy_scale`` (the
        far-field approximation is used for clusters farther than ``accuracy`` times their
        radius: larger is more accurate; 2, the default, is libigl's; ignored by the fallback)."""
        if self._bvh is None:
            return igl.fast_winding_number(*self._mesh, points)
        if len(points) <= _COHERENT_POINTS:
            return self._bvh.winding_number(points, accuracy)
        order = morton_order(np.ascontiguousarray(points.T))
        out = np.empty(len(points))
        out[order] = self._bvh.winding_number(np.ascontiguousarray(points[order]), accuracy)
        return out


#: Winding-number batches larger than this are sorted along a Morton curve first.
_COHERENT_POINTS = 4096


def signed_distance(vertices, faces, points, sign_method: str = "auto") -> SignedDistance:
    """Signed distance from points to a mesh, NEGATIVE INSIDE (one-shot :class:`MeshDistance`).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    points : (N, 3) float
    sign_method : {"auto", "pseudonormal", "winding-number"}

    Returns
    -------
    SignedDistance
        ``distance (N,)``, ``closest_point (N, 3)``, ``face (N,)``, ``method``.
    """
    return MeshDistance(vertices, faces, sign_method).signed_distance(points)


def winding_number(vertices, faces, points, exact: bool = False) -> np.ndarray:
    """Generalised winding number of each point w.r.t. a mesh, (N,) float64.

    ``exact=True`` sums the solid angle of every triangle (libigl's ``winding_number``,
    O(N F)); the default uses libigl's fast (hierarchical) winding number.
    """
    verts, tris = as_mesh(vertices, faces)
    pts = as_points(points)
    if len(pts) == 0:
        return np.zeros(0)
    if exact:
        return igl.winding_number(verts, tris, pts)
    return igl.fast_winding_number(verts, tris, pts)


def contains(vertices, faces, points) -> np.ndarray:
    """(N,) bool: True where a point is inside the mesh (``|winding number| >= 0.5``)."""
    return _inside(winding_number(vertices, faces, points))


def _inside(w: np.ndarray) -> np.ndarray:
    """The inside rule for winding numbers: ``|w| >= 0.5`` (either global orientation)."""
    return np.abs(w) >= 0.5
