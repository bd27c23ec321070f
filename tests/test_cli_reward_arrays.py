"""Bring-your-own-data CLI: misreward reward train / eval on .npy files, and one-line errors."""

import json
import subprocess
import sys

import numpy as np
import pytest

from misreward.cli import main


def write_dataset(tmp_path, n=30, t=10, d=4, seed=0, prefix=""):
    rng = np.random.default_rng(seed)
    features = rng.normal(size=(n, t, d)).astype(np.float32) + rng.normal(size=(n, 1, d)).astype(np.float32)
    rewards = features[..., 0] - features[..., 2]
    f, r = tmp_path / f"{prefix}demos.npy", tmp_path / f"{prefix}demo_reward_per_timestep.npy"
    np.save(f, features)
    np.save(r, rewards)
    return f, r


def test_train_then_eval_on_plain_arrays(tmp_path, capsys):
    f, r = write_dataset(tmp_path)
    names = tmp_path / "names.txt"
    names.write_text("a\nb\nc\nd\n")
    out = tmp_path / "model"
    assert main(["reward", "train", "--features", str(f), "--rewards", str(r), "--out", str(out), "--val-frac", "0.2",
                 "--hidden", "32", "--feature-names", str(names), "--max-epochs", "40", "--lr", "3e-3"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert {"train_accuracy", "val_accuracy", "epochs", "seconds"} <= set(metrics)
    assert metrics["train_accuracy"] > 0.9 and metrics["n_train_pairs"] == 24 * 23 // 2
    capsys.readouterr()
    f2, r2 = write_dataset(tmp_path, n=20, seed=1, prefix="test_")
    assert main(["reward", "eval", "--model", str(out), "--features", str(f2), "--rewards", str(r2)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["n_pairs"] == 190 and result["accuracy"] > 0.85


def test_small_validation_splits_choose_the_epochs_by_cross_validated_accuracy(tmp_path):
    f, r = write_dataset(tmp_path, n=30)
    base = ["reward", "train", "--features", str(f), "--rewards", str(r), "--hidden", "16", "--max-epochs", "12"]
    runs = {"auto, 3 held out": [], "--folds 0": ["--folds", "0"], "auto, 24 held out": ["--val-frac", "0.8"],
            "--cv-metric loss": ["--cv-metric", "loss"]}
    metrics = {}
    for name, extra in runs.items():
        out = tmp_path / name.replace(" ", "_")
        assert main([*base, "--out", str(out), *extra]) == 0
        metrics[name] = json.loads((out / "metrics.json").read_text())
    cv = metrics["auto, 3 held out"]["cross_validation"]
    assert cv["folds"] == 5 and cv["metric"] == "accuracy" and metrics["auto, 3 held out"]["config"]["folds"] == 5
    assert metrics["auto, 3 held out"]["epochs"] == cv["epochs"] == int(np.argmax(cv["val_accuracy"])) + 1
    assert "cross_validation" not in metrics["--folds 0"] and "cross_validation" not in metrics["auto, 24 held out"]
    assert metrics["--cv-metric loss"]["cross_validation"]["metric"] == "loss"


@pytest.mark.parametrize("problem, message", [
    ("rank", "features must have shape (N, T, D)"),
    ("nan", "features contain NaN or inf"),
    ("mismatch", "disagree on (N, T)"),
    ("too_few", "too few to hold out"),
    ("hidden", "hidden sizes must look like 128,64"),
    ("missing", "does not exist"),
    ("corrupt", "cannot read features file"),
])
def test_bad_input_gets_one_line(tmp_path, capsys, problem, message):
    f, r = write_dataset(tmp_path, n=6)
    features, rewards = np.load(f), np.load(r)
    args = ["reward", "train", "--features", str(f), "--rewards", str(r), "--out", str(tmp_path / "m")]
    if problem == "rank":
        np.save(f, features[:, :, 0])
    elif problem == "nan":
        features[2, 3, 1] = np.nan
        np.save(f, features)
    elif problem == "mismatch":
        np.save(r, rewards[:, :5])
    elif problem == "too_few":
        np.save(f, features[:3])
        np.save(r, rewards[:3])
    elif problem == "hidden":
        args += ["--hidden", "128;64"]
    elif problem == "missing":
        args[3] = str(tmp_path / "nope.npy")
    elif problem == "corrupt":
        f.write_bytes(b"not an array")
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


def test_model_width_mismatch_is_one_line(tmp_path, capsys):
    f, r = write_dataset(tmp_path, n=10)
    main(["reward", "train", "--features", str(f), "--rewards", str(r), "--out", str(tmp_path / "m"), "--max-epochs", "2"])
    f2, r2 = write_dataset(tmp_path, n=6, d=5, prefix="wide_")
    capsys.readouterr()
    assert main(["reward", "eval", "--model", str(tmp_path / "m"), "--features", str(f2), "--rewards", str(r2)]) == 2
    assert "expects 4" in capsys.readouterr().err


def test_console_script_lists_tasks():
    out = subprocess.run([sys.executable, "-m", "misreward.cli", "tasks"], capture_output=True, text=True, check=True).stdout
    assert "reacher" in out and "full (13)" in out and "causal (5)" in out
    show = subprocess.run([sys.executable, "-m", "misreward.cli", "tasks", "show", "reacher"], capture_output=True, text=True, check=True).stdout
    assert "fingertip_minus_target_2" in show and "distractor" in show
    bad = subprocess.run([sys.executable, "-m", "misreward.cli", "tasks", "show", "nope"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "unknown task 'nope'" in bad.stderr
