"""Mirrored right views: the pair, its ground truth and visibility, and the stored flipped right volume."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from stereo_lightning.data.datamodules import CostPatchDataModule
from stereo_lightning.data.datasets.synthetic import SyntheticStereoDataset
from stereo_lightning.data.mirrored import MIRRORED_KEY, MIRRORED_SUFFIX, MirroredRightViews, mirror_pair
from stereo_lightning.errors import InputError
from stereo_lightning.models.matching.mccnn import MCCNNFast
from stereo_lightning.postprocess.pipeline import StereoPipeline
from stereo_lightning.postprocess.runner import network_input
from stereo_lightning.tasks.cost_patches import CostVolumeBuilder, image_samples

SYNTH = {"num_pairs": 2, "height": 32, "width": 48, "max_disp": 16, "channels": 1}


def _right_visibility_reference(disp_left: np.ndarray, disp_right: np.ndarray) -> np.ndarray:
    """Plain loops: a right pixel x is visible when x + D_R is inside and the left truth there is within 1 px."""
    h, w = disp_right.shape
    out = np.zeros((h, w), dtype=bool)
    for y in range(h):
        for x in range(w):
            d = disp_right[y, x]
            if not (np.isfinite(d) and d > 0):
                continue
            xl = int(np.rint(x + d))
            if 0 <= xl < w and disp_left[y, xl] > 0 and abs(disp_left[y, xl] - d) <= 1.0:
                out[y, x] = True
    return out


def test_mirror_pair_flips_swaps_and_derives_the_right_view_visibility() -> None:
    sample = SyntheticStereoDataset(**SYNTH)[0]  # type: ignore[arg-type]
    mirrored = mirror_pair(sample)
    assert mirrored[MIRRORED_KEY] is True and mirrored["id"] == f"{sample['id']}{MIRRORED_SUFFIX}"
    assert torch.equal(mirrored["left"], sample["right"].flip(-1))
    assert torch.equal(mirrored["right"], sample["left"].flip(-1))
    assert torch.equal(mirrored["disp"][0], sample["disp_right"][0].flip(-1))
    reference = _right_visibility_reference(sample["disp"][0].numpy(), sample["disp_right"][0].numpy())
    assert np.array_equal(mirrored["nonocc"].numpy(), reference[:, ::-1])
    assert 0.5 < float(mirrored["nonocc"].float().mean()) < 1.0  # occlusions exist, most pixels are visible
    # Mirroring twice gives the original pair back.
    twice = mirror_pair(mirrored)
    for key in ("left", "right", "disp"):
        assert torch.equal(twice[key], sample[key])


def test_mirror_pair_needs_right_view_truth() -> None:
    sample = SyntheticStereoDataset(**SYNTH)[0]  # type: ignore[arg-type]
    del sample["disp_right"]
    with pytest.raises(InputError, match="disp_right"):
        mirror_pair(sample)


def test_mirrored_dataset_appends_the_mirrored_pairs_and_changes_the_fingerprint() -> None:
    base = SyntheticStereoDataset(**SYNTH)  # type: ignore[arg-type]
    views = MirroredRightViews(base)
    assert len(views) == 4 and views.mirrored == [0, 1]
    assert views[1]["id"] == base[1]["id"] and views[3]["id"] == f"{base[1]['id']}{MIRRORED_SUFFIX}"
    other = MirroredRightViews(SyntheticStereoDataset(**{**SYNTH, "seed": 5}))  # type: ignore[arg-type]
    assert views.fingerprint() != other.fingerprint()
    with pytest.raises(IndexError):
        views[4]


def _pipe() -> StereoPipeline:
    return StereoPipeline.preset("middlebury_fast", backend="torch")


def test_the_datamodule_stores_the_flipped_right_volume_with_the_right_view_samples(tmp_path: Path) -> None:
    torch.manual_seed(0)
    net = MCCNNFast(in_channels=1, num_layers=2, num_features=8).eval()
    pipe = _pipe()
    base = SyntheticStereoDataset(**SYNTH)  # type: ignore[arg-type]
    dm = CostPatchDataModule(builder=CostVolumeBuilder(net, pipe, accelerator="cpu"), train_dataset=base,
                             num_disp=16, cache_dir=str(tmp_path), progress=False, mirror_right=True)
    dm.prepare_data()
    assert dm.cost_patch_path.name.startswith("synthetic_")
    sample = base[1]
    with torch.inference_mode():
        lt, rt = network_input(net, sample["left"][None]), network_input(net, sample["right"][None])
        right = net.cost_volume(lt, rt, 16)[1]
        expected = pipe.select(right, 1, lt, rt)[0][0].tanh().neg().add(1.0).flip(-1)
    with h5py.File(dm.cost_patch_path, "r") as f:
        ids = [s.decode() for s in f["meta"]["ids"][()]]
        stored = np.asarray(f["volumes/3"][()], dtype=np.float32).transpose(2, 0, 1)
        samples = f["samples"][()]
    assert ids == [base[0]["id"], base[1]["id"], base[0]["id"] + MIRRORED_SUFFIX, base[1]["id"] + MIRRORED_SUFFIX]
    np.testing.assert_allclose(stored, expected.numpy(), atol=1e-3)  # float16 storage
    want, _ = image_samples(mirror_pair(sample), 16, 3, "mirrored")
    got = samples[samples[:, 0] == 3]
    assert got.shape == want.shape and np.array_equal(got, want)
    # The volume and its samples agree: WTA of the stored volume is within 1 px of the mirrored truth far more
    # often than of that truth read unflipped (the volume's own x is the mirrored one).
    rows, cols, d = got[:, 1].astype(int), got[:, 2].astype(int), got[:, 3]
    wta = stored.argmax(axis=0)
    flipped_truth = mirror_pair(sample)["disp"][0].numpy()[:, ::-1]
    right = float(np.mean(np.abs(wta[rows, cols] - d) <= 1))
    unflipped = float(np.mean(np.abs(wta[rows, cols] - flipped_truth[rows, cols]) <= 1))
    print(right, unflipped)
    assert right > unflipped + 0.2
