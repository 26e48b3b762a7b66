"""Torch MANO forward kinematics and inverse kinematics from 21 joints (hogsdf)."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)   # tiny tensors: threads only add contention on a shared machine

from hogsdf.kinematics import TorchMano, inverse_kinematics, matrix_to_axis_angle, rodrigues  # noqa: E402


@pytest.fixture(scope="module")
def model(mano_root):
    from hoprep.mano import load_mano

    return load_mano(mano_root, side="right")


@pytest.fixture(scope="module")
def tmano(model):
    return TorchMano(model).double()


def _poses(n, scale=0.4, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, 48, generator=g, dtype=torch.float64) * scale


def test_rodrigues_round_trip_and_orthonormal():
    aa = torch.randn(200, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) * 1.5
    rot = rodrigues(aa)
    eye = torch.eye(3, dtype=torch.float64)
    assert torch.allclose(rot @ rot.transpose(1, 2), eye.expand_as(rot), atol=1e-12)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(200, dtype=torch.float64))
    back = matrix_to_axis_angle(rot)
    assert torch.allclose(rodrigues(back), rot, atol=1e-7)
    assert (back.norm(dim=-1) <= np.pi + 1e-9).all()
    # A quarter turn about z, exactly.
    q = rodrigues(torch.tensor([[0.0, 0.0, np.pi / 2]], dtype=torch.float64))[0]
    assert torch.allclose(q @ torch.tensor([1.0, 0, 0], dtype=torch.float64),
                          torch.tensor([0.0, 1, 0], dtype=torch.float64), atol=1e-12)


def test_forward_equals_numpy_layer(model, tmano):
    from hoprep.mano import ManoLayer

    pose = _poses(4)
    betas = torch.randn(4, 10, dtype=torch.float64, generator=torch.Generator().manual_seed(2)) * 0.5
    trans = torch.tensor([[0.0, 0.01, 0.5]] * 4, dtype=torch.float64)
    ref = ManoLayer(model, use_pca=False, flat_hand_mean=True)(pose.numpy(), betas.numpy(), trans.numpy())
    out = tmano(pose, betas, trans)
    np.testing.assert_allclose(out["vertices"].numpy(), ref.vertices, atol=1e-6)
    np.testing.assert_allclose(out["joints"].numpy(), ref.joints, atol=1e-6)
    # The global transforms' rotations are the composed joint rotations.
    np.testing.assert_allclose(out["rotations"].numpy(), np.asarray(ref.transforms)[:, :, :3, :3], atol=1e-6)


def test_inverse_kinematics_reproduces_joints(tmano):
    pose = _poses(6, scale=0.35, seed=3)
    joints = tmano(pose)["joints"]
    est = inverse_kinematics(tmano, joints)
    assert est.shape == (6, 48)
    again = tmano(est)["joints"]
    err_m = (again - joints).norm(dim=-1)
    # Twist about each bone is not observable, so compare joints, not angles. Only the
    # fingertips (skinned vertices) move with the unobserved twist, and only slightly.
    assert err_m[:, [i for i in range(21) if i not in (4, 8, 12, 16, 20)]].max() < 1e-6
    assert err_m.max() < 2e-3


def test_inverse_kinematics_of_rest_pose_is_identity(tmano):
    joints = tmano(torch.zeros(1, 48, dtype=torch.float64))["joints"]
    est = inverse_kinematics(tmano, joints + torch.tensor([0.1, -0.2, 0.6], dtype=torch.float64))
    assert est.abs().max() < 1e-6


def test_inverse_kinematics_recovers_global_rotation(tmano):
    pose = torch.zeros(1, 48, dtype=torch.float64)
    pose[0, :3] = torch.tensor([0.3, -1.2, 0.7])
    est = inverse_kinematics(tmano, tmano(pose)["joints"])
    assert torch.allclose(rodrigues(est[:, :3]), rodrigues(pose[:, :3]), atol=1e-6)
    assert est[:, 3:].abs().max() < 1e-6


def test_inverse_kinematics_rejects_bad_shape(tmano):
    with pytest.raises(ValueError, match="21, 3"):
        inverse_kinematics(tmano, torch.zeros(2, 16, 3, dtype=torch.float64))


def test_checkpoint_state_has_no_mano_arrays(tmano):
    assert tmano.state_dict() == {}
