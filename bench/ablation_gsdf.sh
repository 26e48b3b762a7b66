#!/usr/bin/env bash
# Ablation of the gSDF kinematic features (paper Tables 1-2) and of global vs local visual
# features (Table 3) on the synthetic benchmark; results in docs/validation.md.
#
# Usage: bench/ablation_gsdf.sh WORKDIR [EPOCHS]
# WORKDIR must hold the seed-0 synthetic data made with hogsdf/weights/README.md:
#   obman/ (hoprep synth obman --num 400 --seed 0), samples/ (build-sdf-samples, train split),
#   gt/ (hoprep export-gt of the test split).
# `hoeval gsdf train` has no flags for hand_feature / obj_feature / local_features, so the
# training goes through the library calls the CLI makes (get_config with overrides, then
# train); prediction and scoring are the plain CLI. Two lanes run at once, 1 thread each.
set -euo pipefail
WORK=${1:?usage: bench/ablation_gsdf.sh WORKDIR [EPOCHS]}
EPOCHS=${2:-30}
cd "$WORK"

train_variant() {  # NAME HAND_FEATURE OBJ_FEATURE LOCAL(True|False)
    python - "$1" "$2" "$3" "$4" "$EPOCHS" <<'PY'
import sys
from hogsdf import setup_torch
setup_torch("cpu", 1)
from hogsdf.config import get_config
from hogsdf.train import train
name, hand, obj, local, epochs = sys.argv[1:]
# pose_warmup and center_backbone as when the table in docs/validation.md was made (the
# tiny defaults then: 1/3 warm-up, centre head on the shape backbone)
cfg = get_config("tiny", epochs=int(epochs), seed=0, hand_feature=hand, obj_feature=obj,
                 local_features=(local == "True"), pose_warmup=1 / 3, center_backbone="shape")
train("samples", cfg, f"abl_{name}", images="obman", cache=True)
PY
}

run_variant() {
    local name=$1
    train_variant "$@" > "abl_$name.log" 2>&1
    hoeval gsdf predict --weights "abl_$name/model.pt" --data gt --images obman --split test \
        --out "abl_pred_$name" --limit 20 --resolution 40 --threads 1 >> "abl_$name.log" 2>&1
    hoeval score "abl_pred_$name" --gt gt --points 10000 --no-progress >> "abl_$name.log" 2>&1
}

# lane 1: full model (hand kine, object kine, local), hand none, hand wrist
( run_variant full kine kine True; run_variant hand_none none kine True; run_variant hand_wrist wrist kine True ) &
# lane 2: object none, object center, global visual features
( run_variant obj_none kine none True; run_variant obj_center kine center True; run_variant global kine kine False ) &
wait

# Table (summary.json) and paired differences against the full model on the pairs where both
# variants have the mesh (per_sample.csv; bootstrap of the median difference, 1,000 resamples).
python - <<'PY'
import csv, json
import numpy as np
names = ["full", "hand_none", "hand_wrist", "obj_none", "obj_center", "global"]
def rows(n):
    with open(f"abl_pred_{n}/eval/per_sample.csv") as f:
        return {r["id"]: r for r in csv.DictReader(f)}
def fmt(m, key, stat):
    ci = m[key]["ci95_median" if stat == "median" else "ci95"]
    return f"{m[key][stat]:.3g} [{ci[0]:.3g}, {ci[1]:.3g}] n={m[key]['count']}"
keys = [("cd_hand_cm2", "median"), ("fs_hand_5mm", "mean"), ("cd_obj_cm2", "median"),
        ("fs_obj_5mm", "mean"), ("e_hand_cm", "mean"), ("e_obj_center_cm", "mean")]
print("| variant | " + " | ".join(f"{k} ({s})" for k, s in keys) + " |")
for n in names:
    m = json.load(open(f"abl_pred_{n}/eval/summary.json"))["metrics"]
    print(f"| {n} | " + " | ".join(fmt(m, k, s) for k, s in keys) + " |")
rng = np.random.default_rng(0)
base = rows("full")
print("\npaired: median over common pairs of (variant - full), bootstrap 95% interval")
for n in names[1:]:
    other = rows(n)
    for k in ("cd_hand_cm2", "fs_hand_5mm", "cd_obj_cm2", "fs_obj_5mm"):
        d = np.array([float(other[i][k]) - float(base[i][k]) for i in base
                      if i in other and base[i][k] != "nan" and other[i][k] != "nan"])
        d = d[np.isfinite(d)]
        boot = np.median(d[rng.integers(0, len(d), (1000, len(d)))], axis=1)
        lo, hi = np.percentile(boot, [2.5, 97.5])
        print(f"{n:11s} {k:12s} n={len(d):2d} median diff {np.median(d):+.3g} [{lo:+.3g}, {hi:+.3g}]")
PY
