"""The bundled tiny weights against simple baselines on a fresh synthetic split.

A small ObMan-layout benchmark is synthesised with a seed the weights never saw (seed 0 made
the training data), its ground truth exported, the bundled model run on the test pairs and
two baselines written from the model's own joints and centre (hogsdf.baselines):
the MANO template posed by inverse kinematics at the predicted joints, the mean training
hand at the predicted wrist, and a sphere of the mean training object radius at the
predicted centre. All three prediction directories are scored by ``hoeval score``; the
margins measured on the 80-pair benchmark are in docs/validation.md.
"""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)   # small tensors: threads only add contention on a shared machine

from hoprep.datasets import open_dataset  # noqa: E402
from hoprep.datasets.export import export_ground_truth  # noqa: E402
from hoprep.synth.obman import generate  # noqa: E402
from hogsdf.baselines import write_baseline  # noqa: E402
from hogsdf.reconstruct import WEIGHTS_DIR, predict  # noqa: E402
from hoeval.metrics.conventions import Conventions  # noqa: E402
from hoeval.score import score  # noqa: E402

SEED = 11          # the bundled weights were trained on seed 0
NUM = 24           # 70 / 10 / 20 %: 16 train pairs (baseline statistics), 5 test pairs
METRICS = ["cd_hand_cm2", "fs_hand_5mm", "cd_obj_cm2"]

pytestmark = [pytest.mark.slow,  # the fixture generates, reconstructs and scores (20-60 s cold)
              pytest.mark.skipif(not (WEIGHTS_DIR / "tiny.pt").is_file(), reason="no bundled weights")]


@pytest.fixture(scope="module")
def scores(tmp_path_factory):
    root = tmp_path_factory.mktemp("gsdf_validation")
    data = root / "obman"
    generate(data, NUM, seed=SEED, workers=1, progress=False)
    for split in ("train", "test"):
        export_ground_truth(open_dataset("obman", data, split), root / f"gt_{split}", progress=False)
    pred = root / "pred"
    failures = predict("bundled", root / "gt_test", pred, split="test", resolution=40, images=data)
    dirs = {"model": pred}
    for hand in ("ik", "mean"):
        dirs[hand] = root / f"baseline_{hand}"
        write_baseline(pred, dirs[hand], root / "gt_train", hand=hand)
    conv = Conventions(n_points=5000, protocol="exact")
    out = {name: score(d, root / "gt_test", conventions=conv, metrics=METRICS, progress=False).summary
           for name, d in dirs.items()}
    return {"failures": failures,
            **{name: {m: s["metrics"][m]["mean"] for m in METRICS} for name, s in out.items()}}


def test_bundled_model_reconstructs_every_test_pair(scores):
    assert scores["failures"] == {}


def test_sdf_hand_beats_the_mean_training_hand_at_the_same_wrist(scores):
    model, base = scores["model"], scores["mean"]
    assert model["cd_hand_cm2"] < 0.8 * base["cd_hand_cm2"], scores
    assert model["fs_hand_5mm"] > 1.2 * base["fs_hand_5mm"], scores


def test_sdf_hand_chamfer_beats_the_ik_template_at_the_same_joints(scores):
    # measured with the bundled weights: 7.21 vs 9.02 cm^2 (0.80x); on the 80-pair benchmark
    # 5.94 vs 6.29 (0.94x, paired interval including 0; docs/validation.md)
    assert scores["model"]["cd_hand_cm2"] < 0.9 * scores["ik"]["cd_hand_cm2"], scores


# Known shortfalls of the bundled tiny weights (docs/validation.md): strict, so that they
# turn into failures to be promoted to plain tests once a better model passes them.
@pytest.mark.xfail(strict=True, reason="the MANO template posed by IK at the predicted joints has the higher "
                   "F-score at 5 mm (synthetic hands have template shape)")
def test_sdf_hand_fscore_beats_the_ik_template_at_the_same_joints(scores):
    # measured: 0.218 vs 0.276 (80-pair benchmark: 0.253 vs 0.313)
    assert scores["model"]["fs_hand_5mm"] > scores["ik"]["fs_hand_5mm"], scores


@pytest.mark.xfail(strict=True, reason="on these 5 pairs the tiny SDF object is no better than a sphere of the "
                   "mean training radius at the predicted centre (on the 80-pair benchmark it is, narrowly)")
def test_sdf_object_beats_the_mean_sphere_at_the_same_centre(scores):
    # measured: 24.05 vs 15.51 cm^2 (80-pair benchmark: 19.3 vs 20.9, needs < 0.8x here)
    assert scores["model"]["cd_obj_cm2"] < 0.8 * scores["ik"]["cd_obj_cm2"], scores


def test_ik_baseline_hand_gives_back_a_mano_hand_from_its_joints():
    """The IK template at exact joints is the hand itself up to the unobservable twist."""
    import numpy as np
    from hoprep.mano import load_mano, resolve_mano_root
    from hogsdf.baselines import ik_hand
    from hogsdf.kinematics import TorchMano

    mano = TorchMano(load_mano(resolve_mano_root(None), side="right"))
    rng = np.random.default_rng(3)
    pose = torch.from_numpy(rng.normal(0, 0.3, (1, 48))).float()
    out = mano(pose, trans=torch.tensor([[0.05, -0.02, 0.6]]))
    verts = ik_hand(mano, out["joints"][0].numpy())
    err = np.linalg.norm(verts - out["vertices"][0].numpy(), axis=1)
    assert err.mean() < 0.004 and err.max() < 0.015, (err.mean(), err.max())
