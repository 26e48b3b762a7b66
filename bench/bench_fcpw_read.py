"""What reading fcpw's triangle indices costs in the ``distance`` stage of ``build-sdf-samples``.

fcpw's Python binding returns its closest-point results as a list of ``interaction_3D``
objects; the stage needs one ``primitive_index`` per query point. Two ways to read them:

- ``attribute``: one ``primitive_index`` attribute per result (``np.fromiter``), the
  binding's documented interface;
- ``ctypes``: the indices read from the result vector's memory at a probed offset
  (``hoprep.geometry._fcpw``, removed after this measurement, docs/benchmarks.md: at
  commit ae1c923 the script compares both).

Generates a synthetic ObMan-layout split (the MANO stand-in), prepares each pair as the
pipeline does (checks, normalisation, 20,000 surface and near-surface points per mesh) and
times the whole ``distance`` stage (:func:`hoprep.pipeline.stages.pair_samples`: both
meshes' distance structures and the four signed-distance queries) with each reader,
interleaved round by round (the order alternating), and the time spent inside the reader.
The ``saving`` line is (attribute - ctypes) / attribute of the stage time; without
``_fcpw``, the attribute read's share of the stage bounds what any faster read could save.

    python bench/bench_fcpw_read.py --pairs 6 --repeat 7
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from operator import attrgetter
from pathlib import Path

import numpy as np

from hoprep.datasets import open_dataset
from hoprep.geometry import sdf
from hoprep.pipeline import checking, stages
from hoprep.pipeline.config import SamplingOptions
from hoprep.seeding import rng_for

try:
    from hoprep.geometry import _fcpw
except ImportError:  # removed: only the attribute read is left
    _fcpw = None

_PRIMITIVE = attrgetter("primitive_index")
_SPENT = [0.0]


def _attribute(hits, n: int, n_faces: int | None = None) -> np.ndarray:
    return np.fromiter(map(_PRIMITIVE, hits), np.int64, n)


def _timed(read):
    def wrapper(hits, n, *rest):
        t0 = time.perf_counter()
        out = read(hits, n, *rest)
        _SPENT[0] += time.perf_counter() - t0
        return out
    return wrapper


def _hook() -> str:
    """The name under which hoprep.geometry.sdf calls its index reader."""
    return "primitive_indices" if hasattr(sdf, "primitive_indices") else "_primitive_indices"


def _pairs(root: Path, mano: Path, n_samples: int) -> list:
    dataset = open_dataset("obman", root, "train", mano_root=mano)
    opts = SamplingOptions(num_samples=n_samples)
    pairs = []
    for sid in dataset.ids():
        rec = dataset.read(sid)
        checked = checking.check_pair(rec)
        pair = stages.normalise_pair(checked.hand_verts, checked.hand_faces, checked.obj_verts,
                                     checked.obj_faces)
        hp, hs = stages.sample_points(pair.hand_verts, pair.hand_faces, rng_for(0, f"{sid}/h"), opts)
        op, _ = stages.sample_points(pair.obj_verts, pair.obj_faces, rng_for(0, f"{sid}/o"), opts)
        pairs.append((sid, pair, hp, hs, op, stages.hand_part_labels(str(mano), rec.hand_side)))
    return pairs


def _round(pairs, read) -> tuple[float, float]:
    """(stage seconds, reader seconds) over all pairs with ``read`` as the index reader."""
    setattr(sdf, _hook(), _timed(read))
    _SPENT[0] = 0.0
    t0 = time.perf_counter()
    for _, pair, hp, hs, op, labels in pairs:
        stages.pair_samples(pair, hp, hs, op, labels)
    return time.perf_counter() - t0, _SPENT[0]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=6, help="synthetic pairs generated (default 6)")
    parser.add_argument("--num-samples", type=int, default=20000, help="points per mesh (default 20000)")
    parser.add_argument("--repeat", type=int, default=7, help="rounds per reader (default 7)")
    args = parser.parse_args(argv)

    from hoprep.mano.standin import write_standin
    from hoprep.synth.obman import generate

    original = getattr(sdf, _hook())
    readers = {"attribute": _attribute}
    if _fcpw is not None:
        readers["ctypes"] = _fcpw.primitive_indices
    with tempfile.TemporaryDirectory(prefix="bench_fcpw_read_") as tmp:
        tmp = Path(tmp)
        write_standin(tmp / "mano")
        generate(tmp / "obman", num=args.pairs, seed=0, workers=1, mano_root=tmp / "mano",
                 progress=False)
        pairs = _pairs(tmp / "obman", tmp / "mano", args.num_samples)
        times = {name: [] for name in readers}
        try:
            for name, read in readers.items():  # warm-up: compile, probe, caches
                _round(pairs[:1], read)
            for k in range(args.repeat):  # ABBA order: neither reader always runs first
                for name, read in list(readers.items())[::1 if k % 2 == 0 else -1]:
                    times[name].append(_round(pairs, read))
        finally:
            setattr(sdf, _hook(), original)
        # the same triangles either way
        if _fcpw is not None:
            hits_check = [sdf.MeshDistance(p.obj_verts, p.obj_faces).closest(op)[2]
                          for _, p, _, _, op, _ in pairs[:2]]
            setattr(sdf, _hook(), _attribute)
            same = all(np.array_equal(h, sdf.MeshDistance(p.obj_verts, p.obj_faces).closest(op)[2])
                       for h, (_, p, _, _, op, _) in zip(hits_check, pairs[:2]))
            setattr(sdf, _hook(), original)
        else:
            same = None

    n = len(pairs)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"distance stage of build-sdf-samples, {n} synthetic ObMan pairs, "
          f"{args.num_samples} points per mesh (4 queries of {args.num_samples} points per pair); "
          f"ms per pair, {args.repeat} interleaved rounds; load average at the end (1, 5, 15 min) "
          f"{load} on {os.cpu_count()} cores")
    print(f"{'reader':>10} {'stage best':>10} {'stage med':>10} {'read med':>9} {'read share':>10}")
    for name, rows in times.items():
        stage = [s * 1e3 / n for s, _ in rows]
        read = [r * 1e3 / n for _, r in rows]
        print(f"{name:>10} {min(stage):>10.1f} {statistics.median(stage):>10.1f} "
              f"{statistics.median(read):>9.2f} {statistics.median(read) / statistics.median(stage):>10.1%}")
    if "ctypes" in times:
        ratios = [(a[0] - c[0]) / a[0] for a, c in zip(times["attribute"], times["ctypes"])]
        best = (min(s for s, _ in times["attribute"]) - min(s for s, _ in times["ctypes"])) \
            / min(s for s, _ in times["attribute"])
        print(f"saving of ctypes over attribute: best {best:.1%}, median of rounds "
              f"{statistics.median(ratios):.1%} (same triangles: {same})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
