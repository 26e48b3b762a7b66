"""The staged double-sided test: the coarse pass decides only where the full test agrees."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from hoprep.errors import InputError
from hoprep.geometry.checks import double_sided_test
from hoprep.geometry.double_sided import staged_double_sided_test

FULL = dict(n_views=20, resolution=60)


def _sphere():
    s = trimesh.creation.icosphere(3)
    return np.asarray(s.vertices) * 0.8, np.asarray(s.faces)


def test_closed_mesh_is_accepted_by_the_coarse_pass():
    v, f = _sphere()
    staged = staged_double_sided_test(v, f, closed=True, coarse_resolution=15, **FULL)
    full = double_sided_test(v, f, **FULL)
    assert staged.resolution == 15 and staged.passed and full.passed
    assert staged.back_pixel_ratio == full.back_pixel_ratio == 0


def test_inverted_closed_mesh_falls_back_to_the_full_test():
    v, f = _sphere()
    staged = staged_double_sided_test(v, f[:, ::-1], closed=True, coarse_resolution=15, **FULL)
    assert staged == double_sided_test(v, f[:, ::-1], **FULL)
    assert staged.resolution == 60 and not staged.passed and staged.back_pixel_ratio == 1


def test_near_threshold_goes_to_the_full_test():
    v, f = _sphere()
    f = f.copy()
    rng = np.random.default_rng(0)
    flip = rng.random(len(f)) < 0.015   # ~1.5% of the pixels: between 0.5 x and 1 x 0.02
    f[flip] = f[flip][:, ::-1]
    staged = staged_double_sided_test(v, f, closed=True, coarse_resolution=15, **FULL)
    full = double_sided_test(v, f, **FULL)
    assert 0.01 < full.back_pixel_ratio
    assert staged == full   # the coarse pass did not decide


def test_open_mesh_gets_the_full_test_directly():
    v, f = _sphere()
    keep = v[f].mean(axis=1)[:, 2] > 0
    staged = staged_double_sided_test(v, f[keep], closed=False, **FULL)
    assert staged == double_sided_test(v, f[keep], **FULL) and not staged.passed


def test_margin_is_checked():
    v, f = _sphere()
    with pytest.raises(InputError, match="margin"):
        staged_double_sided_test(v, f, closed=True, margin=0)


def _two_spheres(gap: float):
    """Two unit-ish spheres side by side: apart (gap > 0) or crossing (gap < 0)."""
    a = trimesh.creation.icosphere(3, radius=0.4)
    b = trimesh.creation.icosphere(3, radius=0.4)
    v = np.concatenate([a.vertices - [0.4 + gap / 2, 0, 0], b.vertices + [0.4 + gap / 2, 0, 0]])
    return v, np.concatenate([a.faces, b.faces + len(a.vertices)])


def _nested():
    outer = trimesh.creation.icosphere(3, radius=0.8)
    inner = trimesh.creation.icosphere(2, radius=0.3)
    return (np.concatenate([outer.vertices, inner.vertices]),
            np.concatenate([outer.faces, inner.faces + len(outer.vertices)]))


@pytest.mark.parametrize("case, embedded", [
    ("sphere", True), ("apart", True), ("inverted", False), ("crossing", False),
    ("nested", False), ("open", False)])
def test_embedded_is_a_closed_outward_mesh_without_crossing_or_buried_faces(case, embedded):
    from hoprep.geometry import MeshDistance

    v, f = _sphere()
    if case == "apart":
        v, f = _two_spheres(0.1)
    elif case == "inverted":
        f = f[:, ::-1]
    elif case == "crossing":
        v, f = _two_spheres(-0.2)
    elif case == "nested":
        v, f = _nested()
    elif case == "open":
        f = f[1:]
    assert MeshDistance(v, f).embedded is embedded
    assert MeshDistance(v, f, sign_method="winding-number").embedded is False
    if embedded:   # what the topology says is what the rays see
        full = double_sided_test(v, f, **FULL)
        assert full.back_pixel_ratio == full.back_face_ratio == 0


def test_an_embedded_mesh_is_answered_without_rays(monkeypatch):
    from hoprep.geometry import checks

    v, f = _sphere()
    monkeypatch.setattr(checks, "view_counts", lambda *a, **k: pytest.fail("rays were cast"))
    r = staged_double_sided_test(v, f, closed=True, embedded=True, **FULL)
    assert r == checks.DoubleSidedReport(0.0, 0.0, True, FULL["n_views"], 0)
