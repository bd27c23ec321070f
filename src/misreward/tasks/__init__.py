"""Tasks: registered Gymnasium environments with named feature vectors (see ``TaskSpec``).

>>> from misreward import tasks
>>> spec = tasks.get("reacher"); spec.selected_columns("causal")

Besides the built-in tasks, ``get`` finds a user's own: ``"my_pkg.module:SPEC"`` imports that
module (the working directory is searched too) and takes its ``TaskSpec``, and a name that a
distribution declares in the ``misreward.tasks`` entry-point group loads the spec it names. The
task's key (the path or the name) is what configs record, so every later command and process finds
it the same way.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import os
import sys

import gymnasium as gym
import numpy as np

from misreward.errors import MisrewardError, check
from misreward.tasks.spec import CAUSAL, DISTRACTOR, Feature, FeatureView, TaskSpec
from misreward.tasks import reacher
from misreward.tasks import half_cheetah, lunar_lander
from misreward.tasks.assistive import feeding, itch_scratching

ENTRY_POINT_GROUP = "misreward.tasks"
_REGISTRY: dict[str, TaskSpec] = {}


def register(spec: TaskSpec, entry_point: str | None = None) -> None:
    """Add a task to misreward and its environment to Gymnasium (``gymnasium.make(spec.env_id)``);
    ``entry_point`` defaults to the spec's own (none is needed when the env is registered already)."""
    _REGISTRY[spec.name.lower()] = spec
    if spec.env_id not in gym.registry:
        gym.register(id=spec.env_id, entry_point=entry_point or spec.entry_point, max_episode_steps=spec.horizon)


def import_object(path: str, what: str):
    """The object a ``"package.module:attribute"`` path names; one-line errors for a path that does
    not import. The working directory is searched last, as for ``python -m``."""
    module_name, sep, attribute = path.partition(":")
    check(bool(sep and module_name and attribute), f"{what} {path!r} must look like 'package.module:NAME'")
    if os.getcwd() not in sys.path:
        sys.path.append(os.getcwd())
    try:
        obj = importlib.import_module(module_name)
    except (Exception, SystemExit) as e:  # noqa: BLE001 - whatever the user's module raises, one line names it
        raise MisrewardError(f"{what} {path!r}: cannot import {module_name!r} ({type(e).__name__}: {e}); "
                             f"put it on PYTHONPATH or run from the directory that holds it") from None
    for part in attribute.split("."):
        check(hasattr(obj, part), f"{what} {path!r}: {module_name!r} has no attribute {attribute!r}")
        obj = getattr(obj, part)
    return obj


def _entry_points() -> dict:
    return {ep.name.lower(): ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def _check_user_task(spec, origin: str) -> None:
    """A user's spec is a TaskSpec whose env makes, steps and emits ``info["features"]`` of the
    spec's width, with a finite true reward and a success flag: checked once, on one step."""
    check(isinstance(spec, TaskSpec), f"{origin} is a {type(spec).__name__}, not a misreward.tasks.TaskSpec")
    taken = _REGISTRY.get(spec.name.lower())
    check(taken is None or taken is spec, f"{origin}: task name {spec.name!r} is already taken; give its TaskSpec another name")
    check(spec.env_id in gym.registry or bool(spec.entry_point),
          f"{origin}: env {spec.env_id!r} is not registered with Gymnasium; call gymnasium.register in the "
          f"task's module or set TaskSpec.entry_point='module:make_env'")
    check(bool(spec.features) and int(spec.horizon) == spec.horizon >= 1, f"{origin}: a task needs features and a horizon >= 1")
    check(all(f.tag in (CAUSAL, DISTRACTOR) for f in spec.features), f"{origin}: feature tags must be {CAUSAL!r} or {DISTRACTOR!r}")
    register(spec)
    try:
        _first_step(spec, origin)
    except MisrewardError:
        _REGISTRY.pop(spec.name.lower())  # a spec that fails is not listed as a task
        raise


def _first_step(spec: TaskSpec, origin: str) -> None:
    try:
        env = gym.make(spec.env_id)
        env.reset(seed=0)
        env.action_space.seed(0)
        info = env.step(env.action_space.sample())[4]
        env.close()
    except Exception as e:  # noqa: BLE001 - the user's env: one line naming what failed
        raise MisrewardError(f"{origin}: env {spec.env_id!r} fails to make, reset or step ({type(e).__name__}: {e})") from None
    features = np.asarray(info.get("features", ()), dtype=np.float64)
    check(features.shape == (spec.dim,), f"{origin}: env {spec.env_id!r} must put the step's ({spec.dim},) feature vector in "
                                         f"info['features'] (the spec's features); got shape {features.shape}")
    try:
        reward = np.asarray(spec.true_reward(features[None]), dtype=np.float64)
        bool(spec.success(info))
    except Exception as e:  # noqa: BLE001
        raise MisrewardError(f"{origin}: true_reward or success fails on the env's first step ({type(e).__name__}: {e})") from None
    check(reward.shape == (1,) and bool(np.isfinite(reward).all()),
          f"{origin}: true_reward must map (B, {spec.dim}) features to (B,) finite rewards; got {reward.shape} for B=1")


def get(name: str) -> TaskSpec:
    """The spec of a task: a built-in or registered name (``misreward tasks`` lists them), a
    ``misreward.tasks`` entry point, or a ``"package.module:SPEC"`` path to a user's TaskSpec."""
    key = name if ":" in name else name.lower()
    if key in _REGISTRY:
        return _REGISTRY[key]
    if ":" in name:
        spec = import_object(name, "--task")
        _check_user_task(spec, f"--task {name!r}")
    else:
        ep = _entry_points().get(key)
        if ep is None:
            raise MisrewardError(f"unknown task {name!r}; known tasks: {', '.join(names())}; or give 'package.module:SPEC'")
        try:
            spec = ep.load()
        except Exception as e:  # noqa: BLE001 - a broken plug-in: one line naming it
            raise MisrewardError(f"task {name!r}: cannot load entry point {ep.value!r} ({type(e).__name__}: {e})") from None
        _check_user_task(spec, f"task {name!r} (entry point {ep.value!r})")
    _REGISTRY[key] = spec
    return spec


def names() -> list[str]:
    """Registered task names and the names of the installed ``misreward.tasks`` entry points."""
    return sorted({k for k in _REGISTRY if ":" not in k} | set(_entry_points()))


def make(name: str, **kwargs) -> gym.Env:
    """``gymnasium.make`` of a task's environment, by misreward task name."""
    return gym.make(get(name).env_id, **kwargs)


def random_actions(space: gym.Space, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` actions drawn uniformly from ``space`` (the noise of ``data.rollouts``, the random behaviour)."""
    if isinstance(space, gym.spaces.Discrete):
        return space.start + rng.integers(space.n, size=n)
    return rng.uniform(space.low, space.high, size=(n, *space.shape)).astype(space.dtype)


register(reacher.SPEC, "misreward.tasks.reacher:make_env")
register(lunar_lander.SPEC, "misreward.tasks.lunar_lander:make_env")
register(half_cheetah.SPEC, "misreward.tasks.half_cheetah:make_env")
register(feeding.SPEC, "misreward.tasks.assistive.feeding:make_env")
register(itch_scratching.SPEC, "misreward.tasks.assistive.itch_scratching:make_env")

__all__ = ["CAUSAL", "DISTRACTOR", "Feature", "FeatureView", "TaskSpec", "get", "import_object", "names", "make", "register"]
