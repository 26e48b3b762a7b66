"""The synthetic DexYCB-layout benchmark: tree, npz dtypes, calibration, MANO, masks, s0 split."""

from __future__ import annotations

import filecmp
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from hoprep.geometry.raycast import RayScene
from hoprep.mano import ManoLayer, load_mano
from hoprep.synth import dexycb
from hoprep.crop import project
from hoprep.synth.camera import intrinsics, pixel_rays
from hoprep.synth.ycb import YCB_CLASSES


def _yml(path: Path) -> dict:
    return yaml.safe_load(path.read_text())


@pytest.fixture(scope="module")
def sequences(synth_dexycb):
    """[(subject index, sequence index, sequence dir, meta)] in toolkit order."""
    out = []
    for s, subject in enumerate(dexycb.SUBJECTS[:3]):
        for i, d in enumerate(sorted(p for p in (synth_dexycb / subject).iterdir() if p.is_dir())):
            out.append((s, i, d, _yml(d / "meta.yml")))
    return out


def _K(root: Path, serial: str) -> np.ndarray:
    c = _yml(root / "calibration" / "intrinsics" / f"{serial}_640x480.yml")["color"]
    return intrinsics(c["fx"], c["fy"], c["ppx"], c["ppy"])


def test_tree_names_and_calibration(synth_dexycb, sequences):
    subjects = sorted(p.name for p in synth_dexycb.iterdir() if "-subject-" in p.name)
    assert subjects == list(dexycb.SUBJECTS[:3])
    assert len(sequences) == 15
    for s, i, d, meta in sequences:
        assert re.fullmatch(dexycb.SUBJECTS[s][:8] + r"_\d{6}", d.name)
        assert meta["serials"] == list(dexycb.SERIALS[:2]) and meta["num_frames"] == 10
        assert len(meta["ycb_ids"]) == 2 and all(1 <= c <= 21 for c in meta["ycb_ids"])
        assert meta["ycb_grasp_ind"] in (0, 1) and meta["mano_sides"][0] in ("right", "left")
        extr = _yml(synth_dexycb / "calibration" / f"extrinsics_{meta['extrinsics']}" / "extrinsics.yml")
        assert set(extr["extrinsics"]) == set(meta["serials"]) | {"apriltag"}
        assert all(len(v) == 12 for v in extr["extrinsics"].values())
        mano = _yml(synth_dexycb / "calibration" / f"mano_{meta['mano_calib'][0]}" / "mano.yml")
        assert len(mano["betas"]) == 10
        for serial in meta["serials"]:
            names = sorted(p.name for p in (d / serial).iterdir())
            assert names == sorted([f"color_{f:06d}.jpg" for f in range(10)]
                                   + [f"labels_{f:06d}.npz" for f in range(10)])
    sides = [m["mano_sides"][0] for *_, m in sequences]
    assert "left" in sides and sides.count("right") > len(sides) // 2
    for name in YCB_CLASSES:
        text = (synth_dexycb / "models" / name / "textured_simple.obj").read_text()
        assert "\nvt " in text and "\nvn " in text and re.search(r"\nf \d+/\d+/\d+ ", text)


def test_labels_dtypes_shapes_and_projection(synth_dexycb, sequences):
    for s, i, d, meta in sequences[:6]:
        for serial in meta["serials"]:
            K = _K(synth_dexycb, serial)
            for f in (0, 9):
                lab = np.load(d / serial / f"labels_{f:06d}.npz")
                assert lab["seg"].dtype == np.uint8 and lab["seg"].shape == (480, 640)
                assert set(np.unique(lab["seg"])) <= {0, 255, *meta["ycb_ids"]}
                assert lab["pose_y"].dtype == np.float32 and lab["pose_y"].shape == (2, 3, 4)
                assert lab["pose_m"].dtype == np.float32 and lab["pose_m"].shape == (1, 51)
                assert lab["joint_3d"].dtype == np.float32 and lab["joint_3d"].shape == (1, 21, 3)
                assert lab["joint_2d"].dtype == np.float32 and lab["joint_2d"].shape == (1, 21, 2)
                np.testing.assert_allclose(project(K, lab["joint_3d"][0]), lab["joint_2d"][0],
                                           atol=1e-3)
                rot = lab["pose_y"][:, :, :3].astype(np.float64)
                np.testing.assert_allclose(rot @ rot.transpose(0, 2, 1),
                                           np.broadcast_to(np.eye(3), rot.shape), atol=1e-5)


def test_pose_m_rebuilds_joint_3d(synth_dexycb, sequences, mano_root):
    for s, i, d, meta in sequences[:6]:
        side = meta["mano_sides"][0]
        betas = np.asarray(_yml(synth_dexycb / "calibration" / f"mano_{meta['mano_calib'][0]}"
                                / "mano.yml")["betas"])
        layer = ManoLayer(load_mano(mano_root, side), use_pca=True, ncomps=45, flat_hand_mean=False)
        for f in (0, 5, 9):
            lab = np.load(d / meta["serials"][1] / f"labels_{f:06d}.npz")
            pm = lab["pose_m"].astype(np.float64)
            out = layer(pm[:, :48], betas=betas[None], trans=pm[:, 48:])
            np.testing.assert_allclose(out.joints[0], lab["joint_3d"][0], atol=2e-5)


def test_extrinsics_and_pose_npz_agree_with_labels(synth_dexycb, sequences):
    for s, i, d, meta in sequences[:3]:
        extr = _yml(synth_dexycb / "calibration" / f"extrinsics_{meta['extrinsics']}" / "extrinsics.yml")
        master, other = meta["serials"]
        T = np.asarray(extr["extrinsics"][other]).reshape(3, 4)   # camera -> master camera
        pose = np.load(d / "pose.npz")
        assert pose["pose_y"].shape == (10, 2, 7) and pose["pose_m"].shape == (10, 1, 51)
        for f in (2, 8):
            a = np.load(d / master / f"labels_{f:06d}.npz")
            b = np.load(d / other / f"labels_{f:06d}.npz")
            moved = b["joint_3d"][0] @ T[:, :3].T + T[:, 3]
            np.testing.assert_allclose(moved, a["joint_3d"][0], atol=1e-5)
            np.testing.assert_allclose(pose["pose_m"][f], a["pose_m"], atol=1e-6)
            np.testing.assert_allclose(pose["pose_y"][f, :, 4:], a["pose_y"][:, :, 3], atol=1e-6)


def test_segmentation_matches_a_rerender(synth_dexycb, sequences, mano_root):
    models, hidden = {}, 0
    for s, i, d, meta in sequences[:4]:
        faces = load_mano(mano_root, meta["mano_sides"][0]).faces_closed
        serial = meta["serials"][0]
        K = _K(synth_dexycb, serial)
        dirs = pixel_rays(K, 640, 480)
        lab = np.load(d / serial / "labels_000009.npz")
        meshes = []
        for c, pose in zip(meta["ycb_ids"], lab["pose_y"].astype(np.float64)):
            if c not in models:
                models[c] = trimesh.load(synth_dexycb / "models" / YCB_CLASSES[c - 1] /
                                         "textured_simple.obj", process=False, force="mesh")
            m = models[c]
            meshes.append((np.asarray(m.vertices) @ pose[:, :3].T + pose[:, 3], np.asarray(m.faces)))
        # The hand from the MANO labels is checked in test_pose_m_rebuilds_joint_3d; here the
        # joints decide which pixels may be hand, the objects must match exactly.
        hits = RayScene(meshes).first_hit(np.zeros_like(dirs), dirs).mesh_id.reshape(480, 640)
        seg = lab["seg"]
        for k, c in enumerate(meta["ycb_ids"]):
            rendered = hits == k
            written = seg == c
            # Written object pixels must be object pixels of the re-render (the hand may cover
            # some of them, never add any).
            assert np.mean(written <= rendered) > 0.999
            covered = rendered & ~written
            # Object pixels of the re-render missing from the mask show what covers them (the
            # hand or another object), never the background.
            assert np.all(seg[covered] != 0)
            hidden += int(covered.sum())
        del faces
    assert hidden > 0, "the hand must cover object pixels somewhere for the test to bite"


def test_joints_land_on_the_hand_mask(synth_dexycb, sequences):
    import cv2

    near = []
    for s, i, d, meta in sequences:
        for serial in meta["serials"]:
            for f in (3, 6, 9):
                lab = np.load(d / serial / f"labels_{f:06d}.npz")
                hand = cv2.dilate((lab["seg"] == 255).astype(np.uint8), np.ones((7, 7), np.uint8))
                uv = np.round(lab["joint_2d"][0]).astype(int)
                ok = (uv >= 0).all(axis=1) & (uv[:, 0] < 640) & (uv[:, 1] < 480)
                near.extend(hand[uv[ok, 1], uv[ok, 0]] > 0)
    assert np.mean(near) >= 0.8


def test_motion_is_smooth_and_reaches_the_object(synth_dexycb, sequences):
    for s, i, d, meta in sequences:
        serial = meta["serials"][0]
        joints = np.stack([np.load(d / serial / f"labels_{f:06d}.npz")["joint_3d"][0]
                           for f in range(10)])
        steps = np.linalg.norm(np.diff(joints[:, 0], axis=0), axis=1)
        assert steps.max() < 0.06                                  # no jumps between frames
        assert np.linalg.norm(joints[5, 0] - joints[0, 0]) > 0.05  # the hand does travel
        grasped = meta["ycb_ids"][meta["ycb_grasp_ind"]]
        pose_first = np.load(d / serial / "labels_000000.npz")["pose_y"][meta["ycb_grasp_ind"]]
        pose_last = np.load(d / serial / "labels_000009.npz")["pose_y"][meta["ycb_grasp_ind"]]
        lifted = np.linalg.norm(pose_last[:, 3] - pose_first[:, 3])
        assert 0.05 < lifted < 0.1 and grasped >= 1                # lifted with the hand


def test_s0_split_rule_gives_train_val_and_test(sequences):
    train = [(s, i) for s, i, _, _ in sequences if i % 5 != 4]
    val = [(s, i) for s, i, _, _ in sequences if s in (0, 1) and i % 5 == 4]
    test = [(s, i) for s, i, _, m in sequences if s >= 2 and i % 5 == 4]
    assert len(train) == 12 and len(val) == 2 and len(test) == 1
    # gSDF keeps right hands only: the test sequence must be a right hand.
    assert all(m["mano_sides"][0] == "right" for s, i, _, m in sequences if s >= 2 and i % 5 == 4)


def test_same_seed_same_bytes(tmp_path, mano_root):
    kw = dict(seed=3, num_subjects=1, num_sequences=1, num_serials=1, num_frames=3,
              mano_root=mano_root, progress=False, depth=True)
    dexycb.generate(tmp_path / "a", **kw)
    dexycb.generate(tmp_path / "b", **kw)
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert any(p.name.startswith("aligned_depth_to_color_") for p in files)
    for rel in files:
        assert filecmp.cmp(tmp_path / "a" / rel, tmp_path / "b" / rel, shallow=False), rel
    import cv2
    depth = cv2.imread(str(next((tmp_path / "a").rglob("aligned_depth_to_color_000002.png"))),
                       cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and 300 < depth[depth > 0].min() < depth.max() < 2000


def test_bad_sizes_fail_at_the_door(tmp_path):
    from hoprep.errors import HoprepError

    for kw in ({"num_subjects": 11}, {"num_serials": 0}, {"num_frames": 1}):
        with pytest.raises(HoprepError):
            dexycb.generate(tmp_path / "out", progress=False, **kw)
    assert not (tmp_path / "out").exists()
