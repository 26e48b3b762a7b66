"""Analytic objects of the synthetic benchmark: exact distances, volumes, meshes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from hoprep.geometry.sdf import signed_distance
from hoprep.seeding import rng_for
from hoprep.synth.primitives import primitive_mesh, primitive_sdf, primitive_volume
from hoprep.synth.shapes import (OBMAN_SHAPES, mug_handle_overlap_m3, object_mesh, object_sdf,
                                 sample_obman_object, scale_description)
from hoprep.synth.ycb import YCB_CLASSES, ycb_description, ycb_mesh

PRIMS = {
    "box": dict(half_x_m=0.05, half_y_m=0.03, half_z_m=0.01),
    "cylinder": dict(radius_m=0.03, half_height_m=0.05),
    "sphere": dict(radius_m=0.04),
    "capsule": dict(radius_m=0.02, half_length_m=0.04),
    "torus": dict(major_radius_m=0.04, minor_radius_m=0.01),
    "arc_capsule": dict(major_radius_m=0.1, minor_radius_m=0.018, half_angle_rad=0.8),
}


def test_primitive_sdf_known_points():
    # Closed-form values at hand-picked points; negative inside.
    box = PRIMS["box"]
    assert primitive_sdf("box", box, [[0, 0, 0]])[0] == pytest.approx(-0.01)
    assert primitive_sdf("box", box, [[0.08, 0, 0]])[0] == pytest.approx(0.03)
    assert primitive_sdf("box", box, [[0.08, 0.07, 0]])[0] == pytest.approx(0.05)  # corner: 3-4-5
    cyl = PRIMS["cylinder"]
    assert primitive_sdf("cylinder", cyl, [[0, 0, 0.07]])[0] == pytest.approx(0.02)
    assert primitive_sdf("cylinder", cyl, [[0.01, 0, 0]])[0] == pytest.approx(-0.02)
    assert primitive_sdf("sphere", PRIMS["sphere"], [[0, 0.1, 0]])[0] == pytest.approx(0.06)
    assert primitive_sdf("capsule", PRIMS["capsule"], [[0, 0, 0.1]])[0] == pytest.approx(0.04)
    assert primitive_sdf("torus", PRIMS["torus"], [[0.04, 0, 0]])[0] == pytest.approx(-0.01)
    assert primitive_sdf("torus", PRIMS["torus"], [[0, 0, 0]])[0] == pytest.approx(0.03)
    arc = PRIMS["arc_capsule"]
    end = 0.1 * np.array([np.cos(0.8), 0, np.sin(0.8)])
    tangent = np.array([-np.sin(0.8), 0, np.cos(0.8)])
    assert primitive_sdf("arc_capsule", arc, [end + 0.05 * tangent])[0] == pytest.approx(0.032)
    assert primitive_sdf("arc_capsule", arc, [[0.1, 0, 0]])[0] == pytest.approx(-0.018)


@pytest.mark.parametrize("kind", sorted(PRIMS))
def test_primitive_mesh_is_the_analytic_solid(kind):
    v, f = primitive_mesh(kind, PRIMS[kind])
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert 1000 <= len(f) <= 20000
    # Vertices lie on the surface; the inscribed mesh has slightly less volume.
    assert np.abs(primitive_sdf(kind, PRIMS[kind], v)).max() < 1e-12
    ratio = mesh.volume / primitive_volume(kind, PRIMS[kind])
    assert 0.99 < ratio <= 1.0 + 1e-9
    # Inside and outside: the analytic distance equals the exact signed distance to the
    # mesh (hoprep.geometry.sdf, negative inside too) up to the facets' chord error.
    pts = np.concatenate([np.random.default_rng(0).uniform(-0.12, 0.12, size=(300, 3)),
                          v[::25] * 0.9])
    mesh_sd = signed_distance(v, f, pts).distance
    analytic = primitive_sdf(kind, PRIMS[kind], pts)
    assert (analytic < 0).sum() >= 5
    np.testing.assert_allclose(analytic, mesh_sd, atol=3e-4)


@pytest.mark.parametrize("shape", sorted(OBMAN_SHAPES))
def test_obman_objects_volume_size_and_distance(shape):
    desc = sample_obman_object(rng_for(3, shape), shape)
    v, f = object_mesh(desc)
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight
    assert 1000 <= len(f) <= 20000
    extent = v.max(axis=0) - v.min(axis=0)
    assert 0.03 <= extent.max() <= 0.20
    # manifold3d returns float32 vertices for unions
    np.testing.assert_allclose(0.5 * (v.max(axis=0) + v.min(axis=0)), 0.0, atol=1e-7)
    assert mesh.volume == pytest.approx(desc["volume_m3"], rel=1e-2)
    assert mesh.volume <= desc["volume_m3"] * (1 + 1e-6)  # inscribed facets
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.15, 0.15, size=(300, 3))
    outside = object_sdf(desc, pts) > 0.003
    mesh_sd = signed_distance(v, f, pts[outside]).distance
    np.testing.assert_allclose(object_sdf(desc, pts[outside]), mesh_sd, atol=3e-4)
    assert object_sdf(desc, [[0, 0, 0]])[0] < 0 or shape == "torus"


def test_mug_overlap_quadrature_converges():
    coarse = mug_handle_overlap_m3(0.04, 0.045, 0.02, 0.006, panels=8)
    default = mug_handle_overlap_m3(0.04, 0.045, 0.02, 0.006)
    fine = mug_handle_overlap_m3(0.04, 0.045, 0.02, 0.006, panels=64)
    assert abs(default / fine - 1) < 1e-5 and abs(coarse / fine - 1) < 1e-4
    # Bounded by the handle: at most the whole torus.
    assert 0 < fine < 2 * np.pi**2 * 0.02 * 0.006**2


def test_scaling_a_description_scales_distance_and_volume():
    desc = sample_obman_object(rng_for(0, "mug"), "mug")
    big = scale_description(desc, 1.5)
    pts = np.random.default_rng(2).uniform(-0.1, 0.1, size=(100, 3))
    np.testing.assert_allclose(object_sdf(big, 1.5 * pts), 1.5 * object_sdf(desc, pts), atol=1e-12)
    assert big["volume_m3"] == pytest.approx(1.5**3 * desc["volume_m3"])


def test_ycb_stand_ins():
    assert len(YCB_CLASSES) == 21
    for cid in (1, 10, 14, 15):   # can, banana, mug, drill
        v, f = ycb_mesh(cid)
        mesh = trimesh.Trimesh(v, f, process=False)
        assert mesh.is_watertight
        assert mesh.volume == pytest.approx(ycb_description(cid)["volume_m3"], rel=1e-2)
