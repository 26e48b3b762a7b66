"""The synthetic ObMan-layout benchmark: layout, meta keys, geometry, masks, gaps, determinism."""

from __future__ import annotations

import filecmp
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from hoprep.geometry.raycast import RayScene
from hoprep.geometry.sdf import signed_distance
from hoprep.mano import ManoLayer, load_mano
from hoprep.safe_pickle import restricted_load
from hoprep.synth import obman
from hoprep.crop import project
from hoprep.synth.camera import CAM_EXTR, OBMAN_K, pixel_rays
from hoprep.synth.grasp import GraspOptions, sample_gap
from hoprep.synth.shapes import object_sdf

SYNSETS = {"03797390", "02876657", "02880940", "02946921", "03593526", "03624134", "02992529",
           "02942699", "04074963"}


def _pairs(root: Path):
    for split in obman.SPLITS:
        for meta_path in sorted((root / split / "meta").glob("*.pkl")):
            yield split, meta_path.stem, restricted_load(meta_path)


@pytest.fixture(scope="module")
def pairs(synth_obman):
    return list(_pairs(synth_obman))


def _obj_camera(root: Path, meta: dict) -> tuple[np.ndarray, np.ndarray]:
    """Object mesh from its OBJ file through affine_transform and the Blender flip."""
    mesh = trimesh.load(root / meta["obj_path"], process=False, force="mesh")
    v = np.asarray(mesh.vertices)
    aff = meta["affine_transform"].astype(np.float64)
    return (v @ aff[:3, :3].T + aff[:3, 3]) @ CAM_EXTR.T, np.asarray(mesh.faces)


def _rest_points(meta: dict, cam_pts: np.ndarray) -> np.ndarray:
    """Camera-frame points -> the object's rest frame (metres) through the affine transform."""
    aff = meta["affine_transform"].astype(np.float64)
    model = np.linalg.solve(aff[:3, :3], (cam_pts @ CAM_EXTR.T - aff[:3, 3]).T).T
    return model * meta["obj_scale"]


def test_split_counts_and_id_gaps(synth_obman, pairs):
    assert obman.split_counts(12) == {"train": 9, "val": 1, "test": 2}
    assert obman.split_counts(3) == {"train": 1, "val": 1, "test": 1}
    assert sum(obman.split_counts(10000).values()) == 10000
    for split, n in obman.split_counts(12).items():
        ids = sorted(p.stem for p in (synth_obman / split / "meta").glob("*.pkl"))
        assert len(ids) == n
        assert all(re.fullmatch(r"\d{8}", i) for i in ids)
        assert all(int(i) % 7 != 3 for i in ids)
        for sub, ext in (("rgb", "jpg"), ("segm", "png")):
            assert sorted(p.stem for p in (synth_obman / split / sub).glob(f"*.{ext}")) == ids
    train = sorted(int(p.stem) for p in (synth_obman / "train" / "meta").glob("*.pkl"))
    assert train == [0, 1, 2, 4, 5, 6, 7, 8, 9]   # index 3 skipped: a gap as in ObMan
    assert [obman.frame_position(obman.frame_index(p)) for p in range(50)] == list(range(50))


def test_meta_keys_dtypes_and_shapes(synth_obman, pairs):
    for split, frame, meta in pairs:
        assert meta["coords_2d"].dtype == np.float32 and meta["coords_2d"].shape == (21, 2)
        assert meta["coords_3d"].dtype == np.float32 and meta["coords_3d"].shape == (21, 3)
        assert meta["verts_3d"].dtype == np.float32 and meta["verts_3d"].shape == (778, 3)
        assert (meta["coords_3d"][:, 2] < 0).all()           # Blender frame: in front is -z
        assert meta["affine_transform"].dtype == np.float32
        assert meta["affine_transform"].shape == (4, 4)
        assert meta["pca_pose"].dtype == np.float64 and meta["pca_pose"].shape == (45,)
        assert isinstance(meta["hand_pose"], list) and len(meta["hand_pose"]) == 48
        assert len(meta["hand_global_rot"]) == 3 and len(meta["hand_trans"]) == 3
        assert meta["side"] == "right"
        assert meta["class_id"] in SYNSETS
        assert re.fullmatch(r"[0-9a-f]{32}", meta["sample_id"])
        assert meta["obj_path"] == obman.model_path(meta["class_id"], meta["sample_id"])
        assert (synth_obman / meta["obj_path"]).is_file()
        assert 0.02 < meta["obj_scale"] < 0.4
        # Swapped names as in ObMan: the stored *_min is the true maximum.
        for prefix in ("", "hand_", "obj_"):
            assert meta[f"{prefix}depth_min"] >= meta[f"{prefix}depth_max"] > 0.2
        sv = np.linalg.svd(meta["affine_transform"][:3, :3].astype(np.float64), compute_uv=False)
        np.testing.assert_allclose(sv, meta["obj_scale"], rtol=1e-5)   # 3x3 block = R * s
        assert 0.0 <= meta["obj_visibility_ratio"] <= 1.0


def test_coords_2d_are_the_projection_and_hand_is_in_range(pairs, mano_root):
    model = load_mano(mano_root, "right")
    for _, _, meta in pairs:
        cam = meta["coords_3d"].astype(np.float64) @ CAM_EXTR.T
        np.testing.assert_allclose(project(OBMAN_K, cam), meta["coords_2d"], atol=1e-3)
        assert 0.35 < cam[9, 2] < 1.6          # middle finger base at the drawn depth
        np.testing.assert_allclose(meta["pca_pose"] @ model.hands_components,
                                   meta["hand_pose"][3:], atol=1e-9)


def test_mano_parameters_rebuild_the_hand(pairs, mano_root):
    layer = ManoLayer(load_mano(mano_root, "right"), use_pca=False, flat_hand_mean=True)
    for _, _, meta in pairs[:4]:
        out = layer(np.asarray(meta["hand_pose"])[None], trans=np.asarray(meta["hand_trans"])[None])
        np.testing.assert_allclose(out.vertices[0] @ CAM_EXTR.T, meta["verts_3d"], atol=1e-6)
        np.testing.assert_allclose(out.joints[0] @ CAM_EXTR.T, meta["coords_3d"], atol=1e-6)


def test_joints_land_on_the_hand_mask(synth_obman, pairs):
    near = []
    for split, frame, meta in pairs:
        segm = cv2.imread(str(synth_obman / split / "segm" / f"{frame}.png"))
        hand = np.isin(segm[:, :, 1], (22, 24)).astype(np.uint8)
        grown = cv2.dilate(hand, np.ones((7, 7), np.uint8))   # within 3 px
        uv = np.round(meta["coords_2d"]).astype(int)
        inside = (uv >= 0).all(axis=1) & (uv < 256).all(axis=1)
        near.extend(grown[uv[inside, 1], uv[inside, 0]] > 0)
        assert inside.all()
    assert np.mean(near) >= 0.9


def test_segmentation_matches_a_rerender(synth_obman, pairs, mano_root):
    faces = load_mano(mano_root, "right").faces_closed
    dirs = pixel_rays(OBMAN_K, 256, 256)
    for split, frame, meta in pairs[:5]:
        segm = cv2.imread(str(synth_obman / split / "segm" / f"{frame}.png"))
        hand = (meta["verts_3d"].astype(np.float64) @ CAM_EXTR.T, faces)
        obj = _obj_camera(synth_obman, meta)
        hits = RayScene([hand, obj]).first_hit(np.zeros_like(dirs), dirs).mesh_id.reshape(256, 256)
        full = segm[:, :, 0]
        assert set(np.unique(full)) <= {0, 22, 24, 100}
        assert set(np.unique(segm[:, :, 2])) <= {0, 100}
        assert np.mean((hits == 0) == np.isin(full, (22, 24))) > 0.998
        assert np.mean((hits == 1) == (full == 100)) > 0.998
        # Object-only channel: the object's mesh file through its transform, alone.
        alone = RayScene([obj]).first_hit(np.zeros_like(dirs), dirs).mesh_id.reshape(256, 256)
        assert np.mean((alone == 0) == (segm[:, :, 2] == 100)) > 0.998
        # Occlusion: what is visible in the full scene is a subset of each part alone.
        assert not ((full == 100) & (segm[:, :, 2] != 100)).any()
        assert not (np.isin(full, (22, 24)) & ~np.isin(segm[:, :, 1], (22, 24))).any()


def test_object_file_and_transform_match_the_description(synth_obman, pairs):
    for _, _, meta in pairs:
        obj_v, _ = _obj_camera(synth_obman, meta)
        rest = _rest_points(meta, obj_v)
        assert 0.03 <= np.ptp(rest, axis=0).max() <= 0.2 + 1e-9   # hand-held sizes
        # The written mesh, through affine + flip, lies on the recorded analytic surface.
        assert np.abs(object_sdf(meta["synth_object"], rest)).max() < 2e-4
        # ... and the recorded rest -> camera pose (float64) places the rest frame the same way.
        pose = meta["synth_rest_to_camera"]
        np.testing.assert_allclose(rest @ pose[:3, :3].T + pose[:3, 3], obj_v, atol=2e-6)


def test_contact_gaps_reach_their_targets(synth_obman, pairs):
    modes = set()
    for _, _, meta in pairs:
        hand_cam = meta["verts_3d"].astype(np.float64) @ CAM_EXTR.T
        gap = object_sdf(meta["synth_object"], _rest_points(meta, hand_cam)).min()
        target = meta["synth_contact_gap_target_m"]
        assert gap == pytest.approx(target, abs=2e-5)
        assert meta["synth_contact_gap_m"] == pytest.approx(target, abs=5e-6)
        lo, hi = {"contact": (-5e-4, 5e-4), "penetrating": (-2e-3, -5e-4),
                  "separated": (2e-3, 1e-2)}[meta["synth_contact_mode"]]
        assert lo <= target <= hi
        modes.add(meta["synth_contact_mode"])
        # Independent check against the written object mesh (exact mesh distance).
        obj_v, obj_f = _obj_camera(synth_obman, meta)
        mesh_gap = signed_distance(obj_v, obj_f, hand_cam).distance.min()
        assert mesh_gap == pytest.approx(gap, abs=3e-4)
    assert "contact" in modes


def test_gap_mode_shares():
    opts = GraspOptions(share_penetrating=0.2, share_separated=0.3)
    rng = np.random.default_rng(0)
    modes = [sample_gap(rng, opts)[0] for _ in range(4000)]
    assert np.mean([m == "penetrating" for m in modes]) == pytest.approx(0.2, abs=0.025)
    assert np.mean([m == "separated" for m in modes]) == pytest.approx(0.3, abs=0.025)


def test_depth_encoding_decodes_to_the_rendered_depth(tmp_path, mano_root):
    root = tmp_path / "d"
    obman.generate(root, num=3, seed=5, mano_root=mano_root, depth=True, preview=True,
                   progress=False)
    preview = cv2.imread(str(root / "preview.png"))
    assert preview.shape == (256, 1024, 3) and preview.std() > 10
    for split, frame, meta in _pairs(root):
        depth = cv2.imread(str(root / split / "depth" / f"{frame}.png"))
        obj_v, obj_f = _obj_camera(root, meta)
        dirs = pixel_rays(OBMAN_K, 256, 256)
        t = RayScene([(obj_v, obj_f)]).first_hit(np.zeros_like(dirs), dirs).t.reshape(256, 256)
        v = depth[:, :, 2].astype(np.float64)
        hit = (v > 0) & np.isfinite(t)
        # OBM get_depth: (v - 1) / 254 * (depth_min - depth_max) + depth_max (names swapped)
        d = (v - 1) / 254 * (meta["obj_depth_min"] - meta["obj_depth_max"]) + meta["obj_depth_max"]
        step = (meta["obj_depth_min"] - meta["obj_depth_max"]) / 254
        assert hit.sum() > 100 and np.mean(np.abs(d[hit] - t[hit]) <= step) > 0.99


def test_same_seed_same_bytes_any_worker_count(tmp_path, mano_root):
    from cli.hoprep_main import main

    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["synth", "obman", "--out", str(a), "--num", "3", "--seed", "7", "--quiet",
                 "--mano-root", str(mano_root)]) == 0
    obman.generate(b, num=3, seed=7, workers=2, mano_root=mano_root, progress=False)
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert files_a == files_b and len(files_a) >= 3 * 3 + 3
    for rel in files_a:
        assert filecmp.cmp(a / rel, b / rel, shallow=False), rel


def test_bad_input_fails_at_the_door(tmp_path):
    from hoprep.errors import HoprepError, InputError

    empty = tmp_path / "no_mano"
    empty.mkdir()
    with pytest.raises(InputError, match="no_mano"):
        obman.generate(tmp_path / "out", num=3, mano_root=empty, progress=False)
    with pytest.raises(HoprepError, match="num must be >= 1"):
        obman.generate(tmp_path / "out", num=0, progress=False)
    assert not (tmp_path / "out").exists()
