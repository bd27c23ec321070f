"""Tasks: registered Gymnasium environments with named feature vectors (see ``TaskSpec``).

>>> from misreward import tasks
>>> spec = tasks.get("reacher"); spec.selected_columns("causal")
"""

from __future__ import annotations

import gymnasium as gym

from misreward.errors import MisrewardError
from misreward.tasks.spec import CAUSAL, DISTRACTOR, Feature, TaskSpec
from misreward.tasks import reacher
from misreward.tasks import half_cheetah, lunar_lander
from misreward.tasks.assistive import feeding, itch_scratching

_REGISTRY: dict[str, TaskSpec] = {}


def register(spec: TaskSpec, entry_point: str) -> None:
    """Add a task to misreward and its environment to Gymnasium (``gymnasium.make(spec.env_id)``)."""
    _REGISTRY[spec.name] = spec
    if spec.env_id not in gym.registry:
        gym.register(id=spec.env_id, entry_point=entry_point, max_episode_steps=spec.horizon)


def get(name: str) -> TaskSpec:
    """The spec of a task by name (``misreward tasks`` lists them)."""
    try:
        return _REGISTRY[name.lower()]
    except KeyError:
        raise MisrewardError(f"unknown task {name!r}; known tasks: {', '.join(names())}") from None


def names() -> list[str]:
    return sorted(_REGISTRY)


def make(name: str, **kwargs) -> gym.Env:
    """``gymnasium.make`` of a task's environment, by misreward task name."""
    return gym.make(get(name).env_id, **kwargs)


register(reacher.SPEC, "misreward.tasks.reacher:make_env")
register(lunar_lander.SPEC, "misreward.tasks.lunar_lander:make_env")
register(half_cheetah.SPEC, "misreward.tasks.half_cheetah:make_env")
register(feeding.SPEC, "misreward.tasks.assistive.feeding:make_env")
register(itch_scratching.SPEC, "misreward.tasks.assistive.itch_scratching:make_env")

__all__ = ["CAUSAL", "DISTRACTOR", "Feature", "TaskSpec", "get", "names", "make", "register"]
