"""Bad input: every broken prediction gives a clear per-sample status, and the run goes on."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cli.hoeval_main import main as hoeval_main
from hoeval.io import load_mesh, load_prediction, read_gt_index
from hoeval.metrics import Conventions
from hoeval.score import score
from hoprep.errors import InputError
from conftest import (OBJ_CENTER, gt_joints, hand_mesh, obj_mesh, read_rows, write_gt,
                      write_pred)

IDS = ["ok", "nan_verts", "mm_units", "empty", "garbage", "bad_joints", "bad_center"]
CONV = Conventions(n_points=2000, iou_points=2000, protocol="exact")


@pytest.fixture(scope="module")
def broken(tmp_path_factory):
    base = tmp_path_factory.mktemp("broken")
    gt = write_gt(base / "gt", IDS)
    pred = base / "pred"
    hand, obj = hand_mesh(2), obj_mesh(2)
    write_pred(pred, "ok", hand, obj, gt_joints(IDS.index("ok")), OBJ_CENTER)
    nan_hand = (hand[0].copy(), hand[1])
    nan_hand[0][5] = np.nan
    (pred / "sdf_mesh").mkdir(parents=True, exist_ok=True)
    lines = [f"v {x} {y} {z}" for x, y, z in nan_hand[0]]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in nan_hand[1]]
    (pred / "sdf_mesh" / "nan_verts_hand.obj").write_text("\n".join(lines) + "\n")
    write_pred(pred, "nan_verts", obj=obj)
    write_pred(pred, "mm_units", hand=(hand[0] * 1000.0, hand[1]), obj=obj)
    (pred / "sdf_mesh" / "empty_hand.ply").write_bytes(b"")
    (pred / "sdf_mesh" / "garbage_hand.ply").write_bytes(b"ply\nthis is not a mesh\n\x00\x01")
    (pred / "hand_pose").mkdir(exist_ok=True)
    (pred / "hand_pose" / "bad_joints.json").write_text(json.dumps({"joints": [[0, 0, 0]] * 20}))
    (pred / "obj_pose").mkdir(exist_ok=True)
    (pred / "obj_pose" / "bad_center.json").write_text(json.dumps({"center": [0.1, 0.2]}))
    write_pred(pred, "not_in_gt", hand, obj)
    return gt, pred


def test_bad_inputs_are_reported_per_sample(broken, tmp_path):
    gt, pred = broken
    res = score(pred, gt, tmp_path / "out", CONV, progress=False)
    rows = read_rows(res.csv_path)
    assert set(rows) == set(IDS)                       # one row per GT id, none dropped
    # No sample has corners: "not predicted" for the run, not a problem of each sample.
    assert rows["ok"]["status"] == "ok" and res.summary["not_predicted"] == ["corners"]
    assert res.summary["metrics"]["e_obj_corners_cm"]["not_predicted"]
    assert not res.summary["metrics"]["e_obj_center_cm"]["not_predicted"]
    # A sample lacking a file that other samples have stays incomplete.
    assert "pred joints: missing" in rows["nan_verts"]["status"]
    assert float(rows["ok"]["cd_hand_cm2"]) < 0.05
    status = {i: rows[i]["status"] for i in IDS}
    assert "nan_verts_hand.obj" in status["nan_verts"] and "NaN" in status["nan_verts"]
    assert "wrong units" in status["mm_units"] and "m across" in status["mm_units"]
    assert "empty_hand.ply" in status["empty"]
    assert "garbage_hand.ply" in status["garbage"]
    assert "(21x3)" in status["bad_joints"] and "bad_joints.json" in status["bad_joints"]
    assert "'center' has shape (2,)" in status["bad_center"]
    for i in ("nan_verts", "mm_units", "empty", "garbage"):
        assert math.isnan(float(rows[i]["cd_hand_cm2"]))
    # Object metrics of a sample whose hand is broken: not aligned with a made-up transform.
    assert math.isnan(float(rows["nan_verts"]["cd_obj_cm2"]))
    assert status["nan_verts"].count("obj not scored: scale-translation alignment needs the "
                                     "pred hand") == 1
    summary = res.summary
    assert summary["unknown_ids"] == ["not_in_gt"]
    assert "not in the ground truth" in summary["failures"]["not_in_gt"]
    assert summary["status_counts"]["unknown_ids"] == 1
    assert summary["metrics"]["cd_hand_cm2"]["count"] == 1
    assert summary["metrics"]["cd_hand_cm2"]["missing"] == len(IDS) - 1


def test_mesh_loader_errors_name_the_file(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        load_mesh(tmp_path / "nope.ply")
    bad = tmp_path / "x.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\n")
    with pytest.raises(InputError, match="x.obj: mesh (is empty|has no faces)"):
        load_mesh(bad)


def test_prediction_with_nothing(tmp_path):
    pred = load_prediction(tmp_path, "zzz")
    assert pred.hand is None and pred.joints is None
    assert pred.problems == {"hand_mesh": "missing", "obj_mesh": "missing", "joints": "missing",
                             "center": "missing", "corners": "missing"}


def test_gt_index_errors(tmp_path):
    with pytest.raises(InputError, match="gt_info.json: file not found"):
        read_gt_index(tmp_path)


def test_cli(broken, tmp_path, capsys):
    gt, pred = broken
    out = tmp_path / "cli"
    code = hoeval_main(["score", str(pred), "--gt", str(gt), "--out", str(out), "--points",
                        "1500", "--iou-points", "1500", "--metrics", "surface,e_hand_cm",
                        "--no-progress", "--voxel", "1.0"])
    assert code == 0
    text = capsys.readouterr().out
    assert "cd_hand_cm2" in text and "e_hand_cm" in text and "voxel=1 cm" in text
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["metrics"]) == {"cd_hand_cm2", "cd_obj_cm2", "fs_hand_1mm", "fs_hand_5mm",
                                       "fs_obj_5mm", "fs_obj_10mm", "e_hand_cm", "pa_mpjpe_cm",
                                       "auc_pck_0_5cm"}
    assert summary["conventions"]["voxel_size_m"] == pytest.approx(0.01)
    assert hoeval_main(["score", str(pred), "--gt", str(tmp_path / "missing")]) == 1
    # The summary states the protocol (gsdf by default) and every overridden convention.
    assert summary["protocol"] == "gsdf" and summary["conventions"]["protocol"] == "gsdf"
    assert summary["conventions"]["overridden"] == ["voxel_size_m", "n_points", "iou_points"]
    assert "protocol=gsdf (overridden: voxel_size_m, n_points, iou_points)" in text
    # GT samples and predictions without GT are counted apart.
    assert ("7 GT samples: 1 scored completely, 6 incomplete, 0 errors; not predicted: corners; "
            "1 predictions without ground truth (ignored)") in text


def test_cli_protocol_exact_and_flag_override(broken, tmp_path):
    gt, pred = broken
    out = tmp_path / "exact"
    assert hoeval_main(["score", str(pred), "--gt", str(gt), "--out", str(out), "--protocol",
                        "exact", "--points", "1500", "--metrics", "contact", "--inside-test",
                        "libigl", "--no-progress"]) == 0
    conv = json.loads((out / "summary.json").read_text())["conventions"]
    assert conv["protocol"] == "exact" and conv["contact_frame"] == "raw"
    assert conv["inside_test"] == "libigl" and conv["overridden"] == ["n_points", "inside_test"]


@pytest.mark.parametrize("make", ["missing", "empty", "no_files", "other_ids"])
def test_unusable_prediction_dir_is_one_line_exit_1(broken, tmp_path, capsys, make):
    gt, _ = broken
    pred = tmp_path / "pred"
    if make != "missing":
        pred.mkdir()
    if make == "no_files":
        (pred / "sdf_mesh").mkdir()
        (pred / "sdf_mesh" / "notes.txt").write_text("nothing here")
    if make == "other_ids":
        (pred / "hand_pose").mkdir()
        (pred / "hand_pose" / "zzz.json").write_text(json.dumps({"joints": [[0, 0, 0]] * 21}))
    code = hoeval_main(["score", str(pred), "--gt", str(gt), "--out", str(tmp_path / "o"),
                        "--no-progress"])
    captured = capsys.readouterr()
    assert code == 1 and captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("hoeval score: error: ") and str(pred) in lines[0]
    assert not (tmp_path / "o").exists()


def test_plain_obj_reader_equals_trimesh(tmp_path):
    import trimesh

    from hoprep.geometry.meshio import _read_plain_obj
    from hoprep.geometry.meshio import write_obj
    verts, faces = obj_mesh(2)
    write_obj(tmp_path / "plain.obj", verts, faces)            # what export-gt writes
    plain = _read_plain_obj(tmp_path / "plain.obj")
    tm = trimesh.load(tmp_path / "plain.obj", force="mesh", process=False, maintain_order=True)
    assert np.array_equal(plain[0], tm.vertices) and np.array_equal(plain[1], tm.faces)
    mesh = load_mesh(tmp_path / "plain.obj")
    assert np.array_equal(mesh.vertices, tm.vertices) and np.array_equal(mesh.faces, faces)
    # Anything but plain v/f lines goes to trimesh, with the same result.
    v = "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in verts.tolist())
    slashed = v + "".join(f"f {a + 1}/1 {b + 1}/1 {c + 1}/1\n" for a, b, c in faces)
    interleaved = "v 0 0 0\nf 1 2 3\nv 1 0 0\nv 0 1 0\n"
    commented = "# a comment\n" + v + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces)
    f = "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces)
    crlf = (v + f).replace("\n", "\r\n")
    four_fields = v.replace("\n", " 1\n", 1) + f
    bad_number = v.replace(" ", " 1.2.", 1) + f        # number characters, not a number
    blank_line = v + "\n" + f
    no_final_newline = (v + f)[:-1]
    for name, text in (("slashed", slashed), ("interleaved", interleaved),
                       ("commented", commented), ("crlf", crlf), ("four_fields", four_fields),
                       ("bad_number", bad_number), ("blank_line", blank_line),
                       ("no_final_newline", no_final_newline)):
        (tmp_path / f"{name}.obj").write_bytes(text.encode())
        assert _read_plain_obj(tmp_path / f"{name}.obj") is None, name
    # Runs of spaces and trailing spaces are still plain.
    spaced = (v + f).replace(" ", "  ").replace("\n", " \n")
    (tmp_path / "spaced.obj").write_text(spaced)
    plain = _read_plain_obj(tmp_path / "spaced.obj")
    assert np.array_equal(plain[0], verts) and np.array_equal(plain[1], faces)
    for name in ("commented",):
        mesh = load_mesh(tmp_path / f"{name}.obj")
        assert np.array_equal(mesh.vertices, verts) and np.array_equal(mesh.faces, faces)


def test_binary_ply_reader_equals_trimesh(tmp_path):
    import trimesh

    from hoprep.geometry.meshio import _read_plain_ply
    verts, faces = obj_mesh(2)
    tm = trimesh.Trimesh(verts, faces, process=False)
    cases = {"float": trimesh.exchange.ply.export_ply(tm),                 # what gSDF writes
             "normals": trimesh.exchange.ply.export_ply(tm, include_attributes=True,
                                                        vertex_normal=True)}
    header = (f"ply\nformat binary_big_endian 1.0\nelement vertex {len(verts)}\n"
              "property double x\nproperty double y\nproperty double z\nproperty uchar red\n"
              f"element face {len(faces)}\nproperty list uchar uint vertex_indices\n"
              "end_header\n").encode()
    rows = np.zeros(len(verts), dtype=[("xyz", ">f8", 3), ("red", "u1")])
    rows["xyz"] = verts
    tris = np.zeros(len(faces), dtype=[("n", "u1"), ("i", ">u4", 3)])
    tris["n"], tris["i"] = 3, faces
    cases["double_big_endian"] = header + rows.tobytes() + tris.tobytes()
    for name, data in cases.items():
        (tmp_path / f"{name}.ply").write_bytes(data)
        plain = _read_plain_ply(tmp_path / f"{name}.ply")
        ref = trimesh.load(tmp_path / f"{name}.ply", force="mesh", process=False,
                           maintain_order=True)
        assert np.array_equal(plain[0], ref.vertices) and np.array_equal(plain[1], ref.faces), name
        mesh = load_mesh(tmp_path / f"{name}.ply")
        assert np.array_equal(mesh.vertices, ref.vertices) and np.array_equal(mesh.faces, faces)
    np.testing.assert_array_equal(_read_plain_ply(tmp_path / "double_big_endian.ply")[0], verts)
    # Anything else goes to trimesh (and a damaged file is an error naming it).
    square = np.zeros(1, dtype=[("n", "u1"), ("i", "<i4", 4)])
    square["n"], square["i"] = 4, [0, 1, 2, 3]
    quad = (b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\n"
            b"property float y\nproperty float z\nelement face 1\n"
            b"property list uchar int vertex_indices\nend_header\n"
            + np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], "<f4").tobytes()
            + square.tobytes())
    others = {"ascii": trimesh.exchange.ply.export_ply(tm, encoding="ascii"), "quad": quad,
              "trailing": cases["float"] + b"\0\0\0\0",
              "truncated": cases["float"][:-4],
              "no_faces": cases["float"].replace(b"element face", b"element edge")}
    for name, data in others.items():
        (tmp_path / f"{name}.ply").write_bytes(data)
        assert _read_plain_ply(tmp_path / f"{name}.ply") is None, name
    mesh = load_mesh(tmp_path / "ascii.ply")
    assert np.allclose(mesh.vertices, verts, atol=1e-6) and np.array_equal(mesh.faces, faces)
    with pytest.raises(InputError, match="truncated.ply"):
        load_mesh(tmp_path / "truncated.ply")


def test_plain_obj_numbers_convert_like_float(tmp_path):
    from hoprep.geometry.meshio import _parse_plain_obj, _plain_obj_layout, _read_plain_obj
    rng = np.random.default_rng(6)
    fields = []
    for _ in range(3000):
        digits = int(rng.integers(1, 16))
        mantissa = str(rng.integers(0, 10 ** digits)).zfill(int(rng.integers(1, digits + 1)))
        cut = int(rng.integers(0, len(mantissa) + 1))
        text = mantissa[:cut] + "." + mantissa[cut:] if rng.random() < 0.8 else mantissa
        if rng.random() < 0.3:
            text += rng.choice(["e", "E"]) + rng.choice(["", "+", "-"]) + str(rng.integers(0, 7))
        fields.append(rng.choice(["", "-", "+"]) + text)
    body = "".join(f"v {a} {b} {c}\n" for a, b, c in zip(*[iter(fields)] * 3)) + "f 1 2 3\n"
    raw = np.frombuffer(body.encode(), dtype=np.uint8)
    verts, faces, exact = _parse_plain_obj(raw, *_plain_obj_layout(raw)[:2])
    expected = np.array([float(f) for f in fields]).reshape(-1, 3)
    assert exact
    np.testing.assert_array_equal(verts, expected)
    np.testing.assert_array_equal(np.signbit(verts), np.signbit(expected))   # -0.0 stays
    # 17 significant digits (what repr writes) or a large exponent: numpy's conversion
    # takes over, with the same result as float().
    for odd in ("0.12345678901234567", "1e-30", "123456789.123456789e5"):
        (tmp_path / "odd.obj").write_text(f"v {odd} 0 1\nv 0 1 0\nv 1 0 0\nf 1 2 3\n")
        raw = np.frombuffer((tmp_path / "odd.obj").read_bytes(), dtype=np.uint8)
        assert not _parse_plain_obj(raw, 3, 1)[2]
        assert _read_plain_obj(tmp_path / "odd.obj")[0][0, 0] == float(odd)
