"""Building cost-patch and patch files (and predict's outputs) on a full disk, or while another process builds."""

from __future__ import annotations

import errno
import os
import subprocess
from collections import namedtuple
from collections.abc import Callable
from pathlib import Path
from typing import Any

import h5py
import pytest

import stereo_lightning.callbacks.writer as writer_module
from stereo_lightning import files
from stereo_lightning.callbacks import DisparityWriter
from stereo_lightning.cli_errors import run_reporting_errors
from stereo_lightning.data.cost_patches import cost_patch_file_status
from stereo_lightning.data.patch_builder import build_patch_file
from tests.data.test_cost_patches import _build
from tests.data.test_patch_builder import PairList, shifted_pair
from tests.lock_holder import holder_fixture
from tests.test_predict_cli import prediction

REPO = Path(__file__).resolve().parents[2]
Usage = namedtuple("Usage", "total used free")


def _patch_samples() -> PairList:
    return PairList([shifted_pair(24, 40, 3, 0, "a"), shifted_pair(20, 36, 5, 1, "b")])


BUILDS: dict[str, Callable[[Path], Any]] = {
    "cost patches": lambda path: _build(path),
    "patches": lambda path: build_patch_file(_patch_samples(), path, channels=1, progress=False),
}


def _exit_line(build: Callable[[], Any], capsys: pytest.CaptureFixture[str]) -> str:
    """Run ``build`` as the command line does; its exit status must be 2 and its report one line."""
    with pytest.raises(SystemExit) as stop:
        run_reporting_errors(build)
    assert stop.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def _temporaries(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if ".tmp-" in p.name]


@pytest.mark.parametrize("kind", list(BUILDS))
def test_a_build_larger_than_the_free_space_stops_before_writing(
    kind: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "c.h5"
    monkeypatch.setattr(files.shutil, "disk_usage", lambda folder: Usage(10**9, 10**9 - 1000, 1000))
    line = _exit_line(lambda: BUILDS[kind](path), capsys)
    assert f"{tmp_path / 'c.'}" in line and " needs about " in line and "has 1000 B free" in line
    assert not path.exists() and not _temporaries(tmp_path)
    assert not [p for p in tmp_path.rglob("*.h5")]  # no shard either
    assert not files.lock_path(path).exists()


@pytest.mark.parametrize("kind", list(BUILDS))
def test_enospc_while_writing_names_the_file_and_removes_the_temporary(
    kind: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "c.h5"
    real = h5py.File

    def full_disk(name: Any, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
        if mode == "w":
            Path(name).write_bytes(b"\0" * 4096)  # the half-written file a full disk leaves ...
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(name))  # ... then the failure
        return real(name, mode, *args, **kwargs)

    monkeypatch.setattr(h5py, "File", full_disk)
    line = _exit_line(lambda: BUILDS[kind](path), capsys)
    assert "cannot write " in line and "No space left on device" in line and str(tmp_path) in line
    monkeypatch.setattr(h5py, "File", real)
    assert not _temporaries(tmp_path) and not path.exists()
    assert not files.lock_path(path).exists()
    BUILDS[kind](path)  # once there is space, the same command builds it
    assert path.is_file() and (kind != "cost patches" or cost_patch_file_status(path) == "current")


def test_enospc_while_writing_a_prediction_names_the_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    writer = DisparityWriter(str(tmp_path))

    def full_disk(path: Path, array: Any) -> Path:
        Path(path).write_bytes(b"partial")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(writer_module, "write_pfm", full_disk)
    line = _exit_line(lambda: writer.write_prediction(prediction()), capsys)
    assert f"cannot write {tmp_path / 'scene.pfm'}: No space left on device" in line
    assert list(tmp_path.iterdir()) == []


#: Another process building (holding the lock of) ``tmp_path / "c.h5"``.
holder = holder_fixture("build", "c.h5")


@pytest.mark.parametrize("kind", list(BUILDS))
def test_a_file_being_built_by_another_process_is_not_built_twice(
    kind: str, tmp_path: Path, holder: subprocess.Popen[str], capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "c.h5"
    line = _exit_line(lambda: BUILDS[kind](path), capsys)
    assert f"{path} is being written by another process (pid {holder.pid}" in line
    assert not [p for p in tmp_path.rglob("*.h5")]  # no image was computed
    holder.kill()
    holder.wait()
    BUILDS[kind](path)  # the killed holder's lock is taken over
    assert path.is_file() and not files.lock_path(path).exists()
