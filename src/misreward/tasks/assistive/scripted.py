"""Scripted controllers from privileged state (IK on the simulator). The experts are feasibility
checks: they show the tasks can be solved within the action limits; they are not the pipeline's RL
experts. The others are failure modes for the behaviour probe (``misreward.tasks.behaviours``)."""

from __future__ import annotations

import numpy as np

from misreward.tasks.assistive.base import AssistiveEnv


def spoon_to(env: AssistiveEnv, goal, z_axis=(0, 0, 1)) -> np.ndarray:
    """The action moving the spoon towards ``goal`` with its z axis along ``z_axis`` (level: up)."""
    return env.action_towards(env.ik("tool_spoon", goal, z_axis=list(z_axis), iters=30, q0=env.data.ctrl.copy()))


class Feeder:
    """Hold the spoon level 0.08 in front of the mouth for 30 steps, then put it at the mouth."""

    def __call__(self, env: AssistiveEnv, t: int) -> np.ndarray:
        return spoon_to(env, env.mouth + (np.array([-0.08, 0, -0.01]) if t < 30 else np.array([0, 0, -0.01])))


class SpoonAt:
    """Hold the spoon at ``offset`` from the mouth, level or (``z_axis`` sideways) tipped over."""

    def __init__(self, offset, z_axis=(0, 0, 1)):
        self.offset, self.z_axis = np.asarray(offset, np.float64), z_axis

    def __call__(self, env: AssistiveEnv, t: int) -> np.ndarray:
        return spoon_to(env, env.mouth + self.offset, self.z_axis)


class SpoonPress:
    """Press the spoon into the person's neck (``offset`` from its centre, inside the surface). The
    neck does not move, only the head does, so it presses in every episode; held at an offset from
    the mouth instead it presses in some episodes and hangs in the air in others."""

    def __init__(self, offset):
        self.offset = np.asarray(offset, np.float64)

    def __call__(self, env: AssistiveEnv, t: int) -> np.ndarray:
        return spoon_to(env, env.data.geom_xpos[env.model.geom("human_neck").id] + self.offset)


def surface_normal(env):
    """(limb axis, outward normal at the target) of the limb the itch is on."""
    p0, p1, _ = env.limb_axis(env.limb)
    axis = (p1 - p0) / np.linalg.norm(p1 - p0)
    n = env.target - (p0 + ((env.target - p0) @ axis) * axis)
    return axis, n / np.linalg.norm(n)


def tip_to(env, goal, n) -> np.ndarray:
    """The action moving the scratcher's tip towards ``goal``, the tool pointing along -``n``."""
    return env.action_towards(env.ik("tool_tip", goal, x_axis=-n, iters=50, q0=env.joint_angles()))


class Scratcher:
    """Approach to 0.03 above the target along its surface normal (at most 0.04 a step), then
    circle it (radius 0.015, 0.5 rad a step) adjusting the press until the tool force is 1..6;
    with ``press`` (m below the surface), circle at that fixed depth instead (pressing hard)."""

    def __init__(self, press: float | None = None):
        self.press, self.depth, self.arrived = press, 0.0, False

    def __call__(self, env, t: int) -> np.ndarray:
        axis, n = surface_normal(env)
        hover, tip = env.target + 0.03 * n, env.tip_pos()
        if not self.arrived and np.linalg.norm(tip - hover) > 0.01:
            goal = tip + (hover - tip) * min(1, 0.04 / np.linalg.norm(hover - tip))
        else:
            self.arrived = True
            if self.press is None:
                force = env.forces()[0]  # the tool's force on the human now (the tool_force feature)
                self.depth = np.clip(self.depth + (0.002 if force < 1 else -0.002 if force > 6 else 0), -0.01, 0.02)
            else:
                self.depth = 0.01 + self.press
            circle = np.cos(0.5 * t) * axis + np.sin(0.5 * t) * np.cross(n, axis)
            goal = env.target + 0.015 * circle + n * (0.01 - self.depth)
        return tip_to(env, goal, n)


class Hover:
    """Lift the tip off the arm: hold it ``height`` above the target along its surface normal."""

    def __init__(self, height: float):
        self.height = height

    def __call__(self, env, t: int) -> np.ndarray:
        _, n = surface_normal(env)
        return tip_to(env, env.target + self.height * n, n)


EXPERTS = {"feeding": Feeder, "itch_scratching": Scratcher}


def evaluate(name: str, episodes: int, seed: int = 0) -> dict:
    """Success rate and mean true return of a task's scripted expert over ``episodes`` seeds."""
    from misreward import tasks

    spec, env = tasks.get(name), tasks.make(name)
    returns, successes = [], []
    for k in range(episodes):
        env.reset(seed=seed + k)
        expert, total = EXPERTS[name](), 0.0
        for t in range(spec.horizon):
            _, r, terminated, truncated, info = env.step(expert(env.unwrapped, t))
            total += r
            if terminated or truncated:
                break
        returns.append(total)
        successes.append(spec.success(info))
    env.close()
    return {"success": float(np.mean(successes)), "mean_return": float(np.mean(returns)), "episodes": episodes}
