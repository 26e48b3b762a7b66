"""Where ``build-sdf-samples`` and ``export-gt`` put their files: gSDF's own dataset tree.

A gSDF user links gSDF's ``datasets/obman`` (or ``datasets/dexycb``) to ``OUT`` and trains or
evaluates without renaming anything (docs/build-sdf-samples.md). The paths are those gSDF's
loaders (``datasets/obman/obman.py``, ``datasets/dexycb/dexycb.py``, ``datasets/sdf_dataset.py``)
and its preprocessing (``preprocess/cocoify_*.py``) read:

ObMan, stage = the split (``train``, ``val``, ``test``)
    ``OUT/obman_STAGE.json``, ``OUT/splits/STAGE_TAG.json``,
    ``OUT/data/STAGE/{sdf_hand,sdf_obj,norm,mesh_hand,mesh_obj}/ID.*``,
    ``OUT/data/STAGE/{rgb,segm}`` (links to the dataset's folders),
    ``OUT/data/STAGE/{rgb,segm,sdf_hand,sdf_obj}.lmdb``;
DexYCB, stage = ``SPLIT_SETUP`` (``train_s0``, ...)
    ``OUT/dexycb_STAGE.json``, ``OUT/splits/STAGE_TAG.json``,
    ``OUT/data/sdf_data/{sdf_hand,sdf_obj,norm}/ID.npz``,
    ``OUT/data/mesh_data/{mesh_hand,mesh_obj}/ID.obj``,
    ``OUT/data/{rgb,sdf_hand,sdf_obj}_SETUP.lmdb`` (train only: gSDF reads LMDB for training),
    ``OUT/data/SUBJECT``, ``calibration``, ``models`` (links into the dataset: gSDF reads the
    DexYCB images from its own ``data/``).

Everything else (HDF5 store, id list, run summary, resume markers, DexYCB crops, the GT
export's index) lives in ``OUT/hoprep/DATASET_STAGE/``, one folder per (dataset, split,
setup), so no run writes a file of another. DexYCB's ``sdf_data`` and ``mesh_data`` are shared
by gSDF's design (a frame has one file whatever the setup); a run never overwrites such a
file when another (split, setup) has recorded it with other content (:func:`claim_shared`).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from hoprep.errors import HoprepError
from hoprep.io import remove_stale_temps, temp_name

#: Dataset name -> the adapter option naming its setup (only DexYCB has setups).
SETUP_DATASETS = ("dexycb",)
DEFAULT_SETUP = "s0"
_SUBJECT = re.compile(r"\d{8}-subject-\d{2}")


@dataclass(frozen=True)
class Layout:
    """The output tree of one (dataset, split, setup) under ``out``."""

    out: Path
    dataset: str
    split: str
    setup: str | None = None

    @classmethod
    def of(cls, out: str | Path, dataset: str, split: str, options: dict | None = None) -> "Layout":
        """The layout of a run; ``options`` are the adapter options (``setup`` for DexYCB)."""
        setup = None
        if dataset in SETUP_DATASETS:
            setup = str((options or {}).get("setup") or DEFAULT_SETUP)
        return cls(Path(out), dataset, split, setup)

    @property
    def stage(self) -> str:
        """gSDF's stage name: ``train`` (ObMan) or ``train_s0`` (DexYCB)."""
        return self.split if self.setup is None else f"{self.split}_{self.setup}"

    @property
    def key(self) -> str:
        return f"{self.dataset}_{self.stage}"

    @property
    def shared(self) -> bool:
        """Per-pair folders shared with other splits and setups (DexYCB)."""
        return self.setup is not None

    # gSDF's files -------------------------------------------------------------------------
    @property
    def annotations(self) -> Path:
        return self.out / f"{self.key}.json"

    @property
    def data(self) -> Path:
        return self.out / "data"

    @property
    def sdf_root(self) -> Path:
        """The folder holding ``sdf_hand/``, ``sdf_obj/`` and ``norm/`` (``hoprep.store.pair_paths``)."""
        return self.data / ("sdf_data" if self.shared else self.stage)

    def mesh_dir(self, part: str) -> Path:
        """``mesh_hand`` or ``mesh_obj`` folder of the test meshes."""
        return self.data / ("mesh_data" if self.shared else self.stage) / part

    def lmdb(self, name: str) -> Path:
        """LMDB environment ``name`` in (``rgb``, ``segm``, ``sdf_hand``, ``sdf_obj``)."""
        if self.shared:
            return self.data / f"{name}_{self.setup}.lmdb"
        return self.data / self.stage / f"{name}.lmdb"

    def lmdb_name(self, name: str) -> str:
        """The ``name`` field gSDF's create_lmdb writes in ``meta_info.json``."""
        if self.shared:
            return f"{self.dataset}_{name}_{self.split}_{self.setup}"
        return f"{self.dataset}_{'seg' if name == 'segm' else name}_{self.split}"

    @property
    def writes_lmdb(self) -> bool:
        """DexYCB's LMDB names carry no split, and gSDF reads LMDB for training only."""
        return not self.shared or self.split == "train"

    def split_file(self, n: int) -> Path:
        """``splits/STAGE_TAG.json``; TAG is the count as gSDF names its files (``87k``), below
        1,000 pairs the count and ``p`` (``28p``).

        The tag is what gSDF's configuration names (``trainset_3d_split``), and its yacs
        configuration reads a command-line value as a Python literal: a bare number (``28``)
        would become an int and be refused against the string default, so no tag is numeric.
        """
        tag = f"{round(n / 1000)}k" if n >= 1000 else f"{n}p"
        return self.out / "splits" / f"{self.stage}_{tag}.json"

    # our extras ---------------------------------------------------------------------------
    @property
    def extras(self) -> Path:
        return self.out / "hoprep" / self.key

    @property
    def state(self) -> Path:
        return self.extras / "state"

    def other_owner(self, id: str) -> str | None:
        """Another (split, setup) run of this dataset under ``out`` that recorded ``id``, or None.

        A build records a pair with its completion marker ``state/ID.json``; a GT export with
        its ``gt_ids.json``.
        """
        for p in sorted((self.out / "hoprep").glob(f"{self.dataset}_*")):
            if p.name == self.key:
                continue
            if (p / "state" / f"{id}.json").is_file():
                return p.name
            try:
                if id in json.loads((p / "gt_ids.json").read_text()):
                    return p.name
            except (OSError, ValueError):
                pass
        return None


def split_ids(annotation_ids: list[int]) -> list[str]:
    """gSDF's split file content: the annotation ids, 8-digit zero-padded, sorted (read with int())."""
    return [str(int(i)).rjust(8, "0") for i in sorted(annotation_ids)]


def write_split_file(layout: "Layout", annotation_ids: list[int]) -> Path:
    """Write gSDF's split file of ``layout``'s stage and drop the one an earlier run wrote.

    The file name carries the count (``train_28p.json``), so a rerun that ends with another
    number of pairs would leave the earlier file next to the new one, listing ids that the
    stage's annotation file may no longer hold. The last split file written for the stage
    (by ``build-sdf-samples`` or ``export-gt``, which write the same stage's annotation
    file) is recorded in ``hoprep/KEY/split_file.json`` with its hash; that file is removed
    when the new one has another name and it still holds what was written. Any other file
    in ``splits/`` (one a user put there) is never touched.
    """
    from hoprep.io import json_text, write_json_atomic, write_text_atomic

    path = layout.split_file(len(annotation_ids))
    text = json_text(split_ids(annotation_ids), indent=2)
    record = layout.extras / "split_file.json"
    try:
        before = json.loads(record.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        before = None
    write_text_atomic(path, text)
    if isinstance(before, dict) and before.get("name") not in (None, path.name):
        old = path.parent / Path(str(before["name"])).name
        try:
            same = hashlib.sha256(old.read_bytes()).hexdigest() == before.get("sha256")
        except OSError:
            same = False
        if same:
            old.unlink(missing_ok=True)
    write_json_atomic(record, {"name": path.name,
                               "sha256": hashlib.sha256(text.encode("utf-8")).hexdigest()})
    return path


def link_dir(link: Path, target: Path, replace: bool = True) -> None:
    """Make ``link`` a symbolic link to ``target``.

    An older link is replaced only with ``replace`` (a link of this run's own folder); a
    real folder is never touched.
    """
    target = Path(target).resolve()
    if link.is_symlink():
        if Path(os.readlink(link)) == target or not replace:
            return
        link.unlink()
    elif link.exists():
        return  # a real folder the user made; leave it
    link.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(link.parent)   # a link a killed run made and did not rename yet
    tmp = temp_name(link)
    os.symlink(target, tmp, target_is_directory=True)
    try:
        os.replace(tmp, link)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def link_dataset(layout: Layout, root: str | Path) -> list[str]:
    """Link the dataset's image folders where gSDF's loader looks for them; returns the links made.

    ObMan: ``data/STAGE/rgb`` and ``segm`` -> ``ROOT/SPLIT/rgb``, ``segm``. DexYCB: every
    subject folder, ``calibration`` and ``models`` of ROOT -> ``data/`` (shared by every
    setup: a link already there is kept).
    """
    root = Path(root)
    made = []
    if layout.shared:
        for p in sorted(root.iterdir()):
            if p.is_dir() and (_SUBJECT.fullmatch(p.name) or p.name in ("calibration", "models")):
                link_dir(layout.data / p.name, p, replace=False)
                made.append(p.name)
    else:
        for name in ("rgb", "segm"):
            if (root / layout.split / name).is_dir():
                link_dir(layout.data / layout.stage / name, root / layout.split / name)
                made.append(f"{layout.stage}/{name}")
    return made


def claim_shared(layout: Layout, id: str, path: Path, same: Callable[[Path], bool],
                 write: Callable[[], None]) -> None:
    """Write ``path`` unless it already holds the same content; refuse to change another run's file.

    ``same(path)`` tells whether the existing file equals what would be written. A differing
    file is overwritten only when no other (split, setup) run of this dataset recorded ``id``
    (:meth:`Layout.other_owner`); otherwise it raises, naming that run.
    """
    if path.exists():
        if same(path):
            return
        owner = layout.other_owner(id)
        if owner is not None:
            raise HoprepError(f"{path}: written by the {owner} run with other content (other "
                              f"options or seed); it is shared by gSDF's layout, so write into "
                              f"another --out or rerun {owner} with these options")
    write()

