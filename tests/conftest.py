"""Shared fixtures and helpers of the test modules.

Fixtures: small synthetic datasets in the ObMan and DexYCB layouts, generated once per test
session (the generator is deterministic), so every test module that needs real-layout data
reads the same files.

Helpers (plain functions, ``from conftest import ...``): the analytic GT export and prediction
layouts of the score tests, scored runs with known values for the report tests, and an
independent reader of the sample files written to the gSDF training code's rules.

Slow tests are marked ``slow``: those that use a fixture of :data:`SLOW_FIXTURES` (here) and
test_gsdf_validation.py (its fixture generates a dataset, reconstructs and scores it). Each of
those fixtures takes tens of seconds on a cold numba cache; the tests run by default, and
``pytest -m "not slow"`` leaves them out.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from hoprep.io import write_json_atomic
from hoprep.geometry.meshio import write_obj


#: Shared fixtures that take tens of seconds to set up (the DexYCB generator: 20-37 s cold).
SLOW_FIXTURES = frozenset({"synth_dexycb"})


def pytest_collection_modifyitems(config, items):
    """Mark ``slow`` every test that needs one of :data:`SLOW_FIXTURES`."""
    for item in items:
        if SLOW_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


@pytest.fixture(scope="session")
def mano_root(tmp_path_factory):
    """A directory holding the stand-in MANO_RIGHT.pkl / MANO_LEFT.pkl."""
    from hoprep.mano.standin import write_standin

    root = tmp_path_factory.mktemp("mano")
    write_standin(root)
    return root


@pytest.fixture(scope="session")
def synth_obman(tmp_path_factory, mano_root):
    """A small synthetic ObMan-layout root (train/val/test), 12 pairs in all."""
    return obman_root(tmp_path_factory, mano_root, "obman", 12)


def obman_root(tmp_path_factory, mano_root, name: str, num: int):
    """Generate a synthetic ObMan-layout root of ``num`` pairs (seed 0) in a new directory."""
    from hoprep.synth.obman import generate

    root = tmp_path_factory.mktemp(name)
    generate(root, num=num, seed=0, workers=1, mano_root=mano_root)
    return root


@pytest.fixture(scope="session")
def synth_dexycb(tmp_path_factory, mano_root):
    """A small synthetic DexYCB-layout root: 3 subjects x 5 sequences x 2 cameras."""
    from hoprep.synth.dexycb import generate

    root = tmp_path_factory.mktemp("dexycb")
    generate(root, seed=0, num_subjects=3, num_sequences=5, num_serials=2, num_frames=10,
             workers=1, mano_root=mano_root)
    return root


# -- the score tests: an analytic GT export (ellipsoid hand, sphere object) and predictions ---
HAND_CENTER = np.array([0.0, 0.0, 0.5])
OBJ_CENTER = np.array([0.0, 0.045, 0.5])
OBJ_RADIUS = 0.03


def hand_mesh(subdivisions: int = 3):
    """An ellipsoid of semi-axes 5 x 2 x 1.5 cm at HAND_CENTER (stand-in hand, metres)."""
    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(ico.vertices) * [0.05, 0.02, 0.015] + HAND_CENTER, np.asarray(ico.faces)


def obj_mesh(subdivisions: int = 3):
    ico = trimesh.creation.icosphere(subdivisions=subdivisions, radius=OBJ_RADIUS)
    return np.asarray(ico.vertices) + OBJ_CENTER, np.asarray(ico.faces)


def gt_joints(seed: int) -> np.ndarray:
    return HAND_CENTER + np.random.default_rng(seed).uniform(-0.04, 0.04, size=(21, 3))


def box_corners(center, half) -> np.ndarray:
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
    return np.asarray(center) + signs * half


def write_gt(root: Path, ids: list[str]) -> Path:
    """A GT export of ``ids``, every sample the same analytic hand and object."""
    annotations = []
    for k, i in enumerate(ids):
        write_obj(root / "mesh_hand" / f"{i}.obj", *hand_mesh())
        write_obj(root / "mesh_obj" / f"{i}.obj", *obj_mesh())
        annotations.append({"id": k, "image_id": k, "file_name": i,
                            "hand_joints_3d": gt_joints(k).tolist(),
                            "obj_center_3d": OBJ_CENTER.tolist(),
                            "obj_corners_3d": box_corners(OBJ_CENTER, OBJ_RADIUS).tolist()})
    write_json_atomic(root / "annotations.json", {"images": [], "annotations": annotations})
    write_json_atomic(root / "ids.json", sorted(ids))
    write_json_atomic(root / "gt_info.json", {"dataset": "obman", "split": "test",
                                              "annotations": "annotations.json",
                                              "ids": "ids.json", "version": "test"})
    return root


def write_pred(root: Path, id: str, hand=None, obj=None, joints=None, center=None,
               corners=None, suffix: str = ".ply") -> None:
    """Write whichever prediction items are given, in the gSDF layout."""
    for part, mesh in (("hand", hand), ("obj", obj)):
        if mesh is not None:
            path = root / "sdf_mesh" / f"{id}_{part}{suffix}"
            path.parent.mkdir(parents=True, exist_ok=True)
            trimesh.Trimesh(*mesh, process=False).export(path)
    if joints is not None:
        write_json_atomic(root / "hand_pose" / f"{id}.json", {"joints": np.asarray(joints)})
    if center is not None:
        pose = {"center": np.asarray(center)}
        if corners is not None:
            pose["corners"] = np.asarray(corners)
        write_json_atomic(root / "obj_pose" / f"{id}.json", pose)


def read_rows(path: Path) -> dict[str, dict]:
    with open(path, newline="") as fh:
        return {r["id"]: r for r in csv.DictReader(fh)}


# -- the report tests: scored runs with known per-sample values -----------------------------
CONVENTIONS = {"align": "scale-translation", "joints": "wrist-relative", "center": "camera",
               "voxel_size_m": 0.005, "n_points": 30000, "seed": 0, "inside_test": "winding-number"}


def write_sphere_box_gt(root: Path, ids, radius_m: float = 0.04) -> Path:
    """GT layout: a sphere 'hand' and a box 'object' per id, camera frame, metres."""
    for i, sid in enumerate(ids):
        hand = trimesh.creation.icosphere(2, radius=radius_m)
        hand.apply_translation([0.01 * i, 0.0, 0.5])
        obj = trimesh.creation.box([0.05, 0.04, 0.05])
        obj.apply_translation([0.01 * i + 0.06, 0.01, 0.52])
        for part, mesh in (("hand", hand), ("obj", obj)):
            (root / f"mesh_{part}").mkdir(parents=True, exist_ok=True)
            mesh.export(root / f"mesh_{part}" / f"{sid}.obj")
    return root


def write_scored_run(root: Path, name: str, ids, values: dict, gt_dir: Path | None = None,
                     conventions: dict | None = None, fscore_curve: dict | None = None,
                     pred_scale: float = 1.05, extra: dict | None = None) -> Path:
    """A scored run: per_sample.csv with ``values`` (metric -> (N,) array, NaN = missing),
    summary.json with their mean/median/count, and predicted meshes when ``gt_dir`` is given."""
    from hoeval.report.columns import column_for

    run = root / name
    pred = root / f"{name}_pred"
    run.mkdir(parents=True)
    metrics = {}
    for metric, vals in values.items():
        vals = np.asarray(vals, dtype=float)
        ok = vals[np.isfinite(vals)]
        col = column_for(metric)
        metrics[metric] = {"mean": float(ok.mean()), "median": float(np.median(ok)),
                           "ci95": [float(ok.min()), float(ok.max())], "count": int(len(ok)),
                           "missing": int(len(vals) - len(ok)), "unit": col.unit,
                           "higher_is_better": col.higher_is_better}
    summary = {"tool": "hoeval", "version": "0.1.0", "run_name": name, "pred_dir": str(pred),
               "gt_dir": str(gt_dir or root / "no_gt"), "dataset": "obman", "split": "test",
               "n_gt": len(ids), "conventions": {**CONVENTIONS, **(conventions or {})},
               "metrics": metrics, "failures": {}, **(extra or {})}
    if fscore_curve is not None:
        summary["fscore_curve"] = fscore_curve
    (run / "summary.json").write_text(json.dumps(summary))
    with open(run / "per_sample.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["id"] + list(values) + ["status"])
        for i, sid in enumerate(ids):
            w.writerow([sid] + ["" if np.isnan(values[m][i]) else repr(float(values[m][i]))
                                for m in values] + ["ok"])
    if gt_dir is not None:
        (pred / "sdf_mesh").mkdir(parents=True)
        for sid in ids:
            for part in ("hand", "obj"):
                mesh = trimesh.load(gt_dir / f"mesh_{part}" / f"{sid}.obj", process=False)
                mesh.apply_scale(pred_scale)
                mesh.export(pred / "sdf_mesh" / f"{sid}_{part}.ply")
    return run


def two_runs(tmp_path, n: int = 40, meshes: bool = False, curve: bool = False):
    """Run A and run B on the same ids; B is worse on CD_h by 0.05 cm^2 on every sample."""
    rng = np.random.default_rng(1)
    ids = [f"{i:08d}" for i in range(n)]
    base = {"cd_hand_cm2": rng.gamma(2.0, 0.1, n), "fs_hand_5mm": rng.uniform(0.6, 0.9, n),
            "e_hand_cm": rng.gamma(3.0, 0.4, n), "cd_obj_cm2": rng.gamma(2.0, 1.0, n)}
    worse = {k: v.copy() for k, v in base.items()}
    worse["cd_hand_cm2"] += 0.05
    worse["fs_hand_5mm"] -= 0.02
    worse["cd_obj_cm2"][3] = np.nan  # one missing object in B
    gt = write_sphere_box_gt(tmp_path / "gt", ids) if meshes else None
    thr = [0.5, 1, 2, 5, 10, 20]
    curve_a = {"hand": {"thresholds_mm": thr, "mean": [0.1, 0.3, 0.6, 0.9, 0.97, 0.99]}} if curve else None
    curve_b = {"hand": {"thresholds_mm": thr, "mean": [0.05, 0.2, 0.5, 0.85, 0.95, 0.99]}} if curve else None
    a = write_scored_run(tmp_path, "runA", ids, base, gt, fscore_curve=curve_a, pred_scale=1.02)
    b = write_scored_run(tmp_path, "runB", ids[::-1], {k: v[::-1] for k, v in worse.items()}, gt,
                         fscore_curve=curve_b, pred_scale=1.15)
    return a, b, base, worse


# -- a loader written to the gSDF training code's reading rules --------------------------------
# Rules (docs/sample-format.md#how-loaders-read-them). It reads the npz files independently of
# hoprep.store, so that a bug in the writer is not mirrored by the reader.
FILTER_DIST = 2.0


def unpack_gsdf(path: str | Path, hand: bool, num_points: int, rng: np.random.Generator,
                clamp: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(samples (num_points, 5) float32, labels (num_points,) int)`` like gSDF does.

    Raises ``ValueError`` when pos or neg is empty after filtering (gSDF would crash there).
    """
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    halves = []
    for half in ("pos", "neg"):
        xyz, self_sdf = data[half][:, :3], data[half][:, 3:4]
        other = data[f"{half}_other"]
        if hand:
            table, lab = np.hstack([xyz, self_sdf, other]), data[f"lab_{half}"][:, 0].copy()
        else:
            table, lab = np.hstack([xyz, other, self_sdf]), data[f"lab_{half}_other"][:, 0].copy()
        keep = ~np.isnan(table[:, 3])
        table, lab = table[keep], lab[keep]
        keep = (np.abs(table[:, 3]) < FILTER_DIST) & (np.abs(table[:, 4]) < FILTER_DIST)
        table, lab = table[keep], lab[keep]
        if len(table) == 0:
            raise ValueError(f"{path}: no usable {half} rows")
        pick = rng.integers(0, len(table), num_points // 2)
        table, lab = table[pick], lab[pick]
        lab[np.abs(table[:, 3]) > clamp] = -1
        halves.append((table, lab))
    return (np.vstack([h[0] for h in halves]).astype(np.float32),
            np.concatenate([h[1] for h in halves]))


def load_norm_gsdf(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return z["offset"], z["scale"]


def to_camera(samples: np.ndarray, offset: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Normalised (n, 5) samples -> camera frame, metres (xyz and both distances)."""
    out = samples.astype(np.float64).copy()
    out[:, :3] = out[:, :3] / scale - offset
    out[:, 3:5] = out[:, 3:5] / scale
    return out
