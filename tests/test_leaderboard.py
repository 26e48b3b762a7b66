"""hoeval leaderboard: reading scored runs, the table, conventions, bootstrap, writers, CLI.

The scored runs are written here in the architecture.md schema with known per-sample values
(spheres and boxes as meshes), so every expected number is known in advance.
"""

from __future__ import annotations

import csv
import html
import io
import json

import numpy as np
import pytest

from hoeval.published import load_published, published_datasets
from hoeval.report import build_leaderboard, compare_runs, load_run, paired_bootstrap
from hoeval.report.columns import STANDARD_COLUMNS
from hoeval.report.plots import fscore_curves
from hoeval.report.table import build_table
from hoprep.errors import InputError
from conftest import two_runs, write_scored_run

# --- reading ------------------------------------------------------------------------------

def test_load_run_reads_values_by_id(tmp_path):
    a, b, base, worse = two_runs(tmp_path, n=10)
    run = load_run(b)
    assert run.name == "runB" and run.n_gt == 10
    i = run.ids.index("00000003")
    assert np.isnan(run.values("cd_obj_cm2")[i])
    assert run.values("cd_hand_cm2")[run.ids.index("00000000")] == pytest.approx(worse["cd_hand_cm2"][0])


def test_load_run_errors_name_the_file(tmp_path):
    with pytest.raises(InputError, match="summary.json"):
        load_run(tmp_path)
    (tmp_path / "summary.json").write_text('{"metrics": 3}')
    with pytest.raises(InputError, match="metrics"):
        load_run(tmp_path)
    (tmp_path / "summary.json").write_text('{"metrics": {}}')
    (tmp_path / "per_sample.csv").write_text("id,cd_hand_cm2,status\na,0.1,ok\nb,zz,ok\n")
    with pytest.raises(InputError, match=r"per_sample.csv.*cd_hand_cm2"):
        load_run(tmp_path)
    (tmp_path / "per_sample.csv").write_text("id,cd_hand_cm2,status\na,0.1\n")
    with pytest.raises(InputError, match="line 2"):
        load_run(tmp_path)


# --- published rows -----------------------------------------------------------------------

def test_published_rows_match_anchors():
    assert published_datasets() == ["dexycb", "obman"]
    obman = {r.method: r for r in load_published("obman")}
    assert obman["gSDF"].values["cd_hand_cm2"] == 0.112 and obman["gSDF"].table == "Table 5"
    assert obman["Hasson et al. 2019"].values["e_obj_center_cm"] is None
    assert obman["gSDF"].n_samples == 6285 and obman["gSDF"].statistics["cd_hand_cm2"] == "median"
    dex = {r.method: r for r in load_published("dexycb")}
    assert dex["gSDF"].values["cd_obj_cm2"] == 1.55 and dex["gSDF"].table == "Table 6"
    assert "V4" in dex["gSDF"].note and len(dex) == 5
    with pytest.raises(InputError, match="ho3d"):
        load_published("ho3d")


# --- table --------------------------------------------------------------------------------

def test_best_marked_by_direction_and_warnings_on_conventions(tmp_path):
    ids = [f"{i}" for i in range(6)]
    good = {"cd_hand_cm2": np.full(6, 0.1), "fs_hand_5mm": np.full(6, 0.9)}
    bad = {"cd_hand_cm2": np.full(6, 0.3), "fs_hand_5mm": np.full(6, 0.5)}
    r1 = load_run(write_scored_run(tmp_path, "good", ids, good))
    r2 = load_run(write_scored_run(tmp_path, "bad", ids, bad))
    r3 = load_run(write_scored_run(tmp_path, "odd", ids[:4], bad,
                                   conventions={"align": "none", "seed": 7, "voxel_size_m": 0.001}))
    r3.summary["n_gt"] = 4
    rows, ref = build_table([r1, r2, r3], load_published("obman"))
    by = {r.name: r for r in rows}
    assert by["good"].best == {"cd_hand_cm2"}          # lower CD wins, the published 0.112 loses
    assert "fs_hand_5mm" in by["gSDF"].best            # 0.935 beats 0.9
    assert by["good"].warnings == [] and by["bad"].warnings == []
    odd = " ".join(by["odd"].warnings)
    for key in ("alignment: none", "scoring seed: 7", "voxel size [m]: 0.001", "test samples: 4"):
        assert key in odd
    pub = " ".join(by["gSDF"].warnings)
    assert "scoring seed: not fixed" in pub and "test samples: 6285" in pub and "alignment" not in pub
    assert by["gSDF"].kind == "published" and "Table 5" in by["gSDF"].source
    # With the odd run as baseline, the two others are the ones that differ.
    rows, ref = build_table([r1, r2, r3], baseline=r3)
    assert ref["align"] == "none" and any("alignment" in w for w in rows[0].warnings)


# --- significance ------------------------------------------------------------------------

def test_paired_bootstrap_shift_noise_and_seed():
    rng = np.random.default_rng(0)
    a = rng.gamma(2.0, 0.1, 200)
    shifted = paired_bootstrap(a + 0.05, a, "mean", n_boot=500, seed=0)
    assert shifted["diff"] == pytest.approx(0.05) and shifted["ci"] == pytest.approx([0.05, 0.05])
    eps = np.repeat([[0.02, -0.02]], 100, axis=0).ravel()  # zero-mean pairwise noise
    noisy = paired_bootstrap(a + eps, a, "mean", n_boot=500, seed=0)
    assert noisy["diff"] == pytest.approx(0.0, abs=1e-12)
    assert noisy["ci"][0] < 0 < noisy["ci"][1]
    again = paired_bootstrap(a + eps, a, "mean", n_boot=500, seed=0)
    other = paired_bootstrap(a + eps, a, "mean", n_boot=500, seed=1)
    assert again["ci"] == noisy["ci"] and other["ci"] != noisy["ci"]
    med = paired_bootstrap(a * 2, a, "median", n_boot=200, seed=0)
    assert med["diff"] == pytest.approx(np.median(a))
    b = a.copy()
    b[:5] = np.nan
    assert paired_bootstrap(a, b, n_boot=100)["n_pairs"] == 195
    with pytest.raises(InputError):
        paired_bootstrap(a, a[:10])


def test_compare_runs_matches_ids_and_reads_direction(tmp_path):
    a, b, base, worse = two_runs(tmp_path, n=40)
    comp = compare_runs(load_run(b), load_run(a), n_boot=500, seed=0)   # B rows are reversed
    assert comp["n_common"] == 40
    cd = comp["metrics"]["cd_hand_cm2"]
    assert cd["diff"] == pytest.approx(0.05) and cd["verdict"] == "worse" and cd["stat"] == "median"
    assert comp["metrics"]["fs_hand_5mm"]["verdict"] == "worse"        # lower F-score is worse
    assert comp["metrics"]["e_hand_cm"]["verdict"] == "no significant difference"
    assert comp["metrics"]["e_hand_cm"]["diff"] == pytest.approx(0.0)
    assert comp["metrics"]["cd_obj_cm2"]["n_pairs"] == 39
    reverse = compare_runs(load_run(a), load_run(b), n_boot=500, seed=0)
    assert reverse["metrics"]["cd_hand_cm2"]["verdict"] == "better"


# --- writers and end to end ----------------------------------------------------------------

def test_build_leaderboard_writes_all_formats(tmp_path):
    a, b, _, _ = two_runs(tmp_path, n=12, curve=True)
    out = tmp_path / "lb"
    record = build_leaderboard([a, b], out, published="obman", n_boot=200, gallery_k=0, progress=False)
    for name in ("leaderboard.md", "leaderboard.csv", "leaderboard.json", "leaderboard.html",
                 "distributions.png", "fscore_curve.png"):
        assert (out / name).stat().st_size > 0, name
    saved = json.loads((out / "leaderboard.json").read_text())
    assert saved == json.loads(json.dumps(record))
    kinds = [r["kind"] for r in saved["rows"]]
    assert kinds == ["published"] * 5 + ["run", "run"]
    run_b = saved["rows"][-1]
    assert run_b["values"]["cd_obj_cm2"]["count"] == 11 and run_b["n_samples"] == 12
    comps = saved["significance"]["comparisons"]
    assert [(c["run"], c["baseline"]) for c in comps] == [("runB", "runA")]
    assert comps[0]["metrics"]["cd_hand_cm2"]["verdict"] == "worse"
    md = (out / "leaderboard.md").read_text()
    assert "CD_h [cm²] ↓" in md and "**0.112**" in md and "(n=11)" in md   # gSDF's CD_h is best
    assert "**0.171" not in md and "test samples: 6285; reference: 12" in md
    rows = list(csv.DictReader(io.StringIO((out / "leaderboard.csv").read_text())))
    assert rows[-1]["method"] == "runB"
    assert float(rows[-1]["CD_h [cm^2] median, lower is better"]) == pytest.approx(
        load_run(b).metric("cd_hand_cm2")["median"])
    assert "scoring seed: not fixed" in rows[0]["warnings"]
    page = (out / "leaderboard.html").read_text()
    assert "http://" not in page and "https://" not in page and "<link" not in page
    assert page.count('src="data:image/png;base64,') == 2


def test_fscore_curve_optional_and_checked(tmp_path):
    a, b, _, _ = two_runs(tmp_path, n=5, curve=False)
    run = load_run(a)
    assert fscore_curves(run) == {}
    record = build_leaderboard([a, b], tmp_path / "lb", n_boot=100, gallery_k=0, progress=False)
    assert record["figures"]["fscore_curve"] is None
    page = html.unescape((tmp_path / "lb" / "leaderboard.html").read_text())
    assert "no run's summary.json has 'fscore_curve'" in page
    run.summary["fscore_curve"] = {"hand": {"thresholds_mm": [1, 2], "mean": [0.5]}}
    with pytest.raises(InputError, match="summary.json.*equal-length"):
        fscore_curves(run)


def test_cli_leaderboard_and_errors(tmp_path, capsys):
    from cli.hoeval_main import main

    a, b, _, _ = two_runs(tmp_path, n=6)
    out = tmp_path / "cli"
    assert main(["leaderboard", str(a), str(b), "--baseline", str(b), "--published", "dexycb",
                 "--n-boot", "200", "--gallery", "0", "--out", str(out)]) == 0
    saved = json.loads((out / "leaderboard.json").read_text())
    assert saved["significance"]["baseline"] == "runB"
    assert [r["name"] for r in saved["rows"][-2:]] == ["runA", "runB"]
    assert "dataset: dexycb" in " ".join(saved["rows"][0]["warnings"])  # obman runs vs DexYCB paper
    assert main(["leaderboard", str(tmp_path / "nope"), "--out", str(out)]) == 1
    assert "nope" in capsys.readouterr().err
    assert len(STANDARD_COLUMNS) == 11


def test_run_without_per_sample_csv_still_listed(tmp_path):
    a, b, _, _ = two_runs(tmp_path, n=5)
    (b / "per_sample.csv").unlink()
    record = build_leaderboard([a, b], tmp_path / "lb", n_boot=100, gallery_k=1, progress=False)
    assert [r["name"] for r in record["rows"]] == ["runA", "runB"]
    assert record["rows"][1]["values"]["cd_hand_cm2"]["value"] == load_run(b).metric("cd_hand_cm2")["median"]
    assert record["significance"]["comparisons"] == []          # no ids to pair
    assert record["figures"]["galleries"]["runB"]["reason"].startswith("no per-sample")
    with pytest.raises(InputError, match="n_boot"):
        build_leaderboard([a], tmp_path / "lb2", n_boot=10)


def test_runs_not_comparable_to_published_rows_are_marked_everywhere(tmp_path):
    rng = np.random.default_rng(3)
    ids = [f"{i:08d}" for i in range(8)]
    values = {"cd_hand_cm2": rng.gamma(2.0, 0.1, 8), "e_hand_cm": rng.gamma(3.0, 0.4, 8)}
    real = {"gt_provenance": {"synthetic": False, "hand_model": "mano"}}
    same = write_scored_run(tmp_path, "same", ids, values, conventions={"protocol": "gsdf"},
                            extra=real)
    exact = write_scored_run(tmp_path, "exact", ids, values, conventions={"protocol": "exact"},
                             extra=real)
    synth = write_scored_run(tmp_path, "synth", ids, values, conventions={"protocol": "gsdf"},
                             extra={"gt_provenance": {"synthetic": True,
                                                      "hand_model": "stand-in"}})
    out = tmp_path / "lb"
    record = build_leaderboard([same, exact, synth], out, published="obman", n_boot=200,
                               gallery_k=0, progress=False)
    by_name = {r["name"]: r for r in record["rows"]}
    assert by_name["same"]["comparable"] and by_name["same"]["not_comparable"] == []
    assert not by_name["exact"]["comparable"]
    assert by_name["exact"]["not_comparable"] == ["protocol exact (published rows: gsdf)"]
    assert by_name["gSDF"]["conventions"]["protocol"] == "gsdf"
    assert any("synthetic ground truth" in w for w in by_name["synth"]["not_comparable"])
    assert any("stand-in hand model" in w for w in by_name["synth"]["not_comparable"])
    md = (out / "leaderboard.md").read_text()
    assert md.count("NOT COMPARABLE to the published rows") == 2
    assert "| run, protocol exact, NOT COMPARABLE to the published rows |" in md
    assert "| run, protocol gsdf |" in md and "protocol gsdf |" in md.split("| same |")[0]
    assert "**Scored on synthetic ground truth" in md.split("| Method")[0]   # above the table
    rows = {r["method"]: r for r in csv.DictReader(io.StringIO((out / "leaderboard.csv").read_text()))}
    assert rows["same"]["comparable"] == "yes" and rows["exact"]["comparable"] == "no"
    assert rows["exact"]["protocol"] == "exact" and rows["gSDF"]["protocol"] == "gsdf"
    assert "protocol exact" in rows["exact"]["not_comparable"]
    page = (out / "leaderboard.html").read_text()
    assert page.count('class="badge nc"') == 2 + 5        # two runs, five published rows
    assert page.index('id="data-caveat"') < page.index('id="leaderboard"')
    assert "<td class='name'>protocol</td><td>gsdf</td>" in page   # the conventions table
    assert "Paired bootstrap" in page


def test_single_run_page_has_no_paired_bootstrap_section(tmp_path):
    ids = [f"{i:08d}" for i in range(5)]
    run = write_scored_run(tmp_path, "one", ids, {"cd_hand_cm2": np.linspace(0.1, 0.2, 5)},
                           conventions={"protocol": "gsdf"})
    build_leaderboard([run], tmp_path / "lb", n_boot=200, gallery_k=0, progress=False)
    page = (tmp_path / "lb" / "leaderboard.html").read_text()
    assert "Paired bootstrap" not in page and "paired bootstrap" not in page
    assert 'class="badge nc"' not in page   # no published rows: nothing to compare against
