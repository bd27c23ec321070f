"""Population PPO for real at tiny sizes: a member trains exactly as it would alone (Feeding, the
task PPO is for), its update is SB3's update on the same rollout, timeouts are bootstrapped and a
learned reward replaces the true one, and settings mean what they mean in SB3.
(Stages, pieces and the SIGKILL resume are tested for both algorithms in test_population.py.)"""

import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.logger import configure

from misreward.artifacts import read_json
from misreward.errors import MisrewardError
from misreward.policy import backends
from misreward.policy.backends import population as population_backend
from misreward.policy.pieces import ROLLOUT_RECORD, rollout_file
from misreward.policy.config import PolicyJob, RLConfig
from misreward.progress import Progress
from misreward.stage_bundles import export_stages, import_stages, under_way
from misreward.policy.algorithms import make_env
from misreward.policy.population.common import Member
from misreward.policy.population.ppo import GaussianActor, PPOSettings, Population, RolloutBuffer, explained_variance, rollout_stats

TINY = {"n_steps": 32, "batch_size": 16, "n_epochs": 2, "policy_kwargs": {"net_arch": [16, 16]}}


def _policy(stage) -> torch.Tensor:
    return torch.cat([v.flatten() for v in torch.load(stage / "policy.pt", weights_only=True)["actor"].values()])


def _state(population: Population, i: int) -> torch.Tensor:
    return torch.cat([v.flatten() for v in population.agent.member_state(i).values()])


def test_a_member_trains_as_it_would_alone():
    settings = PPOSettings.from_kwargs(TINY)
    alone = Population("feeding", settings, [Member(1)], 2)
    alone.train(100)  # rounded up to whole rollouts of 32 x 2, as SB3's learn
    seven = lambda features: np.full(len(features), 7.0, np.float32)  # noqa: E731
    together = Population("feeding", settings, [Member(0), Member(1), Member(2, seven, np.arange(3))], 2)
    together.train(100)
    assert alone.num_timesteps == together.num_timesteps == 128
    # Seed 1's weights, log std, Adam moments and step are its own, whoever trains beside it.
    assert torch.equal(_state(alone, 0), _state(together, 1))
    assert not torch.allclose(_state(together, 0), _state(together, 1), atol=1e-3)
    assert not torch.equal(together.agent.log_std[1], torch.zeros(7))  # it did train
    rewards = together.buffer.data["reward"]
    assert (rewards[:, 2] == 7).all() and (rewards[:, :2] != 7).all()  # no timeouts in 128 steps of Feeding


def test_a_member_is_bit_identical_alone_and_in_populations_of_any_size():
    # The paper's widths and minibatch: here a lone member's value head, a column-wise norm for
    # gradient clipping and fused Adam each rounded differently from a population's.
    settings = PPOSettings.from_kwargs({**TINY, "n_steps": 64, "batch_size": 128, "n_epochs": 3,
                                        "policy_kwargs": {"net_arch": [100, 100]}})
    states = []
    for k in (1, 2, 3):
        population = Population("feeding", settings, [Member(i) for i in range(k)], 4)
        population.train(512)  # two rollouts of 64 x 4
        states.append(population.agent.member_state(0))
    for other in states[1:]:
        assert states[0].keys() == other.keys() and all(torch.equal(states[0][n], other[n]) for n in other)


def test_timeouts_are_bootstrapped_with_the_final_value_and_logged_returns_are_true_ones():
    seven = lambda features: np.full(len(features), 7.0, np.float32)  # noqa: E731
    pop = Population("reacher", PPOSettings.from_kwargs(TINY), [Member(0, seven, np.arange(3))], 2)
    episodes = pop.train(128)  # two rollouts of 32 steps x 2 envs: the 50-step limit falls at step 17 of the second
    rewards = pop.buffer.data["reward"][:, 0]
    assert (rewards[np.arange(32) != 17] == 7).all()
    assert (rewards[17] != 7).all() and np.abs(rewards[17] - 7).max() < 5  # + gamma * V(final obs), V small
    assert np.array_equal(pop.buffer.data["episode_start"][:, 0, 0], (np.arange(32) == 18).astype(np.float32))
    assert len(episodes[0]) == 2 and all(-100 < e[1] < 0 for e in episodes[0])  # Reacher's true returns


def _copy_into_sb3(agent, policy) -> None:
    """Member 0's weights into an SB3 ``ActorCriticPolicy`` (nn.Linear weights are (out, in))."""
    linears = lambda seq: [m for m in seq if isinstance(m, torch.nn.Linear)]  # noqa: E731
    with torch.no_grad():
        for net, layers in ((agent.actor, linears(policy.mlp_extractor.policy_net) + [policy.action_net]),
                            (agent.critic, linears(policy.mlp_extractor.value_net) + [policy.value_net])):
            for w, b, layer in zip(net.weights, net.biases, layers):
                layer.weight.copy_(w[0].T)
                layer.bias.copy_(b[0, 0])
        policy.log_std.copy_(agent.log_std[0])


def test_updates_are_sb3s_updates_on_the_same_rollout(monkeypatch):
    # The same rollout and minibatch order both ways, 3 epochs x 3 minibatches: GAE, normalised
    # advantages, clipped surrogate, value loss, entropy bonus, gradient-norm clipping (the value
    # loss of rewards ~10 keeps it active) and Adam (eps 1e-5) must all match SB3's.
    kwargs = {"n_steps": 24, "batch_size": 16, "n_epochs": 3, "ent_coef": 0.05, "clip_range": 0.1, "gae_lambda": 0.9,
              "learning_rate": 3e-3, "policy_kwargs": {"net_arch": {"pi": [16, 8], "vf": [12]}}}
    pop = Population("reacher", PPOSettings.from_kwargs(kwargs), [Member(0)], 2)
    model = PPO("MlpPolicy", make_env("reacher", 2, 0), seed=0, device="cpu", **kwargs)
    model.set_logger(configure(None, []))
    _copy_into_sb3(pop.agent, model.policy)
    rng = np.random.default_rng(0)
    buffer = RolloutBuffer(24, 1, 2, 10, 2)
    obs, action = rng.normal(size=(24, 1, 2, 10)).astype(np.float32), rng.normal(size=(24, 1, 2, 2)).astype(np.float32)
    with torch.no_grad():  # old log-probs near the current ones: some ratios clip, some do not
        flat_obs, flat_action = torch.from_numpy(obs).reshape(1, 48, 10), torch.from_numpy(action).reshape(1, 48, 2)
        log_prob = pop.agent.log_prob(pop.agent.actor(flat_obs), flat_action).numpy().reshape(24, 1, 2)
    starts = (rng.random((24, 1, 2)) < 0.1).astype(np.float32)
    buffer.add(slice(None), obs=obs, action=action, reward=rng.normal(0, 10, (24, 1, 2)).astype(np.float32),
               episode_start=starts, value=rng.normal(size=(24, 1, 2)).astype(np.float32),
               log_prob=log_prob + rng.normal(0, 0.1, log_prob.shape).astype(np.float32))
    last_value, done = rng.normal(size=(1, 2)).astype(np.float32), np.array([[1.0, 0.0]], np.float32)
    sb3 = model.rollout_buffer
    for t in range(24):
        d = {k: v[t, 0] for k, v in buffer.data.items()}
        sb3.add(d["obs"], d["action"], d["reward"], d["episode_start"], torch.from_numpy(d["value"]), torch.from_numpy(d["log_prob"]))
    sb3.compute_returns_and_advantage(torch.from_numpy(last_value[0]), done[0])
    adv, returns = buffer.advantages(last_value, done, model.gamma, model.gae_lambda)
    assert np.allclose(adv[:, 0], sb3.advantages, atol=1e-5) and np.allclose(returns[:, 0], sb3.returns, atol=1e-5)
    order = rng.permutation(48)  # SB3 flattens env-major (env * n_steps + t), ours step-major (t * n_envs + env)
    monkeypatch.setattr(np.random, "permutation", lambda n: order)
    flat = buffer.flat(adv, returns)
    ours = torch.from_numpy((order % 24) * 2 + order // 24)
    norms, epochs = [], []
    for _ in range(3):
        epochs.append([])
        for start in range(0, 48, 16):
            epochs[-1].append(pop.agent.update({k: v[:, ours[start:start + 16]] for k, v in flat.items()}))
            norms.append(float(torch.cat([p.grad.flatten() for p in pop.agent.parameters()]).norm()))
    model.train()
    assert min(norms) == pytest.approx(0.5, rel=1e-4)  # every step was clipped, to max_grad_norm
    # the statistics a piece records are the ones SB3 logs for the rollout
    logged, stats = model.logger.name_to_value, rollout_stats(epochs)
    for ours_key, sb3_key, sign in [("approx_kl", "approx_kl", 1), ("clip_fraction", "clip_fraction", 1),
                                    ("policy_loss", "policy_gradient_loss", 1), ("value_loss", "value_loss", 1),
                                    ("entropy", "entropy_loss", -1)]:
        assert float(stats[ours_key][0]) == pytest.approx(sign * logged[f"train/{sb3_key}"], rel=1e-4), ours_key
    assert 0 < stats["clip_fraction"][0] < 1 and stats["approx_kl"][0] > 0  # some ratios clipped, some not
    assert explained_variance(buffer.data["value"], returns)[0] == pytest.approx(logged["train/explained_variance"], rel=1e-5)
    assert stats["grad_norm"][0] > 0.5  # the norms before clipping
    probe = rng.normal(size=(5, 10)).astype(np.float32)
    actor = GaussianActor(pop.agent.policy_record(0, pop.low, pop.high))
    assert np.allclose(actor.act(probe), model.policy.predict(probe, deterministic=True)[0], atol=1e-5)
    assert np.allclose(pop.agent.log_std[0].detach(), model.policy.log_std.detach(), atol=1e-5)
    with torch.no_grad():
        sb3_value = model.policy.predict_values(torch.from_numpy(probe))[:, 0].numpy()
        assert np.allclose(pop.agent.value(torch.from_numpy(probe)[None])[0].numpy(), sb3_value, atol=1e-5)


def test_settings_follow_sb3s_names_and_defaults():
    default = PPOSettings.from_kwargs({})
    assert (default.n_steps, default.batch_size, default.n_epochs, default.clip_range, default.max_grad_norm) == (2048, 64, 10, 0.2, 0.5)
    assert default.net_arch == ((64, 64), (64, 64))  # SB3's MlpPolicy default for PPO: separate nets
    paper = PPOSettings.from_kwargs({"n_steps": 2400, "batch_size": 128, "n_epochs": 50, "gae_lambda": 0.95,
                                     "learning_rate": 5e-5, "clip_range": 0.3, "policy_kwargs": {"net_arch": [100, 100]}})
    assert paper.net_arch == ((100, 100), (100, 100)) and paper.learning_rate == 5e-5


@pytest.mark.parametrize("kwargs, message", [
    ({"target_kl": 0.01}, "does not support PPO settings target_kl"),
    ({"policy_kwargs": {"ortho_init": False}}, "does not support PPO settings policy_kwargs.ortho_init"),
    ({"n_steps": 0}, "n_steps must be a positive integer"),
    ({"learning_rate": "lin_3e-4"}, "learning_rate must be a number"),
    ({"policy_kwargs": {"net_arch": {"pi": [8], "qf": [8]}}}, "takes keys pi and vf"),
    ({"batch_size": 1}, "batch_size must be > 1 with normalize_advantage"),
])
def test_bad_ppo_settings_fail_in_one_line(kwargs, message):
    with pytest.raises(MisrewardError, match=message):
        PPOSettings.from_kwargs(kwargs)


def test_a_saved_member_acts_with_its_mean_or_clipped_samples():
    pop = Population("reacher", PPOSettings.from_kwargs({**TINY, "policy_kwargs": {"net_arch": [8], "log_std_init": 1.0}}),
                     [Member(0)], 2)
    actor = GaussianActor(pop.agent.policy_record(0, pop.low, pop.high))
    obs = np.random.default_rng(0).normal(size=(200, 10)).astype(np.float32)
    with torch.no_grad():
        mean = pop.agent.actor(torch.from_numpy(obs)[None])[0].numpy()
    det, stochastic = actor.policy_fns(seed=0)
    assert np.allclose(det(obs), np.clip(mean, -1, 1))
    sampled = stochastic(obs)  # std e^1: most samples fall outside [-1, 1] and are clipped
    assert sampled.min() == -1 and sampled.max() == 1 and 0.3 < np.mean(np.abs(sampled) == 1) < 0.9
    assert np.array_equal(actor.policy_fns(seed=0)[1](obs), sampled)  # seeded


@pytest.mark.parametrize("task, n_steps", [("reacher", 40), ("itch_scratching", 120)])
def test_training_is_sb3s_training_given_the_same_weights_noise_env_seeds_and_minibatch_order(monkeypatch, task, n_steps):
    # End to end, on the real task: 2 rollouts of n_steps x 2 envs (the time limit, Reacher's 50 or
    # Itch's 200 steps, inside the second), 2 epochs of minibatches of 32 (the last one shorter).
    # Only the random streams are shared with SB3's (its global torch noise, its env seeds, its
    # minibatch orders); the rest is ours and SB3's own. Itch: its 30 observations and 7 actions.
    kwargs = {"n_steps": n_steps, "batch_size": 32, "n_epochs": 2, "learning_rate": 1e-3, "policy_kwargs": {"net_arch": [16]}}
    import misreward.policy.population.ppo as ppo_module
    pop = Population(task, PPOSettings.from_kwargs(kwargs), [Member(0)], 2)
    model = PPO("MlpPolicy", make_env(task, 2, 0), seed=0, device="cpu", **kwargs)
    _copy_into_sb3(pop.agent, model.policy)
    probe = np.random.default_rng(1).normal(size=(5, pop.obs_dim)).astype(np.float32)
    seeds = [int(s) for s in np.random.SeedSequence([0, 0, 3]).generate_state(2)]  # ours (MemberEnvs)
    model.env._seeds = seeds
    size = 2 * n_steps
    orders = [np.random.default_rng(i).permutation(size) for i in range(4)]  # 2 rollouts x 2 epochs
    sb3_orders = iter(orders)  # SB3 flattens env-major, ours step-major
    our_orders = iter([(o % n_steps) * 2 + o // n_steps for o in orders])
    monkeypatch.setattr(np.random, "permutation", lambda n: next(sb3_orders))

    class Orders:
        def permutation(self, n):
            return next(our_orders)

    monkeypatch.setattr(ppo_module.np.random, "default_rng", lambda *a: Orders())
    monkeypatch.setattr(ppo_module, "noise", lambda gens, shape: torch.randn(shape)[None])  # SB3's global stream
    torch.manual_seed(7)
    model.learn(2 * size - 10)  # whole rollouts: 2 of them
    torch.manual_seed(7)
    pop.train(2 * size - 10)
    assert model.num_timesteps == pop.num_timesteps == 2 * size
    assert model.rollout_buffer.episode_starts.sum() == 2  # each env's time limit fell inside
    actor = GaussianActor(pop.agent.policy_record(0, pop.low, pop.high))
    assert np.allclose(actor.act(probe), model.policy.predict(probe, deterministic=True)[0], atol=1e-5)
    with torch.no_grad():
        sb3_value = model.policy.predict_values(torch.from_numpy(probe))[:, 0].numpy()
        assert np.allclose(pop.agent.value(torch.from_numpy(probe)[None])[0].numpy(), sb3_value, atol=1e-5)
    assert np.allclose(pop.buffer.data["reward"][:, 0], model.rollout_buffer.rewards, atol=1e-5)  # timeouts bootstrapped alike
    assert np.allclose(pop.agent.log_std[0].detach(), model.policy.log_std.detach(), atol=1e-6)


def test_a_last_minibatch_of_one_row_is_not_normalised():
    # 2 envs x 3 steps = 6 rows in minibatches of 5: the last one has a single row, whose std is NaN
    pop = Population("reacher", PPOSettings.from_kwargs({"n_steps": 3, "batch_size": 5, "n_epochs": 1}), [Member(0)], 2)
    pop.train(6)
    assert all(torch.isfinite(p).all() for p in pop.agent.parameters())


# -- going on within a piece -------------------------------------------------------------------
class Stopped(Exception):
    """Raised where a kill would land: in the middle of a piece."""


def _train_until_stopped(settings, members, steps, stop_at):
    """Train, keeping every saved state, and stop at the ``stop_at``-th save (after keeping it)."""
    saved = []

    def checkpoint(states):
        saved.append(states())
        if len(saved) == stop_at:
            raise Stopped
    with pytest.raises(Stopped):
        Population("feeding", settings, members, 1).train(steps, piece=1, checkpoint=checkpoint)
    return saved


def test_a_ppo_piece_stopped_between_rollouts_goes_on_to_the_unbroken_weights(caplog):
    # Feeding's episodes are 200 steps, so a rollout of 200 ends every env's episode: a save point.
    settings = PPOSettings.from_kwargs({**TINY, "n_steps": 200, "batch_size": 50, "n_epochs": 1})
    seven = lambda features: np.full(len(features), 7.0, np.float32)  # noqa: E731
    members = lambda: [Member(0), Member(3, seven, np.arange(3))]  # noqa: E731
    unbroken = Population("feeding", settings, members(), 1)
    episodes = unbroken.train(800, piece=1)
    saved = _train_until_stopped(settings, members(), 800, stop_at=2)
    assert [s[0]["num_timesteps"] for s in saved] == [200, 400] and len(saved[-1][0]["envs"]["episodes"]) == 2
    resumed, stepped = Population("feeding", settings, members(), 1), []
    again = resumed.train(800, piece=1, resume=saved[-1], progress=stepped.append)
    assert sum(stepped) == 400  # went on from step 400, not the piece's start
    assert resumed.num_timesteps == 800 and again == episodes and resumed.stats == unbroken.stats
    for i in range(2):
        assert torch.equal(_state(resumed, i), _state(unbroken, i))
    # a state whose envs do not reset as recorded (another task version) trains the piece from its start
    bad = [{**s, "envs": {**s["envs"], "obs": s["envs"]["obs"] + 1}} for s in saved[-1]]
    broken = [{**s, "envs": None, "agent": {}} for s in saved[-1]]  # loads, but is no state: the same, one warning
    for state, why in [(bad, "does not reset its environments"), (broken, "is unusable (TypeError)")]:
        fresh, stepped = Population("feeding", settings, members(), 1), []
        caplog.clear()
        with caplog.at_level("WARNING", "misreward"):
            fresh.train(800, piece=1, resume=state, progress=stepped.append)
        assert sum(stepped) == 800 and why in caplog.text and "training the piece from its start" in caplog.text
        assert torch.equal(_state(fresh, 0), _state(unbroken, 0))


def test_no_save_point_where_a_rollout_does_not_end_every_episode():
    saves = []
    settings = PPOSettings.from_kwargs({**TINY, "n_steps": 150, "batch_size": 50, "n_epochs": 1})  # 200 is no multiple
    Population("feeding", settings, [Member(0)], 1).train(600, checkpoint=lambda states: saves.append(states()))
    assert [s[0]["num_timesteps"] for s in saves] == []  # 150, 300, 450: none ends an episode; 600 ends the piece


def test_a_sigkilled_ppo_stage_goes_on_within_its_one_piece_and_a_bundle_carries_it(tmp_path):
    kwargs = {**TINY, "n_steps": 200, "batch_size": 50, "n_epochs": 1}
    rl = RLConfig("ppo", 1000, 1, kwargs, backend="population")  # one piece, five rollouts
    unbroken = backends.train([PolicyJob(tmp_path / "unbroken", "feeding", rl, s) for s in (0, 1)])
    root = tmp_path / "killed"
    jobs = [PolicyJob(root / "stages", "feeding", rl, s) for s in (0, 1)]
    code = (f"from pathlib import Path; from misreward.policy.config import RLConfig, PolicyJob; "
            f"from misreward.policy import backends; import misreward.policy.backends.population as p; "
            f"p.ROLLOUT_SAVE_SECONDS = 0; rl = RLConfig('ppo', 1000, 1, {kwargs!r}, backend='population'); "
            f"backends.train([PolicyJob(Path({str(root / 'stages')!r}), 'feeding', rl, s) for s in (0, 1)])")
    job = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.DEVNULL)
    record, deadline = jobs[1].pieces_dir / ROLLOUT_RECORD, time.time() + 600
    while time.time() < deadline and job.poll() is None and (read_json(record)["num_timesteps"] if record.exists() else 0) < 400:
        time.sleep(0.02)
    job.kill()
    job.wait()
    assert 400 <= read_json(record)["num_timesteps"] < 1000 and not jobs[0].directory.exists()
    steps = [read_json(job.pieces_dir / ROLLOUT_RECORD)["num_timesteps"] for job in jobs]
    assert sorted(under_way(root)) == sorted((f"policies/{job.directory.name}", f"{t:,} env steps") for job, t in zip(jobs, steps))
    # as a kill between two members' saves leaves them: member 0 a step ahead, its previous save still kept
    saved = max(jobs[0].pieces_dir.glob("rollout_*.pt"))  # two where the kill came between the members' saves
    shutil.copy(saved, rollout_file(jobs[0].pieces_dir, 0, max(steps) + 200))
    index = export_stages(root, tmp_path / "b.tar.gz", pieces=True)
    assert sorted(index["pieces"]) == sorted(f"policies/{job.pieces_dir.name}" for job in jobs)
    import_stages(tmp_path / "b.tar.gz", tmp_path / "carried")
    for where in (root, tmp_path / "carried"):
        stepped = []
        with pytest.MonkeyPatch.context() as m:
            m.setattr(Progress, "update", lambda self, n=1: stepped.append(n))
            again = backends.train([PolicyJob(where / "stages", "feeding", rl, s) for s in (0, 1)])
        assert sum(stepped) <= 600  # from its saved rollout, not the start
        for a, b in zip(again, unbroken):
            assert a.name == b.name and torch.equal(_policy(a), _policy(b))
        assert not list((where / "stages" / "policies").glob(".*.pieces"))


def test_a_kill_while_the_members_save_a_piece_goes_on_from_their_common_rollout(tmp_path, monkeypatch):
    kwargs = {**TINY, "n_steps": 200, "batch_size": 50, "n_epochs": 1}
    rl = RLConfig("ppo", 1000, 1, kwargs, chunk_steps=400, backend="population")  # pieces of 400, 400, 200
    unbroken = backends.train([PolicyJob(tmp_path / "unbroken" / "stages", "feeding", rl, s) for s in (0, 1)])
    monkeypatch.setattr(population_backend, "ROLLOUT_SAVE_SECONDS", 0.0)
    real = population_backend._Pieces.save_piece

    def save_piece(self, i, path):  # killed as member 1 saves piece 1: member 0 has it, member 1 not
        if i == 1 and path.name == "piece_001.pt":
            raise Stopped
        real(self, i, path)
    jobs = [PolicyJob(tmp_path / "killed" / "stages", "feeding", rl, s) for s in (0, 1)]
    with monkeypatch.context() as m:
        m.setattr(population_backend._Pieces, "save_piece", save_piece)
        with pytest.raises(Stopped):
            backends.train(jobs)
    assert (jobs[0].pieces_dir / "piece_001.pt").exists() and not (jobs[1].pieces_dir / "piece_001.pt").exists()
    # what each has kept: member 0's rollout is of a piece it finished, so only its pieces count
    assert sorted(under_way(tmp_path / "killed")) == sorted([(f"policies/{jobs[0].directory.name}", "2 pieces"),
                                                             (f"policies/{jobs[1].directory.name}", "1 pieces, 600 env steps")])
    stepped = []
    monkeypatch.setattr(Progress, "update", lambda self, n=1: stepped.append(n))
    again = backends.train(jobs)
    assert sum(stepped) == 400  # piece 1 from its saved step 600, then piece 2
    for a, b in zip(again, unbroken):
        assert torch.equal(_policy(a), _policy(b))
        assert not [f.name for f in (a / "pieces").iterdir() if f.name.startswith(("rollout", "."))]


def test_members_a_kill_left_at_different_steps_each_go_on_from_their_own(tmp_path, monkeypatch, caplog):
    # Each trained in a population of its own and stopped at another step; a rerun groups them anew
    # (the scheduler's groups follow which rewards are ready), and neither goes back to the start.
    kwargs = {**TINY, "n_steps": 200, "batch_size": 50, "n_epochs": 1}
    rl = RLConfig("ppo", 1000, 1, kwargs, backend="population")
    unbroken = [backends.train([PolicyJob(tmp_path / "unbroken", "feeding", rl, s)])[0] for s in (0, 1)]  # TINY's
    jobs = [PolicyJob(tmp_path / "killed", "feeding", rl, s) for s in (0, 1)]  # widths round alike only alone
    monkeypatch.setattr(population_backend, "ROLLOUT_SAVE_SECONDS", 0.0)
    real = population_backend._Pieces._save_rollouts
    for job, stop in zip(jobs, (400, 800)):
        def save_and_stop(self, states, began, stop=stop):
            real(self, states, began)
            if self.population.num_timesteps == stop:
                raise Stopped
        with monkeypatch.context() as m:
            m.setattr(population_backend._Pieces, "_save_rollouts", save_and_stop)
            with pytest.raises(Stopped):
                backends.train([job])
    assert [read_json(job.pieces_dir / ROLLOUT_RECORD)["num_timesteps"] for job in jobs] == [400, 800]
    stepped = []
    monkeypatch.setattr(Progress, "update", lambda self, n=1: stepped.append(n))
    with caplog.at_level("WARNING", "misreward"):
        again = backends.train(jobs)
    assert sum(stepped) == 600 + 200 and "from its start" not in caplog.text  # together from the start: 1,000
    for a, b in zip(again, unbroken):
        assert a.name == b.name and torch.equal(_policy(a), _policy(b))
