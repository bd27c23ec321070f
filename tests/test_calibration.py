"""The calibration of the pre-RL signals: the collector on a tiny real study (SAC, real env, real
reward training and probes), the statistics against scipy's, leave-one-task-out refusing what it
cannot score, ``calibrate fit``'s table, plot and rule, and the probability line of ``misreward check``."""

import json
import math

import numpy as np
import pytest
from scipy import stats

from misreward import cli
from misreward.diagnostics import calibration as cal
from misreward.errors import MisrewardError
from misreward.evaluation.verdicts import run_verdict
from misreward.studies import load_results, run_study
from misreward.studies.calibration import collect

from test_studies import tiny


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """A tiny distractors study, 4 cells: `full` and `causal`, and 8 and 0 distractors kept (the same
    rewards and PREF policies as `full` and `causal`)."""
    root = tmp_path_factory.mktemp("calib")
    res = run_study("distractors", root, base=tiny(), workers=0, diagnostics=False,
                    overrides={"size": [12], "distractors_kept": [0, 8]})
    assert res.ok and len(res.finished) == 4
    return root


@pytest.fixture(scope="module")
def collected(study, tmp_path_factory):
    out = tmp_path_factory.mktemp("csv")
    csv, cache = out / "calibration.csv", out / "cache"
    foreign = {c: "" for c in cal.COLUMNS}  # a row of another machine, whose stages are gone
    foreign.update(key="aaaaaaaaaaaa:bbbbbbbbbbbb", task="feeding", misidentified="True", pref_far_below_gt="True", recovered_fraction="0.1")
    cal.write_rows(csv, [foreign])
    res = collect([study], csv, members=2, bootstrap=100, epic_samples=1024, cache=cache)
    return csv, cache, res


def synthetic(rng, task: str, n: int, rate: float) -> list[dict]:
    """Rows with the collector's columns whose signals depend on the verdict as a pre-RL signal might."""
    rows = []
    for i in range(n):
        y = bool(rng.random() < rate)
        rows.append({"key": f"{task}-{i}", "task": task, "study": "synthetic", "feature_set": "full", "n_features": int(rng.choice([5, 13])),
                     "misidentified": y, "pref_far_below_gt": y, "recovered_fraction": (0.2 if y else 0.9) + 0.1 * rng.normal(),
                     "behaviour_flag": float(rng.random() < (0.7 if y else 0.2)), "behaviour_margin": rng.normal(y - 0.5),
                     "probe_score": rng.normal(2 * y + 1, 1.5), "epic_rewl": rng.normal(0.45 + 0.1 * y, 0.1),
                     "test_acc": rng.normal(0.85, 0.1), "probe_off_support": rng.random(), "distractor_share": rng.random() * 0.8,
                     "ensemble_disagreement": rng.normal(1 + 0.5 * y, 0.3)})
    return rows


# -- the collector ------------------------------------------------------------------------------
def test_collector_measures_each_reward_once_with_the_projects_verdict(study, collected):
    csv, cache, res = collected
    # 4 cells, 2 rewards: k = 8 is `full`, k = 0 is `causal` (same reward and PREF stages)
    assert res["added"] == 2 and res["skipped"] == {"the same reward and PREF as another cell": 2} and res["rows"] == 3
    rows = {r["feature_set"]: r for r in cal.read_rows(csv) if r["study"] == "distractors"}
    assert len(rows) == 2 and any(r["key"] == "aaaaaaaaaaaa:bbbbbbbbbbbb" for r in cal.read_rows(csv))  # the foreign row is kept
    df = load_results(study, "distractors")
    for r in rows.values():
        cell = df[df.cell == r["cell"]].iloc[0]
        stages = json.loads(cell["stages"])
        assert r["key"] == f"{r['reward_stage']}:{r['pref_stage']}" and stages["reward"].endswith(r["reward_stage"])
        v = run_verdict(cell.to_dict())
        assert r["misidentified"] == str(bool(cell["misidentified"])) == str(v["misidentified"])
        assert float(r["recovered_fraction"]) == pytest.approx(v["recovered_fraction"])
        assert float(r["true_gap"]) == pytest.approx(cell["true_gt"] - cell["true_pref"])
        assert 0 <= float(r["test_acc"]) <= 1 and 0 <= float(r["epic_rewl"]) <= 1 and 0 <= float(r["probe_off_support"]) <= 1
        assert r["behaviour_flag"] in ("0.0", "1.0") and math.isfinite(float(r["probe_score"]))
        assert float(r["ensemble_disagreement"]) > 0 and r["members"] == "2"
    causal = next(r for fs, r in rows.items() if fs == "causal")
    full = next(r for fs, r in rows.items() if fs != "causal")
    assert causal["n_features"] == "5" and full["n_features"] == "13"
    assert float(causal["distractor_share"]) == 0.0 and 0 < float(full["distractor_share"]) < 1
    # the ensemble's other member and its alignment are cached stages, outside the study's root
    stages = lambda kind: [d for d in (cache / kind).iterdir() if not d.name.startswith(".")]  # noqa: E731 (not the rewards' training states)
    assert len(stages("rewards")) == 2 and len(stages("ensembles")) == 2
    assert not (study / "stages" / "ensembles").exists()
    again = collect([study], csv, members=2, bootstrap=100, epic_samples=1024, cache=cache)
    assert again["added"] == 0 and again["kept"] == 2 and again["rows"] == 3
    cheaper = collect([study], csv, members=0, bootstrap=100, epic_samples=1024, cache=cache)  # no ensemble asked
    assert cheaper["added"] == 0 and cheaper["kept"] == 2  # the ensemble's disagreement stays
    assert all(float(r["ensemble_disagreement"]) > 0 for r in cal.read_rows(csv) if r["study"] == "distractors")


def test_collector_skips_what_it_cannot_measure(study, tmp_path):
    import shutil

    moved = tmp_path / "moved"
    shutil.copytree(study / "runs", moved / "runs")  # the runs without their stages, as on another machine
    for path in (moved / "runs").rglob("results.json"):
        path.write_text(path.read_text().replace(str(study), str(tmp_path / "gone")))
    res = collect([moved], tmp_path / "c.csv", members=0)
    assert res == {"added": 0, "kept": 0, "skipped": {"stages missing (reward, dataset, pref)": 4}, "rows": 0}
    with pytest.raises(MisrewardError, match="K >= 2"):
        collect([study], tmp_path / "c.csv", members=1)
    with pytest.raises(MisrewardError, match="does not exist"):
        collect([tmp_path / "nowhere"], tmp_path / "c.csv")


# -- statistics ---------------------------------------------------------------------------------
def test_auc_balanced_accuracy_and_bootstrap_against_scipy():
    rng = np.random.default_rng(3)
    y = rng.random(40) < 0.4
    s = np.round(rng.normal(y * 0.8, 1.0), 1)  # rounded: ties between classes count half
    u = stats.mannwhitneyu(s[y], s[~y]).statistic
    assert cal.auc(s, y) == pytest.approx(u / (y.sum() * (~y).sum()), abs=1e-12)
    assert cal.auc([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1]) == 0.75 and math.isnan(cal.auc([1, 2], [1, 1]))
    assert cal.balanced_accuracy([1, 1, 0, 0, 0], [1, 0, 0, 0, 1]) == pytest.approx((1 / 2 + 2 / 3) / 2)
    assert math.isnan(cal.balanced_accuracy([1, 0], [0, 0]))
    assert cal.spearman(s, -s) == pytest.approx(-1) and math.isnan(cal.spearman([1, 1, 1], [1, 2, 3]))
    x = rng.normal(size=200)
    lo, hi = cal.bootstrap_interval(np.mean, x, n=2000, seed=1)
    ref = stats.bootstrap((x,), np.mean, n_resamples=2000, method="percentile", rng=np.random.default_rng(1)).confidence_interval
    assert lo == pytest.approx(ref.low, abs=0.02) and hi == pytest.approx(ref.high, abs=0.02) and lo < x.mean() < hi
    assert all(math.isnan(v) for v in cal.bootstrap_interval(lambda a: math.nan, x, n=100))  # never defined: no interval


def test_logistic_fit_recovers_a_known_slope_and_survives_separation():
    rng = np.random.default_rng(0)
    x = rng.normal(2.0, 3.0, size=(4000, 2))
    y = rng.random(4000) < 1 / (1 + np.exp(-(0.8 * x[:, 0] - 1.0)))  # the second column does nothing
    m = cal.fit_logistic(x, y, l2=1e-6)
    slope = np.array(m["coef"]) / np.array(m["scale"])  # back in raw units; class weights move the intercept only
    assert slope[0] == pytest.approx(0.8, abs=0.08) and abs(slope[1]) < 0.05
    sep = cal.fit_logistic([[0.0], [1.0], [2.0], [3.0]], [0, 0, 1, 1])  # separable: the L2 term keeps it finite
    assert 0 < sep["coef"][0] < 5 and cal.predict(sep, [[3.0]])[0] > 0.5 > cal.predict(sep, [[0.0]])[0]
    const = cal.fit_logistic([[1.0, 0.0], [1.0, 1.0], [1.0, 2.0], [1.0, 3.0]], [0, 0, 1, 1])
    assert const["coef"][0] == 0.0  # a constant signal says nothing
    with pytest.raises(MisrewardError, match="both classes"):
        cal.fit_logistic([[0.0], [1.0]], [1, 1])


def test_leave_one_task_out_refuses_a_task_with_one_class():
    rng = np.random.default_rng(0)
    rows = synthetic(rng, "reacher", 14, 0.5) + synthetic(rng, "feeding", 12, 0.5) + synthetic(rng, "lunar_lander", 6, 0.0)
    folds = cal.leave_one_task_out(rows, ["probe_score"])
    assert folds["lunar_lander"]["why"] == "one class: 0 of 6 misidentified" and math.isnan(folds["lunar_lander"]["auc"])
    assert folds["lunar_lander"]["p"] is not None and folds["reacher"]["why"] is None and 0 <= folds["reacher"]["auc"] <= 1
    res = cal.calibrate(rows, n_boot=200)
    strong, noise = res["rules"]["probe_score"], res["rules"]["distractor_share"]
    assert strong["auc"]["low"] <= strong["auc"]["value"] <= strong["auc"]["high"] and strong["auc"]["value"] > 0.7
    assert strong["coef"]["probe_score"] > 0 and noise["auc"]["value"] < strong["auc"]["value"]
    assert strong["n"] == len(rows) and "combined (check's signals)" in res["rules"] and "combined (all signals)" in res["rules"]
    text = cal.markdown(res)
    assert "| lunar_lander | 6 | 0 | 6 |" in text and text.count("n/a (one class: 0 of 6 misidentified)") == len(res["rules"])
    # a task whose others hold one verdict only gets no prediction at all; one task alone, no pooled score
    two = synthetic(rng, "reacher", 8, 0.5) + synthetic(rng, "hopper", 8, 0.0)
    folds = cal.leave_one_task_out(two, ["probe_score"])
    assert folds["reacher"]["p"] is None and folds["reacher"]["why"] == "the other tasks hold one verdict only (0 of 8 misidentified)"
    only = cal.score(synthetic(rng, "reacher", 10, 0.5), ["probe_score"], n_boot=50)
    assert only["why"] == "held-out predictions for 0 task(s)" and math.isnan(only["auc"]["value"])


def test_fit_writes_the_table_between_markers_the_plot_and_the_rule(tmp_path, capsys):
    rng = np.random.default_rng(1)
    rows = synthetic(rng, "reacher", 12, 0.5) + synthetic(rng, "feeding", 10, 0.5)
    csv = cal.write_rows(tmp_path / "calibration.csv", [{k: str(v) for k, v in r.items()} for r in rows])
    page = tmp_path / "probes.md"
    page.write_text("# Probes\n\nbefore\n<!-- calibration -->\nold table\n<!-- /calibration -->\nafter\n")
    argv = ["calibrate", "fit", str(csv), "--table", str(page), "--figure", str(tmp_path / "fig" / "rel.png"),
            "--rule", str(tmp_path / "rule.json"), "--bootstrap", "100"]
    assert cli.main(argv) == 0
    text = page.read_text()
    assert text.startswith("# Probes\n\nbefore\n<!-- calibration -->\nGenerated by `misreward calibrate fit") and text.endswith("<!-- /calibration -->\nafter\n")
    assert "old table" not in text and "![reliability of the combined rule](fig/rel.png)" in text and "| probe_score | + |" in text
    assert (tmp_path / "fig" / "rel.png").stat().st_size > 5000
    rule = cal.load_rule(tmp_path / "rule.json")
    assert rule["signals"] == list(cal.CHECK_SIGNALS) and rule["rows"] == 22 and set(rule["tasks"]) == {"feeding", "reacher"}
    assert rule["tasks"]["reacher"]["features"] == [5, 13] and rule["ranges"]["test_acc"][0] < rule["ranges"]["test_acc"][1]
    assert cal.too_small(rule) is None
    with pytest.raises(MisrewardError, match="not a calibration rule"):
        (tmp_path / "bad.json").write_text("{}")
        cal.load_rule(tmp_path / "bad.json")
    assert cli.main(["calibrate", "fit", str(tmp_path / "missing.csv")]) != 0
    assert "no calibration CSV" in capsys.readouterr().err


# -- check's trust line -------------------------------------------------------------------------
def test_check_prints_the_calibrated_probability_and_its_coverage(study, collected, tmp_path, capsys):
    csv, _, _ = collected
    real = [r for r in cal.read_rows(csv) if r["study"] == "distractors"]  # the tiny study's rewards
    rng = np.random.default_rng(2)
    rows = real + synthetic(rng, "reacher", 10, 0.5) + synthetic(rng, "feeding", 12, 0.5)
    rule = cal.write_rule(cal.fit_rule(rows, n_boot=100), tmp_path / "rule.json")
    reward = study / "stages" / "rewards" / next(r["reward_stage"] for r in real if r["feature_set"] != "causal")
    argv = ["check", "--task", "reacher", "--reward", str(reward), "--size", "12", "--expert-steps", "1500",
            "--out", str(study), "--name", "trust"]
    assert cli.main([*argv, "--calibration", str(rule)]) == 0
    out = capsys.readouterr().out
    seed = json.loads((study / "runs" / "trust" / "check.json").read_text())["seeds"][0]
    trust = seed["calibration"]
    assert 0 < trust["probability"] < 1 and f"calibration: P(misidentified after RL) = {trust['probability']:.2f}" in out
    assert "fitted on 24 rewards with RL outcomes" in out and "of feeding, reacher; leave-one-task-out AUC" in out
    again = cal.trust(trust["signals"], "reacher", 13, cal.load_rule(rule))
    assert again["probability"] == pytest.approx(trust["probability"]) and again["outside"] == trust["outside"]
    assert ("within the calibration's coverage" in out) == (not trust["outside"])
    loto = cal.load_rule(rule)["loto"]["auc"]
    assert ("its interval holds 0.5: on a held-out task the rule did no better than chance" in out) == (loto["low"] <= 0.5)
    sure = {**cal.load_rule(rule), "loto": {"auc": {"value": 0.9, "low": 0.8, "high": 0.97}}}
    assert "no better than chance" not in cal.trust(trust["signals"], "reacher", 13, sure)["line"]
    # outside the calibration: another task, a signal beyond every calibrated value
    far = cal.trust({**trust["signals"], "probe_score": 1e3}, "lunar_lander", 13, cal.load_rule(rule))
    assert "task lunar_lander is not among the calibrated (feeding, reacher)" in far["line"]
    assert any(o.startswith("probe_score 1e+03 outside the calibrated") for o in far["outside"]) and far["line"].endswith("(an extrapolation)")
    small = cal.fit_rule(real + synthetic(rng, "feeding", 8, 0.5), n_boot=20)
    assert cal.trust(trust["signals"], "reacher", 13, small)["probability"] is None
    assert "calibration set too small (10 rewards over 2 task(s)" in cal.trust(trust["signals"], "reacher", 13, small)["line"]
    # without --calibration, the package's own rule (docs/probes.md's set) or one line saying there is none
    shipped = cal.load_rule()
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert (f"fitted on {shipped['rows']} rewards with RL outcomes" in out) if shipped else \
        ("calibration: none shipped with this package" in out)
    assert cli.main([*argv, "--calibration", str(tmp_path / "none.json")]) != 0
    assert "no calibration rule at" in capsys.readouterr().err


def test_a_signal_alone_is_read_inside_each_task_in_its_fixed_direction():
    from misreward.diagnostics import calibration as C

    rows = [{"task": "a", "misidentified": str(m), "pref_far_below_gt": str(m), "recovered_fraction": "0.5",
             "test_acc": str(acc), "epic_rewl": str(e)}
            for m, acc, e in ((True, 0.90, 0.3), (True, 0.92, 0.1), (False, 0.99, 0.2), (False, 0.97, 0.05))]
    rows += [{"task": "b", "misidentified": "True", "pref_far_below_gt": "True", "recovered_fraction": "0.1",
              "test_acc": "0.9", "epic_rewl": "nan"}]
    got = C.within_task(rows, ["test_acc", "epic_rewl"], n_boot=200)
    assert got["test_acc"]["a"]["value"] == 1.0  # lower accuracy suspects: both misidentified below both others
    assert got["epic_rewl"]["a"]["value"] == 0.75  # 3 of the 4 (misidentified, not) pairs ordered
    assert got["test_acc"]["b"]["why"] == "1 of 1 misidentified" and got["epic_rewl"]["b"]["why"] == "not measured"


def test_rows_whose_pref_optimised_more_than_the_reward_are_named_and_left_out():
    from misreward import pipeline
    from misreward.studies.calibration import variant

    base = pipeline.preset("quick")
    assert variant(base) is None
    for overrides, why in (({"kl_penalty": 1.0}, "KL penalty"), ({"orpo.lam": 0.1}, "ORPO"),
                           ({"iterations": 2}, "online rounds"), ({"ensemble.members": 3}, "reward ensemble")):
        assert variant(pipeline.preset("quick", **overrides)) == why
