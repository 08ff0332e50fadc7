"""Low-level file handling shared by every writer: atomic writes, fsync, temporary names, SHA-256 fingerprints.

An atomic write goes to a temporary file next to its target (same folder, so the rename never crosses a file
system), which is then renamed over the target with :func:`os.replace`; on any failure, an interrupt included, the
temporary is removed and the target keeps its old content. A *durable* write also flushes the file to disk before
the rename and the folder entry after it, so that after a crash of the machine either the old or the new content is
there, never an empty file.

Temporary names are ``<stem>.tmp-<pid>-<host><suffix>`` (with a leading ``.`` when ``hidden``), where ``host`` is
the host name reduced to letters and digits: two processes, or two nodes on a shared file system, never write the
same temporary, the target's suffix is kept (writers that pick the format by suffix work), and the temporaries that
a killed process (``SIGKILL``, a machine going down) left behind can be found and removed
(:func:`remove_stale_temporaries`).

An advisory lock (:class:`FileLock`) keeps two processes from writing one output folder or
one file at once: ``<target>.lock`` is created with ``O_CREAT | O_EXCL`` and holds the pid, the host and the
command of its holder; it is removed when the holder ends (normally, by an exception or at interpreter exit). A
lock left by a killed process of this host (its pid no longer runs) is taken over; a live holder, or one of
another host (which cannot be checked from here), is an :class:`InUseError` naming the target and the holder.

Writes that fail for lack of space or any other :class:`OSError` are reported in one line naming the file
(:func:`reported_write_errors`, :class:`WriteError`); :func:`check_free_space` compares the free space of a
target's file system with an estimate of what a build will write, before it starts.

Fingerprints are hex SHA-256 digests: of a file's bytes (:func:`file_sha256`), of byte strings
(:func:`bytes_sha256`) and of a JSON-able object, dumped with sorted keys (:func:`json_sha256`).
"""

from __future__ import annotations

import atexit
import contextlib
import hashlib
import json
import os
import re
import shutil
import socket
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from stereo_lightning.errors import InputError

__all__ = [
    "FileLock",
    "InUseError",
    "PathLike",
    "WriteError",
    "atomic_path",
    "atomic_paths",
    "atomic_write_bytes",
    "atomic_write_text",
    "bytes_sha256",
    "check_free_space",
    "file_sha256",
    "fsync_dir",
    "fsync_file",
    "json_sha256",
    "lock_path",
    "release_locks",
    "remove_stale_temporaries",
    "reported_write_errors",
    "sampled_sha256",
    "stale_temporaries",
    "temporary_path",
]

PathLike = str | os.PathLike[str]

#: A :func:`temporary_path` name: optional ``.``, the target's stem, ``.tmp-<pid>[-<host>]``, the suffix.
_TEMPORARY = re.compile(
    r"(?P<hidden>\.)?(?P<stem>.+)\.tmp-(?P<pid>\d+)(?:-(?P<host>[A-Za-z0-9]*))?(?P<suffix>\.[^.]*)?"
)


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9]+", "", socket.gethostname())[:32]


def temporary_path(path: PathLike, *, suffix: str | None = None, hidden: bool = False) -> Path:
    """``<stem>.tmp-<pid>-<host><suffix>`` next to ``path``: where an atomic write writes before its rename.

    Args:
        path: the target file.
        suffix: the temporary's suffix (default: the target's).
        hidden: start the name with ``.`` (so that listings of the folder's outputs skip it).

    Returns:
        The temporary's path (in the target's folder).
    """
    target = Path(path)
    host = _host()
    end = target.suffix if suffix is None else suffix
    return target.with_name(f"{'.' if hidden else ''}{target.stem}.tmp-{os.getpid()}{'-' + host if host else ''}{end}")


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def stale_temporaries(folder: PathLike, stem: str | None = None, suffix: str | None = None) -> list[Path]:
    """The :func:`temporary_path` files in ``folder`` whose process no longer runs on this host.

    Temporaries of live processes, of this process and of other hosts (whose processes cannot be checked from here)
    are not stale.

    Args:
        folder: where the writes go.
        stem: only the temporaries of targets with this stem (``None``: any).
        suffix: only the temporaries with this suffix, e.g. ``".h5"`` (``None``: any).

    Returns:
        The stale temporaries, sorted.
    """
    root = Path(folder)
    if not root.is_dir():
        return []
    host, found = _host(), []
    for path in root.glob(f"*.tmp-*{suffix or ''}"):
        match = _TEMPORARY.fullmatch(path.name)
        if match is None or (match["host"] or "") != host:
            continue
        if (stem is not None and match["stem"] != stem) or (suffix is not None and (match["suffix"] or "") != suffix):
            continue
        pid = int(match["pid"])
        if pid != os.getpid() and not _process_alive(pid):
            found.append(path)
    return sorted(found)


def remove_stale_temporaries(folder: PathLike, stem: str | None = None, suffix: str | None = None) -> list[Path]:
    """Delete the :func:`stale_temporaries` of ``folder`` (a killed write cannot remove its own, which can be large).

    Args:
        folder: where the writes go.
        stem: only the temporaries of targets with this stem (``None``: any).
        suffix: only the temporaries with this suffix (``None``: any).

    Returns:
        The removed files.
    """
    removed = stale_temporaries(folder, stem, suffix)
    for path in removed:
        path.unlink(missing_ok=True)
    return removed


def fsync_file(path: PathLike) -> None:
    """Flush a written file to disk (before the rename that publishes it)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(path: PathLike) -> None:
    """Flush a folder's entries (after a rename), where the platform allows it."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory descriptors
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_paths(
    targets: Sequence[PathLike], *, durable: bool = True, hidden: bool = False, suffix: str | None = None
) -> Iterator[list[Path]]:
    """Write several files all or nothing: yields one :func:`temporary_path` per target to write to.

    The targets' folders are created first. When the block ends normally every temporary must exist; they are then
    renamed over their targets (after an fsync of each when ``durable``, and of each folder after the renames). When
    the block raises, or a temporary is missing, every temporary is removed and the targets keep their content.

    Args:
        targets: the files to write (distinct).
        durable: fsync the files before and their folders after the renames.
        hidden: hidden temporary names (see :func:`temporary_path`).
        suffix: the temporaries' suffix (default: each target's).

    Yields:
        The temporary paths, in the order of ``targets``.

    Raises:
        FileNotFoundError: the block left a temporary unwritten.
    """
    finals = [Path(t) for t in targets]
    temporaries = [temporary_path(t, suffix=suffix, hidden=hidden) for t in finals]
    try:
        for folder in dict.fromkeys(t.parent for t in finals):
            folder.mkdir(parents=True, exist_ok=True)
        yield temporaries
        for tmp, target in zip(temporaries, finals, strict=True):
            if not tmp.is_file():
                raise FileNotFoundError(f"{target}: the write produced no file")
            if durable:
                fsync_file(tmp)
        for tmp, target in zip(temporaries, finals, strict=True):
            os.replace(tmp, target)
    except BaseException:
        for tmp in temporaries:
            tmp.unlink(missing_ok=True)
        raise
    if durable:
        for folder in dict.fromkeys(t.parent for t in finals):
            fsync_dir(folder)


@contextlib.contextmanager
def atomic_path(
    target: PathLike, *, durable: bool = True, hidden: bool = False, suffix: str | None = None
) -> Iterator[Path]:
    """Write one file atomically through a path (for writers that take one: h5py, a compiler, ``np.save``).

    ``with atomic_path(out) as tmp: h5py.File(tmp, "w")...``: the block writes ``tmp``, which is renamed over
    ``target`` when it ends (see :func:`atomic_paths`).

    Args:
        target: the file to write.
        durable: fsync the file before and its folder after the rename.
        hidden: a hidden temporary name (see :func:`temporary_path`).
        suffix: the temporary's suffix (default: the target's).

    Yields:
        The temporary path.
    """
    with atomic_paths([target], durable=durable, hidden=hidden, suffix=suffix) as temporaries:
        yield temporaries[0]


def atomic_write_bytes(path: PathLike, data: bytes, *, durable: bool = True, hidden: bool = False) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`); returns ``path`` as a :class:`Path`."""
    target = Path(path)
    with atomic_path(target, durable=durable, hidden=hidden) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
    return target


def atomic_write_text(
    path: PathLike, text: str, *, durable: bool = True, hidden: bool = False, encoding: str = "utf-8"
) -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_path`); returns ``path`` as a :class:`Path`."""
    return atomic_write_bytes(path, text.encode(encoding), durable=durable, hidden=hidden)


def file_sha256(path: PathLike) -> str:
    """SHA-256 of a file's content (hex), read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def sampled_sha256(path: PathLike, block: int = 4096) -> str:
    """A cheap fingerprint of a large file: SHA-256 (hex) of its size and of its first, middle and last ``block`` bytes.

    It tells a truncated, extended or overwritten header / tail from the file that was written, reading 12 KiB.
    """
    size = os.path.getsize(path)
    h = hashlib.sha256(str(size).encode("ascii"))
    with open(path, "rb") as fh:
        for start in dict.fromkeys((0, max(0, size // 2 - block // 2), max(0, size - block))):
            fh.seek(start)
            h.update(fh.read(block))
    return h.hexdigest()


def bytes_sha256(*parts: bytes) -> str:
    """SHA-256 (hex) of the concatenation of ``parts``."""
    h = hashlib.sha256()
    for part in parts:
        h.update(part)
    return h.hexdigest()


def json_sha256(value: Any, *, default: Callable[[Any], Any] | None = None) -> str:
    """SHA-256 (hex) of ``json.dumps(value, sort_keys=True, default=default)`` in UTF-8.

    Args:
        value: a JSON-able object.
        default: how other objects are dumped (e.g. ``str``); ``None``: they raise :class:`TypeError`.
    """
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=default).encode("utf-8")).hexdigest()


# --------------------------------------------------------------------------------------------------------------
# Advisory locks
# --------------------------------------------------------------------------------------------------------------


class InUseError(InputError):
    """Another live process holds the lock of the folder or file this run would write."""


#: The locks this process holds (:func:`release_locks`).
_HELD: set[FileLock] = set()

#: Seconds an unreadable lock file (its holder between create and write) is waited for before it is taken over.
_UNREADABLE_LOCK_GRACE = 2.0


def lock_path(target: PathLike) -> Path:
    """``<target>.lock``: the lock file of a folder or file (next to it)."""
    path = Path(target)
    return path.with_name(f"{path.name}.lock")


def _secondary_rank() -> bool:
    """Whether this process is a non-zero rank of a distributed run (its rank 0 holds the locks)."""
    return any(os.environ.get(key, "0") not in ("", "0") for key in ("RANK", "LOCAL_RANK", "NODE_RANK", "SLURM_PROCID"))


def _read_lock(path: Path) -> dict[str, Any] | None:
    try:
        holder = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return holder if isinstance(holder, dict) and isinstance(holder.get("pid"), int) else None


class FileLock:
    """The advisory lock ``<target>.lock`` of one folder or file (module docstring); re-entrant in one process.

    Args:
        target: the folder or file to protect.
        what: the command or writer, for the message (e.g. ``"predict"``).
    """

    def __init__(self, target: PathLike, *, what: str) -> None:
        self.target, self.what = Path(target), what
        self.path = lock_path(target)
        self.held = False

    def acquire(self) -> FileLock:
        """Take the lock (taking over a dead holder's); returns ``self``.

        Raises:
            InUseError: a live process (or one of another host) holds it.
        """
        if self.held or _secondary_rank():
            return self
        with reported_write_errors(self.path, what=self.what):
            self.path.parent.mkdir(parents=True, exist_ok=True)
        content = json.dumps({"pid": os.getpid(), "host": _host(), "command": " ".join(sys.argv)[:500],
                              "started": time.strftime("%Y-%m-%dT%H:%M:%S")})
        for _ in range(50):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                seen = _read_lock(self.path)
                # unlinked only while it still holds what was judged stale: not another taker's fresh lock
                if self._stale(seen) and _read_lock(self.path) == seen:
                    self.path.unlink(missing_ok=True)
                continue
            except OSError as err:  # a read-only or missing file system
                raise WriteError(f"{self.what}: cannot create the lock {self.path} of {self.target}: "
                                 f"{os.strerror(err.errno) if err.errno else err}") from err
            try:
                os.write(fd, content.encode("utf-8"))
            finally:
                os.close(fd)
            self.held = True
            _HELD.add(self)
            atexit.register(self.release)
            return self
        raise InUseError(f"{self.what}: cannot take the lock {self.path} of {self.target}")  # pragma: no cover

    def _stale(self, holder: dict[str, Any] | None) -> bool:
        """Whether the existing lock (holding ``holder``) may be taken over; :class:`InUseError` for a live holder."""
        if holder is None:
            try:
                age = time.time() - self.path.stat().st_mtime
            except FileNotFoundError:
                return False
            if age > _UNREADABLE_LOCK_GRACE:
                return True
            time.sleep(0.1)
            return False
        pid, host = int(holder["pid"]), str(holder.get("host", ""))
        if host == _host() and (pid == os.getpid() or not _process_alive(pid)):
            return True  # a killed run's lock, or this process's own from an earlier run
        where = "this host" if host == _host() else f"host {host or '?'}"
        raise InUseError(f"{self.what}: {self.target} is being written by another process (pid {pid} on {where}, "
                         f"started {holder.get('started', '?')}: {str(holder.get('command', ''))[:120]}); nothing "
                         f"was done. Wait for it to end, or choose another path (the lock is {self.path}; delete it "
                         "only if that process is gone)")

    def release(self) -> None:
        """Remove the lock file if this object holds it."""
        if not self.held:
            return
        self.held = False
        _HELD.discard(self)
        holder = _read_lock(self.path)
        if holder is not None and holder.get("pid") == os.getpid() and holder.get("host") == _host():
            self.path.unlink(missing_ok=True)
        atexit.unregister(self.release)

    def __enter__(self) -> FileLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def release_locks() -> None:
    """Release every lock this process holds: a command run from Python that ended, also by an error.

    A lock held by a process that goes on (a notebook, a test session) would otherwise stop every other process
    until that one exits.
    """
    for lock in list(_HELD):
        lock.release()


# --------------------------------------------------------------------------------------------------------------
# Disk space and write errors
# --------------------------------------------------------------------------------------------------------------


class WriteError(InputError, OSError):
    """A file could not be written (a full disk, a read-only file system); the message names it (also an OSError)."""


def _size(num_bytes: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if num_bytes < 1024 or unit == "GiB":
            return f"{num_bytes:.0f} {unit}" if unit == "B" else f"{num_bytes:.1f} {unit}"
        num_bytes /= 1024
    return f"{num_bytes:.1f} TiB"  # pragma: no cover


def check_free_space(target: PathLike, needed: int, *, what: str) -> None:
    """Stop before a build when the file system of ``target`` has less than ``needed`` bytes free.

    Args:
        target: the file or folder to be written (its nearest existing folder is measured).
        needed: the estimate of what the build writes, in bytes.
        what: the command or writer, for the message.

    Raises:
        WriteError: not enough free space.
    """
    folder = Path(target).absolute()
    while not folder.is_dir() and folder != folder.parent:
        folder = folder.parent
    free = shutil.disk_usage(folder).free
    if needed > free:
        raise WriteError(f"{what}: {target} needs about {_size(needed)} but its file system ({folder}) has "
                         f"{_size(free)} free; nothing was written. Free some space or choose another path")


@contextlib.contextmanager
def reported_write_errors(target: PathLike, *, what: str) -> Iterator[None]:
    """Turn an :class:`OSError` of the block (e.g. ``ENOSPC``) into a one-line :class:`WriteError` naming ``target``.

    Use it around :func:`atomic_path` (which removes its temporary first). Errors of the user's input
    (:class:`~stereo_lightning.errors.InputError`, some of which are ``OSError``) pass unchanged.
    """
    try:
        yield
    except InputError:
        raise
    except OSError as err:
        reason = os.strerror(err.errno) if err.errno else str(err).splitlines()[0] if str(err) else type(err).__name__
        if "errno = 28" in str(err) or "No space left" in str(err):
            reason = os.strerror(28)
        raise WriteError(f"{what}: cannot write {target}: {reason}; the partial file was removed. Free some space "
                         "(or fix the file system) and rerun the same command") from err
