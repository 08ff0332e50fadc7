"""Weights shipped in the package (``sl_fast_mb``): the file format, the one loader, no ``mccnn`` package needed."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

from stereo_lightning.errors import InputError, MissingFileError
from stereo_lightning.models import MCCNNAccurate, MCCNNFast
from stereo_lightning.models.loading import PRETRAINED_NAMES, build_network, load_matching_network
from stereo_lightning.models.pretrained import (
    SHIPPED_FORMAT,
    SHIPPED_WEIGHTS,
    load_matching_weights,
    matching_weights_provenance,
    save_matching_weights,
    shipped_weights_path,
)
from stereo_lightning.tasks import PipelineTask

PROVENANCE = {"base": "test weights", "steps": 12, "val_bad2": 7.5}


def _random(net: torch.nn.Module, seed: int) -> torch.nn.Module:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.3)
    return net


def _pair(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(1, 1, 14, 20, generator=g), torch.randn(1, 1, 14, 20, generator=g)


@pytest.mark.parametrize("network", [
    lambda: MCCNNFast(in_channels=1, num_layers=3, num_features=8),
    lambda: MCCNNAccurate(in_channels=1, num_layers=2, num_features=6, fc_layers=2, fc_units=10),
])
def test_round_trip_keeps_architecture_weights_and_costs(tmp_path: Path, network) -> None:
    net = _random(network(), 1).eval()
    net.one_sided_decision = isinstance(net, MCCNNAccurate)
    path = save_matching_weights(net, tmp_path / "w.pt", PROVENANCE)
    content = torch.load(path, weights_only=True)  # plain entries only
    assert content["format"] == SHIPPED_FORMAT and content["architecture"] == type(net).__name__
    loaded = load_matching_weights(path)
    assert type(loaded) is type(net) and not loaded.training
    assert loaded.one_sided_decision == net.one_sided_decision
    for key, value in net.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value), key
    left, right = _pair()
    with torch.no_grad():
        expected, got = net.cost_volume(left, right, 5), loaded.cost_volume(left, right, 5)
    for a, b in zip(expected, got, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert matching_weights_provenance(path) == PROVENANCE
    assert not list(tmp_path.glob("*.tmp*")), "the write is atomic: no temporary left"


def test_pretrained_name_goes_through_the_one_loader(tmp_path: Path) -> None:
    net = _random(MCCNNFast(in_channels=1, num_layers=2, num_features=4), 2)
    path = save_matching_weights(net, tmp_path / "tiny.pt", PROVENANCE)
    assert "sl_fast_mb" in PRETRAINED_NAMES and "sl_fast_mb" in SHIPPED_WEIGHTS
    built = load_matching_network("sl_fast_mb", pretrained_path=str(path))
    assert isinstance(built, MCCNNFast)
    torch.testing.assert_close(built.state_dict()["convs.1.weight"], net.state_dict()["convs.1.weight"])
    # into a given architecture (the task's network), and through build_network / PipelineTask
    target = MCCNNFast(in_channels=1, num_layers=2, num_features=4)
    assert load_matching_network("sl_fast_mb", network=target, pretrained_path=str(path)) is target
    torch.testing.assert_close(target.state_dict()["convs.0.bias"], net.state_dict()["convs.0.bias"])
    task = PipelineTask(pretrained="sl_fast_mb", pretrained_path=str(path))
    torch.testing.assert_close(task.network.state_dict()["convs.0.weight"], net.state_dict()["convs.0.weight"])
    with pytest.raises(InputError, match="do not fit MCCNNFast"):
        load_matching_network("sl_fast_mb", network=MCCNNFast(1, 3, 4), pretrained_path=str(path))
    with pytest.raises(InputError, match="pretrained name"):
        build_network(pretrained_path=str(path))


def test_foreign_files_are_refused_naming_them(tmp_path: Path) -> None:
    net = MCCNNFast(in_channels=1, num_layers=2, num_features=4)
    ckpt = tmp_path / "task.ckpt"
    torch.save({"state_dict": {f"network.{k}": v for k, v in net.state_dict().items()}}, ckpt)
    text = tmp_path / "notes.pt"
    text.write_text("not weights\n")
    wrong = tmp_path / "wrong.pt"
    save_matching_weights(net, wrong, {})
    content = torch.load(wrong, weights_only=True)
    content["init_args"]["num_features"] = 5
    torch.save(content, wrong)
    for path, match in ((ckpt, "not a stereo_lightning weight file"), (text, "not a readable PyTorch"),
                        (wrong, "do not fit MCCNNFast")):
        with pytest.raises(InputError, match=match) as err:
            load_matching_weights(path)
        assert str(path) in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(MissingFileError, match="not found"):
        load_matching_network("sl_fast_mb", pretrained_path=str(tmp_path / "absent.pt"))
    with pytest.raises(InputError, match="provenance values"):
        save_matching_weights(net, tmp_path / "p.pt", {"bad": [1, 2]})  # type: ignore[dict-item]
    assert not (tmp_path / "p.pt").exists()
    with pytest.raises(InputError, match="not a pretrained name shipped"):
        shipped_weights_path("mccnn_fast_mb")


def test_shipped_file_is_small_described_and_needs_no_mccnn(monkeypatch: pytest.MonkeyPatch) -> None:
    try:
        path = shipped_weights_path("sl_fast_mb")
    except MissingFileError:
        pytest.skip("the package holds no sl_fast_mb weight file")
    assert path.stat().st_size < 1_000_000
    monkeypatch.setitem(sys.modules, "mc_cnn", None)  # `import mc_cnn` fails: the shipped weights must not need it
    net = load_matching_network("sl_fast_mb")
    assert isinstance(net, MCCNNFast) and len(net.convs) == 5 and net.patch_size == 11
    assert net.convs[0].in_channels == 1 and net.convs[0].out_channels == 64
    provenance = matching_weights_provenance(path)
    for key in ("base_weights", "data", "command", "commit", "val_pipeline_bad2_all"):
        assert key in provenance, key
    left, right = _pair(3)
    with torch.no_grad():
        cost_left, _ = net.cost_volume(left, right, 4)
    assert torch.isfinite(cost_left).all()
