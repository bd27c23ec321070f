"""Presets follow the task: each task's RL (algorithm, budget, hyper-parameters) per preset."""

from misreward import pipeline
from misreward.cli.run import add_run_options
from misreward.studies.definitions import build_cells, get_study
from misreward.tasks.assistive.base import PAPER_PPO


def test_preset_takes_the_tasks_rl_and_keeps_reacher_as_is():
    feeding = pipeline.preset("paper", task="feeding")
    assert feeding.task == "feeding" and feeding.rl.algo == "ppo" and feeding.rl.steps == 1_000_000
    assert feeding.rl.kwargs["n_epochs"] == 50 and feeding.expert == feeding.rl
    feeding.rl.kwargs["n_epochs"] = 1  # a config's kwargs are its own, not the task's constant
    assert PAPER_PPO["kwargs"]["n_epochs"] == 50
    assert pipeline.preset("quick", task="reacher") == pipeline.preset("quick")
    assert pipeline.preset("quick", task="lunar_lander").rl.algo == "ppo"  # discrete actions


def test_table1_cells_use_each_tasks_rl():
    cells = build_cells(get_study("table1"), "quick")
    algos = {c.cfg.task: (c.cfg.rl.algo, c.cfg.expert.algo) for c in cells}
    assert algos == {"reacher": ("sac", "sac"), "feeding": ("ppo", "ppo"), "itch_scratching": ("ppo", "ppo")}


def test_cli_algo_override_drops_the_other_algorithms_kwargs():
    import argparse

    from misreward.cli.run import config_from_args

    p = argparse.ArgumentParser()
    add_run_options(p, "paper")
    cfg = config_from_args(p.parse_args(["--task", "feeding", "--algo", "sac", "--rl-steps", "5000"]))
    assert cfg.rl.algo == "sac" and cfg.rl.kwargs == {} and cfg.rl.steps == 5000 and cfg.expert.steps == 1_000_000
