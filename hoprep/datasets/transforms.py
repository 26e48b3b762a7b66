"""Small rigid-geometry helpers shared by the dataset adapters.

Plain functions over numpy arrays, float64, metres. They encode the conventions gSDF's
preprocessing uses (docs/datasets-format.md#obman-objects, #obman-in-gsdf, #dexycb-in-gsdf): ObMan's Blender-to-camera flip, the polar
decomposition of ObMan's affine object transform, the two bounding-box corner orders, and the
rotation-only Procrustes that recovers ObMan's camera-frame wrist rotation.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from hoprep.errors import InputError

#: Blender (y up, camera looks down -z) to camera/OpenCV (y down, z forward); no translation.
CAM_FLIP = np.diag([1.0, -1.0, -1.0])

# Corner orders as 0/1 masks over (x, y, z): 0 picks the minimum, 1 the maximum.
# ObMan (gSDF cocoify_obman): z slowest, then x, then y.
_OBMAN_ORDER = np.array([[0, 0, 0], [0, 1, 0], [1, 0, 0], [1, 1, 0],
                         [0, 0, 1], [0, 1, 1], [1, 0, 1], [1, 1, 1]], dtype=bool)
# trimesh.bounds.corners (gSDF cocoify_dexycb): counter-clockwise bottom face, then top face.
_TRIMESH_ORDER = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                           [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], dtype=bool)
CORNER_ORDERS = {"obman": _OBMAN_ORDER, "trimesh": _TRIMESH_ORDER}


def box_corners(lo: np.ndarray, hi: np.ndarray, order: str) -> np.ndarray:
    """The 8 corners of the axis-aligned box ``[lo, hi]``.

    Parameters
    ----------
    lo, hi : (3,) float
        Minimum and maximum corner.
    order : {"obman", "trimesh"}
        Corner order (see module docstring and docs/readers.md).

    Returns
    -------
    (8, 3) float64
    """
    if order not in CORNER_ORDERS:
        raise ValueError(f"unknown corner order {order!r}; expected one of {sorted(CORNER_ORDERS)}")
    lo = np.asarray(lo, dtype=np.float64).reshape(3)
    hi = np.asarray(hi, dtype=np.float64).reshape(3)
    return np.where(CORNER_ORDERS[order], hi, lo)


def apply_transform(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``R @ p + t`` for each row of ``points``.

    Parameters
    ----------
    transform : (3, 4) or (4, 4) float
        ``[R | t]``; the last row of a 4x4 is ignored (affine transforms only).
    points : (N, 3) float

    Returns
    -------
    (N, 3) float64
    """
    transform = np.asarray(transform, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    return points @ transform[:3, :3].T + transform[:3, 3]


def homogeneous(rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """The 4x4 matrix ``[[R, t], [0, 1]]`` in float64."""
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = np.asarray(trans, dtype=np.float64).reshape(3)
    return out


def polar_rotation(matrix: np.ndarray, path=None) -> np.ndarray:
    """The rotation factor ``U`` of the polar decomposition ``A = U @ P``.

    ObMan's ``affine_transform`` holds rotation times scale; gSDF keeps only ``U``
    (``scipy.linalg.polar``), the orthonormal matrix nearest to ``A``.

    Parameters
    ----------
    matrix : (3, 3) float
    path : path-like, optional
        The file the matrix came from, named in the error.

    Raises
    ------
    InputError
        When the matrix is singular, not finite, or a reflection (det < 0): no rotation
        describes it.
    """
    matrix = np.asarray(matrix, dtype=np.float64)
    if not np.isfinite(matrix).all():
        raise InputError(path, "object transform contains NaN or infinite values")
    det = np.linalg.det(matrix)
    if abs(det) < 1e-12:
        raise InputError(path, "object transform is singular (determinant 0)")
    if det < 0:
        raise InputError(path, "object transform is a reflection (negative determinant)")
    return scipy.linalg.polar(matrix)[0]


def rigid_procrustes(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation and translation mapping ``source`` onto ``target``.

    Minimises ``sum |R @ s_i + t - t_i|^2`` over proper rotations (no scale, no reflection;
    Kabsch's SVD solution with the determinant correction).

    Parameters
    ----------
    source, target : (N, 3) float
        Corresponding points, N >= 3, not all collinear.

    Returns
    -------
    rot : (3, 3) float64
        Proper rotation (det = +1).
    trans : (3,) float64
    """
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if source.shape != target.shape or source.ndim != 2 or source.shape[1] != 3:
        raise ValueError(f"source and target must both be (N, 3); got {source.shape}, {target.shape}")
    c_src, c_tgt = source.mean(axis=0), target.mean(axis=0)
    cov = (source - c_src).T @ (target - c_tgt)
    u, _, vt = np.linalg.svd(cov)
    # Flip the weakest axis when the best orthogonal map would be a reflection.
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rot, c_tgt - rot @ c_src


def rotation_to_axis_angle(rot: np.ndarray) -> np.ndarray:
    """Axis-angle (3,) float64 of a proper rotation matrix, angle in radians in [0, pi]."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(rot, dtype=np.float64)).as_rotvec()


def min_distance(points_a: np.ndarray, points_b: np.ndarray) -> float:
    """Smallest Euclidean distance between a point of ``points_a`` and one of ``points_b``.

    Parameters
    ----------
    points_a : (N, 3) float
    points_b : (M, 3) float

    Returns
    -------
    float
        Metres (the units of the inputs).
    """
    from scipy.spatial import cKDTree

    dist, _ = cKDTree(np.asarray(points_b, dtype=np.float64)).query(np.asarray(points_a, dtype=np.float64))
    return float(dist.min())
