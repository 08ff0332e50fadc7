"""Checkpoint loading: one line naming the file and what it is, never torch's advice to disable safe loading."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from stereo_lightning.models import MCCNNFast
from stereo_lightning.models.loading import build_network, network_from_checkpoint


def tiny() -> MCCNNFast:
    return MCCNNFast(in_channels=1, num_layers=2, num_features=8)


def lightning_like(path: Path) -> Path:
    state = {f"network.{k}": v for k, v in tiny().state_dict().items()}
    torch.save({"state_dict": state, "pytorch-lightning_version": "2.6.0", "hyper_parameters": {}}, path)
    return path


def one_line(err: pytest.ExceptionInfo[BaseException], path: Path) -> str:
    message = str(err.value)
    assert str(path) in message and "\n" not in message and "weights_only" not in message, message
    return message


@pytest.mark.parametrize("network", [None, "tiny"])
def test_truncated_checkpoint(tmp_path: Path, network: str | None) -> None:
    good = lightning_like(tmp_path / "good.ckpt").read_bytes()
    path = tmp_path / "cut.ckpt"
    path.write_bytes(good[: len(good) // 3])
    with pytest.raises(ValueError) as err:
        network_from_checkpoint(tiny() if network else None, path)
    assert "truncated or corrupt checkpoint" in one_line(err, path)


@pytest.mark.parametrize("network", [None, "tiny"])
def test_text_file(tmp_path: Path, network: str | None) -> None:
    path = tmp_path / "notes.ckpt"
    path.write_text("epoch 3: val/bad 12.1\n")
    with pytest.raises(ValueError) as err:
        network_from_checkpoint(tiny() if network else None, path)
    assert "not a PyTorch checkpoint" in one_line(err, path)


def test_bare_state_dict_is_named_and_loads_into_an_architecture(tmp_path: Path) -> None:
    source = tiny()
    path = tmp_path / "weights.pt"
    torch.save(source.state_dict(), path)
    with pytest.raises(ValueError) as err:
        build_network(None, str(path))
    assert "bare state dict" in one_line(err, path) and "--model.network" in str(err.value)
    loaded = network_from_checkpoint(tiny(), path)
    for key, value in source.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value)


def test_a_dict_that_is_not_a_lightning_checkpoint(tmp_path: Path) -> None:
    path = tmp_path / "other.ckpt"
    torch.save({"epoch": 3, "model": "x"}, path)
    with pytest.raises(ValueError) as err:
        network_from_checkpoint(None, path)
    assert "not a Lightning checkpoint" in one_line(err, path)
    with pytest.raises(ValueError) as err:
        network_from_checkpoint(tiny(), path)
    assert "without a 'state_dict'" in one_line(err, path)


def test_missing_checkpoint(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"missing\.ckpt not found"):
        network_from_checkpoint(None, tmp_path / "missing.ckpt")
