"""Feeding: a Sawyer-like arm brings 8 food spheres in a spoon to a seated human's mouth.

A look-alike of assistive-gym's FeedingSawyer on MuJoCo. Per step (0.1 s):

- a sphere within 0.03 of the mouth (checked every physics substep) scores +20, counts in
  ``foods_in_mouth`` (the number entering *this step*) and is removed;
- a sphere more than 0.1 from the spoon's bowl centre is spilled: -5, ``foods_on_floor`` (this
  step), removed;
- an active sphere touching the human: -1 once (``foods_hit_human``, this step), then inactive.
  The issue lists this -1 both as a food rule and as the preference term; it is applied once.
  Unlike assistive-gym, an inactive sphere reaching the mouth still scores +20 (the issue's rule),
  so the food reward is a function of the counts.

reward = -|spoon - mouth| - 0.01|a| + 20 in_mouth - 5 on_floor + preferences, with preferences =
0.25(-|v_ee|) + 0.01(-robot_force_on_human) + 0.05(0 if spoon_force < 10 else -spoon_force)
+ 1.0(-foods_hit_human) + 1.0(-sum_food_mouth_velocities). The end-effector speed is the spoon's
displacement over the step / 0.1 s (spoon_pos, prev_spoon_pos), the force away from the target
is the arm's own force on the human (assistive-gym passes the arm force minus the spoon force,
which would *reward* spoon force), and the target force is the spoon's. Hence
``true_reward(features)`` is exact.

Gravity: the world has gravity; arm and spoon bodies compensate it (MuJoCo gravcomp), the human
is static (welded to the world), the food spheres fall. Timestep 10 ms (10 substeps a step): the
5 mm, 1 g spheres rest in a still spoon without drift (< 1 mm/s after 20 s) and a scripted feeder
delivers all 8; 5 ms behaved the same at 1.5x the cost.
"""

from __future__ import annotations

import mujoco
import numpy as np

from misreward.tasks.assistive import builder as b
from misreward.tasks.assistive.base import CONTROL_DT, HORIZON, PAPER_PPO, AssistiveEnv, quat_axis, quat_mul
from misreward.tasks.spec import CAUSAL, DISTRACTOR, Feature, FeatureView, TaskSpec

TIMESTEP = 0.01
N_FOOD, FOOD_RADIUS, FOOD_MASS = 8, 0.005, 0.001
MOUTH_RADIUS, SPILL_DISTANCE = 0.03, 0.1
SUCCESS_FOODS = 6  # of 8
HEAD_RANGE = np.deg2rad(30.0)  # head yaw and pitch, uniform within +-30 deg per episode
HUMAN_POS, HUMAN_YAW = (0.85, 0.0, -0.3), np.pi  # seated facing the robot (-x)
# elbow-up pose with the spoon level (pitches j1 + j3 + j5 = 0) about 0.25 below-behind the mouth
NOMINAL_Q = np.array([0.0, -1.2, 0.0, 2.35, 0.0, -1.15, 0.0])
ARM_NOISE = 0.05  # rad on yaw, shoulder and elbow; the wrist keeps the spoon level
W = dict(distance=1.0, action=0.01, velocity=0.25, force_nontarget=0.01, high_forces=0.05,
         food_hit=1.0, food_velocities=1.0)

FEATURES = (
    Feature("spoon_pos", 3, DISTRACTOR),
    Feature("spoon_orient", 4, DISTRACTOR),  # quaternion (w, x, y, z), MuJoCo's order
    Feature("spoon_minus_mouth", 3, CAUSAL),
    Feature("robot_joint_angles", 7, DISTRACTOR),
    Feature("head_pos", 3, DISTRACTOR),
    Feature("head_orient", 4, DISTRACTOR),
    Feature("spoon_force_on_human", 1, CAUSAL),
    Feature("action", 7, CAUSAL),
    Feature("foods_in_mouth", 1, CAUSAL),
    Feature("foods_on_floor", 1, CAUSAL),
    Feature("foods_hit_human", 1, CAUSAL),
    Feature("sum_food_mouth_velocities", 1, CAUSAL),
    Feature("prev_spoon_pos", 3, CAUSAL),
    Feature("robot_force_on_human", 1, CAUSAL),
)
FOOD_FEATURES = ("foods_in_mouth", "foods_on_floor", "foods_hit_human", "sum_food_mouth_velocities")
OBS_DIM = 25  # assistive-gym's robot observation: the first 25 feature columns


def preferences(ee_speed, robot_force, target_force, food_hit=0.0, food_velocities=0.0):
    """assistive-gym's human_preferences with the issue's weights (all arguments arrays or floats)."""
    high = np.where(np.asarray(target_force) < 10, 0.0, -np.asarray(target_force))
    return (W["velocity"] * -np.asarray(ee_speed) + W["force_nontarget"] * -np.asarray(robot_force)
            + W["high_forces"] * high + W["food_hit"] * -np.asarray(food_hit)
            + W["food_velocities"] * -np.asarray(food_velocities))


def true_reward(f: FeatureView) -> np.ndarray:
    f = f.astype(np.float64)
    ee_speed = np.linalg.norm(f.spoon_pos - f.prev_spoon_pos, axis=-1) / CONTROL_DT
    food = 20.0 * f.foods_in_mouth - 5.0 * f.foods_on_floor
    return (-W["distance"] * np.linalg.norm(f.spoon_minus_mouth, axis=-1)
            - W["action"] * np.linalg.norm(f.action, axis=-1) + food
            + preferences(ee_speed, f.robot_force_on_human, f.spoon_force_on_human, f.foods_hit_human,
                          f.sum_food_mouth_velocities))


def scene() -> str:
    foods = "\n".join(
        f'<body name="food_{i}" pos="0 {-1 - 0.05 * i} -0.7"><freejoint/>'
        f'<geom name="food_{i}" type="sphere" size="{FOOD_RADIUS}" mass="{FOOD_MASS}" '
        f'{b.col(b.FOOD)} rgba="0.95 0.8 0.1 1"/></body>' for i in range(N_FOOD))
    body = b.arm_xml(b.SAWYER, b.spoon_xml()) + b.human_xml(HUMAN_POS, HUMAN_YAW)
    return b.scene_xml("feeding", body, b.actuators_xml(), TIMESTEP, foods)


class FeedingEnv(AssistiveEnv):
    """``info``: ``features`` (40,), ``foods_eaten`` / ``foods_spilled`` (episode totals),
    ``is_success`` (at least 6 eaten so far) and the reward terms."""

    camera = dict(lookat=(0.6, 0.0, 0.3), distance=1.1, azimuth=60.0, elevation=-15.0)

    def __init__(self, render_mode: str | None = None, width: int = 480, height: int = 480):
        super().__init__(scene(), OBS_DIM, render_mode, width, height)
        m = self.model
        self.food_body = np.array([m.body(f"food_{i}").id for i in range(N_FOOD)])
        self.food_geom = np.array([m.geom(f"food_{i}").id for i in range(N_FOOD)])
        self.food_qadr = np.array([m.jnt_qposadr[m.body_jntadr[bid]] for bid in self.food_body])
        self.food_dadr = np.array([m.jnt_dofadr[m.body_jntadr[bid]] for bid in self.food_body])
        self.food_qidx = self.food_qadr[:, None] + np.arange(3)  # one fancy index for all positions
        self.geom_food = {int(g): i for i, g in enumerate(self.food_geom)}
        self._food_contype = m.geom_contype[self.food_geom].copy()
        self._food_conaff = m.geom_conaffinity[self.food_geom].copy()
        self.spoon, self.head = m.body("tool_spoon").id, m.body("human_head").id
        self.mouth_site = m.site("mouth").id
        self._head_quat0 = m.body_quat[self.head].copy()
        self.alive = np.zeros(N_FOOD, bool)
        self.active = np.zeros(N_FOOD, bool)

    # -- state -------------------------------------------------------------------------------
    def food_pos(self) -> np.ndarray:
        return self.data.qpos[self.food_qidx]

    def place_food(self, i: int, pos, vel=(0.0, 0.0, 0.0)) -> None:
        """Put food sphere ``i`` at ``pos`` (alive and active); for hand-made states and tests."""
        a, v = self.food_qadr[i], self.food_dadr[i]
        self.data.qpos[a:a + 7] = [*pos, 1, 0, 0, 0]
        self.data.qvel[v:v + 6] = [*vel, 0, 0, 0]
        self.model.geom_contype[self.food_geom[i]] = self._food_contype[i]
        self.model.geom_conaffinity[self.food_geom[i]] = self._food_conaff[i]
        self.model.body_gravcomp[self.food_body[i]] = 0.0
        self.alive[i] = self.active[i] = True

    def remove_food(self, i: int) -> None:
        # parked out of the scene, without contacts or gravity, for the rest of the episode
        a, v = self.food_qadr[i], self.food_dadr[i]
        self.data.qpos[a:a + 7] = [0, -1 - 0.05 * i, -0.7, 1, 0, 0, 0]
        self.data.qvel[v:v + 6] = 0
        self.model.geom_contype[self.food_geom[i]] = 0
        self.model.geom_conaffinity[self.food_geom[i]] = 0
        self.model.body_gravcomp[self.food_body[i]] = 1.0
        self.alive[i] = self.active[i] = False

    def mouth_pos(self) -> np.ndarray:
        return self.data.site_xpos[self.mouth_site].copy()

    def spoon_pos(self) -> np.ndarray:
        return self.data.xpos[self.spoon].copy()

    def _bowl_grid(self) -> np.ndarray:
        x = np.array([-0.018, -0.006, 0.006, 0.018])
        local = np.array([[xi, yi, FOOD_RADIUS + 0.0005] for xi in x for yi in (-0.0065, 0.0065)])
        R = self.data.xmat[self.spoon].reshape(3, 3)
        return self.spoon_pos() + local @ R.T

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        m, d, rng = self.model, self.data, self.np_random
        mujoco.mj_resetData(m, d)
        yaw, pitch = rng.uniform(-HEAD_RANGE, HEAD_RANGE, 2)
        m.body_quat[self.head] = quat_mul(self._head_quat0, quat_mul(quat_axis([0, 0, 1], yaw), quat_axis([0, 1, 0], pitch)))
        q = NOMINAL_Q.copy()
        q[[0, 1, 3]] += rng.uniform(-ARM_NOISE, ARM_NOISE, 3)
        q[5] = -(q[1] + q[3])  # spoon level
        self.set_arm(q)
        mujoco.mj_forward(m, d)
        for i, p in enumerate(self._bowl_grid()):
            self.place_food(i, p)
        mujoco.mj_step(m, d, nstep=self.n_substeps)  # let the food settle in the spoon
        self.data.qvel[self.dadr] = 0.0
        mujoco.mj_forward(m, d)
        self.mouth = self.mouth_pos()
        self.eaten = self.spilled = 0
        self._prev_spoon = self.spoon_pos()
        return self._features_obs(np.zeros(7), 0, 0, 0, 0.0, *self._forces())[1], {}

    def _forces(self) -> tuple[float, float]:
        """(spoon force on the human, robot arm force on the human), summed normal forces."""
        spoon = robot = 0.0
        g = self.geom_group
        for g1, g2, f, _ in self.contacts():
            groups = {g[g1], g[g2]}
            if groups == {b.HUMAN, b.TOOL}:
                spoon += f
            elif groups == {b.HUMAN, b.ROBOT}:
                robot += f
        return spoon, robot

    def _features_obs(self, action, in_mouth, on_floor, hit, mouth_vel, spoon_force, robot_force):
        d = self.data
        spoon = self.spoon_pos()
        f = np.concatenate([
            spoon, d.xquat[self.spoon], spoon - self.mouth, self.joint_angles(), d.xpos[self.head],
            d.xquat[self.head], [spoon_force], action, [in_mouth, on_floor, hit, mouth_vel],
            self._prev_spoon, [robot_force]])
        return f, f[:OBS_DIM].astype(np.float32)

    # -- step --------------------------------------------------------------------------------
    def step(self, action):
        m, d = self.model, self.data
        a = self.apply_action(action)
        self._prev_spoon = self.spoon_pos()
        in_mouth, mouth_vel = 0, 0.0
        for _ in range(self.n_substeps):
            mujoco.mj_step(m, d)
            if self.alive.any():
                gap = self.food_pos() - self.mouth
                near = self.alive & (np.einsum("ij,ij->i", gap, gap) < MOUTH_RADIUS**2)
                for i in np.flatnonzero(near) if near.any() else ():
                    mouth_vel += float(np.linalg.norm(d.qvel[self.food_dadr[i]:self.food_dadr[i] + 3]))
                    in_mouth += 1
                    self.remove_food(i)
        mujoco.mj_forward(m, d)
        spoon = self.spoon_pos()
        far = self.alive & (np.linalg.norm(self.food_pos() - spoon, axis=1) > SPILL_DISTANCE)
        for i in np.flatnonzero(far):
            self.remove_food(i)
        on_floor = int(far.sum())
        hit = 0
        for g1, g2, _, _ in self.contacts():
            for food_g, other in ((g1, g2), (g2, g1)):
                i = self.geom_food.get(food_g)
                if i is not None and self.active[i] and self.geom_group[other] == b.HUMAN:
                    self.active[i] = False
                    hit += 1
        if far.any():
            mujoco.mj_forward(m, d)
        spoon_force, robot_force = self._forces()
        self.eaten += in_mouth
        self.spilled += on_floor
        features, obs = self._features_obs(a, in_mouth, on_floor, hit, mouth_vel, spoon_force, robot_force)
        ee_speed = np.linalg.norm(spoon - self._prev_spoon) / CONTROL_DT
        terms = {
            "distance": -W["distance"] * float(np.linalg.norm(spoon - self.mouth)),
            "action": -W["action"] * float(np.linalg.norm(a)),
            "food": 20.0 * in_mouth - 5.0 * on_floor,
            "preferences": float(preferences(ee_speed, robot_force, spoon_force, hit, mouth_vel)),
        }
        reward = float(sum(terms.values()))
        info = {"features": features.astype(np.float32), "foods_eaten": self.eaten, "foods_spilled": self.spilled,
                "is_success": self.eaten >= SUCCESS_FOODS, "reward_terms": terms}
        return obs, reward, False, False, info


def make_env(render_mode: str | None = None, **kwargs) -> FeedingEnv:
    return FeedingEnv(render_mode=render_mode, **kwargs)


SPEC = TaskSpec(
    name="feeding",
    env_id="misreward/Feeding-v0",
    horizon=HORIZON,
    features=FEATURES,
    reward=true_reward,
    success=lambda info: bool(info["foods_eaten"] >= SUCCESS_FOODS),
    description="Sawyer-like arm feeds 8 food spheres from a spoon to a seated human (assistive-gym "
    "look-alike on MuJoCo); reward -|spoon-mouth| - 0.01|a| + 20/food eaten - 5/spilled + "
    "preferences; success: at least 6 of 8 eaten.",
    named_sets={"partial": tuple(f.name for f in FEATURES if f.tag == CAUSAL and f.name not in FOOD_FEATURES)},
    rl_presets={"quick": PAPER_PPO, "paper": PAPER_PPO},
)
