"""MatchingCostTask: starting from given weights, validating through the post-processing, training precision."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from lightning.pytorch import Trainer, seed_everything

from stereo_lightning.data import SyntheticPatchDataModule
from stereo_lightning.data.patches import PatchAugmentation
from stereo_lightning.losses import HingeLoss
from stereo_lightning.models import MCCNNFast
from stereo_lightning.postprocess import StereoPipeline
from stereo_lightning.tasks import MatchingCostTask, PipelineTask
from stereo_lightning.tasks import precision as precision_module
from stereo_lightning.tasks.precision import resolve_training_precision


def _net(seed: int) -> MCCNNFast:
    torch.manual_seed(seed)
    return MCCNNFast(in_channels=1, num_layers=4, num_features=8)


def test_init_weights_from_a_checkpoint_are_loaded_at_fit_start(tmp_path: Path) -> None:
    source = _net(1)
    path = tmp_path / "source.pt"
    torch.save({f"network.{k}": v for k, v in source.state_dict().items()}, path)
    task = MatchingCostTask(_net(2), HingeLoss(), init_weights=str(path))
    first = next(task.network.parameters())
    assert not torch.equal(first, next(source.parameters()))  # nothing is loaded by the constructor
    task.setup("fit")
    for p, q in zip(task.network.parameters(), source.parameters(), strict=True):
        torch.testing.assert_close(p, q)


def test_init_weights_errors_name_the_source(tmp_path: Path) -> None:
    task = MatchingCostTask(_net(0), HingeLoss(), init_weights=str(tmp_path / "missing.ckpt"))
    with pytest.raises(FileNotFoundError, match=r"missing\.ckpt"):
        task.setup("fit")
    other = MCCNNFast(in_channels=1, num_layers=5, num_features=8)
    path = tmp_path / "other.pt"
    torch.save(other.state_dict(), path)
    with pytest.raises(ValueError, match="do not fit"):
        MatchingCostTask(_net(0), HingeLoss(), init_weights=str(path)).setup("fit")
    task = MatchingCostTask(_net(0), HingeLoss(), init_weights=str(path))
    task.setup("validate")  # only fit loads the starting weights


def test_init_weights_pretrained_name() -> None:
    pytest.importorskip("mc_cnn", reason="pretrained weights: `pip install --no-deps mccnn==1.4.1`")
    from stereo_lightning.models.pretrained import load_mccnn_pretrained

    task = MatchingCostTask(MCCNNFast(in_channels=1, num_layers=5, num_features=64), HingeLoss(),
                            init_weights="mccnn_fast_mb")
    task.setup("fit")
    reference = load_mccnn_pretrained("fast")
    for p, q in zip(task.network.parameters(), reference.parameters(), strict=True):
        torch.testing.assert_close(p, q)


def test_val_pipeline_scores_as_the_pipeline_task(tmp_path: Path) -> None:
    """``val/pipeline_bad2`` equals what ``test`` of a PipelineTask with the same network and preset reports."""
    seed_everything(0)
    dm = SyntheticPatchDataModule(num_pairs=3, height=32, width=64, max_disp=12, max_val_pairs=2,
                                  patch_file=str(tmp_path / "p.h5"), augmentation=PatchAugmentation.none())
    network = _net(3)
    task = MatchingCostTask(network, HingeLoss(), val_threshold=2.0, val_mask="all", val_pipeline="mb_fast")
    trainer = Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, default_root_dir=tmp_path)
    metrics = trainer.validate(task, datamodule=dm, verbose=False)[0]
    for key in ("val/bad", "val/pipeline_bad1", "val/pipeline_bad2", "val/pipeline_bad2_noc", "val/pipeline_bad4"):
        assert key in metrics
    reference = PipelineTask(network=network, pipeline=StereoPipeline.preset("middlebury_fast"),
                             memory_budget_gb=None, full_resolution=False)
    dm.setup("validate")
    ref = Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, default_root_dir=tmp_path)
    expected = ref.validate(reference, dataloaders=dm.val_dataloader(), verbose=False)[0]
    assert metrics["val/pipeline_bad2"] == pytest.approx(expected["val/bad2_all"], abs=1e-4)
    assert metrics["val/pipeline_bad2_noc"] == pytest.approx(expected["val/bad2_noc"], abs=1e-4)
    assert "pipeline_bad2" in task.pair_rows[0]


@pytest.mark.parametrize(("choice", "native", "expected"), [
    ("auto", False, False), ("auto", True, True), ("bf16", False, True), ("fp32", True, False),
])
def test_precision_selection(choice: str, native: bool, expected: bool, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(precision_module, "native_bf16", lambda device: native)
    assert resolve_training_precision(choice, "cpu") is expected


def test_precision_rejects_unknown_names() -> None:
    with pytest.raises(ValueError, match="precision"):
        MatchingCostTask(_net(0), HingeLoss(), precision="fp16")  # type: ignore[arg-type]


def test_auto_precision_on_a_native_bf16_device_trains_in_bf16_channels_last(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(precision_module, "native_bf16", lambda device: True)
    task = MatchingCostTask(_net(0), HingeLoss())
    task.on_fit_start()
    assert task.bf16
    weight = task.network.convs[1].weight  # type: ignore[index]
    assert weight.is_contiguous(memory_format=torch.channels_last)
    batch = {k: torch.randn(4, 1, 9, 9) for k in ("left", "pos", "neg")}
    loss = task.training_step(batch, 0)
    assert loss is not None and loss.dtype == torch.float32 and torch.isfinite(loss)
    loss.backward()
    assert weight.grad is not None and weight.grad.dtype == torch.float32


def test_auto_precision_without_native_bf16_stays_fp32(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(precision_module, "native_bf16", lambda device: False)
    task = MatchingCostTask(_net(0), HingeLoss())
    task.on_fit_start()
    assert not task.bf16
    assert task.network.convs[1].weight.is_contiguous()  # type: ignore[index]
    explicit = MatchingCostTask(_net(0), HingeLoss(), channels_last=True)
    explicit.on_fit_start()
    assert not explicit.bf16
    assert explicit.network.convs[1].weight.is_contiguous(memory_format=torch.channels_last)  # type: ignore[index]


def _first_conv_grad(task: MatchingCostTask) -> float:
    torch.manual_seed(5)
    left, pos, neg = (torch.randn(16, 1, 11, 11) for _ in range(3))
    out = task.network(torch.cat([left, left]), torch.cat([pos, neg]))
    terms = task.loss({k: v[:16] for k, v in out.items()}, {k: v[16:] for k, v in out.items()})
    terms["loss"].backward()
    conv = next(m for m in task.network.modules() if isinstance(m, torch.nn.Conv2d))
    assert conv.weight.grad is not None
    return float(conv.weight.grad.norm())


def test_weight_init_he_redraws_the_layers_and_keeps_mccnn_accurate_off_the_plateau() -> None:
    from stereo_lightning.losses import BCELoss
    from stereo_lightning.models import MCCNNAccurate

    def task(init: str) -> MatchingCostTask:
        seed_everything(3)
        return MatchingCostTask(MCCNNAccurate(1, 5, 32, 2, 128), BCELoss(), weight_init=init)  # type: ignore[arg-type]

    torch7, he = task("torch7"), task("he")
    convs = [m for m in he.network.modules() if isinstance(m, (torch.nn.Conv2d, torch.nn.Linear))]
    assert all(m.bias is not None and not m.bias.any() for m in convs)  # He: zero biases
    for m in convs:  # variance 2 / fan_in (uniform bound sqrt(6 / fan_in))
        fan_in = m.weight[0].numel()
        assert float(m.weight.abs().max()) <= (6.0 / fan_in) ** 0.5 + 1e-6
        assert abs(float(m.weight.var()) / (2.0 / fan_in) - 1.0) < 0.25
    assert not torch.equal(next(torch7.network.parameters()), next(he.network.parameters()))
    # the Torch-7 default shrinks the signal through the plain stack: a first-layer gradient 100x smaller
    assert _first_conv_grad(he) > 100 * _first_conv_grad(torch7)
    with pytest.raises(ValueError, match="weight_init must be one of"):
        task("xavier")
