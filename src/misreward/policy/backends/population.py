"""The population backend: compatible policy stages (same task and RL record) trained in one process
as one batched network (``policy.population``; see ``docs/population.md``), each member landing as
its own stage directory with the config and hash any backend gives it. The population is an
execution detail: caching, pieces and resume work per member.

SAC and PPO populations land the same way. While training, each member has its pieces folder
beside its stage (``.HASH.pieces/``, ``policy.pieces``): after every piece, ``piece_NNN.pt`` (its
weights, Adam state and step count; an ORPO member's discriminator state too), for SAC its replay
buffer, and ``pieces.json``. A rerun after a kill loads every member at the last piece all of them finished and goes on from there.
Within a PPO piece, every ``ROLLOUT_SAVE_SECONDS`` at a rollout that ended every env's episode
(Feeding's and Itch Scratching's 200-step episodes divide the paper's 2,400-step rollouts),
``rollout_PIECE_STEP.pt`` and ``rollout.json`` keep each member's state there (the previous save is
removed only once every member has the new one), and a rerun goes on from the last step all of them saved to
the weights of an unbroken run: a 1M-step piece of hours loses minutes to a stop. A finished
stage holds ``policy.pt`` (``population.stages.load_stage_policy``), ``metrics.json`` (wall time,
steps/s of the policy and per core-second, the population size, learning curve of true returns)
and, when training ran in several pieces, ``pieces/``.
"""

from __future__ import annotations

import logging
import shutil
import time
from pathlib import Path

import numpy as np
import torch

from misreward import tasks
from misreward.artifacts import LOAD_ERRORS, atomic_file, is_done, run_stage, write_json
from misreward.errors import check
from misreward.policy.backends.base import Backend
from misreward.policy.backends.groups import by_saved_point
from misreward.policy.config import POLICY_FILE, PolicyJob, RLConfig
from misreward.policy.pieces import ROLLOUT_RECORD, buffer_file, piece_file, rollout_file, saved_rollouts, train_in_pieces
from misreward.policy.population.common import Member
from misreward.policy.population.stages import SETTINGS, load_stage_policy, make_population
from misreward.progress import Progress
from misreward.reward.orpo import save_final

log = logging.getLogger("misreward")
CURVE_POINTS = 10  # learning-curve points per piece
ROLLOUT_SAVE_SECONDS = 120.0
REWARD_STATE = "reward_state"  # a piece's key for the state of a reward that trains with the policy (ORPO)


class Population(Backend):
    name = "population"
    populations = True
    # Per-update cost grows sublinearly up to 9 members of [100, 100] (21.7 ms for 9 against 7.2 ms
    # for 1, docs/population.md's throughput table); past that the batched products are compute-bound and a population
    # gains little over two, while its replay buffers all stay in memory.
    max_members = 9

    def train(self, jobs: list[PolicyJob]) -> list[Path]:
        """Train the unfinished stages of ``jobs`` as one population, or one after another in groups
        whose saved points meet where a kill left them at others (``groups.by_saved_point``: together,
        the ones ahead would go back to the point all of them reached); the stage directory of each job."""
        check(len(jobs) > 0, "the population backend needs at least one policy job")
        self.own(jobs)
        check(not any(job.checkpoints for job in jobs), "the population backend keeps no RL checkpoints; the T-REX data "
                                                        "source needs an expert with backend='sb3'")
        rl = jobs[0].rl.resolved()
        for job in jobs:
            check(job.task == jobs[0].task and job.rl.resolved().record() == rl.record(),
                  f"a population shares task and RL config, but {job.task} {job.rl.resolved().record()} differs from "
                  f"{jobs[0].task} {rl.record()}; train them in separate populations")
        todo = [job for job in {job.directory: job for job in jobs}.values() if not is_done(job.directory)]
        if todo:
            SETTINGS[rl.algo].from_kwargs(rl.kwargs)  # bad settings fail before any env starts
            for _, group in by_saved_point(todo, lambda job: job.pieces_dir):
                records = train_in_pieces(_Pieces(group, rl), [job.pieces_dir for job in group], rl.pieces())
                for job, done in zip(group, records):
                    _land(job, rl, done)
        return [job.directory for job in jobs]

    def load(self, policy_dir: Path, file: str = POLICY_FILE, deterministic: bool = True):
        check(file == POLICY_FILE or Path(file).name.startswith("piece_"),
              f"population policy stages keep no checkpoints ({file}); only their final policy and pieces")
        actor = load_stage_policy(policy_dir, file)

        def act(obs):  # sampled with torch's global RNG, as SB3's; one observation gets one action
            action = actor.act(obs, deterministic)
            return action[0] if np.ndim(obs) == 1 else action
        return act


def _member(job: PolicyJob) -> Member:
    reward = job.reward()  # PREF's reward reads the whole feature vector; None: the true reward
    return Member(job.seed) if reward is None else Member(job.seed, reward, np.arange(tasks.get(job.task).dim))


def _curve(episodes: list[list], start: int, end: int) -> list[list]:
    """[steps, mean true return, success rate, episodes] over ``CURVE_POINTS`` windows of a piece."""
    edges = np.linspace(start, end, CURVE_POINTS + 1)
    steps = np.array([e[0] for e in episodes])
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        window = [e for e, s in zip(episodes, steps) if lo < s <= hi]
        if window:
            out.append([int(hi), float(np.mean([e[1] for e in window])), float(np.mean([e[2] for e in window])), len(window)])
    return out


class _Pieces:
    """A population as ``train_in_pieces`` drives it: built at the first piece to train (from every
    member's last finished piece on a resume), then going on in memory."""

    def __init__(self, jobs: list[PolicyJob], rl: RLConfig):
        self.jobs, self.rl, self.buffered = jobs, rl, rl.algo == "sac"  # PPO's rollouts are used up within a piece
        self.population = self.bar = self.state = self.resume = None
        self.saved_at, self.seconds = 0.0, 0.0  # the last rollout save; the piece's seconds before this process

    def start(self, k: int, steps: int) -> None:
        jobs = self.jobs
        self.population = make_population(jobs[0].task, self.rl, [_member(job) for job in jobs])  # a task it cannot train fails here
        if k:
            states = [{**torch.load(piece_file(job.pieces_dir, k - 1), weights_only=True),
                       **({"buffer": dict(np.load(buffer_file(job.pieces_dir, k - 1), allow_pickle=False))} if self.buffered else {})}
                      for job in jobs]
            self.population.load_members(states)
            for member, state in zip(self.population.members, states):
                if REWARD_STATE in state:  # a reward that trains, as that piece left it
                    member.reward_fn.load_training_state(state[REWARD_STATE])
        self.resume = self._saved_rollouts(k) if self._rollouts_save() else None
        done = self.resume[0]["num_timesteps"] - self.population.num_timesteps if self.resume else 0
        self.bar = Progress(steps - done, f"RL population ({len(jobs)} {self.rl.algo} policies, {jobs[0].task})", "step")

    def _rollouts_save(self) -> bool:
        """PPO saves within its pieces; not with a reward that trains beside it (ORPO keeps its state per piece)."""
        return hasattr(self.population, "rollout_states") and not any(
            m.reward_fn is not None and m.reward_fn.trains for m in self.population.members)

    def _saved_rollouts(self, k: int) -> list[dict] | None:
        """Every member's saved state within piece ``k`` at the last step all of them saved (a
        state of another piece, left by a kill as that piece ended, is no state of this one)."""
        saved = [saved_rollouts(job.pieces_dir, k) for job in self.jobs]
        if not any(saved):
            return None
        common = set.intersection(*(set(files) for files in saved))
        if not common:
            log.warning("the members saved no common step of piece %d; training the piece from its start", k)
            return None
        try:
            states = [torch.load(files[max(common)], weights_only=True) for files in saved]
            ok = all(isinstance(s, dict) and s.get("piece") == k and s.get("num_timesteps") == max(common) for s in states)
            self.seconds = float(states[0].get("seconds", 0.0)) if ok else 0.0
        except (*LOAD_ERRORS, KeyError, TypeError) as e:
            ok, states = False, type(e).__name__
        if not ok:
            log.warning("cannot use the saved rollouts of piece %d (%s); training the piece from its start", k,
                        states if isinstance(states, str) else "of another piece or step")
            return None
        log.info("population goes on within piece %d from step %d of its members' saved rollouts", k, max(common))
        return states

    def piece(self, k: int, steps: int) -> list[dict]:
        population = self.population
        first = population.num_timesteps
        began = self.saved_at = time.time()
        within = {"resume": self.resume, "checkpoint": lambda states: self._save_rollouts(states, began)} if self._rollouts_save() else {}
        episodes = population.train(steps, piece=k, progress=self.bar.update, **within)
        seconds, self.resume, self.seconds = self.seconds + time.time() - began, None, 0.0
        stats = population.stats or [{}] * len(self.jobs)  # per member, SB3's logged figures (PPO records them)
        return [{"num_timesteps": population.num_timesteps, "population": len(self.jobs), "seconds": seconds,
                 "curve": _curve(episodes[i], first, population.num_timesteps), **({"stats": stats[i]} if stats[i] else {})}
                for i in range(len(self.jobs))]

    def _save_rollouts(self, states, began: float) -> None:
        if time.time() - self.saved_at < ROLLOUT_SAVE_SECONDS:
            return
        seconds, states = self.seconds + time.time() - began, states()
        piece, step = states[0]["piece"], states[0]["num_timesteps"]
        for job, state in zip(self.jobs, states):
            with atomic_file(rollout_file(job.pieces_dir, piece, step)) as tmp:
                torch.save({**state, "seconds": seconds}, tmp)
            write_json(job.pieces_dir / ROLLOUT_RECORD, {"piece": piece, "num_timesteps": step})
        for job in self.jobs:  # only once every member has the new one: a kill before keeps a common step
            for old in job.pieces_dir.glob("rollout_*.pt"):
                if old != rollout_file(job.pieces_dir, piece, step):
                    old.unlink(missing_ok=True)
        self.saved_at = time.time()

    def save_state(self, i: int, pieces_dir: Path, k: int) -> None:
        self.state = self.population.member_state(i)
        buffer = self.state.pop("buffer", None)
        if self.buffered:
            with atomic_file(buffer_file(pieces_dir, k), suffix=".tmp.npz") as tmp:  # np.savez appends .npz to other names
                np.savez(tmp, **buffer)

    def save_piece(self, i: int, path: Path) -> None:
        self.state["policy"] = self.population.agent.policy_record(i, self.population.low, self.population.high)
        reward = self.population.members[i].reward_fn
        if reward is not None and reward.trains:  # ORPO: D as this piece left it
            self.state[REWARD_STATE] = reward.training_state()
        with atomic_file(path) as tmp:
            torch.save(self.state, tmp)
        # the piece's rollouts stay until the next piece's first save or the landing: a kill while
        # the members save this piece must not leave one of them without a step in common

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _land(job: PolicyJob, rl: RLConfig, records: list[dict]) -> None:
    pieces_dir, n = job.pieces_dir, len(rl.pieces())

    def build(out: Path) -> None:
        check(len(records) == n, f"population member {job.directory.name} has {len(records)} of {n} pieces; rerun to finish it")
        last = torch.load(piece_file(pieces_dir, n - 1), weights_only=True)
        torch.save(last["policy"], out / POLICY_FILE)
        if REWARD_STATE in last:  # D as RL left it, and the log of its updates
            save_final(last[REWARD_STATE], out)
        if n > 1:  # the stage keeps its pieces (the policy after each chunk), not their buffers
            shutil.copytree(pieces_dir, out / "pieces", ignore=shutil.ignore_patterns("*.npz", "rollout*", ".*"))
        seconds = sum(r["seconds"] for r in records)
        write_json(out / "metrics.json", {
            "seconds": seconds, "steps_per_second": rl.steps / seconds, "config": rl, "backend": "population",
            # one core trained the whole population: this policy's steps per core-second of its own
            "steps_per_core_second": sum(r["steps"] * r["population"] for r in records) / seconds,
            "population": max(r["population"] for r in records), "curve": [p for r in records for p in r["curve"]],
            **({"pieces": records} if n > 1 else {})})

    run_stage(job.root, "policies", job.config(), build)
    shutil.rmtree(pieces_dir, ignore_errors=True)
