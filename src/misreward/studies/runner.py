"""Run a study's cells: in-process (``workers=0``) or as Ray tasks (local cluster by default, or
``address`` to join one). The stages several cells read (found by stage name in the cells' stage
graphs: experts, datasets, GT policies, ...) and policies trained in populations run first, each once,
so that cells do not race to build them; a failed job is retried once and then recorded without
stopping the others; finished cells (a result file in the store) are skipped on rerun."""

from __future__ import annotations

import inspect
import json
import logging
import os
import socket
import sys
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from misreward import pipeline
from misreward.artifacts import is_done
from misreward.data.trajectories import Trajectories
from misreward.errors import MisrewardError, check, one_line
from misreward.evaluation.rows import CellRow, RunRow
from misreward.evaluation.table import verdict
from misreward.pipeline.config import PipelineConfig
from misreward.pipeline.execute import InProcess, Job, execute, is_population, run_jobs
from misreward.pipeline.graph import Node, graph, upstream
from misreward.progress import PROGRESS_DIR_ENV, StatusLine, beats_dir, sigterm_as_interrupt
from misreward.studies import store
from misreward.studies.definitions import Cell, Study, build_cells, get_study, hidden_label
from misreward.validation import check_value

log = logging.getLogger("misreward")
RETRIES = 1  # a failed job is retried this many times before it is reported
BEATS_DIR = ".progress"  # under a study's out: the heartbeats of its Ray jobs' progress bars, a folder per driver


def shared_nodes(cells: list[Cell]) -> dict[str, Node]:
    """The stages of the cells' graphs that more than one cell reads, and every policy trained in a
    population (together across cells), with the stages they read; each after its inputs."""
    graphs = [graph(c.cfg) for c in cells]
    uses = Counter(key for g in graphs for key in g.nodes)
    nodes: dict[str, Node] = {}
    for g in graphs:
        for key, node in g.nodes.items():
            nodes.setdefault(key, node)
    return upstream(nodes, {key for key, node in nodes.items() if uses[key] > 1 or is_population(node)})


def screen_nodes(cells: list[Cell]) -> dict[str, Node]:
    """What the pre-RL screen of the cells reads: each cell's reward and the expert's evaluation,
    with the stages they read; each after its inputs."""
    nodes: dict[str, Node] = {}
    for c in cells:
        g = graph(c.cfg)
        for key, node in g.upstream({g.expert_eval, *(b.reward for b in g.branches)}).items():
            nodes.setdefault(key, node)
    return nodes


def _build(nodes: dict[str, Node], out: Path, runner, study: str, stream, beats: Path | None) -> None:
    """Build the stages the cells share, each once, by the scheduler (``pipeline.execute``), so
    that no two cells race to build one. Failures are only logged: a stage that reads a failed one
    is left to the cells, which rebuild what they need and report their own failure."""
    stages = out / "stages"
    progress = StatusLine(study, sum(not is_done(n.directory(stages)) for n in nodes.values()), stream, beats=beats)

    def on_end(job: Job, outcome) -> None:
        if isinstance(outcome, BaseException):
            progress.failed += len(job.nodes)
        else:
            progress.done += len(job.nodes)
        progress.running = runner.in_flight
        progress.show("shared stages")

    runner.tick = lambda: _tick(progress, runner, "shared stages")
    execute(nodes, stages, runner, retries=RETRIES, keep_going=True, on_end=on_end)


def _tick(progress: "StatusLine", runner, phase: str) -> None:
    # in flight from the first job on, not only once one has ended: a study's first stages can run for an hour
    progress.running = runner.in_flight
    progress.show(phase, force=False)


def _cell_job(cell_dict: dict, out: str, diagnostics: dict | None) -> dict:
    cell = Cell.from_dict(cell_dict)
    start = time.time()
    name = f"{cell.study}/{cell.key}"
    results = pipeline.run(cell.cfg, out, name)
    row = RunRow.from_dict(results["rows"][0])
    diag = None
    if diagnostics is not None:
        from misreward.diagnostics import diagnose_run

        diag = diagnose_run(Path(out) / "runs" / name, **diagnostics)["rows"][0]
    result = cell_row(cell, row, diag, time.time() - start, str(Path(out) / "runs" / name))
    store.write_row(out, cell.study, cell.key, result)
    return {"cell": cell.key, "seconds": result.seconds}


SCREEN_OPTIONS = ("seed", "epic_samples", "bootstrap", "probe_episodes")  # the diagnostics options a screen takes


def screen_options(diagnostics: dict) -> dict:
    """The options a screen runs with (``diagnostics``' screen options over ``screen_reward``'s
    defaults), recorded in each screen: a rerun reuses only screens made with the same ones."""
    from misreward.diagnostics.screen import screen_reward

    defaults = {k: p.default for k, p in inspect.signature(screen_reward).parameters.items() if k in SCREEN_OPTIONS}
    return {**defaults, **{k: v for k, v in diagnostics.items() if k in SCREEN_OPTIONS}}


def recorded_screen_options(options: dict, task: str) -> dict:
    """What a screen records: its options and the names of the task's scripted behaviours, so a
    screen is run again when the behaviour table it probed with has changed."""
    from misreward.tasks import behaviours

    return {**options, "behaviours": behaviours.names(task)}


def _screen_job(cell_dict: dict, out: str, options: dict) -> dict:
    from misreward import tasks
    from misreward.diagnostics.screen import screen_reward

    cell = Cell.from_dict(cell_dict)
    g, stages = graph(cell.cfg), Path(out) / "stages"
    (branch,) = g.branches
    expert = Trajectories.load(g.nodes[g.expert_eval].directory(stages) / "rollouts.npz")
    screen = screen_reward(g.nodes[branch.reward].directory(stages), g.nodes[branch.dataset].directory(stages),
                           tasks.get(cell.cfg.task), expert, **options)
    screen = {"cell": cell.key, "group": cell.group, "factors": cell.factors, "seed": cell.seed, "task": cell.cfg.task,
              "options": recorded_screen_options(options, cell.cfg.task), **screen}
    store.write_screen(out, cell.study, cell.key, screen)
    return screen


def _screen(cells: list[Cell], out: Path, runner, study: str, stream, beats: Path | None, options: dict,
            result: StudyResult) -> None:
    progress = StatusLine(study, len(cells), stream, beats=beats)

    def on_done(job, res):
        progress.done += 1
        result.finished.append(job.name)
        result.screens[job.name] = res
        progress.show("screens")

    def on_fail(job):
        progress.failed += 1
        result.failed[job.name] = job.error
        print(f"[{study}] screen of {job.name} failed after {job.attempts} attempts: {job.error}", file=stream, flush=True)

    _run_cells(runner, [Job(c.key, _screen_job, (c.to_dict(), str(out), options)) for c in cells], progress, "screens",
               on_done, on_fail)


def _num(d, key):
    return float(d[key]) if isinstance(d, dict) and key in d and d[key] is not None else float("nan")


def _flag(behaviours: dict) -> float:
    """1.0 when the behaviour probe flagged a behaviour (it reads the reward and GT, never PREF), 0.0 when
    it flagged none, NaN when it did not run."""
    return float(bool(behaviours["flagged"])) if isinstance(behaviours.get("flagged"), list) else float("nan")


def cell_row(cell: Cell, row: RunRow, diag: dict | None, seconds: float, run_dir: str) -> CellRow:
    """The store's row of a finished cell: its config, its run's metrics, the verdict, diagnostics."""
    cfg = cell.cfg
    v = verdict(row.to_dict())
    epic, kl, knn = ((diag or {}).get(k, {}) for k in ("epic", "kl", "kl_knn"))
    rewl, rl = epic.get("reward_learning", {}), epic.get("rl", {})
    return CellRow(
        study=cell.study, cell=cell.key, block=cell.block, group=cell.group, seed=cell.seed, task=cfg.task,
        feature_set=cfg.feature_sets[0], size=str(cfg.size), teacher=cfg.teacher, hidden=hidden_label(cfg.reward.hidden),
        reward_lr=cfg.reward.lr, reward_weight_decay=cfg.reward.weight_decay, algo=cfg.rl.algo, rl_steps=cfg.rl.steps,
        expert_steps=cfg.expert.steps, n_val=cfg.n_val, n_test=cfg.n_test, eval_episodes=cfg.eval_episodes,
        data_source=cfg.data_source, kl_penalty=cfg.kl_penalty, iterations=cfg.iterations,
        factors=json.dumps(cell.factors), extra=dict(cell.factors), run=row,
        recovered_fraction=float(v["recovered_fraction"]), misidentified=bool(v["misidentified"]),
        epic_rewl=_num(rewl, "distance"), epic_rewl_low=_num(rewl, "low"), epic_rewl_high=_num(rewl, "high"),
        epic_rl=_num(rl, "distance"), epic_rl_low=_num(rl, "low"), epic_rl_high=_num(rl, "high"),
        kl=_num(kl, "symmetric"), kl_accuracy=_num(kl, "accuracy"), kl_knn=_num(knn, "symmetric"),
        kl_knn_std=_num(knn, "std"), probe_score=_num((diag or {}).get("probe", {}), "score"),
        behaviour_flag=_flag((diag or {}).get("behaviours", {})), seconds=float(seconds), run_dir=run_dir)


# -- runners ---------------------------------------------------------------------------------
@dataclass
class StudyResult:
    study: str
    cells: list[str]
    skipped: list[str] = field(default_factory=list)
    finished: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0
    screens: dict[str, dict] = field(default_factory=dict)  # cell key -> its pre-RL screen (``screen=True``)

    @property
    def ok(self) -> bool:
        return not self.failed


def _run_cells(runner, jobs: list[Job], progress: "StatusLine", phase: str, on_done, on_fail) -> None:
    """Run independent jobs (cells, screens) on ``runner``, each retried ``RETRIES`` times, then reported."""
    def on_end(job: Job, outcome) -> None:
        progress.running = runner.in_flight
        if isinstance(outcome, BaseException):
            job.error = one_line(outcome)
            log.debug("job %s failed:\n%s", job.name, "".join(traceback.format_exception(outcome)))
            on_fail(job)
        else:
            on_done(job, outcome)

    runner.tick = lambda: _tick(progress, runner, phase)
    progress.running = min(len(jobs), runner.slots)
    progress.show(phase, force=False)
    run_jobs(runner, jobs, RETRIES, on_end)


class _InProcess(InProcess):
    """The scheduler's in-process runner, as the study's status lines count it."""

    tick = None

    @property
    def in_flight(self) -> int:
        return min(len(self.queue), 1)


def _beating(beats: str | None, fn, *args):
    """``fn(*args)`` with its progress bars beating into ``beats`` (a Ray worker's output is not shown)."""
    if beats is None:
        return fn(*args)
    os.environ[PROGRESS_DIR_ENV] = beats
    try:
        return fn(*args)
    finally:
        os.environ.pop(PROGRESS_DIR_ENV, None)


class RayRunner:
    """Jobs as Ray tasks, at most ``max_in_flight`` at once (None: as many as Ray schedules); ``slots``
    is how many the cluster runs at once, for the scheduler's populations. While it waits, ``tick()``
    every ``every`` s (the status line)."""

    def __init__(self, slots: int, cpus: float, max_in_flight: int | None, beats: Path | None, every: float = 30.0):
        import ray

        self.ray, self.remote = ray, ray.remote(_beating)
        self.slots, self.cpus, self.max_in_flight, self.every = slots, cpus, max_in_flight, every
        self.beats = str(beats) if beats else None
        self.pending: list[Job] = []
        self.refs: dict = {}
        self.tick = None

    @property
    def in_flight(self) -> int:
        return len(self.refs)

    def submit(self, job: Job) -> None:
        self.pending.append(job)
        self._fill()

    def _fill(self) -> None:
        while self.pending and (self.max_in_flight is None or len(self.refs) < self.max_in_flight):
            job = self.pending.pop(0)
            job.started = time.time()
            # Ray's own retries off: the scheduler resubmits, so ``attempts`` counts every run of the
            # job (a worker killed for memory included) and retries never stack. Named after the
            # job's function, so its worker is titled ``ray::_cell_job`` as before the wrapper.
            options = dict(name=job.fn.__name__, num_cpus=self.cpus, max_retries=0)
            self.refs[self.remote.options(**options).remote(self.beats, job.fn, *job.args)] = job

    def wait(self) -> list[tuple[Job, object]]:
        while not (ready := self.ray.wait(list(self.refs), num_returns=1, timeout=self.every)[0]):
            if self.tick:
                self.tick()
        out = []
        for ref in ready:
            job = self.refs.pop(ref)
            try:
                out.append((job, self.ray.get(ref)))
            except Exception as e:  # noqa: BLE001 - RayTaskError wraps the job's exception
                out.append((job, getattr(e, "cause", None) or e))
        self._fill()
        return out


ADDRESS_TIMEOUT = 10  # seconds a cluster's address has to accept a connection (Ray itself retries for minutes)


def check_ray_address(address: str) -> None:
    """A HOST:PORT (or ray://HOST:PORT) address that does not accept a connection fails in one line
    within ``ADDRESS_TIMEOUT``; 'auto' is Ray's to find."""
    if address == "auto":
        return
    host, _, port = address.partition("://")[2 if "://" in address else 0].rpartition(":")
    check(bool(host) and port.isdigit() and int(port) < 2**16,
          f"--address {address!r} must look like HOST:PORT (e.g. 127.0.0.1:6379), ray://HOST:PORT or auto")
    try:
        socket.create_connection((host, int(port)), timeout=ADDRESS_TIMEOUT).close()
    except OSError as e:
        raise MisrewardError(f"no Ray cluster answers at --address {address} ({e.strerror or type(e).__name__}); start one "
                             f"with 'ray start --head' or drop --address to start a local one") from None


def init_ray(address: str | None = None, num_cpus: int | None = None):
    try:
        import ray
    except ImportError:
        raise MisrewardError("Ray is not installed: pip install 'ray>=2.9' (or run with --workers 0)") from None
    if ray.is_initialized():
        return ray
    # Ray starts its workers at nice 15, so a study's cells yielded to anything else on the machine
    # (our cells ran at a quarter of the speed of `misreward run` beside other work); run them at
    # the driver's priority unless the user says otherwise.
    os.environ.setdefault("RAY_worker_niceness", "0")
    kwargs = dict(include_dashboard=False, log_to_driver=False, ignore_reinit_error=True,
                  configure_logging=False)
    try:
        if address:
            ray.init(address=address, **kwargs)
        else:
            ray.init(num_cpus=num_cpus, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise MisrewardError(f"cannot start or join Ray ({'address ' + address if address else 'local'}): {one_line(e)}") from None
    sigterm_as_interrupt()
    return ray


# -- the study ---------------------------------------------------------------------------------
def run_study(study: Study | str, out, preset: str | None = None, task: str | None = None, seeds: int | None = None,
              base: PipelineConfig | None = None, overrides: dict | None = None, workers: int | None = None,
              address: str | None = None, cpus_per_cell: float = 1, diagnostics: dict | None | bool = True,
              settings: dict | None = None, screen: bool = False, stream=sys.stderr) -> StudyResult:
    """Run every unfinished cell of ``study`` under ``out`` (stages in ``out/stages``, cell runs in
    ``out/runs/<study>/<cell>``, result rows in ``out/results/<study>``).

    ``workers``: 0 runs in this process, one job at a time; otherwise Ray with at most ``workers``
    cells in flight (None: as many as the cluster's CPUs allow at ``cpus_per_cell`` each).
    ``diagnostics``: True (defaults), a dict of ``diagnose_run`` options, or False/None to skip.
    ``settings``: PipelineConfig fields set in every cell (see ``build_cells``).
    ``screen``: train only the cells' rewards (and the expert) and screen each before RL
    (``diagnostics.screen``) into ``out/results/<study>/screen/``; ``result.screens`` holds them.
    """
    study = get_study(study) if isinstance(study, str) else study
    check_value("workers", workers)
    check_value("cpus_per_cell", cpus_per_cell)
    if address is not None:
        check(workers != 0, "--address joins a Ray cluster and --workers 0 runs the cells in this process without Ray; drop one")
        check_ray_address(address)
    out = Path(out).absolute()  # rows name stages by absolute paths: readable from any directory
    cells = build_cells(study, preset, task, seeds, base, overrides, settings)
    diag = {} if diagnostics is True else (diagnostics or None)
    if not screen:  # a screen adds no rows, so the study's cells stay as they were
        store.write_manifest(out, study.name, {"study": study.name, "description": study.description, "figure": study.figure,
                                               "cells": [{"key": c.key, "task": c.cfg.task, "block": c.block, "group": c.group,
                                                          "factors": c.factors, "seed": c.seed} for c in cells]})
    result = StudyResult(study.name, [c.key for c in cells])
    options = screen_options(diag or {})
    done = (lambda c: (store.read_screen(out, study.name, c.key) or {}).get("options") ==
            recorded_screen_options(options, c.cfg.task)) if screen else \
        (lambda c: store.is_finished(out, study.name, c.key))
    todo = []
    for c in cells:
        (result.skipped if done(c) else todo).append(c)
    result.skipped = [c.key for c in result.skipped]
    start = time.time()
    print(f"[{study.name}] {len(cells)} cells{' to screen' if screen else ''}: {len(result.skipped)} finished before, "
          f"{len(todo)} to run ({'in-process' if workers == 0 else 'Ray'})", file=stream, flush=True)
    if screen:
        result.screens = {key: store.read_screen(out, study.name, key) for key in result.skipped}
    if not todo:
        if screen:
            store.write_screen_table(out, study.name, [result.screens[k] for k in result.cells])
        return result

    if workers == 0:  # the bars log in this process
        runner, beats = _InProcess(), None
    else:
        beats = beats_dir(out / BEATS_DIR)
        ray = init_ray(address)
        slots = workers or max(1, int(ray.cluster_resources().get("CPU", 1) // cpus_per_cell))
        runner = RayRunner(slots, cpus_per_cell, workers, beats)

    if screen:  # rewards and the expert only, then the screen of each cell
        _build(screen_nodes(todo), out, runner, study.name, stream, beats)
        _screen(todo, out, runner, study.name, stream, beats, options, result)
        store.write_screen_table(out, study.name, [result.screens[k] for k in result.cells if k in result.screens])
        result.seconds = time.time() - start
        return result

    # 1. the stages several cells share (and policies trained in populations), built once each
    _build(shared_nodes(todo), out, runner, study.name, stream, beats)

    # 2. the cells
    progress = StatusLine(study.name, len(todo), stream, beats=beats)
    jobs = [Job(c.key, _cell_job, (c.to_dict(), str(out), diag)) for c in todo]

    def on_done(job, res):
        progress.done += 1
        result.finished.append(job.name)
        progress.show()

    def on_fail(job):
        progress.failed += 1
        result.failed[job.name] = job.error
        store.write_failure(out, study.name, job.name, job.error, job.attempts)
        print(f"[{study.name}] cell {job.name} failed after {job.attempts} attempts: {job.error}", file=stream, flush=True)
        progress.show()

    _run_cells(runner, jobs, progress, "cells", on_done, on_fail)
    result.seconds = time.time() - start
    return result
