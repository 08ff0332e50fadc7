"""A second process that holds a lock while a test runs (shared by the lock tests of outputs and builds)."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def holding(script: str, target: Path) -> Iterator[subprocess.Popen[str]]:
    """Run ``script`` (which takes the lock of ``argv[1]``, prints ``locked`` and waits on stdin) on ``target``.

    Yields the process once it holds the lock; kills it (if still running) when the block ends.
    """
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
