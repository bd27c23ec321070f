"""Artifacts on disk: every stage writes into its own directory, atomically, next to the config
that made it. A stage's directory is named by a hash of that config, so a rerun (or another run
that needs the same expert or dataset) finds it finished and reuses it."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import tempfile
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any, Callable

CONFIG_FILE = "config.json"
DONE_FILE = "DONE"
OWNER_FILE = "OWNER"  # "host pid" of the process building a temporary stage directory


def to_jsonable(obj: Any) -> Any:
    """JSON-ready data; a dataclass with a ``record()`` method is written (and hashed) as it says."""
    if is_dataclass(obj) and not isinstance(obj, type):
        record = getattr(obj, "record", None)
        return to_jsonable(record() if callable(record) else {f.name: getattr(obj, f.name) for f in fields(obj)})
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalars
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return obj


def config_hash(config: Any) -> str:
    text = json.dumps(to_jsonable(config), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def write_json(path: Path, data: Any) -> None:
    """Write JSON atomically (temp file + rename), so readers never see half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(to_jsonable(data), f, indent=2, sort_keys=False)
        f.write("\n")
    os.replace(tmp, path)


def read_json(path: Path) -> Any:
    with open(path) as f:
        return json.load(f)


def stage_dir(root: Path, stage: str, config: Any) -> Path:
    return Path(root) / stage / config_hash(config)


def is_done(directory: Path) -> bool:
    return (Path(directory) / DONE_FILE).exists()


def run_stage(root: Path, stage: str, config: Any, build: Callable[[Path], None]) -> Path:
    """Return the finished directory of ``stage`` for ``config``, building it first if needed.

    ``build(tmp_dir)`` writes the stage's files into a fresh temporary directory, which is renamed
    into place only once complete; an interrupted build leaves nothing that looks finished.
    """
    final = stage_dir(root, stage, config)
    if is_done(final):
        return final
    final.parent.mkdir(parents=True, exist_ok=True)
    remove_dead_builds(final)
    tmp = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.tmp-"))
    try:
        (tmp / OWNER_FILE).write_text(f"{socket.gethostname()} {os.getpid()}\n")
        write_json(tmp / CONFIG_FILE, {"stage": stage, "config": config})
        build(tmp)
        (tmp / OWNER_FILE).unlink()
        (tmp / DONE_FILE).write_text("")
        if is_done(final):  # another process finished the same stage meanwhile: keep theirs
            return final
        if final.exists():  # an unfinished leftover
            shutil.rmtree(final)
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return final


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, someone else's
        return True
    return True


def remove_dead_builds(final: Path) -> list[Path]:
    """Delete temporary build directories of ``final`` left by killed processes, and return them.

    A build is dead only when its owner file names this host and a pid that no longer runs; one
    without an owner file, or from another host (a shared disk under Ray), is left alone, since it
    may still be building. Resumable pieces (``.HASH.pieces``) are not build directories and stay.
    """
    removed, host = [], socket.gethostname()
    for tmp in Path(final).parent.glob(f".{Path(final).name}.tmp-*"):
        try:
            owner_host, pid = (tmp / OWNER_FILE).read_text().split()
            dead = owner_host == host and not _pid_alive(int(pid))
        except (OSError, ValueError):
            continue
        if dead:
            shutil.rmtree(tmp, ignore_errors=True)
            removed.append(tmp)
    return removed
