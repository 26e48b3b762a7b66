"""Mesh checks and cleaning, and the double-sided-triangle test of docs/sample-format.md#double-sided-triangle-test.

:func:`check_mesh` reports topology (boundary and non-manifold edges, holes, watertightness,
winding consistency); :func:`clean_mesh` merges duplicate vertices, drops degenerate and
duplicate faces and unreferenced vertices (pymeshlab), makes the winding consistent and
outward (trimesh), and reports what it changed. :func:`double_sided_test` reproduces the
reference's render-based rejection of meshes with too many triangles seen from the back, by
ray casting orthographic views (no OpenGL).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pymeshlab
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from tqdm import tqdm

from hoprep.errors import InputError
from hoprep.geometry._arrays import as_mesh, face_normals
from hoprep.geometry._topology import count_components, directed_edges
from hoprep.geometry.normalize import apply, normalization
from hoprep.geometry.raycast import RayScene

__all__ = ["DoubleSidedReport", "MeshReport", "check_mesh", "clean_mesh", "double_sided_test",
           "sphere_views", "view_counts"]


@dataclass(frozen=True)
class MeshReport:
    """Topology of a mesh and, after :func:`clean_mesh`, what cleaning changed.

    Counts of removed/changed elements are 0 when the report comes from :func:`check_mesh`.
    """

    n_vertices: int
    n_faces: int
    boundary_edges: int        # edges with one face
    non_manifold_edges: int    # edges with three or more faces
    holes: int                 # boundary loops (connected groups of boundary edges)
    components: int            # connected components of faces
    watertight: bool           # no boundary and no non-manifold edge
    winding_consistent: bool   # every two-face edge traversed once in each direction
    merged_vertices: int = 0
    degenerate_faces: int = 0
    duplicate_faces: int = 0
    unreferenced_vertices: int = 0
    flipped_faces: int = 0


def check_mesh(vertices, faces) -> MeshReport:
    """Topology report of a mesh, as given (vertices at equal positions are not merged).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int

    Returns
    -------
    MeshReport
    """
    verts, tris = as_mesh(vertices, faces)
    edges = directed_edges(tris)
    undirected = np.sort(edges, axis=1)
    # one int64 key per edge, ordered as its (low, high) row: the rows' unique in one 1-D sort
    n_keys = max(len(verts), 1)
    key, inverse, count = np.unique(undirected[:, 0] * n_keys + undirected[:, 1],
                                    return_inverse=True, return_counts=True)
    uniq = np.stack([key // n_keys, key % n_keys], axis=1)
    inverse = inverse.reshape(-1)
    boundary = uniq[count == 1]
    # winding: on an edge with two faces the directed copies must differ
    forward = (edges[:, 0] < edges[:, 1]).astype(np.int64)
    n_forward = np.bincount(inverse, weights=forward, minlength=len(uniq))
    two = count == 2
    consistent = bool((n_forward[two] == 1).all())
    return MeshReport(
        n_vertices=len(verts), n_faces=len(tris), boundary_edges=int(len(boundary)),
        non_manifold_edges=int((count > 2).sum()), holes=_count_loops(boundary, len(verts)),
        components=count_components(tris, len(verts)),
        watertight=bool(len(boundary) == 0 and (count <= 2).all()),
        winding_consistent=consistent)


def clean_mesh(vertices, faces, fix_winding: bool = True
               ) -> tuple[np.ndarray, np.ndarray, MeshReport]:
    """Clean a mesh and report what changed.

    Steps: merge vertices at identical positions, drop zero-area faces, drop duplicate faces
    (same three vertices in any order, so a flipped copy counts as a duplicate: one copy is
    kept), drop unreferenced vertices (all pymeshlab); then, with ``fix_winding``, orient
    faces consistently per component and outward when the mesh is watertight (trimesh).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    fix_winding : bool
        Make the winding consistent (default True).

    Returns
    -------
    vertices : (V', 3) float64
    faces : (F', 3) int64
    report : MeshReport
        Topology of the cleaned mesh and counts of removed/flipped elements.
    """
    verts, tris = as_mesh(vertices, faces)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=verts, face_matrix=tris))
    counts = []
    for step in ("meshing_remove_duplicate_vertices", "meshing_remove_null_faces",
                 "meshing_remove_duplicate_faces", "meshing_remove_unreferenced_vertices"):
        before = (ms.current_mesh().vertex_number(), ms.current_mesh().face_number())
        getattr(ms, step)()
        after = (ms.current_mesh().vertex_number(), ms.current_mesh().face_number())
        counts.append((before[0] - after[0], before[1] - after[1]))
    # Merging vertices turns faces with two equal positions into faces with two equal
    # indices; pymeshlab drops those with the merge, so they count as degenerate.
    merged, degenerate = counts[0][0], counts[0][1] + counts[1][1]
    out_v = np.asarray(ms.current_mesh().vertex_matrix(), dtype=np.float64)
    out_f = np.asarray(ms.current_mesh().face_matrix(), dtype=np.int64)
    flipped = 0
    if fix_winding and len(out_f):  # (an empty result is reported below)
        mesh = trimesh.Trimesh(out_v, out_f, process=False)
        trimesh.repair.fix_winding(mesh)
        if mesh.is_watertight:
            trimesh.repair.fix_inversion(mesh)
        # a face is flipped when its cyclic order is reversed (rolls of a face are equal)
        new_f = np.asarray(mesh.faces, dtype=np.int64)
        flipped = int((~_same_cycle(out_f, new_f)).sum())
        out_f = new_f
    if len(out_f) == 0:
        raise InputError(None, "cleaning removed every face (all degenerate or duplicate)")
    topo = check_mesh(out_v, out_f)
    return out_v, out_f, MeshReport(
        **{**topo.__dict__, "merged_vertices": merged, "degenerate_faces": degenerate,
           "duplicate_faces": counts[2][1], "unreferenced_vertices": counts[3][0],
           "flipped_faces": flipped})


def _same_cycle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(F,) bool: face a[i] and b[i] list the same vertices in the same cyclic order."""
    return ((a == b).all(1) | (a == np.roll(b, 1, axis=1)).all(1)
            | (a == np.roll(b, 2, axis=1)).all(1))


def _count_loops(boundary_edges: np.ndarray, n_vert: int) -> int:
    if len(boundary_edges) == 0:
        return 0
    graph = coo_matrix((np.ones(len(boundary_edges)), boundary_edges.T), shape=(n_vert, n_vert))
    labels = connected_components(graph, directed=False)[1]
    return int(len(np.unique(labels[boundary_edges.reshape(-1)])))


@dataclass(frozen=True)
class DoubleSidedReport:
    """Result of :func:`double_sided_test` (docs/sample-format.md#double-sided-triangle-test).

    Attributes
    ----------
    back_pixel_ratio : float
        Share of the observed pixels (rays that hit the mesh) that see a triangle's back.
    back_face_ratio : float
        Share of the observed triangles seen more often from the back than from the front.
    passed : bool
        ``back_pixel_ratio <= max_back_pixel_ratio and back_face_ratio <= max_back_face_ratio``.
    n_views, resolution : int
        The views and the pixels per side of each view that were cast (``resolution`` 0:
        none were, the mesh being known to bound a solid, :mod:`hoprep.geometry.double_sided`).
    """

    back_pixel_ratio: float
    back_face_ratio: float
    passed: bool
    n_views: int
    resolution: int


def sphere_views(n: int, radius: float = 1.1) -> np.ndarray:
    """(n, 3) float64 camera positions spread evenly on a sphere (golden-angle spiral)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    r = np.sqrt(1.0 - z * z)
    return radius * np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


#: Views with at most this many rays in all are made once per process (48 MB at 100 x 100^2).
_CACHED_RAYS = 1_000_000
#: Rays cast in one Embree call: whole views, as many as fit (the 100 views of the coarse
#: 25 x 25 pass go in one call instead of 100).
_BATCH_RAYS = 65_536


def _views(n_views: int, resolution: int, radius: float):
    """The rays of every view in batches of whole views (:data:`_BATCH_RAYS`): the same for
    every mesh, so made once per process when small. Yields ``(origins, directions, float64
    directions, frames, views)``, the first two as Embree takes them (float32); ``frames``
    (views, 2, 3) holds each view's right and up axes (:func:`_view_rays`)."""
    if n_views * resolution ** 2 <= _CACHED_RAYS:
        return _cached_views(n_views, resolution, radius)
    return _batches(sphere_views(n_views, radius), resolution)


def _batches(eyes: np.ndarray, resolution: int):
    per = max(1, _BATCH_RAYS // resolution ** 2)
    for start in range(0, len(eyes), per):
        rays = [_view_rays(eye, resolution) for eye in eyes[start:start + per]]
        directions = np.ascontiguousarray(np.concatenate([d for _, d, _ in rays]))
        yield (np.ascontiguousarray(np.concatenate([o for o, _, _ in rays]), dtype=np.float32),
               directions.astype(np.float32), directions, np.stack([f for _, _, f in rays]),
               len(rays))


@lru_cache(maxsize=4)
def _cached_views(n_views: int, resolution: int, radius: float
                  ) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int], ...]:
    batches = tuple(_batches(sphere_views(n_views, radius), resolution))
    for batch in batches:
        for rays in batch[:4]:
            rays.setflags(write=False)
    return batches


def _view_grid(resolution: int) -> np.ndarray:
    """(resolution,) the pixel centres of a view along its right and up axes, in [-1, 1]."""
    return (np.arange(resolution) + 0.5) / resolution * 2.0 - 1.0


def _view_rays(eye: np.ndarray, resolution: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthographic rays of one view covering [-1, 1]^2, looking from ``eye`` at the origin:
    ``(origins, directions, frame)``, ray ``row * resolution + col`` at ``grid[col]`` along
    the view's right axis and ``grid[row]`` along its up axis (:func:`_view_grid`; ``frame``
    (2, 3) holds the two axes, both orthogonal to ``eye``)."""
    forward = -eye / np.linalg.norm(eye)
    up = np.array([0.0, 0.0, 1.0]) if abs(forward[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    grid = _view_grid(resolution)
    x, y = np.meshgrid(grid, grid)
    origins = eye + x.reshape(-1, 1) * right + y.reshape(-1, 1) * up
    return origins, np.broadcast_to(forward, origins.shape), np.stack([right, up])


#: A ray is cast only where it passes within this distance (relative to the scene's size, at
#: least 1) of the mesh's box in its view plane (:func:`_reachable`); float32 rounding of the
#: rays and vertices moves a ray by ~1e-7 of it.
_REACH = 1e-5


def _reachable(verts: np.ndarray, frames: np.ndarray, resolution: int, radius: float) -> np.ndarray:
    """(views * resolution^2,) bool: the rays of a batch that can meet the mesh.

    A ray of a view runs along the view's direction at fixed coordinates ``(x, y)`` along its
    right and up axes; it can meet the mesh only where those are within the range of the
    vertices' coordinates along the same axes (widened by :data:`_REACH`). The others miss,
    so leaving them out changes no count."""
    grid = _view_grid(resolution)
    reach = _REACH * max(1.0, float(radius), float(np.abs(verts).max()))
    along = (frames.reshape(-1, 3) @ verts.T).reshape(len(frames), 2, -1)   # (views, 2, V)
    lo, hi = along.min(axis=2) - reach, along.max(axis=2) + reach
    inside_x = (grid[None, :] >= lo[:, 0, None]) & (grid[None, :] <= hi[:, 0, None])
    inside_y = (grid[None, :] >= lo[:, 1, None]) & (grid[None, :] <= hi[:, 1, None])
    return (inside_y[:, :, None] & inside_x[:, None, :]).reshape(-1)


def view_counts(vertices, faces, n_views: int = 100, resolution: int = 100, radius: float = 1.1,
                normalize: bool = True, progress: bool = False, cull: bool = True
                ) -> tuple[np.ndarray, np.ndarray]:
    """How often each face is seen from its front and from its back in the views of
    :func:`double_sided_test` (same parameters).

    With ``cull`` (default), each view casts only the rays that pass over the mesh's box
    along the view's axes (:func:`_reachable`): the others miss, so the counts are the same.

    Returns
    -------
    front, back : (F,) int64
        Pixels (rays) whose first hit is the face's front, its back.
    """
    verts, tris = as_mesh(vertices, faces)
    if n_views < 1 or resolution < 1:
        raise InputError(None, "n_views and resolution must be >= 1")
    if normalize:
        verts = apply(verts, *normalization(verts, verts))
    scene = RayScene([(verts, tris)])
    normals = face_normals(verts, tris)[0]
    front = np.zeros(len(tris), np.int64)
    back = np.zeros(len(tris), np.int64)
    with tqdm(total=n_views, desc="double-sided test", disable=not progress, unit="view") as bar:
        for origins32, directions32, directions, frames, views in _views(n_views, resolution,
                                                                         float(radius)):
            if cull:
                cast = np.flatnonzero(_reachable(verts, frames, resolution, radius))
                origins32, directions32 = origins32.take(cast, axis=0), directions32.take(cast, axis=0)
                directions = directions.take(cast, axis=0)
            tri = scene.first_faces(origins32, directions32)
            hit = tri >= 0
            tri = tri[hit]
            # the ray meets the front where it runs against the face's normal (RayScene.facing)
            dot = np.einsum("ij,ij->i", normals[tri], directions[hit])
            front += np.bincount(tri[dot < 0], minlength=len(tris))
            back += np.bincount(tri[dot > 0], minlength=len(tris))
            bar.update(views)
    return front, back


def double_sided_test(vertices, faces, n_views: int = 100, resolution: int = 100,
                      radius: float = 1.1, max_back_pixel_ratio: float = 0.02,
                      max_back_face_ratio: float = 0.05, normalize: bool = True,
                      progress: bool = False) -> DoubleSidedReport:
    """Look at a mesh from ``n_views`` directions and measure how much of it shows its back.

    The reference renders 100 views of 400 x 400 pixels (orthographic, [-1, 1]^2) from
    points evenly spread on a sphere of radius 1.1 around the mesh normalised to the unit
    ball, and rejects the mesh when more than 2% of the observed pixels see a back face or
    more than 5% of the observed triangles are seen more often from the back than the front.
    Here each pixel is a ray (Embree). The default of 100 x 100 pixels gives the same ratios
    to within a few 1e-3 at 1/16 of the cost (docs/geometry.md has the measurements).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    n_views : int
        Number of views (default 100).
    resolution : int
        Pixels per side of each view (default 100; the reference used 400).
    radius : float
        Distance of the views from the centre, normalised units (default 1.1).
    max_back_pixel_ratio, max_back_face_ratio : float
        Rejection thresholds (defaults 0.02 and 0.05, the reference's).
    normalize : bool
        Normalise the mesh to the unit ball first (default True; centre of its box, radius
        times 1.03, as :func:`hoprep.geometry.normalize.normalization`).
    progress : bool
        Show a tqdm bar over the views (default False).

    Returns
    -------
    DoubleSidedReport
    """
    front, back = view_counts(vertices, faces, n_views, resolution, radius, normalize, progress)
    observed_pixels = front.sum() + back.sum()
    observed_faces = (front + back) > 0
    pixel_ratio = float(back.sum() / observed_pixels) if observed_pixels else 0.0
    face_ratio = float((back[observed_faces] > front[observed_faces]).mean()) \
        if observed_faces.any() else 0.0
    return DoubleSidedReport(pixel_ratio, face_ratio,
                             pixel_ratio <= max_back_pixel_ratio and
                             face_ratio <= max_back_face_ratio, n_views, resolution)
