"""The loader written to the gSDF training code's reading rules (``conftest.unpack_gsdf``),
checked on handmade files; test_pipeline.py and test_store.py use it to check our outputs load.

Rules (docs/sample-format.md#sample-files, docs/sample-format.md#how-loaders-read-them): build 5 columns, always
[x, y, z, hand_sdf, obj_sdf] (hand file: [pos | pos_other]; object file: [xyz, pos_other, sdf]);
drop rows with NaN; keep rows with |col3| < 2 and |col4| < 2; draw half of the requested
points from pos and half from neg, with replacement; the label is column 0 of ``lab_*`` (hand
file) or ``lab_*_other`` (object file), and -1 where |col3| > clamp. Then normalised -> camera
with ``xyz = xyz / scale - offset`` and ``sdf = sdf / scale``.

The loader reads the npz files independently of ``hoprep.store`` so that a bug in the writer is
not mirrored by the reader.
"""

from __future__ import annotations

import numpy as np
import pytest

from conftest import to_camera, unpack_gsdf


def _write(path, pos, neg, pos_other, neg_other, lab_pos, lab_neg, zeros_other=True):
    z4 = lambda a: np.zeros((len(a), 4), np.int32)  # noqa: E731
    np.savez(path, pos=pos, neg=neg, pos_other=pos_other, neg_other=neg_other,
             lab_pos=lab_pos, lab_neg=lab_neg,
             lab_pos_other=z4(pos) if zeros_other else lab_pos,
             lab_neg_other=z4(neg) if zeros_other else lab_neg)


def test_rules_on_a_handmade_file(tmp_path):
    f32 = lambda *a: np.array(a, np.float32)  # noqa: E731
    pos = f32([0, 0, 0, 0.01], [1, 1, 1, 0.5], [2, 2, 2, np.nan], [3, 3, 3, 2.5])
    pos_other = f32([0.3], [0.2], [0.1], [0.1])
    neg = f32([4, 4, 4, -0.02])
    neg_other = f32([-3.0])  # filtered: |obj_sdf| >= 2 in the hand file's column 4
    lab = np.array([[1, 0, 0, 0], [2, 0, 0, 0], [3, 0, 0, 0], [4, 0, 0, 0]], np.int32)
    _write(tmp_path / "h.npz", pos, neg, pos_other, neg_other, lab, lab[:1])
    with pytest.raises(ValueError, match="neg"):
        unpack_gsdf(tmp_path / "h.npz", True, 10, np.random.default_rng(0))
    neg_other = f32([0.4])
    _write(tmp_path / "h.npz", pos, neg, pos_other, neg_other, lab, lab[:1] * 5)
    s, l = unpack_gsdf(tmp_path / "h.npz", True, 400, np.random.default_rng(0))
    assert s.shape == (400, 5) and l.shape == (400,)
    first = s[:200]
    assert set(map(tuple, first[:, :3].tolist())) == {(0, 0, 0), (1, 1, 1)}  # NaN and 2.5 dropped
    assert set(l[:200][first[:, 0] == 0]) == {1} and set(l[:200][first[:, 0] == 1]) == {-1}  # clamp
    assert np.all(s[200:] == f32([4, 4, 4, -0.02, 0.4])) and set(l[200:]) == {5}
    # object file: columns swap (col3 = distance to the hand) and labels come from _other
    _write(tmp_path / "o.npz", pos, neg, pos_other, neg_other, np.zeros_like(lab), np.zeros((1, 4), np.int32))
    s, l = unpack_gsdf(tmp_path / "o.npz", False, 4, np.random.default_rng(0))
    assert np.all(s[2:] == f32([4, 4, 4, 0.4, -0.02]))
    assert set(l) <= {0, -1}


def test_to_camera_inverts_normalisation():
    offset, scale = np.array([0.1, -0.2, 0.3], np.float32), np.array([4.0], np.float32)
    x = np.array([[0.5, 0.0, -0.1, 0.02, -0.04]])
    cam = x.copy()
    cam[:, :3] = (x[:, :3] + offset) * scale
    cam[:, 3:] *= scale
    np.testing.assert_allclose(to_camera(cam, offset, scale), x, atol=1e-6)
