"""Which policy stages train together on a backend that trains populations (``Backend.populations``):
compatible jobs (same task and RL record) grouped into populations of at most the backend's
``max_members``, split further so that ``workers`` processes all have one. Members a kill left at
saved points that do not meet (``pieces.saved_points``) never share a population: together, the ones ahead
would go back to the point all of them reached.

The scheduler (``pipeline.execute``) ``split``s the ready ones into its runner's jobs; each member
still lands as its own stage, so which members trained together never changes a stage's name or
its result.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, TypeVar

from misreward.artifacts import is_done, to_jsonable
from misreward.errors import check
from misreward.policy.backends.base import get
from misreward.policy.config import PolicyJob
from misreward.policy.pieces import saved_points

T = TypeVar("T")
FRESH = frozenset({(0, 0)})  # the saved points of a member that saved nothing


def population_key(task: str, rl) -> str:
    """What the members of one population share: the task and the resolved RL record."""
    return json.dumps([task, to_jsonable(rl.resolved().record())], sort_keys=True)


def by_saved_point(items: list[T], pieces_dir: Callable[[T], Path]) -> list[tuple[frozenset, list[T]]]:
    """``items`` in order, in groups whose pieces folders' saved points meet (``pieces.saved_points``;
    a shared point is shared by all: members of one population are at most one save apart), each with
    the points all of its items have; nothing saved: ``FRESH``."""
    groups: list[tuple[frozenset, list[T]]] = []
    for item in items:
        points = saved_points(pieces_dir(item))
        meets = [g for g in groups if g[0] & points]
        for g in meets:
            groups.remove(g)
            points = points & g[0]
        groups.append((points, [x for g in meets for x in g[1]] + [item]))
    return groups


def split(jobs: list[PolicyJob], workers: int = 1, max_members: int | None = None) -> list[list[PolicyJob]]:
    """The unfinished, distinct ``jobs`` as populations: one per task, RL record and saved point, each cut into
    near-equal parts of at most ``max_members`` (None: the backend's), and the largest parts halved
    until there are ``workers`` of them (while any has two members)."""
    check(int(workers) == workers >= 1, f"workers must be an integer >= 1; got {workers}")
    check(max_members is None or int(max_members) == max_members >= 1, f"max_members must be an integer >= 1; got {max_members}")
    keys: dict[str, list[PolicyJob]] = {}
    for job in {job.directory: job for job in jobs}.values():
        if not is_done(job.directory):
            keys.setdefault(population_key(job.task, job.rl), []).append(job)
    groups = []
    for bucket in (b for same in keys.values() for _, b in by_saved_point(same, lambda job: job.pieces_dir)):
        n = -(-len(bucket) // (max_members or get(bucket[0].rl.backend).max_members))
        groups += [bucket[i::n] for i in range(n)]
    while len(groups) < workers and max(map(len, groups), default=0) > 1:
        largest = max(groups, key=len)
        groups.remove(largest)
        groups += [largest[::2], largest[1::2]]
    return groups
