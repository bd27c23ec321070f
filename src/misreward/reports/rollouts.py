"""Rollout GIFs: the PREF and GT policies of a run, side by side, on the same episode (same reset
seed), rendered offscreen (``render_mode="rgb_array"``; set ``MUJOCO_GL=egl`` on a headless machine)."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from misreward import tasks
from misreward.artifacts import read_json
from misreward.errors import MisrewardError
from misreward.policy.algorithms import load_policy

log = logging.getLogger("misreward")
os.environ.setdefault("MUJOCO_GL", "egl")


def _make(task: str, size: int):
    try:
        return tasks.make(task, render_mode="rgb_array", width=size, height=size)
    except TypeError:  # an env without width/height options: resize the frames instead
        return tasks.make(task, render_mode="rgb_array")


def render_episode(task: str, policy_dir: Path, seed: int, size: int = 200, max_steps: int | None = None):
    """Frames (list of HxWx3 uint8) and the true return of one deterministic episode."""
    policy_dir = Path(policy_dir)
    algo = read_json(policy_dir / "config.json")["config"]["rl"]["algo"]
    model = load_policy(policy_dir / "policy.zip", algo)
    env = _make(task, size)
    try:
        obs, _ = env.reset(seed=seed)
        frames, total = [env.render()], 0.0
        for _ in range(max_steps or tasks.get(task).horizon):
            obs, reward, terminated, truncated, _ = env.step(model.predict(obs, deterministic=True)[0])
            total += float(reward)
            frames.append(env.render())
            if terminated or truncated:
                break
    finally:
        env.close()
    return frames, total


def _label(frame: np.ndarray, text: str, size: int):
    from PIL import Image, ImageDraw

    img = Image.fromarray(np.asarray(frame, dtype=np.uint8))
    if img.size != (size, size):
        img = img.resize((size, size))
    draw = ImageDraw.Draw(img)
    draw.rectangle([0, 0, size, 16], fill=(0, 0, 0))
    draw.text((4, 2), text, fill=(255, 255, 255))
    return img


def side_by_side_gif(task: str, pref_dir: Path, gt_dir: Path, path: Path, seed: int = 0, size: int = 200,
                     fps: int = 20) -> dict:
    """Write a GIF of PREF (left) and GT (right) on the same episode; returns their true returns."""
    from PIL import Image

    (pf, pr), (gf, gr) = (render_episode(task, d, seed, size) for d in (pref_dir, gt_dir))
    n = max(len(pf), len(gf))
    frames = []
    for t in range(n):  # the shorter episode holds its last frame
        a = _label(pf[min(t, len(pf) - 1)], f"PREF  return {pr:.1f}", size)
        b = _label(gf[min(t, len(gf) - 1)], f"GT  return {gr:.1f}", size)
        both = Image.new("RGB", (2 * size + 4, size), (255, 255, 255))
        both.paste(a, (0, 0))
        both.paste(b, (size + 4, 0))
        frames.append(both.convert("P", palette=Image.ADAPTIVE))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.gif")
    frames[0].save(tmp, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)
    os.replace(tmp, path)
    return {"pref_return": pr, "gt_return": gr, "frames": n, "path": str(path)}


def try_gif(task: str, stages: dict, path: Path, seed: int = 0, size: int = 200) -> dict | None:
    """``side_by_side_gif`` from a run row's ``stages``; None (logged) when it cannot render."""
    try:
        return side_by_side_gif(task, Path(stages["pref"]), Path(stages["gt"]), path, seed, size)
    except (MisrewardError, OSError, KeyError, RuntimeError, ImportError, ValueError) as e:
        log.warning("no rollout GIF for %s: %s", path.name, e)
        return None
