"""gSDF's image crop for DexYCB: bounding box, affine crop warp, intrinsics after the crop.

Conventions (docs/datasets-format.md#dexycb-in-gsdf, #crop-and-camera): pixel coordinates (u, v) with u to the right
and v down; a box is ``[x0, y0, w, h]`` in pixels; intrinsics are 3x3
``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``; cameras are OpenCV (x right, y down, z forward).

Two cameras describe the 256x256 crop:

* the *affine crop* camera (:func:`crop_intrinsics`): the image written to disk is an affine warp
  of the original (:func:`crop_transform`, :func:`crop_image`), so projecting camera-frame points
  with ``K_crop = A @ K`` lands exactly where the warp moves their original projections;
* the *virtual camera* of gSDF's perspective-crop option ``'same'``
  (:func:`virtual_camera`): a camera with the same focal lengths, rotated by ``R`` so that its
  optical axis passes through the box centre. Points are taken into its frame with
  ``X_v = R.T @ X`` (gSDF's ``rot_cam_extr``); their projections equal the original image
  points mapped by the homography ``K_v @ R.T @ inv(K)`` and the
  box centre maps to the crop centre. They match the affine crop only near the box centre.
"""

from __future__ import annotations

import cv2
import numpy as np

CROP_SIZE = 256
BBOX_MARGIN_PX = 10.0
BBOX_SCALE = 1.25


def _as_points(a: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or len(a) == 0 or not np.isfinite(a).all():
        raise ValueError(f"{name} must be a finite (n, 2) array of pixels, got shape {a.shape}")
    return a


def _as_bbox(bbox: np.ndarray) -> np.ndarray:
    bbox = np.asarray(bbox, dtype=np.float64).reshape(-1)
    if bbox.shape != (4,) or not np.isfinite(bbox).all() or bbox[2] <= 0 or bbox[3] <= 0:
        raise ValueError(f"bbox must be [x0, y0, w, h] with w, h > 0, got {bbox}")
    return bbox


def _as_intrinsics(K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape == (3, 4):  # gSDF's PerspectiveCamera.K
        K = K[:, :3]
    if K.shape != (3, 3) or K[2, 2] != 1 or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K must be 3x3 intrinsics [[fx,0,cx],[0,fy,cy],[0,0,1]], got {K.tolist()}")
    return K


def hand_object_bbox(joints_2d: np.ndarray, corners_2d: np.ndarray,
                     margin_px: float = BBOX_MARGIN_PX) -> np.ndarray:
    """The raw gSDF DexYCB box: around the 21 hand joints and the 8 object corners, plus a margin.

    Parameters
    ----------
    joints_2d : (21, 2) float
        Hand joints in pixels.
    corners_2d : (8, 2) float
        Projected object bounding-box corners in pixels.
    margin_px : float
        Grown on each side (gSDF: 10 px, i.e. ``[tl - 10, size + 20]``).

    Returns
    -------
    (4,) float64
        ``[x0, y0, w, h]`` in pixels, before :func:`process_bbox`.
    """
    pts = np.vstack([_as_points(joints_2d, "joints_2d"), _as_points(corners_2d, "corners_2d")])
    tl, br = pts.min(axis=0), pts.max(axis=0)
    return np.concatenate([tl - margin_px, br - tl + 2 * margin_px])


def process_bbox(bbox: np.ndarray, aspect_ratio: float = 1.0, scale: float = BBOX_SCALE) -> np.ndarray:
    """gSDF's ``process_bbox``: keep the centre, grow the shorter side to ``aspect_ratio`` (w/h),
    then multiply width and height by ``scale``. Returns a new ``[x0, y0, w, h]`` (float64)."""
    x0, y0, w, h = _as_bbox(bbox)
    cx, cy = x0 + w / 2, y0 + h / 2
    if w > aspect_ratio * h:
        h = w / aspect_ratio
    elif w < aspect_ratio * h:
        w = h * aspect_ratio
    w, h = w * scale, h * scale
    return np.array([cx - w / 2, cy - h / 2, w, h])


def crop_transform(bbox: np.ndarray, out_size: tuple[int, int] = (CROP_SIZE, CROP_SIZE),
                   scale: float = 1.0, rot_deg: float = 0.0) -> np.ndarray:
    """The 2x3 affine taking original pixels into the crop (gSDF ``gen_trans_from_patch_cv``).

    The box centre goes to the crop centre; the box's half-width and half-height vectors,
    scaled by ``scale`` and rotated by ``rot_deg`` (counter-clockwise in the (u, v) frame as the
    formula writes it: ``u' = u cos - v sin``), go to the crop's half-width and half-height.

    Parameters
    ----------
    bbox : (4,) float
        ``[x0, y0, w, h]`` pixels.
    out_size : (height, width) of the crop in pixels.
    scale, rot_deg : float
        gSDF's augmentation parameters (1 and 0 for preprocessing).

    Returns
    -------
    (2, 3) float64
        ``[u', v'] = A[:, :2] @ [u, v] + A[:, 2]``; usable with ``cv2.warpAffine``.
    """
    x0, y0, w, h = _as_bbox(bbox)
    out_h, out_w = out_size
    c, s = np.cos(np.deg2rad(rot_deg)), np.sin(np.deg2rad(rot_deg))
    rot = np.array([[c, -s], [s, c]])
    # Columns: where the crop's right and down half-vectors come from in the source...
    src = rot @ np.diag([w * scale / 2, h * scale / 2])
    # ...and where they go.
    dst = np.diag([out_w / 2, out_h / 2])
    lin = dst @ np.linalg.inv(src)
    t = np.array([out_w / 2, out_h / 2]) - lin @ np.array([x0 + w / 2, y0 + h / 2])
    return np.hstack([lin, t[:, None]])


def crop_image(image: np.ndarray, bbox: np.ndarray,
               out_size: tuple[int, int] = (CROP_SIZE, CROP_SIZE)) -> np.ndarray:
    """Warp ``image`` (H, W[, C]) into the ``out_size`` crop of ``bbox`` (bilinear; outside is 0)."""
    trans = crop_transform(bbox, out_size)
    return cv2.warpAffine(image, trans, (int(out_size[1]), int(out_size[0])), flags=cv2.INTER_LINEAR)


def crop_intrinsics(K: np.ndarray, bbox: np.ndarray,
                    out_size: tuple[int, int] = (CROP_SIZE, CROP_SIZE)) -> np.ndarray:
    """Intrinsics of the affine crop: ``fx * out_w / w``, ``cx' = (cx - x0) * out_w / w``, etc.

    Returns
    -------
    (3, 3) float64
        Projects camera-frame points straight into the crop written by :func:`crop_image`.
    """
    A = np.vstack([crop_transform(bbox, out_size), [0.0, 0.0, 1.0]])
    return A @ _as_intrinsics(K)


def resize_intrinsics(K: np.ndarray, from_size: tuple[float, float], to_size: tuple[int, int]) -> np.ndarray:
    """gSDF ``update_intrinsics_after_resize``: fx, cx times to_w / from_w; fy, cy times to_h / from_h.

    Sizes are (height, width).
    """
    K = _as_intrinsics(K).copy()
    K[0] *= to_size[1] / from_size[1]
    K[1] *= to_size[0] / from_size[0]
    K[2] = [0.0, 0.0, 1.0]
    return K


def virtual_camera(K: np.ndarray, bbox: np.ndarray,
                   out_size: tuple[int, int] = (CROP_SIZE, CROP_SIZE)) -> tuple[np.ndarray, np.ndarray]:
    """gSDF's virtual camera after the crop (option ``'same'``) and the resize to ``out_size``.

    With ``(x, y, 1) = inv(K) @ (box centre, 1)``, ``R = R_y(phi) @ R_x(theta)`` where
    ``sin(theta) = -y / sqrt(1 + x^2 + y^2)``, ``sin(phi) = x / sqrt(1 + x^2)``: ``R`` turns the
    z axis onto the ray through the box centre. The focal lengths are kept, the principal
    point moves to the box centre, then both scale with the resize.

    Returns
    -------
    K_virtual : (3, 3) float64
        Intrinsics of the virtual crop camera (principal point = crop centre).
    R : (3, 3) float64
        Rotation from the virtual camera frame to the original one; camera-frame points go to
        the virtual frame with ``R.T @ X``.
    """
    K = _as_intrinsics(K)
    x0, y0, w, h = _as_bbox(bbox)
    x, y, _ = np.linalg.solve(K, [x0 + w / 2, y0 + h / 2, 1.0])
    n2, n1 = np.sqrt(1 + x * x + y * y), np.sqrt(1 + x * x)
    st, ct = -y / n2, n1 / n2
    sp, cp = x / n1, 1 / n1
    r_x = np.array([[1, 0, 0], [0, ct, -st], [0, st, ct]])
    r_y = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    k_virtual = np.array([[K[0, 0], 0, w / 2], [0, K[1, 1], h / 2], [0, 0, 1]])
    return resize_intrinsics(k_virtual, (h, w), out_size), r_y @ r_x


def project(K: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Pinhole projection of (n, 3) camera-frame points (z > 0) to (n, 2) pixels."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (n, 3), got {points.shape}")
    if (points[:, 2] <= 0).any():
        raise ValueError("cannot project points at or behind the camera (z <= 0)")
    uvw = points @ _as_intrinsics(K).T
    return uvw[:, :2] / uvw[:, 2:3]
