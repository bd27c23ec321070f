"""``misreward probe --reward MODEL_DIR --task TASK``: the behaviour probe (``diagnostics.behaviours``)."""

from __future__ import annotations

from pathlib import Path

from misreward.output import print_json


def stage_dataset(reward_dir: Path) -> Path | None:
    """The train.npz of the dataset a rewards stage was trained on, when ``reward_dir`` is one."""
    from misreward.artifacts import CONFIG_FILE, read_json

    try:
        record = read_json(Path(reward_dir) / CONFIG_FILE)
        path = Path(reward_dir).resolve().parent.parent / "datasets" / record["config"]["dataset"] / "train.npz"
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return path if record.get("stage") == "rewards" and path.exists() else None


def _probe(args) -> None:
    from misreward.data.trajectories import Trajectories
    from misreward.diagnostics.behaviours import behaviour_figure, behaviour_probe, behaviour_table
    from misreward.reward.model import RewardModel

    model = RewardModel.load(args.reward)
    dataset = args.dataset or (None if args.expert else stage_dataset(args.reward))
    names = [b.strip() for b in args.behaviours.split(",") if b.strip()] if args.behaviours else None
    result = behaviour_probe(args.task, model.predict, model.feature_names,
                             expert=Trajectories.load(args.expert) if args.expert else None,
                             dataset=Trajectories.load(dataset) if dataset else None,
                             episodes=args.episodes, seed=args.seed, behaviours=names, top=args.top)
    if args.figure:
        import matplotlib.pyplot as plt

        fig = behaviour_figure(result, f"{Path(args.reward).name}: behaviour probe on {result['task']}")
        fig.savefig(args.figure, dpi=100)
        plt.close(fig)
    if args.json:
        print_json(result)
    else:
        print(behaviour_table(result))
        print(result["verdict"])


def add_commands(sub) -> None:
    p = sub.add_parser("probe", help="learned vs true return of scripted behaviours (spinning, spilling, ...) before RL")
    p.add_argument("--reward", type=Path, required=True, help="a reward model directory (misreward reward train, or a rewards stage)")
    p.add_argument("--task", required=True, help="the task the reward was trained on (misreward tasks)")
    p.add_argument("--expert", type=Path, help="the expert's rollouts (.npz Trajectories, e.g. an evaluation stage's rollouts.npz) as the reference")
    p.add_argument("--dataset", type=Path, help="reward-learning data (.npz Trajectories) whose best trajectories are the reference "
                   "when no --expert is given (default: a rewards stage's own train.npz)")
    p.add_argument("--top", type=float, default=0.1, help="fraction of the dataset's trajectories (best by true return) in the reference")
    p.add_argument("--behaviours", help="comma-separated subset of the task's behaviours (random always runs: it is the baseline)")
    p.add_argument("--episodes", type=int, default=5, help="episodes per behaviour")
    p.add_argument("--seed", type=int, default=0, help="seed of the behaviours' episodes (default 0)")
    p.add_argument("--figure", type=Path, help="also write the learned-vs-true scatter to this PNG")
    p.add_argument("--json", action="store_true", help="print the whole result as JSON instead of a table")
    p.set_defaults(func=_probe)
