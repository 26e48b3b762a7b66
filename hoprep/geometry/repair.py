"""Object repair: signed distances for object models that are not solids (docs/geometry.md).

Models authored for rendering (ShapeNet's) are rarely closed, consistently oriented surfaces:
single sheets, parts turned inside out, overlapping or duplicated parts, open bottoms,
interior faces, triangle soups. Two repairs, per object model, in its own frame
(:func:`hoprep.geometry.similarity.model_frame`, the unit ball):

``orient`` (:func:`orient`)
    Makes each connected component's faces consistent (a breadth-first walk over the edges
    shared by exactly two faces) and outward: a closed component by the sign of its volume,
    an open one by how often its faces are seen from the front and from the back in the
    double-sided test's views. Only faces are flipped: the surface, and so every distance,
    stays the original's.

``solid`` (:func:`build_solid`)
    A well-defined solid and its signed distance (:class:`SolidProxy`). With ``eps`` the
    thickness parameter (model-frame units):

    * ``C``: the union of the components that are closed after ``orient`` (computed with
      manifold3d's boolean union: its surface lies on the original surface, the parts of
      overlapping or duplicated closed parts that lie inside another part disappear);
    * ``S``: the faces of the other (open) components, less those lying inside ``C`` or
      enclosed on both sides (interior faces);
    * ``F``: the volume ``S`` encloses: the points that cannot reach the border of a
      ``grid^3`` lattice around the model by a path keeping a clearance of half a lattice
      step from ``S`` and ``C`` (cracks narrower than about one step are closed);
    * the solid ``K = C  U  (F + B_eps)``: ``C`` as it is, the sheets and the volume they
      enclose grown by ``eps`` (a single sheet becomes a shell ``2 eps`` thick).

    Its field is ``min(sdf_C, f)`` with ``f = udf_S - eps`` outside ``F`` and
    ``f = -(udf_S + eps)`` inside ``F`` (``udf_S`` the exact unsigned distance to ``S``).
    That is the exact signed distance of ``K`` at every point outside ``K``, at every point
    inside ``C`` not within ``eps`` of ``S``, and at points of the shell and of ``F`` where
    the surface ``S`` is convex or flat on the side away from the point within ``eps`` (its
    outward ``eps`` offset stays the boundary: spheres, boxes and cylinders seen from
    inside; a polyhedral crease of angle ``a`` departs from that by at most
    ``eps * a**2 / 8``). Elsewhere (near a concave crease of ``S`` on the far side, or where a
    sheet meets ``C``) its magnitude is a lower bound of the depth. The field is continuous
    and 1-Lipschitz, its zero level is the boundary of ``K``.

Each repair reports itself (:class:`RepairRecord`: method, faces flipped, one-sided
Hausdorff distance from the proxy's surface to the original, ``eps``) and checks itself
(:meth:`SolidProxy.check`): the union's surface must lie within ``2 eps`` of the original
surface, and the proxy's surface must pass the double-sided test.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hoprep.errors import InputError

__all__ = ["NONE", "ORIENT", "REPAIR_METHODS", "SOLID", "SOLID_SIGN", "MovedSolid", "OrientResult",
           "RepairOptions", "RepairRecord", "SolidDistance", "SolidProxy", "build_solid", "orient"]

NONE, ORIENT, SOLID = "none", "orient", "solid"
#: The ``--object-repair`` vocabulary, in order of what it changes.
REPAIR_METHODS = (NONE, ORIENT, SOLID)
#: Default ``eps`` of ``solid``, model-frame units (the model's bounding radius is 1/1.03).
EPSILON = 1e-3
#: Default lattice of the enclosed-volume flood fill (points per side of the model's box).
GRID = 64
#: Views and rays per side of the visibility vote of ``orient`` (the double-sided test's
#: 100 views at a coarser resolution: a vote needs far fewer rays than a ratio).
VOTE_VIEWS, VOTE_RESOLUTION = 100, 32
#: Points sampled on the union's surface for its distance to the original.
_HAUSDORFF_SAMPLES = 20_000
_CHUNK = 65_536


@dataclass(frozen=True)
class RepairOptions:
    """What ``--object-repair`` asks for (one type for ``build-sdf-samples`` and ``export-gt``).

    Attributes
    ----------
    method : {"none", "orient", "solid"}
        ``none`` keeps the reference's rejection; the others repair a model that the
        double-sided test rejects, then test again.
    epsilon : float
        ``solid``'s thickness parameter in model-frame units (the model scaled into the unit
        ball, :func:`hoprep.geometry.similarity.model_frame`); the per-pair record gives it
        in metres.
    grid : int
        Lattice points per side of the flood fill that finds the enclosed volume.
    """

    method: str = NONE
    epsilon: float = EPSILON
    grid: int = GRID

    def __post_init__(self):
        if self.method not in REPAIR_METHODS:
            raise InputError(None, f"object repair must be one of {', '.join(REPAIR_METHODS)}, "
                                   f"got {self.method!r}")
        if not (self.epsilon > 0 and np.isfinite(self.epsilon)):
            raise InputError(None, f"object repair epsilon must be > 0, got {self.epsilon!r}")
        if int(self.grid) < 8:
            raise InputError(None, f"object repair grid must be >= 8, got {self.grid!r}")

    @property
    def repairs(self) -> bool:
        return self.method != NONE


@dataclass(frozen=True)
class RepairRecord:
    """What a repair did to one model (model-frame units; the pipeline adds metres).

    Attributes
    ----------
    method : "orient" or "solid"
    flipped_faces : int
        Faces whose orientation ``orient`` reversed.
    hausdorff : float
        Largest distance from the proxy's surface (the zero level of its field) to the
        original surface: 0 for ``orient`` (same surface), ``eps`` for ``solid`` with sheets,
        the union's distance (~1e-9) without.
    epsilon : float
        The thickness applied (0 when no sheet was thickened).
    closed_parts, sheet_faces, dropped_faces : int
        ``solid``: components in the union ``C``; faces of ``S``; faces dropped (inside ``C``
        or enclosed on both sides).
    enclosed : bool
        ``solid``: the sheets enclose a volume (``F`` has points off the surface).
    """

    method: str
    flipped_faces: int
    hausdorff: float
    epsilon: float
    closed_parts: int = 0
    sheet_faces: int = 0
    dropped_faces: int = 0
    enclosed: bool = False

    def to_json(self, metres: float) -> dict:
        """The per-pair record: lengths in metres (``metres`` per model-frame unit)."""
        return {"method": self.method, "flipped_faces": int(self.flipped_faces),
                "hausdorff_m": float(self.hausdorff * metres),
                "epsilon_m": float(self.epsilon * metres),
                "closed_parts": int(self.closed_parts), "sheet_faces": int(self.sheet_faces),
                "dropped_faces": int(self.dropped_faces), "enclosed": bool(self.enclosed)}


# --------------------------------------------------------------------------- orient

def _arrays():
    """The compiled array helpers, imported on first use (this module's options are read by
    the command lines, which must not load numba)."""
    from hoprep.geometry import _arrays as module

    return module


def _topology():
    from hoprep.geometry import _topology as module

    return module




@dataclass
class OrientResult:
    """Faces made consistent and outward per component (:func:`orient`).

    Attributes
    ----------
    faces : (F, 3) int64
        The faces, some with their order reversed.
    flipped : (F,) bool
        Which faces were reversed.
    component : (F,) int64
        Component of each face (faces joined by edges that exactly two faces share).
    closed : (C,) bool
        Per component: every edge of it has exactly two of its faces, in opposite directions.
    """

    faces: np.ndarray
    flipped: np.ndarray
    component: np.ndarray
    closed: np.ndarray


def orient(vertices, faces, n_views: int = VOTE_VIEWS, resolution: int = VOTE_RESOLUTION
           ) -> OrientResult:
    """Make every component consistent, then outward (module docstring).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
        Indices into ``vertices`` (welded where faces are meant to be joined: the pipeline
        runs :func:`hoprep.geometry.checks.clean_mesh` first).
    n_views, resolution : int
        Views of the visibility vote of open components (:func:`~hoprep.geometry.checks.view_counts`).

    Returns
    -------
    OrientResult
    """
    verts, tris = _arrays().as_mesh(vertices, faces)
    component, relative = _consistent(tris, len(verts))
    out = np.where(relative[:, None], tris[:, ::-1], tris)
    n_comp = int(component.max()) + 1
    closed = _closed_components(out, component, n_comp, len(verts))
    a, b, c = (verts[out[:, k]] for k in range(3))
    volume = np.bincount(component, np.einsum("ij,ij->i", a, np.cross(b, c)), minlength=n_comp)
    flip_comp = closed & (volume < 0)
    if not closed.all():
        from hoprep.geometry.checks import view_counts

        front, back = view_counts(verts, out, n_views=n_views, resolution=resolution)
        front_c = np.bincount(component, front, minlength=n_comp)
        back_c = np.bincount(component, back, minlength=n_comp)
        flip_comp |= ~closed & (back_c > front_c)
    flipped = relative ^ flip_comp[component]
    return OrientResult(np.where(flipped[:, None], tris[:, ::-1], tris), flipped, component,
                        closed)


def _consistent(tris: np.ndarray, n_vert: int) -> tuple[np.ndarray, np.ndarray]:
    """Components over two-face edges and, per face, whether to reverse it so that each
    component's two-face edges are traversed once each way (first face of each kept)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    n = len(tris)
    edges = _topology().directed_edges(tris)
    owner = np.repeat(np.arange(n), 3)
    key = np.minimum(edges[:, 0], edges[:, 1]) * n_vert + np.maximum(edges[:, 0], edges[:, 1])
    order = np.argsort(key, kind="stable")
    ks = key[order]
    start = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
    count = np.diff(np.r_[start, len(ks)])
    pair = start[count == 2]
    r1, r2 = order[pair], order[pair + 1]
    fa, fb = owner[r1], owner[r2]
    # the same direction in both faces: one of them must be reversed
    same = (edges[r1, 0] == edges[r2, 0]).astype(np.int8)
    keep = fa != fb
    fa, fb, same = fa[keep], fb[keep], same[keep]
    graph = coo_matrix((np.ones(len(fa)), (fa, fb)), shape=(n, n)).tocsr()
    n_comp, component = connected_components(graph, directed=False)
    # one walk from a virtual root joined to the first face of every component
    roots = np.unique(component, return_index=True)[1]
    rows = np.r_[fa, fb, np.full(len(roots), n)]
    cols = np.r_[fb, fa, roots]
    walk = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n + 1, n + 1)).tocsr()
    _, pred = breadth_first_order(walk, n, directed=True, return_predecessors=True)
    # parity of each face's tree edge, then the parities along the path to its root summed
    # (xor) by pointer jumping: log2(depth) vectorised steps
    pred = pred[:n].astype(np.int64)
    keys = np.r_[fa * (n + 1) + fb, fb * (n + 1) + fa]
    order = np.argsort(keys)
    tree = pred != n
    where = np.searchsorted(keys[order], np.flatnonzero(tree) * (n + 1) + pred[tree])
    relative = np.zeros(n, bool)
    relative[tree] = np.r_[same, same][order[where]].astype(bool)
    up = np.where(tree, pred, np.arange(n))   # a component's first face is its own root
    while (up != up[up]).any():   # invariant: relative[i] = xor of the edges from i to up[i]
        relative = relative ^ relative[up]
        up = up[up]
    return component.astype(np.int64), relative


def _closed_components(tris: np.ndarray, component: np.ndarray, n_comp: int, n_vert: int
                       ) -> np.ndarray:
    """(C,) bool: each edge of the component has exactly two of its faces, opposite ways."""
    edges = _topology().directed_edges(tris)
    comp = np.repeat(component, 3)
    lo, hi = np.minimum(edges[:, 0], edges[:, 1]), np.maximum(edges[:, 0], edges[:, 1])
    key = (comp * n_vert + lo) * n_vert + hi
    uniq, inverse, count = np.unique(key, return_inverse=True, return_counts=True)
    forward = np.bincount(inverse.reshape(-1), (edges[:, 0] < edges[:, 1]).astype(float),
                          minlength=len(uniq))
    good = (count == 2) & (forward == 1)
    bad_comp = (uniq[~good] // n_vert) // n_vert
    closed = np.ones(n_comp, bool)
    closed[bad_comp.astype(np.int64)] = False
    return closed


# --------------------------------------------------------------------------- solid


@dataclass
class SolidProxy:
    """The solid of ``solid`` and its field (module docstring); model-frame units.

    Attributes
    ----------
    epsilon : float
    union_vertices, union_faces : (V, 3) float64, (F, 3) int64
        The union ``C`` of the closed components (empty without any).
    sheet_vertices, sheet_faces : (V, 3) float64, (F, 3) int64
        The sheets ``S``, oriented (empty without any).
    enclosed_side : (F_S, 2) bool
        Per sheet face, whether its back (column 0) / front (column 1) faces ``F``.
    record : RepairRecord
    """

    epsilon: float
    union_vertices: np.ndarray
    union_faces: np.ndarray
    sheet_vertices: np.ndarray
    sheet_faces: np.ndarray
    enclosed_side: np.ndarray
    record: RepairRecord
    _grid: tuple | None = None   # (origin, step, shape, state, node_udf)
    _union: object = field(default=None, repr=False)
    _sheets: tuple | None = field(default=None, repr=False)

    # state of a lattice point
    _BLOCKED, _OUTSIDE, _ENCLOSED = 0, 1, 2

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The proxy as plain arrays (the per-object cache's npz); :meth:`from_arrays` undoes it."""
        out = {"union_vertices": self.union_vertices, "union_faces": self.union_faces.astype(np.int32),
               "sheet_vertices": self.sheet_vertices, "sheet_faces": self.sheet_faces.astype(np.int32),
               "enclosed_side": self.enclosed_side,
               "epsilon": np.float64(self.epsilon)}
        if self._grid is not None:
            origin, step, shape, state, node_udf = self._grid
            out.update(grid_origin=origin, grid_step=np.float64(step), grid_state=state,
                       grid_udf=node_udf)
        return out

    @classmethod
    def from_arrays(cls, arrays, record: RepairRecord) -> "SolidProxy":
        grid = None
        if "grid_state" in arrays:
            state = np.asarray(arrays["grid_state"])
            grid = (np.asarray(arrays["grid_origin"]), float(arrays["grid_step"]), state.shape,
                    state, np.asarray(arrays["grid_udf"]))
        return cls(float(arrays["epsilon"]), np.asarray(arrays["union_vertices"], np.float64),
                   np.asarray(arrays["union_faces"], np.int64),
                   np.asarray(arrays["sheet_vertices"], np.float64),
                   np.asarray(arrays["sheet_faces"], np.int64),
                   np.asarray(arrays["enclosed_side"], bool), record, grid)

    def moved(self, to_model, scale: float) -> "MovedSolid":
        """This field in another frame: ``to_model`` maps (N, 3) points there to this frame,
        where a length is ``scale`` times the other frame's (a similarity)."""
        return MovedSolid(self, to_model, float(scale))

    def signed_distance(self, points) -> np.ndarray:
        """(N,) float64: the field at ``points`` (model frame), NEGATIVE INSIDE."""
        pts = _arrays().as_points(points)
        out = np.full(len(pts), np.inf)
        if len(self.union_faces):
            out = self.union_distance().signed_distance(pts).distance
        if len(self.sheet_faces):
            udf, enclosed = self._sheet_side(pts)
            out = np.minimum(out, np.where(enclosed, -udf - self.epsilon, udf - self.epsilon))
        return out

    def union_distance(self):
        """The exact signed distance of ``C`` (:class:`~hoprep.geometry.sdf.MeshDistance`)."""
        if self._union is None:
            from hoprep.geometry.sdf import MeshDistance

            self._union = MeshDistance(self.union_vertices, self.union_faces)
        return self._union

    def _sheet_structures(self):
        if self._sheets is None:
            from hoprep.geometry._bvh import TriangleTree
            from hoprep.geometry._triangle import TriangleTable

            tree = TriangleTree(self.sheet_vertices, self.sheet_faces)
            table = TriangleTable(self.sheet_vertices, self.sheet_faces)
            normals = _arrays().face_normals(self.sheet_vertices, self.sheet_faces)[0]
            self._sheets = (tree, table, normals)
        return self._sheets

    def sheet_udf(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact unsigned distance to ``S``: ``(udf (N,), face (N,), offset (N, 3))``."""
        return _closest(*self._sheet_structures()[:2], _arrays().as_points(points))

    def _sheet_side(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unsigned distance to ``S`` and whether each point lies in ``F``."""
        udf, face, offset = self.sheet_udf(pts)
        if not self.enclosed_side.any() and (
                self._grid is None or not (self._grid[3] == self._ENCLOSED).any()):
            return udf, np.zeros(len(pts), bool)   # nothing enclosed: every point outside F
        normals = self._sheet_structures()[2]
        front = np.einsum("ij,ij->i", offset, normals[face]) >= 0
        enclosed = self.enclosed_side[face, front.astype(np.int64)]
        if self._grid is not None:   # off the surface: the flood fill's answer
            state, ok = self._lattice_state(pts, udf)
            enclosed = np.where(ok, state == self._ENCLOSED, enclosed)
        return udf, enclosed

    def _lattice_state(self, pts: np.ndarray, udf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """State of each point's nearest lattice point, and where it is the point's own: the
        lattice point is free and the segment to it cannot meet the surface (the two
        clearances add up to more than its length)."""
        origin, step, shape, state, node_udf = self._grid
        ijk = np.rint((pts - origin) / step).astype(np.int64)
        inside = ((ijk >= 0) & (ijk < np.asarray(shape))).all(axis=1)
        ijk = np.clip(ijk, 0, np.asarray(shape) - 1)
        flat = np.ravel_multi_index(ijk.T, shape)
        gap = np.linalg.norm(pts - (origin + ijk * step), axis=1)
        s = state.reshape(-1)[flat]
        ok = (s != self._BLOCKED) & (udf + node_udf.reshape(-1)[flat] > gap)
        s = np.where(inside, s, self._OUTSIDE)
        return s, ok | ~inside

    def surface_mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """A mesh of the proxy's boundary: ``C``'s surface and, per sheet face, a copy moved
        ``eps`` along the vertex normals on each side that does not face ``F`` (the back one
        reversed). For the double-sided re-test and ``export-gt``'s ``mesh_obj_solid``."""
        parts = [(self.union_vertices, self.union_faces)] if len(self.union_faces) else []
        if len(self.sheet_faces):
            v, f = self.sheet_vertices, self.sheet_faces
            normals, areas = _arrays().face_normals(v, f)
            vn = np.zeros_like(v)
            np.add.at(vn, f.reshape(-1), np.repeat(normals * areas[:, None], 3, axis=0))
            vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)
            front = ~self.enclosed_side[:, 1]
            back = ~self.enclosed_side[:, 0]
            if front.any():
                parts.append((v + self.epsilon * vn, f[front]))
            if back.any():
                parts.append((v - self.epsilon * vn, f[back][:, ::-1]))
        return _concat(parts)

    def check(self, original_vertices, original_faces, double_sided=None) -> dict:
        """The repair's own checks: ``{"passed", "union_distance", "reason"}``.

        The union's surface must lie within ``2 eps`` of the original (it is made of pieces
        of it); ``double_sided`` (a callable ``(v, f) -> DoubleSidedReport``) re-tests the
        proxy's surface (:meth:`surface_mesh`).
        """
        result = {"passed": True, "union_distance": 0.0, "reason": None}
        if len(self.union_faces):
            dist = _surface_distance(self.union_vertices, self.union_faces,
                                     original_vertices, original_faces)
            result["union_distance"] = dist
            if dist > 2 * self.epsilon:
                result.update(passed=False, reason=f"the union of the closed parts strays "
                              f"{dist:.3g} from the original surface (at most 2 eps = "
                              f"{2 * self.epsilon:.3g})")
                return result
        if double_sided is not None:
            report = double_sided(*self.surface_mesh())
            result["double_sided"] = report
            if not report.passed:
                result.update(passed=False, reason=f"the proxy's surface still shows "
                              f"{report.back_pixel_ratio:.3f} of the observed pixels and "
                              f"{report.back_face_ratio:.3f} of its triangles from the back")
        return result


#: The sign method reported for distances taken from a :class:`SolidProxy`.
SOLID_SIGN = "solid proxy (object repair)"


@dataclass
class SolidDistance:
    """Signed distances from a :class:`MovedSolid` (the ``distance`` of a
    :class:`~hoprep.geometry.sdf.SignedDistance`)."""

    distance: np.ndarray
    method: str = SOLID_SIGN


class MovedSolid:
    """A :class:`SolidProxy` queried in another frame (a pair's normalised frame).

    ``signed_distance(points).distance`` is the proxy's field at ``to_model(points)`` divided
    by ``scale`` (the model-frame length of one unit of this frame): the same solid, moved.
    """

    sign_method = SOLID_SIGN

    def __init__(self, proxy: SolidProxy, to_model, scale: float):
        self.proxy, self.to_model, self.scale = proxy, to_model, scale

    def signed_distance(self, points, visit=None) -> SolidDistance:
        """The field at ``points`` ((N, 3)); ``visit`` (the speed hint of
        :meth:`~hoprep.geometry.sdf.MeshDistance.signed_distance`) is not needed here."""
        pts = _arrays().as_points(points)
        return SolidDistance(self.proxy.signed_distance(self.to_model(pts)) / self.scale)


def build_solid(vertices, faces, epsilon: float = EPSILON, grid: int = GRID,
                oriented: OrientResult | None = None) -> SolidProxy:
    """The solid of ``solid`` for one model (module docstring).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
        The cleaned model, in its own frame (unit ball).
    epsilon : float
        Thickness parameter (model-frame units).
    grid : int
        Lattice points per side of the flood fill.
    oriented : OrientResult or None
        :func:`orient`'s result for these faces (None: computed).

    Returns
    -------
    SolidProxy
    """
    verts, tris = _arrays().as_mesh(vertices, faces)
    o = oriented if oriented is not None else orient(verts, tris)
    closed_comp = o.closed.copy()
    union_v, union_f, parts = _union(verts, o.faces, o.component, closed_comp)
    sheet = ~closed_comp[o.component]
    sheet_f = o.faces[sheet]
    dropped = 0
    proxy = SolidProxy(float(epsilon), union_v, union_f, np.zeros((0, 3)), np.zeros((0, 3), np.int64),
                       np.zeros((0, 2), bool), None)
    if len(sheet_f) and len(union_f):   # sheets inside C add nothing
        inner = _inside_union(proxy.union_distance(), verts, sheet_f, epsilon)
        dropped += int(inner.sum())
        sheet_f = sheet_f[~inner]
    enclosed = False
    if len(sheet_f):
        used = np.unique(sheet_f)
        remap = np.full(len(verts), -1, np.int64)
        remap[used] = np.arange(len(used))
        proxy.sheet_vertices, proxy.sheet_faces = verts[used], remap[sheet_f]
        proxy.enclosed_side = np.zeros((len(sheet_f), 2), bool)
        proxy._grid = _flood(proxy, int(grid))
        enclosed = bool((proxy._grid[3] == SolidProxy._ENCLOSED).any())
        # without an enclosed lattice point no probe can find one: every side faces outside
        side = _face_sides(proxy) if enclosed else np.zeros((len(proxy.sheet_faces), 2), bool)
        interior = side.all(axis=1)
        if interior.any():   # enclosed on both sides: not part of the boundary
            dropped += int(interior.sum())
            keep = ~interior
            proxy.sheet_faces, side = proxy.sheet_faces[keep], side[keep]
            proxy._sheets = None
        proxy.enclosed_side = side
    has_sheets = len(proxy.sheet_faces) > 0
    hausdorff = float(epsilon) if has_sheets else 0.0
    if len(union_f) and not has_sheets:
        hausdorff = _surface_distance(union_v, union_f, verts, tris)
    proxy.record = RepairRecord(SOLID, int(o.flipped.sum()), hausdorff,
                                float(epsilon) if has_sheets else 0.0, parts,
                                len(proxy.sheet_faces), dropped, enclosed)
    return proxy


def _union(verts, faces, component, closed) -> tuple[np.ndarray, np.ndarray, int]:
    """manifold3d's union of the closed components; those it refuses become sheets
    (``closed`` is updated in place)."""
    import manifold3d

    solids = []
    for c in np.flatnonzero(closed):
        f = faces[component == c]
        used = np.unique(f)
        remap = np.full(len(verts), -1, np.int64)
        remap[used] = np.arange(len(used))
        mesh = manifold3d.Mesh64(vert_properties=np.ascontiguousarray(verts[used]),
                                 tri_verts=np.ascontiguousarray(remap[f], dtype=np.uint64))
        solid = manifold3d.Manifold(mesh)
        if solid.status() != manifold3d.Error.NoError or solid.is_empty():
            closed[c] = False
            continue
        solids.append(solid)
    if not solids:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), 0
    union = solids[0] if len(solids) == 1 else manifold3d.Manifold.batch_boolean(
        solids, manifold3d.OpType.Add)
    mesh = union.to_mesh64()
    return (np.asarray(mesh.vert_properties, np.float64)[:, :3].copy(),
            np.asarray(mesh.tri_verts, np.int64).copy(), len(solids))


def _inside_union(union, verts, faces, epsilon) -> np.ndarray:
    """(F,) bool: the face's corners and centroid are all deeper than ``eps`` inside ``C``."""
    tri = verts[faces]
    probes = np.concatenate([tri.reshape(-1, 3), tri.mean(axis=1)])
    d = union.signed_distance(probes).distance
    n = len(faces)
    return (d[:3 * n].reshape(n, 3) < -epsilon).all(axis=1) & (d[3 * n:] < -epsilon)


def _flood(proxy: SolidProxy, grid: int):
    """The lattice: free points (clearance over half a step from ``S`` and ``C``) split into
    those joined to the border and the enclosed rest.

    Exact distances are computed only at the lattice points within half a step of a face's
    bounding box (the others are free, with that half step as the clearance they record)."""
    parts = [proxy.sheet_vertices] + ([proxy.union_vertices] if len(proxy.union_faces) else [])
    lo = np.min([p.min(axis=0) for p in parts], axis=0)
    hi = np.max([p.max(axis=0) for p in parts], axis=0)
    step = float((hi - lo).max()) / (grid - 3)
    origin = lo - step
    shape = tuple(int(k) for k in np.ceil((hi - lo) / step).astype(np.int64) + 3)
    clear = 0.5 * step * (1 + 1e-9)
    near = np.zeros(shape, bool)
    for v, f in ((proxy.sheet_vertices, proxy.sheet_faces),
                 (proxy.union_vertices, proxy.union_faces)):
        if len(f):
            _mark_boxes(near, v[f], origin, step, clear)
    node_udf = np.full(shape, clear)
    idx = np.flatnonzero(near)
    nodes = origin + np.stack(np.unravel_index(idx, shape), axis=1) * step
    d = proxy.sheet_udf(nodes)[0]
    free = np.ones(shape, bool)
    if len(proxy.union_faces):   # C's inside is not free either
        # lattice points away from every face: inside C or not by the winding number
        far = np.flatnonzero(~near)
        far_nodes = origin + np.stack(np.unravel_index(far, shape), axis=1) * step
        free.flat[far] = ~proxy.union_distance().contains(far_nodes)
        d_c = proxy.union_distance().signed_distance(nodes).distance
        free.flat[idx] = d_c > clear
        d = np.minimum(d, np.abs(d_c))
    free.flat[idx] &= d > clear
    node_udf.flat[idx] = d
    from scipy import ndimage

    labels, _ = ndimage.label(free)
    border = np.unique(np.concatenate([labels[0].ravel(), labels[-1].ravel(), labels[:, 0].ravel(),
                                       labels[:, -1].ravel(), labels[:, :, 0].ravel(),
                                       labels[:, :, -1].ravel()]))
    outside = np.isin(labels, border[border > 0])
    state = np.where(free, np.where(outside, SolidProxy._OUTSIDE, SolidProxy._ENCLOSED),
                     SolidProxy._BLOCKED).astype(np.int8)
    return origin, step, shape, state, node_udf


def _mark_boxes(near: np.ndarray, tri: np.ndarray, origin, step, pad) -> None:
    """Set the lattice points within ``pad`` of each triangle's bounding box."""
    shape = np.asarray(near.shape)
    lo = np.clip(np.ceil((tri.min(axis=1) - pad - origin) / step), 0, shape - 1).astype(np.int64)
    hi = np.clip(np.floor((tri.max(axis=1) + pad - origin) / step), 0, shape - 1).astype(np.int64)
    ext = np.maximum(hi - lo + 1, 0)
    count = ext.prod(axis=1)
    if count.sum() > 4 * near.size:   # huge triangles: every point
        near[:] = True
        return
    owner = np.repeat(np.arange(len(tri)), count)
    local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    e = ext[owner]
    i = local // (e[:, 1] * e[:, 2])
    j = (local // e[:, 2]) % e[:, 1]
    k = local % e[:, 2]
    base = lo[owner]
    near[base[:, 0] + i, base[:, 1] + j, base[:, 2] + k] = True


def _face_sides(proxy: SolidProxy) -> np.ndarray:
    """(F_S, 2) bool: whether the back / front of each sheet face looks into ``F``.

    Probes walk from the face's centroid along its normal, one lattice step at a time (up to
    four), and take the answer of the first that the lattice decides and that the face
    itself is closest to (nothing else in between); a side no probe decides faces outside."""
    v, f = proxy.sheet_vertices, proxy.sheet_faces
    normals = _arrays().face_normals(v, f)[0]
    centroid = v[f].mean(axis=1)
    step = proxy._grid[1]
    side = np.zeros((len(f), 2), bool)
    for column, sign in ((0, -1.0), (1, 1.0)):
        todo = np.ones(len(f), bool)
        for k in (1, 2, 3, 4):
            idx = np.flatnonzero(todo)
            if not len(idx):
                break
            reach = k * step
            probe = centroid[idx] + sign * reach * normals[idx]
            udf, face, _ = proxy.sheet_udf(probe)
            own = (face == idx) | (udf >= reach * (1 - 1e-9))
            state, ok = proxy._lattice_state(probe, udf)
            decided = ok & own
            side[idx[decided], column] = state[decided] == SolidProxy._ENCLOSED
            # another surface in between: that side stays undecided (faces outside)
            todo[idx[decided | ~own]] = False
    return side


def _closest(tree, table, pts: np.ndarray):
    """Exact unsigned distance, closest face and offset (point - closest) of each point."""
    n = len(pts)
    udf, face, offset = np.empty(n), np.empty(n, np.int64), np.empty((n, 3))
    for s in range(0, n, _CHUNK):
        span = slice(s, min(s + _CHUNK, n))
        fc = tree.closest_faces(pts[span])
        _, _, off = table.closest(np.ascontiguousarray(pts[span].T), fc)
        face[span], offset[span] = fc, off.T
        udf[span] = np.sqrt((off ** 2).sum(axis=0))
    return udf, face, offset


def _surface_distance(v, f, ref_v, ref_f) -> float:
    """Largest distance from the vertices and area samples of mesh ``(v, f)`` to ``(ref_v, ref_f)``."""
    from hoprep.geometry._bvh import TriangleTree
    from hoprep.geometry._triangle import TriangleTable
    from hoprep.geometry.sampling import sample_surface

    pts, _ = sample_surface(v, f, _HAUSDORFF_SAMPLES, np.random.default_rng(0))
    pts = np.concatenate([v, pts])
    ref_v, ref_f = _arrays().as_mesh(ref_v, ref_f)
    udf, _, _ = _closest(TriangleTree(ref_v, ref_f), TriangleTable(ref_v, ref_f), pts)
    return float(udf.max())


def _concat(parts) -> tuple[np.ndarray, np.ndarray]:
    if not parts:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
    return (np.concatenate([v for v, _ in parts]),
            np.concatenate([np.asarray(f, np.int64) + o for (_, f), o in zip(parts, offsets)]))
