"""The MANO guard: synthetic data read with another MANO model stops at open with one line;
a real-layout ObMan hand that is not the model's hand is a named failure of its pair."""

from __future__ import annotations

import io

import pytest
import yaml

from cli.hoprep_main import main as hoprep_main
from hoprep.datasets import open_dataset
from hoprep.errors import InputError
from hoprep.mano import load_mano, standin
from hoprep.mano.provenance import (PROVENANCE_KEY, ManoMismatchError, model_identity,
                                    standin_fingerprint)
from hoprep.safe_pickle import restricted_load
from hoprep.synth.files import pickle_bytes


@pytest.fixture(scope="module")
def other_mano(tmp_path_factory):
    """A valid MANO model that is not the stand-in: its template 20 % larger."""
    root = tmp_path_factory.mktemp("other_mano")
    base = standin.build_standin_model()
    for side in ("right", "left"):
        model = dict(base if side == "right" else standin.mirror_model(base))
        model["v_template"] = model["v_template"] * 1.2
        buf = io.BytesIO()
        standin._Py2Pickler(buf, protocol=2).dump(model)
        (root / f"MANO_{side.upper()}.pkl").write_bytes(buf.getvalue())
    return root


def _first_meta(root, split="train"):
    return min((root / split / "meta").glob("*.pkl"))


def test_identity_names_the_standin_and_tells_other_models_apart(mano_root, other_mano):
    for side in ("right", "left"):
        ours = model_identity(load_mano(mano_root, side))
        assert ours == {"fingerprint": standin_fingerprint(side), "standin": True, "side": side}
        theirs = model_identity(load_mano(other_mano, side))
        assert theirs["standin"] is False and theirs["fingerprint"] != ours["fingerprint"]
    assert standin_fingerprint("right") != standin_fingerprint("left")


def test_synthetic_metas_record_the_model(synth_obman, synth_dexycb, mano_root):
    meta = restricted_load(_first_meta(synth_obman))
    assert meta[PROVENANCE_KEY] == model_identity(load_mano(mano_root, "right"))
    seq_meta = next(synth_dexycb.glob("*-subject-*/*/meta.yml"))
    data = yaml.safe_load(seq_meta.read_text())
    side = data["mano_sides"][0]
    assert data[PROVENANCE_KEY] == model_identity(load_mano(mano_root, side))


def test_obman_with_another_model_stops_at_open(synth_obman, other_mano):
    with pytest.raises(ManoMismatchError) as info:
        open_dataset("obman", synth_obman, "train", mano_root=str(other_mano))
    msg = str(info.value)
    assert str(_first_meta(synth_obman)) in msg and "stand-in" in msg and "--mano-root" in msg
    assert "\n" not in msg


def test_the_reverse_stops_too(tmp_path, synth_obman, other_mano):
    # Data made with a non-stand-in model, read with the stand-in (no --mano-root).
    meta = restricted_load(_first_meta(synth_obman))
    meta[PROVENANCE_KEY] = model_identity(load_mano(other_mano, "right"))
    (tmp_path / "train" / "meta").mkdir(parents=True)
    (tmp_path / "train" / "meta" / "00000000.pkl").write_bytes(pickle_bytes(meta))
    with pytest.raises(ManoMismatchError, match="not the stand-in.*the license-free stand-in"):
        open_dataset("obman", tmp_path, "train")


def test_dexycb_with_another_model_stops_before_the_first_pair(synth_dexycb, other_mano):
    ds = open_dataset("dexycb", synth_dexycb, "train", mano_root=str(other_mano))
    with pytest.raises(ManoMismatchError, match="meta.yml"):
        ds.ids()


def test_build_sdf_samples_prints_one_line_and_writes_nothing(synth_obman, other_mano, tmp_path,
                                                              capsys):
    out = tmp_path / "out"
    rc = hoprep_main(["build-sdf-samples", "obman", str(synth_obman), "--split", "train",
                      "--out", str(out), "--mano-root", str(other_mano), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and len(err.splitlines()) == 1
    assert "MANO model" in err and "stand-in" in err
    assert not list(out.rglob("*.npz"))


def test_real_obman_hand_that_does_not_fit_the_model_is_a_named_failure(tmp_path, synth_obman,
                                                                       mano_root, other_mano):
    # A real-layout meta (no synth_mano key): only the fit residual can tell the model is wrong.
    meta = restricted_load(_first_meta(synth_obman))
    del meta[PROVENANCE_KEY]
    (tmp_path / "train" / "meta").mkdir(parents=True)
    (tmp_path / "train" / "meta" / "00000000.pkl").write_bytes(pickle_bytes(meta))
    kw = {"shapenet_root": synth_obman / "ShapeNetCore.v2", "check_images": False}
    good = open_dataset("obman", tmp_path, "train", mano_root=str(mano_root), **kw)
    assert good.read("00000000").extra["hand_fit_rmse_m"] < 1e-6
    bad = open_dataset("obman", tmp_path, "train", mano_root=str(other_mano), **kw)
    with pytest.raises(InputError, match=r"not a hand of this MANO model.*mm RMS, above 10\.0 mm"):
        bad.read("00000000")
    assert list(bad.iter_records()) == [] and "00000000" in bad.failures
    looser = open_dataset("obman", tmp_path, "train", mano_root=str(other_mano),
                          max_hand_fit_rmse_m=0.05, **kw)
    assert 0.01 < looser.read("00000000").extra["hand_fit_rmse_m"] < 0.05


def test_malformed_record_is_an_input_error(tmp_path, synth_obman):
    meta = restricted_load(_first_meta(synth_obman))
    meta[PROVENANCE_KEY] = "standin"
    (tmp_path / "train" / "meta").mkdir(parents=True)
    (tmp_path / "train" / "meta" / "00000000.pkl").write_bytes(pickle_bytes(meta))
    with pytest.raises(InputError, match="'synth_mano' must be a mapping"):
        open_dataset("obman", tmp_path, "train", check_images=False)
