"""Population SAC for real on Reacher at tiny sizes: members train exactly as they would alone, each
on its own reward. For SAC and PPO alike: stages land per member with their own hashes; a
SIGKILLed run resumes every member from its last finished piece and ends with the policies of an
unbroken run. (PPO's own tests: test_population_ppo.py.)"""

import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest
import torch

from misreward import pipeline, tasks
from misreward.artifacts import config_hash, read_json
from misreward.errors import MisrewardError
from misreward.policy.config import RLConfig
from misreward.policy.population.sac import Member, Population, SACSettings
from misreward.policy import backends
from misreward.policy.config import PolicyJob
from misreward.policy.population.stages import load_stage_policy
from misreward.reward.model import RewardModel
from misreward.pipeline.plan import Plan, PolicyPlan

TINY = {"learning_starts": 100, "batch_size": 32, "policy_kwargs": {"net_arch": [16, 16]}}
RL = RLConfig("sac", 600, 2, TINY, chunk_steps=200, backend="population")  # three pieces
# PPO: rollouts of 25 x 2 envs, so pieces of 200 steps are whole rollouts; 50 = 3 x 16 + 2 (a short last minibatch)
TINY_KWARGS = {"sac": TINY, "ppo": {"n_steps": 25, "batch_size": 16, "n_epochs": 2, "policy_kwargs": {"net_arch": [16, 16]}}}
RLS = {algo: RLConfig(algo, 600, 2, kwargs, chunk_steps=200, backend="population") for algo, kwargs in TINY_KWARGS.items()}


def _actor(population: Population, i: int) -> torch.Tensor:
    return torch.cat([v.flatten() for v in population.agent.member_state(i).values()])


def _policy(stage) -> torch.Tensor:
    return torch.cat([v.flatten() for v in torch.load(stage / "policy.pt", weights_only=True)["actor"].values()])


def test_a_member_trains_as_it_would_alone_and_on_its_own_reward():
    settings = SACSettings.from_kwargs(TINY)
    alone = Population("reacher", settings, [Member(1)], 2, 400)
    alone.train(400)
    seven = lambda features: np.full(len(features), 7.0, np.float32)  # noqa: E731
    together = Population("reacher", settings, [Member(0), Member(1), Member(2, seven, np.arange(3))], 2, 400)
    episodes = together.train(400)
    # Seed 1's weights, Adam moments and steps are its own, whoever else trains beside it.
    assert torch.equal(_actor(alone, 0), _actor(together, 1))
    assert not torch.allclose(_actor(together, 0), _actor(together, 1))
    rewards = together.buffer.data["reward"][:, :together.buffer.size]
    assert (rewards[2] == 7).all() and (rewards[:2] < 0).all()  # the learned reward vs Reacher's true one
    assert [len(e) for e in episodes] == [8, 8, 8] and all(e[1] < 0 for e in episodes[2])  # logged returns are true ones


def _dead_units(flush: bool, monkeypatch) -> Population:
    """Two members past learning_starts, then four dead hidden units per network whose Adam moments
    are denormal, as long training leaves them; 200 more steps with or without flushing."""
    population = Population("reacher", SACSettings.from_kwargs(TINY), [Member(0), Member(1)], 2, 400)
    population.train(200)
    for net in (population.agent.actor, population.agent.critic):
        net.biases[0].data[..., :4] = -1e3  # never active, so no gradient reaches these units' weights
        for p, rows in ((net.weights[0], (..., slice(0, 4))), (net.biases[0], (..., slice(0, 4))),
                        (net.weights[1], (slice(None), slice(0, 4)))):
            for key in ("exp_avg", "exp_avg_sq"):
                population.agent.optimizers["actor" if net is population.agent.actor else "critic"].state[p][key][rows] = 1e-39
    with monkeypatch.context() as m:
        if not flush:
            m.setattr(torch, "set_flush_denormal", lambda on: True)
        population.train(200, piece=1)
    return population


def test_flushing_denormals_changes_no_weight_and_ends_with_the_update(monkeypatch):
    flushed, plain = _dead_units(True, monkeypatch), _dead_units(False, monkeypatch)
    assert all(torch.equal(a, b) for a, b in zip(flushed.agent.parameters(), plain.agent.parameters()))
    moments = lambda pop: pop.agent.optimizers["critic"].state[pop.agent.critic.weights[1]]["exp_avg_sq"][:, :4]  # noqa: E731
    assert (moments(flushed) == 0).all() and (moments(plain) > 0).all()  # the flush ran, and only it zeroed them
    assert (torch.tensor([1e-39]) * 1.0).item() > 0  # env steps after training see denormals again


@pytest.fixture(scope="module", params=["sac", "ppo"])
def landed(request, tmp_path_factory):
    rl = RLS[request.param]
    root = tmp_path_factory.mktemp(f"population_{request.param}")
    reward = root / "rewards" / "r0"
    RewardModel(tasks.get("reacher").selected_columns("causal"), (8,)).save(reward)
    jobs = [PolicyJob(root, "reacher", rl, 0), PolicyJob(root, "reacher", rl, 0, reward)]
    return root, jobs, backends.train(jobs)


def test_each_member_lands_as_its_own_policy_stage(landed):
    root, jobs, dirs = landed
    rl = jobs[0].rl
    assert [d.name for d in dirs] == [config_hash(pipeline.policy_config("reacher", rl, 0, r)) for r in (None, "r0")]
    for d in dirs:
        assert read_json(d / "config.json")["config"]["rl"] == {**rl.resolved().record(), "backend": "population"}
        metrics = read_json(d / "metrics.json")
        assert metrics["population"] == 2 and metrics["steps_per_second"] > 0 and metrics["curve"]
        pieces = read_json(d / "pieces" / "pieces.json")
        assert [p["num_timesteps"] for p in pieces] == [200, 400, 600]
        assert not list((d / "pieces").glob("*.npz"))  # the stage keeps policies, not replay buffers
        if rl.algo == "ppo":  # SB3's logged figures per piece (their values: test_population_ppo.py)
            stats = [p["stats"] for p in pieces]
            assert all(s["approx_kl"] > 0 and 0 <= s["clip_fraction"] <= 1 and s["grad_norm"] > 0 for s in stats)
            assert stats[0]["log_std"] != stats[2]["log_std"]
    assert not list((root / "policies").glob(".*"))
    det, stochastic = load_stage_policy(dirs[1]).policy_fns(seed=0)
    obs = np.zeros((5, 10), np.float32)
    assert det(obs).shape == (5, 2) and np.ptp(det(obs), axis=0).max() == 0 and np.ptp(stochastic(obs), axis=0).min() > 0
    assert np.abs(stochastic(obs)).max() <= 1  # within Reacher's action bounds (SAC squashes, PPO clips)
    assert not np.allclose(det(obs), load_stage_policy(dirs[0]).policy_fns()[0](obs))
    # one observation, one action: the shape env.step takes (the assistive tasks reject (1, A))
    assert pipeline.stage_policy(dirs[1])(obs[0]).shape == (2,) and pipeline.stage_policy(dirs[1])(obs).shape == (5, 2)
    # a piece's policy, as benchmarks/gt_seeds.py evaluates each: the last one is the final policy, the first is not
    assert np.array_equal(backends.load(dirs[1], "pieces/piece_002.pt")(obs), det(obs))
    assert not np.allclose(backends.load(dirs[1], "pieces/piece_000.pt")(obs), det(obs))
    assert backends.train(jobs) == dirs  # cached: nothing trains again


def test_a_corrupt_population_policy_fails_in_one_line(landed, tmp_path):
    (tmp_path / "policy.pt").write_bytes((landed[2][0] / "policy.pt").read_bytes()[:100])
    with pytest.raises(MisrewardError, match="corrupt population policy"):
        load_stage_policy(tmp_path)


def test_a_sigkilled_population_resumes_every_member_from_its_last_piece(landed, tmp_path):
    _, landed_jobs, unbroken = landed
    rl = landed_jobs[0].rl
    root = tmp_path / "killed"
    reward = root / "rewards" / "r0"
    reward.mkdir(parents=True)
    for f in (unbroken[0].parent.parent / "rewards" / "r0").iterdir():
        (reward / f.name).write_bytes(f.read_bytes())
    jobs = [PolicyJob(root, "reacher", rl, 0), PolicyJob(root, "reacher", rl, 0, reward)]
    code = (f"from pathlib import Path; from misreward.policy.config import RLConfig; "
            f"from misreward.policy import backends; from misreward.policy.config import PolicyJob; "
            f"rl = RLConfig({rl.algo!r}, 600, 2, {rl.kwargs!r}, 200, 'population'); r = Path({str(root)!r}); "
            f"backends.train([PolicyJob(r, 'reacher', rl, 0), PolicyJob(r, 'reacher', rl, 0, r / 'rewards' / 'r0')])")
    job = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.DEVNULL)
    second = jobs[1].pieces_dir / "piece_001.pt"
    deadline = time.time() + 600  # generous: a machine shared with experiments can be very slow
    while not second.exists() and time.time() < deadline and job.poll() is None:
        time.sleep(0.02)
    job.kill()
    job.wait()
    assert second.exists() and not jobs[0].directory.exists()
    kept = second.stat().st_mtime_ns
    again = backends.train(jobs)
    assert (again[1] / "pieces" / "piece_001.pt").stat().st_mtime_ns == kept  # not trained again
    assert [d.name for d in again] == [d.name for d in unbroken]
    for a, b in zip(again, unbroken):
        assert torch.equal(_policy(a), _policy(b))


def test_default_backend_keeps_stage_hashes():
    before = {"algo": "sac", "steps": 600, "n_envs": 2, "kwargs": TINY}
    assert RLConfig("sac", 600, 2, TINY).record() == before
    assert config_hash({"rl": RLConfig("sac", 600, 2, TINY, backend="sb3")}) == config_hash({"rl": before})
    assert RLConfig("sac", 600, 2, TINY, backend="population").record() == {**before, "backend": "population"}


@pytest.mark.parametrize("jobs, message", [
    ([PolicyJob("r", "reacher", RLConfig("sac", 600, 2, TINY), 0)], "trains RLConfig\\(backend='population'\\) stages; got backend='sb3'"),
    ([PolicyJob("r", "reacher", RL, 0), PolicyJob("r", "reacher", RLConfig("sac", 900, 2, TINY, 200, "population"), 1)],
     "a population shares task and RL config"),
    ([PolicyJob("r", "reacher", RLConfig("ppo", 600, kwargs={"use_sde": True}, backend="population"), 0)],
     "does not support PPO settings use_sde"),
    ([PolicyJob("r", "reacher", RLConfig("sac", 600, kwargs={"use_sde": True}, backend="population"), 0)],
     "does not support SAC settings use_sde"),
    ([PolicyJob("r", "reacher", RL, 0, checkpoints=3)], "the population backend keeps no RL checkpoints"),
])
def test_bad_population_jobs_fail_in_one_line(jobs, message):
    with pytest.raises(MisrewardError, match=message):
        backends.get("population").train(jobs)


def test_an_unknown_backend_fails_in_one_line():
    with pytest.raises(MisrewardError, match="unknown RL backend 'jax'; use one of sb3, population"):
        backends.train([PolicyJob("r", "reacher", RLConfig("sac", 600, backend="jax"), 0)])


def test_plan_prices_population_policies_at_the_population_speed_per_core(landed):
    root, jobs, dirs = landed
    algo = jobs[0].rl.algo
    todo = PolicyPlan("GT", "reacher", algo, 6000, 0, root / "policies" / "todo", "population")
    lines = Plan(policies={"todo": todo, "sb3": replace(todo, backend="sb3")}).lines(root, workers=2)
    metrics = read_json(dirs[0] / "metrics.json")
    rate = metrics["steps_per_core_second"]
    assert rate == pytest.approx(2 * metrics["steps_per_second"])  # two policies shared the core
    assert any(line.startswith(f"  reacher {algo} (population): 6,000 env steps left") and f"at {rate:,.0f} steps/s per core" in line
               and f"median of 2 finished population {algo} reacher policies here, in populations of 2" in line for line in lines)
    assert any(line.startswith(f"  reacher {algo}: 6,000 env steps left, no finished {algo} reacher policy") for line in lines)
    hours = 6000 / rate / 3600
    assert f"  ≈ {hours / 2:.1f} h on 2 cores (2 cells in parallel, one core and one torch thread each)" in lines
