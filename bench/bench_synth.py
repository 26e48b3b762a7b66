"""Throughput of the synthetic benchmark writers, 1 worker (baseline) vs more, same run.

    python bench/bench_synth.py --num 40 --workers 1 2

Writes N ObMan-layout pairs (and a small DexYCB-layout set) into a temporary directory per
worker count and prints pairs (frames) per second and the extrapolated time for 1,000 ObMan
pairs. The extrapolation is linear: the work per pair does not depend on N, apart from the
one-off pool start-up, which is included in the measured time (so it is slightly pessimistic
for large N).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from hoprep.synth import dexycb, obman


def _time(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num", type=int, default=40, help="ObMan pairs per run (default: 40)")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2],
                    help="worker counts to compare; the first is the baseline (default: 1 2)")
    ap.add_argument("--dexycb-frames", type=int, default=10,
                    help="frames per DexYCB sequence, 1 subject x 4 sequences x 2 cameras "
                         "(default: 10; 0 skips DexYCB)")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for w in args.workers:
            t = _time(lambda: obman.generate(Path(tmp) / f"obman_w{w}", args.num, seed=0, workers=w,
                                             progress=False))
            rows.append(("obman pairs", w, args.num, t))
            if args.dexycb_frames:
                n = 4 * 2 * args.dexycb_frames
                t = _time(lambda: dexycb.generate(Path(tmp) / f"dex_w{w}", seed=0, num_subjects=1,
                                                  num_sequences=4, num_serials=2,
                                                  num_frames=args.dexycb_frames, workers=w,
                                                  progress=False))
                rows.append(("dexycb frames", w, n, t))
    print(f"cpus: {os.cpu_count()}, load average before the run is not controlled")
    print(f"{'what':<14} {'workers':>7} {'N':>6} {'seconds':>8} {'per s':>7} "
          f"{'x baseline':>10} {'1000 pairs (min)':>17}")
    base = {}
    for what, w, n, t in rows:
        rate = n / t
        base.setdefault(what, rate)
        extra = f"{1000 / rate / 60:17.1f}" if what == "obman pairs" else f"{'':>17}"
        print(f"{what:<14} {w:>7} {n:>6} {t:>8.1f} {rate:>7.2f} {rate / base[what]:>10.2f} {extra}")


if __name__ == "__main__":
    main()
