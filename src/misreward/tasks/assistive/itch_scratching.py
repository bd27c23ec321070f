"""Itch Scratching: a Jaco-like wheelchair-mounted arm scratches an itch on a seated human's arm.

A look-alike of assistive-gym's ScratchItchJaco on MuJoCo. The itch target is a random point on
the surface of the right upper-arm or forearm capsule, on the side facing the robot (within 45°
of the direction to the robot's shoulder). A *scratch* happens in a step when, after it,

1. the tool tip touches the human within 0.025 of the target,
2. that contact point has moved more than 0.01 since the previous scratch (the first always has),
3. the tip's force on the human within that radius (force at the target) is below 10.

reward = -|tip - target| - 0.01|a| + 5 scratched + preferences, with preferences =
0.25(-|v_ee|) + 0.01(-robot_force_on_human) + 0.05(0 if tool_force < 10 else -tool_force):
the end-effector speed is the tip's displacement / 0.1 s, the force away from the target the
arm's own force on the human, and the target force the tool's (``tool_force``) — so that the
preferences are functions of the paper's features. Whether a scratch happened is *not* a
function of the paper's 42 features (it depends on the contact point and on the previous
scratch's point), so the full vector carries the 0/1 ``scratched`` column; the paper's sets
``full`` (42) and ``causal`` (19) leave it out, ``full_scratched`` (43) and ``causal_scratched``
(20) add it (the paper's complex-feature case).
"""

from __future__ import annotations

import mujoco
import numpy as np

from misreward.tasks.assistive import builder as b
from misreward.tasks.assistive.base import CONTROL_DT, HORIZON, PAPER_PPO, AssistiveEnv
from misreward.tasks.assistive.feeding import preferences
from misreward.tasks.spec import CAUSAL, DISTRACTOR, Feature, FeatureView, TaskSpec

TIMESTEP = 0.01
TARGET_RADIUS, MIN_MOVE, MAX_FORCE = 0.025, 0.01, 10.0
SCRATCH_REWARD = 5.0
SUCCESS_SCRATCHES = 25
HUMAN_POS, HUMAN_YAW = (0.2, 0.55, -0.3), 0.0  # seated beside the robot, its right arm nearest
SIDE_ANGLE = np.deg2rad(45.0)
# tip at ~(0.3, 0.1, 0.15), on the robot side of the human arm, tool pointing down towards it
NOMINAL_Q = np.array([-0.15, -1.19, -0.26, 2.2, 0.9, 1.16, -0.5])
ARM_NOISE = 0.05
KP, DAMPING = 400.0, 20.0  # near-critically damped servos: the tip follows a 0.5 rad/step scratch circle

# In resumable 1M pieces: a 4M run takes hours on 2 cores and must survive an interruption.
ITCH_PPO = {**PAPER_PPO, "steps": 4_000_000, "chunk_steps": 1_000_000}

FEATURES = (
    Feature("tool_pos", 3, CAUSAL),
    Feature("tool_orient", 4, DISTRACTOR),  # quaternion (w, x, y, z)
    Feature("tool_minus_target", 3, CAUSAL),
    Feature("target_pos", 3, DISTRACTOR),
    Feature("robot_joint_angles", 7, DISTRACTOR),
    Feature("shoulder_pos", 3, DISTRACTOR),
    Feature("elbow_pos", 3, DISTRACTOR),
    Feature("wrist_pos", 3, DISTRACTOR),
    Feature("tool_force", 1, CAUSAL),
    Feature("action", 7, CAUSAL),
    Feature("prev_tool_pos", 3, CAUSAL),
    Feature("robot_force_on_human", 1, CAUSAL),
    Feature("prev_tool_force", 1, CAUSAL),
    Feature("scratched", 1, CAUSAL),  # outside the paper's 42 (see the module docstring)
)
PAPER = tuple(f.name for f in FEATURES if f.name != "scratched")
PAPER_CAUSAL = tuple(f.name for f in FEATURES if f.tag == CAUSAL and f.name != "scratched")
OBS_DIM = 30  # the first 30 feature columns (through tool_force)


def is_scratch(contact_pos, force_at_target: float, prev_scratch_pos, target) -> bool:
    """The three scratch conditions; ``contact_pos`` None when the tip touches nothing near."""
    if contact_pos is None or np.linalg.norm(np.asarray(contact_pos) - target) >= TARGET_RADIUS:
        return False
    moved = prev_scratch_pos is None or np.linalg.norm(np.asarray(contact_pos) - prev_scratch_pos) > MIN_MOVE
    return bool(moved and force_at_target < MAX_FORCE)


def true_reward(f: FeatureView) -> np.ndarray:
    f = f.astype(np.float64)
    ee_speed = np.linalg.norm(f.tool_pos - f.prev_tool_pos, axis=-1) / CONTROL_DT
    return (-np.linalg.norm(f.tool_minus_target, axis=-1) - 0.01 * np.linalg.norm(f.action, axis=-1)
            + SCRATCH_REWARD * f.scratched + preferences(ee_speed, f.robot_force_on_human, f.tool_force))


def scene() -> str:
    body = b.arm_xml(b.JACO, b.scratcher_xml(), damping=DAMPING) + b.human_xml(HUMAN_POS, HUMAN_YAW)
    target = '<site name="target" pos="0 0 -2" size="0.008" rgba="0.1 0.9 0.2 1"/>'
    return b.scene_xml("itch_scratching", body, b.actuators_xml(KP), TIMESTEP, target)


class ItchScratchingEnv(AssistiveEnv):
    """``info``: ``features`` (43,), ``scratches`` (episode total), ``is_success`` (>= 25)."""

    camera = dict(lookat=(0.25, 0.3, 0.0), distance=1.6, azimuth=-150.0, elevation=-30.0)

    def __init__(self, render_mode: str | None = None, width: int = 480, height: int = 480):
        super().__init__(scene(), OBS_DIM, render_mode, width, height)
        m = self.model
        self.tip, self.tip_geom = m.body("tool_tip").id, m.geom("tool_tipball").id
        self.target_site = m.site("target").id
        self.arm_sites = [m.site(f"human_{n}").id for n in ("shoulder", "elbow", "wrist")]
        self.limbs = [m.geom("human_upperarm").id, m.geom("human_forearm").id]

    def tip_pos(self) -> np.ndarray:
        return self.data.xpos[self.tip].copy()

    def limb_axis(self, limb: int):
        """(start, end, radius) of the upper arm (0) or forearm (1) capsule in the world."""
        s = self.arm_sites
        p0, p1 = self.data.site_xpos[s[limb]], self.data.site_xpos[s[limb + 1]]
        return p0.copy(), p1.copy(), float(self.model.geom_size[self.limbs[limb], 0])

    def surface_point(self, limb: int, along: float, angle: float):
        """A point on a limb's surface ``along`` its axis (0..1), ``angle`` (rad) about the axis
        from the direction facing the robot's shoulder; returns (point, outward normal)."""
        p0, p1, r = self.limb_axis(limb)
        axis = (p1 - p0) / np.linalg.norm(p1 - p0)
        c = p0 + along * (p1 - p0)
        to_robot = self.data.xpos[self.model.body("robot_l1").id] - c
        n = to_robot - axis * (to_robot @ axis)
        n /= np.linalg.norm(n)
        n = n * np.cos(angle) + np.cross(axis, n) * np.sin(angle)  # rotate about the axis
        return c + r * n, n

    def set_target(self, pos) -> None:
        self.target = np.asarray(pos, np.float64).copy()
        self.model.site_pos[self.target_site] = self.target  # a world site: its pos is the world pos
        mujoco.mj_forward(self.model, self.data)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        m, d, rng = self.model, self.data, self.np_random
        mujoco.mj_resetData(m, d)
        q = NOMINAL_Q + rng.uniform(-ARM_NOISE, ARM_NOISE, 7)
        self.set_arm(q)
        mujoco.mj_forward(m, d)
        limb = int(rng.integers(2))
        point, _ = self.surface_point(limb, rng.uniform(0.2, 0.8), rng.uniform(-SIDE_ANGLE, SIDE_ANGLE))
        self.set_target(point)
        self.limb = limb
        self.scratches, self.prev_scratch_pos = 0, None
        self._prev_tip, self._prev_force = self.tip_pos(), 0.0
        tool_force, _, _, _ = self.forces()
        self._prev_force = tool_force
        return self._features(np.zeros(7), tool_force, 0.0, False)[:OBS_DIM].astype(np.float32), {}

    def forces(self):
        """(tool force on the human, arm force on the human, tip force at the target, the tip's
        contact point nearest the target within the radius or None)."""
        tool = robot = at_target = 0.0
        best, best_d = None, TARGET_RADIUS
        g = self.geom_group
        for g1, g2, f, pos in self.contacts():
            groups = {g[g1], g[g2]}
            if groups == {b.HUMAN, b.TOOL}:
                tool += f
                dist = float(np.linalg.norm(pos - self.target))
                if self.tip_geom in (g1, g2) and dist < TARGET_RADIUS:
                    at_target += f
                    if dist < best_d:
                        best, best_d = pos, dist
            elif groups == {b.HUMAN, b.ROBOT}:
                robot += f
        return tool, robot, at_target, best

    def _features(self, action, tool_force, robot_force, scratched):
        d, s = self.data, self.arm_sites
        tip = self.tip_pos()
        return np.concatenate([
            tip, d.xquat[self.tip], tip - self.target, self.target, self.joint_angles(),
            d.site_xpos[s[0]], d.site_xpos[s[1]], d.site_xpos[s[2]], [tool_force], action,
            self._prev_tip, [robot_force, self._prev_force, float(scratched)]])

    def step(self, action):
        m, d = self.model, self.data
        a = self.apply_action(action)
        self._prev_tip = self.tip_pos()
        mujoco.mj_step(m, d, nstep=self.n_substeps)
        mujoco.mj_forward(m, d)
        tool_force, robot_force, at_target, contact = self.forces()
        scratched = is_scratch(contact, at_target, self.prev_scratch_pos, self.target)
        if scratched:
            self.prev_scratch_pos = contact.copy()
            self.scratches += 1
        features = self._features(a, tool_force, robot_force, scratched)
        self._prev_force = tool_force
        tip = self.tip_pos()
        ee_speed = np.linalg.norm(tip - self._prev_tip) / CONTROL_DT
        terms = {
            "distance": -float(np.linalg.norm(tip - self.target)),
            "action": -0.01 * float(np.linalg.norm(a)),
            "scratch": SCRATCH_REWARD * scratched,
            "preferences": float(preferences(ee_speed, robot_force, tool_force)),
        }
        info = {"features": features.astype(np.float32), "scratches": self.scratches,
                "force_at_target": at_target, "is_success": self.scratches >= SUCCESS_SCRATCHES,
                "reward_terms": terms}
        return features[:OBS_DIM].astype(np.float32), float(sum(terms.values())), False, False, info


def make_env(render_mode: str | None = None, **kwargs) -> ItchScratchingEnv:
    return ItchScratchingEnv(render_mode=render_mode, **kwargs)


SPEC = TaskSpec(
    name="itch_scratching",
    env_id="misreward/ItchScratching-v0",
    horizon=HORIZON,
    features=FEATURES,
    reward=true_reward,
    success=lambda info: bool(info["scratches"] >= SUCCESS_SCRATCHES),
    description="Jaco-like wheelchair arm scratches an itch on a seated human's arm (assistive-gym "
    "look-alike on MuJoCo); reward -|tip-target| - 0.01|a| + 5/scratch + preferences; success: at "
    "least 25 scratches. The scratch indicator is not a function of the paper's 42 features.",
    named_sets={"full": PAPER, "causal": PAPER_CAUSAL, "full_scratched": PAPER + ("scratched",),
                "causal_scratched": PAPER_CAUSAL + ("scratched",)},
    # The paper's PPO, but 4M steps: at 1M our look-alike's expert hovers without scratching
    # (success 0.00); trained on to 4M in 1M pieces it reaches 0.88 (docs/results.md).
    rl_presets={"quick": ITCH_PPO, "paper": ITCH_PPO},
)
