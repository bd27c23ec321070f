"""What a run or a study still has to train, before it trains anything: the distinct RL policies and
reward models its cells need (shared stages counted once), which of them the stage cache already
holds, the env steps left (finished pieces of a policy count as done) and, where this cache holds
finished policies of the same task and algorithm, the core-hours those steps take at their measured
speed per core (policies of the population backend at the speed of this cache's population
stages). ``misreward run --plan`` and ``misreward study NAME --plan`` print it."""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field
from pathlib import Path

from misreward import pipeline
from misreward.artifacts import config_hash, is_done, read_json, stage_dir
from misreward.pipeline import PipelineConfig


@dataclass
class PolicyPlan:
    role: str  # expert | GT | PREF | PREF λ | round
    task: str
    algo: str
    steps: int
    steps_done: int  # the whole budget when the stage is finished; finished pieces otherwise
    directory: Path
    backend: str = "sb3"  # RLConfig.backend

    @property
    def done(self) -> bool:
        return self.steps_done >= self.steps


@dataclass
class Plan:
    policies: dict[str, PolicyPlan] = field(default_factory=dict)  # stage name -> policy
    rewards: dict[str, bool] = field(default_factory=dict)  # reward stage name -> finished

    def steps_left_by_backend(self) -> dict[tuple[str, str, str], int]:
        """(task, algo, backend) -> env steps still to train."""
        left: dict[tuple[str, str, str], int] = {}
        for p in self.policies.values():
            if not p.done:
                key = (p.task, p.algo, p.backend)
                left[key] = left.get(key, 0) + p.steps - p.steps_done
        return left

    def steps_left(self) -> dict[tuple[str, str], int]:
        """(task, algo) -> env steps still to train."""
        left: dict[tuple[str, str], int] = {}
        for (task, algo, _), steps in self.steps_left_by_backend().items():
            left[(task, algo)] = left.get((task, algo), 0) + steps
        return left

    def lines(self, stages: Path, workers: int = 1) -> list[str]:
        todo = [p for p in self.policies.values() if not p.done]
        partly = sum(p.steps_done > 0 for p in todo)
        out = [f"{len(self.policies)} RL policies: {len(self.policies) - len(todo)} trained, {len(todo)} to train"
               + (f" ({partly} partly)" if partly else "")
               + f"; {len(self.rewards)} reward models: {sum(self.rewards.values())} trained"]
        by_role: dict[str, int] = {}
        for p in todo:
            by_role[p.role] = by_role.get(p.role, 0) + 1
        if by_role:
            out.append("  to train: " + ", ".join(f"{n} {role}" for role, n in by_role.items()))
        hours = 0.0
        for (task, algo, backend), steps in sorted(self.steps_left_by_backend().items()):
            rate, n, sizes = measured_rate(stages, task, algo, backend)
            kind = f"{algo} {task}" if backend == "sb3" else f"{backend} {algo} {task}"
            if rate:
                hours += steps / rate / 3600
                timing = (f"≈ {steps / rate / 3600:.1f} core-hours at {rate:,.0f} steps/s per core (median of {n} finished {kind} "
                          f"policies here{f', in populations of {statistics.median(sizes):g}' if sizes else ''})")
            else:
                timing = f"no finished {kind} policy here to time it"
            out.append(f"  {task} {algo}{'' if backend == 'sb3' else f' ({backend})'}: {steps:,} env steps left, {timing}")
        if hours:
            out.append(f"  ≈ {hours / workers:.1f} h on {workers} core{'s' if workers > 1 else ''} "
                       f"({workers} cell{'s' if workers > 1 else ''} in parallel, one core and one torch thread each)")
        return out


def measured_rate(stages: Path, task: str, algo: str, backend: str = "sb3") -> tuple[float | None, int, list[int]]:
    """Median env steps/s of the finished policy stages of ``task``, ``algo`` and ``backend`` under
    ``stages`` per core, how many there were, and their population sizes (a population of K trains
    on one core, so each of its policies costs 1/K of the population's wall time)."""
    rates, sizes = [], []
    for d in sorted((Path(stages) / "policies").glob("*")):
        if not (is_done(d) and (d / "metrics.json").exists()):
            continue
        config = read_json(d / "config.json")["config"]
        rl = config.get("rl", {})
        if config.get("task") == task and rl.get("algo") == algo and rl.get("backend", "sb3") == backend:
            metrics = read_json(d / "metrics.json")
            rate = metrics.get("steps_per_core_second", metrics.get("steps_per_second"))  # SB3: one policy a core
            if rate:
                rates.append(float(rate))
                sizes += [int(metrics["population"])] if "population" in metrics else []
    return (statistics.median(rates) if rates else None), len(rates), sizes


def _add_policy(plan: Plan, stages: Path, role: str, config: dict, stage: str = "policies") -> str:
    name = config_hash(config)
    if name not in plan.policies:
        directory = stage_dir(stages, stage, config)
        steps = int(config["rl"].steps)
        done = steps if is_done(directory) else _pieces_done(directory)
        plan.policies[name] = PolicyPlan(role, config["task"], config["rl"].algo, steps, done, directory, config["rl"].backend)
    return name


def _pieces_done(directory: Path) -> int:
    record = directory.parent / f".{directory.name}.pieces" / "pieces.json"
    return sum(int(p["steps"]) for p in read_json(record)) if record.exists() else 0


def add_config(plan: Plan, stages: Path, cfg: PipelineConfig) -> None:
    """Add the stages of every seed and feature set of ``cfg`` to ``plan``."""
    from misreward import iterative  # builds on pipeline; imported here like pipeline.run does

    stages = Path(stages)
    expert = _add_policy(plan, stages, "expert", pipeline.policy_config(cfg.task, cfg.expert, cfg.expert_seed))
    checkpoints = None
    if cfg.data_source == "checkpoints":
        checkpoints = _add_policy(plan, stages, "expert",
                                  pipeline.policy_config(cfg.task, cfg.expert, cfg.expert_seed, checkpoints=pipeline.CHECKPOINTS))
    for seed in cfg.seeds:
        dataset = config_hash(pipeline.dataset_config(cfg, expert, seed, checkpoints))
        _add_policy(plan, stages, "GT", pipeline.policy_config(cfg.task, cfg.rl, seed))  # may be the expert itself
        for fs in cfg.feature_sets:
            reward_cfg = pipeline.reward_config(cfg, dataset, fs, seed)
            reward = config_hash(reward_cfg)
            plan.rewards[reward] = is_done(stage_dir(stages, "rewards", reward_cfg))
            pref = _add_policy(plan, stages, "PREF", pipeline.policy_config(cfg.task, cfg.rl, seed, reward))
            if cfg.kl_penalty:
                rollouts = config_hash(pipeline.evaluation_config(pref, cfg.eval_episodes, seed))
                disc = config_hash(pipeline.discriminator_config(dataset, rollouts, seed))
                pref = _add_policy(plan, stages, "PREF λ", pipeline.policy_config(
                    cfg.task, cfg.rl, seed, reward, kl_penalty=cfg.kl_penalty, discriminator=disc))
            previous_reward, previous_policy = reward, pref
            for k in range(1, cfg.iterations + 1):
                round_cfg = iterative.round_config(cfg, fs, seed, k, previous_reward, previous_policy)
                previous_reward = previous_policy = _add_policy(plan, stages, "round", round_cfg, "rounds")


def plan_configs(stages: Path, configs: list[PipelineConfig]) -> Plan:
    plan = Plan()
    for cfg in configs:
        add_config(plan, stages, cfg)
    return plan
