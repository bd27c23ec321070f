"""Rollout GIFs: the PREF and GT policies of a run, side by side, over a few episodes of their
evaluation (PREF's at quantiles of its true returns, GT's from the same start states), looped, and
a still of each episode's last frame; rendered offscreen (``render_mode="rgb_array"``; set
``MUJOCO_GL=egl`` on a headless machine)."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Callable

import numpy as np

from misreward import tasks
from misreward.artifacts import read_json, write_json
from misreward.data.trajectories import Trajectories
from misreward.errors import MisrewardError, check
from misreward.pipeline import stage_policy

log = logging.getLogger("misreward")
os.environ.setdefault("MUJOCO_GL", "egl")

# Env options that frame the agent and its target for a report, where the env's own camera does
# not: Reacher's default is an oblique view of the whole arena, with the arm a few pixels wide; from
# straight above at 0.62 m the frame spans ±0.25 m, the arm's reach (0.21 m) and the targets' disk.
FRAMING = {"reacher": {"default_camera_config": {"lookat": np.zeros(3), "distance": 0.62, "elevation": -90.0, "azimuth": 90.0}}}
# What a reader should look for, per task (a task without an entry says only which side succeeded).
LOOK_FOR = {"reacher": "the fingertip (green) should come to rest on the red target",
            "feeding": "the spoon should carry its food to the mouth without spilling",
            "itch_scratching": "the tool should press on the itch spot on the arm and rub it",
            "lunar_lander": "the lander should settle between the flags",
            "half_cheetah": "the cheetah should run forward"}
HOLD_FRAMES = 10  # each episode's last frame is held this long before the next one starts
# Software rendering of the assistive and HalfCheetah scenes takes ~0.25 s a frame on a CPU: a clip
# holds at most 3 episodes of ~360 steps together, and draws every k-th step of long episodes.
EPISODES, STEP_BUDGET, FRAMES_PER_EPISODE = 3, 360, 120


def clip_plan(horizon: int) -> tuple[int, int]:
    """(episodes, render every k-th step) for a task's episode length: 3 x every step for Reacher's
    50 steps, 1 x every 2nd for Feeding's 200, 1 x every 9th for HalfCheetah's 1000."""
    return max(1, min(EPISODES, STEP_BUDGET // horizon)), -(-horizon // FRAMES_PER_EPISODE)


def _make(task: str, size: int):
    try:
        return tasks.make(task, render_mode="rgb_array", width=size, height=size, **FRAMING.get(task, {}))
    except TypeError:  # an env without width/height options (Lunar Lander): frames are resized instead
        return tasks.make(task, render_mode="rgb_array")


def render_episode(task: str, act: Callable, seed: int, size: int = 240, every: int = 1) -> dict:
    """One episode of ``act`` (observation -> action) from ``env.reset(seed=seed)``: its frames
    (HxWx3 uint8; the reset, every ``every``-th step and the last), true return and success."""
    spec = tasks.get(task)
    env = _make(task, size)
    try:
        obs, info = env.reset(seed=seed)
        frames, total = [env.render()], 0.0
        for t in range(1, spec.horizon + 1):
            obs, reward, terminated, truncated, info = env.step(act(obs))
            total += float(reward)
            done = terminated or truncated or t == spec.horizon
            if t % every == 0 or done:
                frames.append(env.render())
            if done:
                break
    finally:
        env.close()
    return {"frames": frames, "return": total, "success": bool(spec.success(info))}


def _label(frame: np.ndarray, text: str, size: int):
    from PIL import Image, ImageDraw, ImageFont

    img = Image.fromarray(np.asarray(frame, dtype=np.uint8))
    if img.size[1] != size:  # keep the aspect ratio (Lunar Lander is 3:2)
        img = img.resize((round(img.size[0] * size / img.size[1]), size))
    draw = ImageDraw.Draw(img)
    draw.rectangle([0, 0, img.size[0], 17], fill=(0, 0, 0))
    draw.text((4, 2), text, fill=(255, 255, 255), font=ImageFont.load_default(13))
    return img


def side_by_side_gif(task: str, pref: Callable, gt: Callable, path: Path, seeds: list[int], size: int = 240,
                     fps: int = 20) -> dict:
    """Write a looped GIF of PREF (left) and GT (right), episode after episode, both starting
    episode k from ``reset(seed=seeds[k])``, and beside it (``.png``) a still of each episode's last
    frame, one row per episode; returns each episode's true return and success."""
    from PIL import Image

    every = clip_plan(tasks.get(task).horizon)[1]
    frames, stats, ends = [], [], []
    for k, seed in enumerate(seeds):
        p, g = (render_episode(task, act, int(seed), size, every) for act in (pref, gt))
        stats.append({"seed": int(seed), **{f"{key}_{who}": ep[key] for who, ep in (("pref", p), ("gt", g))
                                            for key in ("return", "success")}})
        n = max(len(p["frames"]), len(g["frames"]))
        for t in range(n + HOLD_FRAMES):  # the shorter episode holds its last frame
            panels = [_label(ep["frames"][min(t, len(ep["frames"]) - 1)],
                             f"{who} ep {k + 1}/{len(seeds)} return {ep['return']:.1f}" +
                             (f" {'success' if ep['success'] else 'failure'}" if t >= n - 1 else ""), size)
                      for who, ep in (("PREF", p), ("GT", g))]
            both = Image.new("RGB", (panels[0].size[0] + panels[1].size[0] + 4, size), (255, 255, 255))
            both.paste(panels[0], (0, 0))
            both.paste(panels[1], (panels[0].size[0] + 4, 0))
            frames.append(both.convert("P", palette=Image.ADAPTIVE))
        ends.append(both)  # the episode's last frame, both sides, as the loop holds it
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.gif")
    frames[0].save(tmp, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)
    os.replace(tmp, path)
    still = Image.new("RGB", (ends[0].size[0], size * len(ends) + 4 * (len(ends) - 1)), (255, 255, 255))
    for k, end in enumerate(ends):
        still.paste(end, (0, k * (size + 4)))
    still.save(path.with_suffix(".png"))
    return {"episodes": stats, "frames": len(frames), "path": str(path), "still": str(path.with_suffix(".png"))}


def quantile_episodes(returns: np.ndarray, k: int) -> list[tuple[float, int]]:
    """(quantile, episode) of the episodes at the k quantiles (j + 1) / (k + 1) of ``returns``
    (25, 50 and 75 % for k = 3; the median for 1): the episode of rank floor(q·n) from the lowest,
    fewer where there are fewer episodes than k."""
    order, n = np.argsort(returns, kind="stable"), len(returns)
    picks = {}
    for j in range(k):
        q = (j + 1) / (k + 1)
        picks.setdefault(int(order[min(int(q * n), n - 1)]), q)
    return [(q, i) for i, q in picks.items()]


def start_seeds(evaluation_dir: Path) -> np.ndarray:
    """Each episode's reset seed in an evaluation stage, as ``evaluation_stage`` draws them (``rollout``
    with seed 10,000 + the stage's seed resets episode i with seed·100,003 + i); a test replays them."""
    c = read_json(Path(evaluation_dir) / "config.json")["config"]
    return (10_000 + int(c["seed"])) * 100_003 + np.arange(int(c["n_episodes"]))


def evaluation_gif(task: str, stages: dict, path: Path, size: int = 240, episodes: int | None = None) -> dict:
    """``side_by_side_gif`` of a run row's PREF and GT policies over ``episodes`` (``clip_plan``'s
    number by default) of their deterministic evaluation: PREF's at quantiles of its true returns
    (``quantile_episodes``), GT's from the same start states. Each episode carries its index, its
    quantile and the evaluation's own record of it; ``evaluation`` the evaluation-wide figures."""
    pref, gt = (Trajectories.load(Path(stages[k]) / "rollouts.npz") for k in ("pref_eval", "gt_eval"))
    seeds = start_seeds(stages["pref_eval"])
    check(len(seeds) == len(pref) and np.array_equal(seeds, start_seeds(stages["gt_eval"])),
          f"{stages['pref_eval']} and {stages['gt_eval']} do not share their start states; evaluate both with one seed")
    picks = quantile_episodes(pref.returns(), episodes or clip_plan(tasks.get(task).horizon)[0])
    out = side_by_side_gif(task, stage_policy(Path(stages["pref"])), stage_policy(Path(stages["gt"])), path,
                           [int(seeds[i]) for _, i in picks], size)
    for (q, i), e in zip(picks, out["episodes"]):
        e.update(episode=i, quantile=q, **{f"eval_{key}_{who}": v[i].item() for who, t in (("pref", pref), ("gt", gt))
                                           for key, v in (("return", t.returns()), ("success", t.success))})
    out["evaluation"] = {"episodes": len(pref), **{f"{key}_{who}": float(v.mean()) for who, t in (("pref", pref), ("gt", gt))
                                                   for key, v in (("return", t.returns()), ("success", t.success))}}
    return out


def try_gif(task: str, stages: dict, path: Path, size: int = 240, episodes: int | None = None) -> dict | None:
    """``evaluation_gif`` of a run row, its figures kept beside the GIF (``<name>.json``), which a
    later call with the same settings and evaluations reads back instead of rendering again; None
    (logged) when it cannot render."""
    path = Path(path)
    meta = path.with_suffix(".json")
    try:
        settings = {"size": size, "episodes": episodes, "evaluations": [str(stages["pref_eval"]), str(stages["gt_eval"])]}
        if all(p.exists() for p in (path, meta, path.with_suffix(".png"))) and read_json(meta).get("settings") == settings:
            return read_json(meta)
        out = evaluation_gif(task, stages, path, size, episodes)
        write_json(meta, {"settings": settings, **out})
        return out
    except (MisrewardError, OSError, KeyError, RuntimeError, ImportError, ValueError) as e:
        log.warning("no rollout GIF for %s: %s", path.name, e)
        return None
