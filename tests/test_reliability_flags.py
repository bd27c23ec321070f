"""Every flag of run, study, reward train, label and diagnose, given an out-of-range or malformed
value: exit 2, one line on stderr naming the problem, and nothing written (no stage directory,
no model, no dataset). The cases are generated from the parsers themselves (every int / float /
choice option), so a new flag without a bad-value case fails ``test_every_flag_has_a_case``."""

import argparse
import json

import numpy as np
import pytest

from misreward.cli import build_parser, main

TINY_RUN = ["--preset", "quick", "--rl-steps", "400", "--expert-steps", "400", "--size", "4", "--features", "full",
            "--eval-episodes", "2"]
TINY_STUDY = {"name": "flags", "seeds": 1, "base": {"size": 4, "n_val": 4, "n_test": 4, "eval_episodes": 2,
              "expert": {"algo": "sac", "steps": 400}, "rl": {"algo": "sac", "steps": 400}, "reward": {"max_epochs": 2}},
              "factors": {"feature_set": ["full"]}}
COMMANDS = {"run": ["run"], "study": ["study"], "reward train": ["reward", "train"], "label": ["label"],
            "diagnose": ["diagnose"]}

# Flags whose bad values are not numbers or choices: (values, a word the error must contain).
# FILE is an existing file, DIR an existing directory, MISSING a path that does not exist.
TEXT_CASES = {
    "run": {"--task": (["nope"], "unknown task"), "--features": (["nope"], "nope"), "--size": (["1", "XL"], "size"),
            "--teacher": (["nope", "mistakes:eps=2"], "teacher"), "--hidden": (["0", "a,b"], "hidden"),
            "--data-source": (["nope"], "data source"), "--out": (["FILE"], "Not a directory"),
            "--set": (["rl.stepz=1", "size.x=1"], "setting")},
    "study": {"--task": (["nope"], "unknown task"), "--factor": (["junk", "size="], "--factor"), "--block": (["nope"], "no block"),
              "--set": (["rl.stepz=1", "size.x=1"], "setting"),
              "--out": (["FILE"], "Not a directory")},
    "reward train": {"--features": (["MISSING", "DIR"], "features file"), "--rewards": (["MISSING"], "rewards file"),
                     "--feature-names": (["MISSING", "DIR"], "feature names"), "--teacher": (["nope"], "teacher"),
                     "--hidden": (["0", "a"], "hidden"), "--out": (["FILE"], "not a directory"),
                     "--folds": (["-1", "1", "1.5", "x"], "--folds")},
    "label": {"--features": (["MISSING"], "features file"), "--rewards": (["DIR"], "rewards file"),
              "--dataset": (["MISSING"], "does not exist"), "--teacher": (["nope"], "teacher"),
              "--out": (["DIR"], "is a directory"), "--feature-names": (["MISSING"], "feature names"),
              "--task": (["nope"], "unknown task"), "--source": (["MISSING"], "source file"),
              "--lengths": (["MISSING"], "lengths file"), "--pairs": (["MISSING"], "pairs file"),
              "--export": (["FILE"], "--export")},
    "diagnose": {},
}
# Free text or a second cluster, not a range: --name is any run name, --address needs a Ray cluster.
NOT_WALKED = {"--name", "--address", "--out@diagnose", "-h"}
# Values below these are refused (beyond -1, NaN and inf, which every numeric flag refuses).
ZERO_REFUSED = {"--seeds", "--rl-steps", "--expert-steps", "--eval-episodes", "--batch-pairs", "--max-epochs",
                "--patience", "--lr", "--cpus-per-cell", "--val-frac@reward train", "--segments-per-trajectory",
                "--segment-length", "--kl-trajectories", "--epic-samples"}
WORDS = {"--segment-length": "segment length"}  # errors raised by the code that owns the setting


def options(command: str) -> list[argparse.Action]:
    sub = build_parser()._subparsers._group_actions[0]
    parser = sub.choices[COMMANDS[command][0]]
    if len(COMMANDS[command]) == 2:
        parser = parser._subparsers._group_actions[0].choices[COMMANDS[command][1]]
    return [a for a in parser._actions if a.option_strings and a.nargs != 0]


def cases():
    out = []
    for command in COMMANDS:
        for action in options(command):
            flag = action.option_strings[-1]
            if action.choices:
                out.append((command, flag, "nope", "invalid choice"))
            elif action.type in (int, float):
                bad = ["-1"] + (["nan", "inf"] if action.type is float else ["1.5"])
                if flag in ZERO_REFUSED or f"{flag}@{command}" in ZERO_REFUSED:
                    bad.append("0")
                if flag == "--seed":
                    bad.append(str(2**32))
                out += [(command, flag, v, "invalid int" if v == "1.5" else WORDS.get(flag, flag)) for v in bad]
        for flag, (values, word) in TEXT_CASES[command].items():
            out += [(command, flag, v, word) for v in values]
    return out


def test_every_flag_has_a_case():
    walked = {(c, f) for c, f, _, _ in cases()}
    for command in COMMANDS:
        for action in options(command):
            flag = action.option_strings[-1]
            if flag in NOT_WALKED or f"{flag}@{command}" in NOT_WALKED:
                continue
            assert (command, flag) in walked, f"no bad-value case for {command} {flag}: add one to TEXT_CASES"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("flags")
    rng = np.random.default_rng(0)
    features = rng.normal(size=(12, 5, 3)).astype(np.float32)
    np.save(d / "F.npy", features)
    np.save(d / "R.npy", features[..., 0])
    (d / "study.json").write_text(json.dumps(TINY_STUDY))
    (d / "FILE").write_text("x")
    (d / "DIR").mkdir()
    return d


def argv_for(command: str, files, out) -> list[str]:
    base = {"run": [*TINY_RUN, "--out", str(out)],
            "study": [str(files / "study.json"), "--workers", "0", "--no-diagnostics", "--out", str(out)],
            "reward train": ["--features", str(files / "F.npy"), "--rewards", str(files / "R.npy"), "--out", str(out),
                             "--max-epochs", "2"],
            "label": ["--features", str(files / "F.npy"), "--rewards", str(files / "R.npy"), "--out", str(out)],
            "diagnose": [str(out)]}[command]
    return [*COMMANDS[command], *base]


@pytest.mark.parametrize("command, flag, value, word", cases(), ids=lambda x: str(x))
def test_bad_value_is_refused_in_one_line_before_any_work(files, tmp_path, capsys, command, flag, value, word):
    out = tmp_path / "out"
    value = {"FILE": str(files / "FILE"), "DIR": str(files / "DIR"), "MISSING": str(tmp_path / "missing")}.get(value, value)
    argv = argv_for(command, files, out)
    if flag == "--dataset":  # replaces the arrays
        argv = [a for a in argv if a not in (str(files / "F.npy"), str(files / "R.npy"), "--features", "--rewards")]
    try:
        rc = main([*argv, flag, value])
    except SystemExit as e:  # argparse's own errors exit through the parser
        rc = e.code
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and err.startswith("misreward: error:"), err
    assert word.lower() in err.lower() or word.lstrip("-").replace("-", "_") in err, err  # the flag or its field
    assert not out.exists() and not list(tmp_path.glob(".out.*")), f"{command} {flag} {value} wrote {list(tmp_path.iterdir())}"
