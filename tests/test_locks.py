"""The advisory lock of output folders and built files (``stereo_lightning.files.FileLock``) and its users."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from stereo_lightning import files
from stereo_lightning.callbacks.run_record import plan_run
from stereo_lightning.cli import main
from stereo_lightning.cli_errors import run_reporting_errors
from stereo_lightning.errors import InputError
from tests.data import fixtures
from tests.lock_holder import holder_fixture
from tests.test_predict_cli import write_config

ROOT = Path(__file__).resolve().parents[1]

#: A second process holding the lock of ``tmp_path / "out"`` as ``predict`` does.
holder = holder_fixture("predict", "out")


def _dead_pid() -> int:
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True,
                          check=True)
    return int(done.stdout)


def test_a_live_holder_stops_the_second_writer(tmp_path: Path, holder: subprocess.Popen[str]) -> None:
    out = tmp_path / "out"
    with pytest.raises(files.InUseError, match=rf"{out} is being written by another process \(pid {holder.pid} "):
        files.FileLock(out, what="predict").acquire()
    assert isinstance(files.InUseError("x"), InputError)


def test_a_dead_holders_lock_is_taken_over_and_released(tmp_path: Path) -> None:
    target = tmp_path / "cache.h5"
    lock = files.lock_path(target)
    lock.write_text(json.dumps({"pid": _dead_pid(), "host": files._host(), "command": "killed"}))
    with files.FileLock(target, what="build-patches") as held:
        assert json.loads(lock.read_text())["pid"] == os.getpid() and held.held
    assert not lock.exists()
    with pytest.raises(RuntimeError, match="boom"), files.FileLock(target, what="build-patches"):
        raise RuntimeError("boom")
    assert not lock.exists()  # released on an exception too


def test_a_lock_of_another_host_is_not_taken_over(tmp_path: Path) -> None:
    lock = files.lock_path(tmp_path / "out")
    lock.write_text(json.dumps({"pid": 1, "host": "elsewhere", "command": "predict"}))
    with pytest.raises(files.InUseError, match="pid 1 on host elsewhere"):
        files.FileLock(tmp_path / "out", what="predict").acquire()
    assert lock.exists()


def test_a_run_plan_holds_the_lock_until_released(tmp_path: Path) -> None:
    plan = plan_run(tmp_path / "out", {"model": "a"})
    assert files.lock_path(tmp_path / "out").is_file()
    plan.release()
    assert not files.lock_path(tmp_path / "out").exists()


def test_a_second_predict_on_a_locked_folder_stops_before_any_work(
    tmp_path: Path, holder: subprocess.Popen[str], monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)
    manifest = fixtures.make_manifest(tmp_path / "data")
    config = write_config(tmp_path / "tiny.yaml")
    out = tmp_path / "out"
    args = ["predict", "--config", str(config), "--data.manifest", str(manifest), "--data.include", "kit_a",
            "--output_dir", str(out)]
    with pytest.raises(SystemExit) as stop:
        run_reporting_errors(lambda: main(args))
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{out} is being written by another process (pid {holder.pid}" in err[0]
    assert not out.exists() or not list(out.rglob("*.pfm"))  # nothing computed
    holder.kill()  # a killed run leaves its lock behind ...
    holder.wait()
    assert files.lock_path(out).is_file()
    main(args)  # ... which the next run takes over
    assert (out / "kit_a.pfm").is_file() and not files.lock_path(out).exists()


def test_a_predict_that_fails_in_process_releases_its_lock(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    config = write_config(tmp_path / "tiny.yaml")
    out = tmp_path / "out"
    with pytest.raises(InputError, match=r"missing\.json"):
        main(["predict", "--config", str(config), "--data.manifest", str(tmp_path / "missing.json"),
              "--output_dir", str(out)])
    assert not files.lock_path(out).exists()  # another process may write the folder now


def test_sgbm_on_a_locked_folder_stops_before_any_work(tmp_path: Path, holder: subprocess.Popen[str]) -> None:
    from stereo_lightning.tools.sgbm import sgbm

    manifest = fixtures.make_manifest(tmp_path / "data")
    out = tmp_path / "out"
    with pytest.raises(files.InUseError, match=rf"{out} is being written by another process \(pid {holder.pid} "):
        sgbm(manifest=str(manifest), include="kit_a", output_dir=str(out))
    assert not out.exists() or not list(out.rglob("*.pfm"))


def test_the_other_ranks_of_a_distributed_run_leave_the_lock_to_rank_0(tmp_path: Path,
                                                                       holder: subprocess.Popen[str],
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("LOCAL_RANK", "1")  # a DDP child of the holder: it works for rank 0, which holds the lock
    lock = files.FileLock(tmp_path / "out", what="predict").acquire()
    assert not lock.held and json.loads(files.lock_path(tmp_path / "out").read_text())["pid"] == holder.pid
