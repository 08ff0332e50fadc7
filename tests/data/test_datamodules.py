"""Tests for the dataset names, the patch data modules and the build-patches tool."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import h5py
import pytest
import torch
from lightning.pytorch import LightningModule, Trainer

from stereo_lightning.data.datamodules import (
    Kitti2015PatchDataModule,
    PatchDataModule,
    SyntheticPatchDataModule,
    default_patch_path,
)
from stereo_lightning.data.datasets import (
    Kitti2012Dataset,
    Kitti2015Dataset,
    MiddEval3Dataset,
    Middlebury2014Dataset,
    SyntheticStereoDataset,
    dataset_class,
    dataset_names,
    make_dataset,
)
from stereo_lightning.data.patches import (
    EpochShuffleSampler,
    PatchAugmentation,
    PatchPairDataset,
    patch_file_status,
    read_patch_file_info,
)
from stereo_lightning.data.storage import ExistingFileError
from stereo_lightning.tools.build_patches import build_patches
from tests.data import fixtures

SMALL = {"num_pairs": 6, "height": 32, "width": 64, "max_disp": 12}


def small_module(tmp_path: Path, **kwargs: Any) -> SyntheticPatchDataModule:
    options: dict[str, Any] = {"patch_file": str(tmp_path / "p.h5"), "batch_size": 8, "val_fraction": 0.34}
    options.update(kwargs)
    return SyntheticPatchDataModule(**{**SMALL, **options})


# ------------------------------------------------------------------------------------------------- names


def test_dataset_names_and_defaults() -> None:
    assert sorted(dataset_names()) == ["eth3d", "kitti2012", "kitti2015", "manifest", "middeval3", "middlebury2014",
                                       "middlebury_legacy", "synthetic"]
    assert dataset_class("kitti2015") is Kitti2015Dataset and dataset_class("KITTI2012") is Kitti2012Dataset
    assert Kitti2015Dataset.bottom_crop == 350 and Kitti2012Dataset.bottom_crop == 350
    assert MiddEval3Dataset.bottom_crop is None
    assert Kitti2012Dataset.augmentation_preset == "kitti"
    assert Middlebury2014Dataset.augmentation_preset == "middlebury"
    assert dataset_class("synthetic") is SyntheticStereoDataset
    assert dataset_class("stereo_lightning.data.datasets.SyntheticStereoDataset") is SyntheticStereoDataset
    assert dataset_class("stereo_lightning.data.datasets:SyntheticStereoDataset") is SyntheticStereoDataset
    with pytest.raises(ValueError, match="StereoDataset subclass"):
        dataset_class("stereo_lightning.data.patches:PatchPairDataset")
    with pytest.raises(ValueError, match="unknown name 'kitti'"):
        dataset_class("kitti")
    with pytest.raises(ValueError, match="NoSuchClass"):
        dataset_class("stereo_lightning.data.patches.NoSuchClass")
    with pytest.raises(ValueError, match="root is required"):
        make_dataset("kitti2015")
    ds = make_dataset("synthetic", None, split="val", channels=1, ids=None, **SMALL)
    assert len(ds) < 6 and ds[0]["left"].shape == (1, 32, 64)


# ------------------------------------------------------------------------------------------------- module


def test_prepare_setup_and_loaders(tmp_path: Path) -> None:
    dm = small_module(tmp_path, patch_size=9, max_val_pairs=1)
    dm.prepare_data()
    assert patch_file_status(dm.patch_path, dm.fingerprint) == "current"
    info = read_patch_file_info(dm.patch_path)
    train, val = dm.split_datasets()
    assert info["ids"] == train.ids and set(train.ids).isdisjoint(val.ids)
    dm.setup("fit")
    assert isinstance(dm.train_set, PatchPairDataset) and len(dm.train_set) == info["num_positions"]
    loader = dm.train_dataloader()
    assert isinstance(loader.sampler, EpochShuffleSampler)
    batch = next(iter(loader))
    assert set(batch) == {"left", "pos", "neg"}
    assert batch["left"].shape == (8, 1, 9, 9)  # batch_size counts positions
    val_batches = list(dm.val_dataloader())
    assert len(val_batches) == 1 and dm.val_ids == [val.ids[0]]
    sample = val_batches[0]
    assert sample["left"].shape == (1, 1, 32, 64) and sample["disp"].shape == (1, 1, 32, 64)
    assert sample["left"].min() >= 0 and sample["left"].max() <= 1  # as the dataset gives them
    assert sample["id"] == [val.ids[0]]
    assert dm.max_disp == 12
    assert Kitti2015PatchDataModule(root="x", max_disp=40).max_disp == 40  # the override, no dataset read


def test_crops_and_colour(tmp_path: Path) -> None:
    dm = small_module(tmp_path, channels=3, crop_bottom=20, val_crop=(16, 40))
    dm.prepare_data()
    info = read_patch_file_info(dm.patch_path)
    assert (info["image_sizes"] == [3, 20, 64]).all() and (info["crop_top"] == 12).all()
    dm.setup("fit")
    assert next(iter(dm.train_dataloader()))["pos"].shape == (8, 3, 11, 11)
    full = dm.split_datasets()[1][0]
    sample = dm.val_set[0]
    assert sample["left"].shape == (3, 16, 40) and sample["nonocc"].shape == (16, 40)
    # bottom 20 rows (12..31), then the centre 16 of them (14..29) and columns 12..51
    assert torch.equal(sample["left"], full["left"][:, 14:30, 12:52])
    assert torch.equal(sample["disp"], full["disp"][:, 14:30, 12:52])


def test_default_patch_path_tracks_the_fingerprint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    dm = SyntheticPatchDataModule(**SMALL)
    path = dm.patch_path
    assert path == default_patch_path("synthetic", dm.fingerprint)
    assert path.parent == Path("data/patches") and path.name.startswith("synthetic_") and path.suffix == ".h5"
    other = SyntheticPatchDataModule(**SMALL, channels=3)
    assert other.patch_path != path
    assert SyntheticPatchDataModule(**SMALL).patch_path == path
    assert default_patch_path("pkg.mod:Cls", "abcdef0123").name == "pkg_mod_Cls_abcdef01.h5"


def test_explicit_ids(tmp_path: Path) -> None:
    ids = make_dataset("synthetic", None, **SMALL).ids
    dm = small_module(tmp_path, val_ids=ids[:2])
    train, val = dm.split_datasets()
    assert val.ids == ids[:2] and train.ids == ids[2:]
    dm = small_module(tmp_path, train_ids=ids[1:3])
    train, val = dm.split_datasets()
    assert train.ids == ids[1:3] and val.ids == [ids[0], *ids[3:]]
    with pytest.raises(KeyError, match="nope"):
        small_module(tmp_path, val_ids=["nope"]).split_datasets()


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="channels"):
        SyntheticPatchDataModule(channels=2)
    with pytest.raises(ValueError, match="unknown name"):
        PatchDataModule("nope")
    with pytest.raises(ValueError, match="val_crop"):
        SyntheticPatchDataModule(val_crop=(0, 4))
    with pytest.raises(ValueError, match="batch_size"):
        Kitti2015PatchDataModule(root="x", batch_size=0)


def test_extra_manifests(tmp_path: Path) -> None:
    missing = str(tmp_path / "missing.json")
    dm = small_module(tmp_path, extra_manifests=[missing])
    with pytest.warns(UserWarning, match="not found"):
        assert len(dm.train_datasets()) == 1
    with pytest.raises(FileNotFoundError, match=r"missing\.json"):
        small_module(tmp_path, extra_manifests=[missing], skip_missing_extra=False).train_datasets()


def test_extra_manifest_pairs_join_the_patch_file(tmp_path: Path, realdata: Path) -> None:
    scenes = json.loads((realdata / "scenes.json").read_text())["scenes"]
    keep = "mb2001_sawtooth"
    assert keep in {s["id"] for s in scenes}
    # exclude is matched on id and family: drop every scene but this one
    exclude = f"^(?!{keep}$|Middlebury 2001$)"
    dm = small_module(tmp_path, extra_manifests=[str(realdata / "scenes.json")], extra_exclude=exclude)
    dm.prepare_data()
    info = read_patch_file_info(dm.patch_path)
    assert info["ids"][-1] == keep and info["source"].tolist()[-1] == 1
    assert info["source"].tolist().count(1) == 1
    assert info["offsets"][-1] - info["offsets"][-2] > 1000  # the real pair contributes positions


def test_workers_give_the_same_batches(tmp_path: Path) -> None:
    first = small_module(tmp_path, num_workers=0)
    first.prepare_data()
    first.setup("fit")
    second = small_module(tmp_path, num_workers=2)
    second.setup("fit")
    a = next(iter(first.train_dataloader()))
    b = next(iter(second.train_dataloader()))
    for key in a:
        assert torch.equal(a[key], b[key])


class _Recorder(LightningModule):
    """Records a checksum of every training batch; validation only checks the batch layout."""

    def __init__(self) -> None:
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(()))
        self.sums: list[tuple[int, float]] = []

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        self.sums.append((self.current_epoch, float(batch["left"].sum() + batch["pos"].sum() + batch["neg"].sum())))
        return self.weight * batch["left"].mean()

    def validation_step(self, batch: dict, batch_idx: int) -> None:
        assert batch["left"].dim() == 4 and "disp" in batch

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.SGD(self.parameters(), lr=0.1)


def test_fit_with_lightning_gives_new_augmentation_each_epoch(tmp_path: Path) -> None:
    dm = small_module(tmp_path)
    model = _Recorder()
    trainer = Trainer(accelerator="cpu", devices=1, max_epochs=2, limit_train_batches=2, limit_val_batches=1,
                      logger=False, enable_checkpointing=False, enable_progress_bar=False,
                      enable_model_summary=False, default_root_dir=str(tmp_path), num_sanity_val_steps=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        trainer.fit(model, datamodule=dm)
    assert isinstance(trainer.train_dataloader.sampler, EpochShuffleSampler)
    by_epoch = {e: [s for ep, s in model.sums if ep == e] for e in (0, 1)}
    assert len(by_epoch[0]) == len(by_epoch[1]) == 2
    assert by_epoch[0] != by_epoch[1]
    # the same run again gives the same batches
    again = _Recorder()
    trainer = Trainer(accelerator="cpu", devices=1, max_epochs=2, limit_train_batches=2, limit_val_batches=0,
                      logger=False, enable_checkpointing=False, enable_progress_bar=False,
                      enable_model_summary=False, default_root_dir=str(tmp_path))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        trainer.fit(again, datamodule=small_module(tmp_path))
    assert again.sums == model.sums


# --------------------------------------------------------------------------------------------------- tool


def test_build_patches_tool(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    monkeypatch.chdir(tmp_path)
    out = build_patches("synthetic", progress=False, **SMALL)
    assert "training positions" in capsys.readouterr().out
    dm = SyntheticPatchDataModule(**SMALL)
    assert Path(out) == dm.patch_path and patch_file_status(out, dm.fingerprint) == "current"
    val = build_patches("synthetic", split="val", progress=False, **SMALL)
    assert val != out and read_patch_file_info(val)["ids"] == dm.split_datasets()[1].ids
    explicit = build_patches("synthetic", output=str(tmp_path / "x.h5"), channels=3, progress=False, **SMALL)
    assert explicit == str(tmp_path / "x.h5") and read_patch_file_info(explicit)["channels"] == 3
    with pytest.raises(ValueError, match="split"):
        build_patches("synthetic", split="test", progress=False, **SMALL)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="resolution"):
        build_patches("synthetic", progress=False, resolution="Q")  # not an option of the synthetic pairs


def test_a_patch_file_of_other_data_is_only_replaced_with_force_rebuild(tmp_path: Path,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    first = small_module(tmp_path)
    first.prepare_data()
    path = first.patch_path
    before = path.read_bytes()
    other = small_module(tmp_path, channels=3)
    with pytest.raises(ExistingFileError, match=r"p\.h5 holds other data: 4 images.*differs in datasets, channels"):
        other.prepare_data()
    with pytest.raises(ExistingFileError):
        other.setup("fit")
    assert path.read_bytes() == before
    forced = small_module(tmp_path, channels=3, force_rebuild=True)
    forced.prepare_data()
    forced.setup("fit")
    assert read_patch_file_info(path)["channels"] == 3 and patch_file_status(path, forced.fingerprint) == "current"
    # the default cache path is the module's own: a stale file there is rebuilt without asking
    cached = SyntheticPatchDataModule(**SMALL, batch_size=8)
    cached.prepare_data()
    default = cached.patch_path
    with h5py.File(default, "a") as f:
        f.attrs["fingerprint"] = "0" * 64  # as if built from other data under the same name
    cached.prepare_data()
    assert patch_file_status(default, cached.fingerprint) == "current"


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    repo = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": str(repo / "src"), "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "stereo_lightning", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300, check=False)


def test_build_patches_command_keeps_an_output_of_other_data_unless_forced(tmp_path: Path) -> None:
    manifest = fixtures.make_manifest(tmp_path / "m")
    out = tmp_path / "mine.h5"
    base = ["build-patches", "--dataset", "manifest", "--root", str(manifest), "--split", "all", "--output", str(out),
            "--progress", "false"]
    build_patches("manifest", root=str(manifest), split="all", output=str(out), ids=["kit_a", "pfm_b", "png8_c"],
                  progress=False)
    before = out.read_bytes()
    refused = _cli(*base, "--ids", "[kit_a]", cwd=tmp_path)
    assert refused.returncode != 0
    assert f"patch file {out} holds other data: 3 images, ids [kit_a, pfm_b, png8_c]" in refused.stderr
    assert "Asked for: 1 images" in refused.stderr and "--force" in refused.stderr
    assert out.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["m", "mine.h5"]
    build_patches("manifest", root=str(manifest), split="all", output=str(out), ids=["kit_a"], force=True,
                  progress=False)
    assert read_patch_file_info(out)["ids"] == ["kit_a"]


# ------------------------------------------------------------------------------------------ benchmark modules


def test_benchmark_modules_match_the_generic_module_on_their_dataset(tmp_path: Path) -> None:
    from stereo_lightning.data import datamodules as dms

    for cls, dataset in ((dms.Kitti2012PatchDataModule, Kitti2012Dataset), (dms.Kitti2015PatchDataModule,
                                                                            Kitti2015Dataset),
                         (dms.MiddEval3PatchDataModule, MiddEval3Dataset)):
        module, generic = cls(root="x"), PatchDataModule(dataset.name, "x")
        assert module.dataset_class is dataset and module.dataset_name == dataset.name
        assert module.crop_bottom == generic.crop_bottom and module.augmentation == generic.augmentation
    kitti = dms.Kitti2015PatchDataModule(root="x")
    assert kitti.crop_bottom == 350 and kitti.augmentation == PatchAugmentation.kitti()
    assert dms.Kitti2015PatchDataModule(root="x", crop_bottom=0).crop_bottom is None
    assert dms.MiddEval3PatchDataModule(root="x").augmentation == PatchAugmentation.middlebury()
    # the typed module builds the dataset the name gives for the same options
    typed = small_module(tmp_path)
    named = make_dataset("synthetic", None, split="val", val_fraction=0.34, channels=1, **SMALL)
    assert typed.split_datasets()[1].ids == named.ids
    assert typed.max_disp == 12
    assert json.dumps(dict(typed.hparams))  # plain values only (weights_only checkpoints)


def test_dataset_pairs_with_dataset_options(tmp_path: Path) -> None:
    from stereo_lightning.data import StereoPairDataModule
    from tests.data import fixtures

    root = fixtures.make_kitti2015_tree(tmp_path / "k15")
    typed = StereoPairDataModule(dataset=Kitti2015Dataset(root, ground_truth="noc"))
    named = StereoPairDataModule(dataset="kitti2015", root=str(root), split="all")
    assert typed.pairs.ids == named.pairs.ids
    a, b = typed.pairs[0], named.pairs[0]
    assert torch.equal(a["left"], b["left"]) and torch.equal(a["valid"], a["nonocc"])
    assert not torch.equal(b["valid"], b["nonocc"])  # "all" ground truth by default
