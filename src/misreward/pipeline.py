"""The spine: expert -> noise-injected trajectories -> teacher labels -> reward model -> PREF and
GT policies -> evaluation -> Table 1. Each stage is a cached directory under ``root`` (see
``artifacts``), so reruns and other runs reuse finished experts, datasets, rewards and policies.

The appendix's variants add stages without changing the main study's: ``data_source="checkpoints"``
takes the train / val trajectories from the expert's RL checkpoints (a re-run of the expert's
training that saves them), ``kl_penalty=λ>0`` trains PREF on r̂ − λ·logit of a discriminator stage.
"""

from __future__ import annotations

import logging
import shutil
import zipfile
from copy import deepcopy
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from misreward import recipes, tasks, teachers
from misreward.artifacts import load_error, read_json, run_stage, stage_dir, write_json
from misreward.data.pairs import all_pairs, size_to_count
from misreward.data.checkpoints import checkpoint_rollouts
from misreward.data.rollouts import noise_injection
from misreward.data.trajectories import Trajectories
from misreward.diagnostics.kl import fit_discriminator
from misreward.errors import MisrewardError, check
from misreward.evaluation.policy_eval import evaluate_policy, learned_returns, summarize
from misreward.evaluation.rows import RunRow
from misreward.evaluation.table import aggregate
from misreward.policy.algorithms import RLConfig, check_compatible, load_policy, policy_fn, train_policy
from misreward.policy.kl_penalty import PenalizedReward
from misreward.reward import external
from misreward.reward.discriminator import Discriminator
from misreward.reward.model import RewardModel
from misreward.reward.train import PreferenceSet, RewardConfig, evaluate, train_reward
from misreward.validation import check_config

log = logging.getLogger("misreward")
SPLITS = ("train", "val", "test")
DATA_SOURCES = ("noise", "checkpoints")
CHECKPOINTS = 6  # T-REX source: snapshots of the expert's training, the initial policy to the final one
DISCRIMINATOR_TRAJECTORIES = 50  # per side, for the KL penalty's discriminator (the paper's KL diagnostic uses 50)


@dataclass
class OnlineConfig:
    """Each round of the online loop (``iterations`` > 0; see ``misreward.iterative``). Paper (Reacher,
    SAC): 10 rollouts, 10 reward epochs and 100 RLlib iterations of 400 steps, i.e. 40k RL steps per
    round, 4% of its 1M offline steps, for 50 rounds."""

    rollouts: int = 10  # trajectories of the current policy labelled per round (paper: 10)
    reward_epochs: int = 10  # reward fine-tuning epochs per round (paper: 10)
    rl_fraction: float = 0.04  # RL fine-tuning steps per round, as a fraction of rl.steps (paper: 40k / 1M)

    def round_steps(self, rl_steps: int) -> int:
        """The RL steps of one round for an offline budget of ``rl_steps``; one-line errors for bad settings."""
        check(int(self.rollouts) == self.rollouts >= 1, f"online.rollouts must be an integer >= 1; got {self.rollouts}")
        check(int(self.reward_epochs) == self.reward_epochs >= 1, f"online.reward_epochs must be an integer >= 1; got {self.reward_epochs}")
        steps = int(round(self.rl_fraction * rl_steps)) if np.isfinite(self.rl_fraction) else 0
        check(steps >= 1, f"online.rl_fraction={self.rl_fraction} of rl.steps={rl_steps} gives {steps} RL steps per round; "
                          f"raise it so that a round fine-tunes the policy")
        return steps


@dataclass
class PipelineConfig:
    task: str = "reacher"
    feature_sets: tuple[str, ...] = ("full", "causal")
    size: str = "L"  # S / M / L or a number of training trajectories
    n_val: int = 60
    n_test: int = 60
    epsilons: tuple[float, ...] = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
    teacher: str = "oracle"
    seeds: tuple[int, ...] = (0,)
    expert: RLConfig = field(default_factory=RLConfig)
    expert_seed: int = 0
    rl: RLConfig = field(default_factory=RLConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    eval_episodes: int = 100
    # The paper's appendix variants; the defaults are the main study and leave stage hashes as they were.
    data_source: str = "noise"  # noise (ε-greedy expert) | checkpoints (T-REX: the expert's RL checkpoints)
    kl_penalty: float = 0.0  # λ: PREF trains on r̂ − λ·logit of a discriminator of RL vs reward-learning data
    iterations: int = 0  # rounds of the appendix's online loop after PREF (0: offline only)
    online: OnlineConfig = field(default_factory=OnlineConfig)  # the settings of each round

    @staticmethod
    def from_dict(d: dict) -> "PipelineConfig":
        d = dict(d)
        d["expert"], d["rl"] = RLConfig(**d["expert"]), RLConfig(**d["rl"])
        d["reward"] = RewardConfig(**{**d["reward"], "hidden": tuple(d["reward"]["hidden"])})
        d["online"] = OnlineConfig(**d.get("online", {}))  # configs saved before the field lack it
        for k in ("feature_sets", "epsilons", "seeds"):
            d[k] = tuple(d[k])
        return PipelineConfig(**d)


PRESETS = {
    # The demo: one seed, size M, SAC for 80k steps, where Reacher training success already
    # reaches 0.81-0.84 in all three seeds of docs/results.md; the expert is the GT policy, so three
    # RL runs in all, 12.4 min on 2 cores.
    "quick": PipelineConfig(size="M", expert=RLConfig("sac", 80_000), rl=RLConfig("sac", 80_000), eval_episodes=50),
    # The README's demo: the quick budget with the paper's per-pair reward training, where the
    # distractor reward pays for holding the arm still (PREF success 0.10 vs GT 0.86), next to the
    # causal features; docs/results.md has its 3 seeds and why removing distractors is not enough.
    "demo": PipelineConfig(size="M", expert=RLConfig("sac", 80_000),
                           rl=RLConfig("sac", 80_000), eval_episodes=50,
                           reward=RewardConfig(**recipes.REWARD_RECIPES["paper"])),
    # The paper's setting (Reacher): size L, SAC, 1M RL steps, 3 seeds. Each policy takes ~45 min
    # on a core here, so it trains in resumable pieces of 250k steps (replay buffer carried on).
    "paper": PipelineConfig(size="L", seeds=(0, 1, 2), expert=RLConfig("sac", 1_000_000, chunk_steps=250_000),
                            rl=RLConfig("sac", 1_000_000, chunk_steps=250_000), eval_episodes=100),
}


# Presets that are another preset trained with named recipes (``misreward.recipes``):
# name -> (base preset, reward recipe, RL recipe, expert's RL recipe).
RECIPE_PRESETS = {
    "paper-exact": ("paper", "paper", "paper", "ours"),
    # The demo's experiment as populations: its expert and data (cached by the demo) are shared.
    "demo-population": ("demo", "paper", "population", "ours"),
    # The paper's budget (3 seeds, 1M steps, size L) as populations, the expert included: the
    # expert trains with the GT policies, then the six PREF policies as two populations of three.
    "paper-population": ("paper", "paper", "population", "population"),
}


def preset_names() -> list[str]:
    return sorted([*PRESETS, *RECIPE_PRESETS])


def preset(name: str, task: str | None = None, reward_recipe: str | None = None, rl_recipe: str | None = None,
           **overrides) -> PipelineConfig:
    """A preset's config; with ``task``, the task's own RL for that preset (``TaskSpec.rl_presets``).

    ``reward_recipe`` / ``rl_recipe`` (``misreward.recipes``) change how the reward model and the
    PREF / GT policies are trained; the expert keeps the preset's RL, so recipes share its data.
    An RL recipe applies to the algorithms it defines (``paper-exact`` leaves the assistive tasks'
    PPO, already the paper's, as it is; naming ``rl_recipe`` for another algorithm is an error).
    """
    base, default_reward, default_rl, expert_rl = RECIPE_PRESETS.get(name, (name, "ours", "ours", "ours"))
    if base not in PRESETS:
        raise MisrewardError(f"unknown preset {name!r}; use one of {', '.join(preset_names())}")
    cfg = PRESETS[base]
    if task is not None:
        rl = tasks.get(task).rl_presets.get(base)
        cfg = replace(cfg, task=task, **({"expert": RLConfig(**deepcopy(rl)), "rl": RLConfig(**deepcopy(rl))} if rl else {}))
    cfg = replace(cfg, reward=replace(cfg.reward, **recipes.reward_recipe(reward_recipe or default_reward)))
    rl_name = rl_recipe or default_rl
    if rl_recipe is not None or cfg.rl.algo in recipes.RL_RECIPES[rl_name]:
        cfg = replace(cfg, rl=replace(cfg.rl, **recipes.rl_recipe(rl_name, cfg.rl.algo)))
    if cfg.expert.algo in recipes.RL_RECIPES[expert_rl]:
        cfg = replace(cfg, expert=replace(cfg.expert, **recipes.rl_recipe(expert_rl, cfg.expert.algo)))
    return replace(cfg, **overrides)


# -- stages ----------------------------------------------------------------------------------
# Each stage's config (hence its directory name) comes from a pure function of the names of the
# stages it builds on, so a plan can say which stages a run needs before anything runs.
def policy_config(task: str, rl: RLConfig, seed: int, reward: str | None = None, checkpoints: int = 0,
                  kl_penalty: float = 0.0, discriminator: str | None = None) -> dict:
    """A policy stage's config; ``reward`` and ``discriminator`` are stage names (directory names)."""
    config = {"task": task, "rl": rl.resolved(), "seed": seed, "reward": reward}
    if checkpoints:
        config["checkpoints"] = int(checkpoints)
    if kl_penalty:
        config.update(kl_penalty=float(kl_penalty), discriminator=discriminator)
    return config


def evaluation_config(policy: str, n_episodes: int, seed: int, stochastic: bool = False) -> dict:
    config = {"policy": policy, "n_episodes": n_episodes, "seed": seed}
    if stochastic:  # only then: deterministic evaluations keep their hashes
        config["stochastic"] = True
    return config


def dataset_config(cfg: "PipelineConfig", expert: str, seed: int, checkpoints: str | None = None) -> dict:
    counts = {"train": size_to_count(cfg.size), "val": cfg.n_val, "test": cfg.n_test}
    config = {"task": cfg.task, "expert": expert, "epsilons": cfg.epsilons, "counts": counts, "seed": seed}
    if checkpoints is not None:
        config.update(source="checkpoints", checkpoints=checkpoints)
    return config


def discriminator_config(dataset: str, rollouts: str, seed: int) -> dict:
    return {"dataset": dataset, "rollouts": rollouts, "trajectories": DISCRIMINATOR_TRAJECTORIES, "seed": seed}


def reward_config(cfg: "PipelineConfig", dataset: str, feature_set: str, seed: int) -> dict:
    spec = tasks.get(cfg.task)
    names = [spec.columns[i] for i in spec.resolve(feature_set)]
    return {"dataset": dataset, "features": names, "reward": cfg.reward, "teacher": cfg.teacher, "seed": seed}


def policy_stage(root: Path, task: str, rl: RLConfig, seed: int, reward_dir: Path | None = None,
                 checkpoints: int = 0, kl_penalty: float = 0.0, discriminator_dir: Path | None = None) -> Path:
    """A policy trained on the true reward (``reward_dir`` None: GT / expert) or a learned one (PREF).

    ``checkpoints``: also save that many snapshots over training (see ``train_policy``).
    ``kl_penalty`` λ > 0 with ``discriminator_dir``: PREF on r̂ − λ·logit_D (``PenalizedReward``).
    Either adds keys to the stage's config only when used, so default stages keep their hashes.
    ``rl.chunk_steps`` trains in pieces kept beside the stage until it is done (``.HASH.pieces``):
    a rerun after an interruption goes on from the last finished piece.
    """
    rl = rl.resolved()
    check(kl_penalty == 0 or (reward_dir is not None and discriminator_dir is not None),
          "a KL-penalised policy needs a learned reward and a discriminator stage")
    if rl.backend == "population":  # a population of one; runs group theirs first (train_populations)
        from misreward.policy.population.stages import PolicyJob, train_population

        check(not checkpoints, "the population backend keeps no RL checkpoints; the T-REX data source needs an "
                               "expert with backend='sb3'")
        return train_population([PolicyJob(root, task, rl, seed, reward_dir, kl_penalty, discriminator_dir)])[0]
    config = policy_config(task, rl, seed, reward_dir.name if reward_dir else None, checkpoints, kl_penalty,
                           discriminator_dir.name if kl_penalty else None)

    def build(out: Path) -> None:
        reward_fn = columns = None
        if reward_dir is not None:
            spec = tasks.get(task)
            model = external.load(reward_dir)  # the pipeline's RewardModel or a user's reward (misreward check)
            reward_fn, columns = model.predict, spec.resolve(model.feature_names)
            if kl_penalty:  # the discriminator reads every feature column
                reward_fn = PenalizedReward(model, columns, Discriminator.load(discriminator_dir), kl_penalty)
                columns = np.arange(spec.dim)
        desc = f"RL {'PREF' if reward_dir else 'GT'}{f' λ={kl_penalty:g}' if kl_penalty else ''} ({rl.algo}, seed {seed})"
        _, info = train_policy(task, rl, seed, out, reward_fn, columns, desc=desc, checkpoints=checkpoints,
                               pieces_dir=pieces_dir)
        if pieces_dir.exists():  # the stage keeps its pieces: the policy after each chunk of training
            shutil.copytree(pieces_dir, out / "pieces")
        write_json(out / "metrics.json", info)

    final = stage_dir(root, "policies", config)
    pieces_dir = final.parent / f".{final.name}.pieces"
    done = run_stage(root, "policies", config, build)
    shutil.rmtree(pieces_dir, ignore_errors=True)
    return done


def stage_policy(policy_dir: Path, file: str = "policy.zip", deterministic: bool = True):
    """Action function of a policy stage's final policy (or one of its checkpoints): its mean
    action, or with ``deterministic=False`` actions sampled from it."""
    try:
        rl = read_json(policy_dir / "config.json")["config"]["rl"]
        if rl.get("backend") == "population":
            from misreward.policy.population.stages import load_stage_policy

            check(file == "policy.zip", f"population policy stages keep no checkpoints ({file}); only their final policy")
            actor = load_stage_policy(policy_dir)
            return lambda obs: actor.act(obs, deterministic)  # sampled with torch's global RNG, as SB3's
        return policy_fn(load_policy(policy_dir / file, rl["algo"]), deterministic)
    except (OSError, ValueError, KeyError, EOFError, RuntimeError, zipfile.BadZipFile) as e:  # truncated or edited
        raise load_error(policy_dir, f"the policy {file}", e) from None


def evaluation_stage(root: Path, task: str, policy_dir: Path, n_episodes: int, seed: int,
                     stochastic: bool = False) -> Path:
    """Rollouts of a policy stage on fresh episodes (the same start states for every policy of a
    seed), with its mean actions or, ``stochastic``, actions sampled from it (torch seeded)."""
    config = evaluation_config(policy_dir.name, n_episodes, seed, stochastic)

    def build(out: Path) -> None:
        torch.manual_seed(10_000 + seed)
        policy = stage_policy(policy_dir, deterministic=not stochastic)
        trajectories = evaluate_policy(task, policy, n_episodes, seed=10_000 + seed)
        trajectories.save(out / "rollouts.npz")
        write_json(out / "summary.json", summarize(trajectories))

    return run_stage(root, "evaluations", config, build)


def dataset_stage(root: Path, cfg: PipelineConfig, expert_dir: Path, seed: int) -> Path:
    """Disjoint train / val / test sets, of ε-greedy expert rollouts (equal numbers per ε) or, for
    ``cfg.data_source == "checkpoints"``, train / val of the expert's RL checkpoints (equal numbers
    per checkpoint; ``source`` is the checkpoint's step). The test set is noise-injected for every
    source, identical to the noise dataset's, so test accuracy and the random-policy (ε = 1)
    baseline compare across sources. The summary's sweep gives return and success per source."""
    ckpt_dir = None
    if cfg.data_source == "checkpoints":
        # The cached expert has no checkpoints: the same training again (same config and seed), saving them.
        ckpt_dir = policy_stage(root, cfg.task, cfg.expert, cfg.expert_seed, checkpoints=CHECKPOINTS)
    config = dataset_config(cfg, expert_dir.name, seed, ckpt_dir.name if ckpt_dir else None)
    counts = config["counts"]

    def build(out: Path) -> None:
        expert = stage_policy(expert_dir)
        sample = lambda n, s: noise_injection(cfg.task, expert, n, cfg.epsilons, seed=s)  # noqa: E731
        sweep_key = ("epsilon_sweep", "epsilon")
        if ckpt_dir is not None:
            snapshots = [(c["step"], stage_policy(ckpt_dir, c["file"])) for c in read_json(ckpt_dir / "metrics.json")["checkpoints"]]
            train_sample = lambda n, s: checkpoint_rollouts(cfg.task, snapshots, n, seed=s)  # noqa: E731
            sweep_key = ("checkpoint_sweep", "step")
        summary = {"counts": counts}
        for k, split in enumerate(SPLITS):
            make = train_sample if ckpt_dir is not None and split != "test" else sample
            trajectories = make(counts[split], 3 * seed + k + 1)
            trajectories.save(out / f"{split}.npz")
            if split == "train":
                summary[sweep_key[0]] = trajectories.sweep(sweep_key[1])
        write_json(out / "summary.json", summary)

    return run_stage(root, "datasets", config, build)


def discriminator_stage(root: Path, dataset_dir: Path, rollouts_dir: Path, seed: int) -> Path:
    """The KL penalty's discriminator, trained once offline on all feature columns: the reward's
    training trajectories (p, label 0) vs rollouts of the unpenalised PREF policy (q, label 1), up
    to ``DISCRIMINATOR_TRAJECTORIES`` each. Saves ``discriminator.pt`` and its held-out KL metrics."""
    config = discriminator_config(dataset_dir.name, rollouts_dir.name, seed)

    def build(out: Path) -> None:
        rng = np.random.default_rng(seed)
        p, q = (t.subset(np.sort(rng.choice(len(t), min(len(t), DISCRIMINATOR_TRAJECTORIES), replace=False)))
                for t in (Trajectories.load(dataset_dir / "train.npz"), Trajectories.load(rollouts_dir / "rollouts.npz")))
        disc, kl = fit_discriminator(p.features, q.features, p.lengths, q.lengths, seed=seed)
        disc.save(out)
        write_json(out / "metrics.json", kl.to_dict())

    return run_stage(root, "discriminators", config, build)


def penalty_discriminator(root: Path, cfg: PipelineConfig, dataset_dir: Path, pref_dir: Path, seed: int) -> Path:
    """The discriminator stage of the KL penalty: the reward-learning data vs ``pref_dir``'s rollouts."""
    rollouts_dir = evaluation_stage(root, cfg.task, pref_dir, cfg.eval_episodes, seed)
    return discriminator_stage(root, dataset_dir, rollouts_dir, seed)


def kl_penalized(root: Path, cfg: PipelineConfig, dataset_dir: Path, reward_dir: Path, pref_dir: Path,
                 seed: int) -> tuple[Path, Path | None]:
    """(PREF policy, discriminator stage) for ``cfg.kl_penalty``: ``pref_dir`` itself for λ = 0; for
    λ > 0 a policy on r̂ − λ·logit_D, D trained on the evaluation rollouts of ``pref_dir``."""
    if not cfg.kl_penalty:
        return pref_dir, None
    disc_dir = penalty_discriminator(root, cfg, dataset_dir, pref_dir, seed)
    return policy_stage(root, cfg.task, cfg.rl, seed, reward_dir, kl_penalty=cfg.kl_penalty, discriminator_dir=disc_dir), disc_dir


def preference_set(trajectories: Trajectories, columns: np.ndarray, teacher: str, seed: int):
    labelling = teachers.label(trajectories.rewards, all_pairs(len(trajectories)), teacher, seed, trajectories.lengths)
    data = PreferenceSet(trajectories.select(columns), labelling.pairs, labelling.labels, trajectories.lengths)
    return data, labelling


def reward_stage(root: Path, cfg: PipelineConfig, dataset_dir: Path, feature_set: str, seed: int) -> Path:
    """Train and val pairs labelled by the configured teacher; test pairs by the oracle."""
    config = reward_config(cfg, dataset_dir.name, feature_set, seed)
    columns, names = tasks.get(cfg.task).resolve(feature_set), config["features"]

    def build(out: Path) -> None:
        splits = {s: Trajectories.load(dataset_dir / f"{s}.npz") for s in SPLITS}
        train, labelling = preference_set(splits["train"], columns, cfg.teacher, seed)
        val, _ = preference_set(splits["val"], columns, cfg.teacher, seed + 1)
        test, _ = preference_set(splits["test"], columns, "oracle", 0)
        model, metrics = train_reward(train, val, names, cfg.reward, seed)
        metrics["test_accuracy"] = evaluate(model, test)["accuracy"]
        metrics["labelling"] = labelling.stats()
        model.save(out)
        write_json(out / "metrics.json", metrics)

    return run_stage(root, "rewards", config, build)


# -- the whole run ---------------------------------------------------------------------------
def check_variants(cfg: PipelineConfig) -> None:
    """One-line errors for the appendix variants' fields (also checked by studies before any cell runs)."""
    check(cfg.data_source in DATA_SOURCES, f"unknown data source {cfg.data_source!r}; use one of {', '.join(DATA_SOURCES)}")
    check(isinstance(cfg.kl_penalty, (int, float)) and np.isfinite(cfg.kl_penalty) and cfg.kl_penalty >= 0,
          f"kl_penalty must be a finite number >= 0; got {cfg.kl_penalty}")
    check(int(cfg.iterations) == cfg.iterations and cfg.iterations >= 0, f"iterations must be an integer >= 0; got {cfg.iterations}")
    if cfg.iterations:
        cfg.online.round_steps(cfg.rl.steps)
    population = "the population backend trains GT and PREF policies from scratch; {} needs backend='sb3'"
    if cfg.rl.resolved().backend == "population":
        check(not cfg.iterations, population.format("the online loop (iterations), which fine-tunes a policy,"))
    if cfg.expert.resolved().backend == "population":
        check(cfg.data_source != "checkpoints", population.format("data_source='checkpoints' (the expert's RL checkpoints)"))


def check_run(cfg: PipelineConfig) -> None:
    """Fail on bad names, sizes and ranges before any training (one line; see ``validation.RULES``)."""
    check_config(cfg)
    spec = tasks.get(cfg.task)
    for fs in cfg.feature_sets:
        spec.resolve(fs)
    size_to_count(cfg.size)
    teachers.parse(cfg.teacher)
    check_variants(cfg)
    for rl in (cfg.expert, cfg.rl):
        check_compatible(cfg.task, rl.resolved().algo)


def evaluations(root: Path, task: str, policy_dir: Path, n_episodes: int, seed: int) -> tuple[Path, Path]:
    """The deterministic and the sampled-action evaluation stages of a policy."""
    return tuple(evaluation_stage(root, task, policy_dir, n_episodes, seed, stochastic) for stochastic in (False, True))


def pref_policy(root: Path, cfg: PipelineConfig, dataset_dir: Path, feature_set: str, seed: int) -> tuple[Path, Path, Path | None]:
    """(reward, PREF policy, KL discriminator or None) of a feature set and seed."""
    reward_dir = reward_stage(root, cfg, dataset_dir, feature_set, seed)
    pref_dir = policy_stage(root, cfg.task, cfg.rl, seed, reward_dir)
    return (reward_dir, *kl_penalized(root, cfg, dataset_dir, reward_dir, pref_dir, seed))


def population_jobs(stages: Path, cfg: PipelineConfig) -> list:
    """The GT and PREF policy stages of ``cfg`` as population jobs, named from configs alone
    (nothing is built: a PREF job's reward stage must exist before it trains)."""
    from misreward.policy.population.stages import PolicyJob

    expert = stage_dir(stages, "policies", policy_config(cfg.task, cfg.expert, cfg.expert_seed)).name
    checkpoints = (stage_dir(stages, "policies", policy_config(cfg.task, cfg.expert, cfg.expert_seed, checkpoints=CHECKPOINTS)).name
                   if cfg.data_source == "checkpoints" else None)
    jobs = []
    for seed in cfg.seeds:
        dataset = stage_dir(stages, "datasets", dataset_config(cfg, expert, seed, checkpoints)).name
        jobs.append(PolicyJob(stages, cfg.task, cfg.rl, seed))
        jobs += [PolicyJob(stages, cfg.task, cfg.rl, seed, stage_dir(stages, "rewards", reward_config(cfg, dataset, fs, seed)))
                 for fs in cfg.feature_sets]
    return jobs


def train_populations(stages: Path, cfg: PipelineConfig, workers: int = 1) -> None:
    """The population backend's policies of a run, trained before the per-seed loop finds them
    cached: the expert with the GT policies that share its RL (all ready at once), then the datasets
    and rewards, then every other GT and PREF policy, in as few populations as ``workers`` allow."""
    from misreward.policy.population.groups import train_groups
    from misreward.policy.population.stages import PolicyJob

    jobs = population_jobs(stages, cfg) if cfg.rl.resolved().backend == "population" else []
    if cfg.expert.resolved().backend == "population":
        expert = PolicyJob(stages, cfg.task, cfg.expert, cfg.expert_seed)
        record = cfg.expert.resolved().record()
        train_groups([expert, *(j for j in jobs if j.reward_dir is None and j.rl.resolved().record() == record)], workers)
    expert_dir = policy_stage(stages, cfg.task, cfg.expert, cfg.expert_seed)
    for seed in cfg.seeds:
        dataset_dir = dataset_stage(stages, cfg, expert_dir, seed)
        for fs in cfg.feature_sets:
            reward_stage(stages, cfg, dataset_dir, fs, seed)
    train_groups(jobs, workers)


def _gt_job(cfg_dict: dict, stages: str, seed: int) -> None:
    cfg = PipelineConfig.from_dict(cfg_dict)
    evaluations(Path(stages), cfg.task, policy_stage(Path(stages), cfg.task, cfg.rl, seed), cfg.eval_episodes, seed)


def _pref_job(cfg_dict: dict, stages: str, dataset_dir: str, feature_set: str, seed: int) -> None:
    cfg = PipelineConfig.from_dict(cfg_dict)
    _, pref_dir, _ = pref_policy(Path(stages), cfg, Path(dataset_dir), feature_set, seed)
    evaluations(Path(stages), cfg.task, pref_dir, cfg.eval_episodes, seed)


def _build_in_parallel(cfg: PipelineConfig, stages: Path, expert_dir: Path, workers: int) -> None:
    """Build the GT and PREF branches of every seed in ``workers`` processes (each one torch thread);
    the shared expert and datasets are built first, here, so no two processes build one stage."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from misreward.artifacts import to_jsonable

    cfg_dict = to_jsonable(cfg)
    datasets = {seed: dataset_stage(stages, cfg, expert_dir, seed) for seed in cfg.seeds}
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        jobs = [pool.submit(_pref_job, cfg_dict, str(stages), str(datasets[seed]), fs, seed)
                for seed in cfg.seeds for fs in cfg.feature_sets]
        jobs += [pool.submit(_gt_job, cfg_dict, str(stages), seed) for seed in cfg.seeds]
        for job in jobs:
            job.result()  # the first failure is raised here; finished stages stay cached


def run(cfg: PipelineConfig, root: Path | str = "misreward_runs", name: str = "run", workers: int = 1) -> dict:
    """Run the pipeline for every feature set and seed; write ``root/runs/name/results.json``.

    ``workers`` > 1 trains the seeds' GT and PREF policies (with their rewards and evaluations) in
    that many processes at once; the results are the same stages, so the same numbers. With
    ``RLConfig(backend="population")`` they train as populations (``train_populations``), split
    over ``workers`` processes."""
    root = Path(root)
    stages = root / "stages"
    check_run(cfg)
    check(int(workers) == workers >= 1, f"workers must be an integer >= 1; got {workers}")
    spec = tasks.get(cfg.task)
    log.info("expert (%s, %d steps)", cfg.expert.algo, cfg.expert.steps)
    if "population" in (cfg.expert.resolved().backend, cfg.rl.resolved().backend):
        train_populations(stages, cfg, workers)
    expert_dir = policy_stage(stages, cfg.task, cfg.expert, cfg.expert_seed)
    if workers > 1 and not cfg.iterations and cfg.rl.resolved().backend == "sb3":
        _build_in_parallel(cfg, stages, expert_dir, workers)
    expert_eval = read_json(evaluation_stage(stages, cfg.task, expert_dir, cfg.eval_episodes, 0) / "summary.json")
    log.info("expert: true return %.2f, success %.2f", expert_eval["true_return"], expert_eval["success"])
    rows, datasets = [], {}
    for seed in cfg.seeds:
        dataset_dir = dataset_stage(stages, cfg, expert_dir, seed)
        datasets[seed] = read_json(dataset_dir / "summary.json")
        test = Trajectories.load(dataset_dir / "test.npz")
        random_return = float(test.returns()[test.source == 1.0].mean()) if (test.source == 1.0).any() else float(test.returns().min())
        gt_dir = policy_stage(stages, cfg.task, cfg.rl, seed)
        gt_eval_dir, gt_stoch_dir = evaluations(stages, cfg.task, gt_dir, cfg.eval_episodes, seed)
        for fs in cfg.feature_sets:
            reward_dir, pref_dir, disc_dir = pref_policy(stages, cfg, dataset_dir, fs, seed)
            metrics = read_json(reward_dir / "metrics.json")
            pref_eval_dir = evaluation_stage(stages, cfg.task, pref_dir, cfg.eval_episodes, seed)
            history = None
            if cfg.iterations:  # the online loop goes on from here; the row reports its last round
                from misreward import iterative  # imported here: it builds on this module's stages

                history = iterative.run_rounds(stages, cfg, dataset_dir, fs, seed, reward_dir, pref_dir)
                reward_dir, pref_dir, pref_eval_dir = (Path(history[-1][k]) for k in ("reward", "policy", "evaluation"))
                metrics = read_json(reward_dir / "metrics.json")
            pref_stoch_dir = evaluation_stage(stages, cfg.task, pref_dir, cfg.eval_episodes, seed, stochastic=True)
            model = RewardModel.load(reward_dir)
            columns = spec.resolve(model.feature_names)
            pref, gt, pref_s, gt_s = (Trajectories.load(d / "rollouts.npz")
                                      for d in (pref_eval_dir, gt_eval_dir, pref_stoch_dir, gt_stoch_dir))
            # The return PREF optimised: r̂ − λ·logit_D with the penalty, else r̂ itself.
            penalized = PenalizedReward(model, columns, Discriminator.load(disc_dir), cfg.kl_penalty) if disc_dir else None
            objective = lambda t: penalized.returns(t.features, t.mask) if penalized else learned_returns(model, t, columns)  # noqa: E731
            rows.append(RunRow(
                feature_set=fs, seed=seed,
                train_acc=metrics["train_accuracy"], val_acc=metrics["val_accuracy"], test_acc=metrics["test_accuracy"],
                learned_pref=float(learned_returns(model, pref, columns).mean()),
                learned_gt=float(learned_returns(model, gt, columns).mean()),
                objective_pref=float(objective(pref).mean()), objective_gt=float(objective(gt).mean()),
                true_pref=float(pref.returns().mean()), true_gt=float(gt.returns().mean()),
                success_pref=float(pref.success.mean()), success_gt=float(gt.success.mean()),
                learned_pref_stoch=float(learned_returns(model, pref_s, columns).mean()),
                learned_gt_stoch=float(learned_returns(model, gt_s, columns).mean()),
                true_pref_stoch=float(pref_s.returns().mean()), true_gt_stoch=float(gt_s.returns().mean()),
                success_pref_stoch=float(pref_s.success.mean()), success_gt_stoch=float(gt_s.success.mean()),
                random_return=random_return, mislabel_rate=metrics["labelling"]["mislabel_rate"],
                stages={"dataset": str(dataset_dir), "reward": str(reward_dir), "pref": str(pref_dir),
                        "gt": str(gt_dir), "pref_eval": str(pref_eval_dir), "gt_eval": str(gt_eval_dir),
                        "pref_eval_stoch": str(pref_stoch_dir), "gt_eval_stoch": str(gt_stoch_dir),
                        **({"discriminator": str(disc_dir)} if disc_dir else {})},
                history=history,
            ).to_dict())
            log.info("%s seed %d: test acc %.3f, true PREF %.2f vs GT %.2f", fs, seed, rows[-1]["test_acc"],
                     rows[-1]["true_pref"], rows[-1]["true_gt"])
    groups = {fs: aggregate([r for r in rows if r["feature_set"] == fs]) for fs in cfg.feature_sets}
    results = {"name": name, "config": cfg, "expert": {"stage": str(expert_dir), **expert_eval},
               "datasets": datasets, "rows": rows, "groups": groups}
    write_json(root / "runs" / name / "results.json", results)
    return results
