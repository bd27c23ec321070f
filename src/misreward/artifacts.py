"""Artifacts on disk: every stage writes into its own directory, atomically, next to the config
that made it. A stage's directory is named by a hash of that config, so a rerun (or another run
that needs the same expert or dataset) finds it finished and reuses it.

Nothing on disk is trusted blindly: a finished stage carries a manifest (each file's size and
SHA-256, and the config's hash). On reuse the config's hash and the files' sizes are checked
always, their digests with ``--verify`` (``MISREWARD_VERIFY=1``, inherited by Ray workers) or
when a load from the stage fails (every reader wraps its loads in ``stage_file``); a stage that
fails is moved aside (``.HASH.bad-*``, never deleted) and rebuilt. A stage without a manifest, or
holding a pickle-bearing file from an older version (``STALE``: SB3 zips, pickled replay buffers,
never loaded), fails verification. Everything written gets the same mode, that of the umask."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import pickle
import shutil
import socket
import tempfile
import time
import zipfile
import zlib
from contextlib import contextmanager
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from misreward.errors import MisrewardError, check

log = logging.getLogger("misreward")
CONFIG_FILE = "config.json"
DONE_FILE = "DONE"
OWNER_FILE = "OWNER"  # "host pid" of the process building a temporary stage directory
# {"config_hash", "files": {relative path: {"size", "sha256"}}, "built": {"seconds", "host", "finished"}}
MANIFEST_FILE = "MANIFEST.json"
VERIFY_ENV = "MISREWARD_VERIFY"  # "1": check reused stages' digests, not only their sizes
# Files of older versions that hold pickles (SB3's policy / checkpoint / piece zips, its pickled
# replay buffers): never loaded; a stage holding one is stale and is rebuilt.
STALE = ("*.zip", "*.pkl")
# What a load of a damaged file raises (numpy's zip and zlib errors, torch's unpickler, plain I/O)
LOAD_ERRORS = (OSError, ValueError, KeyError, IndexError, TypeError, EOFError, RuntimeError,
               zipfile.BadZipFile, zlib.error, pickle.UnpicklingError)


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


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def set_modes(path: Path) -> None:
    """Give ``path`` (a file, or a tree) the modes a plain ``open``/``mkdir`` would: temporary files
    and directories are created 0600/0700, and a stage half of those would be unreadable to the
    other users of a shared disk."""
    mask, path = _umask(), Path(path)
    os.chmod(path, (0o777 if path.is_dir() else 0o666) & ~mask)
    if path.is_dir():
        for top, dirs, files in os.walk(path):
            for d in dirs:
                os.chmod(os.path.join(top, d), 0o777 & ~mask)
            for f in files:
                if not os.path.islink(os.path.join(top, f)):
                    os.chmod(os.path.join(top, f), 0o666 & ~mask)


@contextmanager
def naming(path: Path) -> Iterator[None]:
    """An OSError raised without a path (a full disk's ENOSPC comes from a write, not an open)
    names ``path``, so that its one line says where the disk filled."""
    try:
        yield
    except OSError as e:
        if e.filename is None:
            e.filename = str(path)
        raise


@contextmanager
def atomic_file(path: Path, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path beside ``path`` to write; once the block ends without error it gets
    the umask's mode and is renamed over ``path`` (so readers never see half a file), else it is
    deleted. ``suffix`` is the temporary name's ending, for writers that append their own
    (SB3 ``.zip``, ``np.savez`` ``.npz``); the default ``.tmp`` matches no reader's glob."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=suffix)
    os.close(fd)
    try:
        with naming(path):
            yield Path(tmp)
        set_modes(Path(tmp))
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_json(path: Path, data: Any) -> None:
    """Write JSON atomically, so readers never see half a file."""
    with atomic_file(path) as tmp, open(tmp, "w") as f:
        json.dump(to_jsonable(data), f, indent=2, sort_keys=False)
        f.write("\n")


def _read_json(path: Path) -> Any:
    with open(path) as f:
        return json.load(f)


def read_json(path: Path) -> Any:
    """A JSON file; one of a finished stage's goes through ``stage_file``."""
    with stage_file(path, Path(path).name):
        return _read_json(path)


def stage_dir(root: Path, stage: str, config: Any) -> Path:
    return Path(root) / stage / config_hash(config)


def pieces_dir(directory: Path) -> Path:
    """Where an unfinished stage keeps its resumable work (``.HASH.pieces`` beside the stage)."""
    return Path(directory).parent / f".{Path(directory).name}.pieces"


PIECES_RECORD = "pieces.json"  # a pieces folder's record of the pieces trained, one entry each (``policy.pieces``)


def piece_file(pieces_dir: Path, k: int) -> Path:
    return Path(pieces_dir) / f"piece_{k:03d}.pt"


def finished_pieces(pieces_dir: Path, n_pieces: int) -> list[dict]:
    """The records of the pieces a member finished: a prefix of them, each with its file (a
    piece's record is written before its file)."""
    record = Path(pieces_dir) / PIECES_RECORD
    done = []
    for k, entry in enumerate(read_json(record)[:n_pieces] if record.exists() else []):
        if not piece_file(pieces_dir, k).exists():
            break
        done.append(entry)
    return done


def is_done(directory: Path) -> bool:
    return (Path(directory) / DONE_FILE).exists()


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _stage_files(directory: Path) -> list[Path]:
    skip = {DONE_FILE, MANIFEST_FILE, OWNER_FILE}
    return sorted(p for p in Path(directory).rglob("*") if p.is_file() and not p.is_symlink()
                  and p.relative_to(directory).as_posix() not in skip)


def write_manifest(directory: Path, config: Any, seconds: float | None = None) -> None:
    """The stage's files with sizes and digests, and, from ``run_stage``, how long its build took
    where (wall seconds of ``build`` in this process; ``benchmarks/stage_times.py`` sums them)."""
    directory = Path(directory)
    files = {p.relative_to(directory).as_posix(): {"size": p.stat().st_size, "sha256": _digest(p)}
             for p in _stage_files(directory)}
    built = {} if seconds is None else {"built": {"seconds": round(seconds, 3), "host": socket.gethostname(),
                                                  "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}}
    write_json(directory / MANIFEST_FILE, {"config_hash": config_hash(config), "files": files, **built})


def verify_requested() -> bool:
    return os.environ.get(VERIFY_ENV, "") not in ("", "0")


def stage_problem(directory: Path, digests: bool = False) -> str | None:
    """What is wrong with a finished stage directory, or None. Always checks that ``config.json``
    hashes to the directory's name, that no ``STALE`` file is there and that the manifest's files
    exist with their sizes; with ``digests``, their SHA-256 too, and a stage without a manifest
    (built before they existed) fails, being unverifiable; without, it is checked by its config alone."""
    directory = Path(directory)
    try:
        record = _read_json(directory / CONFIG_FILE)
        ok = isinstance(record, dict) and config_hash(record.get("config")) == directory.name
    except (OSError, ValueError) as e:
        return f"{CONFIG_FILE} is unreadable ({type(e).__name__})"
    if not ok:
        return f"{CONFIG_FILE} does not hash to the directory's name (edited or damaged)"
    if stale := next((p for pattern in STALE for p in sorted(directory.rglob(pattern))), None):
        return (f"it holds {stale.relative_to(directory)}, a pickle-bearing file of an older misreward, "
                f"which is never loaded")
    try:
        manifest = _read_json(directory / MANIFEST_FILE)
        files, named = dict(manifest["files"]), manifest["config_hash"]
    except FileNotFoundError:  # a stage from before manifests: its files cannot be verified
        return f"it has no {MANIFEST_FILE}, so its files cannot be verified" if digests else None
    except (OSError, ValueError, KeyError, TypeError):
        return f"{MANIFEST_FILE} is unreadable"
    if named != directory.name:
        return f"{MANIFEST_FILE} names another config"
    for rel, entry in files.items():
        path = directory / rel
        if not path.is_file():
            return f"{rel} is missing"
        if path.stat().st_size != entry["size"]:
            return f"{rel} has {path.stat().st_size} bytes, its manifest {entry['size']}"
        if digests and _digest(path) != entry["sha256"]:
            return f"{rel} differs from its SHA-256 in the manifest"
    return None


def move_aside(directory: Path) -> Path | None:
    """Rename a damaged stage to ``.HASH.bad-TIME`` beside it (kept for inspection); None when
    another process moved it first."""
    directory = Path(directory)
    aside = directory.with_name(f".{directory.name}.bad-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}")
    try:
        os.rename(directory, aside)
    except FileNotFoundError:
        return None
    return aside


class StageLoadError(MisrewardError):
    """``load_error``'s: the stage was checked already (and moved aside if damaged)."""


def owning_stage(path: Path) -> Path | None:
    """The finished stage directory that holds ``path`` (its folder, or one or two up: a stage's
    ``pieces/`` and ``checkpoints/``), or None."""
    for directory in list(Path(path).parents)[:3]:
        if is_done(directory) and (directory / CONFIG_FILE).exists():
            return directory
    return None


@contextmanager
def stage_file(path: Path, what: str) -> Iterator[None]:
    """Wrap a load of ``path``: when it fails and ``path`` is a finished stage's file, the error is
    ``load_error``'s (the stage verified, moved aside if damaged, one line saying to rerun); other
    files' errors go on as they were, for their readers' own messages."""
    try:
        yield
    except StageLoadError:
        raise
    except LOAD_ERRORS as e:  # MisrewardError too: a file that loads but fails its reader's checks
        if (stage := owning_stage(path)) is None:
            raise
        raise load_error(stage, what, e) from None


def load_error(directory: Path, what: str, error: BaseException) -> MisrewardError:
    """The one-line error for a load from ``directory`` that failed with ``error``. A finished
    stage is then checked in full: a damaged (or unverifiable) one is moved aside, so the
    rerun the message asks for rebuilds it; an intact one is left alone."""
    directory = Path(directory)
    reason = f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}".rstrip(": ")
    if isinstance(error, pickle.UnpicklingError):  # torch's own words advise loading it anyway
        reason = "it holds pickled Python objects beyond weights, which are never loaded"
    if not is_done(directory):
        return StageLoadError(f"cannot load {what} from {directory} ({reason})")
    problem = stage_problem(directory, digests=True)
    if problem is None:
        return StageLoadError(f"cannot load {what} from stage {directory} ({reason}), although its files match their "
                              f"manifest: it was written by an incompatible version; move it aside to rebuild it")
    aside = move_aside(directory)
    return StageLoadError(f"{what} in stage {directory} is damaged ({problem}); moved it aside to "
                          f"{aside.name if aside else 'a .bad- sibling'}: rerun the run or study that made it to rebuild it")


def run_stage(root: Path, stage: str, config: Any, build: Callable[[Path], None]) -> Path:
    """Return the finished directory of ``stage`` for ``config``, building it first if needed.

    ``build(tmp_dir)`` writes the stage's files into a fresh temporary directory, which is renamed
    into place only once complete (with its manifest); an interrupted build leaves nothing that
    looks finished. A finished stage that fails ``stage_problem`` is moved aside and rebuilt.
    """
    final = stage_dir(root, stage, config)
    if is_done(final):
        problem = stage_problem(final, digests=verify_requested())
        if problem is None:
            return final
        aside = move_aside(final)
        log.warning("stage %s/%s failed verification (%s); moved aside to %s, rebuilding it", stage, final.name,
                    problem, aside.name if aside else "a .bad- sibling")
    final.parent.mkdir(parents=True, exist_ok=True)
    with claimed(final, stage):
        if not is_done(final):
            return _build_stage(final, stage, config, build)
    return run_stage(root, stage, config, build)  # the process we waited for built it: checked as any reuse


def _build_stage(final: Path, stage: str, config: Any, build: Callable[[Path], None]) -> Path:
    remove_dead_builds(final)
    tmp = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.tmp-"))
    try:
        (tmp / OWNER_FILE).write_text(f"{socket.gethostname()} {os.getpid()}\n")
        write_json(tmp / CONFIG_FILE, {"stage": stage, "config": config})
        began = time.monotonic()
        with naming(final):
            build(tmp)
        (tmp / OWNER_FILE).unlink()
        write_manifest(tmp, config, time.monotonic() - began)
        (tmp / DONE_FILE).write_text("")
        set_modes(tmp)
        if is_done(final):  # another process finished the same stage meanwhile: keep theirs
            return final
        if final.exists():  # an unfinished leftover
            shutil.rmtree(final)
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return final


@contextmanager
def atomic_dir(final: Path, marker: str, what: str) -> Iterator[Path]:
    """Write a directory-valued output whole: yield a temporary sibling, and only once the block
    has filled it, swap it in for ``final``. An existing ``final`` is replaced only when it holds
    a previous output (its ``marker`` file) or nothing, so no other directory is ever lost; an
    interrupted write leaves the old output as it was."""
    final = Path(final)
    check(not final.exists() or final.is_dir(), f"{final} exists and is not a directory; give a directory path")
    check(not final.is_dir() or (final / marker).exists() or not any(final.iterdir()),
          f"{final} is a directory that holds something other than {what}; give a new or empty directory")
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.tmp-"))
    old = final.with_name(f".{final.name}.old-{os.getpid()}")
    try:
        with naming(final):
            yield tmp
        set_modes(tmp)
        if final.exists():
            os.rename(final, old)
        os.rename(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, someone else's
        return True
    return True


CLAIM_POLL_SECONDS = 1.0


@contextmanager
def claimed(final: Path, stage: str) -> Iterator[None]:
    """Hold the claim to build ``final`` (``.HASH.claim``: "host pid"), so that a second run into
    the same results root on this host waits for the first's stage instead of building it again.
    A claim whose pid no longer runs on this host is taken over; one from another host (a shared
    disk under Ray) is not waited on, as before: both build, and the first to finish is kept."""
    claim, host, said = final.parent / f".{final.name}.claim", socket.gethostname(), False
    while True:
        try:
            fd = os.open(claim, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                owner_host, pid = claim.read_text().split()
                alive = owner_host != host or _pid_alive(int(pid))
            except (OSError, ValueError):  # being written, or just released
                alive, owner_host = True, host
            if owner_host != host:
                yield
                return
            if not alive:
                claim.unlink(missing_ok=True)
                continue
            if is_done(final):
                yield
                return
            if not said:
                log.info("waiting for process %s, which is building stage %s/%s", pid, stage, final.name)
                said = True
            time.sleep(CLAIM_POLL_SECONDS)
            continue
        with os.fdopen(fd, "w") as f:
            f.write(f"{host} {os.getpid()}\n")
        break
    try:
        yield
    finally:
        claim.unlink(missing_ok=True)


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
