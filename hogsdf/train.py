"""Training loop: stages, checkpoints, resume, a jsonl loss log, skipped-pair records,
pretrained backbones, several processes (``torch.distributed``) and mixed precision.

A run directory holds ``config.json``, ``log.jsonl`` (one line per step: epoch, step, lr and
every loss term), ``checkpoints/last.pt`` (model, optimiser, scheduler, epoch, RNG state,
written atomically after every ``save_every`` epochs), ``failures.json`` (pairs that could
not be read, with the reason) and, at the end, ``model.pt`` (weights and config only).

Stages (the release trains the pose network first, then freezes it): ``pose`` trains the pose
backbone and the joint head alone; ``sdf`` loads them from ``pose_weights``, freezes them and
trains the rest; ``joint`` trains everything together (the ``tiny`` recipe).

Several processes: started by ``torchrun`` (``WORLD_SIZE`` > 1 in the environment), each with
``batch_size`` pairs per step (per GPU, as in the release), a distributed sampler, synchronised
batch norm and gradient averaging (DDP); only rank 0 writes the run directory.
"""

from __future__ import annotations

import hashlib
import json
import os
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler
from tqdm import tqdm

from hoprep.errors import HoprepError, InputError
from hoprep.io import atomic_path, write_json_atomic, write_text_atomic
from hoprep.store import SampleStore
from hogsdf.config import RELEASE_POSE_STAGE, GsdfConfig
from hogsdf.data import GsdfDataset, find_file
from hogsdf.kinematics import TorchMano
from hogsdf.losses import gsdf_loss
from hogsdf.model import GSDFNet
from hogsdf.networks import convert_dist_batchnorm, from_torchvision_resnet18

CHECKPOINT_VERSION = 1
STAGES = ("joint", "pose", "sdf")


def mano_fingerprint(mano: TorchMano) -> str:
    """A short hash of the MANO template the kinematic features were trained with."""
    return hashlib.sha256(mano.v_template.cpu().numpy().astype(np.float32).tobytes()).hexdigest()[:16]


def build_model(cfg: GsdfConfig, mano_root=None) -> GSDFNet:
    from hoprep.mano import mano_model

    return GSDFNet(cfg, TorchMano(mano_model(mano_root, side="right")))


def load_backbone_weights(model: GSDFNet, path: str | Path, parts=("pose_backbone", "shape_backbone")) -> list[str]:
    """Initialise the ResNet-18 backbones named in ``parts`` from a local state dict in
    torchvision's key layout (``conv1.weight``, ``layer1.0.bn1.weight``, ...; ``fc.*``
    ignored). Nothing is downloaded. Returns the names of the backbones loaded."""
    path = Path(path)
    if model.cfg.backbone != "resnet18" or model.cfg.backbone_width != 64:
        raise HoprepError(f"{path}: pretrained backbones need backbone resnet18 of width 64 "
                          f"(config {model.cfg.name!r} has {model.cfg.backbone} width {model.cfg.backbone_width})")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        state = from_torchvision_resnet18(state.get("state_dict", state))
    except (OSError, RuntimeError, KeyError, AttributeError, ValueError) as exc:
        raise InputError(path, f"not a torchvision ResNet-18 state dict ({exc})") from exc
    loaded = []
    for name in parts:
        net = getattr(model, name, None)
        if net is None:
            continue
        try:
            net.load_state_dict(state, strict=True)
        except RuntimeError as exc:
            raise InputError(path, f"does not fit the {name}: {str(exc).splitlines()[0]}") from exc
        loaded.append(name)
    return loaded


def load_pose_weights(model: GSDFNet, path: str | Path) -> None:
    """Load the pose network (pose backbone and joint head) from a ``--stage pose`` run's
    ``model.pt`` / ``last.pt``, or from a release checkpoint of either stage
    (:func:`hogsdf.release.pose_state`), and freeze it (:meth:`GSDFNet.freeze_pose`)."""
    from hogsdf import release

    path = Path(path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
        state = release.pose_state(ckpt["network"], model, path) if release.is_release_checkpoint(ckpt) \
            else ckpt["model"]
    except (OSError, RuntimeError, KeyError, TypeError) as exc:
        raise InputError(path, f"not a gSDF weights file ({exc})") from exc
    for name, part in model.pose_parts().items():
        sub = {k[len(name) + 1:]: v for k, v in state.items() if k.startswith(name + ".")}
        try:
            part.load_state_dict(sub, strict=True)
        except RuntimeError as exc:
            raise InputError(path, f"its {name} does not fit the config {model.cfg.name!r}: "
                                   f"{str(exc).splitlines()[0]}") from exc
    model.freeze_pose()


def pose_depth_range(path: str | Path) -> float:
    """The heatmap depth range (m) the pose network of ``path`` was trained with: a gSDF
    weights file's own, or the release's pose stage's (:data:`RELEASE_POSE_STAGE`)."""
    from hogsdf import release

    path = Path(path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
        if release.is_release_checkpoint(ckpt):
            return RELEASE_POSE_STAGE["pose_depth_range_m"]
        return GsdfConfig.from_dict(ckpt["config"]).pose_depth_m
    except (OSError, RuntimeError, KeyError, TypeError, HoprepError) as exc:
        raise InputError(path, f"not a gSDF weights file ({exc})") from exc


def load_init_weights(model: GSDFNet, path: str | Path) -> list[str]:
    """Initialise every part present in a gSDF weights file (the release starts its video
    model from a trained single-frame model: all parts but the transformer). Returns the parts
    left at their initial values; a tensor of another shape is one error naming the file."""
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)["model"]
        missing, unexpected = model.load_state_dict(state, strict=False)
    except (OSError, RuntimeError, KeyError, TypeError) as exc:
        raise InputError(path, f"does not fit the config {model.cfg.name!r} ({str(exc).splitlines()[0]})") from exc
    if unexpected:
        raise InputError(path, f"has parameters the config {model.cfg.name!r} lacks, e.g. {unexpected[:3]}")
    return sorted({k.split(".")[0] for k in missing})


def stage_trainable(model: GSDFNet, stage: str) -> None:
    """Mark the parameters the stage trains (``pose``: the pose network only; ``sdf``: all but
    the pose network, which :func:`load_pose_weights` froze; ``joint``: all)."""
    if stage == "pose":
        pose = {id(p) for part in model.pose_parts().values() for p in part.parameters()}
        for p in model.parameters():
            p.requires_grad_(id(p) in pose)
    elif stage == "sdf" and not model.pose_frozen:
        model.freeze_pose()


def count_parameters(model: GSDFNet) -> dict:
    """Parameters per part, in all, and trainable in each stage (``pose``, ``sdf``, ``joint``)."""
    parts = {n: sum(p.numel() for p in m.parameters()) for n, m in model.parts().items()}
    pose = sum(parts[n] for n in model.pose_parts())
    total = sum(p.numel() for p in model.parameters())
    return {"parts": parts, "total": total, "trainable": {"pose": pose, "sdf": total - pose, "joint": total}}


def describe(cfg: GsdfConfig, mano_root=None) -> str:
    """A table of the parameter counts of ``cfg``'s network (built with random weights)."""
    c = count_parameters(build_model(cfg, mano_root))
    rows = [f"gSDF config {cfg.name!r}: parameters per part"]
    pose_parts = ("pose_backbone", "hand_head")
    for name, n in c["parts"].items():
        rows.append(f"  {name:<16} {n:>12,}  {'pose network' if name in pose_parts else 'SDF model'}")
    rows.append(f"  {'in all':<16} {c['total']:>12,}")
    for stage in STAGES:
        rows.append(f"  trainable in the {stage} stage: {c['trainable'][stage]:,}")
    return "\n".join(rows)


class _Dist:
    """This process's place in a ``torchrun`` job (world 1 without one)."""

    def __init__(self, device: str):
        import torch.distributed as dist

        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        self.device = f"cuda:{self.local_rank}" if device == "cuda" and self.world > 1 else device
        if self.world > 1 and not dist.is_initialized():
            if device == "cuda":
                torch.cuda.set_device(self.local_rank)
            dist.init_process_group("nccl" if device == "cuda" else "gloo")

    @property
    def main(self) -> bool:
        return self.rank == 0

    def wrap(self, model: GSDFNet, find_unused: bool) -> torch.nn.Module:
        """DDP with synchronised batch norm (torch's SyncBatchNorm on CUDA, DistBatchNorm2d on CPU)."""
        if self.world == 1:
            return model
        from torch.nn.parallel import DistributedDataParallel as DDP

        if self.device.startswith("cuda"):
            model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(model)
            return DDP(model, device_ids=[self.local_rank], find_unused_parameters=find_unused)
        return DDP(convert_dist_batchnorm(model), find_unused_parameters=find_unused)


class ShardedShuffle(Sampler):
    """The epoch's shuffled order, dealt out to the processes: process ``rank`` of ``world``
    gets positions ``rank, rank + world, ...`` (the order padded with its start to a multiple
    of ``world``), so one step of ``world`` processes with ``b`` pairs each sees the same
    pairs as one process with ``world * b``. With one process the order is exactly that of a
    shuffling ``DataLoader`` whose generator is seeded ``seed * 100003 + epoch`` (the loader
    draws one 64-bit base seed from it before the permutation)."""

    def __init__(self, n: int, world: int = 1, rank: int = 0, seed: int = 0):
        self.n, self.world, self.rank, self.seed, self.epoch = n, world, rank, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def order(self) -> list[int]:
        g = torch.Generator().manual_seed(self.seed * 100003 + self.epoch)
        torch.empty((), dtype=torch.int64).random_(generator=g)
        perm = torch.randperm(self.n, generator=g).tolist()
        pad = -len(perm) % self.world
        return perm + perm[:pad]

    def __iter__(self):
        return iter(self.order()[self.rank::self.world])

    def __len__(self) -> int:
        return -(-self.n // self.world)


class _Skipping(torch.utils.data.Dataset):
    """Wraps a dataset: an item that cannot be read becomes a ``{"failed": id, "reason": ...}``
    marker, which :func:`_collate` moves to the batch's ``"failures"`` (works with workers)."""

    def __init__(self, ds: GsdfDataset):
        self.ds = ds

    def __len__(self):
        return len(self.ds)

    def __getitem__(self, i):
        try:
            return self.ds[i]
        except (InputError, ValueError, OSError, KeyError) as exc:
            return {"failed": self.ds.ids[i], "reason": f"{type(exc).__name__}: {exc}"}


def _collate(items):
    failures = {it["failed"]: it["reason"] for it in items if "failed" in it}
    good = [it for it in items if "failed" not in it]
    batch = torch.utils.data.default_collate(good) if good else None
    return batch, failures


def to_device(batch: dict, device) -> dict:
    return {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in batch.items()}


def save_checkpoint(path: Path, **state) -> None:
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def _open_run(out: Path, cfg: GsdfConfig, resume: bool, write: bool = True):
    ckpt_path = out / "checkpoints" / "last.pt"
    if ckpt_path.is_file() and not resume:
        raise HoprepError(f"{out}: a run exists there; pass --resume to continue it or choose another --out")
    ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False) if resume and ckpt_path.is_file() else None
    if ckpt is not None:
        cfg = GsdfConfig.from_dict(ckpt["config"])
    if write:
        write_json_atomic(out / "config.json", cfg.to_dict(), indent=2)
    return cfg, ckpt


def train(data: str | Path, cfg: GsdfConfig, out: str | Path, device: str = "cpu", resume: bool = False,
          annotations=None, store_path=None, split: str = "train", mano_root=None,
          max_steps: int | None = None, workers: int = 0, images=None, cache: bool = False,
          stage: str = "joint", pose_weights=None, backbone_weights=None, init_weights=None,
          amp: bool = False, progress: bool = True) -> Path:
    """Train gSDF on a ``build-sdf-samples`` output; return the path of ``model.pt``.

    Parameters
    ----------
    data : directory with the annotations json, the images and the HDF5 store.
    cfg : the configuration (ignored when resuming: the run's own is used).
    out : run directory.
    device : ``cpu`` or ``cuda``.
    resume : continue from ``out/checkpoints/last.pt``.
    annotations, store_path : explicit files (default: found under ``data`` by split name).
    images : directory with the images when they are not under ``data`` (ObMan: its root).
    max_steps : stop after this many optimiser steps in all (for smoke runs).
    cache : keep the filtered samples in memory (:class:`GsdfDataset`).
    stage : ``joint``, ``pose`` or ``sdf`` (module docstring); ``sdf`` needs ``pose_weights``.
    pose_weights : a ``--stage pose`` run's ``model.pt``, loaded and frozen in the ``sdf`` stage.
    backbone_weights : torchvision ResNet-18 state dict initialising the backbones that train.
    init_weights : a gSDF weights file initialising every part it has (after ``backbone_weights``,
        before ``pose_weights``), e.g. a single-frame model for the video variant.
    amp : float16 autocast with loss scaling (CUDA only).
    """
    if stage not in STAGES:
        raise InputError(None, f"stage must be one of {STAGES}, not {stage!r}")
    if (stage == "sdf") != (pose_weights is not None):
        raise InputError(None, "--pose-weights goes with --stage sdf (and the sdf stage needs it)")
    if amp and device != "cuda":
        raise InputError(None, "mixed precision (--amp) needs --device cuda")
    out, data = Path(out), Path(data)
    if pose_weights is not None and cfg.conventions == "ours" and not resume:
        # Decode the frozen pose network with the depth range it was trained with (the release
        # decodes its 0.20 m pose stage with 0.28: conventions "release" keep that).
        cfg = GsdfConfig.from_dict({**cfg.to_dict(), "pose_depth_range_m": pose_depth_range(pose_weights)})
    dist = _Dist(device)
    if dist.main:
        out.mkdir(parents=True, exist_ok=True)
    cfg, ckpt = _open_run(out, cfg, resume, write=dist.main)
    torch.manual_seed(cfg.seed)
    model = build_model(cfg, mano_root)
    if backbone_weights is not None:
        load_backbone_weights(model, backbone_weights,
                              ("pose_backbone",) if stage == "pose" else
                              ("shape_backbone",) if stage == "sdf" else ("pose_backbone", "shape_backbone"))
    if init_weights is not None:
        load_init_weights(model, init_weights)
    if pose_weights is not None:
        load_pose_weights(model, pose_weights)
    stage_trainable(model, stage)
    run = _Run(cfg, model.to(dist.device), dist, out / "log.jsonl", max_steps, stage, amp)
    if ckpt is not None:
        run.restore(ckpt, out)
    if dist.main:
        _trim_log(run.log_path, run.step)
    store = SampleStore(find_file(data, split, "h5", store_path))
    ds = GsdfDataset(data, find_file(data, split, "json", annotations), cfg, store, augment=True, seed=cfg.seed,
                     images=images, split=split, cache=cache)
    wrapped, failures = _Skipping(ds), dict(ds.skipped)
    sampler = ShardedShuffle(len(wrapped), dist.world, dist.rank, cfg.seed)
    for epoch in range(run.epoch, cfg.epochs):
        ds.epoch = epoch
        sampler.set_epoch(epoch)
        loader = DataLoader(wrapped, cfg.batch_size, sampler=sampler, collate_fn=_collate, num_workers=workers)
        run.train_epoch(loader, epoch, failures, progress and dist.main)
        if dist.main and (run.epoch % cfg.save_every == 0 or run.epoch == cfg.epochs or run.stopped):
            save_checkpoint(out / "checkpoints" / "last.pt", **run.state())
        if failures and dist.main:
            write_json_atomic(out / "failures.json", failures, indent=1)
        if run.stopped:
            break
    path = export_weights(run.model, out / "model.pt") if dist.main else out / "model.pt"
    if dist.world > 1:
        torch.distributed.barrier()
    return path


class _Run:
    """Model, optimiser, schedule and counters of one training run."""

    def __init__(self, cfg: GsdfConfig, model: GSDFNet, dist: _Dist, log_path: Path, max_steps: int | None,
                 stage: str = "joint", amp: bool = False):
        self.cfg, self.model, self.dist, self.log_path, self.max_steps = cfg, model, dist, log_path, max_steps
        self.device, self.stage, self.amp = dist.device, stage, amp
        # Parameters without a gradient in a step (the pose warm-up skips the decoders; heads on
        # the stride-8 map leave the pose backbone's last stages unused) need DDP's search.
        unused = (stage == "joint" and cfg.pose_warmup_epochs > 0) or "s8" in (cfg.pose_map, cfg.center_map_name)
        self.net = dist.wrap(model, find_unused=unused)
        self.opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=cfg.lr)
        self.sched = torch.optim.lr_scheduler.MultiStepLR(self.opt, cfg.lr_decay_epochs, cfg.lr_decay_factor)
        self.epoch, self.step, self.gen = 0, 0, torch.Generator().manual_seed(cfg.seed)
        self.scaler = torch.amp.GradScaler("cuda") if amp else None

    @property
    def stopped(self) -> bool:
        return self.max_steps is not None and self.step >= self.max_steps

    def restore(self, ckpt: dict, out: Path) -> None:
        if ckpt.get("mano") != mano_fingerprint(self.model.mano):
            raise HoprepError(f"{out}: the checkpoint was trained with another MANO model")
        if ckpt.get("stage", "joint") != self.stage:
            raise HoprepError(f"{out}: the run is a --stage {ckpt.get('stage', 'joint')} run, not {self.stage}")
        self.model.load_state_dict(ckpt["model"])
        self.opt.load_state_dict(ckpt["optimizer"])
        self.sched.load_state_dict(ckpt["scheduler"])
        self.epoch, self.step = ckpt["epoch"], ckpt["step"]
        self.gen.set_state(ckpt["generator"])

    def state(self) -> dict:
        return dict(config=self.cfg.to_dict(), model=self.model.state_dict(), optimizer=self.opt.state_dict(),
                    scheduler=self.sched.state_dict(), epoch=self.epoch, step=self.step,
                    generator=self.gen.get_state(), mano=mano_fingerprint(self.model.mano),
                    version=CHECKPOINT_VERSION, stage=self.stage)

    def train_step(self, batch: dict, epoch: int) -> dict:
        """One optimiser step on ``batch`` (already on the device); returns the loss terms."""
        pose_only = self.stage == "pose" or epoch < self.cfg.pose_warmup_epochs
        # float16 (10-bit mantissa: a 256-px projection within 0.1 px) with loss scaling.
        cast = torch.autocast("cuda", dtype=torch.float16) if self.amp else nullcontext()
        with cast:
            out = self.net(batch, pose_only, joints_only=self.stage == "pose")
        out = {k: (v.float() if torch.is_tensor(v) else v) for k, v in out.items()}
        loss, terms = gsdf_loss(out, batch, self.cfg, self.gen, epoch=epoch, stage=self.stage)
        self.opt.zero_grad(set_to_none=True)
        if self.scaler is None:
            loss.backward()
            self.opt.step()
        else:
            self.scaler.scale(loss).backward()
            self.scaler.step(self.opt)
            self.scaler.update()
        self.step += 1
        return terms

    def train_epoch(self, loader, epoch: int, failures: dict, progress: bool = True) -> None:
        """One pass over ``loader``; rank 0 appends one log line per step.

        Under ``torchrun`` every process takes the same steps (each step's gradients are
        averaged across them): a step that one process has no readable pair for is skipped by
        all of them, and at the end every process's unreadable pairs are in ``failures``.
        """
        self.net.train()
        log = open(self.log_path, "a") if self.dist.main else None
        world = self.dist.world
        try:
            for batch, bad in tqdm(loader, desc=f"gsdf epoch {epoch + 1}/{self.cfg.epochs}", leave=False,
                                   disable=not progress):
                failures.update(bad)
                if world > 1:  # 1 where this process has a batch; the minimum over all of them
                    have = torch.tensor([float(batch is not None)], device=self.device)
                    torch.distributed.all_reduce(have, op=torch.distributed.ReduceOp.MIN)
                    if have.item() == 0:
                        continue
                elif batch is None:
                    continue
                terms = self.train_step(to_device(batch, self.device), epoch)
                if log is not None:
                    line = {"epoch": epoch, "step": self.step, "lr": self.opt.param_groups[0]["lr"], **terms}
                    log.write(json.dumps(line) + "\n")
                if self.stopped:
                    break
        finally:
            if log is not None:
                log.close()
        if world > 1:  # rank 0 writes failures.json: it gets every process's
            every: list = [None] * world
            torch.distributed.all_gather_object(every, failures)
            for other in every:
                failures.update(other)
        self.sched.step()
        self.epoch = epoch + 1


def export_weights(model: GSDFNet, path: Path) -> Path:
    """Write weights + config + MANO fingerprint (no optimiser state, no MANO arrays)."""
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    save_checkpoint(path, config=model.cfg.to_dict(), model=state, mano=mano_fingerprint(model.mano),
                    version=CHECKPOINT_VERSION)
    return path


def _trim_log(path: Path, step: int) -> None:
    """Keep only log lines up to ``step`` (a resumed run repeats what came after it)."""
    if not path.is_file():
        return
    lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
    kept = [ln for ln in lines if json.loads(ln)["step"] <= step]
    if len(kept) != len(lines):
        write_text_atomic(path, "".join(ln + "\n" for ln in kept))
