"""Calibration of the confidence refinement: the sweep, the off switch, the checkpoint round trip, the selector."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from lightning.pytorch import Trainer

from stereo_lightning.callbacks import RefinementCalibration
from stereo_lightning.callbacks.refinement_calibration import right_volume_from_left
from stereo_lightning.errors import InputError
from stereo_lightning.models import EquivariantGDN
from stereo_lightning.postprocess.gdn import GDNSelector, read_refinement
from stereo_lightning.postprocess.outliers import CORRECT, left_right_labels
from stereo_lightning.postprocess.refinement_calibration import (
    REFINEMENT_KEY,
    RefinementView,
    calibrate_refinement,
    format_refinement,
)
from stereo_lightning.tasks.gdn import GDNTask
from tests.postprocess.gdn_checkpoint import save_gdn_checkpoint


def _scene(seed: int = 0, height: int = 12, width: int = 48) -> tuple[torch.Tensor, torch.Tensor]:
    """A rough random ground truth (integers 3 ... 12) and the right map the left one projects to (nearest wins)."""
    g = torch.Generator().manual_seed(seed)
    gt = torch.randint(3, 13, (1, 1, height, width), generator=g).float()
    cols = torch.arange(width)
    target_col = (cols - gt[0, 0].long()).clamp(min=0)
    right = torch.zeros(height, width).scatter_reduce(1, target_col, gt[0, 0], reduce="amax")
    return gt, right.view(1, 1, height, width)


def _view(disp_left: torch.Tensor, disp_right: torch.Tensor, conf_left: torch.Tensor, conf_right: torch.Tensor,
          gt: torch.Tensor) -> RefinementView:
    return RefinementView(disp_left, disp_right, conf_left, conf_right, gt, None, 16)


def _rescue_views() -> tuple[list[RefinementView], int]:
    """Three scenes where the clause rescues correct left pixels, and how many the consistency test rejects."""
    views, rescued = [], 0
    for seed in range(3):
        gt, right = _scene(seed)
        left = gt.clone()
        # Some left pixels wrong (6 px) with a middling confidence: a good setting does not keep them.
        wrong = torch.rand(gt.shape, generator=torch.Generator().manual_seed(10 + seed)) < 0.2
        left[wrong] += 6.0
        conf_l = torch.where(wrong, torch.tensor(0.55), torch.tensor(0.9))
        conf_r = torch.full_like(gt, 0.1)
        off = left_right_labels(left, right, max_disp=16)
        rescued += int(((off != CORRECT) & ~wrong[:, 0]).sum())
        views.append(_view(left, right, conf_l, conf_r, gt))
    return views, rescued


def test_the_clause_is_kept_where_it_rescues_correct_pixels() -> None:
    views, rescued = _rescue_views()
    assert rescued > 0  # correct left pixels that the consistency test alone rejects (their match is occluded)
    result = calibrate_refinement(views)
    assert result["enabled"] is True
    assert result["bad"] < result["bad_off"]
    assert result["tau_confidence"] >= 0.55  # never keeps the wrong, middling-confidence pixels
    assert result["precision"] == pytest.approx(1.0)
    assert 0.0 < result["firing_rate"] < 1.0
    assert result["scenes"] == 3 and result["threshold"] == 2.0
    assert "on" in format_refinement(result)


def test_the_clause_is_switched_off_when_no_setting_helps() -> None:
    gt, right = _scene(4)
    left = gt.clone()
    wrong = torch.rand(gt.shape, generator=torch.Generator().manual_seed(5)) < 0.3
    left[wrong] += 6.0
    conf_l = torch.where(wrong, torch.tensor(0.99), torch.tensor(0.0))  # confident exactly where it is wrong
    result = calibrate_refinement([_view(left, right, conf_l, torch.zeros_like(gt), gt)])
    assert result["enabled"] is False
    assert result["bad"] >= result["bad_off"]
    assert result["precision"] < 0.5
    assert "off" in format_refinement(result)


def test_a_clause_that_rescues_mostly_wrong_pixels_stays_off() -> None:
    """Every left pixel fails the check (the right map is off by 5 px); the clause rescues them all, 60 % of them
    wrong: the error falls on this scene, but a rule of such precision is not kept (unless min_precision is 0)."""
    gt, right = _scene(2)
    left = gt.clone()
    left[torch.rand(gt.shape, generator=torch.Generator().manual_seed(7)) < 0.6] += 6.0
    view = _view(left, right + 5.0, torch.full_like(gt, 0.9), torch.full_like(gt, 0.1), gt)
    loose = calibrate_refinement([view], min_precision=0.0)
    assert loose["enabled"] and loose["bad"] < loose["bad_off"] and loose["precision"] < 0.5
    strict = calibrate_refinement([view])
    assert not strict["enabled"]
    assert {k: v for k, v in strict.items() if k != "enabled"} == {k: v for k, v in loose.items() if k != "enabled"}


def test_min_gain_and_bad_inputs() -> None:
    gt, right = _scene(1)
    view = _view(gt.clone(), right, torch.full_like(gt, 0.9), torch.full_like(gt, 0.1), gt)
    assert calibrate_refinement([view])["enabled"]
    assert not calibrate_refinement([view], min_gain=100.0)["enabled"]
    with pytest.raises(InputError, match="tau_margin"):
        calibrate_refinement([view], tau_margin=[])
    empty = _view(gt, right, gt, gt, torch.zeros_like(gt))
    with pytest.raises(InputError, match="ground truth"):
        calibrate_refinement([empty])


def test_right_volume_from_left_reindexes_the_matches() -> None:
    left = torch.rand(1, 5, 2, 9)
    right = right_volume_from_left(left, mirrored=False)
    for d in range(5):
        assert torch.equal(right[0, d, :, : 9 - d], left[0, d, :, d:])
        assert bool((right[0, d, :, 9 - d:] == 0).all())
    assert torch.equal(right_volume_from_left(left), right.flip(-1))


def _batch(seed: int, right: bool) -> dict[str, object]:
    g = torch.Generator().manual_seed(seed)
    cost = torch.rand(1, 12, 10, 20, generator=g)
    batch: dict[str, object] = {"cost": cost, "max_disp": torch.tensor([12]),
                                "disp": torch.randint(1, 12, (1, 1, 10, 20), generator=g).float(),
                                "valid": torch.ones(1, 10, 20, dtype=torch.bool)}
    if right:
        batch["cost_right"] = right_volume_from_left(cost)
    return batch


def test_the_callback_calibrates_and_writes_the_checkpoint_the_selector_reads(tmp_path: Path) -> None:
    torch.manual_seed(0)
    network = EquivariantGDN(12, precision="fp32")
    callback = RefinementCalibration(tau_confidence=[0.5, 0.7], tau_margin=[0.1, 0.4])
    assert callback.calibrate(network, [_batch(0, right=False)]) is None  # no right view: nothing calibrated
    result = callback.calibrate(network, [_batch(0, right=True), _batch(1, right=True)])
    assert result is not None and result["scenes"] == 2 and result["mask"] == "all"
    assert network.training  # the network's mode is restored
    proxy = RefinementCalibration(right_from_left=True, tau_confidence=[0.5, 0.7], tau_margin=[0.1, 0.4])
    again = proxy.calibrate(network, [_batch(0, right=False), _batch(1, right=False)])
    assert again is not None and again["bad"] == pytest.approx(result["bad"])
    assert proxy.used_proxy and not callback.used_proxy
    callback.result = result

    task = GDNTask(network=network)
    task.hparams["network"] = {"class_path": "stereo_lightning.models.EquivariantGDN",
                               "init_args": {"num_disp": 12, "precision": "fp32"}}
    trainer = Trainer(accelerator="cpu", logger=False, enable_checkpointing=False, enable_progress_bar=False,
                      enable_model_summary=False, callbacks=[callback], default_root_dir=str(tmp_path))
    trainer.strategy.connect(task)
    path = tmp_path / "gdn3d.ckpt"
    trainer.save_checkpoint(path)
    assert torch.load(path, weights_only=False)[REFINEMENT_KEY]["tau_confidence"] == result["tau_confidence"]

    selector = GDNSelector.from_checkpoint(path, precision="fp32")
    assert isinstance(selector.network, EquivariantGDN)
    assert selector.refinement is not None
    assert selector.refinement["enabled"] == result["enabled"]
    assert selector.refinement["tau_margin"] == result["tau_margin"]
    # The loaded network is the trained one, and it scores volumes with more planes than num_disp.
    cost = torch.rand(1, 20, 6, 9) * 3
    disp, _ = selector(cost)
    assert disp.shape == (1, 1, 6, 9) and float(disp.max()) < 20
    with torch.no_grad():
        want = network.eval().select(1 - torch.tanh(cost), max_disp=20)["disp"]
    assert torch.equal(disp, want)


def test_old_checkpoints_have_no_refinement(tmp_path: Path) -> None:
    path = save_gdn_checkpoint(tmp_path / "old.ckpt", num_disp=8)
    assert read_refinement(path) is None
    assert GDNSelector.from_checkpoint(path).refinement is None


def test_a_malformed_refinement_is_an_input_error(tmp_path: Path) -> None:
    path = save_gdn_checkpoint(tmp_path / "bad.ckpt", num_disp=8)
    content = torch.load(path, weights_only=False)
    content[REFINEMENT_KEY] = {"tau_confidence": 0.8}
    torch.save(content, path)
    with pytest.raises(InputError, match="tau_margin"):
        GDNSelector.from_checkpoint(path)
    with pytest.raises(InputError, match="refinement"):
        GDNSelector(EquivariantGDN(8), refinement={"enabled": True})


def test_a_clause_that_never_fires_has_no_precision() -> None:
    gt, right = _scene(2)
    result = calibrate_refinement([_view(gt, right, torch.zeros_like(gt), torch.ones_like(gt), gt)])
    assert result["firing_rate"] == 0.0 and math.isnan(result["precision"]) and not result["enabled"]


def test_pipeline_task_s_gdn_checkpoint_brings_its_refinement(tmp_path: Path) -> None:
    from stereo_lightning.postprocess import StereoPipeline
    from stereo_lightning.tasks import PipelineTask
    from tests.tasks.test_pipeline_task import tiny_network

    path = save_gdn_checkpoint(tmp_path / "cal.ckpt", num_disp=8)
    assert PipelineTask(network=tiny_network(), gdn_checkpoint=str(path)).pipeline.selector.refinement is None
    content = torch.load(path, weights_only=False)
    content[REFINEMENT_KEY] = {"tau_confidence": 0.85, "tau_margin": 0.4, "enabled": True}
    torch.save(content, path)
    for pipeline in (None, StereoPipeline(selector=GDNSelector(EquivariantGDN(8), border="extend"))):
        options = {} if pipeline is None else {"pipeline": pipeline}
        selector = PipelineTask(network=tiny_network(), gdn_checkpoint=str(path), **options).pipeline.selector
        assert isinstance(selector, GDNSelector)
        assert selector.refinement == {"tau_confidence": 0.85, "tau_margin": 0.4, "enabled": True}


def test_a_clause_calibrated_on_the_right_view_proxy_stays_off_unless_trusted() -> None:
    views, _ = _rescue_views()  # where the sweep enables the clause

    class _Fixed(RefinementCalibration):
        def __init__(self, proxy: bool, **kwargs: object) -> None:
            super().__init__(**kwargs)
            self.proxy = proxy

        def views(self, network: torch.nn.Module, batches: object) -> list[RefinementView]:
            self.used_proxy = self.proxy
            return views

    network = EquivariantGDN(12, precision="fp32")
    real = _Fixed(False).calibrate(network, [])
    proxied = _Fixed(True).calibrate(network, [])
    trusted = _Fixed(True, trust_proxy=True).calibrate(network, [])
    assert real is not None and proxied is not None and trusted is not None
    assert real["enabled"] and trusted["enabled"] and "reason" not in real
    assert not proxied["enabled"] and "proxy" in proxied["reason"]
    assert {k: v for k, v in proxied.items() if k not in ("enabled", "reason")} == \
        {k: v for k, v in real.items() if k != "enabled"}
