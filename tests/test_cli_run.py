"""``misreward run`` end to end through the CLI at a tiny budget: table on stdout, report on disk."""

import json

from misreward.cli import main


def test_run_prints_table_and_writes_report(tmp_path, capsys):
    args = ["run", "--preset", "quick", "--size", "12", "--seeds", "1", "--rl-steps", "1500", "--expert-steps", "1500",
            "--eval-episodes", "4", "--features", "causal", "--out", str(tmp_path), "--name", "cli"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "| causal |" in out and "Test acc" in out
    run_dir = tmp_path / "runs" / "cli"
    results = json.loads((run_dir / "results.json").read_text())
    assert results["config"]["rl"]["steps"] == 1500 and results["config"]["size"] == "12"
    html = (run_dir / "report.html").read_text()
    assert "<table>" in html and 'src="media/run_returns.png"' in html
    assert (run_dir / "returns.png").stat().st_size > 5000 and (run_dir / "media" / "run_returns.png").exists()
    # The terminal ends with what the run found, then where the report is.
    assert "causal: " in out and ("misidentified" in out) and out.rstrip().endswith("report.html")
    # a second seed's plan prices its reward at the measured time of the first
    seconds = json.loads(next((tmp_path / "stages" / "rewards").glob("*/metrics.json")).read_text())["seconds"]
    assert main([*args[:args.index("--seeds")], "--seeds", "2", *args[args.index("--seeds") + 2:], "--plan"]) == 0
    out = capsys.readouterr().out
    assert "2 reward models: 1 trained" in out
    assert (f"  1 reacher reward on 12 training trajectories, minibatch: ≈ {seconds / 3600:.1f} core-hours at "
            f"{seconds:.0f} s each (median of 1 finished here)") in out
    # a deeper reward is priced by its multiply-accumulates per step, not at the timed one's median
    from misreward.pipeline.plan import STEP_COST_MACS, reward_macs

    config = json.loads(next((tmp_path / "stages" / "rewards").glob("*/config.json")).read_text())["config"]
    width = len(config["features"])
    timed, deep = reward_macs(config["reward"]["hidden"], width), reward_macs((256, 256, 256), width)
    expected = seconds * (STEP_COST_MACS + deep) / (STEP_COST_MACS + timed)
    assert main([*args[:args.index("--seeds")], "--seeds", "2", *args[args.index("--seeds") + 2:], "--plan",
                 "--set", "reward.hidden=256,256,256"]) == 0
    out = capsys.readouterr().out
    assert "2 reward models: 0 trained" in out and expected > 3 * seconds
    assert (f"  2 reacher rewards on 12 training trajectories, minibatch: ≈ {2 * expected / 3600:.1f} core-hours at "
            f"{f'{expected / 60:.1f} min' if expected >= 60 else f'{expected:.0f} s'} each (median of 1 finished here)") in out
    assert reward_macs((), 5) == 5 and reward_macs((128, 64), 5) == 5 * 128 + 128 * 64 + 64


def test_run_rejects_bad_options_in_one_line(tmp_path, capsys):
    assert main(["run", "--size", "XL", "--out", str(tmp_path)]) == 2
    assert "unknown dataset size 'XL'" in capsys.readouterr().err
    assert main(["run", "--features", "full,nothing", "--out", str(tmp_path)]) == 2
    assert "unknown feature or feature set 'nothing'" in capsys.readouterr().err
    assert main(["run", "--task", "pong", "--out", str(tmp_path)]) == 2
    assert "unknown task 'pong'" in capsys.readouterr().err
    assert main(["run", "--teacher", "noisy:eps=0.1", "--out", str(tmp_path)]) == 2
    assert "unknown teacher 'noisy'" in capsys.readouterr().err
    assert not (tmp_path / "stages").exists()  # every check ran before any training


def test_run_plan_trains_nothing_and_counts_the_paper_preset(tmp_path, capsys):
    assert main(["run", "--paper", "--plan", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    # expert = GT seed 0, GT seeds 1-2, PREF for 2 feature sets x 3 seeds; 1M SAC steps each, as populations.
    assert "9 RL policies: 0 trained, 9 to train" in out and "6 reward models: 0 trained" in out
    assert "reacher sac (population): 9,000,000 env steps left, no finished population sac reacher policy" in out
    assert "reacher rewards on" not in out  # nothing finished here times a reward: no line for them
    assert not (tmp_path / "stages").exists()
    assert main(["run", "--plan", "--features", "nope", "--out", str(tmp_path)]) == 2
    assert "unknown feature" in capsys.readouterr().err
