"""Measurement: a task's GT policies (PPO or SAC on the true reward) trained by two presets side by
side, seeds 0..K-1, and each one's deterministic policy after every piece of its training
evaluated on the same episodes: does one backend learn more slowly than the other, beyond what
the seeds spread?

    python benchmarks/gt_seeds.py ROOT --task itch_scratching --presets paper-sb3 paper-population --seeds 0 1 2 --workers 2

ROOT is a results root: the GT policy stages are the pipeline's own (built or reused under
ROOT/stages through its graph and executor, so they are resumable piece by piece and a later
`misreward run` or study of the same preset and task reuses them; seed 0's GT is also the
preset's expert). Only GT policies and their evaluations are built, never data, rewards or PREF.
A preset whose backend trains populations trains its seeds as one population. Then every piece
file of every policy is evaluated on `--episodes` episodes (seed 10,000 + seed, the pipeline's
evaluation episodes) and the table printed (`--partial`: only the pieces finished so far, of
policies still training or stopped, nothing trained): per piece, each seed's true return and success, and
per preset the seeds' mean with a 95 % t interval, mean log std and PPO's training statistics as
SB3 logs them (approx-KL, clip fraction, explained variance, value loss: means over the piece's
rollouts, from SB3's TensorBoard logs or the population's piece records; a population trained
before its records kept them shows nan).

`--one-piece` trains an SB3 preset's GT in one piece instead (as `train_policy` does without
`chunk_steps`), saving its policy at every piece boundary (SB3 checkpoints) and evaluating those as
pieces: it separates what training in pieces does (each SB3 piece reseeds its envs and torch with
the same seed) from the seed and the machine. Its stages are `ROOT/stages/one_piece_policies/` (atomic,
reused), not the pipeline's.

`--from-csv A.csv B.csv` trains and evaluates nothing: it prints the same table from rows `--csv`
wrote, several runs' files as one (a later file's row of a preset, seed and step replaces an
earlier one's), so a table of seeds trained on different days comes from committed data.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine  # noqa: E402

from misreward.errors import check  # noqa: E402
from misreward.artifacts import is_done, run_stage, stage_dir  # noqa: E402
from misreward.evaluation.policy_eval import evaluate_policy, summarize  # noqa: E402
from misreward.pipeline.config import preset  # noqa: E402
from misreward.pipeline.execute import InProcess, Pool, execute, policy_job  # noqa: E402
from misreward.pipeline.graph import graph, upstream  # noqa: E402
from misreward.policy import backends  # noqa: E402
from misreward.policy.algorithms import train_policy  # noqa: E402
from misreward.policy.config import RLConfig  # noqa: E402
from misreward.policy.weights import load_policy  # noqa: E402
from misreward.policy.pieces import finished, piece_file  # noqa: E402


@dataclass
class Trained:
    """A GT policy's pieces so far: finished stage or still training (``--partial``)."""

    stage: Path  # the stage directory (it exists only once finished)
    backend: str
    pieces: Path | None  # its pieces folder: the stage's pieces/ once finished, else .HASH.pieces beside it
    tb: Path | None  # SB3's TensorBoard logs (in the stage, or in its build's temporary folder)

    one_piece: bool = False  # pieces is an SB3 run's checkpoints/ folder (``--one-piece``)

    def checkpoints(self) -> list[Path]:
        """A one-piece run's snapshots so far (``step_NNNNNNNNN.pt``), the one before any update left out."""
        return sorted(self.pieces.glob("step_*.pt"))[1:] if self.pieces else []

    def records(self) -> list[dict]:
        if self.one_piece:
            return [{"num_timesteps": int(f.stem.split("_")[1])} for f in self.checkpoints()]
        return finished(self.pieces, 10**9)

    def file(self, k: int) -> Path:
        return self.checkpoints()[k] if self.one_piece else piece_file(self.pieces, k)

    def policy(self, k: int):
        """The deterministic policy piece ``k`` left, by its backend."""
        return backends.get(self.backend).load(self.file(k).parent.parent, f"{self.file(k).parent.name}/{self.file(k).name}")

    def log_std(self, k: int) -> float:
        """Piece ``k``'s Gaussian log std, mean over action dimensions (how much the policy still explores)."""
        if self.backend == "population":
            return float(torch.load(self.file(k), weights_only=True)["policy"]["log_std"].mean())
        return float(load_policy(self.file(k)).policy.log_std.detach().mean())


def gt_policies(root: Path, name: str, task: str, seeds: tuple[int, ...], workers: int, steps: int | None,
                partial: bool) -> dict[int, Trained]:
    """The preset's GT policies of ``seeds``: built or reused (with their evaluations), or with
    ``partial`` as far as they got, nothing trained. ``steps`` shortens the training (pieces of half of it)."""
    short = {"rl.steps": steps, "rl.chunk_steps": steps // 2, "expert.steps": steps, "expert.chunk_steps": steps // 2} if steps else {}
    g = graph(preset(name, task=task, seeds=seeds, **short))
    stages = root / "stages"
    branches = {b.seed: b for b in g.branches}  # one per seed and feature set: the GT is the same node
    if not partial:
        keys = [k for b in branches.values() for k in (b.gt, b.gt_eval)]
        with Pool(workers) if workers > 1 else InProcess() as runner:
            execute(upstream(g.nodes, keys), stages, runner)
    out = {}
    for seed, b in branches.items():
        job = policy_job(g.nodes[b.gt], stages, {})
        done = is_done(job.directory)
        tb = job.directory / "tb" if done else next(iter(job.directory.parent.glob(f".{job.directory.name}.tmp-*/tb")), None)
        out[seed] = Trained(job.directory, job.rl.backend, job.directory / "pieces" if done else job.pieces_dir, tb)
    return out


def one_piece_policies(root: Path, name: str, task: str, seeds: tuple[int, ...], steps: int | None,
                       partial: bool) -> dict[int, Trained]:
    """The SB3 preset's GT policies trained in one piece each, saved at every piece boundary of the
    preset's ``chunk_steps`` (one after another, in this process); with ``partial``, the snapshots
    saved so far, nothing trained."""
    cfg = preset(name, task=task, seeds=seeds, **({"rl.steps": steps, "rl.chunk_steps": steps // 2} if steps else {}))
    check(cfg.rl.backend == "sb3", f"--one-piece trains SB3 in one piece; preset {name} trains with {cfg.rl.backend}")
    rl = cfg.rl.resolved()
    one = RLConfig(rl.algo, rl.steps, rl.n_envs, rl.kwargs)
    out = {}
    for seed in seeds:
        config = {"task": task, "rl": one, "seed": seed, "pieces": rl.pieces()}
        stage = stage_dir(root / "stages", "one_piece_policies", config)
        if not partial:
            train = lambda d, seed=seed: train_policy(task, one, seed, d, checkpoints=len(rl.pieces()) + 1,  # noqa: E731
                                                      desc=f"{name} seed {seed}, one piece")
            run_stage(root / "stages", "one_piece_policies", config, train)
        where = stage if is_done(stage) else next(iter(stage.parent.glob(f".{stage.name}.tmp-*")), None)
        out[seed] = Trained(stage, "sb3", where / "checkpoints" if where else None, where / "tb" if where else None, one_piece=True)
    return out


STATS = ("approx_kl", "clip_fraction", "explained_variance", "value_loss")  # as SB3 logs them under train/


def training_stats(policy: Trained, records: list[dict]) -> list[dict]:
    """Each piece's PPO training statistics, means over its rollouts: a population's from its piece
    records, SB3's from its TensorBoard logs (each scalar in the piece whose steps hold its step)."""
    if policy.backend == "population" or not records:
        return [{key: r.get("stats", {}).get(key, np.nan) for key in STATS} for r in records]
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    ends = [r["num_timesteps"] for r in records]
    found = {key: [[] for _ in records] for key in STATS}
    for events in sorted(policy.tb.rglob("events.out.tfevents.*")) if policy.tb else []:
        log = EventAccumulator(str(events), size_guidance={"scalars": 0})
        log.Reload()
        for key in STATS:
            for e in log.Scalars(f"train/{key}") if f"train/{key}" in log.Tags()["scalars"] else []:
                if e.step <= ends[-1]:  # a piece still training logs past the last finished one
                    found[key][int(np.searchsorted(ends, e.step))].append(e.value)
    return [{key: float(np.mean(found[key][k])) if found[key][k] else np.nan for key in STATS} for k in range(len(records))]


def curve(task: str, policy: Trained, seed: int, episodes: int) -> list[dict]:
    """Each finished piece's steps, log std, training statistics and its policy's evaluation (the pipeline's episodes of ``seed``)."""
    records = policy.records()
    return [{"steps": r["num_timesteps"], "log_std": policy.log_std(k), **stats,
             **summarize(evaluate_policy(task, policy.policy(k), episodes, seed=10_000 + seed))}
            for k, (r, stats) in enumerate(zip(records, training_stats(policy, records)))]


def bounds(values: np.ndarray) -> tuple[float, float]:
    """The 95 % t interval of the mean of ``values`` (two or more)."""
    half = stats.t.ppf(0.975, len(values) - 1) * values.std(ddof=1) / np.sqrt(len(values))
    return values.mean() - half, values.mean() + half


def interval(values: np.ndarray) -> str:
    if len(values) < 2:
        return f"{values.mean():.1f}"
    low, high = bounds(values)
    return f"{values.mean():.1f} [{low:.1f}, {high:.1f}]"


def print_table(task: str, table: pd.DataFrame, episodes: str) -> None:
    """Per preset and piece, each seed's true return / success and the seeds' mean with its 95 % t
    interval; then, at the last piece two or more seeds of each of two presets reached, whether each
    preset's mean lies inside the other's interval (the test the population's Itch expert has to pass)."""
    print(f"{task} GT, deterministic policy after each piece, {episodes}: true return / success", flush=True)
    if table.empty:
        print("  no piece finished yet", flush=True)
        return
    last = {}
    for name, rows in table.groupby("preset", sort=False):
        rows = rows.sort_values(["seed", "steps"]).reset_index(drop=True)
        by_piece = rows.groupby("seed").cumcount()
        for k, piece in rows.groupby(by_piece):
            seeds = ", ".join(f"seed {r.seed} {r.true_return:.1f} / {r.success:.2f}" for r in piece.itertuples())
            figures = ", ".join(f"{key} {piece[key].mean():.3g}" for key in STATS)
            print(f"  {name:18s} {int(piece.steps.iloc[0]):>9d} steps: {seeds}; mean return {interval(piece.true_return.to_numpy())}, "
                  f"success {piece.success.mean():.2f}, log std {piece.log_std.mean():.2f}; {figures}", flush=True)
            last[name] = (k, piece)
        for seed, r in rows.groupby("seed").last().iterrows():
            print(f"  {name:18s} seed {seed}: stage {r.stage}{'' if r.finished else ' (still training)'}", flush=True)
    for a, b in ((a, b) for a in last for b in last if a != b):
        (ka, pa), (kb, pb) = last[a], last[b]
        if ka == kb and len(pa) > 1 and len(pb) > 1:
            low, high = bounds(pb.true_return.to_numpy())
            mean = pa.true_return.mean()
            print(f"  {a} mean {mean:.1f} over {len(pa)} seeds is {'inside' if low <= mean <= high else 'outside'} "
                  f"{b}'s 95 % interval [{low:.1f}, {high:.1f}] at piece {ka + 1}", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("root", type=Path, nargs="?", help="the results root (not with --from-csv)")
    ap.add_argument("--task", default="itch_scratching")
    ap.add_argument("--presets", nargs="+", default=["paper-sb3", "paper-population"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--steps", type=int, help="shorten every GT's training to this many steps (a smoke run)")
    ap.add_argument("--csv", type=Path, help="also write every piece's row (preset, seed, steps, evaluation, statistics) here")
    ap.add_argument("--partial", action="store_true",
                    help="train nothing: evaluate the pieces each policy has finished so far (a run still training, or stopped)")
    ap.add_argument("--build-only", action="store_true", help="train (or resume) the policies, print nothing")
    ap.add_argument("--one-piece", action="store_true",
                    help="SB3 presets only: train each GT in one piece, saved at every piece boundary, instead of in pieces")
    ap.add_argument("--from-csv", type=Path, nargs="+",
                    help="train and evaluate nothing: print the table from rows --csv wrote (several files: one table)")
    args = ap.parse_args()
    print(f"machine: {machine()}", flush=True)
    if args.from_csv:
        rows = pd.concat([pd.read_csv(f) for f in args.from_csv], ignore_index=True)  # a later file's row replaces an earlier one's
        print_table(args.task, rows.drop_duplicates(["preset", "seed", "steps"], keep="last"), "the files' episodes")
        return
    if args.root is None:
        ap.error("give a results root (ROOT) to train or evaluate in; only --from-csv needs none")
    trained = {(f"{name} one piece" if args.one_piece else name):
               one_piece_policies(args.root, name, args.task, tuple(args.seeds), args.steps, args.partial) if args.one_piece else
               gt_policies(args.root, name, args.task, tuple(args.seeds), args.workers, args.steps, args.partial)
               for name in args.presets}
    if args.build_only:
        return
    table = [{"preset": name, "seed": seed, "stage": policy.stage.name, "finished": is_done(policy.stage), **point}
             for name, by_seed in trained.items() for seed, policy in by_seed.items()
             for point in curve(args.task, policy, seed, args.episodes)]
    print_table(args.task, pd.DataFrame(table), f"{args.episodes} episodes")
    if args.csv:
        pd.DataFrame(table).to_csv(args.csv, index=False, float_format="%.6g")


if __name__ == "__main__":
    main()
