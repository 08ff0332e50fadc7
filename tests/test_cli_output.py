"""What a command prints: its own lines, not Lightning's banners and tips (unless ``--verbose``)."""

from __future__ import annotations

import re
from pathlib import Path

from tests.tasks.test_last_checkpoint import MATCHING
from tests.test_cli_errors import run_cli
from tests.test_predict_cli import write_config

#: What Lightning prints around a run that is no part of its result.
LIGHTNING_NOISE = re.compile(r"GPU available|TPU available|💡|litlogger|litmodels|[Ss]eed set to|was configured so|"
                             r"does not have many workers|LeafSpec")


def test_a_missing_manifest_prints_one_line(tmp_path: Path) -> None:
    """The error is the only line: the input is checked before the trainer (and its banners) exists."""
    config = write_config(tmp_path / "tiny.yaml")
    args = ["predict", "--config", str(config), "--data.manifest", str(tmp_path / "missing.json"), "--output_dir",
            str(tmp_path / "out")]
    result = run_cli(args, tmp_path)
    assert result.returncode == 2
    assert result.stderr.splitlines() == [f"stereo-lightning: error: StereoPairDataModule: manifest "
                                          f"{tmp_path / 'missing.json'} not found"]
    assert result.stdout == ""
    verbose = run_cli([*args, "--verbose"], tmp_path)  # Lightning's own lines come back, the error stays last
    assert verbose.returncode == 2
    assert "Seed set to" in verbose.stdout + verbose.stderr
    assert "GPU available" not in verbose.stdout + verbose.stderr  # no trainer was built
    assert verbose.stderr.splitlines()[-1] == result.stderr.strip()


def test_a_fit_prints_no_banner_or_tip(tmp_path: Path) -> None:
    result = run_cli(["fit", *MATCHING, "--trainer.max_steps=2", "--trainer.limit_train_batches=2",
                      "--trainer.accelerator=cpu", "--trainer.enable_progress_bar=false",
                      "--trainer.logger.init_args.save_dir=logs"], tmp_path)
    assert result.returncode == 0, result.stderr
    assert not LIGHTNING_NOISE.search(result.stdout + result.stderr), result.stdout + result.stderr
    verbose = run_cli(["fit", *MATCHING, "--trainer.max_steps=1", "--trainer.limit_train_batches=1",
                       "--trainer.accelerator=cpu", "--trainer.enable_progress_bar=false", "--verbose",
                       "--trainer.logger.init_args.save_dir=logs"], tmp_path)
    assert verbose.returncode == 0, verbose.stderr
    assert "GPU available" in verbose.stdout + verbose.stderr
