"""hoprep.crop: gSDF bbox processing, crop warp, intrinsics and the virtual camera."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hoprep.crop import (crop_image, crop_intrinsics, crop_transform, hand_object_bbox,
                         process_bbox, project, resize_intrinsics, virtual_camera)

K = np.array([[613.08, 0, 313.03], [0, 612.0, 245.01], [0, 0, 1]])


def apply_affine(trans: np.ndarray, points) -> np.ndarray:
    """Map (n, 2) pixel points with a 2x3 affine (the reference the crop is checked against)."""
    points = np.asarray(points, dtype=np.float64)
    return points @ np.asarray(trans)[:, :2].T + np.asarray(trans)[:, 2]


def virtual_homography(K: np.ndarray, bbox) -> np.ndarray:
    """The homography from original pixels to gSDF's virtual crop: ``K_v @ R.T @ inv(K)``."""
    k_virtual, R = virtual_camera(K, bbox)
    return k_virtual @ R.T @ np.linalg.inv(K)


def _scene(rng, centre=(0.08, -0.05, 0.6)):
    """21 joints and 8 box corners in front of the camera (metres)."""
    joints = np.asarray(centre) + rng.normal(scale=0.04, size=(21, 3))
    corners = np.asarray(centre) + 0.05 * np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)])
    return joints, corners


def test_bbox_margin_and_process():
    joints = np.array([[100.0, 50.0], [140.0, 60.0]] + [[120.0, 55.0]] * 19)
    corners = np.array([[110.0, 58.0]] * 7 + [[130.0, 90.0]])
    box = hand_object_bbox(joints, corners)
    np.testing.assert_allclose(box, [90, 40, 60, 60])  # tl-10, size+20 (40x40 -> 60x60)
    wide = process_bbox([10, 20, 80, 40])
    np.testing.assert_allclose(wide, [50 - 50, 40 - 50, 100, 100])  # centre kept, 80x80 x1.25
    tall = process_bbox([0, 0, 10, 30])
    np.testing.assert_allclose(tall[2:], [37.5, 37.5])
    np.testing.assert_allclose(tall[:2] + tall[2:] / 2, [5, 15])
    with pytest.raises(ValueError):
        process_bbox([0, 0, 0, 10])
    with pytest.raises(ValueError):
        hand_object_bbox(np.full((21, 2), np.nan), corners)


def test_crop_transform_matches_cv2_three_point_construction():
    box = np.array([200.0, 100.0, 150.0, 150.0])
    for scale, rot in ((1.0, 0.0), (1.1, 30.0)):
        A = crop_transform(box, (256, 256), scale, rot)
        # the box centre lands in the crop centre; box corners land on the crop border (no rot)
        np.testing.assert_allclose(apply_affine(A, [[275.0, 175.0]]), [[128, 128]], atol=1e-9)
        c, s = np.cos(np.deg2rad(rot)), np.sin(np.deg2rad(rot))
        down = np.array([-s, c]) * 75 * scale
        right = np.array([c, s]) * 75 * scale
        src = np.float32([[275, 175], [275, 175] + down, [275, 175] + right])
        dst = np.float32([[128, 128], [128, 256], [256, 128]])
        np.testing.assert_allclose(A, cv2.getAffineTransform(src, dst), atol=1e-4)
    A = crop_transform(box)
    np.testing.assert_allclose(apply_affine(A, [[200.0, 100.0], [350.0, 250.0]]), [[0, 0], [256, 256]])


def test_projection_with_crop_intrinsics_equals_warped_2d_joints():
    rng = np.random.default_rng(0)
    joints, corners = _scene(rng)
    j2d, c2d = project(K, joints), project(K, corners)
    box = process_bbox(hand_object_bbox(j2d, c2d))
    k_crop = crop_intrinsics(K, box)
    warped = apply_affine(crop_transform(box), j2d)
    assert np.abs(project(k_crop, joints) - warped).max() < 0.01
    # it is gSDF's "crop then resize" intrinsics: fx * 256 / w, cx' = (cx - x0) * 256 / w
    x0, y0, w, h = box
    np.testing.assert_allclose(k_crop, resize_intrinsics(
        [[K[0, 0], 0, K[0, 2] - x0], [0, K[1, 1], K[1, 2] - y0], [0, 0, 1]], (h, w), (256, 256)))
    assert np.all((warped >= 0) & (warped <= 256))


def test_crop_image_moves_a_pixel_where_the_transform_says():
    img = np.zeros((480, 640), np.float32)
    img[300, 410] = 1.0  # a lone bright pixel, blurred so that bilinear sampling sees it
    img = cv2.GaussianBlur(img, (0, 0), 2)
    box = np.array([336.0, 236.0, 128.0, 128.0])  # 2x zoom
    out = crop_image(img, box)
    assert out.shape == (256, 256)
    v, u = np.mgrid[:256, :256]
    centroid = np.array([(u * out).sum(), (v * out).sum()]) / out.sum()
    # pixel centres: the warp maps integer source coordinates to integer crop coordinates
    np.testing.assert_allclose(centroid, apply_affine(crop_transform(box), [[410, 300]])[0], atol=0.1)


def test_virtual_camera_rotation_and_projection_consistency():
    rng = np.random.default_rng(1)
    joints, corners = _scene(rng)
    j2d = project(K, joints)
    box = process_bbox(hand_object_bbox(j2d, project(K, corners)))
    k_v, R = virtual_camera(K, box)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    ray = np.linalg.solve(K, [box[0] + box[2] / 2, box[1] + box[3] / 2, 1.0])
    np.testing.assert_allclose(R[:, 2], ray / np.linalg.norm(ray), atol=1e-12)  # axis on the ray
    # a point on the ray through the box centre projects to the crop centre
    np.testing.assert_allclose(project(k_v, (R.T @ (0.7 * ray))[None]), [[128, 128]], atol=1e-9)
    np.testing.assert_allclose(np.diag(k_v)[:2], K.diagonal()[:2] * 256 / box[2:])
    # rotated joints projected with the virtual intrinsics == 2-D joints mapped by the homography
    H = virtual_homography(K, box)
    uvw = np.c_[j2d, np.ones(21)] @ H.T
    virt = project(k_v, joints @ R)  # rows of joints @ R are R.T @ X
    assert np.abs(virt - uvw[:, :2] / uvw[:, 2:]).max() < 0.01
    # near the axis the virtual crop agrees with the affine crop, and it differs off-axis
    affine = apply_affine(crop_transform(box), j2d)
    assert np.abs(virt - affine).max() < 10.0
    assert np.abs(virt - affine).max() > 0.01


def test_virtual_camera_is_identity_for_obman_full_frame():
    k_obman = np.array([[480.0, 0, 128], [0, 480.0, 128], [0, 0, 1]])
    k_v, R = virtual_camera(k_obman, [0, 0, 256, 256])
    np.testing.assert_allclose(R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(k_v, k_obman)
    np.testing.assert_allclose(crop_intrinsics(k_obman, [0, 0, 256, 256]), k_obman)
