"""``misreward diagnose RUN_DIR``: every diagnostic for a pipeline run (see ``diagnostics.run``)."""

from __future__ import annotations

from pathlib import Path

from misreward.errors import check


def _diagnose(args) -> None:
    from misreward.cli import print_json
    from misreward.diagnostics.run import diagnose_run

    check(args.kl_trajectories >= 3 and args.epic_samples >= 3 and args.bootstrap >= 0,
          "--kl-trajectories and --epic-samples must be >= 3 and --bootstrap >= 0")
    report = diagnose_run(args.run_dir, args.out, args.seed, args.kl_trajectories, args.epic_samples, args.bootstrap)
    out = args.out or Path(args.run_dir) / "diagnostics"
    print_json({"out": str(out), "seconds": round(report["seconds"], 1), "rows": [
        {"feature_set": r["feature_set"], "seed": r["seed"],
         "epic_reward_learning": r["epic"]["reward_learning"].get("distance"), "epic_rl": r["epic"]["rl"].get("distance"),
         "symmetric_kl": r["kl"].get("symmetric"), "probe_score": r["probe"]["score"], "verdict": r["probe"]["verdict"]}
        for r in report["rows"]]})


def add_commands(sub) -> None:
    p = sub.add_parser("diagnose", help="saliency, spread, scatter, EPIC, KL and pre-RL probes for a run")
    p.add_argument("run_dir", type=Path, help="a run directory, root/runs/<name> (holds results.json)")
    p.add_argument("--out", type=Path, help="output directory (default RUN_DIR/diagnostics)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--kl-trajectories", type=int, default=50, help="trajectories per side for the KL discriminator")
    p.add_argument("--epic-samples", type=int, default=4096, help="coverage transitions for EPIC")
    p.add_argument("--bootstrap", type=int, default=1000, help="bootstrap resamples for EPIC's interval")
    p.set_defaults(func=_diagnose)
