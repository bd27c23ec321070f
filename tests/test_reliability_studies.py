"""Studies under faults: summaries and reports read only the current cells (never averaging two
budgets), stale failure records are marked stale, a Ray sweep whose driver is SIGKILLed resumes
without losing or re-running a finished cell, and a cell whose Ray worker is killed counts every
attempt (Ray's own retries do not stack on the runner's)."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from misreward.evaluation.rows import RunRow
from misreward.reports.html import render
from misreward.studies import run_study, store
from misreward.studies.definitions import build_cells, get_study
from misreward.studies.runner import cell_row

TINY_JSON = {"size": 6, "n_val": 4, "n_test": 4, "eval_episodes": 2, "expert": {"algo": "sac", "steps": 300},
             "rl": {"algo": "sac", "steps": 300}, "reward": {"max_epochs": 2}}


def study_file(tmp_path, name, seeds=1, feature_sets=("full",)):
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps({"name": name, "seeds": seeds, "base": TINY_JSON, "factors": {"feature_set": list(feature_sets)}}))
    return str(path)


def fake_run_row(true_pref: float) -> RunRow:
    """A pipeline row as ``pipeline.run`` makes it, with a chosen true return for PREF."""
    row = dict.fromkeys(["train_acc", "val_acc", "test_acc", "learned_pref", "learned_gt", "success_pref",
                         "success_gt", "mislabel_rate"], 0.5)
    return RunRow("full", 0, **row, true_pref=true_pref, true_gt=-2.0, random_return=-40.0)


def test_summary_and_report_read_only_the_current_budget_and_mark_stale_failures(tmp_path):
    path = study_file(tmp_path, "budget")
    study = get_study(path)
    out = tmp_path / "out"
    (old,) = build_cells(study, settings={"rl": {"steps": 800}})
    (new,) = build_cells(study, settings={"rl": {"steps": 1200}})
    assert old.key != new.key
    store.write_row(out, "budget", old.key, cell_row(old, fake_run_row(-9.0), None, 1.0, str(out)))
    store.write_failure(out, "budget", "gone-seed0-12345678", "RuntimeError: boom", 2)
    store.write_row(out, "budget", new.key, cell_row(new, fake_run_row(-3.0), None, 1.0, str(out)))
    res = run_study(path, out, workers=0, diagnostics=False, settings={"rl": {"steps": 1200}})
    assert res.skipped == [new.key] and not res.finished  # the manifest now names the 1200-step cell only
    df, ignored = store.study_results(out, "budget")
    assert list(df["true_pref"]) == [-3.0] and ignored == 1
    assert store.summary(out, "budget")["true_pref"].tolist() == [-3.0]  # not the -6.0 mean of both budgets
    (fail,) = store.failures(out, "budget")
    assert fail["stale"] is True
    html = (Path(render(out, gifs=False)).parent / "study_budget.html").read_text()
    assert "1 rows of other cells" in html and "stale" in html and "failed</span>" not in html
    assert "−3.00" in html and "−6.00" not in html  # the report prints a typographic minus



def test_narrowed_runs_add_groups_and_a_rerun_group_replaces_all_its_seeds(tmp_path):
    """A run narrowed by --factor adds its groups to the study's current cells; rerunning a group
    at a new budget replaces it (the old row is left out), and the other group keeps its own."""
    path = study_file(tmp_path, "grow", feature_sets=("full", "causal"))
    study, out = get_study(path), tmp_path / "out"
    budget = lambda steps: {"rl": {"steps": steps}}  # noqa: E731
    cells = {c.factors["feature_set"]: c for c in build_cells(study, settings=budget(800))}
    for fs, ret in (("full", -9.0), ("causal", -4.0)):
        store.write_row(out, "grow", cells[fs].key, cell_row(cells[fs], fake_run_row(ret), None, 1.0, str(out)))
    for fs in ("full", "causal"):
        run_study(path, out, workers=0, diagnostics=False, overrides={"feature_set": [fs]}, settings=budget(800))
    df, ignored = store.study_results(out, "grow")
    assert sorted(df["true_pref"]) == [-9.0, -4.0] and ignored == 0
    (full_new,) = build_cells(study, overrides={"feature_set": ["full"]}, settings=budget(1200))
    store.write_row(out, "grow", full_new.key, cell_row(full_new, fake_run_row(-3.0), None, 1.0, str(out)))
    run_study(path, out, workers=0, diagnostics=False, overrides={"feature_set": ["full"]}, settings=budget(1200))
    df, ignored = store.study_results(out, "grow")
    assert dict(zip(df["feature_set"], df["true_pref"])) == {"causal": -4.0, "full": -3.0} and ignored == 1
    assert [c["task"] for c in store.read_manifest(out, "grow")["cells"]] == [full_new.cfg.task] * 2

# -- Ray ---------------------------------------------------------------------------------------------
def _parent(pid: int) -> int:
    return int((Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[1])


def _cell_workers() -> list[int]:
    """Pids of this test's Ray workers running a study cell (Ray titles them ``ray::_cell_job``):
    descendants of this process only, so that other Ray studies on the machine are left alone."""
    pids = []
    for d in Path("/proc").iterdir():
        try:
            if not (d.name.isdigit() and (d / "cmdline").read_bytes().startswith(b"ray::_cell_job")):
                continue
            pid = int(d.name)
            while pid > 1 and pid != os.getpid():
                pid = _parent(pid)
            if pid == os.getpid():
                pids.append(int(d.name))
        except (OSError, ValueError, IndexError):
            continue
    return pids


def _descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit():
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
                children.setdefault(ppid, []).append(int(d.name))
        except (OSError, ValueError, IndexError):
            continue
    found, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            if c not in found:
                found.add(c)
                todo.append(c)
    return found


def test_a_cell_whose_worker_is_killed_counts_every_attempt(tmp_path):
    path = study_file(tmp_path, "killed")
    result, killed = {}, set()
    sweep = threading.Thread(target=lambda: result.update(r=run_study(path, tmp_path, workers=1, diagnostics=False,
                                                                      stream=open(os.devnull, "w"))))
    sweep.start()
    while sweep.is_alive():
        for pid in set(_cell_workers()) - killed:
            os.kill(pid, signal.SIGKILL)  # as the kernel's OOM killer would
            killed.add(pid)
        time.sleep(0.05)
    sweep.join()
    _shutdown_ray()
    res = result["r"]
    (failure,) = store.failures(tmp_path, "killed")
    assert len(res.failed) == 1 and failure["attempts"] == 2 and len(killed) == 2  # no hidden Ray retries


def _shutdown_ray() -> None:
    """Leave no Ray connection in the test process: a later test's cluster going down with its
    SIGKILLed driver must not take this process's Ray core worker (which exits on a lost GCS) along."""
    import ray

    ray.shutdown()


def test_ray_sweep_resumes_after_its_driver_is_sigkilled(tmp_path):
    _shutdown_ray()
    path = study_file(tmp_path, "driver", seeds=2, feature_sets=("full", "causal"))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "misreward.cli", "study", path, "--workers", "2", "--out", str(out), "--no-diagnostics"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    results = out / "results" / "driver"
    deadline = time.time() + 240
    while time.time() < deadline and not list(results.glob("*.parquet")) and proc.poll() is None:
        time.sleep(0.1)
    started = _descendants(proc.pid)
    os.killpg(proc.pid, signal.SIGKILL)  # the driver, as a crash or `kill -9` would
    proc.wait()
    assert list(results.glob("*.parquet")), proc.stderr.read().decode()[-2000:]
    while time.time() < deadline and any(Path(f"/proc/{pid}").exists() for pid in started):
        time.sleep(0.2)  # Ray's workers may finish the cells they hold, then the cluster shuts itself down
    first = {p.name: p.stat().st_mtime_ns for p in results.glob("*.parquet")}
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=400, start_new_session=True)
    assert again.returncode == 0, again.stderr[-2000:]
    assert f"{len(first)} finished before, {4 - len(first)} run now, 0 failed" in again.stdout
    after = {p.name: p.stat().st_mtime_ns for p in results.glob("*.parquet")}
    assert len(after) == 4 and {k: after[k] for k in first} == first  # no finished cell lost or re-run


def test_ray_cells_run_at_the_drivers_priority_and_sigterm_stays_an_interruption():
    """Ray's default nice 15 made cells yield to any other work on the machine; its driver's SIGTERM
    handler exits with sys.exit(1), which the CLI read as a user module's exit."""
    from misreward.progress import Terminated, interrupts_kept
    from misreward.studies.runner import init_ray

    _shutdown_ray()
    previous = signal.getsignal(signal.SIGTERM)
    try:
        with interrupts_kept():
            ray = init_ray(num_cpus=1)
            assert ray.get(ray.remote(lambda: os.nice(0)).remote()) == os.nice(0)
            with pytest.raises(Terminated):
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(5)
        assert signal.getsignal(signal.SIGTERM) == previous
    finally:
        _shutdown_ray()
        signal.signal(signal.SIGTERM, previous)
