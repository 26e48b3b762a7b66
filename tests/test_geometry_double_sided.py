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
