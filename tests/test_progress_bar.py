"""The training bar's total is what the fit will run: the time budget, or the steps it takes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from lightning.pytorch import Trainer
from lightning.pytorch.demos.boring_classes import BoringModel

from stereo_lightning.callbacks import BudgetProgressBar
from stereo_lightning.lightning_cli import main
from tests.tasks.test_last_checkpoint import GDN

BAR = ["--trainer.accelerator=cpu", "--trainer.enable_progress_bar=true", "--trainer.enable_model_summary=false",
       "--trainer.num_sanity_val_steps=0", "--trainer.logger.init_args.save_dir=logs"]


def fit(tmp_path: Path, **trainer: Any) -> BudgetProgressBar:
    bar = BudgetProgressBar()
    Trainer(accelerator="cpu", logger=False, enable_checkpointing=False, enable_model_summary=False,
            default_root_dir=tmp_path, callbacks=[bar], **trainer).fit(BoringModel())
    return bar


def test_a_bar_over_the_steps_max_steps_leaves(tmp_path: Path) -> None:
    """max_steps 7 inside an epoch of 10 batches: the bar counts to 7 (Lightning's default: 10)."""
    bar = fit(tmp_path, max_steps=7, max_epochs=5, limit_train_batches=10, limit_val_batches=0)
    assert bar.train_total == 7 == bar.train_progress_bar.total == bar.train_progress_bar.n


def test_a_bar_over_the_time_budget(tmp_path: Path) -> None:
    bar = fit(tmp_path, max_time={"seconds": 2}, max_epochs=-1, limit_train_batches=10, limit_val_batches=0)
    assert bar.train_total == 2 == bar.train_progress_bar.total
    assert bar.train_progress_bar.format_dict["postfix"].startswith("step=")


def test_the_cli_fit_stopped_by_time_shows_the_budget(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    """A config's fit with max_time (GDN, epochs of many batches): the bar is over the 3 s, not the epoch's batches."""
    monkeypatch.chdir(tmp_path)
    cli = main(["fit", *GDN, *BAR, "--trainer.max_time={seconds: 3}", "--trainer.max_epochs=1000"])
    bar = cli.trainer.progress_bar_callback
    assert isinstance(bar, BudgetProgressBar)
    assert bar.train_total == 3
    assert " 3/3 s, step=" in capsys.readouterr().out.replace("\r", "\n")


def test_a_bar_the_config_names_is_kept(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from lightning.pytorch.callbacks import RichProgressBar

    monkeypatch.chdir(tmp_path)
    cli = main(["fit", *GDN, *BAR, "--trainer.max_steps=1",
                "--trainer.callbacks+=lightning.pytorch.callbacks.RichProgressBar"])
    assert type(cli.trainer.progress_bar_callback) is RichProgressBar
