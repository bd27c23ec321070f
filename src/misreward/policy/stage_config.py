"""A policy stage's config (its directory name is its hash), here rather than in ``pipeline.config``
so that ``policy.population`` can name stages without importing the pipeline that groups them."""

from __future__ import annotations

from misreward.policy.algorithms import RLConfig


def policy_config(task: str, rl: RLConfig, seed: int, reward: str | None = None, checkpoints: int = 0,
                  kl_penalty: float = 0.0, discriminator: str | None = None) -> dict:
    """A policy stage's config; ``reward`` and ``discriminator`` are stage names (directory names)."""
    config = {"task": task, "rl": rl.resolved(), "seed": seed, "reward": reward}
    if checkpoints:
        config["checkpoints"] = int(checkpoints)
    if kl_penalty:
        config.update(kl_penalty=float(kl_penalty), discriminator=discriminator)
    return config
