"""ShapeNet-like defects built over analytic solids, with the exact field each repair states.

Every case is a model in its own frame (inside the unit ball) made of convex polytopes
(boxes, prisms for cylinders, a subdivided icosahedron for a sphere) or of open sheets cut
from them, so that the truth is exact: a polytope's inside is the intersection of its face
planes, the depth inside a union of two polytopes is the distance to the union of the pairwise
intersections of their outer half-spaces, and distances outside are the exact point-triangle
distances to the triangles. ``case.truth(points, mode)`` is the signed distance of the solid
that ``mode`` states (docs/geometry.md, *Object repair*); ``case.orientation_only`` marks the
cases whose only defect is the orientation of some components.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from hoprep.geometry._bvh import TriangleTree
from hoprep.geometry._triangle import TriangleTable


@dataclass
class Polytope:
    """A convex polytope: its triangles and its face planes ``n . x <= d``."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray

    @classmethod
    def of(cls, mesh: trimesh.Trimesh) -> "Polytope":
        n = np.asarray(mesh.face_normals)
        d = np.einsum("ij,ij->i", n, np.asarray(mesh.vertices)[mesh.faces[:, 0]])
        planes = np.unique(np.round(np.c_[n, d], 12), axis=0)
        return cls(np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64),
                   planes[:, :3] / np.linalg.norm(planes[:, :3], axis=1, keepdims=True), planes[:, 3])

    def inside(self, p):
        """Every face plane has the point on its inner side (balls about the centre first:
        inside the inscribed one is inside, outside the circumscribed one outside)."""
        p = np.asarray(p, float).reshape(-1, 3)
        c = self.vertices.mean(axis=0)
        r = np.linalg.norm(p - c, axis=1)
        r_in = (self.offsets - self.normals @ c).min()
        out = r < r_in
        test = np.flatnonzero((r >= r_in) & (r <= np.linalg.norm(self.vertices - c, axis=1).max()))
        for s in range(0, len(test), 1000):
            idx = test[s:s + 1000]
            out[idx] = (p[idx] @ self.normals.T - self.offsets <= 0).all(axis=1)
        return out

    def depth(self, p):
        """Distance to the boundary from inside (for a convex polytope, to its triangles)."""
        return udf(self.vertices, self.faces, p)


def udf(vertices, faces, points) -> np.ndarray:
    """Exact unsigned distance from ``points`` to the triangles."""
    v, f = np.asarray(vertices, float), np.asarray(faces, np.int64)
    face = TriangleTree(v, f).closest_faces(points)
    _, _, off = TriangleTable(v, f).closest(np.ascontiguousarray(np.asarray(points, float).T), face)
    return np.sqrt((off ** 2).sum(axis=0))


def _halfspace_pair_distance(p, n1, d1, n2, d2):
    """Distance from each point to {n1.y >= d1} n {n2.y >= d2} (inf when empty)."""
    s1, s2 = p @ n1 - d1, p @ n2 - d2
    out = np.full(len(p), np.inf)
    both = (s1 >= 0) & (s2 >= 0)
    out[both] = 0
    y1 = p - np.minimum(s1, 0)[:, None] * n1   # onto plane 1 where violated
    ok1 = (y1 @ n2 - d2 >= -1e-15)
    out = np.where(ok1, np.minimum(out, np.maximum(-s1, 0)), out)
    y2 = p - np.minimum(s2, 0)[:, None] * n2
    ok2 = (y2 @ n1 - d1 >= -1e-15)
    out = np.where(ok2, np.minimum(out, np.maximum(-s2, 0)), out)
    c = n1 @ n2
    if abs(c) < 1 - 1e-12:   # onto the line where both planes meet
        a = (d1 - d2 * c) / (1 - c * c)
        b = (d2 - d1 * c) / (1 - c * c)
        base = a * n1 + b * n2
        u = np.cross(n1, n2)
        u /= np.linalg.norm(u)
        q = base + ((p - base) @ u)[:, None] * u
        out = np.minimum(out, np.linalg.norm(p - q, axis=1))
    return out


def union_sdf(parts: list[Polytope], p: np.ndarray, disjoint: bool) -> np.ndarray:
    """Exact signed distance of a union of convex polytopes (two of them, or any number
    pairwise apart or touching along an edge only)."""
    inside = np.zeros(len(p), bool)
    outside = np.full(len(p), np.inf)
    for part in parts:
        inside |= part.inside(p)
        outside = np.minimum(outside, udf(part.vertices, part.faces, p))
    depth = np.zeros(len(p))
    idx = np.flatnonzero(inside)
    q = p[idx]
    if disjoint:
        depth[idx] = np.max([np.where(part.inside(q), part.depth(q), 0) for part in parts], axis=0)
    else:
        a, b = parts
        best = np.full(len(q), np.inf)
        for i in range(len(a.offsets)):
            for j in range(len(b.offsets)):
                best = np.minimum(best, _halfspace_pair_distance(q, a.normals[i], a.offsets[i],
                                                                 b.normals[j], b.offsets[j]))
        depth[idx] = best
    return np.where(inside, -depth, outside)


@dataclass
class Case:
    """One defective model and the truth of each repair."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    parts: list[Polytope]          # the solid (closed cases) or the sheet's solid of origin
    kind: str                      # "union", "disjoint", "sheet" (eps-shell) or "soup" (a
    #                                soup over pairwise apart polytopes: encloses them)
    orientation_only: bool

    def truth(self, points: np.ndarray, mode: str, epsilon: float) -> np.ndarray:
        """Signed distance of the solid that ``mode`` ("orient" or "solid") states."""
        if self.kind in ("union", "disjoint"):
            return union_sdf(self.parts, points, self.kind == "disjoint")
        if self.kind == "sheet":
            return udf(self.vertices, self.faces, points) - epsilon
        inside = np.any([part.inside(points) for part in self.parts], axis=0)
        if mode == "orient":   # the polytopes themselves (pairwise apart)
            return union_sdf(self.parts, points, disjoint=True)
        d = udf(self.vertices, self.faces, points)   # soup over polytopes: F + B_eps
        return np.where(inside, -d - epsilon, d - epsilon)


def _inverted(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    return trimesh.Trimesh(mesh.vertices, mesh.faces[:, ::-1], process=False)


def _join(meshes) -> tuple[np.ndarray, np.ndarray]:
    verts, faces, n = [], [], 0
    for m in meshes:
        verts.append(np.asarray(m.vertices, float))
        faces.append(np.asarray(m.faces, np.int64) + n)
        n += len(m.vertices)
    return np.concatenate(verts), np.concatenate(faces)


def _box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    m.apply_translation((lo + hi) / 2)
    return m


def _prism(center, radius, height, sections=48) -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    m.apply_translation(center)
    return m


def _flip_some(meshes, rng):
    flip = rng.random(len(meshes)) < 0.5
    flip[rng.integers(len(meshes))] = True
    return [_inverted(m) if f else m for m, f in zip(meshes, flip)]


def flipped_closed_parts(rng) -> Case:
    """Closed parts, some inside out (the pipeline's cleaning turns them back in some draws)."""
    parts = _parts()
    v, f = _join(_flip_some(parts, rng))
    return Case("flipped_closed_parts", v, f, [Polytope.of(m) for m in parts], "disjoint", True)


def _parts():
    return [_box((-0.6, -0.3, -0.25), (-0.1, 0.3, 0.25)), _prism((0.35, 0.0, 0.0), 0.22, 0.5),
            _box((-0.15, 0.42, -0.1), (0.15, 0.62, 0.1))]


def _panels(mesh: trimesh.Trimesh):
    """A closed polytope cut into its flat panels, each with its own vertices pulled 1e-5 of
    its size towards its centre (not welded: ShapeNet's separately modelled panels)."""
    n = np.round(np.asarray(mesh.face_normals), 9)
    _, label = np.unique(n, axis=0, return_inverse=True)
    out = []
    for g in np.unique(label):
        t = np.asarray(mesh.vertices)[mesh.faces[label.reshape(-1) == g]]
        c = t.reshape(-1, 3).mean(axis=0)
        t = c + (t - c) * (1 - 1e-5)
        out.append(trimesh.Trimesh(t.reshape(-1, 3), np.arange(3 * len(t)).reshape(-1, 3),
                                   process=False))
    return out


def flipped_panels(rng) -> Case:
    """Two boxes and a cylinder made of separate flat panels, a random subset inside out."""
    parts = _parts()
    panels = [p for m in parts for p in _panels(m)]
    v, f = _join(_flip_some(panels, rng))
    return Case("flipped_panels", v, f, [Polytope.of(m) for m in parts], "soup", True)


def soup(rng, n_parts: int = 2000) -> Case:
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.6)
    tri = np.asarray(sphere.vertices)[sphere.faces]          # (5120, 3, 3)
    group = np.sort(rng.permutation(np.arange(len(tri)) % n_parts))
    verts, faces = [], []
    flip = rng.random(n_parts) < 0.5
    for g in range(n_parts):
        t = tri[group == g]
        c = t.reshape(-1, 3).mean(axis=0)
        t = c + (t - c) * (1 - 1e-5)            # a crack of ~1e-7 to the neighbours
        idx = np.arange(3 * len(t)).reshape(-1, 3) + 3 * sum(len(x) for x in faces)
        verts.append(t.reshape(-1, 3))
        faces.append(idx[:, ::-1] if flip[g] else idx)
    return Case("soup_2000", np.concatenate(verts), np.concatenate(faces),
                [Polytope.of(sphere)], "soup", True)


def bottle(rng) -> Case:
    body = _prism((0, 0, -0.15), 0.3, 0.9, sections=24)
    cap = _prism((0, 0, 0.4), 0.14, 0.3, sections=24)
    inner = _prism((0, 0, -0.15), 0.29, 0.88, sections=24)   # a duplicated body inside the first
    v, f = _join([body, _inverted(cap), _inverted(inner)])
    return Case("bottle_overlap", v, f, [Polytope.of(body), Polytope.of(cap)], "union", False)


def open_can(rng) -> Case:
    can = _prism((0, 0, 0), 0.3, 0.8)
    keep = ~np.isclose(can.triangles_center[:, 2], -0.4)
    m = trimesh.Trimesh(can.vertices, can.faces[keep], process=False)
    return Case("open_can", np.asarray(m.vertices, float), np.asarray(m.faces, np.int64),
                [Polytope.of(can)], "sheet", False)


def bowl(rng) -> Case:
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.6)
    keep = sphere.triangles_center[:, 2] < 0
    return Case("bowl_sheet", np.asarray(sphere.vertices, float),
                np.asarray(sphere.faces[keep], np.int64), [Polytope.of(sphere)], "sheet", False)


def interior_faces(rng) -> Case:
    box = _box((-0.4, -0.4, -0.3), (0.4, 0.4, 0.3))
    wall = trimesh.Trimesh([[-0.35, -0.35, 0.05], [0.35, -0.35, 0.05], [0.35, 0.35, 0.05],
                            [-0.35, 0.35, 0.05]], [[0, 1, 2], [0, 2, 3]], process=False)
    v, f = _join([_inverted(box), wall])
    return Case("interior_faces", v, f, [Polytope.of(box)], "disjoint", False)


def non_manifold(rng) -> Case:
    a = _box((-0.45, -0.35, -0.3), (0.0, 0.0, 0.3))
    b = _box((0.0, 0.0, -0.3), (0.45, 0.35, 0.3))
    v, f = _join([a, _inverted(b)])
    return Case("non_manifold_edge", v, f, [Polytope.of(a), Polytope.of(b)], "disjoint", True)


CASES = (flipped_closed_parts, flipped_panels, soup, bottle, open_can, bowl, interior_faces, non_manifold)


def all_cases(seed: int = 0) -> list[Case]:
    rng = np.random.default_rng(seed)
    return [make(rng) for make in CASES]
