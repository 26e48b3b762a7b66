"""Reconstruction: SDF on a grid around the predicted wrist, marching cubes, prediction files.

Writes the layout ``hoeval score`` reads (docs/architecture.md), camera frame, metres::

    PRED_DIR/sdf_mesh/ID_hand.ply, ID_obj.ply
    PRED_DIR/hand_pose/ID.json   {"joints": 21 x 3}
    PRED_DIR/obj_pose/ID.json    {"center": 3}
    PRED_DIR/failures.json       {ID: reason} for samples that gave no surface or failed

    PRED_DIR/prediction.json     {"conventions", "recon_center", "ground_truth_at_test", ...}

The grid spans the network-frame cube [-1, 1]^3 around the reconstruction centre (the
reference's DeepSDF-style grid), i.e. +- 2 / recon_scale metres: the predicted wrist
(``recon_center="predicted"``) or, as the release does, the ground-truth wrist (``"gt-wrist"``,
which also centres the pixel alignment there). The release's recipe then samples a second grid
of the same resolution over the box of negative voxels and keeps the largest connected
component of each mesh (``recon_refine``, ``keep_largest``), each under the model's
``conventions`` (:func:`refined_box`, :func:`largest_component`). As in the reference, the wrist
depth that anchors the 2.5-D joint heatmaps is the annotation's (ground truth) wrist depth;
``prediction.json`` lists what ground truth a run used at test time (``hoeval score`` copies it
into its summary and the leaderboard marks the run).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch
import trimesh
from skimage import measure
from tqdm import tqdm

from hoprep.errors import HoprepError, InputError
from hoprep.io import write_bytes_atomic, write_json_atomic
from hogsdf.config import GsdfConfig, get_config
from hogsdf.data import GsdfDataset, find_file

RECON_CENTERS = ("predicted", "gt-wrist")

WEIGHTS_DIR = Path(__file__).parent / "weights"


def resolve_weights(spec: str | Path) -> Path:
    """``"bundled"`` -> the shipped tiny weights (checksum verified), else the given path."""
    if str(spec) != "bundled":
        p = Path(spec)
        if not p.is_file():
            raise InputError(p, "weights file not found")
        return p
    p = WEIGHTS_DIR / "tiny.pt"
    sums = WEIGHTS_DIR / "SHA256SUMS"
    if not p.is_file() or not sums.is_file():
        raise HoprepError("no bundled gSDF weights in this installation; train them with "
                          "`hogsdf train --config tiny` and pass --weights RUN_DIR/model.pt")
    want = dict(line.split()[::-1] for line in sums.read_text().splitlines() if line.strip())
    got = hashlib.sha256(p.read_bytes()).hexdigest()
    if want.get(p.name) != got:
        raise InputError(p, f"checksum mismatch (expected {want.get(p.name)}, got {got})")
    return p


def load_model(weights: str | Path, device: str = "cpu", mano_root=None, config: str | None = None,
               conventions: str | None = None):
    """Model in eval mode from a ``model.pt`` / ``last.pt`` file (or ``"bundled"``), or from a
    release checkpoint (``config`` names its configuration; conventions ``release``).

    ``conventions`` (``ours`` | ``release``) overrides the weights' own.
    """
    from hogsdf import release
    from hogsdf.train import build_model, mano_fingerprint

    path = resolve_weights(weights)
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except (OSError, RuntimeError, EOFError) as exc:
        raise InputError(path, f"not a gSDF weights file ({str(exc).splitlines()[0]})") from exc
    if release.is_release_checkpoint(state):
        if config is None:
            raise HoprepError(f"{path}: a release checkpoint carries no configuration; pass --config "
                              "(paper-obman or paper-dexycb)")
        model = build_model(release.release_config(get_config(config)), mano_root)
        release.load_into(model, state["network"], path)
    else:
        try:
            cfg = GsdfConfig.from_dict(state["config"])
        except (KeyError, TypeError) as exc:
            raise InputError(path, f"not a gSDF weights file ({exc})") from exc
        if config is not None and config != cfg.name:
            raise HoprepError(f"{path}: the weights are of the config {cfg.name!r}, not {config!r} "
                              "(--config is for release checkpoints)")
        model = build_model(cfg, mano_root)
        if state.get("mano") != mano_fingerprint(model.mano):
            raise HoprepError(f"{path}: weights were trained with another MANO model than the one loaded "
                              "(pass the same --mano-root as in training)")
        model.load_state_dict(state["model"])
    if conventions is not None:
        model.cfg = GsdfConfig.from_dict({**model.cfg.to_dict(), "conventions": conventions})
    return model.to(device).eval()


def grid_points(resolution: int, lo=-1.0, step: float | None = None) -> np.ndarray:
    """(R^3, 3) float32 network-frame grid, x slowest (C order): ``lo + i * step`` per axis
    (default: [-1, 1]^3, step 2 / (R - 1)); ``lo`` a scalar or one value per axis."""
    step = 2.0 / (resolution - 1) if step is None else step
    i = np.arange(resolution, dtype=np.float64) * step
    lo = np.broadcast_to(np.asarray(lo, np.float64), (3,))
    axes = [(lo[a] + i).astype(np.float32) for a in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def largest_component(mesh: trimesh.Trimesh, conventions: str = "ours") -> trimesh.Trimesh:
    """The connected component of largest area (the release keeps only that one).

    ``ours``: of all components. ``release`` (``recon.py`` ``convert_sdf_samples_to_ply``,
    ``trimesh.graph.split`` with its default ``only_watertight=True``): of the watertight
    components, and the whole mesh unless there are two or more of them.
    """
    parts = trimesh.graph.split(mesh, only_watertight=conventions == "release")
    return max(parts, key=lambda m: m.area) if len(parts) > 1 else mesh


def surface(volume: np.ndarray, origin_m: np.ndarray, recon_scale: float, lo=-1.0,
            step: float | None = None, keep_largest: bool = False,
            conventions: str = "ours") -> trimesh.Trimesh | None:
    """Zero level set of a network-frame SDF volume (R, R, R), negative inside -> camera mesh.

    The volume's samples sit at :func:`grid_points` ``(R, lo, step)``. Faces are oriented with
    normals pointing outside (towards positive SDF). ``None`` when the volume has no sign
    change. ``keep_largest``: only the largest connected component (by area;
    :func:`largest_component` under ``conventions``).
    """
    if not (volume.min() < 0 < volume.max()):
        return None
    r = volume.shape[0]
    step = 2.0 / (r - 1) if step is None else step
    # scikit-image's default "descent" orients faces outwards for values that grow outwards
    # (negative inside); checked by the tests with the signed volume of a sphere.
    verts, faces, _, _ = measure.marching_cubes(volume, 0.0, spacing=(step,) * 3, gradient_direction="descent")
    verts = (verts + np.broadcast_to(np.asarray(lo, np.float64), (3,))) * (2.0 / recon_scale) \
        + np.asarray(origin_m, np.float64)
    mesh = trimesh.Trimesh(verts, faces, process=False)
    return largest_component(mesh, conventions) if keep_largest else mesh


def refined_box(volumes: list[np.ndarray], resolution: int,
                conventions: str = "ours") -> tuple[np.ndarray, float] | None:
    """The release's second pass: the cube over the voxels that are negative in any of
    ``volumes`` (first pass over [-1, 1]^3), 2 voxels of margin each side, sampled again at
    ``resolution``. Returns ``(lo (3,), step)``.

    A volume without a negative voxel: ``ours`` leaves it out (None when no volume has one);
    ``release`` (``recon.py`` ``get_higher_res_cube``) counts it as the voxel index (0, 0, 0),
    so the box stretches to the grid's corner.
    """
    found = [np.argwhere(v < 0) for v in volumes]
    if conventions == "release":
        found = [f if len(f) else np.zeros((1, 3), np.int64) for f in found]
    idx = np.concatenate(found)
    if not len(idx):
        return None
    step = 2.0 / (resolution - 1)
    lo_i, hi_i = idx.min(0), idx.max(0)
    size = (float((hi_i - lo_i).max()) + 4) * step
    return (lo_i - 2) * step - 1.0, size / (resolution - 1)


def _sdf_volumes(model, state, origin, pts: np.ndarray, resolution: int, device) -> tuple:
    hand, obj = [], []
    for chunk in torch.split(torch.from_numpy(pts).to(device), model.cfg.point_chunk):
        out = model.decode(state, origin, chunk[None])
        hand.append(out["hand_sdf"][0].cpu())
        obj.append(out["obj_sdf"][0].cpu())
    shape = (resolution,) * 3
    return torch.cat(hand).numpy().reshape(shape), torch.cat(obj).numpy().reshape(shape)


@torch.no_grad()
def reconstruct_one(model, item: dict, resolution: int, device: str = "cpu",
                    recon_center: str = "predicted") -> dict:
    """Predict joints, centre and both meshes for one dataset item (batch of one).

    One grid over the network-frame cube [-1, 1]^3 around ``recon_center`` (``predicted``:
    the predicted wrist; ``gt-wrist``: the item's ground-truth wrist, as the release); with
    ``cfg.recon_refine`` a second grid of the same resolution over the box of negative voxels
    (:func:`refined_box`).
    """
    if recon_center not in RECON_CENTERS:
        raise ValueError(f"recon_center must be one of {RECON_CENTERS}, not {recon_center!r}")
    cfg = model.cfg
    batch = {k: (v[None].to(device) if torch.is_tensor(v) else v) for k, v in item.items()}
    state = model.encode(batch["image"], batch["k"], batch["root_depth"])
    origin = batch["wrist"] if recon_center == "gt-wrist" else state["joints"][:, 0]
    lo, step = -1.0, None
    hand, obj = _sdf_volumes(model, state, origin, grid_points(resolution), resolution, device)
    box = refined_box([hand, obj], resolution, cfg.conventions) if cfg.recon_refine else None
    if box is not None:
        lo, step = box
        hand, obj = _sdf_volumes(model, state, origin, grid_points(resolution, lo, step), resolution, device)
    o = origin[0].cpu().numpy().astype(np.float64)
    mesh = lambda v: surface(v, o, cfg.recon_scale, lo, step, cfg.keep_largest, cfg.conventions)  # noqa: E731
    return {"joints": state["joints"][0].cpu().numpy().astype(np.float64),
            "center": state["center"][0].cpu().numpy().astype(np.float64),
            "hand_mesh": mesh(hand), "obj_mesh": mesh(obj)}


def write_prediction(out: Path, id: str, pred: dict) -> list[str]:
    """Write one sample's files; return the problems (empty surfaces) found."""
    problems = []
    write_json_atomic(out / "hand_pose" / f"{id}.json", {"joints": pred["joints"].tolist()})
    write_json_atomic(out / "obj_pose" / f"{id}.json", {"center": pred["center"].tolist()})
    for part in ("hand", "obj"):
        mesh = pred[f"{part}_mesh"]
        if mesh is None:
            problems.append(f"no {part} surface (the predicted SDF has no zero crossing)")
            continue
        write_bytes_atomic(out / "sdf_mesh" / f"{id}_{part}.ply", mesh.export(file_type="ply"))
    return problems


def test_time_ground_truth(recon_center: str) -> list[str]:
    """What ground truth a prediction run reads at test time (``prediction.json``)."""
    used = ["wrist depth (the root depth of the 2.5-D joint and centre heatmaps)"]
    if recon_center == "gt-wrist":
        used.append("wrist position (centre of the reconstruction grid and of the pixel alignment)")
    return used


def predict(weights, data, out, split: str = "test", device: str = "cpu", annotations=None,
            resolution: int | None = None, mano_root=None, limit: int | None = None, images=None,
            progress: bool = True, config: str | None = None, conventions: str | None = None,
            recon_center: str | None = None) -> dict:
    """Reconstruct every annotated sample of ``split`` into ``out``; return ``{id: failure}``
    (``progress``: show the progress bar).

    ``config`` names the configuration of a release checkpoint; ``conventions`` overrides the
    weights' own; ``recon_center`` (``predicted`` | ``gt-wrist``) defaults to ``gt-wrist``
    under conventions ``release`` (the release's protocol) and ``predicted`` under ``ours``.
    Both are recorded in ``out/prediction.json``.
    """
    model = load_model(weights, device, mano_root, config, conventions)
    center = recon_center or ("gt-wrist" if model.cfg.conventions == "release" else "predicted")
    if center not in RECON_CENTERS:
        raise HoprepError(f"recon_center must be one of {RECON_CENTERS}, not {center!r}")
    res = resolution or model.cfg.mesh_resolution
    ds = GsdfDataset(data, find_file(Path(data), split, "json", annotations), model.cfg, store=None,
                     images=images, split=split)
    out = Path(out)
    write_json_atomic(out / "prediction.json", {
        "tool": "hogsdf", "config": model.cfg.name, "conventions": model.cfg.conventions,
        "recon_center": center, "resolution": res, "ground_truth_at_test": test_time_ground_truth(center),
    }, indent=1)
    failures = dict(ds.skipped)
    ids = ds.ids[:limit] if limit else ds.ids
    for i, id in enumerate(tqdm(ids, desc="gsdf predict", disable=not progress)):
        try:
            problems = write_prediction(out, id, reconstruct_one(model, ds[i], res, device, center))
        except (InputError, ValueError, OSError) as exc:
            problems = [str(exc)]
        if problems:
            failures[id] = "; ".join(problems)
    write_json_atomic(out / "failures.json", failures, indent=1)
    return failures
