"""Atomic writes, temporary names, stale temporaries and digests of ``stereo_lightning.files``."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from stereo_lightning import files


def _dead_pid() -> int:
    """The pid of a process that has exited (and been reaped)."""
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True,
                          check=True)
    return int(proc.stdout)


def test_temporary_path_names_the_process_and_host(tmp_path: Path) -> None:
    tmp = files.temporary_path(tmp_path / "patches.h5")
    host = files._host()
    assert tmp.parent == tmp_path
    assert tmp.name == f"patches.tmp-{os.getpid()}{'-' + host if host else ''}.h5"
    assert files.temporary_path(tmp_path / "a.pfm", hidden=True).name.startswith(".a.tmp-")
    assert files.temporary_path(tmp_path / "a.hdf5", suffix=".h5").suffix == ".h5"


def test_atomic_write_replaces_the_file(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "out.txt"
    assert files.atomic_write_text(target, "one") == target
    files.atomic_write_bytes(target, b"two", hidden=True)
    assert target.read_bytes() == b"two"
    assert os.listdir(target.parent) == ["out.txt"]
    assert target.stat().st_mode & 0o044  # the usual permissions, not those of a private temporary


def test_a_failure_mid_write_leaves_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "keep.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="mid-write"), files.atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("mid-write")
    assert target.read_bytes() == b"old" and os.listdir(tmp_path) == ["keep.bin"]

    def fail(src: str, dst: str) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        files.atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"old" and os.listdir(tmp_path) == ["keep.bin"]


def test_atomic_paths_write_all_or_nothing(tmp_path: Path) -> None:
    first, second = tmp_path / "a.txt", tmp_path / "b.txt"
    first.write_text("old a")
    with pytest.raises(FileNotFoundError, match="produced no file"), files.atomic_paths([first, second]) as tmps:
        tmps[0].write_text("new a")  # the second is never written
    assert first.read_text() == "old a" and sorted(os.listdir(tmp_path)) == ["a.txt"]
    with files.atomic_paths([first, second], durable=False, hidden=True) as tmps:
        assert all(t.name.startswith(".") for t in tmps)
        for tmp, text in zip(tmps, ("new a", "new b"), strict=True):
            tmp.write_text(text)
    assert (first.read_text(), second.read_text()) == ("new a", "new b")


def test_stale_temporaries_are_those_of_dead_processes_on_this_host(tmp_path: Path) -> None:
    dead = _dead_pid()
    mine = files.temporary_path(tmp_path / "data.h5")
    stale = tmp_path / mine.name.replace(f".tmp-{os.getpid()}", f".tmp-{dead}")
    hidden = tmp_path / f".{stale.name}".replace("data.", "pair.")
    other_host = tmp_path / f"data.tmp-{dead}-someothernode.h5"
    other_suffix = stale.with_suffix(".pfm")
    live = tmp_path / mine.name.replace(f".tmp-{os.getpid()}", f".tmp-{os.getppid()}")
    for path in (mine, stale, hidden, other_host, other_suffix, live, tmp_path / "data.h5"):
        path.write_bytes(b"x")
    assert files.stale_temporaries(tmp_path, "data", ".h5") == [stale]
    assert files.stale_temporaries(tmp_path, suffix=".h5") == sorted([stale, hidden])
    assert files.remove_stale_temporaries(tmp_path) == sorted([stale, hidden, other_suffix])
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in (mine, other_host, live,
                                                                                  tmp_path / "data.h5"))
    assert files.stale_temporaries(tmp_path / "missing") == []


def test_digests_are_stable(tmp_path: Path) -> None:
    path = tmp_path / "w.bin"
    data = bytes(range(256)) * 5000  # more than one read block
    path.write_bytes(data)
    assert files.file_sha256(path) == hashlib.sha256(data).hexdigest()
    assert files.bytes_sha256(b"ab", b"c") == hashlib.sha256(b"abc").hexdigest()
    value = {"b": [1, 2.5, None], "a": "x"}
    assert files.json_sha256(value) == hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()
    # Pinned: fingerprints stored in files and run records stay valid.
    assert files.json_sha256(value) == "b649bb117135db06f8230f303b8eee17689cf4ec3a9d3052fa3964c2b941e68c"
    assert files.json_sha256({"a": "x", "b": [1, 2.5, None]}) == files.json_sha256(value)  # key order is irrelevant
    with pytest.raises(TypeError):
        files.json_sha256({"p": Path("x")})
    assert files.json_sha256({"p": Path("x")}, default=str) == files.json_sha256({"p": "x"})
