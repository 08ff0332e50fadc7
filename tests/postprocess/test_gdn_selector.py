"""GDNSelector: the pipeline's selector interface, plane padding with the out-of-range cost, checkpoints, errors."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from stereo_lightning.errors import InputError
from stereo_lightning.models import MCCNNFast
from stereo_lightning.models.gdn import OUT_OF_RANGE_COST, GlobalDisparityNetwork
from stereo_lightning.models.loading import load_gdn
from stereo_lightning.postprocess.disparity import DisparitySelector, subpixel_refinement
from stereo_lightning.postprocess.gdn import GDNSelector
from stereo_lightning.postprocess.pipeline import StereoPipeline
from stereo_lightning.tasks.gdn import GDNTask
from tests.postprocess.gdn_checkpoint import GDN_CLASS_PATH, save_gdn_checkpoint

D = 16


def make_selector(**kwargs: object) -> GDNSelector:
    torch.manual_seed(0)
    return GDNSelector(GlobalDisparityNetwork(D, precision="fp32"), **kwargs)  # type: ignore[arg-type]


def test_interface_and_outputs() -> None:
    sel = make_selector(tile_rows=3)
    assert isinstance(sel, DisparitySelector) and sel.num_disp == D and sel.last_prob is None
    cost = torch.randn(2, D, 10, 13)
    disp, conf = sel(cost)
    assert disp.shape == (2, 1, 10, 13) and disp.dtype == torch.float32
    assert conf is not None and conf.shape == (2, 1, 10, 13) and conf.dtype == torch.float32
    assert bool(((conf >= 0) & (conf <= 1)).all())
    dense = sel.network.forward_dense(1 - torch.tanh(cost))
    torch.testing.assert_close(disp, dense["log_prob"].argmax(1, keepdim=True).float())
    torch.testing.assert_close(conf, dense["confidence"], rtol=1e-5, atol=1e-6)
    assert sel.last_prob is not None
    torch.testing.assert_close(sel.last_prob, dense["log_prob"].exp().amax(1, keepdim=True), rtol=1e-5, atol=1e-6)
    assert set(sel.forward_all(cost)) == {"disp", "confidence", "confidence_logit", "prob"}


def test_fewer_planes_are_padded_with_the_out_of_range_cost() -> None:
    sel = make_selector()
    cost = torch.randn(1, D - 5, 9, 11)
    padded = torch.cat([cost, torch.full((1, 5, 9, 11), OUT_OF_RANGE_COST)], dim=1)
    disp, conf = sel(cost)
    disp_full, conf_full = sel(padded)
    torch.testing.assert_close(disp, disp_full)
    torch.testing.assert_close(conf, conf_full)
    x = torch.cat([1 - torch.tanh(cost), torch.full((1, 5, 9, 11), 0.0)], dim=1)
    torch.testing.assert_close(conf, sel.network.forward_dense(x)["confidence"], rtol=1e-5, atol=1e-6)
    other = make_selector(pad_cost=3.0)
    assert not torch.allclose(other(cost)[1], conf)


def test_more_planes_is_a_clear_error() -> None:
    sel = make_selector()
    with pytest.raises(InputError, match=rf"{D + 4} disparity planes.*num_disp={D}"):
        sel(torch.randn(1, D + 4, 5, 5))
    with pytest.raises(ValueError, match=r"\(B, D, H, W\)"):
        sel(torch.randn(D, 5, 5))
    with pytest.raises(TypeError, match="GlobalDisparityNetwork"):
        GDNSelector(torch.nn.Linear(2, 2))  # type: ignore[arg-type]


def test_from_network_stays_in_eval_mode_and_keeps_options() -> None:
    net = GlobalDisparityNetwork(D).train()
    sel = GDNSelector.from_network(net, border="extend", tile_rows=2)
    assert sel.network is net and not net.training and sel.border == "extend" and sel.tile_rows == 2
    sel.train()
    assert not net.training
    cost = torch.randn(1, D, 6, 7)
    ext = sel.forward_all(cost)["confidence"]
    with torch.inference_mode():
        ref = net.select(1 - torch.tanh(cost), border="extend")["confidence"]
    torch.testing.assert_close(ext, ref)


def test_in_the_pipeline_both_views_get_confidences() -> None:
    sel = make_selector()
    pipe = StereoPipeline(selector=sel, sgm=False, subpixel=False, median=False, bilateral=False)
    torch.manual_seed(1)
    cost_l, cost_r = torch.rand(1, 12, 8, 20), torch.rand(1, 12, 8, 20)
    image = torch.rand(1, 1, 8, 20)
    out = pipe(cost_l, cost_r, image, image, 12)
    assert out["disp"].shape == (1, 1, 8, 20) and out["confidence"] is not None
    assert out["labels"] is not None and out["disp_right"] is not None
    _, conf_l = sel(cost_l)
    torch.testing.assert_close(out["confidence"], conf_l)


def test_argmax_stays_inside_the_volume_planes() -> None:
    net = GlobalDisparityNetwork(D, precision="fp32")
    with torch.no_grad():  # make the last (padded) plane win everywhere
        net.fc[2].weight.zero_()
        net.fc[2].weight[D - 1, :, 0, 0] = 1.0
    cost = torch.randn(1, D - 6, 7, 9)
    x = torch.cat([1 - torch.tanh(cost), torch.full((1, 6, 7, 9), 0.0)], dim=1)
    dense = net.forward_dense(x)["log_prob"]
    restricted = GDNSelector(net).forward_all(cost)
    free = GDNSelector(net, restrict_to_volume=False).forward_all(cost)
    assert bool((free["disp"] == D - 1).all())
    torch.testing.assert_close(restricted["disp"], dense[:, : D - 6].argmax(1, keepdim=True).float())
    torch.testing.assert_close(restricted["prob"], dense[:, : D - 6].amax(1, keepdim=True).exp(),
                               rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="max_disp"):
        net.select(x, max_disp=D + 1)


# ------------------------------------------------------------------------------------------------- checkpoints
def test_from_checkpoint_rebuilds_the_network(tmp_path: Path) -> None:
    ckpt = save_gdn_checkpoint(tmp_path / "gdn.ckpt", num_disp=12, seed=3)
    sel = GDNSelector.from_checkpoint(ckpt, tile_rows=4)
    torch.manual_seed(3)
    reference = GlobalDisparityNetwork(12)
    assert sel.num_disp == 12 and sel.tile_rows == 4 and not sel.network.training
    assert sel.network.precision == "auto"
    for key, value in reference.state_dict().items():
        torch.testing.assert_close(sel.network.state_dict()[key], value, rtol=0, atol=0)
    assert load_gdn(ckpt, precision="fp32").precision == "fp32"
    # The contract of the training task: its own loader rebuilds the same network.
    task = GDNTask.load_from_checkpoint(ckpt, map_location="cpu")
    torch.testing.assert_close(task.network.state_dict(), sel.network.state_dict(), rtol=0, atol=0)
    # A checkpoint of a task built from Python records no architecture: the weights give num_disp.
    bare = save_gdn_checkpoint(tmp_path / "bare.ckpt", num_disp=10, record_network=False)
    assert load_gdn(bare).num_disp == 10


def one_line_error(kind: type[Exception], path: Path, match: str, **kwargs: object) -> None:
    with pytest.raises(kind, match=match) as info:
        load_gdn(path, **kwargs)  # type: ignore[arg-type]
    message = str(info.value)
    assert str(path) in message and "\n" not in message, message


def test_load_gdn_errors_name_the_file(tmp_path: Path) -> None:
    one_line_error(FileNotFoundError, tmp_path / "missing.ckpt", "not found")
    good = save_gdn_checkpoint(tmp_path / "gdn.ckpt", num_disp=8).read_bytes()
    truncated = tmp_path / "truncated.ckpt"
    truncated.write_bytes(good[: len(good) // 2])
    one_line_error(ValueError, truncated, "truncated or corrupt checkpoint")
    (tmp_path / "text.ckpt").write_text("not a checkpoint")
    one_line_error(ValueError, tmp_path / "text.ckpt", "not a PyTorch checkpoint")
    torch.save({"weights": 1}, tmp_path / "plain.ckpt")
    one_line_error(ValueError, tmp_path / "plain.ckpt", "without a 'state_dict'")
    torch.save({"state_dict": {"loss.weight": torch.ones(2)}}, tmp_path / "empty.ckpt")
    one_line_error(ValueError, tmp_path / "empty.ckpt", r"no 'network\.\*' weights.*GDNTask")
    matching = MCCNNFast(in_channels=1, num_layers=2, num_features=8)
    torch.save({"state_dict": {f"network.{k}": v for k, v in matching.state_dict().items()},
                "hyper_parameters": {"network": {"class_path": "stereo_lightning.models.MCCNNFast"}}},
               tmp_path / "mccnn.ckpt")
    one_line_error(ValueError, tmp_path / "mccnn.ckpt", "not a GDNTask checkpoint.*MCCNNFast")
    torch.save({"state_dict": {f"network.{k}": v for k, v in matching.state_dict().items()}}, tmp_path / "bare.ckpt")
    one_line_error(ValueError, tmp_path / "bare.ckpt", "not a GDNTask checkpoint")
    wide = GlobalDisparityNetwork(6).state_dict()
    torch.save({"state_dict": {f"network.{k}": v for k, v in wide.items()},
                "hyper_parameters": {"network": {"class_path": GDN_CLASS_PATH, "init_args": {"num_disp": 9}}}},
               tmp_path / "wrong.ckpt")
    one_line_error(ValueError, tmp_path / "wrong.ckpt", "do not fit GlobalDisparityNetwork")
    with pytest.raises(ValueError, match=r"GDNSelector: .*truncated\.ckpt"):
        GDNSelector.from_checkpoint(truncated)


def test_subpixel_uses_the_post_sgm_volume_not_the_gdn_scores() -> None:
    sel = make_selector()
    torch.manual_seed(2)
    cost_l, cost_r = torch.rand(1, 12, 9, 20), torch.rand(1, 12, 9, 20)
    image_l, image_r = torch.rand(1, 1, 9, 20), torch.rand(1, 1, 9, 20)
    steps = {"left_right_check": False, "interpolate": False, "median": False, "bilateral": False}
    gdn = StereoPipeline(selector=sel, **steps)(cost_l.clone(), None, image_l, image_r, 12)
    wta = StereoPipeline(**steps)(cost_l.clone(), None, image_l, image_r, 12)
    torch.testing.assert_close(gdn["cost_left"], wta["cost_left"])  # the SGM output, whatever the selector
    assert not torch.allclose(gdn["cost_left"], cost_l)
    selected, _ = sel(gdn["cost_left"])
    torch.testing.assert_close(gdn["disp"], subpixel_refinement(selected, gdn["cost_left"]))
    assert not torch.equal(gdn["disp"], selected)
    both = StereoPipeline(selector=sel)(cost_l.clone(), cost_r.clone(), image_l, image_r, 12)
    assert both["confidence"] is not None and both["labels"] is not None
