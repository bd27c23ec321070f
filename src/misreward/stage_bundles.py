"""Stage bundles: finished stages (and, optionally, the resumable pieces of unfinished policies and
reward models) packed into one ``.tar.gz``, to carry a results root's work to another machine.

A study longer than one machine's life goes on elsewhere from what it had finished: ``export``
on the first machine, ``import`` on the next, then the same command again reuses every imported
stage (and goes on from every imported piece). A bundle is untrusted input: its members must be
plain files under ``stages/KIND/HASH/`` or ``stages/KIND/.HASH.pieces/`` (no links, no other
paths), every stage must pass ``artifacts.stage_problem`` with digests before it is moved into
place, and a stage the root has finished already is kept as it is.
"""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import sys
import tarfile
import tempfile
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from misreward.artifacts import (CONFIG_FILE, DONE_FILE, MANIFEST_FILE, atomic_file, finished_pieces, is_done, pieces_dir,
                                 move_aside, set_modes, stage_problem)
from misreward.errors import MisrewardError, check

FORMAT = "misreward-stages/1"
INDEX = "bundle.json"  # {"format", "created", "misreward", "stages": [{"path", "bytes"}], "pieces": [...]}
STAGES = "stages"
_KIND = re.compile(r"[a-z][a-z0-9_]*")
_HASH = re.compile(r"[0-9a-f]{12}")
_PIECES = re.compile(r"\.([0-9a-f]{12})\.pieces")
# a policy's pieces, buffers and state within a piece (rollout.*); a reward's training state (training.*)
_PIECE_FILE = re.compile(r"piece_\d{3}\.pt|replay_buffer_\d{3}\.npz|pieces\.json|rollout_\d{3}_\d{10}\.pt|rollout\.json|training\.(pt|json)")
_PROGRESS = ("pieces.json", "rollout.json", "training.json")  # what an unfinished stage's pieces folder records
REWARD_STATE = "training.pt"  # a reward's training state (``reward.train.TRAINING_FILE``), final once its stage is done
# A user reward's stage names a Python callable or holds a TorchScript file that reading it runs:
# code, so it is never bundled; `misreward check` rebuilds it from the reward itself.
UNCARRIED = {"user_rewards"}


@dataclass
class StageInfo:
    """One stage directory under a results root (``stages/KIND/HASH``)."""

    kind: str
    hash: str
    directory: Path
    bytes: int
    finished: bool
    seconds: float | None  # its training's own record, else its build's wall seconds (None: not recorded)

    @property
    def path(self) -> str:
        return f"{self.kind}/{self.hash}"


@dataclass
class ImportSummary:
    added: list[str] = field(default_factory=list)
    kept: list[str] = field(default_factory=list)  # finished here already
    rejected: dict[str, str] = field(default_factory=dict)  # path -> why
    pieces: list[str] = field(default_factory=list)  # unfinished policies' and rewards' pieces placed

    def line(self) -> str:
        out = f"imported {len(self.added)} stages, kept {len(self.kept)} already finished here"
        if self.pieces:
            out += f", placed the pieces or saved training states of {len(self.pieces)} more"
        if self.rejected:
            out += f"; rejected {len(self.rejected)}: " + "; ".join(f"{p} ({why})" for p, why in self.rejected.items())
        return out


def _json(path: Path):
    return json.loads(Path(path).read_text())


def _stages_dir(root: Path) -> Path:
    root = Path(root)
    check(root.is_dir(), f"{root} is not a directory; give a results root (the --out of a run or study)")
    check((root / STAGES).is_dir() or not any(root.glob(f"*/*/{CONFIG_FILE}")),
          f"{root} holds stages itself; give the results root above it (the folder that holds {STAGES}/)")
    return root / STAGES


def _bytes(directory: Path) -> int:
    return sum(p.stat().st_size for p in Path(directory).rglob("*") if p.is_file() and not p.is_symlink())


def list_stages(root: Path) -> list[StageInfo]:
    """Every stage directory under ``root/stages``, finished or not, in path order."""
    out = []
    for directory in sorted(_stages_dir(root).glob("*/*")):
        if not (directory.is_dir() and _KIND.fullmatch(directory.parent.name) and _HASH.fullmatch(directory.name)):
            continue
        out.append(StageInfo(directory.parent.name, directory.name, directory, _bytes(directory), is_done(directory),
                             stage_seconds(directory)))
    return out


def stage_seconds(directory: Path) -> float | None:
    """A policy's training seconds per member (``metrics.json``: its population's wall time, the
    manifest only timing the save); else the build's (``benchmarks/stage_times.py`` counts with it)."""
    try:
        metrics = _json(directory / "metrics.json") if (directory / "metrics.json").is_file() else {}
        if isinstance(metrics.get("seconds"), (int, float)):
            return metrics["seconds"] / metrics.get("population", 1)
        return _json(directory / MANIFEST_FILE).get("built", {}).get("seconds")
    except (OSError, ValueError, AttributeError, TypeError, ZeroDivisionError):
        return None


def _pieces_dirs(root: Path) -> list[Path]:
    """The pieces folders of policies and rewards not finished yet (a finished policy keeps its pieces inside)."""
    return [d for d in sorted(_stages_dir(root).glob("*/.*.pieces"))
            if d.is_dir() and (m := _PIECES.fullmatch(d.name)) and not is_done(d.parent / m.group(1))
            and any((d / name).exists() for name in _PROGRESS)]


def under_way(root: Path) -> list[tuple[str, str]]:
    """The unfinished stages whose pieces folder keeps saved work, as (``KIND/HASH``, what it keeps)."""
    out = []
    for d in _pieces_dirs(root):
        pieces, steps, epochs = _progress(d)
        kept = [f"{pieces} pieces" if pieces else "", f"{steps:,} env steps" if steps else "", f"{epochs} epochs" if epochs else ""]
        out.append((f"{d.parent.name}/{_PIECES.fullmatch(d.name).group(1)}", ", ".join(filter(None, kept)) or "nothing yet"))
    return out


def bundled(file: Path) -> set[str]:
    """The stage paths (``KIND/HASH``) a bundle holds, from its index."""
    return {entry["path"] for entry in _index(file)["stages"]}


def _index(file: Path) -> dict:
    with _open(file) as tar:
        member = tar.next()
        check(member is not None and member.name == INDEX and member.isfile(),
              f"{file} does not start with {INDEX}: not a misreward stage bundle; make one with `misreward stages export`")
        index = json.load(tar.extractfile(member))
    check(isinstance(index, dict) and index.get("format") == FORMAT,
          f"{file}'s {INDEX} is not of format {FORMAT}; export it again with this misreward")
    return index


def _open(file: Path) -> tarfile.TarFile:
    file = Path(file)
    check(file.is_file(), f"{file} does not exist; give a bundle written by `misreward stages export`")
    try:
        return tarfile.open(file, "r:gz")
    except (tarfile.TarError, OSError, EOFError, zlib.error) as e:
        raise MisrewardError(f"{file} is not a readable .tar.gz ({type(e).__name__}); give a bundle written by "
                             f"`misreward stages export`") from None


def export_stages(root: Path, file: Path, kinds: tuple[str, ...] = (), hashes: tuple[str, ...] = (),
                  pieces: bool = False, not_in: tuple[Path, ...] = (), reward_states: bool = False) -> dict:
    """Pack ``root``'s finished stages (only ``kinds`` / hashes starting with one of ``hashes``
    where given; none a bundle in ``not_in`` holds) into ``file``; with ``pieces``, also the pieces
    of its unfinished policies and rewards (chosen by the same ``kinds`` and ``hashes``); with ``reward_states``, each chosen finished reward that
    kept its final training state travels as that state instead of its stage (a rerun rebuilds the
    stage from it in seconds; a Feeding L reward's 0.2 MB against 6 MB). Only the files a pieces
    folder may hold are packed (no temporary file of a killed write). Each stage is verified with digests first; a damaged one is
    refused (one line naming it). Returns the bundle's index."""
    root, file = Path(root), Path(file)
    infos = list_stages(root)
    # a kind whose folder is there but holds nothing finished yet (rewards still training) is no typo
    known = {info.kind for info in infos} | {d.name for d in (root / STAGES).glob("*") if d.is_dir()}
    for kind in kinds:
        check(kind not in UNCARRIED, f"stages of kind {kind} run code when read, so they are never bundled; "
                                     f"rerun `misreward check` with the reward on the other machine")
        check(kind in known, f"no stage of kind {kind!r} under {root / STAGES}; kinds there: {', '.join(sorted(known)) or 'none'}")
    skip = set().union(*(bundled(b) for b in not_in)) if not_in else set()
    chosen = [info for info in infos if info.finished and info.kind not in UNCARRIED and (not kinds or info.kind in kinds)
              and (not hashes or info.hash.startswith(tuple(hashes))) and info.path not in skip]
    for info in chosen:
        problem = stage_problem(info.directory, digests=True)
        check(problem is None, f"stage {info.path} under {root / STAGES} fails verification ({problem}); "
                               f"rerun the run or study that made it, or leave it out with --kind / --hash")
    states = [pieces_dir(info.directory) for info in chosen if reward_states and info.kind == "rewards"]
    states = [d for d in states if (d / REWARD_STATE).is_file()]
    chosen = [info for info in chosen if pieces_dir(info.directory) not in states]
    unfinished = [d for d in _pieces_dirs(root) if (not kinds or d.parent.name in kinds)
                  and (not hashes or _PIECES.fullmatch(d.name).group(1).startswith(tuple(hashes)))] if pieces else []
    loose = unfinished + states
    index = {"format": FORMAT, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "misreward": _version(),
             "stages": [{"path": info.path, "bytes": info.bytes} for info in chosen],
             "pieces": [f"{d.parent.name}/{d.name}" for d in loose]}
    check(chosen or loose, f"no finished stage under {root / STAGES} matches (or every one is in --not-in); nothing to export")
    with atomic_file(file) as tmp, tarfile.open(tmp, "w:gz") as tar:
        data = json.dumps(index, indent=2).encode()
        member = tarfile.TarInfo(INDEX)
        member.size, member.mtime = len(data), int(time.time())
        tar.addfile(member, io.BytesIO(data))
        for directory in [info.directory for info in chosen]:
            tar.add(directory, arcname=f"{STAGES}/{directory.parent.name}/{directory.name}", filter=_plain)
        for directory in loose:
            tar.add(directory, arcname=f"{STAGES}/{directory.parent.name}/{directory.name}", filter=_piece)
    return index


def _plain(member: tarfile.TarInfo) -> tarfile.TarInfo | None:
    """Files and folders only, without the owner's names (a bundle goes to other machines)."""
    if not (member.isfile() or member.isdir()):
        return None
    member.uid = member.gid = 0
    member.uname = member.gname = ""
    return member


def _piece(member: tarfile.TarInfo) -> tarfile.TarInfo | None:
    """A pieces folder's own files (``_PIECE_FILE``), without what a killed write left."""
    if member.isfile() and not _PIECE_FILE.fullmatch(PurePosixPath(member.name).name):
        return None
    return _plain(member)


def _version() -> str:
    from misreward import __version__

    return __version__


def _member_problem(member: tarfile.TarInfo) -> str | None:
    """Why a bundle member may not be extracted, or None."""
    path = PurePosixPath(member.name)
    if member.name == INDEX:
        return None
    if not (member.isfile() or member.isdir()):
        return "not a plain file or folder"
    if path.is_absolute() or ".." in path.parts or len(path.parts) < 3 or path.parts[0] != STAGES:
        return f"outside {STAGES}/KIND/HASH"
    kind, top = path.parts[1], path.parts[2]
    if not _KIND.fullmatch(kind) or not (_HASH.fullmatch(top) or _PIECES.fullmatch(top)):
        return f"not under {STAGES}/KIND/HASH or {STAGES}/KIND/.HASH.pieces"
    if kind in UNCARRIED:
        return "a user reward's stage, which runs code when read"
    if _PIECES.fullmatch(top) and (len(path.parts) > 4 or (len(path.parts) == 4 and not _PIECE_FILE.fullmatch(path.parts[3]))):
        return "not a piece, replay buffer, pieces.json or training state"
    return None


def import_stages(file: Path, root: Path) -> ImportSummary:
    """Unpack a bundle into ``root/stages``: each finished stage that passes verification and is
    not finished here already is moved into place; each unfinished policy's or reward's pieces are placed
    where this root has fewer of that policy's pieces. A member outside the layout refuses the
    whole bundle before anything is written."""
    file, root = Path(file), Path(root)
    root.mkdir(parents=True, exist_ok=True)
    stages = _stages_dir(root)
    _index(file)
    summary = ImportSummary()
    with _open(file) as tar:
        try:
            members = tar.getmembers()
        except (tarfile.TarError, OSError, EOFError, zlib.error) as e:
            raise MisrewardError(f"{file} is truncated or damaged ({type(e).__name__}); export it again") from None
        for member in members:
            if problem := _member_problem(member):
                raise MisrewardError(f"{file} holds {member.name!r}, {problem}: not a bundle this misreward wrote; "
                                     f"nothing was imported")
        stages.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=stages, prefix=".import-"))
        try:
            try:
                # the data filter (Python ≥ 3.11.4) is a second guard: the members were checked above
                kwargs = {"filter": "data"} if hasattr(tarfile, "data_filter") else {}
                tar.extractall(tmp, members=[m for m in members if m.name != INDEX], **kwargs)
            except (tarfile.TarError, OSError, EOFError, zlib.error) as e:
                raise MisrewardError(f"{file} is truncated or damaged ({type(e).__name__}); export it again") from None
            for directory in sorted((tmp / STAGES).glob("*/*")):
                _place(directory, stages / directory.parent.name / directory.name, summary)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return summary


def _place(source: Path, target: Path, summary: ImportSummary) -> None:
    path = f"{target.parent.name}/{target.name}"
    target.parent.mkdir(parents=True, exist_ok=True)
    if m := _PIECES.fullmatch(source.name):
        training = (target.parent / f".{m.group(1)}.claim").exists()  # a run here is writing these pieces
        if training or is_done(target.parent / m.group(1)) or _progress(target) >= _progress(source):
            return
        if target.exists():
            shutil.rmtree(target)
        os.replace(source, target)
        set_modes(target)
        summary.pieces.append(path)
        return
    if not (source / DONE_FILE).exists() or not (source / CONFIG_FILE).exists():
        summary.rejected[path] = "not a finished stage"
    elif problem := stage_problem(source, digests=True):
        summary.rejected[path] = problem
    elif is_done(target):
        summary.kept.append(path)
    else:
        if target.exists():  # an unfinished leftover of an older misreward: kept aside, never deleted
            move_aside(target)
        os.replace(source, target)
        set_modes(target)
        summary.added.append(path)


def _progress(pieces_dir: Path) -> tuple[int, int, int]:
    """How far an unfinished stage's pieces got: (finished pieces, env steps into the next, reward epochs)."""
    pieces_dir = Path(pieces_dir)

    def safely(measure) -> int:
        try:
            return int(measure())
        except (OSError, ValueError, TypeError, KeyError):
            return 0

    pieces = safely(lambda: len(finished_pieces(pieces_dir, sys.maxsize)))

    def rollout() -> int:  # a rollout of a finished piece (kept until the next piece's first save) is no progress
        r = _json(pieces_dir / "rollout.json")
        return r["num_timesteps"] if r["piece"] >= pieces else 0
    return pieces, safely(rollout), safely(lambda: len(_json(pieces_dir / "training.json")))
