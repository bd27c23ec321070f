"""Which policy stages train together: compatible jobs (same task and RL record) grouped into
populations of at most ``MAX_MEMBERS``, split further so that ``workers`` processes all have one.

The pipeline and the study runner hand every population-backend policy stage whose inputs exist
to ``train_groups`` (or, in a study, ``split`` into runner jobs); each member still lands as its own
stage, so which members trained together never changes a stage's name or its result.
"""

from __future__ import annotations

import json

from misreward.artifacts import is_done, to_jsonable
from misreward.errors import check
from misreward.policy.population.stages import PolicyJob, train_population
from misreward.progress import worker_pool

# Per-update cost grows sublinearly up to 9 members of [100, 100] (21.7 ms for 9 against 7.2 ms
# for 1, docs/population.md's throughput table); past that the batched products are compute-bound and a population
# gains little over two, while its replay buffers all stay in memory.
MAX_MEMBERS = 9


def population_key(task: str, rl) -> str:
    """What the members of one population share: the task and the resolved RL record."""
    return json.dumps([task, to_jsonable(rl.resolved().record())], sort_keys=True)


def split(jobs: list[PolicyJob], workers: int = 1, max_members: int = MAX_MEMBERS) -> list[list[PolicyJob]]:
    """The unfinished, distinct ``jobs`` as populations: one per task and RL record, each cut into
    near-equal parts of at most ``max_members``, and the largest parts halved until there are
    ``workers`` of them (while any has two members)."""
    check(int(workers) == workers >= 1, f"workers must be an integer >= 1; got {workers}")
    check(int(max_members) == max_members >= 1, f"max_members must be an integer >= 1; got {max_members}")
    buckets: dict[str, list[PolicyJob]] = {}
    for job in {job.directory: job for job in jobs}.values():
        if not is_done(job.directory):
            buckets.setdefault(population_key(job.task, job.rl), []).append(job)
    groups = []
    for bucket in buckets.values():
        n = -(-len(bucket) // max_members)
        groups += [bucket[i::n] for i in range(n)]
    while len(groups) < workers and max(map(len, groups), default=0) > 1:
        largest = max(groups, key=len)
        groups.remove(largest)
        groups += [largest[::2], largest[1::2]]
    return groups


def train_groups(jobs: list[PolicyJob], workers: int = 1, max_members: int = MAX_MEMBERS) -> None:
    """Train the unfinished ``jobs`` as populations (see ``split``), ``workers`` processes at once."""
    groups = split(jobs, workers, max_members)
    if workers == 1 or len(groups) <= 1:
        for group in groups:
            train_population(group)
        return
    with worker_pool(min(workers, len(groups))) as pool:
        for done in [pool.submit(train_population, group) for group in groups]:
            done.result()  # the first failure is raised here; finished members stay cached
