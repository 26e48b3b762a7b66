"""Training loop: checkpoints, resume, a jsonl loss log, skipped-pair records.

A run directory holds ``config.json``, ``log.jsonl`` (one line per step: epoch, step, lr and
every loss term), ``checkpoints/last.pt`` (model, optimiser, scheduler, epoch, RNG state,
written atomically after every ``save_every`` epochs), ``failures.json`` (pairs that could
not be read, with the reason) and, at the end, ``model.pt`` (weights and config only).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from hoprep.errors import HoprepError, InputError
from hoprep.io import atomic_path, write_json_atomic, write_text_atomic
from hoprep.store import SampleStore
from hogsdf.config import GsdfConfig
from hogsdf.data import GsdfDataset, find_file
from hogsdf.kinematics import TorchMano
from hogsdf.losses import gsdf_loss
from hogsdf.model import GSDFNet

CHECKPOINT_VERSION = 1


def mano_fingerprint(mano: TorchMano) -> str:
    """A short hash of the MANO template the kinematic features were trained with."""
    return hashlib.sha256(mano.v_template.cpu().numpy().astype(np.float32).tobytes()).hexdigest()[:16]


def build_model(cfg: GsdfConfig, mano_root=None) -> GSDFNet:
    from hoprep.mano import load_mano, resolve_mano_root

    return GSDFNet(cfg, TorchMano(load_mano(resolve_mano_root(mano_root), side="right")))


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


def _open_run(out: Path, cfg: GsdfConfig, resume: bool):
    ckpt_path = out / "checkpoints" / "last.pt"
    if ckpt_path.is_file() and not resume:
        raise HoprepError(f"{out}: a run exists there; pass --resume to continue it or choose another --out")
    ckpt = torch.load(ckpt_path, map_location="cpu", weights_only=False) if resume and ckpt_path.is_file() else None
    if ckpt is not None:
        cfg = GsdfConfig.from_dict(ckpt["config"])
    write_json_atomic(out / "config.json", cfg.to_dict(), indent=2)
    return cfg, ckpt


def train(data: str | Path, cfg: GsdfConfig, out: str | Path, device: str = "cpu", resume: bool = False,
          annotations=None, store_path=None, split: str = "train", mano_root=None,
          max_steps: int | None = None, workers: int = 0, images=None, cache: bool = False) -> Path:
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
    """
    out, data = Path(out), Path(data)
    out.mkdir(parents=True, exist_ok=True)
    cfg, ckpt = _open_run(out, cfg, resume)
    torch.manual_seed(cfg.seed)
    run = _Run(cfg, build_model(cfg, mano_root).to(device), device, out / "log.jsonl", max_steps)
    if ckpt is not None:
        run.restore(ckpt, out)
    _trim_log(run.log_path, run.step)
    store = SampleStore(find_file(data, split, "h5", store_path))
    ds = GsdfDataset(data, find_file(data, split, "json", annotations), cfg, store, augment=True, seed=cfg.seed,
                     images=images, split=split, cache=cache)
    wrapped, failures = _Skipping(ds), dict(ds.skipped)
    for epoch in range(run.epoch, cfg.epochs):
        ds.epoch = epoch
        loader = DataLoader(wrapped, cfg.batch_size, shuffle=True, collate_fn=_collate, num_workers=workers,
                            generator=torch.Generator().manual_seed(cfg.seed * 100003 + epoch))
        run.train_epoch(loader, epoch, failures)
        if run.epoch % cfg.save_every == 0 or run.epoch == cfg.epochs or run.stopped:
            save_checkpoint(out / "checkpoints" / "last.pt", **run.state())
        if failures:
            write_json_atomic(out / "failures.json", failures, indent=1)
        if run.stopped:
            break
    return export_weights(run.model, out / "model.pt")


class _Run:
    """Model, optimiser, schedule and counters of one training run."""

    def __init__(self, cfg: GsdfConfig, model: GSDFNet, device, log_path: Path, max_steps: int | None):
        self.cfg, self.model, self.device, self.log_path, self.max_steps = cfg, model, device, log_path, max_steps
        self.opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        self.sched = torch.optim.lr_scheduler.MultiStepLR(self.opt, cfg.lr_decay_epochs, cfg.lr_decay_factor)
        self.epoch, self.step, self.gen = 0, 0, torch.Generator().manual_seed(cfg.seed)

    @property
    def stopped(self) -> bool:
        return self.max_steps is not None and self.step >= self.max_steps

    def restore(self, ckpt: dict, out: Path) -> None:
        if ckpt.get("mano") != mano_fingerprint(self.model.mano):
            raise HoprepError(f"{out}: the checkpoint was trained with another MANO model")
        self.model.load_state_dict(ckpt["model"])
        self.opt.load_state_dict(ckpt["optimizer"])
        self.sched.load_state_dict(ckpt["scheduler"])
        self.epoch, self.step = ckpt["epoch"], ckpt["step"]
        self.gen.set_state(ckpt["generator"])

    def state(self) -> dict:
        return dict(config=self.cfg.to_dict(), model=self.model.state_dict(), optimizer=self.opt.state_dict(),
                    scheduler=self.sched.state_dict(), epoch=self.epoch, step=self.step,
                    generator=self.gen.get_state(), mano=mano_fingerprint(self.model.mano),
                    version=CHECKPOINT_VERSION)

    def train_epoch(self, loader, epoch: int, failures: dict) -> None:
        """One pass over ``loader``; appends one log line per step."""
        self.model.train()
        pose_only = epoch < self.cfg.pose_warmup_epochs
        with open(self.log_path, "a") as log:
            for batch, bad in tqdm(loader, desc=f"gsdf epoch {epoch + 1}/{self.cfg.epochs}", leave=False):
                failures.update(bad)
                if batch is None:
                    continue
                batch = to_device(batch, self.device)
                loss, terms = gsdf_loss(self.model(batch, pose_only), batch, self.cfg, self.gen)
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                self.opt.step()
                self.step += 1
                line = {"epoch": epoch, "step": self.step, "lr": self.opt.param_groups[0]["lr"], **terms}
                log.write(json.dumps(line) + "\n")
                if self.stopped:
                    break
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
