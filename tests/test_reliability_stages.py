"""Nothing on disk is trusted blindly: stage manifests, damaged stages moved aside and rebuilt,
atomic model directories, file modes, and one-line errors for damaged or degenerate inputs."""

import json
import multiprocessing
import os
import signal
import socket
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from misreward import artifacts, pipeline, tasks
from misreward.artifacts import is_done, run_stage, stage_dir
from misreward.cli import main
from misreward.data.trajectories import Trajectories
from misreward.errors import MisrewardError
from misreward.progress import Progress, interrupts_kept
from misreward.policy.config import RLConfig
from misreward.reward.model import RewardModel


def build_arrays(out):
    np.save(out / "a.npy", np.arange(1000.0))
    (out / "sub").mkdir()
    (out / "sub" / "b.txt").write_text("hello")


def stage(root, builds):
    def build(out):
        builds.append(out)
        build_arrays(out)
    return artifacts.run_stage(root, "things", {"n": 1}, build)


def test_manifest_records_every_file_and_a_reused_stage_is_not_rebuilt(tmp_path):
    builds = []
    d = stage(tmp_path, builds)
    manifest = json.loads((d / artifacts.MANIFEST_FILE).read_text())
    assert manifest["config_hash"] == d.name and set(manifest["files"]) == {"a.npy", "sub/b.txt", "config.json"}
    assert manifest["files"]["sub/b.txt"]["size"] == 5
    assert stage(tmp_path, builds) == d and len(builds) == 1
    slow = artifacts.run_stage(tmp_path, "things", {"n": 2}, lambda out: time.sleep(0.3))
    built = json.loads((slow / artifacts.MANIFEST_FILE).read_text())["built"]  # what benchmarks/stage_times.py sums
    assert 0.3 <= built["seconds"] < 5 and built["host"] == socket.gethostname()


def test_stage_times_follows_the_critical_path_through_the_inputs_that_finished_last(tmp_path):
    """``benchmarks/stage_times.py``'s critical path: from the last stage to finish back through
    the input (named by hash in its config) that finished last, never through the one that did not."""
    stages = tmp_path / "stages"
    run_stage(stages, "policies", {"unrelated": 1}, lambda out: time.sleep(0.1))
    early = run_stage(stages, "datasets", {"n": 1}, lambda out: time.sleep(0.1))
    late = run_stage(stages, "datasets", {"n": 2}, lambda out: time.sleep(1.1))
    last = run_stage(stages, "rewards", {"data": [early.name, late.name]}, lambda out: time.sleep(1.1))
    script = Path(__file__).parent.parent / "benchmarks" / "stage_times.py"
    out = subprocess.run([sys.executable, str(script), str(tmp_path)], capture_output=True, text=True, check=True).stdout
    path = out.split("critical path")[1].splitlines()[1:]
    assert [line.split()[0] for line in path[:-1]] == [f"datasets/{late.name}", f"rewards/{last.name}"]
    assert "waiting" not in path[0] and "waiting" in path[1] and "span of the path" in path[-1]


@pytest.mark.parametrize("damage, verify", [
    ("truncate", False), ("delete", False), ("edit_config", False), ("truncate_config", False),
    ("same_size", True),  # found only by the digests: --verify
])
def test_damaged_stage_is_moved_aside_and_rebuilt(tmp_path, caplog, damage, verify, monkeypatch):
    builds = []
    d = stage(tmp_path, builds)
    if damage == "truncate":
        with open(d / "a.npy", "r+b") as f:
            f.truncate(100)
    elif damage == "delete":
        (d / "sub" / "b.txt").unlink()
    elif damage == "edit_config":
        (d / "config.json").write_text((d / "config.json").read_text().replace('"n": 1', '"n": 2'))
    elif damage == "truncate_config":
        (d / "config.json").write_text((d / "config.json").read_text()[:20])
    elif damage == "same_size":
        (d / "sub" / "b.txt").write_text("HELLO")
        assert stage(tmp_path, builds) == d and len(builds) == 1  # sizes match: reused without --verify
        monkeypatch.setenv(artifacts.VERIFY_ENV, "1")
    with caplog.at_level("WARNING", "misreward"):
        assert stage(tmp_path, builds) == d
    assert len(builds) == 2 and artifacts.stage_problem(d, digests=True) is None
    assert np.load(d / "a.npy").shape == (1000,) and (d / "sub" / "b.txt").read_text() == "hello"
    aside = list(d.parent.glob(f".{d.name}.bad-*"))
    assert len(aside) == 1 and (aside[0] / "config.json").exists()  # moved aside, never deleted
    (line,) = [r.getMessage() for r in caplog.records if "failed verification" in r.getMessage()]
    assert "moving" not in line and "rebuilding" in line


def test_modes_follow_the_umask_for_every_file_a_stage_writes(tmp_path):
    old = os.umask(0o027)
    try:
        d = artifacts.run_stage(tmp_path, "models", {"m": 1}, lambda out: RewardModel(["a", "b"], (4,)).save(out))
    finally:
        os.umask(old)
    modes = {p.relative_to(d).as_posix(): stat.S_IMODE(p.stat().st_mode) for p in [d, *d.rglob("*")]}
    assert modes["."] == 0o750 and modes["reward_model.json"] == modes["reward_model.pt"] == modes["config.json"] == 0o640
    assert set(modes.values()) == {0o750, 0o640}, modes


def test_atomic_file_replaces_whole_or_not_at_all_with_the_umask_mode(tmp_path):
    path = tmp_path / "sub" / "x.json"
    artifacts.write_json(path, {"a": 1})
    with pytest.raises(RuntimeError):
        with artifacts.atomic_file(path) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed mid-write")
    assert json.loads(path.read_text()) == {"a": 1} and [p.name for p in path.parent.iterdir()] == ["x.json"]
    old = os.umask(0o027)
    try:
        with artifacts.atomic_file(tmp_path / "d" / "model.zip", suffix=".tmp.zip") as tmp:
            assert tmp.name.startswith(".model.zip.") and tmp.name.endswith(".tmp.zip")
            tmp.write_bytes(b"zip")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "d" / "model.zip").stat().st_mode) == 0o640


def test_a_reward_model_that_fails_to_load_in_a_stage_is_moved_aside_and_rebuilt(tmp_path):
    builds = []

    def build(out):
        builds.append(1)
        RewardModel(["a", "b"], (4,)).save(out)

    d = artifacts.run_stage(tmp_path, "rewards", {"r": 1}, build)
    pt = d / "reward_model.pt"
    pt.write_bytes(b"\0" * pt.stat().st_size)  # same size: the cheap check passes, the load fails
    with pytest.raises(MisrewardError, match="damaged.*moved it aside.*rerun the run or study that made it to rebuild it"):
        RewardModel.load(d)
    assert not d.exists()
    assert artifacts.run_stage(tmp_path, "rewards", {"r": 1}, build) == d and len(builds) == 2
    assert RewardModel.load(d).feature_names == ["a", "b"]


def test_truncated_policy_of_a_stage_is_one_line_then_rebuilt(tmp_path):
    rl = RLConfig("sac", 200, n_envs=1)
    d = pipeline.policy_stage(tmp_path, "reacher", rl, 0)
    (d / artifacts.MANIFEST_FILE).unlink()  # a stage from before manifests: only a failed load can tell
    weights = d / "policy.pt"
    weights.write_bytes(weights.read_bytes()[:500])
    with pytest.raises(MisrewardError, match="policy.pt.*damaged.*no MANIFEST.json.*rerun the run or study that made it to rebuild it"):
        pipeline.stage_policy(d)
    again = pipeline.policy_stage(tmp_path, "reacher", rl, 0)
    env = tasks.make("reacher")
    assert again == d and pipeline.stage_policy(d)(env.reset(seed=0)[0]) is not None


# -- atomic model directories ------------------------------------------------------------------------
def write_data(d, n=40, equal=False, scale=1.0, dtype=np.float32):
    rng = np.random.default_rng(0)
    features = (scale * rng.normal(size=(n, 8, 3))).astype(dtype)
    rewards = np.zeros((n, 8)) if equal else rng.normal(size=(n, 8))
    np.save(d / "F.npy", features)
    np.save(d / "R.npy", rewards)
    return ["reward", "train", "--features", str(d / "F.npy"), "--rewards", str(d / "R.npy")]


def test_reward_train_replaces_a_model_only_when_the_new_one_is_complete(tmp_path):
    train = write_data(tmp_path)
    out = tmp_path / "model"
    assert main([*train, "--out", str(out), "--max-epochs", "2", "--seed", "1"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    proc = subprocess.Popen([sys.executable, "-m", "misreward.cli", *train, "--out", str(out), "--max-epochs", "100000",
                             "--patience", "100000", "--hidden", "64,64,64"], stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while time.time() < deadline and not list(tmp_path.glob(".model.tmp-*")):
        time.sleep(0.05)
    time.sleep(1.0)  # mid-training
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # the old model, whole
    assert RewardModel.load(out).hidden == [128, 64]
    assert main([*train, "--out", str(out), "--max-epochs", "2", "--hidden", "8"]) == 0
    assert RewardModel.load(out).hidden == [8] and json.loads((out / "metrics.json").read_text())["config"]["hidden"] == [8]
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep me")
    assert main([*train, "--out", str(tmp_path / "mine"), "--max-epochs", "2"]) == 2  # never replaces other data
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep me"


@pytest.mark.parametrize("sig, code, said", [(signal.SIGINT, 130, "misreward: interrupted"),
                                              (signal.SIGTERM, 143, "misreward: terminated (SIGTERM)")])
def test_ctrl_c_or_sigterm_during_reward_train_says_nothing_about_stages(tmp_path, sig, code, said):
    train = write_data(tmp_path)
    # SIGINT at its default in the child: a suite started in the background (nohup, `&`) hands its
    # children an ignored SIGINT, which Python then keeps ignoring, and the test would hang.
    proc = subprocess.Popen([sys.executable, "-m", "misreward.cli", *train, "--out", str(tmp_path / "m"),
                             "--max-epochs", "100000", "--patience", "100000"], stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 60
    while time.time() < deadline and not list(tmp_path.glob(".m.tmp-*")):
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(sig)
    err = proc.communicate(timeout=60)[1]
    # 130, or killed by SIGINT: under `python -m`, CPython ends by re-raising SIGINT once a KeyboardInterrupt
    # has left code it ran through PyRun_String (as an extension's import can), even one we caught after.
    # A shell sees 130 either way.
    assert proc.returncode in (code, -sig) and err.strip().splitlines()[-1] == said, err
    assert not (tmp_path / "m").exists() and not list(tmp_path.glob(".m.tmp-*"))


def test_a_ctrl_c_that_python_swallows_is_raised_at_the_next_progress_tick(monkeypatch):
    class Swallows:  # Python only prints an exception raised in __del__, as in an import lock's callback
        def __del__(self):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)

    lost = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: lost.append(u.exc_type))
    monkeypatch.setattr(signal, "getsignal", lambda sig: signal.default_int_handler)  # even in a backgrounded suite
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with interrupts_kept():
            Swallows()  # collected at once: the interrupt is raised inside __del__ and lost
            assert lost == [KeyboardInterrupt]
            with pytest.raises(KeyboardInterrupt):
                Progress(10, "training").update()
        Progress(10, "training").update()  # outside, the flag is gone
        entered = []  # another thread cannot set signal handlers: the context is then a no-op

        def in_thread():
            with interrupts_kept():
                entered.append(True)
        worker = threading.Thread(target=in_thread)
        worker.start()
        worker.join()
        assert entered == [True]
    finally:
        signal.signal(signal.SIGINT, previous)


# -- one line for bad or degenerate inputs ------------------------------------------------------------
@pytest.mark.parametrize("problem, word", [
    ("strings", "holds <U"), ("complex", "imaginary part"), ("text_npy", "not in NumPy's .npy format"),
    ("all_equal", "no train pair has a strict preference"), ("huge", "not finite"),
    ("duplicate_names", "duplicate feature names"), ("names_dir", "cannot read feature names"),
    ("names_missing", "cannot read feature names"), ("out_is_file", "not a directory"),
    ("out_under_file", "is a file"), ("val_frac", "give --val-frac 0.95 or less"),
])
def test_reward_train_refuses_bad_data_in_one_line(tmp_path, capsys, problem, word):
    train = write_data(tmp_path, equal=problem == "all_equal", scale=1e30 if problem == "huge" else 1.0)
    out = tmp_path / "m"
    extra = []
    if problem == "strings":
        np.save(tmp_path / "F.npy", np.full((10, 8, 3), "x"))
    elif problem == "complex":
        np.save(tmp_path / "F.npy", np.ones((10, 8, 3)) * 1j)
    elif problem == "text_npy":
        (tmp_path / "F.npy").write_text("1 2 3\n4 5 6\n")
    elif problem in ("duplicate_names", "names_dir", "names_missing"):
        names = {"duplicate_names": tmp_path / "names.txt", "names_dir": tmp_path, "names_missing": tmp_path / "nope.txt"}[problem]
        if problem == "duplicate_names":
            names.write_text("a\nb\na\n")
        extra = ["--feature-names", str(names)]
    elif problem == "out_is_file":
        out.write_text("x")
    elif problem == "out_under_file":
        (tmp_path / "f").write_text("x")
        out = tmp_path / "f" / "m"
    elif problem == "val_frac":
        extra = ["--val-frac", "0.99"]
    try:
        rc = main([*train, "--out", str(out), "--max-epochs", "2", *extra])
    except SystemExit as e:  # refused while parsing (--out a file)
        rc = e.code
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and word in err, err
    assert not (tmp_path / "m").is_dir() and not list(tmp_path.glob(".m.tmp-*"))


def test_reward_eval_and_model_files_get_one_line(tmp_path, capsys):
    train = write_data(tmp_path)
    out = tmp_path / "m"
    assert main([*train, "--out", str(out), "--max-epochs", "2"]) == 0
    ev = ["reward", "eval", "--features", str(tmp_path / "F.npy"), "--rewards", str(tmp_path / "R.npy")]
    assert main([*ev, "--model", str(out / "reward_model.pt")]) == 2  # a file, not the model directory
    assert "not a reward model directory" in capsys.readouterr().err
    meta = json.loads((out / "reward_model.json").read_text())
    (out / "reward_model.json").write_text(json.dumps({**meta, "feature_names": None}))
    assert main([*ev, "--model", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "corrupt reward model" in err and len(err.splitlines()) == 1
    (out / "reward_model.json").write_text(json.dumps(meta))
    np.save(tmp_path / "R.npy", np.zeros((40, 8)))
    assert main([*ev, "--model", str(out)]) == 2 and "no pair has a strict preference" in capsys.readouterr().err


def test_label_out_directory_and_os_errors_are_one_line(tmp_path, capsys):
    write_data(tmp_path)
    label = ["label", "--features", str(tmp_path / "F.npy"), "--rewards", str(tmp_path / "R.npy")]
    assert main([*label, "--out", str(tmp_path)]) == 2 and "is a directory" in capsys.readouterr().err
    (tmp_path / "f").write_text("x")
    assert main([*label, "--out", str(tmp_path / "f" / "p.npz")]) == 2  # the OS's error, as one line
    err = capsys.readouterr().err.strip()
    assert err.startswith("misreward: error: File exists") and "-v" in err and len(err.splitlines()) == 1
    assert main([*label, "--out", str(tmp_path / "p.npz"), "--export", str(tmp_path / "x")]) == 0
    assert sorted(p.name for p in (tmp_path / "x").iterdir())[:2] == ["features.npy", "labels.npy"]


def test_a_damaged_trajectory_file_in_a_stage_is_moved_aside_with_advice_that_works(tmp_path):
    t = Trajectories(np.zeros((2, 3, 1), np.float32), np.zeros((2, 3), np.float32), ["x"], ["causal"],
                     np.zeros(2), np.zeros(2, bool), np.full(2, 3))
    stage = artifacts.run_stage(tmp_path, "datasets", {"a": 1}, lambda out: t.save(out / "test.npz"))
    (stage / "test.npz").write_bytes(b"not a zip")
    with pytest.raises(MisrewardError, match="moved it aside.*rerun the run or study that made it to rebuild it"):
        Trajectories.load(stage / "test.npz")
    assert not stage.exists() and list(tmp_path.glob("datasets/.*.bad-*"))
    rebuilt = artifacts.run_stage(tmp_path, "datasets", {"a": 1}, lambda out: t.save(out / "test.npz"))
    assert Trajectories.load(rebuilt / "test.npz").features.shape == (2, 3, 1)
    with pytest.raises(MisrewardError, match="cannot read trajectories from"):
        (tmp_path / "loose.npz").write_bytes(b"junk")
        Trajectories.load(tmp_path / "loose.npz")


def _build_slowly(root: str, log: str) -> str:
    """A stage whose build takes a while and records each time it runs (for two processes at once)."""
    def build(out: Path) -> None:
        with open(log, "a") as f:
            f.write("built\n")
        time.sleep(2)
        (out / "x.txt").write_text("x")

    return str(run_stage(Path(root), "things", {"n": 1}, build))


def test_a_second_run_waits_for_the_first_ones_stage_instead_of_building_it(tmp_path):
    log = tmp_path / "builds.log"
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        dirs = pool.starmap(_build_slowly, [(str(tmp_path), str(log))] * 2)
    assert dirs[0] == dirs[1] and log.read_text() == "built\n"  # one build, both runs get it
    assert not list(tmp_path.rglob(".*.claim"))  # released


def test_a_claim_left_by_a_killed_process_is_taken_over(tmp_path):
    final = stage_dir(tmp_path, "things", {"n": 1})
    final.parent.mkdir(parents=True)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (final.parent / f".{final.name}.claim").write_text(f"{socket.gethostname()} {dead.pid}\n")
    start = time.monotonic()
    assert run_stage(tmp_path, "things", {"n": 1}, lambda out: (out / "x.txt").write_text("x")) == final
    assert time.monotonic() - start < 5 and is_done(final)


def test_verify_holds_for_its_own_command_only(tmp_path, monkeypatch):
    monkeypatch.delenv(artifacts.VERIFY_ENV, raising=False)
    assert main(["run", "--plan", "--preset", "quick", "--out", str(tmp_path), "--verify"]) == 0
    assert artifacts.VERIFY_ENV not in os.environ  # a later in-process command does not verify by accident
