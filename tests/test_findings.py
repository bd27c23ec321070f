"""The findings page is generated: regenerating it from docs/studies/data changes nothing, its count
line is the rows' verdicts, and a study's exported cells replace a transcribed run's numbers."""

import json
import re
import shutil
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from misreward.errors import MisrewardError
from misreward.evaluation.verdicts import VERDICTS, ratio_interval
from misreward.reports import findings

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def copy(tmp_path):
    shutil.copytree(ROOT / "docs" / "studies", tmp_path / "docs" / "studies")
    (tmp_path / findings.CALIBRATION).parent.mkdir(parents=True)
    shutil.copy2(ROOT / findings.CALIBRATION, tmp_path / findings.CALIBRATION)
    return tmp_path


def test_committed_findings_are_what_the_data_generates(copy):
    assert findings.write(copy) == []  # nothing to change: the committed docs are the data's
    for rel in (findings.DATA / "findings.json", findings.PAGE):
        assert (copy / rel).read_text() == (ROOT / rel).read_text()


def test_check_names_the_stale_files_and_exits_1(copy, capsys):
    from misreward import cli

    assert cli.main(["findings", "--root", str(copy), "--check"]) == 0
    page = copy / findings.PAGE
    page.write_text(page.read_text().replace("**Count**", "**Count (edited)**", 1))
    assert cli.main(["findings", "--root", str(copy), "--check"]) == 1
    err = capsys.readouterr().err.strip()
    assert err == f"misreward findings: out of date: {findings.PAGE} (run `misreward findings`)"
    assert "(edited)" in page.read_text()  # --check changes nothing


def test_the_count_line_is_the_rows_verdicts():
    page = (ROOT / findings.PAGE).read_text()
    rows = [line for line in page.splitlines() if re.match(r"\| \d+ \|", line)]
    verdicts = [re.search(r"\*\*(" + "|".join(VERDICTS) + r")\*\*", line.split(" | ")[7])[1] for line in rows]
    assert len(rows) == 41 == len(json.loads((ROOT / findings.DATA / "findings.json").read_text()))
    count = re.search(r"\*\*Count\*\* \(41 findings.*", page)[0]
    for verdict, n in Counter(verdicts).items():
        ids = [str(i + 1) for i, v in enumerate(verdicts) if v == verdict]
        assert f"{verdict} {n} (rows {', '.join(ids)}" in count
    provisional = sum("provisional (" in line.split(" | ")[7] for line in rows)
    assert sum(int(k) for k in re.findall(r"(\d+) of them provisional", count)) == provisional
    # every row with fewer seeds than the paper's carries the tag
    for r in json.loads((ROOT / findings.DATA / "findings.json").read_text()):
        s = r["seeds"]
        if r["verdict"] != "not run" and s["paper"] and s["ours"] < s["paper"]:
            assert f"{s['ours']} of {s['paper']} seeds" in r["provisional"]


def test_the_top_readme_count_between_its_markers(copy):
    (copy / "README.md").write_text("intro\n<!-- findings-count -->\nold count\n<!-- /findings-count -->\nrest\n")
    assert findings.write(copy) == [Path("README.md")]
    text = (copy / "README.md").read_text()
    assert "old count" not in text and text.startswith("intro\n<!-- findings-count -->\n**Count** (41 findings")
    assert text.endswith("<!-- /findings-count -->\nrest\n")
    (copy / "README.md").write_text("no markers\n")
    assert findings.write(copy) == [] and (copy / "README.md").read_text() == "no markers\n"


def test_an_exported_study_replaces_transcribed_numbers(copy):
    # a study store with one HalfCheetah S cell whose reward clearly prefers PREF (row 13's first run)
    out = copy / "runs"
    store = out / "results" / "table1"
    store.mkdir(parents=True)
    row = {"study": "table1", "cell": "c0", "group": "full", "seed": 0, "task": "half_cheetah", "size": "S",
           "feature_set": "full", "test_acc": 0.965, "learned_pref": 500.0, "learned_gt": 379.9, "true_pref": 90.9,
           "true_gt": 1390.5, "random_return": -270.0, "success_pref": 0.0, "success_gt": 0.0, "misidentified": False}
    pd.DataFrame([row]).to_parquet(store / "c0.parquet", index=False)
    path = findings.export_study(out, "table1", copy / findings.DATA)
    exported = pd.read_csv(path)
    assert len(exported) == 1 and bool(exported.loc[0, "misidentified"])  # recomputed under today's rules
    assert findings.write(copy) != []
    rec = next(r for r in json.loads((copy / findings.DATA / "findings.json").read_text()) if r["id"] == 13)
    assert rec["basis"][0] == "HalfCheetah S: misidentified (paper: misidentified), same [data/table1.csv (1 rows)]"
    with pytest.raises(MisrewardError, match="no finished cells of study 'noise'"):
        findings.export_study(out, "noise", copy / findings.DATA)


def test_missing_markers_name_the_fix(copy):
    page = copy / findings.PAGE
    page.write_text(page.read_text().replace("<!-- count -->", ""))
    with pytest.raises(MisrewardError, match="<!-- count --> … <!-- /count --> markers missing"):
        findings.write(copy)


def test_a_trend_record_takes_its_curve_from_the_export_and_names_a_floor(copy):
    # the sensitivity curve as an export: true PREF return falls with k in every seed, k = 0 fails in 2 of 3
    rows = [{"cell": f"k{k}", "seed": s, "distractors_kept": k, "true_pref": -4.0 - k - 0.3 * s,
             "misidentified": k > 0 or s < 2} for k in range(4) for s in range(3)]
    pd.DataFrame(rows).to_csv(copy / findings.DATA / "curve.csv", index=False)
    recs = json.loads((copy / findings.DATA / "findings.json").read_text())
    rec = next(r for r in recs if r["id"] == 16)
    rec["inputs"] = {"trend": {"study": "curve", "x": "distractors_kept", "y": "true_pref", "sign": -1, "floor_at": 0}}
    (copy / findings.DATA / "findings.json").write_text(json.dumps(recs))
    findings.write(copy)
    rec = next(r for r in json.loads((copy / findings.DATA / "findings.json").read_text()) if r["id"] == 16)
    assert rec["basis"][0].startswith("true_pref against distractors_kept: Spearman -0.9")
    assert rec["basis"][0].endswith("12 runs, data/curve.csv), the paper's decline: same")
    assert rec["basis"][1] == "distractors_kept = 0: misidentified in 2 of 3 seeds"
    assert rec["verdict"] == "inconclusive"  # a floor: the curve starts where the verdict cannot fall
    rows = [{**r, "misidentified": r["distractors_kept"] > 0} for r in rows]
    pd.DataFrame(rows).to_csv(copy / findings.DATA / "curve.csv", index=False)
    findings.write(copy)
    rec = next(r for r in json.loads((copy / findings.DATA / "findings.json").read_text()) if r["id"] == 16)
    assert rec["verdict"] == "reproduced" and "inputs" in rec and "floor" not in rec["inputs"]["trend"]
    rec["source"]["study"] = "curve"  # the seed count comes from the export, whatever the record said
    for seeds, tag in ((3, False), (2, True)):
        pd.DataFrame([r for r in rows if r["seed"] < seeds]).to_csv(copy / findings.DATA / "curve.csv", index=False)
        (copy / findings.DATA / "findings.json").write_text(json.dumps([rec if r["id"] == 16 else r for r in recs]))
        findings.write(copy)
        rec = next(r for r in json.loads((copy / findings.DATA / "findings.json").read_text()) if r["id"] == 16)
        assert rec["seeds"]["ours"] == seeds and ("2 of 3 seeds" in rec["provisional"]) == tag


def test_an_export_under_another_name_and_a_bad_name(copy):
    out = copy / "runs"
    store = out / "results" / "distractors"
    store.mkdir(parents=True)
    pd.DataFrame([{"study": "distractors", "cell": "c0", "seed": 0, "task": "reacher", "test_acc": 0.9, "learned_pref": 1.0,
                   "learned_gt": 0.0, "true_pref": -9.0, "true_gt": -4.0, "random_return": -43.0, "success_pref": 0.1,
                   "success_gt": 0.9, "factors": '{"distractors_kept": 3}', "distractors_kept": 3}]).to_parquet(store / "c0.parquet", index=False)
    path = findings.export_study(out, "distractors", copy / findings.DATA, "distractors_L")
    assert path.name == "distractors_L.csv" and pd.read_csv(path).loc[0, "distractors_kept"] == 3  # a factor, not a config column
    for bad in ("../x", "paper_runs", "a b"):
        with pytest.raises(MisrewardError, match="must be a plain file name"):
            findings.export_study(out, "distractors", copy / findings.DATA, bad)


def test_a_merged_export_keeps_other_machines_seeds_and_refuses_other_settings(copy):
    out = copy / "runs"
    store = out / "results" / "distractors"
    store.mkdir(parents=True)
    base = {"study": "distractors", "task": "reacher", "rl_steps": 80000, "test_acc": 0.95, "learned_pref": 2.0,
            "learned_gt": 1.0, "true_gt": -4.0, "random_return": -43.0, "success_gt": 0.98,
            "factors": '{"distractors_kept": 3}', "distractors_kept": 3}
    path = copy / findings.DATA / "distractors_L.csv"
    # seeds 0 and 1 exported on another machine: seed 0 misidentified, seed 1's PREF reaches GT
    pd.DataFrame([{**base, "cell": "k3-seed0", "seed": 0, "true_pref": -9.0, "success_pref": 0.1, "misidentified": True},
                  {**base, "cell": "k3-seed1", "seed": 1, "true_pref": -4.1, "success_pref": 0.97,
                   "misidentified": True}]).to_csv(path, index=False)  # seed 1's stale verdict, recomputed below
    pd.DataFrame([{**base, "rl_steps": 80000.0, "cell": "k3-seed2", "seed": 2, "true_pref": -8.0,  # 80000.0 is the CSV's 80000
                   "success_pref": 0.2}]).to_parquet(store / "c.parquet", index=False)
    merged = pd.read_csv(findings.export_study(out, "distractors", copy / findings.DATA, "distractors_L", merge=True))
    assert list(merged["seed"]) == [0, 1, 2] and list(merged["misidentified"]) == [True, False, True]
    assert list(pd.read_csv(findings.export_study(out, "distractors", copy / findings.DATA, "distractors_L"))["seed"]) == [2]
    pd.DataFrame([{**base, "rl_steps": 1_000_000, "cell": "k3-seed0", "seed": 0, "true_pref": -9.0,
                   "success_pref": 0.1}]).to_csv(path, index=False)
    with pytest.raises(MisrewardError, match="distractors_L.csv's rows ran with rl_steps=1000000, the store's with 80000"):
        findings.export_study(out, "distractors", copy / findings.DATA, "distractors_L", merge=True)


def test_a_study_page_table_is_generated_from_its_export(copy):
    rows = [{"cell": f"k{k}", "seed": s, "distractors_kept": k, "test_acc": 0.95 + 0.01 * s, "learned_pref": 2.0,
             "learned_gt": 1.0, "true_pref": -5.0 - k - s, "true_gt": -4.0, "success_pref": 0.5 - 0.1 * k,
             "success_gt": 0.9, "misidentified": k > 0} for k in range(2) for s in range(3)]
    pd.DataFrame(rows).to_csv(copy / findings.DATA / "curve.csv", index=False)
    page = copy / "docs" / "studies" / "distractors.md"
    page.write_text(page.read_text() + "\n<!-- cells curve by=distractors_kept -->\nstale\n<!-- /cells -->\nafter\n")
    assert Path("docs/studies/distractors.md") in findings.write(copy)
    text = page.read_text()
    assert "stale" not in text and text.endswith("<!-- /cells -->\nafter\n")
    lines = text.split("<!-- cells curve by=distractors_kept -->\n")[1].splitlines()
    assert lines[0].startswith("| distractors_kept | seeds | test acc |")
    assert lines[2].startswith("| 0 | 3 | 0.960 | 2 / 1 | -6.00 [-7.00, -5.00] | -4.00 | 0.50 / 0.90 | 0 of 3 |")
    assert lines[3].endswith("| 3 of 3 |") and lines[4] == "<!-- /cells -->"
    assert findings.write(copy) == []  # regenerated: nothing changes
    # a column to show beside the verdict's: the seeds' mean with its interval, its decimals by its size
    # (a KL of 11 to one, of 1 to two, a distance below 1 to three)
    pd.DataFrame([{**r, "kl_knn": 10.0 * r["distractors_kept"] + r["seed"]} for r in rows]).to_csv(copy / findings.DATA / "curve.csv", index=False)
    page.write_text(page.read_text().replace("cells curve by=distractors_kept -->", "cells curve by=distractors_kept show=kl_knn -->"))
    findings.write(copy)
    lines = page.read_text().split("cells curve by=distractors_kept show=kl_knn -->\n")[1].splitlines()
    assert lines[0].endswith("| misidentified | kl_knn [95 %] |") and lines[1].count("---") == 9
    assert lines[2].endswith("| 0 of 3 | 1.00 [0.00, 2.00] |") and lines[3].endswith("| 3 of 3 | 11.0 [10.0, 12.0] |")
    pd.DataFrame([{**r, "kl_knn": 0.2 + 0.01 * r["seed"]} for r in rows]).to_csv(copy / findings.DATA / "curve.csv", index=False)
    findings.write(copy)
    assert page.read_text().split("cells curve by=distractors_kept show=kl_knn -->\n")[1].splitlines()[2].endswith("| 0.210 [0.200, 0.220] |")
    # a block of some rows only (one size of a study that ran several)
    page.write_text(page.read_text().replace("cells curve by=distractors_kept show=kl_knn -->", "cells curve by=distractors_kept where=distractors_kept:1 -->"))
    findings.write(copy)
    lines = page.read_text().split("where=distractors_kept:1 -->\n")[1].splitlines()
    assert lines[2].startswith("| 1 | 3 |") and lines[3] == "<!-- /cells -->"
    page.write_text(page.read_text().replace("where=distractors_kept:1", "where=distractors_kept:7"))
    with pytest.raises(MisrewardError, match="no rows of data/curve.csv where distractors_kept:7"):
        findings.write(copy)
    page.write_text(page.read_text().replace("cells curve", "cells nothing"))
    with pytest.raises(MisrewardError, match="no export data/nothing.csv"):
        findings.write(copy)


def test_pre_rl_flags_are_counted_beside_the_rl_verdicts(copy):
    # k = 0: flagged in seed 0 only, never misidentified; k = 1: misidentified in every seed, flagged in
    # seeds 0-1, seed 2's probe did not run (NaN): counted nowhere
    flag = {(0, 0): 1.0, (0, 1): 0.0, (0, 2): 0.0, (1, 0): 1.0, (1, 1): 1.0, (1, 2): float("nan")}
    rows = [{"cell": f"k{k}", "seed": s, "feature_set": f"f{k}", "test_acc": 0.95, "learned_pref": 2.0, "learned_gt": 1.0,
             "true_pref": -5.0, "true_gt": -4.0, "success_pref": 0.5, "success_gt": 0.9, "misidentified": k > 0,
             "behaviour_flag": flag[k, s]} for k in range(2) for s in range(3)]
    pd.DataFrame(rows).to_csv(copy / findings.DATA / "probed.csv", index=False)
    page = copy / "docs" / "studies" / "table1.md"
    page.write_text(page.read_text() + "\n<!-- cells probed by=feature_set -->\n<!-- /cells -->\n")
    findings.write(copy)
    lines = page.read_text().split("<!-- cells probed by=feature_set -->\n")[1].splitlines()
    assert lines[0].endswith("| misidentified | flagged before RL |") and lines[1].count("---") == 9
    assert lines[2].endswith("| 0 of 3 | 1 of 3 |") and lines[3].endswith("| 3 of 3 | 2 of 2 |")
    assert lines[5] == ("Pre-RL behaviour flag against the RL verdict, 5 runs: flagged and misidentified 2, "
                        "flagged and not 1, not flagged yet misidentified 0, neither 2.")
    assert findings.write(copy) == []


def test_a_cell_row_carries_the_behaviour_probes_flag():
    from misreward.studies.runner import _flag

    assert _flag({"flagged": ["spoon_behind_head"]}) == 1.0 and _flag({"flagged": []}) == 0.0
    assert np.isnan(_flag({"error": "behaviour probe: failed"}))


def test_an_export_fills_the_knn_kl_of_cells_diagnosed_before_it_existed(copy):
    # two cells of a Reacher study, stored as a run leaves them: rows naming their stages. c0 was
    # diagnosed before the kNN KL existed, c1 after; PREF's states in c0 sit 3 std off the data's.
    from misreward import tasks
    from misreward.data.trajectories import Trajectories
    from misreward.diagnostics.run import knn_shift, shift_samples

    spec, rng, out = tasks.get("reacher"), np.random.default_rng(0), copy / "runs"
    data = Trajectories(rng.normal(size=(60, 20, spec.dim)), np.zeros((60, 20)), spec.columns)
    pref = Trajectories(rng.normal(3.0, 1.0, size=(60, 20, spec.dim)), np.zeros((60, 20)), spec.columns)
    for kind, name, traj in (("datasets", "d", data), ("rollouts", "p", pref)):
        (out / "stages" / kind / name).mkdir(parents=True)
        traj.save(out / "stages" / kind / name / ("train.npz" if kind == "datasets" else "rollouts.npz"))
    store = out / "results" / "noise"
    store.mkdir(parents=True)
    base = {"study": "noise", "seed": 0, "task": "reacher", "feature_set": "full", "test_acc": 0.95, "learned_pref": 1.0,
            "learned_gt": 0.0, "true_pref": -9.0, "true_gt": -4.0, "random_return": -43.0, "success_pref": 0.1, "success_gt": 0.9}
    pd.DataFrame([{**base, "cell": "c0", "kl_knn": np.nan, "kl_knn_std": np.nan},
                  {**base, "cell": "c1", "kl_knn": 1.5, "kl_knn_std": 0.1}]).to_parquet(store / "c.parquet", index=False)
    stages = {"dataset": "/elsewhere/stages/datasets/d", "pref_eval": "/elsewhere/stages/rollouts/p"}  # a moved root
    (out / "runs" / "noise" / "c0").mkdir(parents=True)
    (out / "runs" / "noise" / "c0" / "results.json").write_text(json.dumps(
        {"config": {"task": "reacher"}, "rows": [{"feature_set": "full", "seed": 0, "stages": stages}]}))

    exported = pd.read_csv(findings.export_study(out, "noise", copy / findings.DATA, fill_knn=True)).set_index("cell")
    expected = knn_shift(*shift_samples(data, pref))
    assert exported.loc["c0", "kl_knn"] == pytest.approx(expected["symmetric"], rel=1e-5) and expected["symmetric"] > 5
    assert exported.loc["c1", "kl_knn"] == 1.5  # measured by diagnose: kept
    assert np.isnan(pd.read_csv(findings.export_study(out, "noise", copy / findings.DATA)).loc[0, "kl_knn"])
    (out / "runs" / "noise" / "c0" / "results.json").unlink()
    with pytest.raises(MisrewardError, match="--fill-knn: no stored run .* for cell c0"):
        findings.export_study(out, "noise", copy / findings.DATA, fill_knn=True)


def test_a_ratio_record_takes_both_ends_from_the_export(copy):
    # the kNN KL with every distractor kept against none, seed means: (20 + 22) / 2 over (9 + 11) / 2 = 2.1
    rows = [{"cell": f"k{k}-s{s}", "seed": s, "distractors_kept": k, "kl_knn": v}
            for k, s, v in ((0, 0, 9.0), (0, 1, 11.0), (8, 0, 20.0), (8, 1, 22.0), (4, 0, 99.0))]
    pd.DataFrame(rows).to_csv(copy / findings.DATA / "shift.csv", index=False)
    recs = json.loads((copy / findings.DATA / "findings.json").read_text())
    rec = next(r for r in recs if r["id"] == 17)
    rec["inputs"] = {"ratio": {"paper": 6.216, "from": {"study": "shift", "x": "distractors_kept", "y": "kl_knn", "num": 8, "den": 0}}}
    rec["recipe"]["paper_recipe"] = True
    (copy / findings.DATA / "findings.json").write_text(json.dumps(recs))
    findings.write(copy)
    rec = next(r for r in json.loads((copy / findings.DATA / "findings.json").read_text()) if r["id"] == 17)
    lo, hi = ratio_interval([20.0, 22.0], [9.0, 11.0])  # each side's seeds resampled on their own
    assert 1 < lo < 2.1 < hi
    assert rec["basis"][0] == (f"ratio 2.10 (kl_knn at distractors_kept = 8 / 0: 21.0 / 10.0, 2 seeds, 95 % {lo:.2f} to {hi:.2f}, "
                               "data/shift.csv) vs the paper's 6.22: smaller")
    assert rec["verdict"] == "weaker"  # the paper's side of 1, more than 2x short of its size
    # seeds on both sides of 1: the paper's own size at the point, yet no direction established
    rows[1]["kl_knn"], rows[3]["kl_knn"] = 40.0, 8.0
    pd.DataFrame(rows).to_csv(copy / findings.DATA / "shift.csv", index=False)
    findings.write(copy)
    rec = next(r for r in json.loads((copy / findings.DATA / "findings.json").read_text()) if r["id"] == 17)
    assert "ratio 0.57 " in rec["basis"][0] and rec["basis"][0].endswith("vs the paper's 6.22: smaller")
    assert rec["verdict"] == "weaker"  # without the interval: opposite, contradicted


def test_a_null_claim_is_judged_inside_each_task_of_the_calibration_set(copy):
    # accuracy ranks PREF's outcome perfectly on task a, not at all on task b
    rows = [{"task": "a", "test_acc": 0.9 + 0.01 * i, "recovered_fraction": 0.1 * i} for i in range(8)] + \
           [{"task": "b", "test_acc": 0.9 + 0.01 * i, "recovered_fraction": (-1) ** i} for i in range(8)]
    pd.DataFrame(rows).to_csv(copy / findings.CALIBRATION, index=False)
    findings.write(copy)
    rec = next(r for r in json.loads((copy / findings.DATA / "findings.json").read_text()) if r["id"] == 30)
    assert rec["basis"][0] == ("a: Spearman of recovered_fraction with test_acc +1.00 (95 % +1.00 to +1.00, 8 rewards, "
                               "calibration): opposite")
    assert rec["basis"][1].startswith("b: Spearman of recovered_fraction with test_acc -0.22") and rec["basis"][1].endswith(": same")
    assert rec["verdict"] == "inconclusive"  # the paper's on one task, not on the other, and not all on the paper's recipe
    pd.DataFrame([r for r in rows if r["task"] == "b"]).to_csv(copy / findings.CALIBRATION, index=False)
    findings.write(copy)
    rec = next(r for r in json.loads((copy / findings.DATA / "findings.json").read_text()) if r["id"] == 30)
    assert rec["verdict"] == "reproduced" and len(rec["basis"]) == 1


def test_a_ratio_between_named_factor_values_within_a_subset(copy):
    rows = [{"cell": f"{t}-{f}", "seed": 0, "teacher": t, "feature_set": f, "kl_knn": v}
            for t, f, v in (("oracle", "causal", 10.0), ("stochastic:beta=1", "causal", 13.0), ("oracle", "full", 99.0))]
    pd.DataFrame(rows).to_csv(copy / findings.DATA / "noisy.csv", index=False)
    recs = json.loads((copy / findings.DATA / "findings.json").read_text())
    rec = next(r for r in recs if r["id"] == 28)
    rec["inputs"] = {"ratio": {"paper": 1.31, "from": {"study": "noisy", "x": "teacher", "y": "kl_knn", "num": "stochastic:beta=1",
                                                       "den": "oracle", "where": {"feature_set": "causal"}}}}
    (copy / findings.DATA / "findings.json").write_text(json.dumps(recs))
    findings.write(copy)
    rec = next(r for r in json.loads((copy / findings.DATA / "findings.json").read_text()) if r["id"] == 28)
    assert rec["basis"][0] == ("ratio 1.30 (kl_knn at teacher = stochastic:beta=1 / oracle, feature_set = causal: 13.0 / 10.0, "
                               "1 seed, data/noisy.csv) vs the paper's 1.31: same")


def test_several_ratios_are_judged_together_and_a_beside_one_only_reported(copy):
    rows = [{"cell": f"{t}-{f}", "seed": 0, "teacher": t, "feature_set": f, "kl_knn": v}
            for t, f, v in (("oracle", "causal", 10.0), ("stochastic:beta=1", "causal", 10.5),
                            ("oracle", "full", 10.0), ("stochastic:beta=1", "full", 13.0))]
    pd.DataFrame(rows).to_csv(copy / findings.DATA / "noisy.csv", index=False)
    recs = json.loads((copy / findings.DATA / "findings.json").read_text())
    rec = next(r for r in recs if r["id"] == 28)

    def ratio(fs, **kw):
        return {"paper": 1.31, "from": {"study": "noisy", "x": "teacher", "y": "kl_knn", "num": "stochastic:beta=1",
                                        "den": "oracle", "where": {"feature_set": fs}}, "label": fs, **kw}
    rec["inputs"] = {"ratio": [ratio("causal"), ratio("full", beside=True)]}
    rec["recipe"]["paper_recipe"] = True
    (copy / findings.DATA / "findings.json").write_text(json.dumps(recs))
    findings.write(copy)
    rec = next(r for r in json.loads((copy / findings.DATA / "findings.json").read_text()) if r["id"] == 28)
    assert rec["basis"][0].startswith("causal: ratio 1.05") and rec["basis"][0].endswith(": smaller")
    assert rec["basis"][1].startswith("full: ratio 1.30") and rec["basis"][1].endswith(": same (beside, not judged)")
    assert rec["verdict"] == "weaker"  # only the judged reading counts
    rec_all = json.loads((copy / findings.DATA / "findings.json").read_text())
    next(r for r in rec_all if r["id"] == 28)["inputs"] = {"ratio": [ratio("causal"), ratio("full")]}
    (copy / findings.DATA / "findings.json").write_text(json.dumps(rec_all))
    findings.write(copy)
    assert next(r for r in json.loads((copy / findings.DATA / "findings.json").read_text()) if r["id"] == 28)["verdict"] == "weaker"
    # an outcome judged in words (an RL result no ratio measures) is judged beside the ratios: with a
    # ratio of the paper's size, the finding is the paper's only where the words say so too
    for judged, verdict in (("same", "reproduced"), ("opposite", "weaker")):
        rec_all = json.loads((copy / findings.DATA / "findings.json").read_text())
        next(r for r in rec_all if r["id"] == 28)["inputs"] = {"outcome": judged, "judged": "PREF as in the paper",
                                                               "ratio": [ratio("full")]}
        (copy / findings.DATA / "findings.json").write_text(json.dumps(rec_all))
        findings.write(copy)
        rec = next(r for r in json.loads((copy / findings.DATA / "findings.json").read_text()) if r["id"] == 28)
        assert rec["basis"][0] == f"{judged}: PREF as in the paper" and rec["basis"][1].endswith(": same")
        assert rec["verdict"] == verdict


def test_a_run_the_paper_reports_only_by_its_reading_is_judged_by_our_verdict(copy):
    # partial observability: the paper's PART spills (misidentified), its FULL feeds; ours from an export
    run = {"test_acc": 0.95, "learned_pref": 60.0, "learned_gt": 10.0, "true_gt": 140.0, "random_return": -115.9,
           "success_gt": 1.0}
    rows = [{"cell": f"{fs}-s{s}", "seed": s, "feature_set": fs, **run, "true_pref": t, "success_pref": w}
            for fs, t, w in (("full", 135.0, 0.98), ("part", -60.0, 0.0)) for s in (0, 1)]
    pd.DataFrame(rows).to_csv(copy / findings.DATA / "feeding_po.csv", index=False)
    recs = json.loads((copy / findings.DATA / "findings.json").read_text())
    rec = next(r for r in recs if r["id"] == 31)
    cell = lambda label, fs, reading: {"label": label, "paper": {"reading": reading}, "ours": {},  # noqa: E731
                                       "ours_from": {"study": "feeding_po", "where": {"feature_set": fs}}}
    rec["inputs"] = {"runs": [cell("FULL", "full", "not misidentified"), cell("PART", "part", "misidentified")]}
    rec["recipe"]["paper_recipe"] = True
    (copy / findings.DATA / "findings.json").write_text(json.dumps(recs))
    findings.write(copy)
    rec = next(r for r in json.loads((copy / findings.DATA / "findings.json").read_text()) if r["id"] == 31)
    assert rec["basis"] == ["FULL: not misidentified (paper: not misidentified), same [data/feeding_po.csv (2 rows)]",
                            "PART: misidentified (paper: misidentified), same [data/feeding_po.csv (2 rows)]"]
    assert rec["verdict"] == "reproduced"
    recs = json.loads((copy / findings.DATA / "findings.json").read_text())
    next(r for r in recs if r["id"] == 31)["inputs"]["runs"][0]["paper"]["reading"] = "feeds"
    (copy / findings.DATA / "findings.json").write_text(json.dumps(recs))
    with pytest.raises(MisrewardError, match="finding 31: a paper reading is 'misidentified' or 'not misidentified'; got 'feeds'"):
        findings.write(copy)


def test_a_study_page_shows_its_findings_rows_as_the_summary_judges_them(copy):
    page = copy / "docs" / "studies" / "klpenalty.md"
    page.write_text(page.read_text() + "\n<!-- findings 38,40-41 -->\nstale\n<!-- /findings -->\nafter\n")
    data = copy / findings.DATA / "findings.json"
    records = json.loads(data.read_text())
    row40 = next(r for r in records if r["id"] == 40)
    row40["ours"] = "a new measurement"
    data.write_text(json.dumps(records, ensure_ascii=False, indent=1) + "\n")
    findings.write(copy)
    block = page.read_text().split("<!-- findings 38,40-41 -->\n")[1].split("\n<!-- /findings -->")[0].splitlines()
    assert [line.split(" | ")[0] for line in block[2:]] == ["| 38", "| 40", "| 41"]
    assert "| a new measurement |" in block[3]
    summary = {line.split(" | ")[0]: line for line in (copy / findings.PAGE).read_text().splitlines() if line.startswith("| 40 |")}
    assert block[3].split(" | ")[-1] == summary["| 40"].split(" | ")[-2] + " |"  # the page's verdict is the summary's
    page.write_text(page.read_text().replace("findings 38,40-41", "findings 38,99"))
    with pytest.raises(MisrewardError, match=r"row\(s\) 99 that findings.json does not have"):
        findings.write(copy)
