"""StartCheckpoint: the WTA-equal start is a candidate of the checkpoint selection."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from lightning.pytorch import Trainer
from lightning.pytorch.callbacks import ModelCheckpoint

from stereo_lightning.callbacks import LastCheckpoint, StartCheckpoint
from stereo_lightning.callbacks.start_checkpoint import SELECTED_NAME, START_NAME, starts_as_wta
from stereo_lightning.errors import InputError
from stereo_lightning.models.gdn import GlobalDisparityNetwork
from stereo_lightning.postprocess.gdn import GDNSelector, read_refinement
from stereo_lightning.tasks.gdn import GDNTask
from tests.tasks.test_gdn_task import D, _Data


def test_starts_as_wta_tells_the_residual_start_from_the_paper_network() -> None:
    torch.manual_seed(0)
    assert starts_as_wta(GlobalDisparityNetwork(D, residual_scale=5.0, precision="fp32"))
    assert not starts_as_wta(GlobalDisparityNetwork(D, precision="fp32"))


def _fit(tmp_path: Path, network: GlobalDisparityNetwork, lr: float, epochs: int) -> tuple[StartCheckpoint, Path]:
    folder = tmp_path / "checkpoints"
    start = StartCheckpoint()
    best = ModelCheckpoint(dirpath=folder, monitor="val/bad", mode="min")
    trainer = Trainer(max_epochs=epochs, accelerator="cpu", logger=False, enable_progress_bar=False,
                      enable_model_summary=False, default_root_dir=tmp_path, num_sanity_val_steps=0,
                      callbacks=[best, LastCheckpoint(dirpath=folder), start])
    task = GDNTask(network, optimizer=lambda p: torch.optim.Adam(p, lr=lr), val_threshold=1.0)
    trainer.fit(task, datamodule=_Data())
    return start, folder


def test_an_untrained_residual_network_selects_the_start_with_the_refinement_off(tmp_path: Path) -> None:
    torch.manual_seed(0)
    network = GlobalDisparityNetwork(D, residual_scale=5.0, precision="fp32")
    initial = {k: v.clone() for k, v in network.state_dict().items()}
    start, folder = _fit(tmp_path, network, lr=0.0, epochs=1)  # lr 0: validation equals WTA, not better
    assert start.selected is not None and start.selected["kind"] == "start"
    assert start.selected["score"] == pytest.approx(start.selected["baseline"])
    assert (folder / START_NAME).is_file() and (folder / SELECTED_NAME).is_file()
    selector = GDNSelector.from_checkpoint(folder / SELECTED_NAME)
    for key, value in initial.items():
        assert torch.equal(selector.network.state_dict()[key], value), key
    refinement = read_refinement(folder / SELECTED_NAME)
    assert refinement is not None and refinement["enabled"] is False


def test_a_trained_network_is_kept_only_when_it_beats_wta_on_validation(tmp_path: Path) -> None:
    torch.manual_seed(0)
    start, folder = _fit(tmp_path, GlobalDisparityNetwork(D, residual_scale=5.0, precision="fp32"), lr=3e-3,
                         epochs=3)
    assert start.selected is not None
    beats = start.selected["baseline"] - start.selected["score"] > 0
    assert start.selected["kind"] == ("best" if beats else "start")
    source = Path(start.selected["source"])
    assert source.name != START_NAME if beats else source.name == START_NAME
    assert (folder / SELECTED_NAME).read_bytes() == source.read_bytes()


def test_a_network_that_does_not_start_as_wta_gets_no_start_checkpoint(tmp_path: Path) -> None:
    torch.manual_seed(0)
    start, folder = _fit(tmp_path, GlobalDisparityNetwork(D, precision="fp32"), lr=3e-3, epochs=1)
    assert start.start_path is None and not (folder / START_NAME).exists()
    assert start.selected is not None and start.selected["kind"] == "best"


def test_min_gain_must_be_a_non_negative_number() -> None:
    with pytest.raises(InputError, match="min_gain"):
        StartCheckpoint(min_gain=-1.0)
