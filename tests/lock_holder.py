"""A second process that holds a lock while a test runs (shared by the lock tests of outputs and builds)."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Literal

import pytest

ROOT = Path(__file__).resolve().parents[1]

Holder = Literal["predict", "build"]

#: How the second process takes the lock of ``argv[1]``: as ``predict`` does (``plan_run`` on its output folder) or
#: as a build does (``FileLock`` on the file it builds).
_TAKE_LOCK: dict[str, str] = {
    "predict": "from stereo_lightning.callbacks.run_record import plan_run\n"
               "plan = plan_run(sys.argv[1], {'model': 'other'})",
    "build": "from stereo_lightning.files import FileLock\n"
             "FileLock(sys.argv[1], what='build').acquire()",
}


@contextlib.contextmanager
def holding(how: Holder, target: Path) -> Iterator[subprocess.Popen[str]]:
    """Run a process that takes the lock of ``target`` the way ``how`` names, prints ``locked`` and waits on stdin.

    Yields the process once it holds the lock; kills it (if still running) when the block ends.
    """
    script = f"import sys\n{_TAKE_LOCK[how]}\nprint('locked', flush=True)\nsys.stdin.read()\n"
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-c", script, str(target)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "locked"
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def holder_fixture(how: Holder, name: str) -> Callable[..., Iterator[subprocess.Popen[str]]]:
    """A ``holder`` fixture: another process holding, the way ``how`` names, the lock of ``tmp_path / name``."""

    @pytest.fixture(name="holder")
    def holder(tmp_path: Path) -> Iterator[subprocess.Popen[str]]:
        with holding(how, tmp_path / name) as proc:
            yield proc

    return holder
