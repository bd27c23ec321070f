"""The pipeline and the study runner train population-backend policies as populations, for real at
tiny sizes (MuJoCo Reacher, torch SAC, reward models): stages land per member with the names a
population of one would give them, and the same weights, whichever members trained together."""

import json
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from misreward import pipeline
from misreward.artifacts import read_json, write_json
from misreward.errors import MisrewardError
from misreward.pipeline.execute import is_population, population_groups
from misreward.policy.config import RLConfig
from misreward.policy import backends
from misreward.policy.backends.groups import by_saved_point, split
from misreward.policy.pieces import RECORD, piece_file, rollout_file, saved_points
from misreward.policy.config import PolicyJob
from misreward.reward.train import RewardConfig
from misreward.studies import store
from misreward.studies.definitions import Block, Study
from misreward.studies.runner import run_study

KW = {"learning_starts": 100, "batch_size": 32, "policy_kwargs": {"net_arch": [16, 16]}}
RL = RLConfig("sac", 600, 2, KW, backend="population")
TINY = dict(size=8, n_val=4, n_test=4, eval_episodes=3, epsilons=(0.0, 0.5, 1.0), seeds=(0, 1),
            expert=RL, rl=RL, reward=RewardConfig(max_epochs=3))


def _weights(stage) -> torch.Tensor:
    return torch.cat([v.flatten() for v in torch.load(stage / "policy.pt", weights_only=True)["actor"].values()])


def test_split_groups_by_task_and_rl_and_fills_the_workers(tmp_path):
    other = replace(RL, steps=900)
    jobs = [PolicyJob(tmp_path, "reacher", RL, s) for s in range(5)] + [PolicyJob(tmp_path, "reacher", other, 0)]
    groups = split(jobs + jobs[:2], workers=1)  # duplicates train once
    assert sorted(len(g) for g in groups) == [1, 5]
    assert all(len({j.rl.steps for j in g}) == 1 for g in groups)
    assert sorted(len(g) for g in split(jobs, workers=3)) == [1, 2, 3]
    assert sorted(len(g) for g in split(jobs, workers=1, max_members=2)) == [1, 1, 2, 2]
    assert len(split(jobs, workers=10)) == 6  # no more groups than jobs
    with pytest.raises(MisrewardError, match="workers must be an integer >= 1"):
        split(jobs, workers=0)


def test_split_never_puts_members_a_kill_left_at_different_saved_points_together(tmp_path):
    jobs = [PolicyJob(tmp_path, "reacher", RL, s) for s in range(6)]
    for job, steps in zip(jobs, ((2400,), (2400,), (4800, 7200), (4800, 7200), (7200,))):  # the sixth saved nothing
        job.pieces_dir.mkdir(parents=True)
        for step in steps:  # 2, 3 and 4 killed as they removed 4,800 once all had 7,200
            rollout_file(job.pieces_dir, 0, step).write_bytes(b"")
    groups = split(jobs, workers=2)
    assert sorted(sorted(j.seed for j in g) for g in groups) == [[0, 1], [2, 3, 4], [5]]
    assert by_saved_point(jobs, lambda job: job.pieces_dir)[1][0] == {(0, 7200)}  # where 2, 3 and 4 go on from
    write_json(jobs[5].pieces_dir / RECORD, [{"steps": 300}])  # a finished piece's record without its file is no piece
    assert saved_points(jobs[5].pieces_dir) == {(0, 0)}
    piece_file(jobs[5].pieces_dir, 0).write_bytes(b"")
    assert saved_points(jobs[5].pieces_dir) == {(1, 0)}
    rollout_file(jobs[5].pieces_dir, 0, 7200).write_bytes(b"")  # a finished piece's last state, kept until the next save
    assert saved_points(jobs[5].pieces_dir) == {(1, 0), (0, 7200)}  # killed as the others' piece 0 came to its end
    assert sorted(sorted(j.seed for j in g) for g in split(jobs, workers=2)) == [[0, 1], [2, 3, 4, 5]]


@pytest.fixture(scope="module")
def population_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("population_run")
    return root, pipeline.run(pipeline.preset("quick", **TINY), root, "pop")


def test_a_run_trains_its_policies_as_populations(population_run):
    root, results = population_run
    rows = results["rows"]
    assert [(r["feature_set"], r["seed"]) for r in rows] == [("full", 0), ("causal", 0), ("full", 1), ("causal", 1)]
    for row in rows:
        assert 0 <= row["success_pref"] <= 1 and row["true_gt"] < 0
    # The expert is seed 0's GT policy and trains beside seed 1's; then the four PREF policies together.
    gts = {r["stages"]["gt"] for r in rows}
    assert results["expert"]["stage"] in gts and len(gts) == 2
    assert {read_json(f"{d}/metrics.json")["population"] for d in gts} == {2}
    prefs = [r["stages"]["pref"] for r in rows]
    assert {read_json(f"{d}/metrics.json")["population"] for d in prefs} == {4}
    assert {read_json(f"{d}/config.json")["config"]["rl"]["backend"] for d in prefs} == {"population"}


def test_a_member_of_a_run_is_the_policy_it_would_be_alone(population_run, tmp_path):
    root, results = population_run
    row = results["rows"][3]  # causal, seed 1: trained beside three other PREF policies
    alone = backends.train([PolicyJob(tmp_path, "reacher", RL, 1, Path(row["stages"]["reward"]))])[0]
    assert alone.name == Path(row["stages"]["pref"]).name
    assert torch.equal(_weights(alone), _weights(Path(row["stages"]["pref"])))


def test_a_rerun_finds_every_member_cached(population_run):
    root, results = population_run
    again = pipeline.run(pipeline.preset("quick", **TINY), root, "pop")
    assert [r["true_pref"] for r in again["rows"]] == [r["true_pref"] for r in results["rows"]]


def test_two_workers_train_the_same_members(population_run, tmp_path):
    root, results = population_run
    again = pipeline.run(pipeline.preset("quick", **TINY), tmp_path, "pop", workers=2)
    assert {p.name for p in (tmp_path / "stages" / "policies").iterdir()} == \
        {p.name for p in (root / "stages" / "policies").iterdir()}
    # Smaller populations than the one of four (how small depends on which reward ends first, as
    # an idle worker starts the PREF policies of the rewards already built): the same weights.
    assert max(read_json(f"{r['stages']['pref']}/metrics.json")["population"] for r in again["rows"]) < 4
    for a, b in zip(again["rows"], results["rows"]):
        assert torch.equal(_weights(Path(a["stages"]["pref"])), _weights(Path(b["stages"]["pref"])))


def test_the_expert_trains_in_a_population_of_its_own_so_its_data_can_start_early(tmp_path):
    # The paper preset's first ready policies: the expert (= GT seed 0) and GT seeds 1 and 2.
    g = pipeline.graph(pipeline.preset("paper"))
    ready = [n for n in g.nodes.values() if is_population(n) and not n.deps]
    groups = population_groups(ready, g.nodes, tmp_path, {}, workers=2)
    assert [[job.directory.name for job in group] for group in groups] == \
        [[Path(g.expert).name], sorted({Path(b.gt).name for b in g.branches} - {Path(g.expert).name}, key=[Path(n.key).name for n in ready].index)]
    assert len(population_groups(ready, g.nodes, tmp_path, {}, workers=1)) == 1  # one core: all three together


def test_population_variants_the_backend_cannot_train_fail_in_one_line(tmp_path):
    for kw, match in (({"iterations": 1}, "the online loop"),
                      ({"data_source": "checkpoints"}, "data_source='checkpoints'")):
        with pytest.raises(MisrewardError, match=match):
            pipeline.run(pipeline.preset("quick", **{**TINY, **kw}), tmp_path)


def test_a_kl_penalised_run_trains_on_the_backend(population_run, tmp_path):
    root, results = population_run
    cfg = pipeline.preset("quick", **{**TINY, "seeds": (0,), "feature_sets": ("full",), "kl_penalty": 1.0,
                                          "eval_episodes": 8})  # the discriminator splits its rollouts in three
    row = pipeline.run(cfg, root, "pop-kl")["rows"][0]
    config = read_json(f"{row['stages']['pref']}/config.json")["config"]
    assert config["kl_penalty"] == 1.0 and config["rl"]["backend"] == "population"
    assert config["discriminator"] == Path(row["stages"]["discriminator"]).name
    assert row["objective_pref"] != row["learned_pref"]  # r̂ − λ·logit_D, not r̂


def test_recipe_presets_put_the_runs_on_the_population_backend():
    demo = pipeline.preset("demo-population")
    assert demo.rl.backend == "population" and demo.rl.kwargs["policy_kwargs"]["net_arch"] == [100, 100]
    assert demo.expert == pipeline.preset("demo").expert  # the demo's expert and data are shared
    paper = pipeline.preset("paper")  # the fast path where its fidelity check holds: Reacher's SAC
    assert paper.expert == paper.rl and paper.rl.backend == "population" and paper.rl.steps == 1_000_000
    assert paper.seeds == (0, 1, 2) and paper == pipeline.preset("paper-population")
    assert pipeline.preset("paper-sb3").rl.backend == "sb3"
    feeding = pipeline.preset("paper-population", task="feeding")
    assert pipeline.preset("paper", task="feeding").rl.backend == "sb3"  # PPO's 1M-step check is owed
    assert feeding.rl.backend == "population" and feeding.rl == replace(pipeline.preset("paper", task="feeding").rl, backend="population")
    assert (feeding.reward.lr, feeding.reward.weight_decay) == (1e-3, 1e-5)  # the appendix's Feeding tuning


def test_a_study_trains_its_cells_policies_as_populations(tmp_path):
    study = Study("popstudy", "tiny", [Block({"teacher": ["oracle", "stochastic:beta=1"]})])
    result = run_study(study, tmp_path, base=pipeline.preset("quick", **{**TINY, "seeds": (0,)}), seeds=1,
                       workers=0, diagnostics=False)
    assert result.ok and len(result.finished) == 4  # 2 teachers x 2 feature sets
    frame = store.load_results(tmp_path, "popstudy")
    prefs = [json.loads(s)["pref"] for s in frame["stages"]]
    # The GT stage is the expert's (trained first, alone): the population phase trains the four PREFs.
    assert {read_json(f"{d}/metrics.json")["population"] for d in prefs} == {4}
