"""A population as its backend (``policy.backends.population``) builds and lands it: ``make_population``
for a task, an ``RLConfig`` and its members, and ``load_stage_policy``, the member policy a
population stage keeps (SAC or PPO, by its record's format)."""

from __future__ import annotations

from pathlib import Path

from misreward.artifacts import stage_file
from misreward.errors import MisrewardError
from misreward.policy.config import POLICY_FILE, RLConfig
from misreward.policy.population import ppo, sac
from misreward.policy.population.common import Member, MemberPolicy, load_record

SETTINGS = {"sac": sac.SACSettings, "ppo": ppo.PPOSettings}
POLICIES: dict[str, type[MemberPolicy]] = {sac.POLICY_FORMAT: sac.PolicyActor, ppo.POLICY_FORMAT: ppo.GaussianActor}


def load_stage_policy(policy_dir: Path, file: str = POLICY_FILE) -> MemberPolicy:
    """A population stage's policy (SAC or PPO): ``.policy_fns()`` gives deterministic and stochastic
    actions. ``file`` may name one of its pieces (``pieces/piece_NNN.pt``): the policy that piece left."""
    path = Path(policy_dir) / file
    with stage_file(path, f"the population policy {file}"):
        record = load_record(path)
        if file != POLICY_FILE:
            record = record.get("policy", {})  # a piece's state holds the policy beside its optimiser's
        if record.get("format") not in POLICIES:
            raise MisrewardError(f"{path} is no population policy (format {record.get('format')!r}); delete its stage and retrain it")
        return POLICIES[record["format"]](record)


def make_population(task: str, rl: RLConfig, members: list[Member]) -> sac.Population | ppo.Population:
    """An untrained population of ``rl.algo`` for ``members``, its settings read from ``rl.kwargs``."""
    rl = rl.resolved()
    settings = SETTINGS[rl.algo].from_kwargs(rl.kwargs)
    if rl.algo == "sac":  # the replay buffer is sized for the whole run, as SB3's never-full one
        return sac.Population(task, settings, members, rl.n_envs, rl.steps)
    return ppo.Population(task, settings, members, rl.n_envs)
