"""GDNTask: learning on separable cost patches, whole-volume validation of GDN vs WTA, checks, reloading."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import torch
from lightning.pytorch import LightningDataModule, Trainer
from torch.utils.data import DataLoader, Dataset

from stereo_lightning.models.gdn import GlobalDisparityNetwork
from stereo_lightning.tasks.gdn import GDNTask

D = 12


def patches(n: int, seed: int = 0) -> dict[str, torch.Tensor]:
    """Cost patches whose best plane (largest 1 - tanh(C)) is the target disparity, plus noise."""
    g = torch.Generator().manual_seed(seed)
    disp = torch.randint(1, D - 1, (n,), generator=g).float() + 0.3 * torch.rand(n, generator=g)
    cost = 0.2 * torch.rand(n, D, 9, 9, generator=g)
    cost[torch.arange(n), disp.long()] += 0.7
    return {"cost": cost, "disp": disp}


class _Patches(Dataset):
    def __init__(self, n: int, seed: int) -> None:
        self.data = patches(n, seed)

    def __len__(self) -> int:
        return len(self.data["disp"])

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {k: v[i] for k, v in self.data.items()}


class _Volumes(Dataset):
    """One whole validation volume: a fronto-parallel plane at disparity 5 on a 16 x 20 image."""

    def __len__(self) -> int:
        return 1

    def __getitem__(self, i: int) -> dict[str, Any]:
        g = torch.Generator().manual_seed(3)
        cost = 0.2 * torch.rand(D, 16, 20, generator=g)
        cost[5] += 0.7
        cost[7, :4] += 1.0  # a WTA error the GDN may or may not fix
        valid = torch.ones(16, 20, dtype=torch.bool)
        return {"id": "plane", "max_disp": D, "cost": cost, "disp": torch.full((1, 16, 20), 5.0), "valid": valid,
                "nonocc": valid, "left": torch.rand(1, 16, 20)}


class _Data(LightningDataModule):
    num_disp = D

    def train_dataloader(self) -> DataLoader:
        return DataLoader(_Patches(1024, 0), batch_size=64, shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return DataLoader(_Volumes(), batch_size=1)


def trainer(tmp_path: Path, epochs: int) -> Trainer:
    return Trainer(max_epochs=epochs, accelerator="cpu", logger=False, enable_progress_bar=False,
                   enable_model_summary=False, default_root_dir=tmp_path, enable_checkpointing=False)


def test_gdn_task_learns_and_validates(tmp_path: Path) -> None:
    torch.manual_seed(0)
    task = GDNTask(GlobalDisparityNetwork(D, precision="fp32"), optimizer=lambda p: torch.optim.Adam(p, lr=3e-3),
                   val_threshold=1.0, num_logged_images=1)
    before = task.network(patches(256, 9)["cost"])["log_prob"].argmax(1)
    trainer(tmp_path, 8).fit(task, datamodule=_Data())
    metrics = task.trainer.callback_metrics
    test = patches(256, 9)
    after = task.network(test["cost"])["log_prob"].argmax(1)
    accuracy = float(((after.float() - test["disp"]).abs() <= 1).float().mean())
    assert accuracy > 0.9 > float(((before.float() - test["disp"]).abs() <= 1).float().mean())
    for key in ("train/loss", "train/nll", "train/bce", "train/label_rate", "train/acc1", "val/bad", "val/bad2",
                "val/wta_bad", "val/wta_bad2", "val/epe", "val/wta_epe", "val/ece"):
        assert key in metrics, key
    # winner-takes-all of the validation volume is wrong exactly on the 4 x 20 block raised at plane 7
    assert float(metrics["val/wta_bad"]) == pytest.approx(100.0 * 80 / 320, abs=1e-4)
    assert task.reliability is not None and float(task.reliability["count"].sum()) == 320
    assert len(task.image_examples) == 1 and task.confidence_sample


def test_gdn_task_checks_the_data_disparities(tmp_path: Path) -> None:
    task = GDNTask(GlobalDisparityNetwork(D + 1, precision="fp32"))
    with pytest.raises(ValueError, match=r"num_disp=12 .* num_disp=13"):
        trainer(tmp_path, 1).fit(task, datamodule=_Data())


def test_gdn_task_rejects_another_network() -> None:
    with pytest.raises(TypeError, match="GlobalDisparityNetwork"):
        GDNTask(torch.nn.Linear(2, 2))  # type: ignore[arg-type]


def test_gdn_task_checkpoint_reloads(tmp_path: Path) -> None:
    task = GDNTask(GlobalDisparityNetwork(D, precision="fp32"), val_threshold=2.0)
    run = trainer(tmp_path, 1)
    run.fit(task, datamodule=_Data())
    path = tmp_path / "gdn.ckpt"
    run.save_checkpoint(path)
    loaded = GDNTask.load_from_checkpoint(path, network=GlobalDisparityNetwork(D, precision="fp32"))
    assert loaded.val_threshold == 2.0
    for a, b in zip(task.network.state_dict().values(), loaded.network.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def spiked_patches(n: int, seed: int) -> dict[str, torch.Tensor]:
    """Patches whose true plane is high over the whole window; half carry a brighter spike at the centre only.

    Winner-takes-all reads the centre pixel, so it picks the spike wherever there is one; a network that reads the
    window can learn that a plane without support around the centre is the wrong one.
    """
    g = torch.Generator().manual_seed(seed)
    disp = torch.randint(1, D - 1, (n,), generator=g).float()
    cost = 0.05 + 0.2 * torch.rand(n, D, 9, 9, generator=g)
    rows = torch.arange(n)
    cost[rows, disp.long()] += 0.5
    spiked = rows[: n // 2]
    distractor = (disp[: n // 2].long() + torch.randint(3, D - 2, (n // 2,), generator=g)) % D
    cost[spiked, distractor, 4, 4] += 0.9
    return {"cost": cost, "disp": disp}


def test_the_equivariant_gdn_with_the_window_nll_learns_to_beat_its_wta_start(tmp_path: Path) -> None:
    from stereo_lightning.losses import ReflectiveLoss
    from stereo_lightning.models import EquivariantGDN

    class _Spiked(_Patches):
        def __init__(self, n: int, seed: int) -> None:
            self.data = spiked_patches(n, seed)

    class _SpikedData(_Data):
        def train_dataloader(self) -> DataLoader:
            return DataLoader(_Spiked(1024, 0), batch_size=64, shuffle=True)

    torch.manual_seed(0)
    network = EquivariantGDN(D, precision="fp32", residual_scale=1.0)
    task = GDNTask(network, loss=ReflectiveLoss(target_weights="window", window_radius=1.0, label_threshold=1.0),
                   optimizer=lambda p: torch.optim.Adam(p, lr=3e-3), val_threshold=1.0, num_logged_images=0)
    test = spiked_patches(512, 9)
    with torch.no_grad():
        start = network(test["cost"])["log_prob"].argmax(1).float()
    wta = test["cost"][:, :, 4, 4].argmax(1).float()
    assert torch.equal(start, wta)  # the residual start is winner-takes-all
    trainer(tmp_path, 6).fit(task, datamodule=_SpikedData())
    with torch.no_grad():
        after = network(test["cost"])["log_prob"].argmax(1).float()

    def accuracy(pred: torch.Tensor) -> float:
        return float(((pred - test["disp"]).abs() <= 1).float().mean())

    assert accuracy(wta) == pytest.approx(0.5, abs=0.02)  # every spiked patch is a WTA error
    assert accuracy(after) > 0.9
