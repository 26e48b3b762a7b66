"""Objects of the synthetic benchmark: analytic descriptions, meshes, distances, volumes.

An object is the union of a few posed primitives (:mod:`hoprep.synth.primitives`). Its
*description* is a plain dict that is written into every sample's annotations, so that tests
and users can compare computed distances and volumes with exact values::

    {"shape": "mug",                      # shape name (see OBMAN_SHAPES / YCB_SHAPES)
     "parts": [{"type": "cylinder", "params": {"radius_m": 0.04, "half_height_m": 0.05},
                "pose": (4, 4) float64},  # part local frame -> object rest frame, metres
               ...],
     "volume_m3": float or None}          # exact volume of the union (None: not known)

The *rest frame* is metres, with the origin at the centre of the object's axis-aligned bounding
box (as ShapeNet's ``model_normalized`` is centred). Signed distances are NEGATIVE INSIDE; the
union's distance is the minimum over the parts, which is exact outside the object and at the
points whose nearest surface point is on the union's boundary (a lower bound on the depth only
deep inside overlapping parts).
"""

from __future__ import annotations

import copy

import numpy as np
import trimesh

from hoprep.synth.primitives import primitive_mesh, primitive_sdf, primitive_volume

__all__ = ["OBMAN_SHAPES", "sample_obman_object", "object_sdf", "object_mesh", "face_parts",
           "scale_description", "transform_description", "mug_handle_overlap_m3"]

# Shape name -> the ShapeNet synset of docs/datasets-format.md#obman-objects it stands for (nearest ObMan class for
# the primitives that have no category of their own: sphere -> jar, torus -> bowl).
OBMAN_SHAPES = {
    "box": "02992529",       # cellphone
    "cylinder": "02946921",  # can
    "sphere": "03593526",    # jar
    "capsule": "04074963",   # remote
    "torus": "02880940",     # bowl
    "mug": "03797390",
    "bottle": "02876657",
}


def _pose(rot: np.ndarray | None = None, trans=(0.0, 0.0, 0.0)) -> np.ndarray:
    pose = np.eye(4)
    if rot is not None:
        pose[:3, :3] = rot
    pose[:3, 3] = trans
    return pose


_ROT_X90 = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # local z -> rest +y


def part(kind: str, pose: np.ndarray | None = None, **params: float) -> dict:
    """One part of a description (parameters in metres or radians)."""
    return {"type": kind, "params": {k: float(v) for k, v in sorted(params.items())},
            "pose": np.eye(4) if pose is None else np.asarray(pose, dtype=np.float64)}


def mug_parts(radius: float, half_height: float, handle_major: float, handle_minor: float):
    """Mug = capped cylinder (axis z) + torus handle in the xz-plane on the +x side.

    Returns ``(parts, overlap_m3)``; the handle ring enters the body by 0.75 of its major
    radius, and lies within the body's height so the overlap is that with an infinite
    cylinder.
    """
    x_c = radius + 0.25 * handle_major
    if handle_major + handle_minor >= half_height:
        raise ValueError("mug handle taller than the body")
    parts = [part("cylinder", radius_m=radius, half_height_m=half_height),
             part("torus", _pose(_ROT_X90, (x_c, 0.0, 0.0)),
                  major_radius_m=handle_major, minor_radius_m=handle_minor)]
    return parts, mug_handle_overlap_m3(radius, x_c, handle_major, handle_minor)


def mug_handle_overlap_m3(radius: float, x_c: float, major: float, minor: float,
                          panels: int = 16) -> float:
    """Volume shared by the cylinder x^2 + y^2 <= radius^2 and a torus with axis y.

    The torus is centred at (x_c, 0, 0) with ring radius ``major`` and tube radius ``minor``.
    Integrated in the torus' cross-section coordinates with rho = major + minor*sin(u), which
    removes the square-root singularity at the tube's rim, by composite 16-point
    Gauss-Legendre (``panels`` panels in u, 4x as many around the ring). The default gives
    the overlap to ~1e-5 relative, under 1e-6 of a mug's volume (checked against a finer
    rule in the tests).
    """
    u, wu = _composite_gauss(-np.pi / 2, np.pi / 2, panels)
    psi, wp = _composite_gauss(0.0, 2 * np.pi, 4 * panels)
    rho = major + minor * np.sin(u)
    half_w = minor * np.cos(u)                       # tube half-width in y at this rho
    x = x_c + rho[:, None] * np.cos(psi)[None, :]
    cyl_half = np.sqrt(np.clip(radius**2 - x**2, 0.0, None))
    length = 2.0 * np.minimum(half_w[:, None], cyl_half)
    # d(rho) = minor*cos(u) du; area element rho d(rho) d(psi)
    integrand = length * (rho * minor * np.cos(u))[:, None]
    return float(wu @ integrand @ wp)


def _composite_gauss(a: float, b: float, panels: int) -> tuple[np.ndarray, np.ndarray]:
    """Nodes and weights of 16-point Gauss-Legendre on each of ``panels`` equal panels."""
    g, w = np.polynomial.legendre.leggauss(16)
    edges = np.linspace(a, b, panels + 1)
    half = 0.5 * (edges[1:] - edges[:-1])
    mid = 0.5 * (edges[1:] + edges[:-1])
    return (mid[:, None] + half[:, None] * g).ravel(), (half[:, None] * w).ravel()


def bottle_parts(radius: float, half_height: float, neck_radius: float, neck_length: float):
    """Bottle = capped cylinder body + capsule neck on the +z axis.

    The neck's lower hemisphere sits wholly inside the body (its spine starts 2 cm below the
    top), so the overlap is a half ball plus a cylinder: closed form.
    """
    if neck_radius >= radius:
        raise ValueError("bottle neck wider than the body")
    z_b = half_height - 0.02
    z_t = half_height + neck_length
    parts = [part("cylinder", radius_m=radius, half_height_m=half_height),
             part("capsule", _pose(None, (0.0, 0.0, 0.5 * (z_b + z_t))),
                  radius_m=neck_radius, half_length_m=0.5 * (z_t - z_b))]
    overlap = 2.0 / 3.0 * np.pi * neck_radius**3 + np.pi * neck_radius**2 * (half_height - z_b)
    return parts, float(overlap)


def sample_obman_object(rng: np.random.Generator, shape: str | None = None) -> dict:
    """Draw a hand-held object (3 to 20 cm) of ``shape`` (random among OBMAN_SHAPES if None).

    Returns
    -------
    dict
        The description (module docstring), centred on its bounding box.
    """
    if shape is None:
        shape = str(rng.choice(sorted(OBMAN_SHAPES)))
    u = rng.uniform
    overlap = 0.0
    if shape == "box":
        parts = [part("box", half_x_m=u(0.04, 0.08), half_y_m=u(0.022, 0.04),
                      half_z_m=u(0.006, 0.018))]
    elif shape == "cylinder":
        parts = [part("cylinder", radius_m=u(0.025, 0.045), half_height_m=u(0.03, 0.07))]
    elif shape == "sphere":
        parts = [part("sphere", radius_m=u(0.025, 0.05))]
    elif shape == "capsule":
        parts = [part("capsule", radius_m=u(0.012, 0.025), half_length_m=u(0.025, 0.06))]
    elif shape == "torus":
        parts = [part("torus", major_radius_m=u(0.03, 0.05), minor_radius_m=u(0.008, 0.015))]
    elif shape == "mug":
        parts, overlap = mug_parts(u(0.035, 0.045), u(0.04, 0.055), u(0.018, 0.024),
                                   u(0.005, 0.007))
    elif shape == "bottle":
        parts, overlap = bottle_parts(u(0.028, 0.04), u(0.05, 0.065), u(0.01, 0.015),
                                      u(0.025, 0.04))
    else:
        raise ValueError(f"unknown shape {shape!r}; known: {sorted(OBMAN_SHAPES)}")
    return make_description(shape, parts, overlap)


def make_description(shape: str, parts: list[dict], overlap_m3: float | None) -> dict:
    """Assemble a description and move its rest frame to the bounding-box centre.

    ``overlap_m3`` is the volume shared by the parts (None when unknown: volume is None).
    """
    desc = {"shape": shape, "parts": parts, "volume_m3": None}
    if overlap_m3 is not None:
        desc["volume_m3"] = float(sum(primitive_volume(p["type"], p["params"]) for p in parts)
                                  - overlap_m3)
    verts, _ = object_mesh(desc)
    centre = 0.5 * (verts.min(axis=0) + verts.max(axis=0))
    return transform_description(desc, _pose(None, -centre))


def transform_description(desc: dict, transform: np.ndarray) -> dict:
    """The description moved by a rigid ``transform`` (4, 4) (applied after the part poses)."""
    out = copy.deepcopy(desc)
    for p in out["parts"]:
        p["pose"] = np.asarray(transform, dtype=np.float64) @ p["pose"]
    return out


def scale_description(desc: dict, factor: float) -> dict:
    """The description scaled uniformly about the rest-frame origin by ``factor``."""
    out = copy.deepcopy(desc)
    for p in out["parts"]:
        p["params"] = {k: (v * factor if k.endswith("_m") else v) for k, v in p["params"].items()}
        p["pose"][:3, 3] *= factor
    if out["volume_m3"] is not None:
        out["volume_m3"] = float(out["volume_m3"] * factor**3)
    return out


def object_sdf(desc: dict, points: np.ndarray) -> np.ndarray:
    """Signed distance (metres, NEGATIVE INSIDE) from rest-frame ``points`` (N, 3) to the object.

    The minimum over parts: exact outside (see the module docstring for inside).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    best = np.full(len(pts), np.inf)
    for p in desc["parts"]:
        pose = p["pose"]
        local = (pts - pose[:3, 3]) @ pose[:3, :3]
        best = np.minimum(best, primitive_sdf(p["type"], p["params"], local))
    return best


def object_mesh(desc: dict) -> tuple[np.ndarray, np.ndarray]:
    """Closed mesh of the object in its rest frame: the boolean union of the posed parts.

    Returns
    -------
    vertices : (V, 3) float64, metres
    faces : (F, 3) int64
    """
    meshes = []
    for p in desc["parts"]:
        v, f = primitive_mesh(p["type"], p["params"])
        v = v @ p["pose"][:3, :3].T + p["pose"][:3, 3]
        meshes.append(trimesh.Trimesh(v, f, process=False))
    if len(meshes) == 1:
        return meshes[0].vertices.copy(), meshes[0].faces.astype(np.int64)
    union = trimesh.boolean.union(meshes, engine="manifold")
    return np.asarray(union.vertices, dtype=np.float64), np.asarray(union.faces, dtype=np.int64)


def face_parts(desc: dict, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) int64: for each face, the part whose surface is nearest to the face centroid."""
    cent = vertices[faces].mean(axis=1)
    dist = []
    for p in desc["parts"]:
        local = (cent - p["pose"][:3, 3]) @ p["pose"][:3, :3]
        dist.append(np.abs(primitive_sdf(p["type"], p["params"], local)))
    return np.argmin(np.stack(dist, axis=1), axis=1)
