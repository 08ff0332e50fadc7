"""``last.ckpt`` holds the final step of every ``fit`` of the configs, while ``val/bad`` only gets worse."""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import pytest
import torch
from lightning.pytorch import LightningModule

from stereo_lightning.lightning_cli import main
from stereo_lightning.tasks.base import StereoTask

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
QUIET = ["--trainer.accelerator=cpu", "--trainer.enable_progress_bar=false", "--trainer.enable_model_summary=false",
         "--trainer.num_sanity_val_steps=0", "--trainer.logger.init_args.save_dir=logs"]
MATCHING = ["--config", str(CONFIGS / "quickstart.yaml"), "--model.network.init_args.num_features=8",
            "--data.num_pairs=5", "--data.height=40", "--data.width=80", "--data.max_disp=12",
            "--data.batch_size=16", "--data.max_val_pairs=1", "--data.extra_manifests=[]", "--data.num_workers=0",
            "--trainer.limit_val_batches=1"]
GDN = ["--config", str(CONFIGS / "gdn" / "base.yaml"),
       "--model.network=stereo_lightning.models.GlobalDisparityNetwork", "--model.network.num_disp=12",
       "--model.network.precision=fp32", "--data=tests.tasks.test_gdn_task._Data",
       "--trainer.logger.init_args.name=gdn"]
TASKS = {"MatchingCostTask": MATCHING, "GDNTask": GDN}


@pytest.fixture
def worsening_val_bad(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every validation logs a worse ``val/bad`` than the one before, so only the first one is the best."""
    worse = itertools.count(1)
    log = LightningModule.log

    def log_worse(self: LightningModule, name: str, value: Any, *args: Any, **kwargs: Any) -> None:
        if name == "val/bad":
            value = torch.tensor(float(next(worse)))
        log(self, name, value, *args, **kwargs)

    monkeypatch.setattr(StereoTask, "log", log_worse)


def last_step(cli: Any) -> int:
    """The global step in the run's ``last.ckpt``."""
    paths = {cb.last_model_path for cb in cli.trainer.checkpoint_callbacks if cb.last_model_path}
    assert len(paths) == 1, paths
    path = Path(paths.pop())
    assert path.name == "last.ckpt" and path.is_file()
    step = torch.load(path, map_location="cpu", weights_only=False)["global_step"]
    return int(step)


@pytest.mark.parametrize("task", sorted(TASKS))
def test_last_checkpoint_holds_the_final_step(task: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                              worsening_val_bad: None) -> None:
    """max_steps 11, validating every 4 steps with a worse val/bad each time: last.ckpt is at step 11, not 4."""
    monkeypatch.chdir(tmp_path)
    cli = main(["fit", *TASKS[task], *QUIET, "--trainer.max_steps=11", "--trainer.max_epochs=100",
                "--trainer.limit_train_batches=8", "--trainer.val_check_interval=4", "--trainer.max_time=null"])
    assert cli.trainer.global_step == 11
    assert last_step(cli) == 11
    best = cli.trainer.checkpoint_callback
    assert best.monitor == "val/bad" and float(best.best_model_score) == 1.0  # the best stayed the first validation
    assert torch.load(best.best_model_path, map_location="cpu", weights_only=False)["global_step"] == 4


def test_last_checkpoint_after_max_time(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        worsening_val_bad: None) -> None:
    """A fit stopped by max_time leaves last.ckpt at the step it stopped on."""
    monkeypatch.chdir(tmp_path)
    cli = main(["fit", *GDN, *QUIET, "--trainer.max_time={seconds: 3}", "--trainer.max_epochs=10000",
                "--trainer.val_check_interval=5"])
    assert cli.trainer.global_step > 0
    assert last_step(cli) == cli.trainer.global_step


def test_last_checkpoint_after_a_signal(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        worsening_val_bad: None) -> None:
    """A fit stopped by SIGTERM after step 7 (validated at 5, worse) leaves last.ckpt at step 7 in its one folder."""
    import signal

    monkeypatch.chdir(tmp_path)
    send = {"class_path": "tests.test_signals.SendSignal", "init_args": {"signum": int(signal.SIGTERM), "at": 6}}
    with pytest.raises(SystemExit) as stopped:
        main(["fit", *GDN, *QUIET, "--trainer.max_steps=100", "--trainer.val_check_interval=5",
              f"--trainer.callbacks+={json.dumps(send)}"])
    assert stopped.value.code == 128 + signal.SIGTERM
    folder = tmp_path / "logs" / "gdn" / "version_0" / "checkpoints"
    assert sorted(p.name for p in folder.glob("last*.ckpt")) == ["last.ckpt"]
    assert torch.load(folder / "last.ckpt", map_location="cpu", weights_only=False)["global_step"] == 7
