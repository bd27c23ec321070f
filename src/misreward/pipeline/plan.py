"""What a run or a study still has to train, before it trains anything: the distinct RL policies and
reward models its cells need (shared stages counted once), which of them the stage cache already
holds, the env steps left (finished pieces of a policy count as done) and, where this cache holds
finished policies of the same task and algorithm, the core-hours those steps take at their measured
speed per core (policies of the population backend at the speed of this cache's population
stages); and likewise the reward models left, at the median time of this cache's finished ones of
the same task, dataset size and recipe (per-pair or minibatch), which at the paper's per-pair
recipe and size L can cost more than the RL. ``misreward run --plan`` and ``misreward study NAME
--plan`` print it."""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field
from pathlib import Path

from misreward.artifacts import is_done, pieces_dir, read_json
from misreward.pipeline.config import PipelineConfig
from misreward.pipeline.graph import graph
from misreward.policy.config import DEFAULT_BACKEND


@dataclass
class PolicyPlan:
    role: str  # expert | GT | PREF | PREF λ | PREF ORPO | round
    task: str
    algo: str
    steps: int
    steps_done: int  # the whole budget when the stage is finished; finished pieces otherwise
    directory: Path
    backend: str = DEFAULT_BACKEND  # RLConfig.backend

    @property
    def done(self) -> bool:
        return self.steps_done >= self.steps


RewardKind = tuple[str, int, bool]  # (task, training trajectories of its dataset, per-pair recipe)

# A reward's training time grows with its multiply-accumulates per step (``reward_macs``) plus a cost
# per step that does not (the per-pair loop, Adam): measured on Feeding M, per-pair, one core
# (benchmarks/reward_lr.py, 2026-12-25, AMD EPYC), an epoch of 128x64 took 7.04 CPU s and one of
# 256x256x256 44.6: the fixed cost is worth ~10,700 MACs. A deeper reward than the ones timed is
# priced by this, not at their median.
STEP_COST_MACS = 10_700


def reward_macs(hidden, n_features: int) -> int:
    """Multiply-accumulates per step of a reward MLP (``hidden`` empty: linear)."""
    sizes = [int(n_features), *(int(h) for h in hidden), 1]
    return sum(a * b for a, b in zip(sizes, sizes[1:]))


@dataclass
class Plan:
    policies: dict[str, PolicyPlan] = field(default_factory=dict)  # stage name -> policy
    rewards: dict[str, bool] = field(default_factory=dict)  # reward stage name -> finished
    reward_kinds: dict[str, RewardKind] = field(default_factory=dict)  # reward stage name -> what prices it
    reward_macs: dict[str, int] = field(default_factory=dict)  # reward stage name -> its model's MACs per step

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
        # a reward still training keeps its epochs beside its stage (``train_reward``'s resume)
        rewards_partly = sum(not done and (pieces_dir(Path(stages) / "rewards" / name) / "training.json").exists()
                             for name, done in self.rewards.items())
        out = [f"{len(self.policies)} RL policies: {len(self.policies) - len(todo)} trained, {len(todo)} to train"
               + (f" ({partly} partly)" if partly else "")
               + f"; {len(self.rewards)} reward models: {sum(self.rewards.values())} trained"
               + (f" ({rewards_partly} more partly)" if rewards_partly else "")]
        by_role: dict[str, int] = {}
        for p in todo:
            by_role[p.role] = by_role.get(p.role, 0) + 1
        if by_role:
            out.append("  to train: " + ", ".join(f"{n} {role}" for role, n in by_role.items()))
        hours = 0.0
        for (task, algo, backend), steps in sorted(self.steps_left_by_backend().items()):
            rate, n, sizes = measured_rate(stages, task, algo, backend)
            named = backend != DEFAULT_BACKEND  # as configs, the plan names a backend other than the default
            kind = f"{backend} {algo} {task}" if named else f"{algo} {task}"
            if rate:
                hours += steps / rate / 3600
                timing = (f"≈ {steps / rate / 3600:.1f} core-hours at {rate:,.0f} steps/s per core (median of {n} finished {kind} "
                          f"policies here{f', in populations of {statistics.median(sizes):g}' if sizes else ''})")
            else:
                timing = f"no finished {kind} policy here to time it"
            out.append(f"  {task} {algo}{f' ({backend})' if named else ''}: {steps:,} env steps left, {timing}")
        left: dict[RewardKind, list[str]] = {}
        for name, done in self.rewards.items():
            if not done and name in self.reward_kinds:
                left.setdefault(self.reward_kinds[name], []).append(name)
        timed = reward_seconds(stages)
        # an empty cache times nothing: the first line's count says all there is to say
        for kind, names in sorted(left.items()) if any(k in timed for k in left) else []:
            task, trajectories, per_pair = kind
            n = len(names)
            what = f"{task} reward{'s' if n > 1 else ''} on {trajectories} training trajectories, {'per-pair' if per_pair else 'minibatch'}"
            if kind in timed:
                each = [_reward_seconds(timed[kind], self.reward_macs.get(name)) for name in names]
                hours += sum(each) / 3600
                at = (f" at {_duration(each[0])} each" if max(each) - min(each) < 0.01 * max(each)  # one model size
                      else f", {_duration(min(each))} to {_duration(max(each))} each by model size")
                timing = f"≈ {sum(each) / 3600:.1f} core-hours{at} (median of {len(timed[kind])} finished here)"
            else:
                timing = "none finished here to time them"
            out.append(f"  {n} {what}: {timing}")
        if hours:
            out.append(f"  ≈ {hours / workers:.1f} h on {workers} core{'s' if workers > 1 else ''} "
                       f"({workers} cell{'s' if workers > 1 else ''} in parallel, one core and one torch thread each)")
        return out


def measured_rate(stages: Path, task: str, algo: str, backend: str = DEFAULT_BACKEND) -> tuple[float | None, int, list[int]]:
    """Median env steps/s of the finished policy stages of ``task``, ``algo`` and ``backend`` under
    ``stages`` per core, how many there were, and their population sizes (a population of K trains
    on one core, so each of its policies costs 1/K of the population's wall time)."""
    rates, sizes = [], []
    for d in sorted((Path(stages) / "policies").glob("*")):
        if not (is_done(d) and (d / "metrics.json").exists()):
            continue
        config = read_json(d / "config.json")["config"]
        rl = config.get("rl", {})
        if config.get("task") == task and rl.get("algo") == algo and rl.get("backend", DEFAULT_BACKEND) == backend:
            metrics = read_json(d / "metrics.json")
            rate = metrics.get("steps_per_core_second", metrics.get("steps_per_second"))  # SB3: one policy a core
            if rate:
                rates.append(float(rate))
                sizes += [int(metrics["population"])] if "population" in metrics else []
    return (statistics.median(rates) if rates else None), len(rates), sizes


def _duration(seconds: float) -> str:
    return f"{seconds / 60:.1f} min" if seconds >= 60 else f"{seconds:.0f} s"


def _reward_seconds(timed: list[tuple[float, int | None]], macs: int | None) -> float:
    """A reward's expected training seconds from the finished ones of its kind: their median, scaled
    from seconds per (``STEP_COST_MACS`` + MACs) where both its size and theirs are known."""
    sized = [s / (STEP_COST_MACS + m) for s, m in timed if m is not None]
    if macs is None or not sized:
        return statistics.median(s for s, _ in timed)
    return statistics.median(sized) * (STEP_COST_MACS + macs)


def _config_macs(config: dict) -> int | None:
    """A reward stage config's MACs per step (None where it names no feature list, e.g. a drop stage)."""
    reward, features = config.get("reward"), config.get("features")
    hidden = getattr(reward, "hidden", None) if not isinstance(reward, dict) else reward.get("hidden")
    return reward_macs(hidden, len(features)) if isinstance(features, list) and hidden is not None else None


def reward_seconds(stages: Path) -> dict[RewardKind, list[tuple[float, int | None]]]:
    """The training seconds (and MACs per step) of every finished reward stage under ``stages`` whose
    dataset stage is there too, by kind (task, training trajectories, per-pair recipe)."""
    out: dict[RewardKind, list[tuple[float, int | None]]] = {}
    for d in sorted((Path(stages) / "rewards").glob("*")):
        if not (is_done(d) and (d / "metrics.json").exists()):
            continue
        config = read_json(d / "config.json")["config"]
        dataset = Path(stages) / "datasets" / str(config.get("dataset"))
        seconds = read_json(d / "metrics.json").get("seconds")
        if seconds and (dataset / "config.json").exists():
            data = read_json(dataset / "config.json")["config"]
            kind = (data["task"], int(data["counts"]["train"]), config.get("reward", {}).get("batch_pairs") == 1)
            out.setdefault(kind, []).append((float(seconds), _config_macs(config)))
    return out


def add_config(plan: Plan, stages: Path, cfg: PipelineConfig) -> None:
    """Add the policies and reward models of ``cfg``'s graph to ``plan`` (a stage already there keeps its role)."""
    nodes = graph(cfg).nodes
    for node in nodes.values():
        directory = node.directory(stages)
        if node.kind == "rewards":
            plan.rewards.setdefault(node.name, is_done(directory))
            data = next((nodes[d].config for d in node.deps if nodes[d].kind == "datasets"), None)
            if data is not None:
                plan.reward_kinds.setdefault(node.name, (data["task"], int(data["counts"]["train"]),
                                                         node.config["reward"].batch_pairs == 1))
                macs = _config_macs(node.config)
                if macs is not None:
                    plan.reward_macs.setdefault(node.name, macs)
        elif node.kind in ("policies", "rounds") and node.name not in plan.policies:
            rl = node.config["rl"]
            done = rl.steps if is_done(directory) else _pieces_done(directory)
            plan.policies[node.name] = PolicyPlan(node.role, node.config["task"], rl.algo, int(rl.steps), done, directory, rl.backend)


def _pieces_done(directory: Path) -> int:
    """Env steps a policy has kept so far: its finished pieces, or its state within a piece (PPO's ``rollout.json``)."""
    pieces = pieces_dir(directory)
    done = sum(int(p["steps"]) for p in read_json(pieces / "pieces.json")) if (pieces / "pieces.json").exists() else 0
    rollout = pieces / "rollout.json"
    return max(done, int(read_json(rollout)["num_timesteps"])) if rollout.exists() else done


def plan_configs(stages: Path, configs: list[PipelineConfig]) -> Plan:
    """The plan of every config's graph, shared stages counted once."""
    plan = Plan()
    for cfg in configs:
        add_config(plan, stages, cfg)
    return plan
