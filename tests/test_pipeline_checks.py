"""build-sdf-samples mesh policy: failures (units, NaN, empty), warnings (--strict), rejections."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest
import trimesh

from hoprep.datasets import open_dataset
from hoprep.errors import InputError
from hoprep.pipeline import CheckOptions, build_sdf_samples, checking, stages
from hoprep.store import pair_paths

COARSE = CheckOptions(num_views=12, resolution=32)


@pytest.fixture(scope="module")
def record(synth_obman, mano_root):
    ds = open_dataset("obman", synth_obman, "train", mano_root=str(mano_root))
    return ds.read(ds.ids()[0])


def test_broken_meshes_fail_with_a_clear_error(record):
    cases = {
        "wrong units": dataclasses.replace(record, obj_verts=record.obj_verts * 1000),
        "NaN": dataclasses.replace(record, hand_verts=np.where(np.arange(778)[:, None] == 5, np.nan,
                                                               record.hand_verts)),
        "empty": dataclasses.replace(record, obj_faces=np.zeros((0, 3), np.int64)),
        "outside": dataclasses.replace(record, obj_faces=record.obj_faces + len(record.obj_verts)),
    }
    for match, bad in cases.items():
        with pytest.raises(InputError, match=match) as info:
            checking.check_pair(bad)
        assert record.id in str(info.value)
    checked = checking.check_pair(record)
    assert checked.warnings == [] and checked.report["hand"]["watertight"]


def test_object_of_implausible_size_fails_naming_the_other_convention(record):
    # The meta read the other way round: the model left at ShapeNet's unit diagonal.
    scale = float(record.extra["obj_scale"])
    centre = record.obj_verts.mean(axis=0)
    unit = dataclasses.replace(record, obj_verts=centre + (record.obj_verts - centre) / scale)
    with pytest.raises(InputError, match="outside the 1-60 cm") as info:
        checking.check_pair(unit)
    msg = str(info.value)
    assert record.id in msg and "obman_train" in msg and msg.endswith(", plausible")
    tiny = dataclasses.replace(record, obj_verts=centre + (record.obj_verts - centre) * 0.02)
    with pytest.raises(InputError, match="not plausible either"):
        checking.check_pair(tiny)
    other = dataclasses.replace(unit, dataset="dexycb")
    with pytest.raises(InputError, match="wrong object transform or units"):
        checking.check_pair(other)


def test_hand_far_from_the_object_fails(record):
    far = dataclasses.replace(record, hand_verts=record.hand_verts + [0.0, 0.0, 0.4])
    with pytest.raises(InputError, match=r"the hand is \d+\.\d cm from the object"):
        checking.check_pair(far)
    near = dataclasses.replace(record, hand_verts=record.hand_verts + [0.0, 0.0, 0.1])
    checking.check_pair(near)


def test_object_with_holes_gets_a_warning_with_the_count(record):
    open_faces = record.obj_faces[2:]   # two faces gone: one or two holes
    checked = checking.check_pair(dataclasses.replace(record, obj_faces=open_faces))
    boundary = checked.report["obj"]["boundary_edges"]
    assert boundary > 0
    assert [w for w in checked.warnings if f"has holes: {boundary} boundary edges" in w]


def test_cleaning_repairs_become_warnings(record):
    v = np.vstack([record.obj_verts, [[0, 0, 0.5], [0, 0, 0.6], [0, 0, 0.7]]])  # collinear
    n = len(record.obj_verts)
    f = np.vstack([record.obj_faces, [[n, n + 1, n + 2]]])
    checked = checking.check_pair(dataclasses.replace(record, obj_verts=v, obj_faces=f))
    assert any("degenerate" in w for w in checked.warnings)
    assert len(checked.obj_faces) == len(record.obj_faces)  # the zero-area face is gone
    assert checked.report["obj"]["degenerate_faces"] == 1


def test_double_sided_sheet_is_rejected_and_closed_mesh_passes(record):
    pair = stages.normalise_pair(record.hand_verts, record.hand_faces, record.obj_verts,
                                 record.obj_faces)
    report = {}
    checking.double_sided(pair.hand_verts, pair.hand_faces, pair.obj_verts, pair.obj_faces, COARSE, report)
    assert report["double_sided_obj"]["back_pixel_ratio"] < 0.02 and report["double_sided_obj"]["passed"]
    sheet = trimesh.creation.box(extents=(1.2, 1.2, 1e-3))  # a thin open sheet: its top only
    top = sheet.faces[sheet.face_normals[:, 2] > 0.9]
    with pytest.raises(checking.PairRejected) as info:
        checking.double_sided(pair.hand_verts, pair.hand_faces, sheet.vertices, top, COARSE, {})
    assert info.value.reason == checking.DOUBLE_SIDED
    assert 0.3 < info.value.report["double_sided_obj"]["back_pixel_ratio"] < 0.7  # seen from below
    checking.double_sided(pair.hand_verts, pair.hand_faces, sheet.vertices, top,
                          dataclasses.replace(COARSE, run=False), {})  # switched off: no raise


def _edit_model(root, mano_root, sid, edit):
    ds = open_dataset("obman", root, "train", check_images=False, mano_root=str(mano_root))
    path = next(root.glob(f"ShapeNetCore.v2/*/{ds.read(sid).extra['sample_id']}/models/*.obj"))
    mesh = trimesh.load(path, process=False, force="mesh")
    v, f = edit(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in v] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


def test_batch_goes_on_and_strict_fails_warnings(synth_obman, mano_root, tmp_path):
    root = tmp_path / "obman"
    shutil.copytree(synth_obman, root)
    ids = open_dataset("obman", root, "train", check_images=False).ids()
    shard = [ids[i] for i in range(0, len(ids), 3)]  # shard (0, 3)
    _edit_model(root, mano_root, shard[0], lambda v, f: (v * 1000, f))  # millimetres
    _edit_model(root, mano_root, shard[1], lambda v, f: (np.vstack([v, [[0, 0, .5], [0, 0, .6], [0, 0, .7]]]),
                                              np.vstack([f, [[len(v), len(v) + 1, len(v) + 2]]])))
    sheet = trimesh.creation.box(extents=(0.8, 0.8, 1e-3))  # one-sided open sheet
    _edit_model(root, mano_root, shard[2], lambda v, f: (sheet.vertices, sheet.faces[sheet.face_normals[:, 2] > 0.9]))
    kw = dict(num_samples=400, mano_root=mano_root, progress=False, checks=COARSE, shard=(0, 3))
    s = build_sdf_samples("obman", root, "train", tmp_path / "out", **kw)
    assert s["counts"]["ok"] == len(shard) - 2 and s["counts"]["failed"] == 1
    assert "wrong units" in s["failures"][shard[0]]
    assert s["rejections"] == {checking.DOUBLE_SIDED: 1} and s["rejected"] == {shard[2]: checking.DOUBLE_SIDED}
    # the summary gives the rejection's numbers and thresholds; the command prints one example
    detail = s["rejected_details"][shard[2]]
    assert detail["thresholds"] == {"max_wrong_observation_ratio": COARSE.max_wrong_observation_ratio,
                                    "max_bad_triangle_ratio": COARSE.max_bad_triangle_ratio}
    obj = detail["double_sided"]["obj"]
    assert obj["passed"] is False and obj["back_pixel_ratio"] > COARSE.max_wrong_observation_ratio
    from cli.hoprep_commands.build_sdf_samples import rejection_lines
    (line,) = rejection_lines(s)
    assert f"{checking.DOUBLE_SIDED}): 1, e.g. {shard[2]}" in line and "seen from the back" in line
    assert f"{COARSE.max_bad_triangle_ratio} of the triangles" in line
    for bad in (shard[0], shard[2]):  # neither a failed nor a rejected pair leaves files
        assert not any(p.exists() for p in pair_paths(tmp_path / "out" / "data" / "train", bad).values())
    ids = json.loads((tmp_path / "out" / "hoprep" / "obman_train" / "ids.shard0of3.json").read_text())
    assert ids == sorted(set(shard) - {shard[0], shard[2]})
    assert any("degenerate" in w for w in s["warnings"][shard[1]])
    strict = build_sdf_samples("obman", root, "train", tmp_path / "strict", strict=True, **kw)
    # With --strict the open sheet's hole warning fails it before the double-sided test.
    assert set(strict["failures"]) == set(shard[:3]) and "--strict" in strict["failures"][shard[1]]
    assert "has holes" in strict["failures"][shard[2]]
    summary = json.loads((tmp_path / "strict" / "hoprep" / "obman_train" / "run_summary.shard0of3.json").read_text())
    assert summary["counts"]["failed"] == 3 and summary["options"]["strict"] is True


def test_the_hand_report_follows_its_faces(record):
    from hoprep.geometry.checks import check_mesh

    closed = checking.check_pair(record)
    assert closed.report["hand"] == dataclasses.asdict(check_mesh(record.hand_verts, record.hand_faces))
    assert closed.report["hand"]["watertight"] and not any("hand" in w for w in closed.warnings)
    # another topology (a face removed), same process: its own report and the warning
    opened = checking.check_pair(dataclasses.replace(record, hand_faces=record.hand_faces[1:]))
    assert opened.report["hand"]["boundary_edges"] == 3 and not opened.report["hand"]["watertight"]
    assert any("hand mesh is not watertight (3 boundary" in w for w in opened.warnings)
    # and the first one again
    assert checking.check_pair(record).report["hand"] == closed.report["hand"]
