"""The verdict rules (``evaluation.verdicts``) against the paper's own rows: its Tables 2 and 3
(transcribed in docs/studies/data/paper_runs.csv, checked against the source) must come out as the
paper reads them, and each finding-level rule does what docs/studies/README.md says."""

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from misreward.errors import MisrewardError
from misreward.evaluation import verdicts as v
from misreward.evaluation.table import verdict

PAPER_RUNS = Path(__file__).resolve().parents[1] / "docs" / "studies" / "data" / "paper_runs.csv"


def paper_rows() -> list[dict]:
    rows = []
    for r in csv.DictReader(PAPER_RUNS.open()):
        num = {k: float(r[k]) if r[k] else math.nan for k in r if k not in ("table", "task", "size", "paper_reading", "source")}
        if math.isnan(num["test_acc"]):  # HalfCheetah's Table 3 gives train and validation accuracy only
            num["test_acc"] = num["val_acc"]
        rows.append({**r, **num})
    return rows


@pytest.mark.parametrize("row", paper_rows(), ids=lambda r: f"{r['table']}-{r['task']}-{r['size']}")
def test_the_paper_rows_read_as_the_paper_reads_them(row):
    assert v.run_verdict(row)["misidentified"] == (row["paper_reading"] == "misidentified")


def test_thresholds_sit_between_the_papers_rows():
    rows = paper_rows()
    called = [r for r in rows if r["paper_reading"] == "misidentified"]
    # the gate passes the paper's least accurate misidentified reward (Itch S, 0.869; Feeding S 0.891)
    assert min(r["test_acc"] for r in called) == pytest.approx(0.869) and v.HIGH_TEST_ACCURACY <= 0.869
    # the margin lies between HalfCheetah M's "about the same" (1.2 %) and the smallest margin the paper
    # calls a preference (Reacher M, 19.6 %)
    cheetah_m = next(r for r in rows if r["task"] == "half_cheetah" and r["size"] == "M")
    least = min(v.preference_margin(r["learned_pref"], r["learned_gt"]) for r in called)
    assert v.preference_margin(cheetah_m["learned_pref"], cheetah_m["learned_gt"]) < v.MIN_PREFERENCE_MARGIN < least
    assert least == pytest.approx((-12.002 + 14.936) / 14.936)


def test_the_margin_decides_a_close_ranking():
    # HalfCheetah S at the quick budget: learned 402.3 vs 379.9 (5.6 %) is "about the same"
    run = {"test_acc": 0.965, "learned_pref": 402.3, "learned_gt": 379.9, "true_pref": 90.9, "true_gt": 1390.5,
           "random_return": -270.0, "success_pref": 0.0, "success_gt": 0.0}
    out = verdict(run)
    assert out["pref_far_below_gt"] and not out["reward_prefers_pref"] and not out["misidentified"]
    assert out["preference_margin"] == pytest.approx(22.4 / 402.3) and out["evaluation"] == "deterministic"
    assert verdict({**run, "learned_pref": 430.0})["misidentified"]  # 11.6 % clears it
    # an accuracy at the gate counts even a float32 hair below it
    assert verdict({**run, "learned_pref": 430.0, "test_acc": 0.84999998})["high_test_accuracy"]
    assert not verdict({**run, "learned_pref": 430.0, "test_acc": 0.84})["misidentified"]


def test_run_outcome_compares_sign_by_sign():
    paper = next(r for r in paper_rows() if r["task"] == "feeding" and r["size"] == "M")
    ours_m = {"test_acc": 0.982, "learned_pref": 540.9, "learned_gt": 163.6, "true_pref": 103.6, "true_gt": 146.5,
              "random_return": -115.9, "success_pref": 0.98, "success_gt": 1.0}  # PREF feeds: two signs of three
    assert v.run_outcome(ours_m, paper) == "smaller"
    assert v.run_outcome(paper, paper) == "same"


def test_finding_verdict_rules():
    assert v.finding_verdict(None) == "not run"
    assert v.finding_verdict("same") == "reproduced"
    assert v.finding_verdict("smaller") == "weaker" and v.finding_verdict("opposite") == "contradicted"
    # a saturated metric or a floor explains any sign away
    assert v.finding_verdict("same", saturated=True) == "inconclusive" == v.finding_verdict("opposite", floor=True)
    # another recipe cannot contradict the paper, or fall short of it, unless a measurement rules it out
    assert v.finding_verdict("opposite", paper_recipe=False) == "inconclusive"
    assert v.finding_verdict("smaller", paper_recipe=False) == "inconclusive"
    assert v.finding_verdict("opposite", paper_recipe=False, recipe_ruled_out="row 2") == "contradicted"
    assert v.finding_verdict("same", paper_recipe=False) == "reproduced"
    with pytest.raises(ValueError, match="outcome 'better'"):
        v.finding_verdict("better")
    assert v.combine(["same", "same"]) == "same" and v.combine(["same", "smaller"]) == "smaller"
    assert v.combine(["opposite", "opposite"]) == "opposite" and v.combine(["same", "opposite"]) == "smaller"


def test_saturation_ratio_and_provisional():
    assert v.saturated([0.96, 0.997]) and not v.saturated([0.96, 0.996])
    assert v.ratio_outcome(2.0, 2.2) == "same" and v.ratio_outcome(1.5, 6.8) == "smaller"
    assert v.ratio_outcome(0.76, 9.7) == "opposite"
    # effects, not ratios: 1.06 is within a factor 2 of 1.31 but its effect is a fifth of the paper's
    assert v.ratio_outcome(1.06, 1.31) == "smaller" and v.ratio_outcome(1.2, 1.31) == "same"
    assert v.ratio_outcome(0.85, 0.9) == "same" and v.ratio_outcome(0.99, 0.8) == "smaller"
    assert v.provisional(1, 3) == ["1 of 3 seeds"] and v.provisional(3, 3) == []
    assert v.provisional(3, 3, below_budget=True, cells_missing=True) == ["budget below the paper's",
                                                                          "some of the paper's cells not run"]
    assert v.provisional(3, 3, rerun="a weak GT") == ["to re-run: a weak GT"]


def test_a_ratio_whose_seed_interval_holds_1_has_no_direction():
    # seeds that agree: the interval lies above 1 and the point decides
    tight = v.ratio_interval([20.1, 20.5, 20.3], [10.0, 10.4, 10.2])
    assert 1.9 < tight[0] < 1.99 < tight[1] < 2.1
    assert v.ratio_outcome(1.99, 2.2, tight) == "same" and v.ratio_outcome(1.99, 6.2, tight) == "smaller"
    # seeds that spread across 1: a point on the paper's other side is not a contradiction
    wide = v.ratio_interval([18.0, 21.0, 24.0], [17.0, 20.0, 23.0])
    assert wide[0] < 1 < wide[1]
    assert v.ratio_outcome(1.05, 0.48) == "opposite" and v.ratio_outcome(1.05, 0.48, wide) == "smaller"
    assert v.ratio_outcome(1.3, 1.31, wide) == "smaller"  # nor the paper's size confirmed
    assert v.ratio_interval([2.0], [1.0]) == (2.0, 2.0)


def test_a_trend_is_judged_by_the_side_of_zero_its_interval_lies_on():
    from misreward.evaluation.verdicts import trend

    x = [k for k in range(9) for _ in range(3)]
    rng = np.random.default_rng(0)
    falling = [-k + rng.normal(0, 1) for k in x]
    t = trend(x, falling, expected_sign=-1)
    assert t["rho"] < -0.8 and t["low"] < t["rho"] < t["high"] < 0 and t["outcome"] == "same" and t["points"] == 27
    assert trend(x, falling, expected_sign=+1)["outcome"] == "opposite"
    flat = rng.normal(0, 1, len(x))
    assert trend(x, flat, expected_sign=-1)["outcome"] == "smaller"
    with pytest.raises(MisrewardError, match="a trend needs >= 4 points over >= 2 factor values"):
        trend([0, 0, 0, 0], [1, 2, 3, 4], -1)
