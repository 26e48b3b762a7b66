"""Tests of the numpy MANO layer (forward kinematics, skinning, PCA, joints) on the stand-in."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from hoprep.mano import ManoLayer, face_part_labels, load_mano, rodrigues
from hoprep.mano.layer import JOINT_REORDER_21

# 21-joint order: wrist, thumb1-4, index1-4, middle1-4, ring1-4, pinky1-4; MANO joints per finger.
CHAINS_21 = {"thumb": [1, 2, 3], "index": [5, 6, 7], "middle": [9, 10, 11], "ring": [13, 14, 15],
             "pinky": [17, 18, 19]}
CHAINS_MANO = {"thumb": [13, 14, 15], "index": [1, 2, 3], "middle": [4, 5, 6], "ring": [10, 11, 12],
               "pinky": [7, 8, 9]}


@pytest.fixture(scope="module")
def right(mano_root):
    return load_mano(mano_root, "right")


@pytest.fixture(scope="module")
def left(mano_root):
    return load_mano(mano_root, "left")


def _random_pose(rng, n, scale=0.4):
    return rng.normal(scale=scale, size=(n, 48))


def test_rodrigues_matches_known_rotations():
    r = rodrigues(np.array([[0.0, 0.0, np.pi / 2], [0.0, 0.0, 0.0], [1e-6, 0.0, 0.0]]))
    np.testing.assert_allclose(r[0] @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_array_equal(r[1], np.eye(3))
    np.testing.assert_allclose(r[2] @ r[2].T, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(np.linalg.det(rodrigues(np.random.default_rng(0).normal(size=(50, 3)))), 1.0)


def test_rest_pose_returns_template_and_regressed_joints(right):
    out = ManoLayer(right, use_pca=False, flat_hand_mean=True)(np.zeros((2, 48)))
    np.testing.assert_allclose(out.vertices, np.broadcast_to(right.v_template, (2, 778, 3)), atol=1e-15)
    rest_joints = right.J_regressor @ right.v_template
    np.testing.assert_allclose(out.transforms[0, :, :3, 3], rest_joints, atol=1e-15)
    np.testing.assert_allclose(out.transforms[:, :, :3, :3], np.broadcast_to(np.eye(3), (2, 16, 3, 3)))
    assert out.vertices.shape == (2, 778, 3) and out.joints.shape == (2, 21, 3)
    assert out.full_pose.shape == (2, 48) and out.transforms.shape == (2, 16, 4, 4)


def test_root_rotation_is_rigid_about_the_root_joint(right):
    axis_angle = np.array([0.3, -1.1, 0.7])
    pose = np.zeros((1, 48))
    pose[0, :3] = axis_angle
    out = ManoLayer(right, use_pca=False)(pose)
    root = right.J_regressor[0] @ right.v_template
    expected = (right.v_template - root) @ rodrigues(axis_angle).T + root
    np.testing.assert_allclose(out.vertices[0], expected, atol=1e-12)


@pytest.mark.parametrize("joint", [2, 13, 8])
def test_finger_joint_moves_only_what_it_skins(right, joint):
    pose = np.zeros((1, 48))
    pose[0, 3 * joint: 3 * joint + 3] = [0.2, 0.1, 1.0]
    out = ManoLayer(right, use_pca=False)(pose)
    subtree = [j for j in range(16) if j == joint or _is_ancestor(right.parents, joint, j)]
    free = (right.weights[:, subtree].sum(axis=1) == 0) & \
        (np.abs(right.posedirs[:, :, 9 * (joint - 1): 9 * joint]).sum(axis=(1, 2)) == 0)
    moved = np.linalg.norm(out.vertices[0] - right.v_template, axis=1) > 1e-12
    assert not moved[free].any()
    assert moved.sum() > 20 and free.sum() > 500
    # The finger's tip vertex moves; the other fingers' tips do not.
    finger = next(n for n, chain in CHAINS_MANO.items() if joint in chain)
    tips = dict(zip(["thumb", "index", "middle", "ring", "pinky"], right.tip_vertex_ids))
    assert all(moved[v] == (name == finger) for name, v in tips.items())


def _is_ancestor(parents, a, j):
    while j > 0:
        j = parents[j]
        if j == a:
            return True
    return False


def test_joints_follow_the_21_joint_order(right):
    out = ManoLayer(right, flat_hand_mean=False)(np.random.default_rng(1).normal(size=(3, 48)))
    mano16 = out.transforms[:, :, :3, 3]
    tips = out.vertices[:, right.tip_vertex_ids]
    np.testing.assert_allclose(out.joints[:, 0], mano16[:, 0])
    for k, (name, chain) in enumerate(CHAINS_21.items()):
        np.testing.assert_allclose(out.joints[:, chain], mano16[:, CHAINS_MANO[name]])
        np.testing.assert_allclose(out.joints[:, chain[-1] + 1], tips[:, k])
    np.testing.assert_array_equal(np.sort(JOINT_REORDER_21), np.arange(21))


def test_rest_joints_are_ordered_along_each_finger(right):
    joints = ManoLayer(right, use_pca=False)(np.zeros((1, 48))).joints[0]
    for name, chain in CHAINS_21.items():
        tip = joints[chain[-1] + 1]
        dist = np.linalg.norm(joints[[0] + chain] - tip, axis=1)
        assert np.all(np.diff(dist) < 0), name   # wrist, then base to tip: ever closer to the tip


def test_pca_pose_with_and_without_flat_hand_mean(right):
    rng = np.random.default_rng(2)
    coeffs = rng.normal(size=(4, 3 + 10))
    for flat in (True, False):
        pca = ManoLayer(right, use_pca=True, ncomps=10, flat_hand_mean=flat)
        out = pca(coeffs)
        mean = 0.0 if flat else right.hands_mean
        np.testing.assert_allclose(out.full_pose[:, 3:], mean + coeffs[:, 3:] @ right.hands_components[:10])
        np.testing.assert_array_equal(out.full_pose[:, :3], coeffs[:, :3])
        # The same hand from the explicit axis-angle pose (the mean is added again there).
        aa = ManoLayer(right, use_pca=False, flat_hand_mean=flat)
        explicit = out.full_pose.copy()
        explicit[:, 3:] -= mean
        np.testing.assert_allclose(aa(explicit).vertices, out.vertices, atol=1e-12)
    zero = ManoLayer(right, flat_hand_mean=False)(np.zeros((1, 48)))
    np.testing.assert_allclose(zero.full_pose[0, 3:], right.hands_mean)
    assert np.abs(zero.vertices[0] - right.v_template).max() > 1e-3   # the mean curls the hand


def test_batch_equals_one_by_one(right):
    rng = np.random.default_rng(3)
    pose, betas, trans = _random_pose(rng, 5), rng.normal(size=(5, 10)), rng.normal(size=(5, 3))
    layer = ManoLayer(right, use_pca=False, center_idx=9)
    batch = layer(pose, betas, trans)
    for i in range(5):
        one = layer(pose[i:i + 1], betas[i], trans[i])
        np.testing.assert_allclose(batch.vertices[i], one.vertices[0], atol=1e-14)
        np.testing.assert_allclose(batch.joints[i], one.joints[0], atol=1e-14)
        np.testing.assert_allclose(batch.transforms[i], one.transforms[0], atol=1e-14)


def test_empty_batch_and_shared_betas(right):
    layer = ManoLayer(right, use_pca=False)
    empty = layer(np.zeros((0, 48)), betas=np.zeros((0, 10)))
    assert empty.vertices.shape == (0, 778, 3) and empty.transforms.shape == (0, 16, 4, 4)
    pose, betas = _random_pose(np.random.default_rng(7), 40), np.linspace(-1, 1, 10)
    shared = layer(pose, betas=betas)            # one shape for all 40 hands (> one chunk)
    each = layer(pose, betas=np.tile(betas, (40, 1)))
    np.testing.assert_array_equal(shared.vertices, each.vertices)
    with pytest.raises(ValueError, match="betas"):
        layer(pose, betas=np.zeros((3, 10)))


def test_betas_trans_and_centering(right):
    layer = ManoLayer(right, use_pca=False)
    pose = _random_pose(np.random.default_rng(4), 2)
    base = layer(pose)
    bigger = layer(pose, betas=np.eye(10)[[0, 0]] * 2.0)   # beta 0 scales the hand
    assert np.ptp(bigger.vertices[0], axis=0).max() > 1.05 * np.ptp(base.vertices[0], axis=0).max()
    moved = layer(pose, trans=[0.1, -0.2, 0.3])
    np.testing.assert_allclose(moved.vertices - base.vertices, np.broadcast_to([0.1, -0.2, 0.3], (2, 778, 3)))
    np.testing.assert_allclose(moved.transforms[:, :, :3, 3] - base.transforms[:, :, :3, 3],
                               np.broadcast_to([0.1, -0.2, 0.3], (2, 16, 3)), atol=1e-15)
    centred = ManoLayer(right, use_pca=False, center_idx=9)(pose, trans=[0.0, 0.0, 0.5])
    np.testing.assert_allclose(centred.joints[:, 9], [[0.0, 0.0, 0.5]] * 2, atol=1e-15)
    np.testing.assert_allclose(centred.vertices - centred.joints[:, 9:10],
                               base.vertices - base.joints[:, 9:10], atol=1e-15)


def test_bad_pose_shape_is_refused(right):
    with pytest.raises(ValueError, match=r"\(B, 48\)"):
        ManoLayer(right, use_pca=False)(np.zeros((2, 45)))
    with pytest.raises(ValueError, match="ncomps"):
        ManoLayer(right, ncomps=46)


def test_posed_closed_hand_is_watertight_and_outward(right, left):
    rng = np.random.default_rng(5)
    for model in (right, left):
        out = ManoLayer(model, flat_hand_mean=False)(rng.normal(scale=0.8, size=(4, 48)),
                                                     betas=rng.normal(size=(4, 10)))
        for verts in out.vertices:
            mesh = trimesh.Trimesh(verts, model.faces_closed, process=False)
            assert mesh.is_watertight and mesh.is_winding_consistent
            assert mesh.volume > 1e-4 and mesh.euler_number == 2


def test_left_hand_is_the_mirror_of_the_right(right, left):
    rng = np.random.default_rng(6)
    pose, betas = _random_pose(rng, 3), rng.normal(size=(3, 10))
    mirrored = pose.reshape(3, 16, 3) * [1.0, -1.0, -1.0]
    r = ManoLayer(right, use_pca=False)(pose, betas)
    lft = ManoLayer(left, use_pca=False)(mirrored.reshape(3, 48), betas)
    flip = np.array([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(lft.vertices, r.vertices * flip, atol=1e-12)
    same = [j for j in range(21) if j != 12]   # the middle tip is vertex 444 (right) / 445 (left)
    np.testing.assert_allclose(lft.joints[:, same], r.joints[:, same] * flip, atol=1e-12)
    # PCA poses mirror too: the left model's components are the mirrored right ones.
    coeffs = rng.normal(size=(2, 48))
    pr = ManoLayer(right, flat_hand_mean=False)(coeffs)
    pl = ManoLayer(left, flat_hand_mean=False)(coeffs * np.r_[1.0, -1.0, -1.0, np.ones(45)])
    np.testing.assert_allclose(pl.vertices, pr.vertices * flip, atol=1e-12)


def test_face_part_labels(right):
    labels = face_part_labels(right)
    assert labels.shape == (1552, 4) and labels.dtype == np.int32
    np.testing.assert_array_equal(labels[1538:], np.tile([0, 0, 0, 1], (14, 1)))
    assert labels[:1538, 3].sum() == 0
    coarse, fine, contact = labels[:1538, 0], labels[:1538, 1], labels[:1538, 2]
    np.testing.assert_array_equal(np.unique(coarse), np.arange(6))
    np.testing.assert_array_equal(np.unique(fine), np.arange(16))
    finger = coarse > 0
    np.testing.assert_array_equal((fine[finger] - 1) // 3 + 1, coarse[finger])
    np.testing.assert_array_equal(contact, np.where(finger, coarse, 6))
    # Faces around each fingertip vertex are that finger's distal segment.
    for code, tip in zip([1, 2, 3, 4, 5], right.tip_vertex_ids):
        around = (right.faces == tip).any(axis=1)
        assert set(labels[:1538][around, 1]) == {3 * (code - 1) + 1}


def test_one_resolution_and_one_cache(mano_root, tmp_path):
    """``mano_model`` is the one path from a --mano-root value to a model; the adapters' helper
    and the pipeline get the very object ``load_mano`` cached, and an edited file is re-read."""
    import shutil

    from hoprep.datasets._hands import mano_model as adapter_model
    from hoprep.mano import mano_model

    model = mano_model(mano_root, "right")
    assert model is load_mano(mano_root, "right") is adapter_model(mano_root, "right")
    official = tmp_path / "download" / "models"     # the official download's layout
    official.mkdir(parents=True)
    shutil.copy(mano_root / "MANO_RIGHT.pkl", official / "MANO_RIGHT.pkl")
    copy = mano_model(tmp_path / "download", "right")
    assert copy is not model and np.array_equal(copy.v_template, model.v_template)
    (official / "MANO_RIGHT.pkl").write_bytes((official / "MANO_RIGHT.pkl").read_bytes() + b"\n")
    assert mano_model(official, "right") is not copy   # a changed file is read again
