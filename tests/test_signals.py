"""SIGINT / SIGTERM: every command stops after its current unit of work, keeps complete outputs, exits 128 + signal.

The subprocess tests start ``python -m stereo_lightning ...`` and signal it once its first output exists; the
in-process tests signal the process from a callback at a known batch, so their counts are exact.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
import torch
import yaml
from lightning.pytorch import Callback, LightningModule, Trainer
from torch.utils.data import Dataset

from stereo_lightning.cli import StereoLightningCLI, main
from stereo_lightning.io import read_image, read_pfm, write_image
from stereo_lightning.signals import StopRequested, StopSignals, check_stop, exit_on_stop
from tests.data import fixtures

ROOT = Path(__file__).resolve().parents[1]
TINY_NETWORK = {"class_path": "stereo_lightning.models.MCCNNFast",
                "init_args": {"in_channels": 1, "num_layers": 2, "num_features": 8}}
QUIET = {"accelerator": "cpu", "logger": False, "enable_progress_bar": False, "enable_model_summary": False}
MESSAGE = re.compile(r"^stereo-lightning: stopped by (SIGTERM|SIGINT) .*$", re.MULTILINE)


class SendSignal(Callback):
    """Send ``signum`` to this process when training step / prediction batch ``at`` starts."""

    def __init__(self, signum: int = int(signal.SIGTERM), at: int = 1) -> None:
        self.signum = signum
        self.at = at

    def on_train_batch_start(self, trainer: Trainer, pl_module: LightningModule, batch: Any, batch_idx: int) -> None:
        if trainer.global_step == self.at:
            os.kill(os.getpid(), self.signum)

    def on_predict_batch_start(self, trainer: Trainer, pl_module: LightningModule, batch: Any, batch_idx: int,
                               dataloader_idx: int = 0) -> None:
        if batch_idx == self.at:
            os.kill(os.getpid(), self.signum)

    def on_test_batch_start(self, trainer: Trainer, pl_module: LightningModule, batch: Any, batch_idx: int,
                            dataloader_idx: int = 0) -> None:
        if batch_idx == self.at:
            os.kill(os.getpid(), self.signum)


class SignalAt(Dataset[Any]):
    """Delegates to a dataset; sends ``signum`` to this process while item ``at`` is read; records the reads."""

    def __init__(self, base: Any, at: int | None, signum: int = int(signal.SIGTERM)) -> None:
        self.base, self.at, self.signum = base, at, signum
        self.read: list[int] = []

    def fingerprint(self) -> str:
        return str(self.base.fingerprint())

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, i: int) -> Any:
        self.read.append(i)
        if i == self.at:
            os.kill(os.getpid(), self.signum)
        return self.base[i]


# ------------------------------------------------------------------------------------------------------ fixtures
@pytest.fixture(autouse=True)
def sigint_not_ignored() -> Any:
    """These tests send SIGINT to this process; a launcher that ignores it (a shell's background job, ``nohup``)
    would make StopSignals leave it ignored, as it should in real runs, so each test starts from the default."""
    previous = signal.getsignal(signal.SIGINT)
    if previous is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def make_pairs(root: Path, count: int, shape: tuple[int, int] = (24, 48), family: str = "synthetic") -> Path:
    """A manifest of ``count`` pairs (one procedural pair under several ids); returns its path."""
    scene = fixtures.fixture_scene(7, shape=shape, max_disp=8)
    write_image(root / "files" / "left.png", fixtures.quantize8(scene["left"]))
    write_image(root / "files" / "right.png", fixtures.quantize8(scene["right"]))
    scenes = [{"id": f"pair{i:03d}", "family": family, "left": "files/left.png", "right": "files/right.png",
               "max_disp": 8} for i in range(count)]
    manifest = root / "scenes.json"
    manifest.write_text(json.dumps({"scenes": scenes}))
    return manifest


def predict_config(path: Path, callbacks: list[dict[str, Any]] | None = None) -> Path:
    config = {"trainer": {**QUIET, "callbacks": callbacks or []},
              "model": {"class_path": "stereo_lightning.tasks.PipelineTask",
                        "init_args": {"network": TINY_NETWORK,
                                      "pipeline": {"class_path": "stereo_lightning.postprocess.StereoPipeline"}}},
              "data": {"class_path": "stereo_lightning.data.StereoPairDataModule", "init_args": {"channels": 3}}}
    path.write_text(yaml.safe_dump(config))
    return path


def fit_config(path: Path, callbacks: list[dict[str, Any]] | None = None) -> Path:
    config = {"seed_everything": 0,
              "trainer": {"max_steps": 100000, "log_every_n_steps": 1, "limit_val_batches": 0,
                          "num_sanity_val_steps": 0, "accelerator": "cpu", "enable_progress_bar": False,
                          "enable_model_summary": False,
                          "logger": {"class_path": "lightning.pytorch.loggers.CSVLogger",
                                     "init_args": {"save_dir": "logs", "name": "stop"}},
                          "callbacks": [{"class_path": "lightning.pytorch.callbacks.ModelCheckpoint",
                                         "init_args": {"save_last": True}}, *(callbacks or [])]},
              "model": {"class_path": "stereo_lightning.tasks.MatchingCostTask",
                        "init_args": {"network": TINY_NETWORK,
                                      "loss": {"class_path": "stereo_lightning.losses.HingeLoss"}}},
              "data": {"class_path": "stereo_lightning.data.SyntheticPatchDataModule",
                       "init_args": {"num_pairs": 3, "height": 32, "width": 64, "max_disp": 8, "batch_size": 8,
                                     "max_val_pairs": 1}}}
    path.write_text(yaml.safe_dump(config))
    return path


def send_signal_callback(signum: signal.Signals, at: int) -> dict[str, Any]:
    return {"class_path": "tests.test_signals.SendSignal", "init_args": {"signum": int(signum), "at": at}}


def checkpoint_from(message: str) -> Path:
    found = re.search(r"resume with --ckpt_path (\S+)", message)
    assert found, message
    return Path(found.group(1))


def trained_steps(folder: Path) -> list[int]:
    """The steps logged with a training loss in a CSVLogger folder."""
    with open(folder / "metrics.csv", newline="") as fh:
        return [int(row["step"]) for row in csv.DictReader(fh) if row.get("train/loss")]


# --------------------------------------------------------------------------------------------------- subprocess
def spawn(args: list[str], cwd: Path) -> tuple[subprocess.Popen[bytes], Path]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), str(ROOT)])}
    log = cwd / "stderr.txt"
    with open(log, "wb") as err:
        # SIGINT as in a terminal's foreground job (a background job of a non-interactive shell ignores it)
        proc = subprocess.Popen([sys.executable, "-m", "stereo_lightning", *args], cwd=cwd, env=env,
                                stdout=subprocess.DEVNULL, stderr=err,
                                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    return proc, log


def signal_when(proc: subprocess.Popen[bytes], ready: Any, signum: signal.Signals, timeout: float = 120) -> int:
    """Wait until ``ready()`` (or the process ended), send ``signum``, return the exit status."""
    deadline = time.monotonic() + timeout
    while not ready() and proc.poll() is None:
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail("the command produced no output in time")
        time.sleep(0.02)
    assert proc.poll() is None, "the command finished before it could be signalled"
    proc.send_signal(signum)
    try:
        return proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail(f"the command did not stop within 60 s of {signum.name}")


def test_predict_stops_on_sigterm_after_the_current_pair(tmp_path: Path) -> None:
    total = 24
    manifest = make_pairs(tmp_path, total)
    out = tmp_path / "out"
    proc, log = spawn(["predict", "--config", str(predict_config(tmp_path / "tiny.yaml")),
                       "--data.manifest", str(manifest), "--output_dir", str(out)], tmp_path)
    code = signal_when(proc, lambda: any(out.glob("*.pfm")), signal.SIGTERM)
    stderr = log.read_text()
    assert code == 128 + signal.SIGTERM, stderr
    written = sorted(out.glob("*.pfm"))
    assert 0 < len(written) < total
    for path in written:  # complete, and each pair has both files
        assert read_pfm(path).shape == (24, 48)
        picture = read_image(path.with_suffix(".png"))  # the map, then its title and colour bar under it
        assert picture.ndim == 3 and picture.shape[0] > 24 and picture.shape[1] >= 48
    assert len(list(out.glob("*.png"))) == len(written) and not list(out.glob(".*"))
    lines = MESSAGE.findall(stderr)
    assert len(lines) == 1, stderr
    files = 2 * len(written)
    assert f"after {len(written)} of {total} pairs; the {files} files written to {out} are complete" in stderr


def test_sgbm_stops_on_sigint_with_status_130(tmp_path: Path) -> None:
    total = 300
    manifest = make_pairs(tmp_path, total, shape=(120, 200))
    out = tmp_path / "out"
    proc, log = spawn(["sgbm", "--manifest", str(manifest), "--include", ".", "--output_dir", str(out)], tmp_path)
    code = signal_when(proc, lambda: any(out.glob("*.pfm")), signal.SIGINT)
    stderr = log.read_text()
    assert code == 128 + signal.SIGINT, stderr
    written = sorted(out.glob("*.pfm"))
    assert 0 < len(written) < total
    assert all(read_pfm(p).shape == (120, 200) for p in written)
    assert re.search(rf"stopped by SIGINT after {len(written)} of {total} pairs; the {2 * len(written)} files",
                     stderr), stderr
    assert "Traceback" not in stderr


@pytest.mark.slow  # two fits, one in a fresh interpreter (about 30 s on a loaded 2-core machine)
def test_fit_on_sigterm_saves_a_checkpoint_that_resumes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    config = fit_config(tmp_path / "fit.yaml")
    logs = tmp_path / "logs" / "stop"
    proc, log = spawn(["fit", "--config", str(config)], tmp_path)
    code = signal_when(proc, lambda: (logs / "version_0" / "metrics.csv").is_file(), signal.SIGTERM)
    stderr = log.read_text()
    assert code == 128 + signal.SIGTERM, stderr
    assert len(MESSAGE.findall(stderr)) == 1, stderr
    ckpt = checkpoint_from(stderr)
    ckpt = ckpt if ckpt.is_absolute() else tmp_path / ckpt
    step = int(torch.load(ckpt, map_location="cpu", weights_only=False)["global_step"])
    assert step > 0
    assert f"after {step} training steps" in stderr
    # Resume in this process: two more steps, counted from the checkpoint's step.
    monkeypatch.chdir(tmp_path)
    cli = main(["fit", "--config", str(config), "--ckpt_path", str(ckpt), f"--trainer.max_steps={step + 2}"])
    assert cli.trainer.global_step == step + 2
    assert trained_steps(logs / "version_1")[0] >= step


# --------------------------------------------------------------------------------------------------- in process
def test_predict_in_process_stops_after_the_signalled_batch(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    before = signal.getsignal(signal.SIGINT)
    manifest = make_pairs(tmp_path, 6)
    config = predict_config(tmp_path / "tiny.yaml", [send_signal_callback(signal.SIGINT, at=2)])
    with pytest.raises(SystemExit) as stopped:
        main(["predict", "--config", str(config), "--data.manifest", str(manifest), "--output_dir", "out"])
    assert stopped.value.code == 130
    assert sorted(p.stem for p in (tmp_path / "out").glob("*.pfm")) == ["pair000", "pair001", "pair002"]
    err = capsys.readouterr().err
    assert "stopped by SIGINT after 3 of 6 pairs; the 6 files written to out are complete" in err
    assert signal.getsignal(signal.SIGINT) is before  # handlers restored


def test_fit_in_process_checkpoint_holds_the_step_it_stopped_after_and_resumes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    config = fit_config(tmp_path / "fit.yaml", [send_signal_callback(signal.SIGTERM, at=3)])
    with pytest.raises(SystemExit) as stopped:
        main(["fit", "--config", str(config)])
    assert stopped.value.code == 143
    err = capsys.readouterr().err
    ckpt = checkpoint_from(err)
    assert ckpt == Path("logs/stop/version_0/checkpoints/last.ckpt")
    assert "after 4 training steps (epoch 0)" in err  # the step during which the signal came was finished
    checkpoint = torch.load(ckpt, map_location="cpu", weights_only=False)
    assert checkpoint["global_step"] == 4
    assert checkpoint["loops"]["fit_loop"]["epoch_loop.batch_progress"]["total"]["completed"] >= 3
    # ``--ckpt_path <it>`` resumes from step 4: two more steps end at step 6.
    cli = main(["fit", "--config", str(config), "--ckpt_path", str(ckpt), "--trainer.max_steps=6"])
    assert cli.trainer.global_step == 6
    assert trained_steps(tmp_path / "logs" / "stop" / "version_1")[0] >= 4


def test_test_in_process_stops_without_results(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    manifest = fixtures.make_manifest(tmp_path / "manifest")
    config = predict_config(tmp_path / "tiny.yaml", [send_signal_callback(signal.SIGTERM, at=1)])
    with pytest.raises(SystemExit) as stopped:
        main(["test", "--config", str(config), "--data.manifest", str(manifest), "--data.exclude", "no GT",
              "--output_dir", "scores"])
    assert stopped.value.code == 143
    assert "stopped by SIGTERM after 2 of 4 batches of test; no results were written" in capsys.readouterr().err
    assert not (tmp_path / "scores" / "results.json").exists()


def test_patch_build_stops_between_images_and_leaves_no_file(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    from stereo_lightning.data.datasets.synthetic import SyntheticStereoDataset
    from stereo_lightning.data.patch_builder import build_patch_file

    data = SignalAt(SyntheticStereoDataset(num_pairs=4, height=32, width=48, max_disp=8, channels=1), at=1)
    out = tmp_path / "patches.h5"
    with pytest.raises(SystemExit) as stopped:
        exit_on_stop(lambda: build_patch_file(data, out, progress=False))
    assert stopped.value.code == 143 and data.read == [0, 1]
    assert f"after 2 of 4 images of {out}; no patch file was written" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []  # neither the file nor its temporary


def test_cost_patch_build_keeps_the_finished_shards_and_goes_on_from_them(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from stereo_lightning.data.cost_patches import read_cost_patch_info
    from tests.data.test_cost_patches import _build, _data

    out = tmp_path / "cost.h5"
    data = SignalAt(_data(num_pairs=4), at=1)
    with pytest.raises(SystemExit) as stopped:
        exit_on_stop(lambda: _build(out, data=data))
    assert stopped.value.code == 143 and not out.exists()
    err = capsys.readouterr().err
    assert "stopped by SIGTERM after 2 of 4 images; the shards of the images done are complete" in err
    again = SignalAt(_data(num_pairs=4), at=None)
    _build(out, data=again)
    assert again.read == [2, 3] and read_cost_patch_info(out)["num_images"] == 4


def test_signal_during_the_last_unit_still_exits_with_the_signal_status(capsys: pytest.CaptureFixture[str]) -> None:
    def command() -> str:
        os.kill(os.getpid(), signal.SIGTERM)
        return "done"

    with pytest.raises(SystemExit) as stopped:
        exit_on_stop(command)
    assert stopped.value.code == 143
    assert "stopped by SIGTERM after the command had finished its work" in capsys.readouterr().err


def test_tool_loop_stops_at_check_stop_and_nested_calls_print_once(capsys: pytest.CaptureFixture[str]) -> None:
    done: list[int] = []

    def tool() -> None:
        for i in range(5):
            check_stop(f"after {i} of 5 items; rerun")
            done.append(i)
            if i == 1:
                os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(SystemExit) as stopped:
        exit_on_stop(lambda: exit_on_stop(tool))  # a tool calling main() again
    assert stopped.value.code == 130 and done == [0, 1]
    err = capsys.readouterr().err
    assert err.count("stereo-lightning: stopped by SIGINT after 2 of 5 items; rerun") == 1


def test_a_second_signal_stops_at_once() -> None:
    before = signal.getsignal(signal.SIGINT)
    with StopSignals() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.signum == signal.SIGINT
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.1)  # the handler runs between bytecodes
    assert signal.getsignal(signal.SIGINT) is before


def test_an_ignored_signal_stays_ignored() -> None:
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with StopSignals() as stop:
            assert not stop.handles(signal.SIGINT) and stop.handles(signal.SIGTERM)
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


def test_stop_requested_is_not_swallowed_by_except_exception() -> None:
    with StopSignals():
        os.kill(os.getpid(), signal.SIGTERM)
        with pytest.raises(StopRequested):
            try:
                check_stop("after 0 of 1")
            except Exception:  # what a careless caller would write
                pytest.fail("StopRequested was caught as an Exception")


# ------------------------------------------------------------------------------------------------------- SLURM
SLURM_ENV = {"SLURM_NTASKS": "1", "SLURM_JOB_NAME": "train", "SLURM_JOB_ID": "4242", "SLURM_NODELIST": "node1",
             "SLURM_PROCID": "0", "SLURM_LOCALID": "0", "SLURM_NODEID": "0"}


def _sigterm_handlers() -> list[Any]:
    handler = signal.getsignal(signal.SIGTERM)
    return list(getattr(handler, "signal_handlers", [handler]))


@pytest.mark.parametrize("slurm", [True, False], ids=["slurm-auto-requeue", "no-slurm"])
def test_slurm_auto_requeue_keeps_lightnings_signal_handlers(slurm: bool, tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    from lightning.fabric.plugins.environments.slurm import SLURMEnvironment

    monkeypatch.chdir(tmp_path)
    for key in [k for k in os.environ if k.startswith("SLURM_")]:
        monkeypatch.delenv(key)
    if slurm:
        for key, value in SLURM_ENV.items():
            monkeypatch.setenv(key, value)
    manifest = make_pairs(tmp_path, 2)
    config = predict_config(tmp_path / "tiny.yaml")
    with StopSignals() as stop:
        cli = StereoLightningCLI(args=["--config", str(config), "--data.manifest", str(manifest)],
                                 run=False)
        connector = cli.trainer._signal_connector
        environment = cli.trainer._accelerator_connector.cluster_environment
        assert isinstance(environment, SLURMEnvironment) is slurm
        assert stop.handles(signal.SIGINT)
        assert stop.handles(signal.SIGTERM) is not slurm
        connector.register_signal_handlers()  # what Trainer._run does
        try:
            handlers = _sigterm_handlers()
            assert connector._sigterm_notifier_fn in handlers
            if slurm:  # Lightning's requeue handler, and no SIGTERM handler of ours
                assert (connector._sigterm_handler_fn in handlers) and (stop._handle not in handlers)
                requeue = signal.getsignal(environment.requeue_signal or signal.SIGUSR1)
                assert connector._slurm_sigusr_handler_fn in requeue.signal_handlers  # type: ignore[union-attr]
            else:  # ours runs after Lightning's notifier
                assert stop._handle in handlers and connector._sigterm_handler_fn not in handlers
        finally:
            connector.teardown()
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
