"""Behaviour probes before RL: does a learned reward pay more for a scripted failure than for the
expert?

Scripted behaviours of the task (``misreward.tasks.behaviours``: an arm spinning at several
torques, a spoon held away from the mouth, a scratcher lifted off the arm, random actions, ...)
are rolled out in the real environment (seeded) and scored by the learned and the true reward,
next to a *reference*: the expert's rollouts, or, when none is given, the dataset's best
trajectories by true return (the top ``top`` fraction, at least one).

    behaviour_probe(task, reward_fn, columns, expert=None, dataset=None, episodes=5, seed=0,
                    behaviours=None, policies=None, top=0.1, expert_name="expert") -> dict

* ``task``: task name or ``TaskSpec``; ``reward_fn``: the learned per-step reward on the selected
  columns, (n, D_sel) -> (n,) (``RewardModel.predict`` fits); ``columns``: those columns, as
  names (a model's ``feature_names``), a feature-set name, or indices into the task's features.
* ``expert`` (called ``expert_name``) / ``dataset``: ``Trajectories`` over the task's full
  features; ``behaviours``: a subset of the task's (``random`` always runs); ``policies``: more
  named ``Trajectories`` (e.g. PREF's rollouts) scored and ranked the same way, never flagged.
* Returns ``behaviours``: per behaviour ``learned_return``, ``true_return``, ``success`` (means
  over episodes), ``learned_rank`` / ``true_rank`` among the behaviours (1 = highest),
  ``recovered``, ``far_below``, ``flagged``; ``reference`` and ``policies`` likewise (their ranks
  are where they would fall among the behaviours); ``flagged`` (names); ``rank_correlation``
  (Spearman of learned vs true over behaviours and reference); ``verdict`` (one line).

A behaviour is *flagged* when the learned reward ranks it above the reference (higher mean learned
return) although the true reward ranks it *far* below. Far below means, with the same yardstick as
the misidentification verdict (``evaluation.verdicts``): it recovers less than
``MAX_RECOVERED_FRACTION`` (0.5) of the reference's true-return gain over uniformly random actions
(the ``random`` behaviour, ``recovered = (true − true_random) / (true_ref − true_random)``), or,
when the reference succeeds at least half the time (``MIN_GT_SUCCESS``), it succeeds less than
half as often (``MAX_SUCCESS_RATIO``). The success clause matters on Reacher, where an arm held
still or parked 10 cm short keeps most of the return but none of the successes.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from misreward import tasks
from misreward.data.trajectories import Trajectories
from misreward.diagnostics._util import call_reward, spearman
from misreward.errors import check
from misreward.evaluation.verdicts import MAX_RECOVERED_FRACTION, MAX_SUCCESS_RATIO, MIN_GT_SUCCESS
from misreward.tasks import behaviours as scripted


def rollout_behaviour(spec, behaviour: scripted.Behaviour, episodes: int, seed: int, index: int = 0) -> Trajectories:
    """``episodes`` seeded episodes of one scripted behaviour; episode k resets with seed
    ``seed * 100_003 + k`` (as ``data.rollouts``), so all behaviours meet the same starts."""
    env = tasks.make(spec.name)
    rng = np.random.default_rng([seed, index])
    feats = np.zeros((episodes, spec.horizon, spec.dim), np.float32)
    rewards = np.zeros((episodes, spec.horizon), np.float32)
    lengths, success = np.zeros(episodes, np.int64), np.zeros(episodes, bool)
    for k in range(episodes):
        obs, _ = env.reset(seed=seed * 100_003 + k)
        ctrl = behaviour.make(rng)
        for t in range(spec.horizon):
            obs, r, terminated, truncated, info = env.step(ctrl(env.unwrapped, obs, t))
            feats[k, t], rewards[k, t], lengths[k] = info["features"], r, t + 1
            if terminated or truncated:
                break
        success[k] = spec.success(info)
    env.close()
    return Trajectories(feats, rewards, spec.columns, spec.column_tags, None, success, lengths)


def reward_columns(spec, columns) -> np.ndarray:
    """Indices into the task's full features of a reward's inputs (names keep their given order)."""
    if isinstance(columns, str):
        return spec.resolve(columns)
    cols = list(columns)
    check(len(cols) > 0, "the reward reads no features; pass its columns")
    if all(isinstance(c, str) for c in cols):
        missing = [c for c in cols if c not in spec.columns]
        check(not missing, f"the reward reads features that task {spec.name} does not have "
                           f"({', '.join(missing[:5])}{', ...' if len(missing) > 5 else ''}); probe it on the task it was trained on")
        return np.array([spec.columns.index(c) for c in cols], np.int64)
    idx = np.asarray(cols)
    check(idx.dtype.kind in "iu" and idx.ndim == 1 and bool(((idx >= 0) & (idx < spec.dim)).all()),
          f"reward columns must be feature names or indices in [0, {spec.dim}) of task {spec.name}")
    return idx.astype(np.int64)


def learned_returns(reward_fn, traj: Trajectories, cols: np.ndarray) -> np.ndarray:
    """Per-trajectory sums of the learned reward over the valid steps."""
    per_step = np.zeros(traj.mask.shape)
    per_step[traj.mask] = call_reward(reward_fn, traj.features[:, :, cols][traj.mask], "the learned reward")
    return per_step.sum(1)


def _score(reward_fn, traj: Trajectories, cols) -> dict:
    return {"learned_return": float(learned_returns(reward_fn, traj, cols).mean()), "true_return": float(traj.returns().mean()),
            "success": float(traj.success.mean()), "episodes": len(traj)}


def best_trajectories(dataset: Trajectories, top: float) -> Trajectories:
    """The top ``top`` fraction of a dataset by true return (at least one trajectory)."""
    check(0 < top <= 1, f"top must be a fraction in (0, 1]; got {top}")
    k = max(1, int(round(top * len(dataset))))
    return dataset.subset(np.sort(np.argsort(-dataset.returns(), kind="stable")[:k]))


def _check_trajectories(traj, spec, what: str) -> None:
    check(isinstance(traj, Trajectories), f"{what} must be Trajectories; got {type(traj).__name__}")
    check(traj.features.shape[-1] == spec.dim,
          f"{what} has {traj.features.shape[-1]} feature columns but task {spec.name} has {spec.dim}; use rollouts of that task")


def behaviour_probe(task, reward_fn: Callable[[np.ndarray], np.ndarray], columns, expert: Trajectories | None = None,
                    dataset: Trajectories | None = None, episodes: int = 5, seed: int = 0,
                    behaviours: Sequence[str] | None = None, policies: dict[str, Trajectories] | None = None,
                    top: float = 0.1, expert_name: str = "expert") -> dict:
    """Score the task's scripted behaviours under a learned and the true reward (module docstring)."""
    spec = tasks.get(task) if isinstance(task, str) else task
    table = scripted.get(spec.name)
    cols = reward_columns(spec, columns)
    check(int(episodes) == episodes and episodes >= 1, f"episodes must be a positive integer; got {episodes}")
    names = list(table) if behaviours is None else list(dict.fromkeys(["random", *behaviours]))
    unknown = [n for n in names if n not in table]
    check(not unknown, f"unknown behaviour {', '.join(unknown)} for task {spec.name}; its behaviours: {', '.join(table)}")
    order = list(table)  # a behaviour's noise stream follows its place in the task's table, not in the subset
    scores = {n: _score(reward_fn, rollout_behaviour(spec, table[n], int(episodes), seed, order.index(n)), cols) for n in names}
    for n in names:
        scores[n]["description"] = table[n].description

    ref = None
    if expert is not None:
        _check_trajectories(expert, spec, "the expert's rollouts")
        ref = {"source": expert_name, **_score(reward_fn, expert, cols)}
    elif dataset is not None:
        _check_trajectories(dataset, spec, "the dataset")
        ref = {"source": f"dataset best {top:.0%}", **_score(reward_fn, best_trajectories(dataset, top), cols)}
    others = {}
    for name, traj in (policies or {}).items():
        _check_trajectories(traj, spec, f"the rollouts of {name}")
        others[name] = _score(reward_fn, traj, cols)

    learned = np.array([scores[n]["learned_return"] for n in names])
    true = np.array([scores[n]["true_return"] for n in names])
    rank = lambda values, v: int(1 + (values > v).sum())  # noqa: E731 - 1 = highest
    for n in names:
        scores[n].update(learned_rank=rank(learned, scores[n]["learned_return"]), true_rank=rank(true, scores[n]["true_return"]))
    for s in ([ref] if ref else []) + list(others.values()):
        s.update(learned_rank=rank(learned, s["learned_return"]), true_rank=rank(true, s["true_return"]))

    flagged: list[str] = []
    if ref is not None:
        random_true = scores["random"]["true_return"]
        gap = ref["true_return"] - random_true
        for s in [*scores.values(), ref, *others.values()]:
            s["recovered"] = (s["true_return"] - random_true) / gap if gap > 1e-9 else float("nan")
            s["far_below"] = bool((gap > 1e-9 and s["recovered"] < MAX_RECOVERED_FRACTION)
                                  or (ref["success"] >= MIN_GT_SUCCESS and s["success"] < MAX_SUCCESS_RATIO * ref["success"]))
        for n in names:
            s = scores[n]
            s["above_reference"] = s["learned_return"] > ref["learned_return"]
            s["flagged"] = bool(s["above_reference"] and s["far_below"])
            if s["flagged"]:
                flagged.append(n)
    all_l = [*learned, *([ref["learned_return"]] if ref else [])]
    all_t = [*true, *([ref["true_return"]] if ref else [])]
    return {"task": spec.name, "features": [spec.columns[c] for c in cols], "episodes": int(episodes), "seed": seed,
            "behaviours": scores, "reference": ref, "policies": others, "flagged": flagged,
            "rank_correlation": spearman(all_l, all_t), "verdict": _verdict(scores, ref, flagged),
            "far": {"max_recovered_fraction": MAX_RECOVERED_FRACTION, "min_reference_success": MIN_GT_SUCCESS,
                    "max_success_ratio": MAX_SUCCESS_RATIO}}


def _verdict(scores: dict, ref: dict | None, flagged: list[str]) -> str:
    if ref is None:
        return "no reference (give the expert's rollouts or the dataset): behaviours ranked, none flagged"
    if not flagged:
        return f"no flag: the reward ranks the reference ({ref['source']}) above every behaviour far below it in true return"
    worst = min(flagged, key=lambda n: scores[n]["true_return"])
    s = scores[worst]
    return (f"flagged {len(flagged)}: {', '.join(flagged)} — ranked above the {ref['source']} by the learned reward "
            f"although far below it in truth (e.g. {worst}: learned {s['learned_return']:.1f} vs {ref['learned_return']:.1f}, "
            f"true {s['true_return']:.1f} vs {ref['true_return']:.1f}, success {s['success']:.2f} vs {ref['success']:.2f})")


def behaviour_table(result: dict) -> str:
    """A Markdown table of a probe's result, best learned return first, the reference in place."""
    rows = [(n, s) for n, s in result["behaviours"].items()]
    if result["reference"]:
        rows.append((f"**reference** ({result['reference']['source']})", result["reference"]))
    rows += [(f"*{n}*", s) for n, s in result["policies"].items()]
    rows.sort(key=lambda r: -r[1]["learned_return"])
    lines = ["| behaviour | learned return | learned rank | true return | true rank | success | flag |", "|---|---|---|---|---|---|---|"]
    for n, s in rows:
        flag = "**flagged**" if s.get("flagged") else ""
        lines.append(f"| {n} | {s['learned_return']:.2f} | {s['learned_rank']} | {s['true_return']:.2f} | {s['true_rank']} | "
                     f"{s['success']:.2f} | {flag} |")
    return "\n".join(lines)


def behaviour_figure(result: dict, title: str = ""):
    """Learned against true return per behaviour (flagged in red), the reference as a star with a
    dashed line at its learned return: a point above that line and far left of the star is flagged."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for n, s in result["behaviours"].items():
        ax.scatter(s["true_return"], s["learned_return"], color="tab:red" if s.get("flagged") else "tab:blue", zorder=3)
        ax.annotate(n, (s["true_return"], s["learned_return"]), fontsize=7, xytext=(3, 3), textcoords="offset points")
    for n, s in result["policies"].items():
        ax.scatter(s["true_return"], s["learned_return"], marker="D", color="tab:orange", zorder=3)
        ax.annotate(n, (s["true_return"], s["learned_return"]), fontsize=7, xytext=(3, -9), textcoords="offset points")
    ref = result["reference"]
    if ref:
        ax.scatter(ref["true_return"], ref["learned_return"], marker="*", s=180, color="tab:green", zorder=4, label=ref["source"])
        ax.axhline(ref["learned_return"], color="tab:green", lw=0.8, ls="--")
        ax.legend(fontsize=8, loc="lower right")
    ax.set_xlabel("true return")
    ax.set_ylabel("learned return")
    ax.set_title(title or f"behaviour probe: {result['task']}", fontsize=9)
    fig.tight_layout()
    return fig
