"""Mesh pictures without OpenGL: orthographic ray casting (Embree) with Lambert shading.

The view looks along the camera's +z axis (OpenCV frame: x right, y down, z forward), so a
picture shows the meshes as the input camera saw them, without perspective. Prediction and
ground truth of a sample are rendered with the same :class:`View`, so they can be compared
pixel for pixel.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from hoprep.errors import InputError
from hoprep.geometry import RayScene, face_normals

__all__ = ["View", "fit_view", "render", "HAND_RGB", "OBJ_RGB"]

HAND_RGB = (0.93, 0.72, 0.60)
OBJ_RGB = (0.35, 0.55, 0.85)
BACKGROUND = 1.0
# Light from the viewer, a little up and to the left, so that surfaces facing the camera
# are bright and their relief still shows.
_LIGHT = np.array([-0.35, -0.45, -1.0]) / np.linalg.norm([-0.35, -0.45, -1.0])
_AMBIENT = 0.25


@dataclass(frozen=True)
class View:
    """An orthographic view along +z.

    Attributes
    ----------
    x0, y0 : float
        Camera-frame coordinates (metres) of the image's top-left corner.
    pixel_m : float
        Pixel size in metres (square pixels).
    z0 : float
        z of the ray origins (in front of every mesh).
    width, height : int
        Image size in pixels.
    """

    x0: float
    y0: float
    pixel_m: float
    z0: float
    width: int
    height: int


def fit_view(meshes: Sequence[tuple[np.ndarray, np.ndarray]], size: int = 192,
             margin: float = 0.08) -> View:
    """A square view framing all ``meshes`` (their x-y bounding box plus ``margin``).

    Parameters
    ----------
    meshes : sequence of (vertices (V, 3) float, faces (F, 3) int)
        Metres, camera frame.
    size : int
        Width = height in pixels.
    margin : float
        Border as a fraction of the larger box side.
    """
    if not meshes:
        raise InputError(None, "fit_view needs at least one mesh")
    pts = np.concatenate([np.asarray(v, dtype=np.float64) for v, _ in meshes])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    side = max(hi[0] - lo[0], hi[1] - lo[1], 1e-6) * (1.0 + 2.0 * margin)
    center = 0.5 * (lo + hi)
    depth = max(hi[2] - lo[2], side)
    return View(center[0] - side / 2, center[1] - side / 2, side / size, lo[2] - depth,
                size, size)


def render(meshes: Sequence[tuple[np.ndarray, np.ndarray]], colors: Sequence[tuple[float, float, float]],
           view: View) -> np.ndarray:
    """Render ``meshes`` with Lambert shading (two-sided) on a white background.

    Parameters
    ----------
    meshes : sequence of (vertices (V, 3) float, faces (F, 3) int)
        Metres, camera frame; may be empty (a blank picture).
    colors : sequence of (r, g, b) floats in [0, 1]
        One base colour per mesh.
    view : View

    Returns
    -------
    (height, width, 3) uint8
        The picture; rows go down the camera's y axis, columns along x.
    """
    if len(colors) != len(meshes):
        raise InputError(None, f"render got {len(meshes)} meshes but {len(colors)} colours")
    image = np.full((view.height * view.width, 3), BACKGROUND)
    if meshes:
        rows, cols = np.mgrid[0:view.height, 0:view.width]
        origins = np.column_stack([
            view.x0 + (cols.ravel() + 0.5) * view.pixel_m,
            view.y0 + (rows.ravel() + 0.5) * view.pixel_m,
            np.full(rows.size, view.z0)])
        dirs = np.tile([0.0, 0.0, 1.0], (rows.size, 1))
        hits = RayScene(meshes).first_hit(origins, dirs)
        normals = [face_normals(np.asarray(v, np.float64), np.asarray(f, np.int64))[0]
                   for v, f in meshes]
        for k, (normal, color) in enumerate(zip(normals, colors)):
            sel = hits.mesh_id == k
            # Predicted meshes are not reliably oriented: shade both sides alike.
            lambert = np.abs(normal[hits.tri_id[sel]] @ _LIGHT)
            shade = _AMBIENT + (1.0 - _AMBIENT) * lambert
            image[sel] = shade[:, None] * np.asarray(color)[None, :]
    return np.clip(np.round(image * 255), 0, 255).astype(np.uint8).reshape(view.height, view.width, 3)
