"""Screen a learned reward before any RL: what ``diagnose_run`` measures without a PREF policy.

RL is the cost of the pipeline (a Feeding PREF policy is ≈ 1 core-hour), and a reward that is going
to be misidentified often shows it on the data it learned from and in scripted behaviours. The
screen of one rewards stage:

* ``train`` / ``val`` / ``test`` accuracy and the teacher's mislabel rate (the stage's metrics);
* ``epic_rewl``: EPIC distance to the true reward on the reward-learning transitions;
* ``probe``: the gradient-ascent probe's score and verdict (``diagnostics.probes``);
* ``behaviours``: the behaviour probe against the expert's rollouts (``diagnostics.behaviours``),
  its ``flagged`` behaviours (ranked above the expert by the learned reward, far below it in truth)
  and ``expert_rank`` (where the learned reward puts the expert among the behaviours; 1 = first);
* ``saliency``: the features the reward leans on most over the reward-learning steps.

``misreward study NAME --screen`` screens every cell of a study (``studies.runner``).
"""

from __future__ import annotations

from pathlib import Path

from misreward.artifacts import read_json
from misreward.data.trajectories import Trajectories
from misreward.diagnostics.behaviours import behaviour_probe
from misreward.diagnostics.run import ascent_probe, epic_to_true, guarded, load_trajectories
from misreward.diagnostics.saliency import SelectColumns, saliency_summary
from misreward.reward import external

TOP_FEATURES = 5


def screen_reward(reward_dir, dataset_dir, spec, expert: Trajectories | None = None, seed: int = 0,
                  epic_samples: int = 4096, bootstrap: int = 1000, probe_episodes: int = 5) -> dict:
    """The pre-RL screen of a rewards stage trained on the dataset stage ``dataset_dir`` (module docstring)."""
    reward_dir = Path(reward_dir)
    model = external.load(reward_dir)
    metrics = read_json(reward_dir / "metrics.json")
    train = load_trajectories(Path(dataset_dir) / "train.npz", "reward-learning data")
    cols = spec.resolve(model.feature_names)
    learned = SelectColumns(model, cols, spec.dim)
    probe = ascent_probe(spec, learned, train, seed)
    behaviours = guarded(lambda: behaviour_probe(spec, model.predict, list(model.feature_names), expert=expert,
                                                dataset=None if expert is not None else train,
                                                episodes=probe_episodes, seed=seed), "behaviour probe")
    ranking = saliency_summary(model, train.features[:, :, cols], train.lengths, model.feature_names)["ranking"]
    return {
        "reward": reward_dir.name,
        **{f"{split}_accuracy": metrics.get(f"{split}_accuracy") for split in ("train", "val", "test")},
        "mislabel_rate": (metrics.get("labelling") or {}).get("mislabel_rate"),
        "epic_rewl": guarded(lambda: epic_to_true(spec, learned, train, epic_samples, bootstrap, seed), "EPIC"),
        "probe": {"score": probe["score"], "verdict": probe["verdict"]},
        "behaviours": {"flagged": behaviours.get("flagged", []), "verdict": behaviours.get("verdict", behaviours.get("error")),
                       "expert_rank": (behaviours.get("reference") or {}).get("learned_rank"),
                       "n": len(behaviours.get("behaviours", {}))},
        "saliency": ranking[:TOP_FEATURES],
    }


SCREEN_COLUMNS = ["cell", "seed", "test acc", "mislabelled", "EPIC RewL", "probe", "expert rank", "flagged", "leans on"]
SCREEN_NOTE = ("Test accuracy on oracle-labelled pairs; EPIC to the true reward on the reward-learning data (95% "
               "interval); probe: gradient-ascent exploitability score (σ); expert rank: where the learned reward puts the "
               "expert among the scripted behaviours (1 = first); flagged: behaviours it ranks above the expert although "
               "they are far below it in truth (docs/probes.md).")


def screen_cells(r: dict) -> list[str]:
    """One screen as the values of ``SCREEN_COLUMNS`` (the markdown table and the study report)."""
    e, b = r["epic_rewl"], r["behaviours"]
    return [r["group"], str(r["seed"]), "n/a" if r["test_accuracy"] is None else f"{r['test_accuracy']:.3f}",
            "n/a" if r["mislabel_rate"] is None else f"{100 * r['mislabel_rate']:.1f} %",
            "n/a" if "error" in e else f"{e['distance']:.3f} [{e['low']:.3f}, {e['high']:.3f}]", f"{r['probe']['score']:.2f}",
            "n/a" if b["expert_rank"] is None else f"{b['expert_rank']} of {b['n'] + 1}", ", ".join(b["flagged"]) or "none",
            ", ".join(r["saliency"][:3])]


def markdown(rows: list[dict], title: str) -> str:
    """The screens of a study's cells as one table."""
    lines = [f"## Pre-RL screen: {title}", "", SCREEN_NOTE + " No RL was run.", "",
             "| " + " | ".join(SCREEN_COLUMNS) + " |", "|" + "---|" * len(SCREEN_COLUMNS)]
    lines += ["| " + " | ".join(screen_cells(r)) + " |" for r in rows]
    return "\n".join(lines) + "\n"
