"""StereoTask: mask names, metric collections cloned per stage and mask, plain hyper-parameters, image examples."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from lightning.pytorch import Trainer
from lightning.pytorch.loggers import TensorBoardLogger

from stereo_lightning.callbacks import LogDisparityImages
from stereo_lightning.data import StereoPairDataModule
from stereo_lightning.losses import HingeLoss
from stereo_lightning.metrics import BadPixelRate, EndPointError
from stereo_lightning.models import MCCNNFast
from stereo_lightning.postprocess import StereoPipeline
from stereo_lightning.tasks import MatchingCostTask, PipelineTask
from stereo_lightning.tasks.base import MASKS, StereoTask, batch_mask, resolve_mask
from tests.data import fixtures


def test_mask_names_and_their_old_spellings() -> None:
    assert MASKS == ("all", "noc")
    assert [resolve_mask(m, "f") for m in ("all", "noc", "valid", "nonocc")] == ["all", "noc", "all", "noc"]
    with pytest.raises(ValueError, match="f: mask must be 'all', 'noc', 'valid' or 'nonocc', got 'occ'"):
        resolve_mask("occ", "f")
    with pytest.raises(ValueError, match="MatchingCostTask: mask must be"):
        MatchingCostTask(MCCNNFast(in_channels=1, num_layers=2, num_features=4), HingeLoss(),
                         val_mask="occluded")  # type: ignore[arg-type]
    batch = {"valid": torch.ones(1, 2, 2, dtype=torch.bool), "nonocc": torch.zeros(1, 2, 2, dtype=torch.bool),
             "full_valid": torch.ones(1, 4, 4, dtype=torch.bool)}
    assert batch_mask(batch, "all").all() and not batch_mask(batch, "noc").any()
    assert batch_mask(batch, "all", "full_").shape == (1, 4, 4)


class _Scores(StereoTask):
    def __init__(self, threshold: float = 1.0, network: torch.nn.Module | None = None) -> None:
        super().__init__(num_logged_images=1)
        self.save_plain_hyperparameters()
        self.configure_metrics({"bad": BadPixelRate(threshold=threshold), "epe": EndPointError()}, masks=MASKS)


def test_metric_collections_are_clones_per_stage_and_mask() -> None:
    task = _Scores(network=torch.nn.Linear(2, 2))
    assert sorted(task.metrics) == ["test_all", "test_noc", "val_all", "val_noc"]
    pred = torch.tensor([[[[0.0, 3.0]]]])
    target = torch.tensor([[[[0.5, 1.0]]]])
    valid = torch.ones(1, 1, 2, dtype=torch.bool)
    task.update_metrics("val", pred, target, valid, "all")
    task.update_metrics("val", pred, target, torch.tensor([[[True, False]]]), "noc")
    values = {k: float(v) for k, v in task.stage_metrics("val", "all").compute().items()}
    assert values == pytest.approx({"val/bad_all": 0.5, "val/epe_all": 1.25})
    assert float(task.stage_metrics("val", "noc").compute()["val/bad_noc"]) == 0.0
    # The other stage's clone has its own state.
    assert task.stage_metrics("test", "all")["bad"].update_count == 0  # type: ignore[index]


def test_hyperparameters_hold_plain_data_only(tmp_path: Path) -> None:
    task = _Scores(threshold=2.0, network=torch.nn.Linear(2, 2))
    assert dict(task.hparams) == {"threshold": 2.0} and dict(task.hparams_initial) == {"threshold": 2.0}
    network = MCCNNFast(in_channels=1, num_layers=2, num_features=4)
    matching = MatchingCostTask(network, HingeLoss(), val_mask="all")
    assert "network" not in matching.hparams and "loss" not in matching.hparams
    assert matching.hparams.val_mask == "all"
    pipeline = PipelineTask(network=network, pipeline=StereoPipeline.preset("kitti2015_fast"))
    assert "pipeline" not in pipeline.hparams and pipeline.hparams.memory_budget_gb == "auto"


def test_test_images_go_through_the_callback(tmp_path: Path) -> None:
    manifest = fixtures.make_manifest(tmp_path / "manifest")
    torch.manual_seed(0)
    task = PipelineTask(network=MCCNNFast(in_channels=1, num_layers=2, num_features=8),
                        pipeline=StereoPipeline.preset("kitti2015_fast"), num_logged_images=2)
    data = StereoPairDataModule(manifest=str(manifest), exclude="no GT")
    trainer = Trainer(accelerator="cpu", logger=TensorBoardLogger(str(tmp_path), name="tb"),
                      callbacks=[LogDisparityImages(threshold=3.0)], enable_progress_bar=False,
                      enable_checkpointing=False, enable_model_summary=False)
    trainer.test(task, datamodule=data)
    assert len(task.image_examples) == 2 and task.image_examples[0]["disp"].shape[0] == 1
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    (events,) = list((tmp_path / "tb").rglob("events.out.tfevents.*"))
    acc = EventAccumulator(str(events.parent), size_guidance={"images": 0})
    acc.Reload()
    assert sorted(acc.Tags()["images"]) == ["images/test/0", "images/test/1"]
    # Without the callback, the task logs no image.
    bare = tmp_path / "bare"
    Trainer(accelerator="cpu", logger=TensorBoardLogger(str(bare), name="tb"), enable_progress_bar=False,
            enable_checkpointing=False, enable_model_summary=False).test(task, datamodule=data)
    (events,) = list(bare.rglob("events.out.tfevents.*"))
    acc = EventAccumulator(str(events.parent), size_guidance={"images": 0})
    acc.Reload()
    assert acc.Tags()["images"] == []


def test_patch_size_is_the_networks_and_absent_without_one() -> None:
    from stereo_lightning.models import GlobalDisparityNetwork
    from stereo_lightning.tasks import GDNTask

    network = MCCNNFast(in_channels=1, num_layers=5, num_features=4)
    assert MatchingCostTask(network, HingeLoss()).patch_size == network.patch_size == 11
    assert PipelineTask(network=network).patch_size == 11
    assert GDNTask(GlobalDisparityNetwork(8)).patch_size == 9
    # No patch size: the CLI's link to the data module's patch_size is skipped (hasattr is false).
    assert not hasattr(_Scores(), "patch_size")


def test_the_optimizer_comes_from_the_injected_factories() -> None:
    from stereo_lightning.models.layers import LambdaScale
    from stereo_lightning.models.matching.resmatch import ResMatchFast

    task = MatchingCostTask(ResMatchFast(num_stacks=2, num_features=8), HingeLoss(), lambda_weight_decay=False)
    config = task.configure_optimizers()
    optimizer, scheduler = config["optimizer"], config["lr_scheduler"]
    assert isinstance(optimizer, torch.optim.SGD) and scheduler["interval"] == "epoch"
    lambdas = {id(m.weight) for m in task.network.modules() if isinstance(m, LambdaScale)}
    assert lambdas and [g["weight_decay"] for g in optimizer.param_groups] == [1e-4, 0.0]
    assert {id(p) for p in optimizer.param_groups[1]["params"]} == lambdas
    assert PipelineTask(network=MCCNNFast(in_channels=1, num_layers=2, num_features=4)).configure_optimizers() is None
