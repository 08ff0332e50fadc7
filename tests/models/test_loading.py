"""Checkpoint loading: one line naming the file and what it is, never torch's advice to disable safe loading."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from stereo_lightning.errors import InputError, MissingFileError
from stereo_lightning.models import MCCNNFast
from stereo_lightning.models.loading import build_network, load_matching_network, network_from_checkpoint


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


# ------------------------------------------------------------------------------------- the one matching loader
TINY_SPEC = {"class_path": "stereo_lightning.models.MCCNNFast",
             "init_args": {"in_channels": 1, "num_layers": 2, "num_features": 8}}


def fit_like(path: Path, spec: dict[str, object] | None = TINY_SPEC) -> tuple[Path, MCCNNFast]:
    """A checkpoint as ``stereo-lightning fit`` writes it: the weights and the network's configuration."""
    torch.manual_seed(3)
    source = tiny()
    state = {f"network.{k}": v for k, v in source.state_dict().items()}
    hparams = {} if spec is None else {"network": spec}
    torch.save({"state_dict": state, "pytorch-lightning_version": "2.6.0", "hyper_parameters": hparams}, path)
    return path, source


def test_a_fit_checkpoint_rebuilds_its_recorded_network(tmp_path: Path) -> None:
    path, source = fit_like(tmp_path / "fit.ckpt")
    for src in (path, str(path)):
        loaded = load_matching_network(src)
        assert isinstance(loaded, MCCNNFast) and loaded is not source
        for key, value in source.state_dict().items():
            assert torch.equal(loaded.state_dict()[key], value)
    into = tiny()
    assert load_matching_network(path, network=into) is into
    assert torch.equal(into.state_dict()["convs.0.weight"], source.state_dict()["convs.0.weight"])
    # The older spellings go through the same loader.
    assert torch.equal(network_from_checkpoint(None, path).state_dict()["convs.0.weight"],
                       source.state_dict()["convs.0.weight"])
    assert torch.equal(build_network(None, str(path)).state_dict()["convs.0.weight"],
                       source.state_dict()["convs.0.weight"])


def test_a_checkpoint_without_its_configuration_needs_an_architecture(tmp_path: Path) -> None:
    path, _ = fit_like(tmp_path / "python.ckpt", spec=None)
    with pytest.raises(InputError) as err:
        load_matching_network(path)
    assert "does not record its network's configuration" in one_line(err, path)
    load_matching_network(path, network=tiny())
    bad, _ = fit_like(tmp_path / "bad.ckpt", spec={"class_path": "stereo_lightning.models.MCCNNFast",
                                                  "init_args": {"num_layerz": 2}})
    with pytest.raises(InputError) as err:
        load_matching_network(bad)
    assert "does not build as a MatchingNetwork" in one_line(err, bad)


@pytest.mark.parametrize("network", [None, "tiny"])
def test_a_gdn_checkpoint_where_matching_weights_are_expected(tmp_path: Path, network: str | None) -> None:
    from tests.postprocess.gdn_checkpoint import save_gdn_checkpoint

    for record in (True, False):
        path = save_gdn_checkpoint(tmp_path / f"gdn_{record}.ckpt", num_disp=8, record_network=record)
        with pytest.raises(InputError) as err:
            load_matching_network(path, network=tiny() if network else None, owner="fit")
        message = one_line(err, path)
        assert message.startswith("fit: ") and "GDNTask checkpoint" in message and "MatchingCostTask" in message


def test_a_source_that_is_neither_a_file_nor_a_pretrained_name(tmp_path: Path) -> None:
    with pytest.raises(MissingFileError) as err:
        load_matching_network("mccnn_fast", owner="--data.matching")
    message = str(err.value)
    assert message.startswith("--data.matching: ") and "mccnn_fast_mb" in message and "not found" in message
    # A Path is always a file, also when it spells a pretrained name.
    with pytest.raises(MissingFileError, match="not found"):
        load_matching_network(Path("mccnn_fast_mb"))
    with pytest.raises(InputError, match="pretrained_path needs a pretrained name"):
        load_matching_network(tmp_path / "x.ckpt", pretrained_path="w.bin")


def test_a_network_is_returned_as_it_is() -> None:
    net = tiny()
    assert load_matching_network(net) is net
    with pytest.raises(ValueError, match="only goes with"):
        load_matching_network(net, network=tiny())


def test_a_pretrained_name_loads_the_cnes_weights() -> None:
    pytest.importorskip("mc_cnn", reason="pretrained weights: `pip install --no-deps mccnn==1.4.1`")
    from stereo_lightning.models.pretrained import load_mccnn_pretrained

    loaded = load_matching_network("mccnn_fast_mb")
    reference = load_mccnn_pretrained("fast")
    assert isinstance(loaded, MCCNNFast)
    for p, q in zip(loaded.parameters(), reference.parameters(), strict=True):
        assert torch.equal(p, q)
    into = MCCNNFast(in_channels=1, num_layers=5, num_features=64)
    assert load_matching_network("mccnn_fast_mb", network=into) is into
    with pytest.raises(InputError, match="do not fit"):
        load_matching_network("mccnn_fast_mb", network=tiny())


# ------------------------------------------------------------------------------ files classified before reading
def matching_fit_checkpoint(path: Path) -> Path:
    """A MatchingCostTask checkpoint with what ``stereo-lightning fit`` records (the task and the network)."""
    state = {f"network.{k}": v for k, v in tiny().state_dict().items()}
    hparams = {"network": TINY_SPEC, "_class_path": "stereo_lightning.tasks.MatchingCostTask"}
    torch.save({"state_dict": state, "pytorch-lightning_version": "2.6.0", "hyper_parameters": hparams}, path)
    return path


def not_torch_files(folder: Path) -> dict[str, tuple[Path, str]]:
    """Files given by mistake as checkpoints, with what the message must say they are."""
    import zipfile

    import numpy as np

    from stereo_lightning.io import write_image

    # "garbage" parses as the pickle opcode GET with the argument "arbage", which int() rejects.
    (folder / "garbage.ckpt").write_text("garbage\n")
    (folder / "empty.ckpt").write_bytes(b"")
    write_image(folder / "picture.png", np.zeros((4, 4, 3), np.uint8))
    with zipfile.ZipFile(folder / "notes.zip", "w") as archive:
        archive.writestr("notes.txt", "epoch 3")
    return {"text": (folder / "garbage.ckpt", "a text file (starting 'garbage')"),
            "empty": (folder / "empty.ckpt", "an empty file (0 bytes)"),
            "png": (folder / "picture.png", "a PNG image"),
            "zip": (folder / "notes.zip", "a zip archive (1 files: notes.txt)")}


@pytest.mark.parametrize("kind", ["text", "empty", "png", "zip"])
def test_a_file_that_is_not_a_torch_file_is_named_before_it_is_unpickled(tmp_path: Path, kind: str) -> None:
    from stereo_lightning.models.loading import load_gdn

    path, holds = not_torch_files(tmp_path)[kind]
    for load, expected in ((lambda: load_gdn(path, owner="PipelineTask"), "expected the checkpoint of a GDNTask"),
                           (lambda: load_matching_network(path, owner="PipelineTask"),
                            "expected a MatchingCostTask checkpoint")):
        with pytest.raises(InputError) as err:
            load()
        message = one_line(err, path)
        assert f"{path} is not a PyTorch checkpoint: it is {holds}" in message and expected in message, message


def test_a_matching_checkpoint_where_a_gdn_is_expected(tmp_path: Path) -> None:
    from stereo_lightning.models.loading import load_gdn

    path = matching_fit_checkpoint(tmp_path / "mccnn.ckpt")
    with pytest.raises(InputError) as err:
        load_gdn(path, owner="PipelineTask")
    message = one_line(err, path)
    assert message.startswith(f"PipelineTask: {path} is not a GDNTask checkpoint: it holds a MatchingCostTask "
                              "checkpoint (MCCNNFast); expected the checkpoint of a GDNTask"), message


def test_describe_checkpoint_says_what_a_file_holds(tmp_path: Path) -> None:
    from stereo_lightning.models.gdn import GlobalDisparityNetwork
    from stereo_lightning.models.loading import describe_checkpoint
    from tests.postprocess.gdn_checkpoint import save_gdn_checkpoint

    def content(path: Path) -> object:
        return torch.load(path, weights_only=False)

    gdn = content(save_gdn_checkpoint(tmp_path / "gdn.ckpt", num_disp=12))
    assert describe_checkpoint(gdn) == ("gdn", "a GDNTask checkpoint (a GlobalDisparityNetwork of num_disp=12)")
    assert describe_checkpoint(GlobalDisparityNetwork(6).state_dict()) == (
        "gdn", "the state dict of a GlobalDisparityNetwork of num_disp=6")
    assert describe_checkpoint(content(matching_fit_checkpoint(tmp_path / "m.ckpt"))) == (
        "network", "a MatchingCostTask checkpoint (MCCNNFast)")
    assert describe_checkpoint(tiny().state_dict())[0] == "state_dict"
    assert describe_checkpoint({"state_dict": {"loss.weight": torch.ones(1)}}) == (
        "no_weights", "a Lightning checkpoint with no 'network.*' weights")
    assert describe_checkpoint([1, 2]) == ("other", "a list")
    assert describe_checkpoint({"epoch": 3}) == ("other", "a dict without a 'state_dict' (keys: epoch)")
