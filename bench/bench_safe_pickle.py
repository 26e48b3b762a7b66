"""Benchmark of the restricted unpickler's expansion bound: what it costs on real-size files and
how fast it refuses a shared-reference bomb.

Rows: the stand-in MANO_RIGHT.pkl (the official file's arrays and sizes), an ObMan-layout meta
holding its arrays as lists of floats, and two bombs (a list holding one list twice, 22 and 60
levels deep: a few hundred bytes that ``np.asarray`` expands into 2**22 x 3 and 2**60 x 3
values). Baseline: the same unpickler without the bound (``RestrictedUnpickler.load``), which
returns the bombs at once and leaves their expansion to whoever converts them; the bomb rows
never convert. Times are the best of ``--repeats`` runs.

Usage::

    python bench/bench_safe_pickle.py --repeats 20
"""

from __future__ import annotations

import argparse
import io
import pickle
import time

import numpy as np

from hoprep.errors import UnsafePickleError
from hoprep.mano.standin import standin_pickle_bytes
from hoprep.safe_pickle import RestrictedUnpickler, check_expansion, restricted_loads


def _bomb(levels: int) -> bytes:
    x: list = [0.0, 0.0, 0.0]
    for _ in range(levels):
        x = [x, x]
    return pickle.dumps({"coords_3d": x}, protocol=2)


def _meta() -> bytes:
    rng = np.random.default_rng(0)
    meta = {"verts_3d": rng.normal(size=(778, 3)).tolist(), "coords_3d": rng.normal(size=(21, 3)).tolist(),
            "coords_2d": rng.normal(size=(21, 2)).tolist(), "pca_pose": rng.normal(size=45).tolist(),
            "hand_pose": rng.normal(size=45).tolist(), "affine_transform": np.eye(4).tolist(),
            "side": "right", "class_id": "02876657", "sample_id": "1a7ba1f4c892e2da30711cdbdbc73924"}
    return pickle.dumps(meta, protocol=2)


def _best(fn, repeats: int) -> tuple[float, str]:
    best, outcome = float("inf"), ""
    for _ in range(repeats):
        t0 = time.perf_counter()
        try:
            fn()
            outcome = "loaded"
        except UnsafePickleError as exc:
            outcome = "refused: " + exc.problem.split(" (")[0]
        best = min(best, time.perf_counter() - t0)
    return best, outcome


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    files = {"stand-in MANO_RIGHT.pkl": standin_pickle_bytes("right"),
             "ObMan-layout meta (lists)": _meta(),
             "bomb, 22 levels": _bomb(22), "bomb, 60 levels": _bomb(60)}
    print(f"{'file':28} {'bytes':>9} {'values':>12} {'baseline ms':>12} {'bounded ms':>11}  result")
    for name, data in files.items():
        base, _ = _best(lambda: RestrictedUnpickler(io.BytesIO(data)).load(), args.repeats)
        bounded, outcome = _best(lambda: restricted_loads(data), args.repeats)
        obj = RestrictedUnpickler(io.BytesIO(data)).load()
        try:
            values = f"{check_expansion(obj, 1 << 62):,}"
        except UnsafePickleError:  # deeper than MAX_DEPTH: not counted
            values = "2**60 x 3"
        print(f"{name:28} {len(data):>9,} {values:>12} {1000 * base:>12.2f} {1000 * bounded:>11.2f}  {outcome}")


if __name__ == "__main__":
    main()
