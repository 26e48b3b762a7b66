"""The synthetic benchmark in the exact DexYCB layout (docs/datasets-format.md#dexycb).

``generate(out_dir, ...)`` writes::

    DIR/<subject>/<YYYYMMDD_HHMMSS>/meta.yml, pose.npz        (meta.yml + ``synth_mano``)
    DIR/<subject>/<sequence>/<serial>/color_%06d.jpg          640 x 480
    DIR/<subject>/<sequence>/<serial>/labels_%06d.npz         seg, pose_y, pose_m, joint_3d, joint_2d
    DIR/<subject>/<sequence>/<serial>/aligned_depth_to_color_%06d.png   uint16 mm (depth=True)
    DIR/calibration/intrinsics/<serial>_640x480.yml
    DIR/calibration/extrinsics_<name>/extrinsics.yml
    DIR/calibration/mano_<name>/mano.yml
    DIR/models/<ycb name>/textured_simple.obj
    DIR/synth_info.json, DIR/preview.png (preview=True)

Subjects and serials are the first N real names; every sequence is a short video of one
hand grasping one of its two objects (:mod:`hoprep.synth.motion`). Sequences with
``(5 * subject + sequence) % 6 == 5`` use the left hand. Labels are in each camera's OpenCV
frame (metres, no flip); ``pose.npz`` is in the master camera's frame (the first serial).
Extrinsics map each camera's frame to the master camera's; ``apriltag`` is the table frame in
the master camera's frame.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from hoprep.errors import HoprepError
from hoprep.geometry import RayScene
from hoprep.io import write_bytes_atomic, write_json_atomic, write_npz_atomic
from hoprep.mano import load_mano, resolve_mano_root
from hoprep.mano.provenance import PROVENANCE_KEY, model_identity
from hoprep.runner import Outcome, run_tasks
from hoprep.seeding import rng_for
from hoprep.synth import render as R
from hoprep.synth.camera import intrinsics, look_at
from hoprep.synth.files import write_obj, write_yaml
from hoprep.synth.grasp import GraspOptions, mano_layer, palm_frame, palm_sign, pca_from_full
from hoprep.synth.motion import grasp_on_table, hand_frames, hand_track, resting_pose
from hoprep.synth.scene import make_grasp
from hoprep.synth.ycb import YCB_CLASSES, spherical_uv, vertex_normals, ycb_description, ycb_mesh

__all__ = ["SUBJECTS", "SERIALS", "WIDTH", "HEIGHT", "HAND_LABEL", "sequence_names",
           "is_left", "camera_rig", "generate"]

SUBJECTS = ("20200709-subject-01", "20200813-subject-02", "20200820-subject-03",
            "20200903-subject-04", "20200908-subject-05", "20200918-subject-06",
            "20200928-subject-07", "20201002-subject-08", "20201015-subject-09",
            "20201022-subject-10")
SERIALS = ("836212060125", "839512060362", "840412060917", "841412060263", "932122060857",
           "932122060861", "932122061900", "932122062010")
WIDTH, HEIGHT = 640, 480
HAND_LABEL = 255
_LOOK_AT = np.array([0.0, 0.0, 0.08])   # world point the cameras aim at (m)


def sequence_names(seed: int, subject: int, num_sequences: int) -> list[str]:
    """Sorted ``YYYYMMDD_HHMMSS`` names: the subject's date, 14:00:00 plus 1.5-3 min steps."""
    rng = rng_for(seed, f"synth/dexycb/{subject}/times")
    seconds = 14 * 3600 + np.cumsum(rng.integers(90, 180, size=num_sequences))
    date = SUBJECTS[subject][:8]
    return [f"{date}_{s // 3600:02d}{s % 3600 // 60:02d}{s % 60:02d}" for s in seconds]


def is_left(subject: int, sequence: int) -> bool:
    """Whether a sequence shows a left hand (a few, none at sequence index 4 of a subject)."""
    return (5 * subject + sequence) % 6 == 5


def _calib_names(subject: int) -> tuple[str, str]:
    """(extrinsics name, MANO calibration stem) of a subject; the side is appended to the latter."""
    date = SUBJECTS[subject][:8]
    return f"{date}_135500", f"{date}_135000_subject-{subject + 1:02d}"


def camera_rig(seed: int, subject: int, num_serials: int) -> dict[str, dict]:
    """Per serial: ``K`` (3, 3) and ``cam_to_world`` (4, 4), cameras on a ring around the table."""
    rig = {}
    for c, serial in enumerate(SERIALS[:num_serials]):
        rng_k = rng_for(seed, f"synth/dexycb/intrinsics/{serial}")
        K = intrinsics(613.0 + rng_k.uniform(-8, 8), 612.0 + rng_k.uniform(-8, 8),
                       313.0 + rng_k.uniform(-6, 6), 245.0 + rng_k.uniform(-6, 6))
        rng = rng_for(seed, f"synth/dexycb/extrinsics/{subject}/{serial}")
        azim = 2 * np.pi * c / 8 + rng.uniform(-0.2, 0.2)
        elev, dist = rng.uniform(0.6, 0.95), rng.uniform(0.7, 0.9)
        eye = _LOOK_AT + dist * np.array([np.cos(elev) * np.cos(azim),
                                          np.cos(elev) * np.sin(azim), np.sin(elev)])
        rig[serial] = {"K": K, "cam_to_world": look_at(eye, _LOOK_AT, [0.0, 0.0, 1.0])}
    return rig


@dataclass(frozen=True)
class _Config:
    out_dir: str
    seed: int
    mano_root: str
    num_subjects: int
    num_sequences: int
    num_serials: int
    num_frames: int
    depth: bool
    opts: GraspOptions = field(default_factory=GraspOptions)


def _betas(seed: int, subject: int) -> np.ndarray:
    return rng_for(seed, f"synth/dexycb/{subject}/betas").normal(0.0, 0.8, 10)


def _inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def write_static(cfg: _Config) -> None:
    """Calibration files (intrinsics, extrinsics, MANO betas) and the 21 object models."""
    cal = Path(cfg.out_dir) / "calibration"
    for subject in range(cfg.num_subjects):
        rig = camera_rig(cfg.seed, subject, cfg.num_serials)
        master = SERIALS[0]
        to_master = _inv(rig[master]["cam_to_world"])
        extr = {s: [float(v) for v in (to_master @ r["cam_to_world"])[:3].ravel()]
                for s, r in rig.items()}
        extr["apriltag"] = [float(v) for v in to_master[:3].ravel()]
        extr_name, mano_stem = _calib_names(subject)
        write_yaml(cal / f"extrinsics_{extr_name}" / "extrinsics.yml",
                   {"extrinsics": extr, "master": master})
        for side in ("right", "left"):
            write_yaml(cal / f"mano_{mano_stem}_{side}" / "mano.yml",
                       {"betas": [float(b) for b in _betas(cfg.seed, subject)]})
    for serial, r in camera_rig(cfg.seed, 0, cfg.num_serials).items():
        K = r["K"]
        intr = {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "ppx": float(K[0, 2]),
                "ppy": float(K[1, 2])}
        write_yaml(cal / "intrinsics" / f"{serial}_{WIDTH}x{HEIGHT}.yml",
                   {"color": intr, "depth": intr})
    for cid, name in enumerate(YCB_CLASSES, start=1):
        v, f = ycb_mesh(cid)
        write_obj(Path(cfg.out_dir) / "models" / name / "textured_simple.obj", v, f,
                  normals=vertex_normals(v, f), uvs=spherical_uv(v))


class SequenceTask:
    """Builds and writes one sequence, id ``"<subject index>-<sequence index>"``."""

    def __init__(self, cfg: _Config):
        self.cfg = cfg

    def _dir(self, id: str) -> Path:
        s, q = (int(x) for x in id.split("-"))
        name = sequence_names(self.cfg.seed, s, self.cfg.num_sequences)[q]
        return Path(self.cfg.out_dir) / SUBJECTS[s] / name

    def outputs(self, id: str) -> list[Path]:
        d = self._dir(id)
        out = [d / "meta.yml", d / "pose.npz"]
        for serial in SERIALS[:self.cfg.num_serials]:
            for f in range(self.cfg.num_frames):
                out += [d / serial / f"color_{f:06d}.jpg", d / serial / f"labels_{f:06d}.npz"]
                if self.cfg.depth:
                    out.append(d / serial / f"aligned_depth_to_color_{f:06d}.png")
        return out

    def __call__(self, id: str) -> Outcome:
        s, q = (int(x) for x in id.split("-"))
        write_sequence(self.cfg, s, q, self._dir(id))
        return Outcome(id=id)


def _scene(cfg: _Config, s: int, rng: np.random.Generator, side: str):
    """Objects, grasp and motion of one sequence in the world frame."""
    root = Path(cfg.mano_root)
    grasped = int(rng.integers(1, len(YCB_CLASSES) + 1))
    other = int(rng.choice([c for c in range(1, len(YCB_CLASSES) + 1) if c != grasped]))
    ycb_ids = [grasped, other] if rng.random() < 0.5 else [other, grasped]
    betas = _betas(cfg.seed, s)
    verts, _ = ycb_mesh(grasped)
    grasp = make_grasp(rng, ycb_description(grasped), verts, root, side, cfg.opts, betas)
    _, normal = palm_frame(grasp.joints, palm_sign(root, side))
    to_world = grasp_on_table(rng, grasp, normal, verts)
    motion = hand_track(rng, grasp, to_world, cfg.num_frames)
    obj_pose = {grasped: to_world @ _pose(grasp.obj_rot, grasp.obj_trans)}
    # The other object rests on the table clear of the grasped one (and of the hand above it).
    g_xy = obj_pose[grasped][:2, 3]
    ov, _ = ycb_mesh(other)
    reach = np.linalg.norm(verts, axis=1).max() + np.linalg.norm(ov[:, :2], axis=1).max() + 0.12
    ang = rng.uniform(0, 2 * np.pi)
    obj_pose[other] = resting_pose(rng, ov, g_xy + reach * np.array([np.cos(ang), np.sin(ang)]))
    return ycb_ids, grasped, betas, motion, obj_pose


def _pose(rot, trans) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rot, trans
    return T


def write_sequence(cfg: _Config, s: int, q: int, seq_dir: Path) -> None:
    """Simulate, render and write one sequence (module docstring)."""
    rng = rng_for(cfg.seed, f"synth/dexycb/{s}/{q}")
    side = "left" if is_left(s, q) else "right"
    ycb_ids, grasped, betas, motion, obj_pose = _scene(cfg, s, rng, side)
    model, layer = mano_layer(Path(cfg.mano_root), side)
    hand_v, hand_j, j0 = hand_frames(motion, model, layer, betas)
    F = cfg.num_frames
    obj_world = np.stack([np.stack([obj_pose[c].copy() for c in ycb_ids]) for _ in range(F)])
    k = ycb_ids.index(grasped)
    obj_world[:, k, :3, 3] += motion.obj_lift
    rig = camera_rig(cfg.seed, s, cfg.num_serials)
    colours = [R.part_face_colours(rng_for(cfg.seed, f"synth/dexycb/colour/{c}"),
                                   np.zeros(len(ycb_mesh(c)[1]), int), 1) for c in ycb_ids]
    colours.append(R.hand_face_colours(rng_for(cfg.seed, f"synth/dexycb/{s}/skin"),
                                       np.zeros(len(model.faces_closed), int)))
    light = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.9, -0.3), -1.0])
    # The objects only move once lifted: one object scene (shared by all cameras) per object
    # state, cast once per camera and state; the hand is cast alone every frame and merged.
    states, obj_scenes = [], {}
    for f in range(F):
        key = float(motion.obj_lift[f, 2])
        if key not in obj_scenes:
            meshes = [(ycb_mesh(c)[0] @ T[:3, :3].T + T[:3, 3], ycb_mesh(c)[1])
                      for c, T in zip(ycb_ids, obj_world[f])]
            obj_scenes[key] = (meshes, RayScene(meshes))
        states.append(key)
    labels = np.array(list(ycb_ids) + [HAND_LABEL], np.uint8)
    master = None
    for serial, cam in rig.items():
        w2c, c2w, K = _inv(cam["cam_to_world"]), cam["cam_to_world"], cam["K"]
        bg = _background(cfg.seed, serial)
        pose_m = np.zeros((F, 1, 51), np.float32)
        obj_hits = {key: R.cast(m, K, WIDTH, HEIGHT, c2w, sc) for key, (m, sc) in obj_scenes.items()}
        for f in range(F):
            rot_c = Rotation.from_matrix(w2c[:3, :3] @ motion.rot[f]).as_rotvec()
            trans_c = w2c[:3, :3] @ motion.wrist[f] + w2c[:3, 3] - j0
            pose_m[f, 0] = np.concatenate(
                [rot_c, pca_from_full(model, motion.finger[f], flat_hand_mean=False), trans_c])
            hand = (hand_v[f], model.faces_closed)
            hits = R.composite(obj_hits[states[f]], R.cast([hand], K, WIDTH, HEIGHT, c2w), len(ycb_ids))
            meshes = obj_scenes[states[f]][0] + [hand]
            rgb = R.shade(hits, meshes, colours, K, light, bg, cam_to_world=c2w)
            seg = np.where(hits.mesh_id >= 0, labels[np.maximum(hits.mesh_id, 0)], 0)
            _write_frame(cfg, seq_dir / serial, f, K, rgb, seg.astype(np.uint8), hits.depth,
                         w2c[None] @ obj_world[f], hand_j[f] @ w2c[:3, :3].T + w2c[:3, 3], pose_m[f])
        if master is None:
            master = (pose_m, w2c[None, None] @ obj_world)
    _write_sequence_meta(cfg, s, seq_dir, side, ycb_ids, grasped, *master)


@lru_cache(maxsize=8)
def _background(seed: int, serial: str) -> np.ndarray:
    """The room behind the table as seen by one camera: the same in every sequence."""
    bg = R.noise_background(rng_for(seed, f"synth/dexycb/background/{serial}"), WIDTH, HEIGHT)
    bg.setflags(write=False)
    return bg


def _write_frame(cfg: _Config, cam_dir: Path, f: int, K: np.ndarray, rgb: np.ndarray,
                 seg: np.ndarray, depth: np.ndarray, obj_cam: np.ndarray, joints_c: np.ndarray,
                 pose_m: np.ndarray) -> None:
    """Write frame ``f`` of one camera: colour, labels and (optionally) depth."""
    uvw = joints_c @ K.T
    write_bytes_atomic(cam_dir / f"color_{f:06d}.jpg", R.encode_jpg(rgb))
    write_npz_atomic(cam_dir / f"labels_{f:06d}.npz", compressed=True, seg=seg,
                     pose_y=obj_cam[:, :3, :].astype(np.float32), pose_m=pose_m,
                     joint_3d=joints_c[None].astype(np.float32),
                     joint_2d=(uvw[:, :2] / uvw[:, 2:3])[None].astype(np.float32))
    if cfg.depth:
        depth_mm = np.round(depth * 1000.0).astype(np.uint16)
        write_bytes_atomic(cam_dir / f"aligned_depth_to_color_{f:06d}.png", R.encode_png(depth_mm))


def _write_sequence_meta(cfg, s, seq_dir, side, ycb_ids, grasped, pose_m, obj_master) -> None:
    extr_name, mano_stem = _calib_names(s)
    write_yaml(seq_dir / "meta.yml", {
        "serials": list(SERIALS[:cfg.num_serials]), "num_frames": int(cfg.num_frames),
        "extrinsics": extr_name, "ycb_ids": [int(c) for c in ycb_ids],
        "ycb_grasp_ind": int(ycb_ids.index(grasped)), "mano_sides": [side],
        "mano_calib": [f"{mano_stem}_{side}"],
        PROVENANCE_KEY: model_identity(load_mano(Path(cfg.mano_root), side))})
    quat = Rotation.from_matrix(obj_master[..., :3, :3].reshape(-1, 3, 3)).as_quat()
    pose_y = np.concatenate([quat.reshape(obj_master.shape[:2] + (4,)), obj_master[..., :3, 3]], -1)
    write_npz_atomic(seq_dir / "pose.npz", compressed=True, pose_y=pose_y.astype(np.float32),
                     pose_m=pose_m.astype(np.float32))


def generate(out_dir, seed: int = 0, num_subjects: int = 3, num_sequences: int = 5,
             num_serials: int = 2, num_frames: int = 10, workers: int = 1, mano_root=None,
             preview: bool = False, depth: bool = False, options: GraspOptions | None = None,
             progress: bool = True) -> dict:
    """Write a synthetic DexYCB-layout dataset (module docstring).

    Parameters
    ----------
    out_dir : path
    seed : int
        Same seed, same bytes (streams ``rng_for(seed, "synth/dexycb/...")``).
    num_subjects : int (1..10), num_sequences : int (>= 1), num_serials : int (1..8)
    num_frames : int (>= 2)
        Frames per video.
    workers : int
        Processes (one task per sequence; a tqdm bar shows progress).
    mano_root : path or None
        MANO_RIGHT.pkl / MANO_LEFT.pkl; None uses the stand-in.
    preview, depth : bool
        Also write ``preview.png`` / aligned depth PNGs.

    Returns
    -------
    dict
        The content of ``synth_info.json``.
    """
    checks = [(1 <= num_subjects <= len(SUBJECTS), "num_subjects must be in 1..10"),
              (num_sequences >= 1, "num_sequences must be >= 1"),
              (1 <= num_serials <= len(SERIALS), "num_serials must be in 1..8"),
              (num_frames >= 2, "num_frames must be >= 2")]
    for ok, msg in checks:
        if not ok:
            raise HoprepError(msg)
    root = resolve_mano_root(mano_root)
    for side in ("right", "left"):   # a missing or broken model fails here, naming the file
        load_mano(root, side)
    cfg = _Config(str(out_dir), int(seed), str(root), int(num_subjects), int(num_sequences),
                  int(num_serials), int(num_frames), bool(depth), options or GraspOptions())
    write_static(cfg)
    ids = [f"{s}-{q}" for s in range(num_subjects) for q in range(num_sequences)]
    run = run_tasks(SequenceTask(cfg), ids, workers=workers, progress=progress,
                    desc="dexycb sequences")
    info = {"generator": "hoprep synth dexycb", **{k: v for k, v in asdict(cfg).items()
                                                   if k not in ("out_dir", "mano_root")},
            "left_sequences": [i for i in ids if is_left(*map(int, i.split("-")))],
            "failures": run.to_json()["failures"], "written": run.counts["ok"]}
    write_json_atomic(Path(out_dir) / "synth_info.json", info, indent=1)
    if preview:
        from hoprep.synth.preview import dexycb_preview
        dexycb_preview(out_dir, Path(out_dir) / "preview.png")
    return info
