"""The one scheduler of stage graphs: ``execute(nodes, stages, runner)`` builds every node of a graph
(``pipeline.graph``), each once its inputs exist, as jobs of a ``Runner``: in this process
(``InProcess``), in a pool of processes (``Pool``), or on Ray (the study runner's). ``misreward
run`` and ``demo``, ``check`` and the study runner's shared stages all go through it.

Policies of a backend that trains populations (``Backend.populations``) wait until nothing else
is ready or building, and then every ready one trains at once, grouped by task and RL config
(``policy.backends.groups``): the expert with the GT policies that share its RL, later every PREF
policy with the GT policies not yet trained. A runner slot that other jobs leave idle starts
ready policies early, in groups as large as waiting would give (``early_populations``). A stage's
result does not depend on its job, its order or its population, only on its config.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import FIRST_COMPLETED, Future, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol

from misreward.artifacts import is_done, pieces_dir
from misreward.pipeline.graph import Node
from misreward.policy import backends
from misreward.policy.backends.groups import FRESH, by_saved_point, population_key, split
from misreward.policy.config import PolicyJob
from misreward.progress import worker_pool

log = logging.getLogger("misreward")


@dataclass(eq=False)
class Job:
    """What a runner runs: ``fn(*args)`` -> {node key: stage directory} of ``nodes`` (one stage, or a
    population of policies)."""

    name: str
    fn: Callable[..., dict]
    args: tuple
    nodes: list[Node] = field(default_factory=list)
    attempts: int = 0
    started: float = 0.0
    error: str = ""


class Runner(Protocol):
    slots: int  # jobs it runs at once

    def submit(self, job: Job) -> None:
        """Start ``job`` (or queue it behind the ``slots`` running)."""

    def wait(self) -> list[tuple[Job, object]]:
        """Block until a job ends; the jobs that ended, each with its result or the exception it raised."""


class InProcess:
    """One job at a time, in this process, in the order submitted."""

    slots = 1

    def __init__(self):
        self.queue: list[Job] = []

    def __enter__(self) -> "InProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.queue.clear()

    def submit(self, job: Job) -> None:
        self.queue.append(job)

    def wait(self) -> list[tuple[Job, object]]:
        job = self.queue.pop(0)
        job.started = time.time()
        try:
            return [(job, job.fn(*job.args))]
        except Exception as e:  # noqa: BLE001 - the scheduler decides: raise, retry or record
            return [(job, e)]


class Pool:
    """``workers`` spawned processes (one torch thread each); use it as a context manager."""

    def __init__(self, workers: int):
        self.slots, self.pool, self.running = workers, worker_pool(workers), {}

    def __enter__(self) -> "Pool":
        return self

    def __exit__(self, *exc) -> None:
        self.pool.shutdown(cancel_futures=True)

    def submit(self, job: Job) -> None:
        job.started = time.time()
        self.running[self.pool.submit(job.fn, *job.args)] = job

    def wait(self) -> list[tuple[Job, object]]:
        done, _ = wait(self.running, return_when=FIRST_COMPLETED)
        return [(self.running.pop(f), _outcome(f)) for f in done]


def _outcome(future: Future):
    e = future.exception()
    return future.result() if e is None else e


def is_population(node: Node) -> bool:
    """A policy whose backend trains it in a population (with the compatible ones ready beside it)."""
    return node.kind == "policies" and backends.get(node.config["rl"].backend).populations


def early_populations(nodes: dict[str, Node], stages: Path, built: set[str], taken: set[str], free: int,
                      slots: int) -> list[list[Node]]:
    """Populations to start on ``free`` idle slots: the population policies whose inputs are built,
    per task and RL config (what one population shares), in groups of the size that the ``slots``
    populations of their whole level would have, and a smaller last group only once no other
    policy of the level can still become ready. A policy's level: the unbuilt population policies
    with no unbuilt population policy upstream, ``taken`` ones (training, failed) included, so that
    the size holds while the level's first groups train (6 policies on 2 slots start as 3 and 3,
    not 3, 2 and 1). Policies a kill left within a piece group only with those whose saved points
    meet (``groups.by_saved_point``), in groups of any size. Results never depend on the grouping, only the time does."""
    waits: dict[str, bool] = {}

    def upstream_unbuilt(key: str) -> bool:  # an unbuilt population policy among key's inputs, transitively
        if key not in waits:
            waits[key] = any(d in nodes and ((is_population(nodes[d]) and d not in built) or upstream_unbuilt(d))
                             for d in nodes[key].deps)
        return waits[key]

    if free <= 0:
        return []
    levels: dict[str, list[Node]] = {}
    for k, n in nodes.items():
        if is_population(n) and k not in built and not upstream_unbuilt(k):
            levels.setdefault(population_key(n.config["task"], n.config["rl"]), []).append(n)
    chunks = []
    for level in levels.values():  # the taken ones count, so a level's group size stays while they train
        size = min(-(-len(level) // slots), backends.get(level[0].config["rl"].backend).max_members)
        left = [n for n in level if n.key not in taken]
        ready = [n for n in left if all(d in built for d in n.deps)]
        for points, same in by_saved_point(ready, lambda n: pieces_dir(n.directory(stages))):
            chunks += [same[i:i + size] for i in range(0, len(same), size)
                       if i + size <= len(same) or points != FRESH or len(ready) == len(left)]
    return chunks[:free]


def policy_job(node: Node, stages: Path, dirs: dict[str, Path]) -> PolicyJob:
    """A policy node as the job its backend takes (``policy.backends.train``)."""
    c, read = node.config, {arg: dirs[key] for arg, key in node.inputs.items()}  # reward_dir, …, dataset_dir (ORPO)
    return PolicyJob(Path(stages), c["task"], c["rl"], c["seed"], kl_penalty=c.get("kl_penalty", 0.0),
                     beta=c.get("beta", 0.0), checkpoints=c.get("checkpoints", 0), orpo=c.get("orpo"), **read)


def population_groups(population: list[Node], nodes: dict[str, Node], stages: Path, dirs: dict[str, Path],
                      workers: int) -> list[list[PolicyJob]]:
    """The ready population policies as ``workers`` populations; policies that stages other than
    evaluations wait on (the expert, whose rollouts are the data) get a worker of their own, so
    that their dependents start while the others still train."""
    feeds = {d for n in nodes.values() if n.kind != "evaluations" for d in n.deps}
    first = [n for n in population if n.key in feeds]
    rest = [n for n in population if n.key not in feeds]
    if not first or not rest or workers == 1:
        return split([policy_job(n, stages, dirs) for n in population], workers)
    return [*split([policy_job(n, stages, dirs) for n in first], 1),
            *split([policy_job(n, stages, dirs) for n in rest], workers - 1)]


def node_job(node: Node, stages: str, dirs: dict[str, Path]) -> dict:
    """One stage, from its inputs' directories (a top-level function: pools and Ray pickle it by reference)."""
    return {node.key: node.run(Path(stages), dirs)}


def population_job(jobs: list[PolicyJob]) -> dict:
    """Policies trained together, by their backend."""
    return {f"policies/{d.name}": d for d in backends.train(jobs)}


def execute(nodes: dict[str, Node], stages: Path, runner: Runner | None = None, retries: int = 0,
            keep_going: bool = False, on_end: Callable[[Job, object], None] | None = None) -> dict[str, Path]:
    """Build every node (finished stages are found, not rebuilt); node key -> stage directory.

    A job that fails is run again up to ``retries`` times; then its error is raised, or with
    ``keep_going`` logged, and the stages that read its nodes are left unbuilt (missing from the
    result). ``on_end(job, result or exception)``: after every job that ends for good."""
    runner = runner or InProcess()
    stages = Path(stages)
    dirs: dict[str, Path] = {}
    failed: set[str] = set()
    running: list[Job] = []
    while True:
        started = {n.key for job in running for n in job.nodes}
        ready = [n for k, n in nodes.items() if k not in dirs and k not in started and k not in failed
                 and all(d in dirs for d in n.deps)]
        if found := [n for n in ready if is_done(n.directory(stages))]:
            for node in found:
                dirs[node.key] = node.run(stages, dirs)
            continue
        for node in (n for n in ready if not is_population(n)):
            running.append(_submit(runner, Job(node.key, node_job, (node, str(stages), {d: dirs[d] for d in node.deps}), [node])))
        # Population policies train together: on an idle runner every ready one at once; beside
        # running jobs only on the slots those leave idle, in groups as large as waiting gives.
        if population := [n for n in ready if is_population(n)]:
            if running:
                groups = early_populations(nodes, stages, set(dirs), started | failed, runner.slots - len(running), runner.slots)
                jobs = [[policy_job(n, stages, dirs) for n in group] for group in groups]
                for group in groups:
                    log.info("a population of %d starts on an idle slot: %s", len(group), ", ".join(n.key for n in group))
            else:
                jobs = population_groups(population, nodes, stages, dirs, runner.slots)
            by_dir = {n.directory(stages): n for n in population}
            for group in jobs:
                members = [by_dir[job.directory] for job in group]
                running.append(_submit(runner, Job(f"population of {members[0].key}", population_job, (group,), members)))
        if not running:
            return dirs
        for job, outcome in _ended(runner, running, retries):
            if isinstance(outcome, BaseException) and not keep_going:
                raise outcome  # finished stages stay cached
            if isinstance(outcome, BaseException):
                log.warning("%s failed: %s", job.name, outcome)
                failed.update(n.key for n in job.nodes)
            else:
                dirs.update({k: Path(v) for k, v in outcome.items()})
            if on_end is not None:
                on_end(job, outcome)


def run_jobs(runner: Runner, jobs: list[Job], retries: int = 0, on_end: Callable[[Job, object], None] | None = None) -> None:
    """Run independent ``jobs`` (a study's cells), each failure retried up to ``retries`` times;
    ``on_end(job, result or exception)`` after each job that ends for good."""
    running = [_submit(runner, job) for job in jobs]
    while running:
        for job, outcome in _ended(runner, running, retries):
            if on_end is not None:
                on_end(job, outcome)


def _ended(runner: Runner, running: list[Job], retries: int) -> list[tuple[Job, object]]:
    """The jobs that ended for good in the runner's next wait (a failed one with retries left runs again)."""
    out = []
    for job, outcome in runner.wait():
        running.remove(job)
        if isinstance(outcome, BaseException) and job.attempts <= retries:
            log.warning("%s failed (%s); retrying", job.name, outcome)
            running.append(_submit(runner, job))
        else:
            out.append((job, outcome))
    return out


def _submit(runner: Runner, job: Job) -> Job:
    job.attempts += 1
    runner.submit(job)
    return job
