"""Options of ``build-sdf-samples`` and where its outputs go.

One frozen, picklable dataclass carries every option to the workers; its :meth:`fingerprint`
ties resume markers to the options, so a restart with other options recomputes every pair.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hoprep
from hoprep.constants import NEAR_SURFACE_RATIO, NUM_SAMPLES, RADIUS_BUFFER, VARIANCE_1, VARIANCE_2
from hoprep.geometry import RepairOptions
from hoprep.layout import Layout


@dataclass(frozen=True)
class SamplingOptions:
    """The sampling recipe (docs/sample-format.md#sampling-recipe); defaults are the reference's,
    defined once in :mod:`hoprep.constants` (the CLI reads them from here).

    Attributes
    ----------
    num_samples : int
        Points per mesh (hand and object each), 20,000 by default.
    near_surface_ratio : float
        Share of ``num_samples`` drawn near the surface (47/50; the count is
        :func:`hoprep.geometry.sampling.near_surface_count`); the rest is uniform in the cube.
    variance_1, variance_2 : float
        Variances of the two isotropic Gaussian perturbations (normalised units^2).
    cube_half_size : float
        Uniform points fill ``[-cube_half_size, cube_half_size]^3`` (1: the unit cube [-1, 1]^3).
    radius_buffer : float
        Normalisation radius factor (1.03).
    """

    num_samples: int = NUM_SAMPLES
    near_surface_ratio: float = NEAR_SURFACE_RATIO
    variance_1: float = VARIANCE_1
    variance_2: float = VARIANCE_2
    cube_half_size: float = 1.0
    radius_buffer: float = RADIUS_BUFFER


@dataclass(frozen=True)
class CheckOptions:
    """The double-sided-triangle test (docs/sample-format.md#double-sided-triangle-test); thresholds as the reference."""

    run: bool = True
    max_wrong_observation_ratio: float = 0.02
    max_bad_triangle_ratio: float = 0.05
    num_views: int = 100
    resolution: int = 100


@dataclass(frozen=True)
class BuildOptions:
    """Everything one ``build-sdf-samples`` run needs (the CLI fills it from its options).

    Attributes
    ----------
    dataset, root, split : the dataset to read (``hoprep.datasets.open_dataset``).
    out : output directory (layout: :func:`output_paths`, :mod:`hoprep.layout`).
    seed : int, the run's seed (``hoprep.seeding.rng_for(seed, key)``).
    strict : bool, turn mesh warnings into failures.
    mano_root : MANO directory or None for the stand-in.
    images : bool, write the 256x256 crops ``rgb/ID.jpg`` (DexYCB only).
    lmdb : bool, write gSDF's LMDB stores at the end of the run (``--lmdb``; off by default:
        they hold each pair's samples once more, raw, and ObMan's decoded images).
    jpeg_quality : int, quality of the crops.
    dataset_options : extra keyword arguments for the dataset adapter.
    object_repair : RepairOptions, what to do with an object model the double-sided test
        rejects (``--object-repair``; ``none``, the default, rejects its pairs).
    """

    dataset: str
    root: str
    split: str
    out: str
    seed: int = 0
    strict: bool = False
    mano_root: str | None = None
    images: bool = True
    lmdb: bool = False
    jpeg_quality: int = 95
    sampling: SamplingOptions = field(default_factory=SamplingOptions)
    checks: CheckOptions = field(default_factory=CheckOptions)
    dataset_options: tuple[tuple[str, Any], ...] = ()
    object_repair: RepairOptions = field(default_factory=RepairOptions)

    def fingerprint(self) -> str:
        """SHA-256 of the options that change the per-pair outputs (not ``out``).

        The path options (``root``, ``mano_root`` and the adapter's ``*_root`` / ``*_file``
        options: ``--shapenet-root``, ``--split-file``) enter resolved
        (:func:`resolved_path`), so ``data`` and its absolute path, or a link to it, give the
        same fingerprint and a resume finds its markers.
        """
        d = dataclasses.asdict(self)
        d.pop("out")
        d.pop("lmdb")  # run-level files only
        d["root"] = resolved_path(self.root)
        d["mano_root"] = resolved_path(self.mano_root)
        d["dataset_options"] = [(k, resolved_path(v) if _is_path_option(k) else v)
                                for k, v in self.dataset_options]
        if not self.object_repair.repairs:   # "none" leaves every output as without the option
            d.pop("object_repair")
        d["version"] = hoprep.__version__
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()

    def adapter_options(self) -> dict[str, Any]:
        """Keyword arguments for ``open_dataset`` (the MANO root goes to the adapter too)."""
        options = dict(self.dataset_options)
        if self.mano_root is not None:
            options.setdefault("mano_root", self.mano_root)
        return options

    def layout(self) -> Layout:
        return Layout.of(self.out, self.dataset, self.split, dict(self.dataset_options))

    def metadata(self) -> dict[str, Any]:
        """Run metadata for the HDF5 store and the summary (JSON-able)."""
        return {"toolkit": "hoprep", "toolkit_version": hoprep.__version__,
                "dataset": self.dataset, "split": self.split, "setup": self.layout().setup,
                "seed": self.seed,
                "sampling": dataclasses.asdict(self.sampling),
                "checks": dataclasses.asdict(self.checks), "sign_convention": "negative inside",
                "frame": "normalised: x_n = (x + offset) * scale",
                **({"object_repair": dataclasses.asdict(self.object_repair)}
                   if self.object_repair.repairs else {})}


def resolved_path(path: str | Path | None) -> str | None:
    """``path`` absolute, with its symbolic links resolved (None stays None)."""
    return None if path is None else os.path.realpath(path)


def _is_path_option(name: str) -> bool:
    """Whether an adapter option names a file or directory (``shapenet_root``, ``split_file``)."""
    return name.endswith(("_root", "_file", "_dir", "_path"))


def output_paths(out: str | Path, split: str, dataset: str,
                 options: dict[str, Any] | None = None) -> dict[str, Path]:
    """Run-level output files under ``out`` (:class:`hoprep.layout.Layout`).

    ``options`` are the adapter options (DexYCB's ``setup`` picks the stage). Keys:
    ``annotations`` (gSDF's COCO file), ``sdf_root`` (``hoprep.store.pair_paths`` base),
    ``splits`` (folder of gSDF's split files) and our extras ``store``, ``ids``,
    ``summary``, ``state``, ``rgb`` (DexYCB crops).
    """
    layout = Layout.of(out, dataset, split, options)
    return {
        "annotations": layout.annotations,
        "sdf_root": layout.sdf_root,
        "splits": layout.out / "splits",
        "store": layout.extras / f"sdf_{split}.h5",
        "ids": layout.extras / "ids.json",
        "summary": layout.extras / "run_summary.json",
        "state": layout.state,
        "rgb": layout.extras / "rgb",
    }
