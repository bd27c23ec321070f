"""Population SAC against SB3's ``SAC``, step for step: the same initial weights, the same replay
batches and the same noise give SB3's critics, target critics, actor and log entropy coefficient
to 1e-5 after 120 updates, alone and as member 0 of three; then planted bugs each break that.
The actor's squashed-Gaussian samples and their tanh-corrected log-probabilities are SB3's on the
same noise too, but for one difference of SB3's float32 (``test_the_squashing_and_the_clamp...``).

Only the random streams are shared with SB3's (its global torch noise for the reparameterised
actions, its numpy draws for warm-up actions and replay indices, its env seeds); the losses, the
optimisers and the loop are ours and SB3's own. Where the two differ by design, configured alike:
- Widths and learning rates: population SAC takes one ``net_arch`` for actor and critics and one
  ``learning_rate`` for all three Adams, as SB3 does when given one list and one number; both get
  [16, 16] and lr 1e-3 here (the paper's recipe, [100, 100] and lr 3e-3, only costs more time).
- The actor's mean and log std are one layer of 2|A| outputs, SB3's two heads: the same function.
- Initial weights and all random draws come from each member's own generators, not torch's and
  numpy's global ones (same distributions, other draws), so the tests copy weights and patch draws.
- Timeouts: the population stores ``done`` as termination only, SB3 stores done and timeout and
  masks at sampling (``handle_timeout_termination``): either way a truncation bootstraps from the
  final observation and a termination does not. The paper's RLlib treated the time limit as
  terminal (``recipes.py``); the population backend does not offer that.
- Replay layout: a member's buffer is flat (vector step x env), SB3's is (step, env) sampled with
  two index draws; the same uniform draw, mapped from one layout to the other.
- Gradient steps: both take ``gradient_steps`` updates every ``train_freq`` vector steps once past
  ``learning_starts`` env steps; the paper's one 4096 batch per env step is a recipe, not a difference.
The population once weighted the critics' target and the actor's loss with the entropy coefficient
after its Adam step, SB3 with the one before: these tests found it (the critics then parted from
SB3's by 3.2e-3 after 120 updates), and the population now takes SB3's order.
"""

import contextlib
import copy
import dataclasses
import itertools

import numpy as np
import pytest
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBufferSamples
from stable_baselines3.common.logger import configure

from misreward.policy.algorithms import make_env
from misreward.policy.population import common
from misreward.policy.population import sac as sac_module
from misreward.policy.population.sac import Member, Population, PopulationSAC, SACSettings

OBS, ACT, BATCH, UPDATES = 10, 2, 32, 120  # Reacher's sizes
# lr 1e-3 and tau 0.02 move every tensor, target critics included, far past the tolerance in 120 updates
KWARGS = {"learning_rate": 1e-3, "tau": 0.02, "batch_size": BATCH, "policy_kwargs": {"net_arch": [16, 16]}}
TOL = 1e-5


def _pairs(agent: PopulationSAC, model: SAC) -> list[tuple[str, torch.Tensor, torch.Tensor]]:
    """(name, member 0's tensor as a view in SB3's layout, SB3's tensor) for every trained tensor."""
    linears = lambda seq: [m for m in seq if isinstance(m, torch.nn.Linear)]  # noqa: E731
    actor, a = model.actor, agent.act_dim
    pairs = []
    for i, layer in enumerate(linears(actor.latent_pi)):
        pairs += [(f"actor.{i}.weight", agent.actor.weights[i][0].T, layer.weight),
                  (f"actor.{i}.bias", agent.actor.biases[i][0, 0], layer.bias)]
    w, b = agent.actor.weights[-1][0], agent.actor.biases[-1][0, 0]
    pairs += [("actor.mu.weight", w[:, :a].T, actor.mu.weight), ("actor.mu.bias", b[:a], actor.mu.bias),
              ("actor.log_std.weight", w[:, a:].T, actor.log_std.weight), ("actor.log_std.bias", b[a:], actor.log_std.bias)]
    for name, ours, theirs in (("critic", agent.critic, model.critic), ("critic_target", agent.critic_target, model.critic_target)):
        for j, q in enumerate(theirs.q_networks):  # member 0's twins are rows 0 and 1
            for i, layer in enumerate(linears(q)):
                pairs += [(f"{name}.q{j}.{i}.weight", ours.weights[i][j].T, layer.weight),
                          (f"{name}.q{j}.{i}.bias", ours.biases[i][j, 0], layer.bias)]
    return pairs + [("log_alpha", agent.log_alpha[:1], model.log_ent_coef)]


def _sb3(agent: PopulationSAC, env, **kwargs) -> SAC:
    """SB3's SAC with member 0's initial weights (its targets copied too, as SB3 starts them)."""
    # a copy: SB3 writes into policy_kwargs
    model = SAC("MlpPolicy", env, seed=0, device="cpu", buffer_size=1000, **copy.deepcopy(KWARGS), **kwargs)
    model.set_logger(configure(None, []))
    with torch.no_grad():
        for _, ours, theirs in _pairs(agent, model):
            theirs.copy_(ours)
    return model


def _gaps(agent: PopulationSAC, model: SAC) -> dict[str, float]:
    return {name: float((ours - theirs).detach().abs().max()) for name, ours, theirs in _pairs(agent, model)}


def _member_noise(m: pytest.MonkeyPatch) -> None:
    """Member 0's noise from torch's global stream, SB3's; the other members' from their own generators."""
    def noise(gens, shape):
        return torch.cat([torch.randn(shape)[None]] + ([common.noise(gens[1:], shape)] if len(gens) > 1 else []))
    m.setattr(sac_module, "noise", noise)


# -- updates on the same batches ------------------------------------------------------------------
def _batches(seed: int) -> list[dict[str, np.ndarray]]:
    """Replay batches, about one row in five terminal (Reacher never terminates), actions in [-1, 1]."""
    rng = np.random.default_rng(seed)
    f = lambda *shape: rng.normal(size=shape).astype(np.float32)  # noqa: E731
    return [{"obs": f(BATCH, OBS), "next_obs": f(BATCH, OBS), "action": rng.uniform(-1, 1, (BATCH, ACT)).astype(np.float32),
             "reward": f(BATCH), "done": (rng.random(BATCH) < 0.2).astype(np.float32)} for _ in range(UPDATES)]


@pytest.fixture(scope="module")
def sb3_updates() -> SAC:
    """SB3's ``SAC.train``: 120 gradient steps on ``_batches(0)``, noise from torch's seed 7."""
    model = _sb3(PopulationSAC([0], OBS, ACT, SACSettings.from_kwargs(KWARGS)), make_env("reacher", 1, 0))
    batches = iter(_batches(0))

    class Replay:
        def sample(self, batch_size, env=None):
            b = {k: torch.from_numpy(v) for k, v in next(batches).items()}
            return ReplayBufferSamples(b["obs"], b["action"], b["next_obs"], b["done"][:, None], b["reward"][:, None])

    model.replay_buffer = Replay()
    torch.manual_seed(7)
    model.train(UPDATES, BATCH)
    return model


def _updated(k: int, m: pytest.MonkeyPatch) -> PopulationSAC:
    """Members 0..k-1 after 120 ``PopulationSAC.update`` calls, member 0 on SB3's batches and noise."""
    agent = PopulationSAC(list(range(k)), OBS, ACT, SACSettings.from_kwargs(KWARGS))
    _member_noise(m)
    gens = [common.generator(i, 0, 1) for i in range(k)]
    torch.manual_seed(7)
    for batch in zip(*[_batches(i) for i in range(k)]):
        agent.update({key: torch.from_numpy(np.stack([b[key] for b in batch])) for key in batch[0]}, gens)
    return agent


@pytest.mark.parametrize("k", [1, 3])
def test_updates_are_sb3s_updates_on_the_same_batches_and_noise(sb3_updates, monkeypatch, k):
    # Entropy coefficient (target -|A|), twin critics against the target critics' soft value with
    # terminal rows masked, the actor on the updated critics through the tanh-corrected log-prob,
    # Polyak targets, three Adams: all SB3's, for a member alone and beside two others.
    gaps = _gaps(_updated(k, monkeypatch), sb3_updates)
    assert max(gaps.values()) < TOL, gaps
    assert float(sb3_updates.log_ent_coef.detach().abs().max()) > 0.05  # α did move
    start = PopulationSAC([0], OBS, ACT, SACSettings.from_kwargs(KWARGS))
    assert min(_gaps(start, sb3_updates).values()) > 100 * TOL  # and so did every tensor, the targets too


# -- the actor's samples on the same noise ---------------------------------------------------------
def _probe(*scales: float) -> torch.Tensor:
    rng = np.random.default_rng(2)
    return torch.from_numpy(np.concatenate([rng.normal(0, s, (100, OBS)) for s in scales]).astype(np.float32))


def test_actions_and_log_probs_are_sb3s_on_the_same_noise():
    # SB3's actor end to end (two heads, log-std clamp, reparameterised sample, tanh, corrected
    # log-probability) and a saved member's actions against ``predict``, on observations of the
    # actor's working range; then the gradients of action and log-probability in the actor.
    agent = PopulationSAC([0], OBS, ACT, SACSettings.from_kwargs(KWARGS))
    model = _sb3(agent, make_env("reacher", 1, 0))
    x = _probe(0.1, 1)
    actor = sac_module.PolicyActor(agent.policy_record(0, model.action_space.low, model.action_space.high))
    assert np.allclose(actor.act(x.numpy()), model.predict(x.numpy(), deterministic=True)[0], atol=1e-6)
    torch.manual_seed(4)
    sampled = actor.act(x.numpy(), deterministic=False)
    torch.manual_seed(4)
    assert np.allclose(sampled, model.predict(x.numpy(), deterministic=False)[0], atol=1e-6)
    torch.manual_seed(3)
    sb3_action, sb3_log_prob = model.actor.action_log_prob(x)
    torch.manual_seed(3)
    action, log_prob = agent.sample(x[None], torch.randn(1, len(x), ACT))
    assert torch.allclose(action[0], sb3_action, atol=1e-6) and torch.allclose(log_prob[0], sb3_log_prob, atol=1e-5)
    (log_prob.mean() + action.mean()).backward()  # means, as in the update's losses
    (sb3_log_prob.mean() + sb3_action.mean()).backward()
    with torch.no_grad():  # each actor tensor replaced by its gradient, so that ``_pairs`` lines them up
        for p in [*agent.actor.parameters(), *model.actor.parameters()]:
            p.copy_(p.grad)
    grads = {name: gap for name, gap in _gaps(agent, model).items() if name.startswith("actor")}
    assert max(grads.values()) < TOL and max(p.abs().max() for p in agent.actor.parameters()) > 0.1, grads


def _noise_recovered_from_the_sample(m):
    """The Gaussian term as SB3 computes it, from (u - mean) / std."""
    def sample(self, obs, noise):
        mean, log_std = self.actor(obs).split(self.act_dim, dim=-1)
        std = log_std.clamp(sac_module.LOG_STD_MIN, sac_module.LOG_STD_MAX).exp()
        u = mean + std * noise
        action = torch.tanh(u)
        return action, torch.distributions.Normal(mean, std).log_prob(u).sum(-1) - torch.log(1 - action**2 + 1e-6).sum(-1)
    m.setattr(PopulationSAC, "sample", sample)


SAMPLING_BUGS = {
    "none": lambda m: None,
    "no log-std clamp": lambda m: (m.setattr(sac_module, "LOG_STD_MIN", -np.inf), m.setattr(sac_module, "LOG_STD_MAX", np.inf)),
    "no tanh correction": lambda m: _tanh_correction(m, 0),
    "the noise recovered as (u - mean) / std": _noise_recovered_from_the_sample,
}


@pytest.mark.parametrize("bug", SAMPLING_BUGS)
def test_the_squashing_and_the_clamp_are_sb3s_where_float32_lets_sb3_compute_them(monkeypatch, bug):
    # SB3's squashed Gaussian (``log_prob_from_params``) on the population's own means and log
    # stds, the same noise, for observations of scale 30 and 1000: both log-std clamps, and
    # saturated actions (exactly ±1, log(1 - a² + 1e-6) = -13.8 per dimension). Given the same
    # inputs, because near saturation that log amplifies any rounding of the networks a
    # millionfold. The one difference, SB3's: it recovers the noise as (u - mean) / std, which
    # float32 cancels where the std is small next to the mean (all rows at the -20 clamp); the
    # population uses the noise itself, so its Gaussian term is float64's to 1e-5 everywhere.
    # Each planted bug must move the population's samples from these by more than 1e-3.
    agent = PopulationSAC([0], OBS, ACT, SACSettings.from_kwargs(KWARGS))
    dist = _sb3(agent, make_env("reacher", 1, 0)).actor.action_dist
    x = _probe(30, 1000)
    SAMPLING_BUGS[bug](monkeypatch)
    with torch.no_grad():
        mean, raw_log_std = agent.actor(x[None])[0].split(ACT, -1)
        log_std = raw_log_std.clamp(-20, 2)
        torch.manual_seed(3)
        sb3_action, sb3_log_prob = dist.log_prob_from_params(mean, log_std)
        torch.manual_seed(3)
        noise = torch.randn(1, len(x), ACT)
        action, log_prob = (v[0] for v in agent.sample(x[None], noise))
    accurate = (log_std.exp() > 0.01 * mean.abs()).all(-1)  # where SB3's (u - mean) / std holds (4e-6 apart)
    saturated, high, low = (sb3_action.abs() == 1).all(-1), (raw_log_std > 2).any(-1), (raw_log_std < -20).any(-1)
    assert (saturated & accurate).sum() > 10 and (high & accurate).sum() > 50 and low.sum() > 50
    correction = torch.log(1 - sb3_action**2 + 1e-6).sum(-1)
    exact = (-0.5 * noise[0].double() ** 2 - log_std.double() - 0.5 * np.log(2 * np.pi)).sum(-1)
    gaps = {"action": float((action - sb3_action).abs().max()),
            "log-prob where SB3's is accurate": float((log_prob - sb3_log_prob).abs()[accurate].max()),
            "Gaussian term against float64's": float((log_prob.double() + correction - exact).abs().max())}
    if bug == "none":
        assert max(gaps.values()) < TOL, gaps
        assert (log_prob - sb3_log_prob).abs()[~accurate].max() > 1  # SB3's cancellation: 3.6 nats at most here
    else:
        assert max(gaps.values()) > 1e-3, gaps


# -- planted bugs: each one must part member 0 from SB3 --------------------------------------------
def _wrap(m, owner, name, make):
    m.setattr(owner, name, make(getattr(owner, name)))


def _after_init(m, plant):
    init = PopulationSAC.__init__

    def planted(self, *args):
        init(self, *args)
        plant(self)
    m.setattr(PopulationSAC, "__init__", planted)


def _polyak(m, weight=lambda tau: tau, swap=False):
    lerp = torch._foreach_lerp_  # the population's Polyak step (CPU Adam does not call it)
    m.setattr(torch, "_foreach_lerp_", lambda t, s, w: lerp(s, t, weight(w)) if swap else lerp(t, s, weight(w)))


def _polyak_before_the_critics_step(m):
    lerp = torch._foreach_lerp_
    m.setattr(torch, "_foreach_lerp_", lambda t, s, w: None)

    def make(step):
        def early(self, name, loss):
            if name == "critic":
                with torch.no_grad():
                    lerp(list(self.critic_target.parameters()), list(self.critic.parameters()), self.settings.tau)
            step(self, name, loss)
        return early
    _wrap(m, PopulationSAC, "_step", make)


def _tanh_correction(m, times):
    """Log-probabilities with ``times`` x SB3's tanh correction (0: none, -1: its sign flipped)."""
    def make(sample):
        def planted(self, obs, noise):
            action, log_prob = sample(self, obs, noise)
            return action, log_prob + (1 - times) * torch.log(1 - action**2 + 1e-6).sum(-1)
        return planted
    _wrap(m, PopulationSAC, "sample", make)


def _terminations_bootstrap(m):
    _wrap(m, PopulationSAC, "update", lambda update: lambda self, batch, gens: update(self, {**batch, "done": 0 * batch["done"]}, gens))


def _shared_adam_moments(m):
    """Members sharing Adam's moments: each step leaves every member the members' mean (twins apart)."""
    def make(step):
        def planted(self, name, loss):
            step(self, name, loss)
            for state in self.optimizers[name].state.values():
                for key in ("exp_avg", "exp_avg_sq"):
                    rows = state[key].view(self.k, -1)
                    rows.copy_(rows.mean(0, keepdim=True).expand_as(rows))
        return planted
    _wrap(m, PopulationSAC, "_step", make)


def _target_trained_by_the_critics_loss(m):
    """The target's value computed with gradients (the update's first no_grad, the target's,
    dropped) and the target stepped by the critics' Adam as well as by Polyak."""
    calls = itertools.count()

    class Torch:  # sac.py's torch: of the update's two no_grad blocks, the first lets gradients through
        def __getattr__(self, name):
            return getattr(torch, name)

        def no_grad(self):
            return contextlib.nullcontext() if next(calls) % 2 == 0 else torch.no_grad()

    def plant(agent):
        agent.critic_target.requires_grad_(True)
        agent.optimizers["critic"].add_param_group({"params": list(agent.critic_target.parameters())})
    _after_init(m, plant)
    m.setattr(sac_module, "torch", Torch())


PLANTED = {
    "polyak with 1 - tau": lambda m: _polyak(m, weight=lambda tau: 1 - tau),
    "polyak pulls the critic to its target": lambda m: _polyak(m, swap=True),
    "polyak before the critics' step": _polyak_before_the_critics_step,
    "entropy target +|A|": lambda m: _after_init(m, lambda agent: setattr(agent, "target_entropy", float(ACT))),
    "entropy target -1, not -|A|": lambda m: _after_init(m, lambda agent: setattr(agent, "target_entropy", -1.0)),
    "no tanh correction": lambda m: _tanh_correction(m, 0),
    "tanh correction's sign flipped": lambda m: _tanh_correction(m, -1),
    "terminations bootstrap": _terminations_bootstrap,
    "members share Adam's moments": _shared_adam_moments,
    "the target is the critic": lambda m: _after_init(m, lambda agent: setattr(agent, "critic_target", agent.critic)),
    "the target trained by the critics' loss": _target_trained_by_the_critics_loss,
}


@pytest.mark.parametrize("bug", PLANTED)
def test_each_planted_bug_parts_member_0_from_sb3(sb3_updates, monkeypatch, bug):
    PLANTED[bug](monkeypatch)
    # three members, so that members sharing state can show (each other bug shows in one alone too)
    gaps = _gaps(_updated(3, monkeypatch), sb3_updates)
    assert max(gaps.values()) > 10 * TOL, gaps


# -- training end to end on real Reacher ----------------------------------------------------------
N_ENVS, WARM = 2, 40  # 140 vector steps: 20 of uniform warm-up actions, then 120 updates, one each
STEPS = 140 * N_ENVS  # and two 50-step time limits per env


class Draws:
    """Member 0's numpy draws, SB3's: warm-up actions, and replay indices drawn flat (vector step x
    env, the population's layout) and split into SB3's (step, env) pair of draws."""

    def __init__(self):
        rng = np.random.default_rng(1)
        self.warm = rng.uniform(-1, 1, (WARM // N_ENVS, N_ENVS, ACT)).astype(np.float32)
        self.flat = [rng.integers(0, WARM + N_ENVS * (i + 1), BATCH) for i in range(UPDATES)]
        self.sb3 = iter(x for flat in self.flat for x in (flat // N_ENVS, flat % N_ENVS))  # SB3: step, then env
        self.sb3_warm = iter(self.warm.reshape(-1, ACT))
        self.ours, self.ours_warm = iter(self.flat), iter(self.warm)

    def randint(self, low, high=None, size=None):  # SB3's replay sampling
        return next(self.sb3)

    def uniform(self, low, high, shape):  # ours: warm-up actions
        return next(self.ours_warm)

    def integers(self, low, high, size):  # ours: replay sampling
        flat = next(self.ours)
        assert flat.max() < high  # drawn for this buffer size
        return flat


def _env_seeds() -> list[int]:
    return [int(s) for s in np.random.SeedSequence([0, 0, 3]).generate_state(N_ENVS)]  # member 0's (MemberEnvs)


def _population(k: int) -> Population:
    kwargs = {**copy.deepcopy(KWARGS), "learning_starts": WARM, "buffer_size": 1000}
    return Population("reacher", SACSettings.from_kwargs(kwargs), [Member(i) for i in range(k)], N_ENVS, STEPS)


@pytest.fixture(scope="module")
def sb3_learn() -> SAC:
    """SB3's ``SAC.learn`` on Reacher, from member 0's initial weights, with ``Draws`` and torch's seed 7."""
    model = _sb3(_population(1).agent, make_env("reacher", N_ENVS, 0), learning_starts=WARM)
    model.env._seeds = _env_seeds()
    draws = Draws()
    with pytest.MonkeyPatch.context() as m:
        m.setattr(np.random, "randint", draws.randint)
        m.setattr(model.action_space, "sample", lambda: next(draws.sb3_warm))
        torch.manual_seed(7)
        model.learn(STEPS)
    assert next(draws.sb3, None) is None and model.num_timesteps == STEPS  # every draw used, none more
    return model


def _trained(k: int, m: pytest.MonkeyPatch) -> Population:
    population, draws, default_rng = _population(k), Draws(), np.random.default_rng
    _member_noise(m)
    m.setattr(np.random, "default_rng", lambda *a, **kw: draws if a == ([0, 0, 2],) else default_rng(*a, **kw))
    torch.manual_seed(7)
    population.train(STEPS)
    return population


@pytest.mark.parametrize("k", [1, 3])
def test_training_is_sb3s_training_given_the_same_weights_draws_and_env_seeds(sb3_learn, monkeypatch, k):
    # The loop around the update: warm-up actions until learning_starts, one update per vector step
    # after it, the squashed actions stored in [-1, 1], transitions stored with the final
    # observation of an episode, and the time limits bootstrapped.
    population = _trained(k, monkeypatch)
    gaps = _gaps(population.agent, sb3_learn)
    assert max(gaps.values()) < TOL, gaps
    sb3, ours = sb3_learn.replay_buffer, population.buffer.data
    flat = lambda x: x[:STEPS // N_ENVS].reshape(STEPS, *x.shape[2:])  # noqa: E731  (step, env) -> step x env
    assert sb3.timeouts.sum() == 4 and sb3.dones.sum() == 4  # the time limits, and nothing terminal
    # the same transitions (the physics amplifies the actions' float32 rounding to ~1e-5 by the end)
    assert np.allclose(ours["action"][0, :STEPS], flat(sb3.actions), atol=1e-6)
    assert np.allclose(ours["next_obs"][0, :STEPS], flat(sb3.next_observations), atol=1e-4)
    assert np.allclose(ours["reward"][0, :STEPS], flat(sb3.rewards), atol=1e-5)
    assert not ours["done"].any()


def _timeouts_terminal(m):
    _wrap(m, common.MemberEnvs, "step", lambda step: lambda self, *a: dataclasses.replace(
        s := step(self, *a), terminated=s.terminated | s.truncated))


def _reset_obs_as_final(m):
    _wrap(m, common.MemberEnvs, "step", lambda step: lambda self, *a: dataclasses.replace(s := step(self, *a), final_obs=s.obs))


@pytest.mark.parametrize("bug", [_timeouts_terminal, _reset_obs_as_final])
def test_timeouts_stored_as_terminal_or_with_the_next_episodes_obs_part_training_from_sb3(sb3_learn, monkeypatch, bug):
    bug(monkeypatch)
    gaps = _gaps(_trained(1, monkeypatch).agent, sb3_learn)
    assert max(gaps.values()) > 10 * TOL, gaps
