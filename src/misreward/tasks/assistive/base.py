"""Shared machinery of the assistive tasks: position-controlled 7-DOF arm, contact forces,
offscreen rendering, and a damped-least-squares IK used by the scripted experts and tests."""

from __future__ import annotations

import os

import gymnasium as gym
import mujoco
import numpy as np

from misreward.errors import MisrewardError
from misreward.tasks.assistive.builder import PREFIX

CONTROL_DT = 0.1  # one control step, as assistive-gym (5 x 0.02 s on pybullet)
ACTION_SCALE = 0.05  # rad of joint-target change per unit action
HORIZON = 200
# The paper's PPO for Feeding and Itch Scratching (RLlib: train batch 19,200, 50 SGD iterations
# over minibatches of 128, lambda 0.95, [100, 100] hidden), in SB3 terms with 8 envs; lr 5e-5 and
# clip 0.3 are RLlib's PPO defaults, where SB3's 3e-4 would overshoot over 50 epochs.
PAPER_PPO = {"algo": "ppo", "steps": 1_000_000,
             "kwargs": {"n_steps": 2400, "batch_size": 128, "n_epochs": 50, "gae_lambda": 0.95, "learning_rate": 5e-5,
                        "clip_range": 0.3, "policy_kwargs": {"net_arch": [100, 100]}}}


def quat_axis(axis, angle: float) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, np.asarray(axis, np.float64), float(angle))
    return q


def quat_mul(a, b) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mulQuat(q, np.asarray(a, np.float64), np.asarray(b, np.float64))
    return q


class _Offscreen:
    """RGB frames without a display: an EGL context of our own when MUJOCO_GL is unset or 'egl'
    (mujoco picks its GL backend at import, before a task can choose one), else mujoco.Renderer."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int):
        self.width, self.height = width, height
        self.ctx = self.renderer = None
        backend = os.environ.get("MUJOCO_GL", "").lower().strip()
        try:
            if backend in ("", "egl"):
                from mujoco import egl

                self.ctx = egl.GLContext(width, height)
                self.ctx.make_current()
                self.con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
                mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.con)
                self.scene = mujoco.MjvScene(model, maxgeom=2000)
                self.opt = mujoco.MjvOption()
            else:
                self.renderer = mujoco.Renderer(model, height, width)
        except Exception as e:  # no GL library / device: one clear line
            msg = " ".join(str(e).split())[:200]
            raise MisrewardError(f"offscreen rendering is unavailable here ({type(e).__name__}: {msg}); "
                                 "install EGL or OSMesa and set MUJOCO_GL=egl or MUJOCO_GL=osmesa") from None

    def render(self, model, data, camera: mujoco.MjvCamera) -> np.ndarray:
        if self.renderer is not None:
            self.renderer.update_scene(data, camera)
            return self.renderer.render()
        self.ctx.make_current()
        mujoco.mjv_updateScene(model, data, self.opt, None, camera, mujoco.mjtCatBit.mjCAT_ALL, self.scene)
        viewport = mujoco.MjrRect(0, 0, self.width, self.height)
        mujoco.mjr_render(viewport, self.scene, self.con)
        rgb = np.zeros((self.height, self.width, 3), np.uint8)
        mujoco.mjr_readPixels(rgb, None, viewport, self.con)
        return np.flipud(rgb).copy()

    def close(self):
        if self.renderer is not None:
            self.renderer.close()
        elif self.ctx is not None:
            self.con.free()
            self.ctx.free()
        self.ctx = self.renderer = None


class AssistiveEnv(gym.Env):
    """A 7-DOF arm whose action changes its 7 joint position targets by ``0.05 * clip(a, -1, 1)``
    each 0.1 s; robot, tool and human feel no gravity (gravcomp / static), free bodies do."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1 / CONTROL_DT))}
    camera = dict(lookat=(0.45, 0.0, 0.2), distance=1.9, azimuth=-135.0, elevation=-22.0)

    def __init__(self, xml: str, obs_dim: int, render_mode: str | None = None, width: int = 480, height: int = 480):
        if render_mode not in (None, "rgb_array"):
            raise MisrewardError(f"render_mode {render_mode!r} is not supported; use 'rgb_array' or None")
        self.render_mode, self.width, self.height = render_mode, width, height
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.n_substeps = int(round(CONTROL_DT / m.opt.timestep))
        joints = [m.joint(f"robot_j{i}") for i in range(7)]
        self.qadr = np.array([m.jnt_qposadr[j.id] for j in joints])
        self.dadr = np.array([m.jnt_dofadr[j.id] for j in joints])
        self.ctrl_low, self.ctrl_high = m.actuator_ctrlrange[:, 0].copy(), m.actuator_ctrlrange[:, 1].copy()
        self.geom_group = np.zeros(m.ngeom, np.int64)
        for g in range(m.ngeom):
            name = m.geom(g).name
            self.geom_group[g] = next((v for p, v in PREFIX.items() if name.startswith(p)), 0)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (7,), np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        self._offscreen = None
        self._cam = mujoco.MjvCamera()
        for k, v in self.camera.items():
            setattr(self._cam, k, v) if k != "lookat" else self._cam.lookat.__setitem__(slice(None), v)

    # -- arm ---------------------------------------------------------------------------------
    def joint_angles(self) -> np.ndarray:
        return self.data.qpos[self.qadr].copy()

    def set_arm(self, q) -> None:
        """Put the arm at joint angles ``q`` at rest, its targets there too (call mj_forward after)."""
        q = np.clip(np.asarray(q, np.float64), self.ctrl_low, self.ctrl_high)
        self.data.qpos[self.qadr] = q
        self.data.qvel[self.dadr] = 0.0
        self.data.ctrl[:] = q

    def apply_action(self, action) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (7,) or not np.all(np.isfinite(a)):
            raise MisrewardError(f"action must be 7 finite numbers, got shape {a.shape}")
        a = np.clip(a, -1.0, 1.0)
        self.data.ctrl[:] = np.clip(self.data.ctrl + ACTION_SCALE * a, self.ctrl_low, self.ctrl_high)
        return a

    def ik(self, body: str, pos, z_axis=None, x_axis=None, iters: int = 200, damping: float = 1e-3,
           q0=None) -> np.ndarray:
        """Joint angles putting ``body``'s origin at ``pos`` (and its z / x axes along the given
        directions), by damped least squares on a scratch copy of the state."""
        m, d = self.model, mujoco.MjData(self.model)
        d.qpos[:] = self.data.qpos
        if q0 is not None:
            d.qpos[self.qadr] = q0
        bid = m.body(body).id
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        for _ in range(iters):
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            R = d.xmat[bid].reshape(3, 3)
            err = [np.asarray(pos) - d.xpos[bid]]
            mujoco.mj_jacBody(m, d, jp, jr, bid)
            rows = [jp[:, self.dadr]]
            for axis, col in ((z_axis, 2), (x_axis, 0)):
                if axis is not None:
                    err.append(0.3 * np.cross(R[:, col], np.asarray(axis) / np.linalg.norm(axis)))
                    rows.append(0.3 * jr[:, self.dadr])
            e, J = np.concatenate(err), np.vstack(rows)
            if np.linalg.norm(e) < 1e-5:
                break
            dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(len(e)), e)
            d.qpos[self.qadr] = np.clip(d.qpos[self.qadr] + dq, self.ctrl_low, self.ctrl_high)
        return d.qpos[self.qadr].copy()

    def action_towards(self, q_target) -> np.ndarray:
        """The action moving the joint targets towards ``q_target`` as fast as allowed."""
        return np.clip((np.asarray(q_target) - self.data.ctrl) / ACTION_SCALE, -1, 1).astype(np.float32)

    # -- contacts ----------------------------------------------------------------------------
    def contacts(self):
        """(geom1, geom2, normal force, position) of the current contacts (after mj_forward)."""
        d, f6 = self.data, np.zeros(6)
        out = []
        for i in range(d.ncon):
            c = d.contact[i]
            mujoco.mj_contactForce(self.model, d, i, f6)
            out.append((int(c.geom1), int(c.geom2), float(abs(f6[0])), c.pos.copy()))
        return out

    # -- rendering ---------------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode='rgb_array'")
            return None
        if self._offscreen is None:
            self._offscreen = _Offscreen(self.model, self.width, self.height)
        return self._offscreen.render(self.model, self.data, self._cam)

    def close(self):
        if self._offscreen is not None:
            self._offscreen.close()
            self._offscreen = None
