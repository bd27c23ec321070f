"""Studies for real at test size: definitions, in-process cells sharing cached stages, the Parquet
store, aggregation, a small Ray sweep with a failing cell, and a sweep killed mid-way and rerun."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest

from misreward import cli, pipeline
from misreward.errors import MisrewardError
from misreward.policy.config import RLConfig
from misreward.reward.train import RewardConfig
from misreward.studies import (STUDIES, bootstrap_ci, build_cells, get_study, iqm, load_results, load_study_file, run_study,
                               summarize, summary)
from misreward.studies import store
from misreward.studies.definitions import select_blocks
from misreward.pipeline.plan import plan_configs

TINY = dict(size=12, n_val=6, n_test=6, eval_episodes=4, expert=RLConfig("sac", 1500), rl=RLConfig("sac", 1500),
            reward=RewardConfig(max_epochs=5))
DIAG = {"bootstrap": 50, "epic_samples": 512, "kl_trajectories": 20}
TINY_JSON = {"size": 12, "n_val": 6, "n_test": 6, "eval_episodes": 4, "expert": {"algo": "sac", "steps": 1500},
             "rl": {"algo": "sac", "steps": 1500}, "reward": {"max_epochs": 5}}


def tiny(**kw):
    return pipeline.preset("quick", **{**TINY, **kw})


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return tmp_path_factory.mktemp("studies")


# -- definitions --------------------------------------------------------------------------------
def test_builtin_studies_have_the_papers_cells():
    counts = {name: len(build_cells(s, "quick")) for name, s in STUDIES.items()}
    assert counts == {"table1": 9, "distractors": 2 * 2 + 9, "capacity": 2 * 6, "noise": 2 * 5, "partial": 2, "complex": 4 + 2 + 2,
                      "datagen": 2 * 2, "klpenalty": 5, "iterative": 2 * 2,
                      "mitigations": 3 * (1 + 6 + 3 + 1 + 4 + 1)}  # its own preset and 3 seeds
    assert len(build_cells(STUDIES["noise"], "paper")) == 30  # the paper preset's three seeds
    assert len(build_cells(STUDIES["table1"], "quick", task="reacher", seeds=2)) == 3 * 2
    sens = [c for c in build_cells(STUDIES["distractors"], "quick") if c.block == "sensitivity"]
    assert [c.factors["distractors_kept"] for c in sens] == list(range(9))
    from misreward import tasks

    spec = tasks.get("reacher")
    widths = [len(spec.resolve(c.cfg.feature_sets[0])) for c in sens]
    assert widths == [5 + k for k in range(9)]  # causal (5 columns) + k distractor columns
    assert list(spec.resolve(sens[-1].cfg.feature_sets[0])) == list(spec.resolve("full"))
    cap = {c.cfg.reward.hidden for c in build_cells(STUDIES["capacity"], "quick")}
    assert () in cap and (256, 256, 256, 256) in cap
    assert {c.cfg.task for c in build_cells(STUDIES["partial"], "quick")} == {"feeding"}
    complex_cells = build_cells(STUDIES["complex"], "paper")
    assert [c.key for c in complex_cells if c.block == "features"] == \
        [c.key for c in build_cells(select_blocks(STUDIES["complex"], ["features"]), "paper")]  # --block features
    assert sorted(c.cfg.feature_sets[0] for c in complex_cells if c.block == "features") == \
        sorted(["full", "causal", "causal_scratched", "full_scratched"] * 3)
    # Fig. 7a-b: without `scratched`, smaller data and larger rewards than the L, 128x64 cell
    assert {(c.cfg.feature_sets[0], c.cfg.size, c.cfg.reward.hidden) for c in complex_cells if c.block != "features"} == {
        ("causal", "S", (128, 64)), ("causal", "M", (128, 64)), ("causal", "L", (256,) * 3), ("causal", "L", (256,) * 4)}
    # settings change every cell's budget and keep each task's own algorithm (SAC for Reacher, PPO for the assistive tasks)
    budget = build_cells(STUDIES["table1"], "paper", seeds=1, settings={"rl": {"steps": 120_000}})
    assert {(c.cfg.task, c.cfg.rl.algo, c.cfg.rl.steps) for c in budget} == {
        ("reacher", "sac", 120_000), ("feeding", "ppo", 120_000), ("itch_scratching", "ppo", 120_000)}
    assert {c.cfg.expert.steps for c in budget if c.cfg.task == "reacher"} == {1_000_000}


def test_bad_studies_fail_with_one_line(tmp_path, capsys):
    with pytest.raises(MisrewardError, match="unknown study 'nope'"):
        get_study("nope")
    cases = {"notjson.json": "{oops", "list.json": "[1]", "factor.json": json.dumps({"factors": {"colour": ["red"]}}),
             "empty.json": json.dumps({"factors": {"size": []}}), "both.json": json.dumps({"factors": {}, "blocks": []}),
             "key.json": json.dumps({"factors": {"size": ["S"]}, "sedes": 2}),
             "base.json": json.dumps({"factors": {"size": ["S"]}, "base": {"nope": 1}}),
             "fs.json": json.dumps({"factors": {"feature_set": ["no_such_set"]}})}
    for name, text in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(MisrewardError) as e:
            build_cells(get_study(str(tmp_path / name)))
        assert "\n" not in str(e.value), name
    assert cli.main(["study", str(tmp_path / "factor.json"), "--workers", "0", "--out", str(tmp_path)]) == 2
    assert cli.main(["study", "noise", "--factor", "teacher=bogus", "--workers", "0", "--out", str(tmp_path)]) == 2
    with pytest.raises(MisrewardError, match=r"expert.steps must be an integer in \[1, 10000000000\]; got 0"):
        build_cells(STUDIES["noise"], settings={"expert": {"steps": 0}})
    with pytest.raises(MisrewardError, match="does not cross rl_steps"):  # not silently ignored
        build_cells(STUDIES["table1"], "paper", task="reacher", overrides={"rl_steps": [120000]})
    assert cli.main(["study", "complex", "--block", "feature", "--plan", "--out", str(tmp_path)]) == 2
    capsys.readouterr()
    assert cli.main(["study", "list"]) == 0  # where a user finds the labels --block takes
    assert "Blocks (--block): features, data, capacity." in capsys.readouterr().out
    with pytest.raises(MisrewardError, match="has no block 'bars'; its blocks: none with a label"):
        select_blocks(STUDIES["table1"], ["bars"])


def test_bootstrap_and_iqm():
    assert bootstrap_ci([2.0]) == (2.0, 2.0, 2.0)
    m, lo, hi = bootstrap_ci([0.0, 1.0, 2.0, 3.0, 4.0])
    assert m == 2.0 and 0.0 < lo < 2.0 < hi < 4.0
    assert bootstrap_ci([0.0, 1.0, 2.0, 3.0, 4.0]) == (m, lo, hi)  # seeded
    wide, narrow = bootstrap_ci([0, 10, 20]), bootstrap_ci([9, 10, 11])
    assert wide[2] - wide[1] > 5 * (narrow[2] - narrow[1])
    assert iqm([1, 2, 3, 4, 100, -100, 2.5, 3.5]) == pytest.approx(np.mean([2, 2.5, 3, 3.5]))
    import pandas as pd

    s = summarize(pd.DataFrame({"g": ["a", "a", "b"], "seed": [0, 1, 0], "x": [1.0, 3.0, 5.0]}), ["g"], ["x"])
    assert list(s["g"]) == ["a", "b"] and list(s["x"]) == [2.0, 5.0] and list(s["n_seeds"]) == [2, 1]
    assert s.loc[1, "x_low"] == s.loc[1, "x_high"] == 5.0


# -- studies in-process -------------------------------------------------------------------------
def test_distractors_study_runs_and_shares_stages(root):
    res = run_study("distractors", root, base=tiny(), workers=0, diagnostics=DIAG,
                    overrides={"size": [12], "distractors_kept": [0, 8]})
    assert res.ok and len(res.finished) == 4 and not res.skipped
    df = load_results(root, "distractors")
    assert len(df) == 4 and set(df["block"]) == {"bars", "sensitivity"}
    for col in ("test_acc", "true_pref", "true_gt", "epic_rewl", "epic_rl", "kl", "kl_knn", "kl_knn_std", "seconds"):
        assert df[col].notna().all(), col
    assert ((df["test_acc"] >= 0) & (df["test_acc"] <= 1)).all() and (df["true_gt"] < 0).all()
    assert (df["epic_rewl"] >= 0).all() and (df["epic_rl"] <= 1).all()
    stages = {r.group: json.loads(r.stages) for r in df.itertuples()}
    # k = 8 distractor columns kept is the full feature set: the same reward and PREF stages;
    # k = 0 is the causal set; every cell shares one dataset and one GT policy.
    assert stages["12 · 8"]["reward"] == stages["12 · full"]["reward"]
    assert stages["12 · 0"]["pref"] == stages["12 · causal"]["pref"]
    assert len({s["dataset"] for s in stages.values()}) == 1 and len({s["gt"] for s in stages.values()}) == 1
    assert df.loc[df.group == "12 · 8", "true_pref"].item() == df.loc[df.group == "12 · full", "true_pref"].item()
    s = summary(root, "distractors")
    assert len(s) == 4 and {"true_pref_low", "true_pref_high", "epic_rl_iqm"} <= set(s.columns)

    again = run_study("distractors", root, base=tiny(), workers=0, overrides={"size": [12], "distractors_kept": [0, 8]})
    assert sorted(again.skipped) == sorted(res.finished) and not again.finished


def test_plan_counts_shared_stages_once_and_sees_the_cache(root, tmp_path, capsys):
    cells = build_cells(STUDIES["distractors"], base=tiny(), overrides={"size": [12], "distractors_kept": [0, 8]})
    configs = [c.cfg for c in cells]
    # 4 cells; k = 8 is `full` and k = 0 is `causal`, and the expert is also GT: 3 policies, 2 rewards.
    fresh = plan_configs(tmp_path / "stages", configs)
    assert len(fresh.policies) == 3 and len(fresh.rewards) == 2 and not any(fresh.rewards.values())
    assert sorted(p.role for p in fresh.policies.values()) == ["PREF", "PREF", "expert"]
    assert fresh.steps_left() == {("reacher", "sac"): 3 * 1500}
    expert = next(p for p in fresh.policies.values() if p.role == "expert")
    pieces = expert.directory.parent / f".{expert.directory.name}.pieces"
    pieces.mkdir(parents=True)
    (pieces / "pieces.json").write_text(json.dumps([{"steps": 500, "num_timesteps": 500, "seconds": 1.0}]))
    reward = tmp_path / "stages" / "rewards" / f".{sorted(fresh.rewards)[0]}.pieces"  # a reward's saved epochs
    reward.mkdir(parents=True)
    (reward / "training.json").write_text(json.dumps([{"fit": 0, "epoch": 1}]))
    # a PPO member within its piece: its rollout's steps count, not its (no) finished pieces
    (pieces / "rollout.json").write_text(json.dumps({"piece": 1, "num_timesteps": 800}))
    partly = plan_configs(tmp_path / "stages", configs)
    assert partly.steps_left() == {("reacher", "sac"): 3 * 1500 - 800}
    assert "(1 partly)" in partly.lines(tmp_path / "stages")[0] and "0 trained (1 more partly)" in partly.lines(tmp_path / "stages")[0]
    # The distractors test above trained exactly these stages under root.
    cached = plan_configs(root / "stages", configs)
    assert all(p.done for p in cached.policies.values()) and all(cached.rewards.values())
    assert cached.steps_left() == {} and set(cached.policies) == set(fresh.policies)
    # The CLI on a JSON study: the same plan, and the measured speed of this cache's policies.
    spec = tmp_path / "mine.json"
    spec.write_text(json.dumps({"name": "mine", "seeds": 1, "base": TINY_JSON, "factors": {"feature_set": ["full", "causal", "causal+vel_0"]}}))
    assert cli.main(["study", str(spec), "--plan", "--out", str(root), "--workers", "2"]) == 0
    out = capsys.readouterr().out
    assert "3 cells, 0 finished before, 3 to run" in out and "to train: 1 PREF" in out
    assert "4 RL policies: 3 trained, 1 to train" in out and "3 reward models: 2 trained" in out
    assert "1,500 env steps left" in out and "core-hours at" in out and "median of 3 finished sac reacher" in out


def test_noise_and_table1_studies_in_one_store(root):
    res = run_study("noise", root, base=tiny(), workers=0, diagnostics=False,
                    overrides={"teacher": ["oracle", "mistakes:eps=0.3"], "feature_set": ["causal"]})
    assert res.ok and len(res.finished) == 2
    t1 = run_study("table1", root, task="reacher", base=tiny(), workers=0, diagnostics=False, overrides={"size": [12]})
    assert t1.ok and len(t1.cells) == 1
    df = load_results(root)
    assert set(df["study"]) == {"distractors", "noise", "table1"}
    noise = df[df.study == "noise"].set_index("teacher")
    assert noise.loc["oracle", "mislabel_rate"] == 0.0
    assert 0.15 < noise.loc["mistakes:eps=0.3", "mislabel_rate"] < 0.45  # ~30% of the labels flipped
    assert np.isnan(noise.loc["oracle", "epic_rl"])  # diagnostics were off for this study
    # table1's only cell (reacher, size 12, full) is the distractors study's full cell: same stages.
    t1_stages = json.loads(df[df.study == "table1"].iloc[0]["stages"])
    d_full = json.loads(df[(df.study == "distractors") & (df.group == "12 · full")].iloc[0]["stages"])
    assert t1_stages["pref"] == d_full["pref"]


def test_screen_trains_only_the_rewards_and_probes_them_before_rl(root, capsys, tmp_path, monkeypatch):
    study_file = root / "screened.json"
    study_file.write_text(json.dumps({"name": "screened", "seeds": 1, "base": TINY_JSON,
                                      "factors": {"feature_set": ["full"], "teacher": ["oracle", "mistakes:eps=0.3"]}}))
    policies = lambda: set((root / "stages" / "policies").glob("*"))  # noqa: E731
    before = policies()
    assert cli.main(["study", str(study_file), "--screen", "--out", str(root), "--workers", "0"]) == 0
    out = capsys.readouterr().out
    assert "Pre-RL screen: screened" in out and "2 of 2 cells screened, 0 failed" in out
    cells = build_cells(load_study_file(study_file))
    screens = {c.factors["teacher"]: store.read_screen(root, "screened", c.key) for c in cells}
    assert screens["oracle"]["mislabel_rate"] == 0.0 and 0.15 < screens["mistakes:eps=0.3"]["mislabel_rate"] < 0.45
    from misreward.pipeline.graph import graph

    for c in cells:
        s, g = screens[c.factors["teacher"]], graph(c.cfg)
        (b,) = g.branches
        metrics = json.loads((g.nodes[b.reward].directory(root / "stages") / "metrics.json").read_text())
        assert s["test_accuracy"] == metrics["test_accuracy"] and 0 <= s["test_accuracy"] <= 1
        e = s["epic_rewl"]
        assert 0 <= e["low"] <= e["distance"] <= e["high"] <= 1
        assert s["behaviours"]["n"] >= 3 and 1 <= s["behaviours"]["expert_rank"] <= s["behaviours"]["n"] + 1
        model = json.loads((g.nodes[b.reward].directory(root / "stages") / "reward_model.json").read_text())
        assert len(s["saliency"]) == 5 and set(s["saliency"]) <= set(model["feature_names"])
        assert policies() - before <= {g.nodes[g.expert].directory(root / "stages")}  # no RL beyond the expert
    table = (root / "results" / "screened" / "screen.md").read_text()
    assert table.count("| full · oracle |") == 1 and table.count("| full · mistakes:eps=0.3 |") == 1
    assert not (root / "results" / "screened" / "study.json").exists()  # a screen adds no cells to the study
    # a screened study has a report page before any of its RL: the table and what RL has not decided yet
    from misreward.reports.primitives import Media
    from misreward.reports.study_report import render_study

    assert "screened" in store.studies(root)
    page = render_study(root, "screened", tmp_path, Media(tmp_path, False), {}).read_text()
    flagged = sum(bool(s["behaviours"]["flagged"]) for s in screens.values())
    assert f"Before any RL the screen flagged {flagged} of 2 rewards." in page and page.count("<td>no RL yet</td>") == 2
    assert f"<td>{screens['oracle']['test_accuracy']:.3f}</td>" in page and "with RL since" not in page
    again = run_study(str(study_file), root, workers=0, screen=True)
    assert len(again.skipped) == 2 and not again.finished
    assert again.screens[cells[0].key] == screens[cells[0].factors["teacher"]]
    fewer = run_study(str(study_file), root, workers=0, screen=True, diagnostics={"probe_episodes": 1})
    assert len(fewer.finished) == 2 and not fewer.skipped  # other options: screened again, not reused
    assert {s["options"]["probe_episodes"] for s in fewer.screens.values()} == {1}
    from misreward.tasks.behaviours import BEHAVIOURS

    task = cells[0].cfg.task
    monkeypatch.setitem(BEHAVIOURS, task, {**BEHAVIOURS[task], "random_again": BEHAVIOURS[task]["random"]})
    grown = run_study(str(study_file), root, workers=0, screen=True, diagnostics={"probe_episodes": 1})
    assert len(grown.finished) == 2  # the behaviour table gained one: screened again
    assert all(grown.screens[k]["behaviours"]["n"] == fewer.screens[k]["behaviours"]["n"] + 1 and
               "random_again" in grown.screens[k]["options"]["behaviours"] for k in grown.screens)
    assert cli.main(["study", str(study_file), "--screen", "--plan", "--out", str(root)]) == 2
    assert "--plan prices the RL" in capsys.readouterr().err


def test_partial_and_complex_studies_run_on_the_assistive_tasks(tmp_path):
    # Assistive episodes are 200 slow steps: the fewest trajectories that still make pairs.
    small = tiny(size=4, n_val=2, n_test=2, eval_episodes=1, epsilons=(0.0, 1.0), expert=RLConfig("sac", 1100),
                 rl=RLConfig("sac", 1100))
    for name, task, sets in (("partial", "feeding", {"causal", "partial"}), ("complex", "itch_scratching", {"causal", "causal_scratched"})):
        study = get_study(name)
        res = run_study(replace(study, blocks=study.blocks[:1]), tmp_path, base=small, workers=0, diagnostics=False,
                        overrides={"feature_set": sorted(sets)})
        assert res.ok, res.failed
        df = load_results(tmp_path, name)
        assert set(df["feature_set"]) == sets and set(df["task"]) == {task}
        assert df["train_acc"].between(0, 1).all() and df["true_gt"].notna().all()


# -- Ray ---------------------------------------------------------------------------------------
def test_ray_sweep_retries_and_reports_a_failing_cell(tmp_path):
    study_file = tmp_path / "lr.json"
    study_file.write_text(json.dumps({"name": "lr", "base": {**TINY_JSON, "feature_sets": ["causal"]},
                                      "factors": {"teacher": ["oracle", "skip:thresh=1e9"]}}))  # skips every pair: fails at run time
    res = run_study(str(study_file), tmp_path, workers=2, cpus_per_cell=1, diagnostics=False)
    assert len(res.finished) == 1 and len(res.failed) == 1
    (bad,) = res.failed
    assert "skip" in bad and "no labelled pairs" in res.failed[bad]
    failure = store.failures(tmp_path, "lr")
    assert len(failure) == 1 and failure[0]["attempts"] == 2  # tried, retried once, reported
    df = load_results(tmp_path, "lr")
    assert list(df["teacher"]) == ["oracle"] and df["test_acc"].between(0, 1).all()


# -- a killed sweep -------------------------------------------------------------------------------
def test_killed_sweep_reruns_only_the_unfinished_cells(tmp_path):
    study_file = tmp_path / "kill.json"
    study_file.write_text(json.dumps({"name": "kill", "seeds": 2, "base": TINY_JSON,
                                      "factors": {"feature_set": ["full", "causal"]}}))
    out = tmp_path / "out"
    env = {**os.environ, "MUJOCO_GL": "egl"}
    proc = subprocess.Popen([sys.executable, "-m", "misreward.cli", "study", str(study_file), "--workers", "0",
                             "--out", str(out), "--no-diagnostics"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, start_new_session=True)
    results = out / "results" / "kill"
    deadline = time.time() + 120
    while time.time() < deadline and not list(results.glob("*.parquet")) and proc.poll() is None:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    first = sorted(results.glob("*.parquet"))
    assert 1 <= len(first) < 4, proc.stderr.read().decode()[-2000:]
    mtimes = {p.name: p.stat().st_mtime_ns for p in first}
    assert not list(results.glob(".*.tmp"))  # nothing half-written looks finished

    res = run_study(str(study_file), out, workers=0, diagnostics=False)
    assert sorted(f"{k}.parquet" for k in res.skipped) == sorted(mtimes)
    assert len(res.finished) == 4 - len(mtimes) and res.ok
    assert {p.name: p.stat().st_mtime_ns for p in results.glob("*.parquet") if p.name in mtimes} == mtimes
    df = load_results(out, "kill")
    assert len(df) == 4 and sorted(df["seed"]) == [0, 0, 1, 1] and df["cell"].is_unique


def test_a_population_starts_on_a_slot_its_wave_leaves_idle_only_in_groups_as_large_as_waiting_gives(tmp_path):
    from misreward.pipeline.execute import early_populations
    from misreward.studies.runner import shared_nodes

    features = replace(get_study("complex"), blocks=get_study("complex").blocks[:1])
    cells = build_cells(features, preset="paper-population", task="itch_scratching", seeds=1,
                        overrides={"feature_set": ["causal", "causal_scratched"]})
    nodes = shared_nodes(cells)
    (expert,) = [k for k, n in nodes.items() if n.role == "expert"]
    prefs = {n.deps[0]: k for k, n in nodes.items() if n.role == "PREF"}  # reward -> its PREF
    first, second = prefs
    upstream = {k for k, n in nodes.items() if n.role not in ("PREF", "reward")}
    keys = lambda groups: [[n.key for n in g] for g in groups]  # noqa: E731
    # One reward trained, the other still training on one of two slots: its PREF starts now, alone,
    # as the two populations of two slots would hold one policy each.
    assert keys(early_populations(nodes, tmp_path, upstream | {first}, set(), free=1, slots=2)) == [[prefs[first]]]
    # On one slot the two would train together, so the first waits for the second.
    assert early_populations(nodes, tmp_path, upstream | {first}, set(), free=1, slots=1) == []
    assert keys(early_populations(nodes, tmp_path, upstream | {first, second}, set(), 1, 1)) == [[prefs[first], prefs[second]]]
    # Nothing starts without a free slot or twice; a PREF waits for an untrained policy upstream
    # (the expert, whose rollouts are its data), and that policy is the one to start.
    assert early_populations(nodes, tmp_path, upstream | {first}, set(), free=0, slots=2) == []
    assert early_populations(nodes, tmp_path, upstream | {first}, {prefs[first]}, free=1, slots=2) == []
    assert keys(early_populations(nodes, tmp_path, (upstream - {expert}) | {first}, set(), free=1, slots=2)) == [[expert]]


def test_early_groups_keep_their_size_while_the_levels_first_group_trains(tmp_path):
    from misreward.pipeline.execute import early_populations
    from misreward.studies.runner import shared_nodes

    nodes = shared_nodes(build_cells(get_study("partial"), preset="demo-population", seeds=3))
    prefs = [k for k, n in nodes.items() if n.role == "PREF"]
    built = set(nodes) - set(prefs)
    assert len(prefs) == 6
    (first,) = early_populations(nodes, tmp_path, built, set(), free=1, slots=2)
    (second,) = early_populations(nodes, tmp_path, built, {n.key for n in first}, free=1, slots=2)
    # 6 PREF policies on 2 slots: 3 and 3, as waiting would split them, not 3, 2 and 1.
    assert [len(first), len(second)] == [3, 3] and {n.key for n in first + second} == set(prefs)
    # after a kill that left two of them 2,400 steps into their piece and one 4,800: each saved one
    # trains only with those at its own point, the fresh ones together
    from misreward.artifacts import pieces_dir
    from misreward.policy.pieces import rollout_file
    for key, step in zip(prefs, (2400, 2400, 4800)):
        folder = pieces_dir(nodes[key].directory(tmp_path))
        folder.mkdir(parents=True)
        rollout_file(folder, 0, step).write_bytes(b"")
    groups = early_populations(nodes, tmp_path, built, set(), free=3, slots=2)
    assert [[n.key for n in g] for g in groups] == [prefs[:2], [prefs[2]], prefs[3:]]

def test_an_early_population_shares_one_task_and_rl_config(tmp_path):
    from misreward.pipeline.execute import early_populations
    from misreward.studies.definitions import Block, Study
    from misreward.studies.runner import shared_nodes

    study = Study("mix", "two RL budgets", [Block({"rl.steps": [600, 900]})])
    nodes = shared_nodes(build_cells(study, preset="demo-population", seeds=1))
    pending = {k for k, n in nodes.items() if n.role in ("PREF", "GT")}
    # Six ready policies (GT and a full and a causal PREF per budget) on one slot: one population
    # per budget, never one of all six, which train_population would refuse.
    groups = early_populations(nodes, tmp_path, set(nodes) - pending, set(), free=2, slots=1)
    assert sorted(len(g) for g in groups) == [3, 3]
    assert all(len({n.config["rl"].steps for n in g}) == 1 for g in groups)
    assert len(early_populations(nodes, tmp_path, set(nodes) - pending, set(), free=1, slots=1)) == 1
