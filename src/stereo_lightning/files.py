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

Fingerprints are hex SHA-256 digests: of a file's bytes (:func:`file_sha256`), of byte strings
(:func:`bytes_sha256`) and of a JSON-able object, dumped with sorted keys (:func:`json_sha256`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import socket
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "PathLike",
    "atomic_path",
    "atomic_paths",
    "atomic_write_bytes",
    "atomic_write_text",
    "bytes_sha256",
    "file_sha256",
    "fsync_dir",
    "fsync_file",
    "json_sha256",
    "remove_stale_temporaries",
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
