"""Progress with an ETA: a tqdm bar on a terminal, plain log lines (every 10%) elsewhere; each
tick is also where a long loop notices a Ctrl-C that Python lost.

Worker processes whose output nobody sees (Ray tasks of a study) also leave a heartbeat: with
``PROGRESS_DIR_ENV`` set, every bar rewrites a small JSON file there at most every ``BEAT_SECONDS``
and removes it when closed; the study runner reads them (``heartbeats``) into its own status line,
so an hour-long population shows how far it is instead of "ETA ?"."""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import shutil
import signal
import socket
import sys
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from pathlib import Path

from tqdm import tqdm

from misreward.artifacts import write_json

log = logging.getLogger("misreward")
_interrupted = False
LOG_FORMAT, LOG_DATEFMT = "%(asctime)s %(message)s", "%H:%M:%S"
PROGRESS_DIR_ENV = "MISREWARD_PROGRESS_DIR"
BEAT_SECONDS = 10.0
# A beat older than this is a dead process's (SIGKILL leaves its file; on this host its pid tells
# sooner); PPO's SGD phase between two rollouts can run a minute or more without a tick.
BEAT_MAX_AGE = 300.0
BEAT_KEYS = {"desc", "unit", "done", "total", "started", "elapsed", "updated", "pid", "host"}


def configure_logging(level: int = logging.INFO) -> None:
    """The CLI's log format at ``level``; also the initializer of spawned worker processes, which
    start with no handlers and would drop every progress line."""
    logging.basicConfig(level=level, format=LOG_FORMAT, datefmt=LOG_DATEFMT)


def worker_pool(workers: int) -> ProcessPoolExecutor:
    """``workers`` spawned processes that log as this one does (at its level, in its format)."""
    return ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=configure_logging, initargs=(log.getEffectiveLevel(),))


def duration(seconds: float) -> str:
    s = int(seconds)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def heartbeats(directory: Path, now: float | None = None) -> list[dict]:
    """The live beats in ``directory`` (see the module docstring), oldest bar first."""
    now = time.time() if now is None else now
    beats = []
    for path in Path(directory).glob("*.json"):
        try:
            beat = json.loads(path.read_text())
        except (OSError, ValueError):  # removed or replaced while read
            continue
        if not isinstance(beat, dict) or not BEAT_KEYS <= beat.keys():
            continue
        if beat["host"] == socket.gethostname() and not _alive(beat["pid"]):
            path.unlink(missing_ok=True)  # a killed process's: Ray SIGKILLs its workers
        elif now - beat["updated"] <= BEAT_MAX_AGE:
            beats.append(beat)
    return sorted(beats, key=lambda b: b["started"])


def beats_dir(root: Path) -> Path:
    """This process's heartbeat folder under ``root``: one per driver, so two studies sharing an out
    folder do not show each other's bars; the folders of drivers gone from this host are removed."""
    host = socket.gethostname()
    for old in Path(root).glob(f"{host}-*"):
        pid = old.name[len(host) + 1:]
        if old.is_dir() and pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(old, ignore_errors=True)
    return Path(root) / f"{host}-{os.getpid()}"


def _alive(pid: int) -> bool:
    if pid <= 0:  # kill(0) would signal our own process group
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        pass
    return True


def _left(elapsed: float, done: int, total: int) -> float:
    """Seconds left at the pace so far; a rollout-based trainer ends on a whole rollout, a little
    past its total, and then none are."""
    return elapsed * max(total - done, 0) / done


def describe(beat: dict) -> str:
    """``desc: 41% of 1,000,000 steps, ETA 22m10s`` for a beat."""
    done, total = beat["done"], beat["total"]
    eta = duration(_left(beat["elapsed"], done, total)) if done else "?"
    return f"{beat['desc']}: {100 * done / total:.0f}% of {total:,} {beat['unit']}s, ETA {eta}"


class Terminated(KeyboardInterrupt):
    """SIGTERM (``kill``, a scheduler's stop), unwound as Ctrl-C is, so finished stages are kept and the
    CLI says so; Ray's driver handler would instead ``sys.exit(1)`` and read as a module's own exit."""


def _terminate(signum, frame):
    raise Terminated


def sigterm_as_interrupt() -> None:
    """Raise ``Terminated`` on SIGTERM from now on (main thread only: elsewhere Python sets no
    handlers). ``ray.init`` installs its own, so the study runner calls this again after it."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminate)


@contextmanager
def interrupts_kept():
    """Ctrl-C as a KeyboardInterrupt that cannot be lost. Python raises it at the next bytecode,
    which may run inside a callback whose exceptions it only prints (an import lock's weakref
    callback, while torch imports lazily): 2 of 48 interrupts sent 0-1 s into a ``reward train``
    were lost so, and the run went on to its end. The flag stays set, so the next progress tick
    raises it again. A SIGINT that is ignored (a job started with ``nohup`` or ``&``) stays ignored,
    and a call from another thread (where Python cannot set handlers) is left as it was."""
    global _interrupted
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous_term = signal.getsignal(signal.SIGTERM)
    sigterm_as_interrupt()
    previous = signal.getsignal(signal.SIGINT)
    if previous is not signal.default_int_handler:
        try:
            yield
        finally:
            signal.signal(signal.SIGTERM, previous_term)
        return

    def handler(signum, frame):
        global _interrupted
        _interrupted = True
        raise KeyboardInterrupt

    _interrupted = False
    signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        signal.signal(signal.SIGTERM, previous_term)
        _interrupted = False


class Progress:
    def __init__(self, total: int, desc: str, unit: str = "it"):
        self.total, self.desc, self.unit = max(int(total), 1), desc, unit
        self.n, self.start, self._next_log = 0, time.time(), 0.1
        self.bar = tqdm(total=self.total, desc=desc, unit=unit, dynamic_ncols=True) if sys.stderr.isatty() else None
        beats = os.environ.get(PROGRESS_DIR_ENV)
        self.beat = Path(beats) / f"{os.getpid()}-{id(self)}.json" if beats else None
        self._last_beat = 0.0

    def update(self, n: int = 1) -> None:
        if _interrupted:
            raise KeyboardInterrupt
        self.n += n
        if self.beat is not None and time.time() - self._last_beat >= BEAT_SECONDS:
            self._write_beat()
        if self.bar is not None:
            self.bar.update(n)
        elif self.n / self.total >= self._next_log:
            elapsed = time.time() - self.start
            eta = _left(elapsed, max(self.n, 1), self.total)
            log.info("%s: %d/%d %s (%.0f%%), %.0fs elapsed, ETA %.0fs",
                     self.desc, self.n, self.total, self.unit, 100 * self.n / self.total, elapsed, eta)
            while self._next_log <= self.n / self.total:
                self._next_log += 0.1

    def _write_beat(self) -> None:
        self._last_beat = time.time()
        try:
            write_json(self.beat, {"desc": self.desc, "unit": self.unit, "done": self.n, "total": self.total,
                                   "started": self.start, "elapsed": self._last_beat - self.start,
                                   "updated": self._last_beat, "pid": os.getpid(), "host": socket.gethostname()})
        except OSError as e:  # a full disk or a read-only root must not stop an hour of training
            log.warning("progress heartbeats off: cannot write %s (%s)", self.beat, e)
            self.beat = None

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.beat is not None:
            self.beat.unlink(missing_ok=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class StatusLine:
    """A study's status line beside the stage bars (``Progress``): jobs done / running / failed with an ETA, one line per change (and every ``every`` s); with
    ``beats``, each live bar of the jobs in flight too (``misreward.progress.heartbeats``)."""

    def __init__(self, study: str, total: int, stream=sys.stderr, every: float = 30.0, beats: Path | None = None):
        self.study, self.total, self.stream, self.every, self.beats = study, total, stream, every, beats
        self.done = self.failed = self.running = 0
        self.start = self.last = time.time()

    def eta(self) -> str:
        left = self.total - self.done - self.failed
        if self.done == 0 or left == 0:
            return "?" if left else "0s"
        return duration((time.time() - self.start) / (self.done + self.failed) * left)

    def show(self, phase: str = "cells", force: bool = True) -> None:
        if not force and time.time() - self.last < self.every:
            return
        self.last = time.time()
        bars = "".join(f" | {describe(b)}" for b in heartbeats(self.beats)) if self.beats and self.running else ""
        print(f"[{self.study}] {phase}: {self.done}/{self.total} done, {self.running} running, {self.failed} failed, "
              f"ETA {self.eta()}{bars}", file=self.stream, flush=True)

