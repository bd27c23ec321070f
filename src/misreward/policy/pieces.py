"""Training in resumable pieces, for every backend: ``train_in_pieces(trainer, dirs, pieces)``.

Each policy (a member of what ``trainer`` trains) has a pieces folder; after every piece it holds
``piece_NNN.pt`` (whatever the trainer saves to go on from), for off-policy algorithms the replay
buffer ``replay_buffer_NNN.npz``, and ``pieces.json``, one record per finished piece. A run killed
after hours loses at most one piece: a rerun goes on from the last piece every member finished.
The files are written in an order that a kill at any moment leaves readable: a piece's buffer
before its piece, a piece's record before its file (a record without its file is redone), the
previous buffer removed only once every member has the next piece. A reward that trains with the
policy (ORPO's discriminator) keeps its state with every piece too (the trainers save it). A trainer's pieces are
deterministic in (seed, piece), so a member that had saved the piece being redone keeps its file.
A trainer may also save within a piece (population PPO: ``rollout_PIECE_STEP.pt`` and
``rollout.json``); members that train together must share a point of their ``saved_points``, or the
ones ahead would go back to the point all of them reached.
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path
from typing import Protocol

from misreward.artifacts import PIECES_RECORD as RECORD, STALE, piece_file, write_json
from misreward.artifacts import finished_pieces as finished

log = logging.getLogger("misreward")
ROLLOUT_RECORD = "rollout.json"  # a member's last saved step within a piece; its state: rollout_file


class PieceTrainer(Protocol):
    """What ``train_in_pieces`` drives: one or more members trained together, piece by piece."""

    def start(self, k: int, steps: int) -> None:
        """Ready to train piece ``k`` (0: from scratch; else from every member's piece ``k`` − 1 files),
        with ``steps`` steps left to train in all."""

    def piece(self, k: int, steps: int) -> list[dict]:
        """Train piece ``k`` of ``steps`` steps; each member's record of it (its ``num_timesteps`` after it, ...)."""

    def save_state(self, i: int, pieces_dir: Path, k: int) -> None:
        """Member ``i``'s state after piece ``k`` besides its piece file, if it has any: its replay
        buffer (``buffer_file``), a reward's that trains with the policy."""

    def save_piece(self, i: int, path: Path) -> None:
        """Member ``i``'s piece file: what the next piece starts from."""

    def close(self) -> None:
        """After the last piece (or a failure)."""


def buffer_file(pieces_dir: Path, k: int) -> Path:
    return Path(pieces_dir) / f"replay_buffer_{k:03d}.npz"


def rollout_file(pieces_dir: Path, piece: int, num_timesteps: int) -> Path:
    return Path(pieces_dir) / f"rollout_{piece:03d}_{num_timesteps:010d}.pt"


def saved_rollouts(pieces_dir: Path, piece: int) -> dict[int, Path]:
    """A member's states saved within ``piece``, by env step."""
    return {int(f.stem.split("_")[2]): f for f in Path(pieces_dir).glob(f"rollout_{piece:03d}_*.pt")}


def saved_points(pieces_dir: Path) -> frozenset[tuple[int, int]]:
    """Where a member can go on from without losing work, as (piece, env steps into it): its
    states saved within the piece it is in, else that piece's start; and a finished piece's last
    state (kept until the next piece's first save). Members that train together go on from the
    latest point all of them have, so a scheduler groups only members whose points meet
    (``policy.backends.groups``): a kill while members save leaves them one save apart, each with the
    one all of them have; members of other populations share none."""
    k = len(finished(pieces_dir, sys.maxsize))
    within = {(k, s) for s in saved_rollouts(pieces_dir, k)} or {(k, 0)}
    return frozenset(within | ({(k - 1, s) for s in saved_rollouts(pieces_dir, k - 1)} if k else set()))


def _drop_stale(pieces_dir: Path) -> None:
    """Pieces of an older misreward (pickles, never loaded) are dropped: that member trains from the start."""
    if stale := [p for pattern in STALE for p in pieces_dir.glob(pattern)]:
        log.warning("%s holds pieces of an older misreward (%s; pickles, never loaded); training from the start",
                    pieces_dir, stale[0].name)
        for p in [pieces_dir / RECORD, *stale]:
            p.unlink(missing_ok=True)


def train_in_pieces(trainer: PieceTrainer, dirs: list[Path], pieces: list[int]) -> list[list[dict]]:
    """Train the members (member i's pieces in ``dirs[i]``) through ``pieces`` (steps per piece),
    from the last piece all of them finished; every member's records, one per piece."""
    for d in dirs:
        Path(d).mkdir(parents=True, exist_ok=True)
        _drop_stale(Path(d))
    records = [finished(d, len(pieces)) for d in dirs]
    start = min(map(len, records))
    if start < len(pieces):  # else killed after the last piece, before landing: nothing to train
        trainer.start(start, sum(pieces[start:]))
        try:
            for k in range(start, len(pieces)):
                began = time.time()
                fields = trainer.piece(k, pieces[k])
                seconds = time.time() - began
                for i, d in enumerate(dirs):
                    if len(records[i]) > k:  # saved before a kill: the same piece, keep its file
                        continue
                    trainer.save_state(i, Path(d), k)
                    records[i].append({"steps": pieces[k], "seconds": seconds, **fields[i]})
                    write_json(Path(d) / RECORD, records[i])
                    trainer.save_piece(i, piece_file(d, k))
                for d in dirs:  # only once every member has piece k: a resume may need piece k - 1's buffer
                    buffer_file(d, k - 1).unlink(missing_ok=True)
        finally:
            trainer.close()
    for d in dirs:  # only a next piece would need it
        buffer_file(d, len(pieces) - 1).unlink(missing_ok=True)
    return records


def total_seconds(records: list[dict]) -> float | None:
    """The wall time of a member's pieces (None where a record from an older misreward lacks it)."""
    known = [r.get("seconds") for r in records]
    return sum(known) if all(s is not None for s in known) else None
