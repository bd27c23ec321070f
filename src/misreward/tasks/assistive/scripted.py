"""Scripted experts from privileged state (IK on the simulator), as feasibility checks: they show
the tasks can be solved within the action limits; they are not the pipeline's RL experts."""

from __future__ import annotations

import numpy as np

from misreward.tasks.assistive.base import AssistiveEnv


class Feeder:
    """Hold the spoon level 0.08 in front of the mouth for 30 steps, then put it at the mouth."""

    def __call__(self, env: AssistiveEnv, t: int) -> np.ndarray:
        goal = env.mouth + (np.array([-0.08, 0, -0.01]) if t < 30 else np.array([0, 0, -0.01]))
        return env.action_towards(env.ik("tool_spoon", goal, z_axis=[0, 0, 1], iters=30, q0=env.data.ctrl.copy()))


class Scratcher:
    """Approach to 0.03 above the target along its surface normal (at most 0.04 a step), then
    circle it (radius 0.015, 0.5 rad a step) adjusting the press until the tool force is 1..6."""

    def __init__(self):
        self.depth, self.arrived = 0.0, False

    def __call__(self, env, t: int) -> np.ndarray:
        p0, p1, _ = env.limb_axis(env.limb)
        axis = (p1 - p0) / np.linalg.norm(p1 - p0)
        n = env.target - (p0 + ((env.target - p0) @ axis) * axis)
        n /= np.linalg.norm(n)
        hover, tip = env.target + 0.03 * n, env.tip_pos()
        if not self.arrived and np.linalg.norm(tip - hover) > 0.01:
            goal = tip + (hover - tip) * min(1, 0.04 / np.linalg.norm(hover - tip))
        else:
            self.arrived = True
            force = env.forces()[0]  # the tool's force on the human now (the tool_force feature)
            self.depth = np.clip(self.depth + (0.002 if force < 1 else -0.002 if force > 6 else 0), -0.01, 0.02)
            circle = np.cos(0.5 * t) * axis + np.sin(0.5 * t) * np.cross(n, axis)
            goal = env.target + 0.015 * circle + n * (0.01 - self.depth)
        return env.action_towards(env.ik("tool_tip", goal, x_axis=-n, iters=50, q0=env.joint_angles()))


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
