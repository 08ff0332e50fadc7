"""MatchingCostTask: a short fit lowers the loss, checkpoints reload, the CLI wires everything, DDP runs."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch
from lightning.pytorch import Trainer, seed_everything

from stereo_lightning.cli import main
from stereo_lightning.data import SyntheticPatchDataModule
from stereo_lightning.data.patches import PatchAugmentation
from stereo_lightning.losses import HingeLoss
from stereo_lightning.models import LambdaResMatch, MCCNNFast
from stereo_lightning.tasks import MatchingCostTask

SYNTH = {"num_pairs": 6, "height": 48, "width": 96, "max_disp": 16}


def _datamodule(tmp_path: Path, **kwargs) -> SyntheticPatchDataModule:
    defaults = dict(
        **SYNTH,
        patch_file=str(tmp_path / "patches.h5"),
        batch_size=32,
        max_val_pairs=1,
        augmentation=PatchAugmentation.none(),
        patch_size=9,
    )
    defaults.update(kwargs)
    return SyntheticPatchDataModule(**defaults)


def _sgd(params):
    return torch.optim.SGD(params, lr=0.01, momentum=0.9)


def test_short_fit_lowers_loss_and_reloads(tmp_path: Path) -> None:
    seed_everything(0)
    task = MatchingCostTask(MCCNNFast(in_channels=1, num_layers=4, num_features=16), HingeLoss(margin=0.2),
                            optimizer=_sgd, val_threshold=3.0, val_mask="valid")
    dm = _datamodule(tmp_path)
    dm.prepare_data()
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))

    def loss_on(batch):
        task.eval()
        with torch.no_grad():
            b = batch["left"].shape[0]
            out = task.network(torch.cat([batch["left"], batch["left"]]), torch.cat([batch["pos"], batch["neg"]]))
            return float(task.loss({k: v[:b] for k, v in out.items()}, {k: v[b:] for k, v in out.items()})["loss"])

    before = loss_on(batch)
    trainer = Trainer(max_epochs=2, accelerator="cpu", logger=False, enable_progress_bar=False,
                      default_root_dir=tmp_path, limit_train_batches=40, num_sanity_val_steps=0)
    trainer.fit(task, datamodule=dm)
    after = loss_on(batch)
    assert after < 0.7 * before, (before, after)
    assert "val/bad" in trainer.callback_metrics
    assert 0.0 <= float(trainer.callback_metrics["val/bad"]) <= 100.0

    ckpt = tmp_path / "task.ckpt"
    trainer.save_checkpoint(ckpt)
    reloaded = MatchingCostTask.load_from_checkpoint(
        ckpt, network=MCCNNFast(in_channels=1, num_layers=4, num_features=16), loss=HingeLoss()
    )
    for p, q in zip(task.network.parameters(), reloaded.network.parameters(), strict=True):
        torch.testing.assert_close(p, q)


def test_training_step_skips_huge_loss_and_raises_on_nan() -> None:
    task = MatchingCostTask(MCCNNFast(num_layers=4, num_features=8), HingeLoss(), skip_loss_above=0.0)
    batch = {k: torch.randn(4, 1, 9, 9) for k in ("left", "pos", "neg")}
    assert task.training_step(batch, 0) is None  # every loss >= 0 is "too large" here
    batch["left"][0, 0, 0, 0] = float("nan")
    task.hparams.skip_loss_above = 100.0
    with pytest.raises(FloatingPointError, match="non-finite"):
        task.training_step(batch, 0)


def test_lambda_weight_decay_switch() -> None:
    net = LambdaResMatch(head="fast", num_stacks=2, inner_blocks=2, num_features=8)
    for flag, expected in ((True, 1e-4), (False, 0.0)):
        task = MatchingCostTask(net, HingeLoss(), lambda_weight_decay=flag,
                                optimizer=lambda p: torch.optim.SGD(p, lr=0.1, weight_decay=1e-4))
        opt = task.configure_optimizers()["optimizer"]
        lambdas = {id(v) for v in (m.weight for m in net.modules() if type(m).__name__ == "LambdaScale")}
        assert lambdas
        for group in opt.param_groups:
            if any(id(p) in lambdas for p in group["params"]):
                assert group["weight_decay"] == expected
                assert all(id(p) in lambdas for p in group["params"]) or flag


CLI_CONFIG = """
seed_everything: 1
trainer:
  max_epochs: 1
  limit_train_batches: 4
  log_every_n_steps: 1
  limit_val_batches: 1
  num_sanity_val_steps: 0
  accelerator: cpu
  enable_progress_bar: false
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: logs, name: cli}
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args: {monitor: val/bad, mode: min, save_last: true, auto_insert_metric_name: false}
    - class_path: stereo_lightning.callbacks.LogDisparityImages
model:
  class_path: stereo_lightning.tasks.MatchingCostTask
  init_args:
    network:
      class_path: stereo_lightning.models.LambdaResMatch
      init_args: {head: hybrid, num_stacks: 4, inner_blocks: 2, num_features: 8, fc_layers: 2, fc_units: 16}
    loss: {class_path: stereo_lightning.losses.HybridLoss}
    val_mask: all
data:
  class_path: stereo_lightning.data.SyntheticPatchDataModule
  init_args:
    num_pairs: 5
    height: 40
    width: 80
    max_disp: 12
    batch_size: 16
    max_val_pairs: 1
"""


def test_cli_fit_writes_logs_and_checkpoint_that_reloads(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "cfg.yaml").write_text(CLI_CONFIG)
    cli = main(["fit", "--config", "cfg.yaml"])
    # The datamodule follows the network's receptive field (4 scaling convs -> 9x9).
    assert cli.datamodule.patch_size == cli.model.network.patch_size == 9
    last = Path(cli.trainer.checkpoint_callback.last_model_path)
    assert last.is_file()
    events = list((tmp_path / "logs" / "cli").rglob("events.out.tfevents.*"))
    assert events
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(events[0].parent), size_guidance={"images": 0, "scalars": 0})
    acc.Reload()
    scalars = set(acc.Tags()["scalars"])
    for key in ("train/loss", "train/bce", "train/hinge", "train/patch_acc", "val/bad", "val/epe"):
        assert key in scalars, (key, scalars)
    assert any(k.startswith("lambda_outer/") for k in scalars)
    assert any(k.startswith("images/val/") for k in acc.Tags()["images"])
    # LightningCLI stores the injected network's config: the checkpoint reloads without arguments.
    task = MatchingCostTask.load_from_checkpoint(last)
    reloaded = task.network.state_dict()
    for key, value in cli.model.network.state_dict().items():
        torch.testing.assert_close(reloaded[key], value)
    assert task.hparams.val_mask == "all" and task.val_mask == "all"
    check_evaluate_tool(last, tmp_path)
    check_gdn_config_on_the_checkpoint(last, tmp_path)


def check_gdn_config_on_the_checkpoint(checkpoint: Path, tmp_path: Path) -> None:
    """The documented ``fit --config configs/gdn.yaml --data.root <KITTI 2015> --data.matching <ckpt>`` form."""
    import json

    from stereo_lightning.data.datasets import make_dataset
    from tests.data.fixtures import make_kitti2015_tree

    root = make_kitti2015_tree(tmp_path / "kitti2015")
    ids = sorted(make_dataset("kitti2015", str(root)).ids)  # type: ignore[attr-defined]
    config = Path(__file__).resolve().parents[2] / "configs" / "gdn.yaml"
    cli = main(["fit", "--config", str(config), "--data.root", str(root), "--data.matching", str(checkpoint),
                f"--data.val_ids={json.dumps(ids[:1])}", f"--data.train_ids={json.dumps(ids[1:])}",
                "--trainer.fast_dev_run=true", "--trainer.accelerator=cpu", "--trainer.enable_progress_bar=false",
                "--data.num_workers=0"])
    assert cli.trainer.state.finished and "val/bad" in cli.trainer.callback_metrics
    assert cli.datamodule.network.patch_size == 9  # the checkpoint's own network computed the volumes


def check_evaluate_tool(checkpoint: Path, tmp_path: Path) -> None:
    """``evaluate``'s rows are the task's test loop: the WTA errors of the checkpoint's network, pair by pair."""
    from stereo_lightning.data.datasets import make_dataset
    from stereo_lightning.metrics.functional import bad_pixel_rate, end_point_error
    from stereo_lightning.models.loading import network_from_checkpoint
    from stereo_lightning.postprocess.disparity import winner_takes_all
    from stereo_lightning.postprocess.runner import network_input
    from stereo_lightning.tasks.precision import resolve_training_precision
    from stereo_lightning.tools.evaluate import wta_errors

    dataset = make_dataset("synthetic", None, num_pairs=2, height=40, width=80, max_disp=12)
    network = network_from_checkpoint(None, checkpoint).eval()
    bf16 = resolve_training_precision("auto", "cpu")
    rows = wta_errors(network, dataset, threshold=2.0, mask="noc", output_dir=tmp_path / "wta", progress=False)
    assert [r["id"] for r in rows] == [dataset[i]["id"] for i in range(2)]
    for row, index in zip(rows, range(2), strict=True):
        sample = dataset[index]
        with torch.no_grad():  # at the task's precision: bfloat16 on a CPU with native bf16, float32 elsewhere
            cost, _ = network.cost_volume(network_input(network, sample["left"][None]),
                                          network_input(network, sample["right"][None]), int(sample["max_disp"]),
                                          dtype=torch.bfloat16 if bf16 else None)
        disp = winner_takes_all(cost)
        mask = sample["nonocc"][None]
        assert row["bad"] == pytest.approx(100.0 * float(bad_pixel_rate(disp, sample["disp"][None], mask, 2.0)))
        assert row["epe"] == pytest.approx(float(end_point_error(disp, sample["disp"][None], mask)), rel=1e-5)
        assert (tmp_path / "wta" / f"{row['id']}_wta.png").is_file()


@pytest.mark.skipif(sys.platform != "linux", reason="gloo DDP test written for Linux")
def test_two_process_ddp_fit_on_cpu(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "cfg.yaml").write_text(CLI_CONFIG)
    cli = main(["fit", "--config", "cfg.yaml", "--trainer.strategy=ddp_spawn", "--trainer.devices=2",
                "--trainer.limit_train_batches=2"])
    assert cli.trainer.world_size == 2
    # ddp_spawn trains in child processes: look for the checkpoint rank 0 wrote.
    assert list((tmp_path / "logs" / "cli").rglob("last.ckpt"))
