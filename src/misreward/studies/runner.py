"""Run a study's cells: in-process (``workers=0``) or as Ray tasks (local cluster by default, or
``address`` to join one). Shared stages (experts, then datasets and GT policies) run first so
that cells do not race to build them; a failed job is retried once and then recorded without
stopping the others; finished cells (a result file in the store) are skipped on rerun."""

from __future__ import annotations

import json
import logging
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

from misreward import pipeline
from misreward.artifacts import to_jsonable
from misreward.errors import MisrewardError
from misreward.evaluation.rows import CellRow, RunRow
from misreward.evaluation.table import verdict
from misreward.pipeline import PipelineConfig
from misreward.studies import store
from misreward.studies.definitions import Cell, Study, build_cells, get_study, hidden_label
from misreward.validation import check_value

log = logging.getLogger("misreward")
RETRIES = 1  # a failed job is retried this many times before it is reported


# -- the jobs (top-level functions: Ray pickles them by reference) ---------------------------
def _expert_job(cfg_dict: dict, out: str) -> dict:
    cfg = PipelineConfig.from_dict(cfg_dict)
    stages = Path(out) / "stages"
    expert_dir = pipeline.policy_stage(stages, cfg.task, cfg.expert, cfg.expert_seed)
    pipeline.evaluation_stage(stages, cfg.task, expert_dir, cfg.eval_episodes, 0)
    return {"expert": str(expert_dir)}


def _checkpoints_job(cfg_dict: dict, out: str) -> dict:
    """The expert's training again, saving the RL checkpoints of the T-REX data source."""
    cfg = PipelineConfig.from_dict(cfg_dict)
    stages = Path(out) / "stages"
    return {"checkpoints": str(pipeline.policy_stage(stages, cfg.task, cfg.expert, cfg.expert_seed,
                                                     checkpoints=pipeline.CHECKPOINTS))}


def _shared_job(cfg_dict: dict, out: str) -> dict:
    """The seed's dataset and GT policy (+ evaluation) of a cell's config."""
    cfg = PipelineConfig.from_dict(cfg_dict)
    stages = Path(out) / "stages"
    seed = cfg.seeds[0]
    expert_dir = pipeline.policy_stage(stages, cfg.task, cfg.expert, cfg.expert_seed)
    dataset_dir = pipeline.dataset_stage(stages, cfg, expert_dir, seed)
    if cfg.rl.resolved().backend == "population":  # its GT policy trains in a population, later
        return {"dataset": str(dataset_dir)}
    gt_dir = pipeline.policy_stage(stages, cfg.task, cfg.rl, seed)
    pipeline.evaluation_stage(stages, cfg.task, gt_dir, cfg.eval_episodes, seed)
    return {"dataset": str(dataset_dir), "gt": str(gt_dir)}


def _reward_job(cfg_dict: dict, out: str) -> dict:
    """A cell's reward stage, before its PREF policy trains in a population."""
    cfg = PipelineConfig.from_dict(cfg_dict)
    stages = Path(out) / "stages"
    expert_dir = pipeline.policy_stage(stages, cfg.task, cfg.expert, cfg.expert_seed)
    dataset_dir = pipeline.dataset_stage(stages, cfg, expert_dir, cfg.seeds[0])
    return {"reward": str(pipeline.reward_stage(stages, cfg, dataset_dir, cfg.feature_sets[0], cfg.seeds[0]))}


def _population_job(jobs: list, out: str) -> dict:
    """GT and PREF policies of several cells trained as one population (``policy.population``);
    a PREF policy whose reward stage failed is left to its cell, which reports the failure."""
    from misreward.artifacts import is_done
    from misreward.policy.population.stages import train_population

    ready = [job for job in jobs if job.reward_dir is None or is_done(job.reward_dir)]
    return {"policies": [str(d) for d in train_population(ready)] if ready else []}


def _populations(cells: list[Cell], out: Path, processes: int) -> dict:
    """The population phase's jobs: every population-backend GT and PREF policy of ``cells``,
    grouped into populations (``groups.split``) so that ``processes`` runner slots all get one."""
    from misreward.policy.population.groups import split

    jobs = [job for c in cells if c.cfg.rl.resolved().backend == "population"
            for job in pipeline.population_jobs(out / "stages", c.cfg)]
    return {str(i): (_population_job, group) for i, group in enumerate(split(jobs, processes))} if jobs else {}


def _penalty_base_job(cfg_dict: dict, out: str) -> dict:
    """What every KL-penalised cell of a reward builds on: the unpenalised PREF policy, its
    rollouts and the discriminator (one RL run, not one per λ)."""
    cfg = PipelineConfig.from_dict(cfg_dict)
    stages = Path(out) / "stages"
    seed = cfg.seeds[0]
    expert_dir = pipeline.policy_stage(stages, cfg.task, cfg.expert, cfg.expert_seed)
    dataset_dir = pipeline.dataset_stage(stages, cfg, expert_dir, seed)
    reward_dir = pipeline.reward_stage(stages, cfg, dataset_dir, cfg.feature_sets[0], seed)
    pref_dir = pipeline.policy_stage(stages, cfg.task, cfg.rl, seed, reward_dir)
    return {"discriminator": str(pipeline.penalty_discriminator(stages, cfg, dataset_dir, pref_dir, seed))}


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


def _num(d, key):
    return float(d[key]) if isinstance(d, dict) and key in d and d[key] is not None else float("nan")


def cell_row(cell: Cell, row: RunRow, diag: dict | None, seconds: float, run_dir: str) -> CellRow:
    """The store's row of a finished cell: its config, its run's metrics, the verdict, diagnostics."""
    cfg = cell.cfg
    v = verdict(row.to_dict())
    epic, kl = (diag or {}).get("epic", {}), (diag or {}).get("kl", {})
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
        kl=_num(kl, "symmetric"), kl_accuracy=_num(kl, "accuracy"), probe_score=_num((diag or {}).get("probe", {}), "score"),
        seconds=float(seconds), run_dir=run_dir)


# -- executors -------------------------------------------------------------------------------
@dataclass
class Job:
    name: str
    fn: object
    args: tuple
    is_cell: bool = True
    attempts: int = 0
    started: float = 0.0
    error: str = ""


@dataclass
class StudyResult:
    study: str
    cells: list[str]
    skipped: list[str] = field(default_factory=list)
    finished: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.failed


class Progress:
    """Cells done / running / failed with an ETA, one line per change (and every ``every`` s)."""

    def __init__(self, study: str, total: int, stream=sys.stderr, every: float = 30.0):
        self.study, self.total, self.stream, self.every = study, total, stream, every
        self.done = self.failed = self.running = 0
        self.start = self.last = time.time()

    def eta(self) -> str:
        left = self.total - self.done - self.failed
        if self.done == 0 or left == 0:
            return "?" if left else "0s"
        s = int((time.time() - self.start) / (self.done + self.failed) * left)
        return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"

    def show(self, phase: str = "cells", force: bool = True) -> None:
        if not force and time.time() - self.last < self.every:
            return
        self.last = time.time()
        print(f"[{self.study}] {phase}: {self.done}/{self.total} done, {self.running} running, {self.failed} failed, "
              f"ETA {self.eta()}", file=self.stream, flush=True)


def _run_inprocess(jobs: list[Job], progress: Progress, phase: str, on_done, on_fail) -> None:
    for job in jobs:
        while True:
            job.attempts += 1
            progress.running = 1
            progress.show(phase, force=False)
            try:
                result = job.fn(*job.args)
            except KeyboardInterrupt:
                raise
            except Exception as e:  # noqa: BLE001 - a cell's failure is reported, not fatal
                job.error = _one_line(e)
                log.debug("job %s failed:\n%s", job.name, traceback.format_exc())
                if job.attempts <= RETRIES:
                    log.warning("%s failed (%s); retrying", job.name, job.error)
                    continue
                progress.running = 0
                on_fail(job)
                break
            progress.running = 0
            on_done(job, result)
            break


def _one_line(e: BaseException) -> str:
    text = f"{type(e).__name__}: {e}".strip().splitlines()
    return text[0] if len(text) == 1 else f"{text[0]} ... {text[-1]}"


def _run_ray(jobs: list[Job], progress: Progress, phase: str, on_done, on_fail, cpus: float,
             max_in_flight: int | None) -> None:
    import ray

    pending, in_flight = list(jobs), {}
    remote = {}

    def submit(job: Job) -> None:
        fn = remote.setdefault(job.fn, ray.remote(job.fn))
        job.attempts += 1
        job.started = time.time()
        # Ray's own retries off: the runner resubmits, so ``attempts`` counts every run of the job
        # (a worker killed for memory included) and retries never stack.
        in_flight[fn.options(num_cpus=cpus, max_retries=0).remote(*job.args)] = job

    while pending or in_flight:
        while pending and (max_in_flight is None or len(in_flight) < max_in_flight):
            submit(pending.pop(0))
        progress.running = len(in_flight)
        progress.show(phase, force=False)
        ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=progress.every)
        for ref in ready:
            job = in_flight.pop(ref)
            try:
                result = ray.get(ref)
            except Exception as e:  # noqa: BLE001 - RayTaskError wraps the cell's exception
                cause = getattr(e, "cause", None) or e
                job.error = _one_line(cause)
                if job.attempts <= RETRIES:
                    log.warning("%s failed (%s); retrying", job.name, job.error)
                    submit(job)
                else:
                    progress.running = len(in_flight)
                    on_fail(job)
                continue
            progress.running = len(in_flight)
            on_done(job, result)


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
        raise MisrewardError(f"cannot start or join Ray ({'address ' + address if address else 'local'}): {_one_line(e)}") from None
    return ray


# -- the study ---------------------------------------------------------------------------------
def run_study(study: Study | str, out, preset: str = "quick", task: str | None = None, seeds: int | None = None,
              base: PipelineConfig | None = None, overrides: dict | None = None, workers: int | None = None,
              address: str | None = None, cpus_per_cell: float = 1, diagnostics: dict | None | bool = True,
              settings: dict | None = None, stream=sys.stderr) -> StudyResult:
    """Run every unfinished cell of ``study`` under ``out`` (stages in ``out/stages``, cell runs in
    ``out/runs/<study>/<cell>``, result rows in ``out/results/<study>``).

    ``workers``: 0 runs in this process, one job at a time; otherwise Ray with at most ``workers``
    cells in flight (None: as many as the cluster's CPUs allow at ``cpus_per_cell`` each).
    ``diagnostics``: True (defaults), a dict of ``diagnose_run`` options, or False/None to skip.
    ``settings``: PipelineConfig fields set in every cell (see ``build_cells``).
    """
    study = get_study(study) if isinstance(study, str) else study
    check_value("workers", workers)
    check_value("cpus_per_cell", cpus_per_cell)
    out = Path(out)
    cells = build_cells(study, preset, task, seeds, base, overrides, settings)
    diag = {} if diagnostics is True else (diagnostics or None)
    store.write_manifest(out, study.name, {"study": study.name, "description": study.description, "figure": study.figure,
                                           "cells": [{"key": c.key, "block": c.block, "group": c.group,
                                                      "factors": c.factors, "seed": c.seed} for c in cells]})
    result = StudyResult(study.name, [c.key for c in cells])
    todo = []
    for c in cells:
        (result.skipped if store.is_finished(out, study.name, c.key) else todo).append(c)
    result.skipped = [c.key for c in result.skipped]
    start = time.time()
    print(f"[{study.name}] {len(cells)} cells: {len(result.skipped)} finished before, {len(todo)} to run"
          f" ({'in-process' if workers == 0 else 'Ray'})", file=stream, flush=True)
    if not todo:
        return result

    if workers == 0:
        runner, slots = _run_inprocess, 1
    else:
        ray = init_ray(address)
        runner = lambda jobs, p, phase, d, f: _run_ray(jobs, p, phase, d, f, cpus_per_cell, workers)  # noqa: E731
        slots = workers or max(1, int(ray.cluster_resources().get("CPU", 1) // cpus_per_cell))

    # 1. shared stages: experts (and the checkpointed re-runs of their training), then each seed's
    # dataset and GT policy, then the unpenalised PREF policies that KL-penalised cells start
    # from; for the population backend, the cells' rewards and then all their GT and PREF policies
    # as populations. Each phase's jobs build disjoint stages. Failures here are only logged: the
    # cells rebuild what they need and report their own failure.
    experts, shared, penalty_bases, rewards = {}, {}, {}, {}
    for c in todo:
        d = to_jsonable(c.cfg)
        expert_key = [c.cfg.task, d["expert"], c.cfg.expert_seed]
        experts.setdefault(json.dumps([*expert_key, c.cfg.eval_episodes], sort_keys=True), (_expert_job, d))
        if c.cfg.data_source == "checkpoints":
            experts.setdefault(json.dumps(["checkpoints", *expert_key], sort_keys=True), (_checkpoints_job, d))
        shared.setdefault(json.dumps([c.cfg.task, d["expert"], d["rl"], d["size"], d["n_val"], d["n_test"], d["epsilons"],
                                      c.cfg.eval_episodes, c.seed], sort_keys=True), (_shared_job, d))
        if c.cfg.kl_penalty:
            penalty_bases.setdefault(json.dumps({**d, "kl_penalty": 0}, sort_keys=True), (_penalty_base_job, d))
        if c.cfg.rl.resolved().backend == "population":
            for job in pipeline.population_jobs(out / "stages", c.cfg):
                if job.reward_dir is not None:
                    rewards.setdefault(job.reward_dir.name, (_reward_job, d))
    warn = lambda job: log.warning("shared stage %s failed: %s", job.name, job.error)  # noqa: E731
    for phase, configs in (("experts", experts), ("datasets and GT", shared), ("unpenalised PREF", penalty_bases),
                           ("rewards", rewards), ("populations", _populations(todo, out, slots))):
        if not configs:
            continue
        jobs = [Job(f"{phase} {i}", fn, (d, str(out)), is_cell=False) for i, (fn, d) in enumerate(configs.values())]
        p = Progress(study.name, len(jobs), stream)
        done_fn = lambda job, res, p=p: setattr(p, "done", p.done + 1)  # noqa: E731
        fail_fn = lambda job, p=p: (setattr(p, "failed", p.failed + 1), warn(job))  # noqa: E731
        runner(jobs, p, phase, done_fn, fail_fn)
        p.show(phase)

    # 2. the cells
    progress = Progress(study.name, len(todo), stream)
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

    runner(jobs, progress, "cells", on_done, on_fail)
    result.seconds = time.time() - start
    return result
