"""Analytic solid primitives: exact signed distance, closed-form volume, and a surface mesh.

Every primitive lives in its own local frame (centred at the origin, axis along z) and is
described by a small dict of lengths in metres, e.g. ``{"radius_m": 0.03, "half_height_m":
0.05}``. The mesh vertices lie exactly on the analytic surface, so the mesh is the analytic
solid up to the chord error of its facets (below 0.1 mm for hand-held sizes at the default
resolution).

Signed distances are NEGATIVE INSIDE and exact (Euclidean distance to the surface) for every
primitive here.

Primitives
----------
``box``: ``half_x_m, half_y_m, half_z_m``.
``cylinder`` (capped, axis z): ``radius_m, half_height_m``.
``sphere``: ``radius_m``.
``capsule`` (segment from -half_length to +half_length on z, swept sphere): ``radius_m,
half_length_m``.
``torus`` (axis z, ring in the xy-plane): ``major_radius_m, minor_radius_m``.
``arc_capsule`` (a capsule bent along a circular arc in the xz-plane, centred on the +x axis at
distance ``major_radius_m`` from the origin, spanning +-``half_angle_rad`` about +x, swept
sphere of ``minor_radius_m``; the banana).
"""

from __future__ import annotations

import numpy as np
import trimesh

__all__ = ["PRIMITIVES", "primitive_sdf", "primitive_volume", "primitive_mesh"]

PRIMITIVES = ("box", "cylinder", "sphere", "capsule", "torus", "arc_capsule")

# Angular segments per full turn; chord error r*(1-cos(pi/64)) = 1.2e-3 r (0.06 mm at 5 cm).
_SEGMENTS = 64


def _require(kind: str, params: dict, names: tuple[str, ...]) -> list[float]:
    missing = [n for n in names if n not in params]
    if missing:
        raise ValueError(f"{kind} needs parameters {names}, missing {missing}")
    vals = [float(params[n]) for n in names]
    if any(not np.isfinite(v) or v <= 0 for v in vals):
        raise ValueError(f"{kind} parameters must be positive and finite, got {params}")
    return vals


_NAMES = {
    "box": ("half_x_m", "half_y_m", "half_z_m"),
    "cylinder": ("radius_m", "half_height_m"),
    "sphere": ("radius_m",),
    "capsule": ("radius_m", "half_length_m"),
    "torus": ("major_radius_m", "minor_radius_m"),
    "arc_capsule": ("major_radius_m", "minor_radius_m", "half_angle_rad"),
}


def _params(kind: str, params: dict) -> list[float]:
    if kind not in _NAMES:
        raise ValueError(f"unknown primitive {kind!r}; known: {PRIMITIVES}")
    return _require(kind, params, _NAMES[kind])


def primitive_sdf(kind: str, params: dict, points: np.ndarray) -> np.ndarray:
    """Exact signed distance from ``points`` to the primitive, NEGATIVE INSIDE.

    Parameters
    ----------
    kind : str
        One of :data:`PRIMITIVES`.
    params : dict
        Its lengths in metres (module docstring).
    points : (N, 3) float
        Points in the primitive's local frame, metres.

    Returns
    -------
    (N,) float64
        Signed distance in metres.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    vals = _params(kind, params)
    if kind == "box":
        q = np.abs(p) - np.asarray(vals)
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        return outside + np.minimum(q.max(axis=1), 0.0)
    if kind == "cylinder":
        r, h = vals
        d = np.stack([np.hypot(p[:, 0], p[:, 1]) - r, np.abs(p[:, 2]) - h], axis=1)
        return np.minimum(d.max(axis=1), 0.0) + np.linalg.norm(np.maximum(d, 0.0), axis=1)
    if kind == "sphere":
        return np.linalg.norm(p, axis=1) - vals[0]
    if kind == "capsule":
        r, h = vals
        axis_pt = np.zeros_like(p)
        axis_pt[:, 2] = np.clip(p[:, 2], -h, h)
        return np.linalg.norm(p - axis_pt, axis=1) - r
    if kind == "torus":
        big, small = vals
        return np.hypot(np.hypot(p[:, 0], p[:, 1]) - big, p[:, 2]) - small
    big, small, half = vals
    # Nearest point of the arc (the capsule's spine): the radial projection when the point's
    # azimuth in the xz-plane lies inside the arc, else the nearer end point.
    phi = np.arctan2(p[:, 2], p[:, 0])
    phi_c = np.clip(phi, -half, half)
    spine = np.stack([big * np.cos(phi_c), np.zeros(len(p)), big * np.sin(phi_c)], axis=1)
    return np.linalg.norm(p - spine, axis=1) - small


def primitive_volume(kind: str, params: dict) -> float:
    """Closed-form volume of the primitive in cubic metres."""
    vals = _params(kind, params)
    if kind == "box":
        return float(8.0 * vals[0] * vals[1] * vals[2])
    if kind == "cylinder":
        return float(2.0 * np.pi * vals[0] ** 2 * vals[1])
    if kind == "sphere":
        return float(4.0 / 3.0 * np.pi * vals[0] ** 3)
    if kind == "capsule":
        r, h = vals
        return float(np.pi * r**2 * 2.0 * h + 4.0 / 3.0 * np.pi * r**3)
    if kind == "torus":
        return float(2.0 * np.pi**2 * vals[0] * vals[1] ** 2)
    big, small, half = vals
    # Pappus: the swept disc travels 2*half*big along its centre, plus one sphere for the caps.
    return float(np.pi * small**2 * 2.0 * half * big + 4.0 / 3.0 * np.pi * small**3)


def primitive_mesh(kind: str, params: dict) -> tuple[np.ndarray, np.ndarray]:
    """Closed, outward-oriented triangle mesh of the primitive (vertices on the surface).

    Returns
    -------
    vertices : (V, 3) float64, metres, local frame
    faces : (F, 3) int64, counter-clockwise seen from outside
    """
    vals = _params(kind, params)
    if kind == "box":
        return _box_mesh(np.asarray(vals))
    if kind == "cylinder":
        r, h = vals
        rings = np.linspace(0.0, r, 9)[1:]
        side = np.linspace(-h, h, max(3, int(np.ceil(2 * h / (r * 0.25)))))
        prof = ([(0.0, -h)] + [(x, -h) for x in rings] + [(r, z) for z in side[1:-1]]
                + [(x, h) for x in rings[::-1]] + [(0.0, h)])
        return _revolve(np.asarray(prof))
    if kind == "sphere":
        phi = np.linspace(-np.pi / 2, np.pi / 2, _SEGMENTS // 2 + 1)
        return _revolve(np.stack([vals[0] * np.cos(phi), vals[0] * np.sin(phi)], axis=1))
    if kind in ("capsule", "arc_capsule"):
        r, h = vals if kind == "capsule" else (vals[1], vals[0] * vals[2])
        verts, faces = _revolve(_capsule_profile(r, h))
        if kind == "arc_capsule":
            verts = _bend(verts, vals[0], h)
        return verts, faces
    big, small = vals
    phi = np.linspace(0.0, 2 * np.pi, _SEGMENTS // 2, endpoint=False)
    prof = np.stack([big + small * np.cos(phi), small * np.sin(phi)], axis=1)
    return _revolve(prof, closed_loop=True)


def _capsule_profile(r: float, h: float) -> np.ndarray:
    """(r, z) profile of a capsule from its bottom pole to its top pole."""
    phi = np.linspace(-np.pi / 2, 0.0, _SEGMENTS // 4 + 1)
    bottom = np.stack([r * np.cos(phi), r * np.sin(phi) - h], axis=1)
    top = np.stack([r * np.cos(phi[::-1]), h - r * np.sin(phi[::-1])], axis=1)
    z_mid = np.linspace(-h, h, max(2, int(np.ceil(2 * h / (r * 0.3)))) + 1)[1:-1]
    mid = np.stack([np.full(len(z_mid), r), z_mid], axis=1)
    return np.concatenate([bottom, mid, top])


def _bend(verts: np.ndarray, big: float, h: float) -> np.ndarray:
    """Bend a z-axis capsule of spine half-length h onto an arc of radius ``big`` (xz-plane).

    The tube part (|z| <= h) maps onto the torus segment exactly; the caps move rigidly with
    the frame at the arc's ends, so they stay exact spheres around the spine's end points.
    """
    z = np.clip(verts[:, 2], -h, h)
    phi = z / big
    beyond = verts[:, 2] - z  # distance past the spine end along its tangent
    radial = np.stack([np.cos(phi), np.zeros_like(phi), np.sin(phi)], axis=1)
    tangent = np.stack([-np.sin(phi), np.zeros_like(phi), np.cos(phi)], axis=1)
    out = (big + verts[:, 0])[:, None] * radial + beyond[:, None] * tangent
    out[:, 1] = verts[:, 1]
    return out


def _revolve(profile: np.ndarray, closed_loop: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Revolve an (r, z) profile about z into a closed mesh.

    The profile runs from the bottom pole (r = 0) to the top pole (r = 0), or, with
    ``closed_loop``, around a loop not touching the axis (torus). Poles become single vertices
    with triangle fans, so no degenerate triangle is produced.
    """
    n = _SEGMENTS
    theta = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    rings = profile if closed_loop else profile[1:-1]
    ring_v = np.stack([
        (rings[:, 0:1] * np.cos(theta)).ravel(),
        (rings[:, 0:1] * np.sin(theta)).ravel(),
        np.repeat(rings[:, 1], n),
    ], axis=1)
    j = np.arange(n)
    jn = (j + 1) % n
    n_rings = len(rings)
    pairs = range(n_rings if closed_loop else n_rings - 1)
    faces = []
    for i in pairs:
        a, b = i * n + j, i * n + jn
        i2 = (i + 1) % n_rings
        c, d = i2 * n + jn, i2 * n + j
        faces += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
    verts = ring_v
    if not closed_loop:
        bottom, top = len(ring_v), len(ring_v) + 1
        last = (n_rings - 1) * n
        faces += [np.stack([np.full(n, bottom), jn, j], 1),
                  np.stack([last + j, last + jn, np.full(n, top)], 1)]
        verts = np.concatenate([ring_v, [[0.0, 0.0, profile[0, 1]], [0.0, 0.0, profile[-1, 1]]]])
    return verts, np.concatenate(faces).astype(np.int64)


def _box_mesh(half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Box with every face split into a grid of ~8 mm cells (10 to 24 per side) of triangles."""
    # 10..24 cells per side keeps the mesh between 1,200 and 6,912 triangles.
    steps = int(np.clip(np.ceil(2 * half.max() / 0.008), 10, 24))
    verts, faces = [], []
    offset = 0
    for axis in range(3):
        for sign in (-1.0, 1.0):
            # (u, v, axis) cyclic makes u x v = +axis; swapped on the negative side.
            u_ax, v_ax = (axis + 1) % 3, (axis + 2) % 3
            if sign < 0:
                u_ax, v_ax = v_ax, u_ax
            g = np.linspace(-1.0, 1.0, steps + 1)
            uu, vv = np.meshgrid(g, g, indexing="ij")
            pts = np.zeros((uu.size, 3))
            pts[:, u_ax], pts[:, v_ax] = uu.ravel() * half[u_ax], vv.ravel() * half[v_ax]
            pts[:, axis] = sign * half[axis]
            idx = np.arange(uu.size).reshape(steps + 1, steps + 1)
            a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
            c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
            tri = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
            verts.append(pts)
            faces.append(tri + offset)
            offset += len(pts)
    # process=True merges the duplicated edge vertices of neighbouring faces.
    mesh = trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=True)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)
