"""First-hit ray casting against one or several triangle meshes (Embree via embreex).

Precision: Embree works in float32. Vertices, origins and directions are converted to
float32, so *which* triangle a ray hits is decided in float32 (a ray grazing an edge may
pick either neighbour, and a ray within ~1e-7 relative of a silhouette may hit or miss). The
ray parameter ``t`` returned here is then recomputed in float64 against the plane of the hit
triangle, so hit points are accurate to float64 on that triangle. Keep coordinates near the
origin (metres or normalised units): float32 spacing grows with magnitude (1.2e-7 at 1,
6e-5 at 500).
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np
from embreex import mesh_construction, rtcore_scene

from hoprep.errors import InputError
from hoprep.geometry._arrays import as_mesh, as_points, face_normals

__all__ = ["RayHits", "RayScene"]


class RayHits(NamedTuple):
    """First hits of a batch of N rays (unpacks as ``mesh_id, tri_id, t``).

    Attributes
    ----------
    mesh_id : (N,) int32
        Index of the hit mesh in the list given to :class:`RayScene`; -1 for a miss.
    tri_id : (N,) int32
        Index of the hit triangle in that mesh's faces; -1 for a miss.
    t : (N,) float64
        Ray parameter of the hit (hit point = origin + t * direction; a distance when the
        direction has unit length); ``inf`` for a miss.
    """

    mesh_id: np.ndarray
    tri_id: np.ndarray
    t: np.ndarray


class RayScene:
    """An Embree scene over several triangle meshes, built once and queried many times.

    Parameters
    ----------
    meshes : sequence of (vertices (V, 3) float, faces (F, 3) int)
        The meshes, in metres or any consistent unit; their order defines ``mesh_id``.
        Both sides of every triangle are hit (no back-face culling); use
        :meth:`facing` to tell which side a ray saw.

    Examples
    --------
    >>> import trimesh
    >>> s = trimesh.creation.icosphere(3)
    >>> scene = RayScene([(s.vertices, s.faces)])
    >>> hits = scene.first_hit([[0, 0, -5.0]], [[0, 0, 1.0]])
    >>> int(hits.mesh_id[0]), round(float(hits.t[0]), 2)
    (0, 4.0)
    """

    def __init__(self, meshes: Sequence[tuple[np.ndarray, np.ndarray]]):
        if len(meshes) == 0:
            raise InputError(None, "RayScene needs at least one mesh")
        self._vertices, self._faces, self._normals = [], [], []
        self._scene = rtcore_scene.EmbreeScene()
        # Embree numbers geometries in the order they are attached; keep the map explicit.
        for i, (vertices, faces) in enumerate(meshes):
            verts, tris = as_mesh(vertices, faces, name=f"mesh {i}")
            if tris.max() >= np.iinfo(np.int32).max:
                raise InputError(None, f"mesh {i} is too large for Embree's int32 indices")
            mesh_construction.TriangleMesh(
                scene=self._scene,
                vertices=np.ascontiguousarray(verts, dtype=np.float32),
                indices=np.ascontiguousarray(tris, dtype=np.int32))
            self._vertices.append(verts)
            self._faces.append(tris)
            self._normals.append(face_normals(verts, tris)[0])
        # Concatenated float64 data so that the t refinement is one vectorised step.
        self._face_offset = np.cumsum([0] + [len(f) for f in self._faces])
        self._first_vertex = np.concatenate(
            [v[f[:, 0]] for v, f in zip(self._vertices, self._faces)])
        self._all_normals = np.concatenate(self._normals)

    def first_hit(self, origins, directions, refine: bool = True) -> RayHits:
        """Return the first triangle hit by each ray.

        Parameters
        ----------
        origins : (N, 3) float
            Ray origins.
        directions : (N, 3) float
            Ray directions, non-zero (need not be unit length; ``t`` is in their units).
        refine : bool
            Recompute ``t`` in float64 on the hit triangle's plane (default). False keeps
            Embree's float32 ``t`` (for callers that need only which triangle was hit, and
            from which side: the same ``mesh_id`` and ``tri_id`` either way).

        Returns
        -------
        RayHits
            ``(mesh_id (N,) int32, tri_id (N,) int32, t (N,) float64)``; -1, -1, inf on a miss.
        """
        orig = as_points(origins, "origins")
        dirs = as_points(directions, "directions")
        if orig.shape != dirs.shape:
            raise InputError(None, f"origins {orig.shape} and directions {dirs.shape} differ")
        if ((dirs[:, 0] == 0) & (dirs[:, 1] == 0) & (dirs[:, 2] == 0)).any():   # column-wise: cheap
            raise InputError(None, "directions contain zero vectors")
        if len(orig) == 0:
            empty = np.zeros(0, np.int32)
            return RayHits(empty, empty.copy(), np.zeros(0))
        out = self._scene.run(orig.astype(np.float32), dirs.astype(np.float32), output=1)
        mesh_id = np.asarray(out["geomID"], dtype=np.int32)
        tri_id = np.asarray(out["primID"], dtype=np.int32)
        miss = mesh_id < 0
        tri_id[miss] = -1
        t = np.full(len(orig), np.inf)
        hit = ~miss
        t32 = np.asarray(out["tfar"], dtype=np.float64)[hit]
        t[hit] = self._refine_t(orig[hit], dirs[hit], mesh_id[hit], tri_id[hit], t32) \
            if refine else t32
        return RayHits(mesh_id, tri_id, t)

    def first_faces(self, origins32: np.ndarray, directions32: np.ndarray) -> np.ndarray:
        """(N,) int64: the triangle first hit by each ray, -1 on a miss, in a scene of one
        mesh: :meth:`first_hit`'s ``tri_id`` with ``refine=False``, without its conversions,
        for callers that cast many rays of their own making (the double-sided test's views).

        ``origins32``, ``directions32``: (N, 3) C-contiguous float32 arrays, the directions
        non-zero (not checked)."""
        if len(self._faces) != 1:
            raise InputError(None, f"first_faces needs a scene of one mesh, this one has {len(self._faces)}")
        for name, a in (("origins32", origins32), ("directions32", directions32)):
            if a.dtype != np.float32 or a.ndim != 2 or a.shape[1] != 3 or not a.flags.c_contiguous:
                raise InputError(None, f"{name} must be a C-contiguous (N, 3) float32 array")
        if origins32.shape != directions32.shape:
            raise InputError(None, f"origins {origins32.shape} and directions {directions32.shape} differ")
        return np.asarray(self._scene.run(origins32, directions32), dtype=np.int64)

    def _refine_t(self, orig, dirs, mesh_id, tri_id, t32):
        """Recompute t in float64 against each hit triangle's plane (float32 t as fallback)."""
        flat = self._face_offset[mesh_id] + tri_id
        normal = self._all_normals[flat]
        denom = np.einsum("ij,ij->i", normal, dirs)
        numer = np.einsum("ij,ij->i", normal, self._first_vertex[flat] - orig)
        # Degenerate triangles (zero normal) or rays parallel to the plane keep Embree's t.
        ok = np.abs(denom) > 1e-12 * np.linalg.norm(dirs, axis=1)
        t = t32.copy()
        t[ok] = numer[ok] / denom[ok]
        return t

    def facing(self, hits: RayHits, directions) -> np.ndarray:
        """Tell which side of its triangle each ray hit.

        Parameters
        ----------
        hits : RayHits
            The result of :meth:`first_hit` for these rays.
        directions : (N, 3) float
            The same directions.

        Returns
        -------
        (N,) int8
            +1 when the ray met the triangle's front (the side its counter-clockwise normal
            points to), -1 for its back, 0 for a miss or a degenerate triangle.
        """
        dirs = as_points(directions, "directions")
        side = np.zeros(len(dirs), np.int8)
        hit = hits.mesh_id >= 0
        flat = self._face_offset[hits.mesh_id[hit]] + hits.tri_id[hit]
        dot = np.einsum("ij,ij->i", self._all_normals[flat], dirs[hit])
        side[hit] = np.where(dot < 0, 1, np.where(dot > 0, -1, 0))
        return side

    def hit_points(self, origins, directions, hits: RayHits) -> np.ndarray:
        """Return the (N, 3) float64 hit points ``origin + t * direction`` (NaN on a miss)."""
        orig = as_points(origins, "origins")
        dirs = as_points(directions, "directions")
        t = np.where(np.isfinite(hits.t), hits.t, np.nan)
        return orig + t[:, None] * dirs
