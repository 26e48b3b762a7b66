"""Rendering without OpenGL: ray casting (:class:`hoprep.geometry.raycast.RayScene`).

One ray per pixel centre from the camera origin (OpenCV frame). The first hit gives, per
pixel, which mesh and triangle is visible and its depth; colour is plain Lambert shading of
per-face colours under one directional light plus ambient light, over a background image.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from hoprep.geometry import RayScene, face_normals
from hoprep.synth.camera import pixel_rays

__all__ = ["Hits", "cast", "composite", "shade", "noise_background", "encode_jpg", "encode_png",
           "hand_face_colours", "part_face_colours"]


@dataclass
class Hits:
    """Per-pixel first hits of one render.

    Attributes
    ----------
    mesh_id : (H, W) int32
        Index of the visible mesh in the list given to :func:`cast`; -1 for background.
    tri_id : (H, W) int32
        Visible triangle of that mesh; -1 for background.
    depth : (H, W) float64
        Depth z of the visible surface in metres (camera frame); 0 for background.
    """

    mesh_id: np.ndarray
    tri_id: np.ndarray
    depth: np.ndarray


def cast(meshes: Sequence[tuple[np.ndarray, np.ndarray]], K: np.ndarray, width: int,
         height: int, cam_to_world: np.ndarray | None = None,
         scene: RayScene | None = None) -> Hits:
    """Ray-cast meshes (metres) into a ``width`` x ``height`` image with intrinsics ``K``.

    Parameters
    ----------
    meshes : sequence of (vertices (V, 3), faces (F, 3))
        In the camera frame, or in a world frame when ``cam_to_world`` is given.
    cam_to_world : (4, 4) float or None
        Pose of the (OpenCV) camera in the meshes' frame; None: the identity.
    scene : RayScene or None
        A scene already built over ``meshes`` (lets several cameras share one build).

    Only pixels inside the projected bounding rectangle of some mesh get a ray (all pixels
    when a vertex lies behind the camera): a mesh cannot cover a pixel outside the
    projection of its own vertices.
    """
    rot, centre = _camera(cam_to_world)
    flat = _footprint([(np.asarray(v) - centre) @ rot for v, _ in meshes], K, width, height)
    dirs = pixel_rays(K, width, height, flat) @ rot.T
    scene = scene if scene is not None else RayScene(list(meshes))
    hits = scene.first_hit(np.broadcast_to(centre, dirs.shape), dirs)
    mesh_id = np.full(width * height, -1, np.int32)
    tri_id = np.full(width * height, -1, np.int32)
    depth = np.zeros(width * height)
    mesh_id[flat], tri_id[flat] = hits.mesh_id, hits.tri_id
    # Directions have camera z = 1, so t is the depth itself.
    depth[flat] = np.where(hits.mesh_id >= 0, hits.t, 0.0)
    shape = (height, width)
    return Hits(mesh_id.reshape(shape), tri_id.reshape(shape), depth.reshape(shape))


def composite(front: Hits, back: Hits, back_offset: int) -> Hits:
    """Merge two renders of the same camera by depth (the nearer surface wins per pixel).

    ``back``'s mesh ids are shifted by ``back_offset`` so that both index one mesh list.
    Lets a video re-cast only what moved (e.g. the hand) over a cached render of the rest.
    """
    mesh_id, tri_id, depth = front.mesh_id.copy(), front.tri_id.copy(), front.depth.copy()
    cand = np.flatnonzero(back.mesh_id.ravel() >= 0)   # few pixels: update only those
    near = back.depth.ravel()[cand]
    take = cand[(mesh_id.ravel()[cand] < 0) | (near < depth.ravel()[cand])]
    mesh_id.ravel()[take] = back.mesh_id.ravel()[take] + back_offset
    tri_id.ravel()[take] = back.tri_id.ravel()[take]
    depth.ravel()[take] = back.depth.ravel()[take]
    return Hits(mesh_id, tri_id, depth)


def _camera(cam_to_world: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    if cam_to_world is None:
        return np.eye(3), np.zeros(3)
    T = np.asarray(cam_to_world, dtype=np.float64)
    return T[:3, :3], T[:3, 3]


def _footprint(cam_verts: list[np.ndarray], K, width: int, height: int) -> np.ndarray:
    """Flat indices of the pixels inside any mesh's projected bounding rectangle."""
    mask = np.zeros((height, width), bool)
    for pts in cam_verts:
        if (pts[:, 2] <= 1e-6).any():
            return np.arange(width * height)
        uvw = pts @ np.asarray(K, dtype=np.float64).T
        uv = uvw[:, :2] / uvw[:, 2:3]
        j0, i0 = np.clip(np.floor(uv.min(axis=0)).astype(int) - 1, 0, [width, height])
        j1, i1 = np.clip(np.ceil(uv.max(axis=0)).astype(int) + 2, 0, [width, height])
        mask[i0:i1, j0:j1] = True
    return np.flatnonzero(mask)


def shade(hits: Hits, meshes: Sequence[tuple[np.ndarray, np.ndarray]],
          face_colours: Sequence[np.ndarray], K: np.ndarray, light_dir: np.ndarray,
          background: np.ndarray, ambient: float = 0.35,
          cam_to_world: np.ndarray | None = None) -> np.ndarray:
    """Lambert-shaded RGB image of a render.

    Parameters
    ----------
    hits : Hits
        The render (from :func:`cast` with the same meshes and K).
    meshes : sequence of (vertices (V, 3), faces (F, 3))
        The meshes, camera frame.
    face_colours : sequence of (F, 3) float
        Albedo per face of each mesh, RGB in [0, 1].
    light_dir : (3,) float
        Direction towards the light, camera frame (normalised here).
    background : (H, W, 3) uint8
        RGB shown where no mesh is hit.
    ambient : float
        Share of light that reaches every surface regardless of orientation.
    cam_to_world : (4, 4) float or None
        As for :func:`cast` (meshes in a world frame).

    Returns
    -------
    (H, W, 3) uint8 RGB image.
    """
    h, w = hits.mesh_id.shape
    img = np.array(background, dtype=np.uint8).reshape(h * w, 3)
    mid, tid = hits.mesh_id.ravel(), hits.tri_id.ravel()
    rot, _ = _camera(cam_to_world)
    light = rot @ np.asarray(light_dir, dtype=np.float64) / np.linalg.norm(light_dir)
    for i, (verts, faces) in enumerate(meshes):
        sel = np.flatnonzero(mid == i)
        if len(sel) == 0:
            continue
        normals = face_normals(np.asarray(verts, dtype=np.float64), np.asarray(faces))[0][tid[sel]]
        # Both sides are visible: turn each normal towards the viewer before lighting.
        facing = np.einsum("ij,ij->i", normals, pixel_rays(K, w, h, sel) @ rot.T) > 0
        normals[facing] *= -1.0
        lambert = np.clip(normals @ light, 0.0, None)
        rgb = np.asarray(face_colours[i])[tid[sel]] * (ambient + (1 - ambient) * lambert)[:, None]
        img[sel] = np.clip(np.round(rgb * 255.0), 0, 255).astype(np.uint8)
    return img.reshape(h, w, 3)


def noise_background(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """(H, W, 3) uint8 RGB background: smooth colour blobs plus fine grain."""
    # Muted colours (near grey) so the hand and object stand out, as on ObMan's LSUN scenes.
    base = rng.uniform(0.3, 0.6)
    coarse = (base + rng.uniform(-0.15, 0.15, size=(6, 6, 3))).astype(np.float32)
    smooth = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    grain = rng.normal(0.0, 0.02, size=(height, width, 3)).astype(np.float32)
    return np.clip(np.round((smooth + grain) * 255.0), 0, 255).astype(np.uint8)


def encode_jpg(rgb: np.ndarray, quality: int = 95) -> bytes:
    """JPEG bytes of an RGB uint8 image (libjpeg is deterministic for the same input)."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("cv2 failed to encode a JPEG")
    return buf.tobytes()


def encode_png(img: np.ndarray) -> bytes:
    """PNG bytes of ``img`` exactly as cv2.imwrite would store it (channel 0 = file's B)."""
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError("cv2 failed to encode a PNG")
    return buf.tobytes()


# Skin tones (RGB in [0, 1]) that the hand's albedo is drawn around.
_SKIN = np.array([[0.96, 0.80, 0.69], [0.89, 0.67, 0.53], [0.78, 0.57, 0.44],
                  [0.55, 0.38, 0.28], [0.92, 0.74, 0.62]])


def hand_face_colours(rng: np.random.Generator, coarse_parts: np.ndarray) -> np.ndarray:
    """(F, 3) albedo of the hand: one skin tone, the palm a little lighter than the fingers."""
    tone = _SKIN[rng.integers(len(_SKIN))] * rng.uniform(0.9, 1.05)
    cols = np.tile(tone, (len(coarse_parts), 1))
    cols[np.asarray(coarse_parts) == 0] *= 1.08
    return np.clip(cols, 0.0, 1.0)


def part_face_colours(rng: np.random.Generator, face_part: np.ndarray, n_parts: int) -> np.ndarray:
    """(F, 3) albedo of an object: one saturated random colour per part."""
    hsv = np.stack([rng.uniform(0, 180, n_parts), rng.uniform(120, 230, n_parts),
                    rng.uniform(150, 250, n_parts)], axis=1).astype(np.uint8)
    rgb = cv2.cvtColor(hsv[None], cv2.COLOR_HSV2RGB)[0].astype(np.float64) / 255.0
    return rgb[np.asarray(face_part)]
