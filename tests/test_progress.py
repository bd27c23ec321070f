"""Progress that reaches the user from worker processes: spawned pool workers log as the parent
does, and Ray jobs' bars beat into files that the study runner's status line reads."""

import io
import json
import logging
import os
import socket
import subprocess
import sys
import time
import types

from misreward import progress
from misreward.progress import PROGRESS_DIR_ENV, Progress, StatusLine, describe, heartbeats, worker_pool
from misreward.studies import runner


def _count_to(n: int) -> int:
    with Progress(n, "probe", "it") as bar:
        for _ in range(n):
            bar.update()
    return n


def test_a_spawned_worker_logs_its_progress_lines(capfd):
    logging.getLogger().setLevel(logging.INFO)  # the CLI's level; pytest leaves the root at WARNING
    with worker_pool(1) as pool:
        assert pool.submit(_count_to, 4).result() == 4
    err = capfd.readouterr().err
    assert "probe: 2/4 it (50%)" in err and "probe: 4/4 it (100%)" in err


def test_a_bar_beats_while_it_runs_and_removes_its_beat_when_closed(tmp_path, monkeypatch):
    monkeypatch.setenv(PROGRESS_DIR_ENV, str(tmp_path))
    monkeypatch.setattr(progress, "BEAT_SECONDS", 0.0)
    with Progress(1000, "expert (1 ppo policies, feeding)", "step") as bar:
        bar.start -= 100.0  # 100 s in
        bar.update(250)
        (beat,) = heartbeats(tmp_path)
        assert (beat["done"], beat["total"]) == (250, 1000)
        # A quarter done after 100 s: 300 s left.
        assert describe(beat) == "expert (1 ppo policies, feeding): 25% of 1,000 steps, ETA 5m00s"
        bar.update(760)  # a whole last rollout runs past the total: no time is left, not a negative one
        bar._write_beat()
        (beat,) = heartbeats(tmp_path)
        assert describe(beat) == "expert (1 ppo policies, feeding): 101% of 1,000 steps, ETA 0m00s"
    assert heartbeats(tmp_path) == [] and not list(tmp_path.iterdir())



def test_each_driver_beats_into_its_own_folder_and_a_gone_drivers_is_swept(tmp_path):
    # two studies on one out folder: each status line reads only its own driver's bars
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    host = socket.gethostname()
    for pid in (dead.pid, os.getpid() + 10**7):  # gone from this host; not a pid (too large)
        (tmp_path / f"{host}-{pid}").mkdir()
    (tmp_path / "other-host-1").mkdir()
    mine = progress.beats_dir(tmp_path)
    assert mine == tmp_path / f"{host}-{os.getpid()}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other-host-1"]  # only another host's is left

def test_a_dead_process_beat_is_ignored(tmp_path):
    # Another host's beat: only its age tells.
    beat = {"desc": "elsewhere", "unit": "step", "done": 1, "total": 2, "started": 0.0, "elapsed": 1.0, "updated": 1000.0,
            "pid": os.getpid(), "host": "another-host"}
    (tmp_path / "1-1.json").write_text(json.dumps(beat))
    assert [b["desc"] for b in heartbeats(tmp_path, now=1000.0 + progress.BEAT_MAX_AGE)] == ["elsewhere"]
    assert heartbeats(tmp_path, now=1001.0 + progress.BEAT_MAX_AGE) == []
    # This host's beat of a SIGKILLed process (as Ray ends its workers): gone at once, file and all.
    dead = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    dead.kill()
    dead.wait()
    now = time.time()
    for name, pid in (("killed", dead.pid), ("alive", os.getpid())):
        (tmp_path / f"{name}.json").write_text(json.dumps({**beat, "desc": name, "pid": pid, "host": socket.gethostname(),
                                                           "updated": now}))
    (tmp_path / "foreign.json").write_text('{"desc": "no other keys"}')
    assert [b["desc"] for b in heartbeats(tmp_path, now=now)] == ["alive"]
    assert not (tmp_path / "killed.json").exists()


def test_a_bar_that_cannot_beat_keeps_counting(tmp_path, monkeypatch):
    (tmp_path / "file").write_text("")
    monkeypatch.setenv(PROGRESS_DIR_ENV, str(tmp_path / "file"))  # a file where the folder should be
    monkeypatch.setattr(progress, "BEAT_SECONDS", 0.0)
    with Progress(3, "probe", "it") as bar:
        for _ in range(3):
            bar.update()
    assert bar.n == 3 and bar.beat is None


def _beats_seen(directory: str) -> list[str]:
    with Progress(10, "population", "step") as bar:
        bar.update(5)
        return [b["desc"] for b in heartbeats(directory)]


def test_a_ray_job_beats_into_the_study_status_line(tmp_path, monkeypatch):
    monkeypatch.delenv(PROGRESS_DIR_ENV, raising=False)
    monkeypatch.setattr(progress, "BEAT_SECONDS", 0.0)
    # The wrapper every Ray job of a study runs in; the environment is left as it was.
    assert runner._beating(str(tmp_path), _beats_seen, str(tmp_path)) == ["population"]
    assert PROGRESS_DIR_ENV not in os.environ and not list(tmp_path.iterdir())

    now = time.time()
    (tmp_path / "7-7.json").write_text(json.dumps({"desc": "expert (1 ppo policies, feeding)", "unit": "step", "done": 400_000,
                                                   "total": 1_000_000, "started": now - 60, "elapsed": 60.0, "updated": now,
                                                   "pid": os.getpid(), "host": socket.gethostname()}))
    out = io.StringIO()
    status = StatusLine("table1", 1, out, beats=tmp_path)
    status.running = 1
    status.show("populations")
    assert out.getvalue().strip() == ("[table1] populations: 0/1 done, 1 running, 0 failed, ETA ? | "
                                      "expert (1 ppo policies, feeding): 40% of 1,000,000 steps, ETA 1m30s")


def test_the_status_line_counts_jobs_in_flight_before_any_has_ended():
    # The first stages of a study (an expert, its GT policies) run for an hour before one ends.
    out = io.StringIO()
    status = StatusLine("table1", 30, out, every=0.0)
    runner._tick(status, types.SimpleNamespace(in_flight=2), "shared stages")
    assert out.getvalue().strip() == "[table1] shared stages: 0/30 done, 2 running, 0 failed, ETA ?"
