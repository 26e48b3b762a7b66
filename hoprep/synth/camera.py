"""Pinhole cameras of the synthetic benchmark (OpenCV frame: x right, y down, z forward).

Pixel coordinates follow OpenCV: pixel (row i, column j) is centred at (u, v) = (j, i), so a
point projecting to (u, v) lies in the pixel ``[round(v), round(u)]``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["OBMAN_K", "OBMAN_SIZE", "CAM_EXTR", "intrinsics", "pixel_rays", "look_at"]

OBMAN_SIZE = 256
# ObMan: 60 mm lens, 32 mm sensor, 256 px (docs/datasets-format.md#obman-camera).
OBMAN_K = np.array([[480.0, 0.0, 128.0], [0.0, 480.0, 128.0], [0.0, 0.0, 1.0]])
# Blender camera frame (y up, looking down -z) <-> OpenCV camera frame; its own inverse.
CAM_EXTR = np.diag([1.0, -1.0, -1.0])


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """(3, 3) float64 camera matrix."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def pixel_rays(K: np.ndarray, width: int, height: int, flat: np.ndarray | None = None) -> np.ndarray:
    """Ray directions through pixel centres, (N, 3) float64, z = 1.

    ``flat`` selects pixels by row-major index (``row * width + column``); None means every
    pixel of the ``width`` x ``height`` image, in row-major order. Since each direction has
    z = 1, a ray parameter t along it is the hit's depth z in metres.
    """
    if flat is None:
        flat = np.arange(width * height)
    i, j = np.divmod(np.asarray(flat), width)
    K = np.asarray(K, dtype=np.float64)
    y = (i - K[1, 2]) / K[1, 1]
    x = (j - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x, y, np.ones(len(x))], axis=1)


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(4, 4) camera-to-world transform of an OpenCV camera at ``eye`` looking at ``target``.

    ``up`` is the world direction that should appear upwards in the image (towards -y).
    """
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: up is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, y, z], axis=1)
    pose[:3, 3] = eye
    return pose
