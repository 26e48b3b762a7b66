"""Object repair (hoprep.geometry.repair) on ShapeNet-like defects whose truth is known.

tests/pathologies.py builds each defect over analytic polytopes; for each case and mode the
test counts whether the model is accepted (the double-sided test, run again after the
repair), the sign agreement with the stated solid on near-surface points (|d| < 0.01) and on
far points, and the largest distance error against that solid's exact signed distance.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from hoprep.errors import InputError
from hoprep.geometry import MeshDistance, checks
from hoprep.geometry.repair import (EPSILON, ORIENT, SOLID, RepairOptions, build_solid, orient)
from hoprep.geometry.sampling import sdf_sample_points

sys.path.insert(0, str(Path(__file__).parent))
import pathologies  # noqa: E402

#: Cases the reference test already accepts after the pipeline's cleaning.
ACCEPTED_BY_NONE = {"flipped_closed_parts"}


@pytest.fixture(scope="module")
def cases():
    out = {}
    for case in pathologies.all_cases(seed=0):
        v, f, _ = checks.clean_mesh(case.vertices, case.faces)   # as the pipeline does
        pts, _ = sdf_sample_points(v, f, np.random.default_rng(1), n_total=20000)
        out[case.name] = (case, v, f, pts)
    return out


def _agreement(d, truth):
    near = np.abs(truth) < 0.01
    return (float((np.sign(d[near]) == np.sign(truth[near])).mean()),
            float((np.sign(d[~near]) == np.sign(truth[~near])).mean()))


@pytest.mark.parametrize("index", range(len(pathologies.CASES)),
                         ids=[make.__name__ for make in pathologies.CASES])
def test_pathology_targets(cases, index):
    case, v, f, pts = list(cases.values())[index]
    assert checks.double_sided_test(v, f).passed == (case.name in ACCEPTED_BY_NONE)
    # orient: every orientation-only case accepted, every sign right off the surface
    o = orient(v, f)
    accepted = checks.double_sided_test(v, o.faces).passed
    if case.orientation_only:
        assert accepted
        d = MeshDistance(v, o.faces).signed_distance(pts).distance
        truth = case.truth(pts, ORIENT, EPSILON)
        assert _agreement(d, truth)[1] == 1.0
    # solid: every case accepted, >= 99.5% / 99.99% signs, distances within 1e-6
    proxy = build_solid(v, f, EPSILON, oriented=o)
    check = proxy.check(v, f, lambda pv, pf: checks.double_sided_test(pv, pf))
    assert check["passed"], check["reason"]
    d = proxy.signed_distance(pts)
    truth = case.truth(pts, SOLID, EPSILON)
    near, far = _agreement(d, truth)
    assert near >= 0.995 and far >= 0.9999, (near, far)
    assert np.abs(d - truth).max() <= 1e-6
    # the record says what the solid is
    rec = proxy.record
    assert rec.method == SOLID and rec.flipped_faces == int(o.flipped.sum())
    if case.kind in ("sheet", "soup"):
        assert rec.epsilon == EPSILON and rec.hausdorff == EPSILON and rec.closed_parts == 0
    else:
        assert rec.epsilon == 0.0 and rec.hausdorff < 1e-9 and rec.sheet_faces == 0


def test_sheet_cases_are_not_orientation_only(cases):
    """An open bowl and an open can stay rejected by ``orient``: their inside shows."""
    for name in ("bowl_sheet", "open_can"):
        _, v, f, _ = cases[name]
        assert not checks.double_sided_test(v, orient(v, f).faces).passed


def test_orient_only_reverses_faces(cases):
    case, v, f, _ = cases["soup_2000"]
    o = orient(v, f)
    same = (o.faces == f).all(axis=1)
    reversed_ = (o.faces == f[:, ::-1]).all(axis=1)
    assert (same ^ reversed_).all() and (reversed_ == o.flipped).all()
    assert o.flipped.sum() > 1000       # about half of the 2,000 parts came inside out


def test_solid_drops_interior_faces(cases):
    _, v, f, _ = cases["interior_faces"]
    proxy = build_solid(v, f)
    assert proxy.record.dropped_faces == 2 and proxy.record.closed_parts == 1


def test_solid_field_is_continuous_across_a_sheet(cases):
    """1-Lipschitz: two points on either side of the bowl's sheet, 1e-4 apart."""
    _, v, f, _ = cases["bowl_sheet"]
    proxy = build_solid(v, f)
    rng = np.random.default_rng(3)
    a = rng.normal(size=(2000, 3)) * 0.3
    b = a + rng.normal(size=a.shape) * 1e-4
    gap = np.linalg.norm(a - b, axis=1)
    assert (np.abs(proxy.signed_distance(a) - proxy.signed_distance(b)) <= gap * (1 + 1e-9)).all()


def test_solid_soup_encloses_its_volume(cases):
    """Deep inside the 2,000-part soup the field is the depth plus eps; outside udf - eps."""
    case, v, f, _ = cases["soup_2000"]
    proxy = build_solid(v, f)
    assert proxy.record.enclosed
    centre = proxy.signed_distance([[0.0, 0.0, 0.0], [0.0, 0.0, 0.9]])
    depth = pathologies.udf(v, f, np.zeros((1, 3)))[0]
    assert depth > 0.59 and centre[0] == pytest.approx(-(depth + EPSILON), abs=1e-12)
    assert centre[1] > 0


def test_check_rejects_a_union_off_the_original(cases):
    """The union must lie on the original surface: against a mesh moved by 3 eps it fails."""
    _, v, f, _ = cases["bottle_overlap"]
    proxy = build_solid(v, f)
    ok = proxy.check(v, f)
    moved = proxy.check(v + [3 * EPSILON, 0, 0], f)
    assert ok["passed"] and not moved["passed"]
    assert "strays" in moved["reason"] and moved["union_distance"] >= 2 * EPSILON


def test_options_vocabulary():
    assert RepairOptions().method == "none" and not RepairOptions().repairs
    assert RepairOptions("solid").repairs
    with pytest.raises(InputError, match="none, orient, solid"):
        RepairOptions("fill")
    with pytest.raises(InputError):
        RepairOptions("solid", epsilon=0.0)
