"""Named recipes: how a reward model or an RL policy is trained, as the paper ran it or as we do.

A recipe is a set of overrides that any preset can take (``misreward run --reward-recipe paper
--rl-recipe paper``, or ``pipeline.preset("paper", reward_recipe="paper")``); the preset
``paper-exact`` is the paper preset with both.

**Reward, "paper"** (Alg. 1 of the appendix, as in T-REX's code it builds on): one Adam step per
labelled pair, raw (unstandardised) inputs, and the appendix's tuned learning rate and weight
decay per task: Reacher lr 0.01, weight decay 1e-4; Feeding 1e-3, 1e-5; Itch Scratching 1e-3, 1e-3
(other tasks take Reacher's). "ours" is ``RewardConfig()``: 512-pair minibatches, lr 1e-3,
standardised inputs.

**SAC, "paper"** (RLlib 1.x SAC with the appendix's settings): Q and policy nets [100, 100],
actor, critic and entropy lr 3e-3 (SB3 has one learning rate for all three: the same value),
train batch 4096, learning_starts 1000, and the time limit treated as terminal (RLlib's
``no_done_at_end=False``; in SB3, ``handle_timeout_termination=False``). Update-to-data ratio:
RLlib 1.x's DQN/SAC execution plan alternates a store op and a replay-and-train op round robin
with weights ``calculate_rr_weights`` = [1, 1] when ``training_intensity`` is None; a store op
adds one rollout fragment (SAC's ``rollout_fragment_length`` = 1, ``num_workers`` = 0, one env),
so it trains **one batch of 4096 per env step**. SB3 expresses that exactly with one env,
``train_freq=1``, ``gradient_steps=1``. ``timesteps_per_iteration=400`` only sets RLlib's
reporting interval. Defaults that already agree: buffer 1e6, tau 5e-3, target update every step,
initial α 1, target entropy −|A|, twin Q, ReLU, squashed Gaussian. A 4096 batch every env step
costs 13x today's recipe: 45 ms per update, ~12.6 core-hours per 1M steps on these machines
(``benchmarks/bench_sac_recipes.py``). "paper-fast" keeps everything but takes one update per 8 env
steps (8 envs): 1.4 core-hours per 1M steps.

**SAC, "population"**: the paper's [100, 100] networks and lr 3e-3 with today's batch of 256 and 4
envs (one update per vector step), on the population backend (``misreward.policy.population``): the
GT and PREF policies of a run or a study train as batched populations, ~2.4 ms per policy-update at
9 members against SB3's 14 ms at [256, 256]. At 80k Reacher steps its GT policies succeed 0.96-0.98
(3 seeds) against 0.90-0.94 at lr 1e-3 and 0.40 at SB3's 3e-4 (docs/population.md). **PPO,
"population"**: the task's own PPO (the assistive tasks' is already the paper's) on the same backend,
which matches SB3's ``PPO.learn`` to 1e-5 given SB3's random draws; Feeding trains at 2.3x SB3's
rate per policy at 9 members, its physics now the limit.

**"fast"**: the population recipe for the algorithms whose fidelity check holds
(``benchmarks/bench_population.py --fidelity``: 3 seeds trained both ways end with the same true
return and success, docs/population.md), so far SAC (Reacher, 120k steps); the ``paper`` preset
trains with it. An algorithm it leaves out stays on SB3.
"""

from __future__ import annotations

from misreward.errors import MisrewardError

REWARD_RECIPES: dict[str, dict] = {
    "ours": {},
    "paper": {"batch_pairs": 1, "lr": 0.01, "weight_decay": 1e-4, "normalize": False},
}
# The appendix's tuned (lr, weight decay) per task, for the paper recipe; Reacher's are its defaults above.
PAPER_REWARD_TUNING = {"feeding": (1e-3, 1e-5), "itch_scratching": (1e-3, 1e-3)}

_PAPER_SAC = {"policy_kwargs": {"net_arch": [100, 100]}, "learning_rate": 3e-3, "batch_size": 4096,
              "learning_starts": 1000, "train_freq": 1, "gradient_steps": 1,
              "replay_buffer_kwargs": {"handle_timeout_termination": False}}
# (algorithm, recipe) -> RLConfig fields; "ours" is the preset's own RL.
RL_RECIPES: dict[str, dict[str, dict]] = {
    "ours": {},
    "paper": {"sac": {"n_envs": 1, "kwargs": _PAPER_SAC}},
    "paper-fast": {"sac": {"n_envs": 8, "kwargs": _PAPER_SAC}},
    "population": {"sac": {"backend": "population", "kwargs": {"learning_rate": 3e-3, "policy_kwargs": {"net_arch": [100, 100]}}},
                   "ppo": {"backend": "population"}},
}
# Algorithms whose population path matched SB3 in the fidelity benchmark (docs/population.md).
FAST_PATH = ("sac",)
RL_RECIPES["fast"] = {algo: RL_RECIPES["population"][algo] for algo in FAST_PATH}


def reward_recipe(name: str, task: str | None = None) -> dict:
    """The RewardConfig fields of a reward recipe; the paper's with ``task``'s tuned lr and weight decay."""
    if name not in REWARD_RECIPES:
        raise MisrewardError(f"unknown reward recipe {name!r}; use one of {', '.join(REWARD_RECIPES)}")
    fields = dict(REWARD_RECIPES[name])
    if name == "paper" and task in PAPER_REWARD_TUNING:
        fields["lr"], fields["weight_decay"] = PAPER_REWARD_TUNING[task]
    return fields


def rl_recipe(name: str, algo: str) -> dict:
    """The RLConfig fields of an RL recipe for ``algo``; a recipe without that algorithm is an error."""
    if name not in RL_RECIPES:
        raise MisrewardError(f"unknown RL recipe {name!r}; use one of {', '.join(RL_RECIPES)}")
    if name == "ours":
        return {}
    if algo not in RL_RECIPES[name]:
        raise MisrewardError(f"RL recipe {name!r} is defined for {', '.join(RL_RECIPES[name])}, not {algo}; "
                             f"the task's preset already uses the paper's {algo.upper()} settings where it has them")
    return {k: (dict(v) if isinstance(v, dict) else v) for k, v in RL_RECIPES[name][algo].items()}
