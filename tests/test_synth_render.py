"""Camera model and ray-cast renderer of the synthetic benchmark, on analytic scenes."""

from __future__ import annotations

import numpy as np
import pytest

from hoprep.synth import render as R
from hoprep.crop import project
from hoprep.synth.camera import OBMAN_K, look_at, pixel_rays
from hoprep.synth.obman import encode_depth
from hoprep.synth.primitives import primitive_mesh


def test_pixel_rays_invert_the_projection():
    K = np.array([[613.0, 0.5, 313.0], [0.0, 612.0, 245.0], [0.0, 0.0, 1.0]])
    rays = pixel_rays(K, 640, 480)
    idx = np.array([0, 639, 640 * 100 + 17, 640 * 480 - 1])
    uv = project(K, rays[idx] * 0.7)
    np.testing.assert_allclose(uv, np.stack([idx % 640, idx // 640], axis=1), atol=1e-9)
    np.testing.assert_allclose(pixel_rays(K, 640, 480, idx), rays[idx])
    with pytest.raises(ValueError):
        project(K, [[0.0, 0.0, -1.0]])


def test_look_at_points_the_optical_axis():
    pose = look_at([1.0, 0.0, 0.5], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(pose[:3, :3].T @ pose[:3, :3], np.eye(3), atol=1e-12)
    z = pose[:3, 2]
    np.testing.assert_allclose(z, -np.array([1.0, 0.0, 0.5]) / np.sqrt(1.25))
    assert pose[2, 1] < 0   # image "down" (+y) points down in the world


def test_sphere_render_depth_mask_and_world_camera():
    r, z0 = 0.05, 0.5
    v, f = primitive_mesh("sphere", {"radius_m": r})
    hits = R.cast([(v + [0, 0, z0], f)], OBMAN_K, 256, 256)
    # Centre pixel (128, 128) looks straight at the sphere: depth z0 - r (chord error aside).
    assert hits.depth[128, 128] == pytest.approx(z0 - r, abs=2e-4)
    # The silhouette radius in pixels: f * r / sqrt(z0^2 - r^2).
    area = (hits.mesh_id == 0).sum()
    expected = np.pi * (480 * r / np.sqrt(z0**2 - r**2)) ** 2
    assert area == pytest.approx(expected, rel=0.02)
    assert (hits.depth[hits.mesh_id < 0] == 0).all()
    # Same scene seen by a camera placed in a world frame: identical hits.
    cam = np.eye(4)
    cam[:3, 3] = [0.3, -0.2, 0.1]
    world = R.cast([(v + [0.3, -0.2, z0 + 0.1], f)], OBMAN_K, 256, 256, cam_to_world=cam)
    assert np.mean(world.mesh_id == hits.mesh_id) > 0.999


def test_composite_takes_the_nearer_surface():
    v, f = primitive_mesh("sphere", {"radius_m": 0.05})
    near = R.cast([(v + [0.02, 0, 0.4], f)], OBMAN_K, 128, 128)
    far = R.cast([(v + [0, 0, 0.5], f)], OBMAN_K, 128, 128)
    both = R.cast([(v + [0, 0, 0.5], f), (v + [0.02, 0, 0.4], f)], OBMAN_K, 128, 128)
    merged = R.composite(far, near, 1)
    np.testing.assert_array_equal(merged.mesh_id, both.mesh_id)
    np.testing.assert_allclose(merged.depth, both.depth)


def test_shading_faces_the_light():
    v, f = primitive_mesh("sphere", {"radius_m": 0.05})
    meshes = [(v + [0, 0, 0.5], f)]
    hits = R.cast(meshes, OBMAN_K, 256, 256)
    bg = np.zeros((256, 256, 3), np.uint8)
    img = R.shade(hits, meshes, [np.ones((len(f), 3))], OBMAN_K, [0, 0, -1.0], bg)
    # Light from the camera: the centre is lit fully, the rim only by the ambient term.
    assert img[128, 128].min() >= 250
    assert img[0, 0].max() == 0
    rim = img[128][hits.mesh_id[128] == 0]
    assert rim.min() < 150


def test_depth_encoding_round_trip():
    depth = np.zeros((4, 4))
    depth[1, 1], depth[2, 2], depth[3, 3] = 0.5, 0.6, 0.7
    img, lo, hi = encode_depth(depth)
    assert (lo, hi) == (0.5, 0.7)
    assert img[1, 1] == 1 and img[3, 3] == 255 and img[0, 0] == 0
    decoded = (img[2, 2] - 1) / 254 * (hi - lo) + lo
    assert decoded == pytest.approx(0.6, abs=(hi - lo) / 254)
