"""``misreward diagnose RUN_DIR``: every diagnostic for a pipeline run (see ``diagnostics.run``)."""

from __future__ import annotations

from pathlib import Path

from misreward.cli import directory
from misreward.errors import check
from misreward.output import print_json
from misreward.validation import check_value


def _diagnose(args) -> None:
    from misreward.diagnostics.run import diagnose_run

    check_value("seed", args.seed)
    check(args.kl_trajectories >= 3 and args.epic_samples >= 3 and args.bootstrap >= 0,
          "--kl-trajectories and --epic-samples must be >= 3 and --bootstrap >= 0")
    check(args.probe_episodes >= 1, "--probe-episodes must be >= 1")
    report = diagnose_run(args.run_dir, args.out, args.seed, args.kl_trajectories, args.epic_samples, args.bootstrap,
                          args.probe_episodes)
    out = args.out or Path(args.run_dir) / "diagnostics"
    print_json({"out": str(out), "seconds": round(report["seconds"], 1), "rows": [
        {"feature_set": r["feature_set"], "seed": r["seed"],
         "epic_reward_learning": r["epic"]["reward_learning"].get("distance"), "epic_rl": r["epic"]["rl"].get("distance"),
         "symmetric_kl": r["kl"].get("symmetric"), "kl_accuracy": r["kl"].get("accuracy"),
         "kl_knn": r["kl_knn"].get("symmetric"), "kl_knn_std": r["kl_knn"].get("std"), "probe_score": r["probe"]["score"], "verdict": r["probe"]["verdict"],
         "behaviours_flagged": r["behaviours"].get("flagged"), "behaviour_verdict": r["behaviours"].get("verdict", r["behaviours"].get("error"))}
        for r in report["rows"]]})


def add_commands(sub) -> None:
    p = sub.add_parser("diagnose", help="saliency, spread, scatter, EPIC, KL and pre-RL probes for a run")
    p.add_argument("run_dir", type=Path, help="a run directory, root/runs/<name> (holds results.json)")
    p.add_argument("--out", type=directory, help="output directory (default RUN_DIR/diagnostics)")
    p.add_argument("--seed", type=int, default=0, help="seed of the diagnostics' sampling (default 0)")
    p.add_argument("--kl-trajectories", type=int, default=50, help="trajectories per side for both KL estimates (discriminator, k-nearest neighbours)")
    p.add_argument("--epic-samples", type=int, default=4096, help="coverage transitions for EPIC")
    p.add_argument("--bootstrap", type=int, default=1000, help="bootstrap resamples for EPIC's interval")
    p.add_argument("--probe-episodes", type=int, default=5, help="episodes per scripted behaviour in the behaviour probe")
    p.set_defaults(func=_diagnose)
