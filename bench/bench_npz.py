"""Size and speed of the per-pair sample files by zlib level, against np.savez, same run.

    python bench/bench_npz.py --pairs 16 --repeat 5

Builds the SDF samples of the synthetic ObMan benchmark's train split (``--pairs`` pairs in
all, 70 % of them train; 20,000 points per mesh, the default) in a temporary directory, or
takes the finished ``sdf_hand``/``sdf_obj`` files of ``--samples DIR``; then writes every
pair's two sample files again, once per row, into a fresh temporary folder:

``np.savez (baseline)``
    the stored (uncompressed) zip numpy's ``np.savez`` writes, through ``write_bytes_atomic``;
``level L``
    :func:`hoprep.io.write_npz_atomic` with ``level=L``: every member at zlib level L (0
    stores, 1-9 deflate);
``labels L, floats 0``
    the int32 label members (``lab_*``) deflated at level L, the float32 members stored
    (their mantissas are close to random: deflate saves under 10 % of them, at most of the
    time); the sample files' choice is :data:`hoprep.store.SAMPLE_LEVELS`.

Columns: bytes per pair (both files), bytes per sample point (a mesh's file over its
points), the ratio of the size to the baseline's, the write time per file (serialise,
compress, write to a temporary file and rename) and the read time per file (``np.load`` and
every array read, as gSDF's loaders do), each the best of ``--repeat`` passes over all
files, and their ratios to the baseline's. Every written file is read back and compared with
the arrays before timing.
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from hoprep.io import write_bytes_atomic, write_npz_atomic
from hoprep.store import SAMPLE_KEYS, SAMPLE_LEVELS, read_sample_file


def build_samples(work: Path, pairs: int, seed: int) -> Path:
    """``OUT`` of a fresh build of the synthetic benchmark's train split, LMDB stores included."""
    from hoprep.pipeline.build import build_sdf_samples
    from hoprep.synth import obman

    data = work / "data"
    obman.generate(data, pairs, seed=seed, progress=False)
    build_sdf_samples("obman", data, "train", work / "out", progress=False, lmdb=True)
    return work / "out"


def print_outputs(out: Path) -> None:
    """Bytes per pair of each output of the build (``output_bytes``) beside ``estimate_bytes``."""
    from hoprep.pipeline.build import OUTPUT_PARTS, estimate_bytes, output_bytes
    from hoprep.pipeline.config import BuildOptions

    measured = output_bytes(out, "train", "obman")
    n = measured["pairs"]
    opts = BuildOptions("obman", "", "train", str(out), lmdb=True)
    estimate = {k: v / n for k, v in estimate_bytes(opts, n).items()}
    print(f"\noutputs of the build ({n} pairs, with --lmdb), bytes per pair:")
    print(f"| {'output':<11} | {'bytes':>10} | {'on disk':>10} |")
    print(f"|{'-' * 13}|{'-' * 11}:|{'-' * 11}:|")
    for part in (*OUTPUT_PARTS, "total"):
        if part == "total" or measured[part]["bytes"]:
            r = measured[part]
            print(f"| {part:<11} | {r['per_pair']:>10,.0f} | {r['disk_per_pair']:>10,.0f} |")
    default = sum(measured[p]["disk_per_pair"] for p in OUTPUT_PARTS if p != "lmdb")
    print(f"default outputs (all but lmdb), on disk: {default:,.0f} B per pair; "
          f"estimate_bytes per pair: {estimate['total'] - estimate['lmdb']:,.0f} B "
          f"without LMDB, LMDB {estimate['lmdb']:,.0f} B")


def load_pairs(sdf_root: Path) -> list[dict[str, dict[str, np.ndarray]]]:
    """Every pair of ``sdf_root``: ``{"hand": arrays, "obj": arrays}``, sorted by id."""
    ids = sorted(p.stem for p in (sdf_root / "sdf_hand").glob("*.npz"))
    if not ids:
        raise SystemExit(f"{sdf_root}: no sdf_hand/*.npz files")
    return [{mesh: read_sample_file(sdf_root / f"sdf_{mesh}" / f"{i}.npz") for mesh in ("hand", "obj")}
            for i in ids]


def savez_baseline(path: Path, **arrays: np.ndarray) -> None:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    write_bytes_atomic(path, buf.getvalue())


def measure(pairs, writers: dict, folder: Path, repeat: int) -> dict[str, dict[str, float]]:
    """Per writer: bytes per pair and best-of-``repeat`` write / read seconds per file.

    The passes take the writers in turn (writer 1, 2, ..., then again), so that a change
    of the machine's load falls on every row alike.
    """
    files = {}
    for name, writer in writers.items():
        d = folder / f"w{len(files)}"
        d.mkdir(parents=True)
        files[name] = [(d / f"{k}_{mesh}.npz", arrays) for k, pair in enumerate(pairs)
                       for mesh, arrays in pair.items()]
    times = {name: {"write": [], "read": []} for name in writers}
    for _ in range(repeat):
        for name, writer in writers.items():
            t0 = time.perf_counter()
            for path, arrays in files[name]:
                writer(path, **{key: arrays[key] for key in SAMPLE_KEYS})
            times[name]["write"].append((time.perf_counter() - t0) / len(files[name]))
            t0 = time.perf_counter()
            for path, _ in files[name]:
                with np.load(path) as z:
                    for key in z.files:
                        z[key]
            times[name]["read"].append((time.perf_counter() - t0) / len(files[name]))
    rows = {}
    for name, written in files.items():
        for path, arrays in written:
            with np.load(path) as z:
                if sorted(z.files) != sorted(SAMPLE_KEYS) or not all(np.array_equal(z[k], arrays[k])
                                                                     for k in SAMPLE_KEYS):
                    raise SystemExit(f"{path}: does not read back equal to its arrays")
        size = sum(os.path.getsize(p) for p, _ in written)
        points = sum(len(a["pos"]) + len(a["neg"]) for _, a in written)
        rows[name] = {"pair_bytes": size / len(pairs), "point_bytes": size / points,
                      "write_ms": 1e3 * min(times[name]["write"]), "read_ms": 1e3 * min(times[name]["read"])}
    return rows


def _writer(level):
    return lambda path, **arrays: write_npz_atomic(path, level=level, **arrays)


def print_table(rows, pairs) -> None:
    """The size and speed table, ratios against the first row (the baseline)."""
    points = np.mean([len(a["pos"]) + len(a["neg"]) for p in pairs for a in p.values()])
    print(f"{len(pairs)} pairs, {points:.0f} points per mesh; cpus: {os.cpu_count()}, "
          f"load average {os.getloadavg()[0]:.1f}; python {sys.version.split()[0]}, numpy {np.__version__}")
    base = rows[0][1]
    print(f"| {'writer':<20} | {'bytes/pair':>10} | {'B/point':>7} | {'size ratio':>10} | "
          f"{'write ms/file':>13} | {'x baseline':>10} | {'read ms/file':>12} | {'x baseline':>10} |")
    print(f"|{'-' * 22}|{'-' * 11}:|{'-' * 8}:|{'-' * 11}:|{'-' * 14}:|{'-' * 11}:|{'-' * 13}:|{'-' * 11}:|")
    for name, r in rows:
        print(f"| {name:<20} | {r['pair_bytes']:>10,.0f} | {r['point_bytes']:>7.2f} | "
              f"{r['pair_bytes'] / base['pair_bytes']:>10.3f} | {r['write_ms']:>13.2f} | "
              f"{r['write_ms'] / base['write_ms']:>10.2f} | {r['read_ms']:>12.2f} | "
              f"{r['read_ms'] / base['read_ms']:>10.2f} |")
    print("* the sample files' levels (hoprep.store.SAMPLE_LEVELS)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=16, help="synthetic pairs in all, 70 %% train (default: 16)")
    ap.add_argument("--seed", type=int, default=3, help="seed of the synthetic benchmark (default: 3)")
    ap.add_argument("--samples", type=Path, default=None,
                    help="a finished build's sample folder (holding sdf_hand/, sdf_obj/) instead of a new build")
    ap.add_argument("--levels", type=int, nargs="+", default=[0, 1, 3, 6, 9],
                    help="zlib levels to compare (default: 0 1 3 6 9)")
    ap.add_argument("--label-levels", type=int, nargs="+", default=[1, 3, 6],
                    help="zlib levels of the label members, the float members stored (default: 1 3 6)")
    ap.add_argument("--repeat", type=int, default=5, help="passes per row, the best counts (default: 5)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        out = None if args.samples else build_samples(work, args.pairs, args.seed)
        pairs = load_pairs(args.samples or out / "data" / "train")
        writers = {"np.savez (baseline)": savez_baseline}
        writers.update({f"level {level}": _writer(level) for level in args.levels})
        default = {k: v for k, v in SAMPLE_LEVELS.items() if v}
        for level in args.label_levels:
            levels = {key: level for key in SAMPLE_KEYS if key.startswith("lab_")}
            writers[f"labels {level}, floats 0" + (" *" if levels == default else "")] = _writer(levels)
        rows = list(measure(pairs, writers, work / "written", args.repeat).items())
        print_table(rows, pairs)
        if out is not None:
            print_outputs(out)


if __name__ == "__main__":
    main()
