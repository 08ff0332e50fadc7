"""``build-cost-patches`` and ``build-patches`` on every ``--dataset`` choice, from the command line."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from stereo_lightning.cli import main
from stereo_lightning.data.cost_patches import read_cost_patch_info
from stereo_lightning.data.datasets import dataset_names
from stereo_lightning.data.patches import read_patch_file_info
from stereo_lightning.losses import HingeLoss
from stereo_lightning.models import MCCNNFast
from stereo_lightning.tasks import MatchingCostTask
from tests.data import fixtures

#: The fixture tree of each dataset name (``None``: the dataset needs no root); its ``--root``.
TREES: dict[str, Callable[[Path], Path] | None] = {
    "eth3d": fixtures.make_eth3d_tree,
    "kitti2012": fixtures.make_kitti2012_tree,
    "kitti2015": fixtures.make_kitti2015_tree,
    "manifest": fixtures.make_manifest,
    "middeval3": fixtures.make_middeval3_tree,
    "middlebury2014": fixtures.make_middlebury2014_tree,
    "middlebury_legacy": lambda root: fixtures.make_legacy_tree(root, 2005),
    "synthetic": None,
}


def test_every_dataset_name_has_a_fixture() -> None:
    assert sorted(TREES) == sorted(dataset_names())


#: ``--dataset_options`` of the datasets that need some (or would be large without).
OPTIONS = {"middlebury_legacy": "{year: 2005}", "synthetic": "{num_pairs: 3, height: 24, width: 40, max_disp: 8}"}


def _root_args(name: str, tmp_path: Path) -> list[str]:
    make = TREES[name]
    args = [] if make is None else ["--root", str(make(tmp_path / "data"))]
    return args + (["--dataset_options", OPTIONS[name]] if name in OPTIONS else [])


def _checkpoint(path: Path) -> Path:
    """A matching-cost checkpoint that records its network (as ``fit`` writes them)."""
    torch.manual_seed(0)
    network = {"class_path": "stereo_lightning.models.MCCNNFast",
               "init_args": {"in_channels": 1, "num_layers": 2, "num_features": 8}}
    task = MatchingCostTask(network=MCCNNFast(in_channels=1, num_layers=2, num_features=8), loss=HingeLoss())
    torch.save({"state_dict": task.state_dict(), "hyper_parameters": {"network": network},
                "pytorch-lightning_version": "2.6"}, path)
    return path


@pytest.mark.parametrize("name", sorted(TREES))
def test_build_cost_patches_on_every_dataset(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    checkpoint = _checkpoint(tmp_path / "net.ckpt")
    main(["build-cost-patches", "--matching", str(checkpoint), "--dataset", name, *_root_args(name, tmp_path),
          "--num_disp", "64", "--cache_dir", str(tmp_path / "cache"), "--accelerator", "cpu", "--progress", "false",
          "--validation", "false"])
    (out,) = (tmp_path / "cache").glob("*.h5")
    info = read_cost_patch_info(out)
    assert info["num_images"] >= 1 and info["num_samples"] > 0


@pytest.mark.parametrize("name", sorted(TREES))
def test_build_patches_on_every_dataset(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "p.h5"
    ids = ["--ids", "[kit_a, pfm_b, png8_c]"] if name == "manifest" else []  # the scenes with ground truth
    main(["build-patches", "--dataset", name, *_root_args(name, tmp_path), *ids, "--output", str(out),
          "--split", "all", "--progress", "false"])
    assert read_patch_file_info(out)["num_images"] >= 1
