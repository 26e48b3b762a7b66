"""``hogsdf train|predict|import-release|describe|baseline``: the bundled gSDF model (needs the
optional extra ``[model]``).

``hoeval gsdf ...`` is an alias of the same commands (``cli/hoeval_commands/gsdf.py``).
"""

from __future__ import annotations

import argparse
from typing import Sequence

import hoprep
from cli import _common
from cli._common import add_mano_root, add_out, add_workers, field_default
from hogsdf import INSTALL_HINT
from hogsdf.config import CONFIGS, CONVENTIONS, GsdfConfig

CONFIG_NAMES = sorted(CONFIGS)
#: The configuration of ``train`` / ``describe`` when none is named; the help texts of the
#: options that override one of its fields show its value.
DEFAULT_CONFIG = CONFIGS[field_default(GsdfConfig, "name")]()

HELP = f"train the bundled gSDF model or reconstruct meshes with it (needs torch: {INSTALL_HINT})"
RECON_CENTERS = ("predicted", "gt-wrist")   # hogsdf.reconstruct.RECON_CENTERS (no torch here)
# Description paragraphs of the subcommands (``--help``); docs/gsdf.md has the details.
DESCRIPTIONS = {
    "train": "Train gSDF on a `hoprep build-sdf-samples` output (sample store, annotations, images) "
             "into a run directory: config.json, log.jsonl, checkpoints/last.pt, failures.json and, at "
             "the end, model.pt. --stage pose then --stage sdf --pose-weights is the release's two-stage "
             "recipe (with paper-*, --stage pose is the release's pose_kpt recipe); --stage joint trains "
             "everything at once. --conventions release trains with the release's coordinate "
             "conventions. Several GPUs: torchrun --nproc_per_node N -m cli.hogsdf_main train ... "
             "See docs/gsdf.md.",
    "predict": "Reconstruct the hand and object meshes, joints and object centre of every annotated "
               "sample of a split into a prediction directory that `hoeval score` reads "
               "(sdf_mesh/, hand_pose/, obj_pose/, failures.json, prediction.json). --weights takes a "
               "model.pt, 'bundled', or a release checkpoint (.pth.tar, with --config). "
               "--recon-center says where the reconstruction grid is centred: the predicted wrist, or "
               "the ground-truth wrist as the release does (recorded in prediction.json; the "
               "leaderboard marks runs that used ground truth at test time). See docs/gsdf.md.",
    "import-release": "Convert a checkpoint of the authors' gSDF release (a torch.save dict whose "
                      "'network' entry is the DDP model's state dict) into a model.pt of a paper-* "
                      "configuration with the release's conventions. Strict: every tensor is used and "
                      "every shape checked; the first key that does not fit is named. No release "
                      "code is needed. See docs/gsdf.md.",
    "describe": "Print a configuration's parameter counts per part, in all, and trainable in each "
                "training stage (the network is built with random weights; nothing is read).",
    "baseline": "Write SDF-free baseline predictions at a gSDF run's own joints and object centres: "
                "the MANO template posed by inverse kinematics (ik) or the mean training hand "
                "(mean), and a sphere of the mean training object radius. See docs/validation.md.",
}


def _configured(what: str, field: str, show=None) -> str:
    """Help text of an option that overrides a config field: its value in the default config."""
    value = getattr(DEFAULT_CONFIG, field)
    return f"{what} (default: the config's; {DEFAULT_CONFIG.name}: {show(value) if show else value})"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="gsdf_command", metavar="ACTION", required=True)
    t = sub.add_parser("train", help="train on a build-sdf-samples output", description=DESCRIPTIONS["train"])
    t.add_argument("--data", required=True, help="build-sdf-samples output directory (HDF5 store, "
                   "annotations json, images)")
    t.add_argument("--config", default=DEFAULT_CONFIG.name, choices=CONFIG_NAMES,
                   help="model/training configuration; paper-obman / paper-dexycb are the release's "
                        f"recipe, paper = paper-obman (default: {DEFAULT_CONFIG.name})")
    add_out(t, "run directory for checkpoints and logs")
    t.add_argument("--epochs", type=int, default=None, help=_configured("number of epochs", "epochs"))
    t.add_argument("--pose-warmup", type=float, default=None,
                   help=_configured("fraction of the epochs at the start that train the joint and "
                                    "centre heads only, no SDF losses", "pose_warmup"))
    t.add_argument("--rot-aug-deg", type=float, default=None,
                   help=_configured("in-plane rotation augmentation range +-, degrees", "rot_aug_deg"))
    t.add_argument("--pose-map", default=None, choices=["s32", "s8"],
                   help=_configured("backbone map feeding the joint and centre heads", "pose_map"))
    t.add_argument("--lr", type=float, default=None, help=_configured("Adam learning rate", "lr"))
    t.add_argument("--hand-feature", default=None, choices=["none", "wrist", "kine"],
                   help=_configured("hand kinematic feature (gSDF Table 1: point only, wrist frame, "
                                    "all 16 joint frames; wrist = the release's hkine6 in paper-*)",
                                    "hand_feature"))
    t.add_argument("--obj-feature", default=None, choices=["none", "center", "center_joints", "kine"],
                   help=_configured("object kinematic feature (gSDF Table 2; center = the release's "
                                    "okine6 in paper-*)", "obj_feature"))
    t.add_argument("--visual-features", default=None, choices=["global", "local"],
                   help=_configured("visual features fed to the decoders (gSDF Table 3)",
                                    "local_features", lambda local: "local" if local else "global"))
    t.add_argument("--batch-size", type=int, default=None,
                   help=_configured("pairs per batch", "batch_size"))
    t.add_argument("--recon-scale", type=float, default=None,
                   help=_configured("network frame = (x - wrist) * recon_scale / 2, x in metres; "
                                    "paper-obman 7.0, paper-dexycb 6.2", "recon_scale"))
    t.add_argument("--seed", type=int, default=None, help=_configured("run seed", "seed"))
    t.add_argument("--conventions", default=None, choices=list(CONVENTIONS),
                   help=_configured("coordinate conventions: ours, or the release's (heatmap cell "
                                    "corners, align_corners sampling, 5-bone Kabsch, wrist frame at the "
                                    "network origin; docs/gsdf.md)", "conventions"))
    t.add_argument("--max-steps", type=int, default=None, help="stop after this many steps (default: none)")
    add_workers(t, 0, "data loader processes; 0 loads in this process")
    t.add_argument("--stage", default="joint", choices=["joint", "pose", "sdf"],
                   help="joint: everything together; pose: the pose network alone (paper-*: the "
                        "release's pose recipe, 100 epochs); sdf: the rest, with the pose network of "
                        "--pose-weights loaded and frozen (default: joint)")
    t.add_argument("--pose-weights", default=None,
                   help="model.pt of a --stage pose run, or a release checkpoint, for --stage sdf "
                        "(default: none)")
    t.add_argument("--backbone-weights", default=None,
                   help="local ResNet-18 state dict in torchvision's key layout initialising the "
                        "backbones that train (nothing is downloaded) (default: none, from scratch)")
    t.add_argument("--init-weights", default=None,
                   help="gSDF weights initialising every part they have, e.g. a single-frame model "
                        "for a paper-dexycb-video* run (default: none)")
    t.add_argument("--amp", action="store_true", help="float16 mixed precision with loss scaling, CUDA only (default: off)")
    _common_io(t, split="train")
    t.add_argument("--store", default=None, help="HDF5 sample store (default: found under --data by split)")
    t.add_argument("--resume", action="store_true", help="continue from OUT/checkpoints/last.pt (default: off)")
    t.add_argument("--cache-samples", action="store_true",
                   help="keep each pair's samples in memory after the first epoch, ~0.8 MB per pair "
                        "(default: off, read from the store every time)")
    p = sub.add_parser("predict", help="reconstruct meshes and poses into a predictions directory",
                       description=DESCRIPTIONS["predict"])
    p.add_argument("--weights", default="bundled",
                   help="model.pt / last.pt path, 'bundled', or a release checkpoint with --config "
                        "(default: bundled)")
    p.add_argument("--config", default=None, choices=CONFIG_NAMES,
                   help="configuration of a release checkpoint (default: none, the weights' own)")
    p.add_argument("--conventions", default=None, choices=list(CONVENTIONS),
                   help="coordinate conventions (default: the weights' own; release for a release "
                        "checkpoint)")
    p.add_argument("--recon-center", default=None, choices=list(RECON_CENTERS),
                   help="centre of the reconstruction grid and pixel alignment: the predicted wrist, or "
                        "the ground-truth wrist as the release (uses ground truth at test time) "
                        "(default: gt-wrist under --conventions release, else predicted)")
    p.add_argument("--data", required=True, help="directory with the split's annotations json and images")
    add_out(p, "predictions directory (PRED_DIR)")
    p.add_argument("--resolution", type=int, default=None,
                   help=_configured("SDF grid points per axis over +-2/recon_scale m", "mesh_resolution"))
    p.add_argument("--limit", type=int, default=None, help="reconstruct only the first N ids (default: all)")
    _common_io(p, split="test")
    r = sub.add_parser("import-release", help="convert a release checkpoint into a model.pt",
                       description=DESCRIPTIONS["import-release"])
    r.add_argument("checkpoint", help="the release's checkpoint file, e.g. snapshot_1600.pth.tar (required)")
    r.add_argument("--config", required=True, choices=[n for n in CONFIG_NAMES if n.startswith("paper")
                                                        and "video" not in n],
                   help="the configuration the checkpoint was trained with")
    add_out(r, "model.pt to write")
    add_mano_root(r)
    d = sub.add_parser("describe", help="print a configuration's parameter count per part and per stage",
                       description=DESCRIPTIONS["describe"])
    d.add_argument("--config", default=DEFAULT_CONFIG.name, choices=CONFIG_NAMES,
                   help=f"configuration (default: {DEFAULT_CONFIG.name})")
    add_mano_root(d)
    b = sub.add_parser("baseline", help="write a template-hand / mean-sphere baseline from a prediction directory",
                       description=DESCRIPTIONS["baseline"])
    b.add_argument("--pred", required=True, help="gSDF prediction directory whose joints and centres are "
                   "re-used")
    b.add_argument("--train-gt", required=True, help="export-gt of the training split (mean hand, mean "
                   "object radius)")
    b.add_argument("--hand", default="ik", choices=["ik", "mean"],
                   help="ik: MANO template posed by IK at the predicted joints; mean: mean training hand "
                        "at the predicted wrist (default: ik)")
    add_out(b, "baseline prediction directory")
    add_mano_root(b)


def _common_io(p: argparse.ArgumentParser, split: str) -> None:
    p.add_argument("--split", default=split, help=f"split name used to find the files (default: {split})")
    p.add_argument("--annotations", default=None, help="annotations json (default: found under --data by split)")
    p.add_argument("--images", default=None,
                   help="directory holding the images when they are not under --data, e.g. the ObMan "
                        "root (default: none, images under --data)")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"], help="torch device (default: cpu)")
    p.add_argument("--threads", type=int, default=None,
                   help="CPU threads for torch (default: torch's choice; 1 is fastest on a busy machine)")
    add_mano_root(p)


def run(args: argparse.Namespace) -> int:
    from hogsdf import setup_torch

    if args.gsdf_command == "baseline":
        from hogsdf.baselines import write_baseline

        n = write_baseline(args.pred, args.out, args.train_gt, hand=args.hand, mano_root=args.mano_root)
        print(f"baseline ({args.hand} hand, mean sphere): {n} samples in {args.out}")
        return 0
    if args.gsdf_command == "describe":
        from hogsdf.config import get_config
        from hogsdf.train import describe

        print(describe(get_config(args.config), mano_root=args.mano_root))
        return 0
    if args.gsdf_command == "import-release":
        from hogsdf.config import get_config
        from hogsdf.release import import_release

        path = import_release(args.checkpoint, get_config(args.config), args.out, mano_root=args.mano_root)
        print(f"weights: {path} (config {args.config}, conventions release)")
        return 0
    setup_torch(args.device, args.threads)
    if args.gsdf_command == "train":
        from hogsdf.config import get_config
        from hogsdf.train import train

        cfg = get_config(args.config, stage=args.stage, conventions=args.conventions, epochs=args.epochs,
                         batch_size=args.batch_size,
                         pose_warmup=args.pose_warmup, rot_aug_deg=args.rot_aug_deg, lr=args.lr,
                         pose_map=args.pose_map, hand_feature=args.hand_feature,
                         obj_feature=args.obj_feature,
                         local_features=None if args.visual_features is None
                         else args.visual_features == "local",
                         recon_scale=args.recon_scale, seed=args.seed)
        path = train(args.data, cfg, args.out, device=args.device, resume=args.resume,
                     annotations=args.annotations, store_path=args.store, split=args.split,
                     mano_root=args.mano_root, max_steps=args.max_steps, workers=args.workers,
                     images=args.images, cache=args.cache_samples, stage=args.stage,
                     pose_weights=args.pose_weights, backbone_weights=args.backbone_weights,
                     init_weights=args.init_weights,
                     amp=args.amp, progress=not args.no_progress)
        print(f"weights: {path}")
        return 0
    from hogsdf.reconstruct import predict

    failures = predict(args.weights, args.data, args.out, split=args.split, device=args.device,
                       annotations=args.annotations, resolution=args.resolution,
                       mano_root=args.mano_root, limit=args.limit, images=args.images,
                       progress=not args.no_progress, config=args.config, conventions=args.conventions,
                       recon_center=args.recon_center)
    print(f"predictions: {args.out} ({len(failures)} failures, see failures.json)")
    return 0


def _run_named(args: argparse.Namespace) -> int:
    args.command = args.gsdf_command  # error lines read "hogsdf train: error: ..."
    return run(args)


def build_parser() -> argparse.ArgumentParser:
    """The ``hogsdf`` argument parser (also used to check the command lines of the docs)."""
    parser = argparse.ArgumentParser(prog="hogsdf", description=HELP)
    parser.add_argument("--version", action="version", version=f"%(prog)s {hoprep.__version__}")
    parser.add_argument("--debug", action="store_true", help=_common.DEBUG_HELP)
    add_arguments(parser)
    _common.finish_parsers(parser)
    parser.set_defaults(_run=_run_named)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    return _common.run_cli(build_parser(), argv)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
