"""Budget learning-rate schedules (tasks/schedules.py) and dense tile batches in GDNTask."""

from __future__ import annotations

import math
import pickle
from pathlib import Path

import pytest
import torch
from lightning.pytorch import Callback, LightningDataModule, Trainer
from torch.utils.data import DataLoader, Dataset

from stereo_lightning.errors import InputError
from stereo_lightning.models.gdn import GlobalDisparityNetwork
from stereo_lightning.tasks.gdn import GDNTask
from stereo_lightning.tasks.schedules import BudgetSchedule
from tests.tasks.test_gdn_task import D, _Volumes


def _optimizer(lr: float = 1.0) -> torch.optim.Optimizer:
    return torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=lr)


def test_cosine_and_step_factors() -> None:
    cosine = BudgetSchedule(_optimizer(), kind="cosine", final_factor=0.01)
    assert cosine.factor(0.0) == 1.0 and cosine.factor(1.0) == pytest.approx(0.01)
    assert cosine.factor(0.5) == pytest.approx(0.505) and cosine.factor(2.0) == pytest.approx(0.01)
    step = BudgetSchedule(_optimizer(), kind="step", final_factor=0.1)
    assert step.factor(0.749) == 1.0 and step.factor(0.75) == 0.1
    warm = BudgetSchedule(_optimizer(), warmup=0.1)
    assert warm.factor(0.05) == pytest.approx(0.5 * (0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * 0.05))))


def test_own_step_budget_without_a_trainer() -> None:
    opt = _optimizer(2.0)
    schedule = BudgetSchedule(opt, kind="step", max_steps=4, final_factor=0.5)
    lrs = []
    for _ in range(5):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        schedule.step()
    assert lrs == [2.0, 2.0, 2.0, 1.0, 1.0]


@pytest.mark.parametrize("bad", [{"kind": "linear"}, {"final_factor": 2.0}, {"step_at": -0.1}, {"max_steps": 0},
                                 {"max_time": 0}, {"warmup": True}])
def test_bad_options_are_input_errors(bad: dict[str, object]) -> None:
    with pytest.raises(InputError, match="BudgetSchedule"):
        BudgetSchedule(_optimizer(), **bad)  # type: ignore[arg-type]


def _tiles(n: int, tile: int = 5, seed: int = 0) -> list[dict[str, torch.Tensor]]:
    g = torch.Generator().manual_seed(seed)
    items = []
    for _ in range(n):
        disp = torch.randint(1, D - 1, (tile, tile), generator=g).float()
        cost = 0.2 * torch.rand(D, tile + 8, tile + 8, generator=g)
        cost[disp.long()[None], torch.arange(4, 4 + tile)[:, None], torch.arange(4, 4 + tile)] += 0.7
        disp[torch.rand(tile, tile, generator=g) < 0.3] = -1.0  # pixels without a sample
        items.append({"cost": cost, "disp": disp})
    return items


class _TileData(LightningDataModule):
    num_disp = D

    def train_dataloader(self) -> DataLoader:
        items = _tiles(64)
        dataset: Dataset = items  # type: ignore[assignment]  # a list is a map-style data set
        return DataLoader(dataset, batch_size=4, shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return DataLoader(_Volumes(), batch_size=1)


def test_gdn_task_trains_on_tiles_with_a_budget_schedule_that_ends_at_the_final_factor(tmp_path: Path) -> None:
    torch.manual_seed(0)
    schedules: list[BudgetSchedule] = []

    def scheduler(opt: torch.optim.Optimizer) -> BudgetSchedule:
        schedules.append(BudgetSchedule(opt, kind="cosine", final_factor=0.1))
        return schedules[-1]

    task = GDNTask(GlobalDisparityNetwork(D, precision="fp32", residual_scale=5.0),
                   optimizer=lambda p: torch.optim.Adam(p, lr=1e-2), lr_scheduler=scheduler, val_threshold=1.0)
    trainer = Trainer(max_steps=40, accelerator="cpu", logger=False, enable_progress_bar=False,
                      enable_model_summary=False, default_root_dir=tmp_path, enable_checkpointing=False)
    trainer.fit(task, datamodule=_TileData())
    schedule = schedules[0]
    assert schedule.progress == 1.0  # stepped after the 40th of max_steps=40 steps
    assert trainer.optimizers[0].param_groups[0]["lr"] == pytest.approx(1e-2 * schedule.factor(1.0), rel=0.02)
    assert float(trainer.callback_metrics["train/acc1"]) > 0.9
    state = schedule.state_dict()
    assert "_progress_fn" not in state
    pickle.dumps(state)  # a checkpoint holds no trainer


def test_time_budget_drives_the_progress(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from lightning.pytorch.callbacks import Timer

    monkeypatch.setattr(Timer, "time_elapsed", lambda self, stage="train": 30.0)
    schedules: list[BudgetSchedule] = []

    def scheduler(opt: torch.optim.Optimizer) -> BudgetSchedule:
        schedules.append(BudgetSchedule(opt, kind="step", final_factor=0.1, step_at=0.25))
        return schedules[-1]

    task = GDNTask(GlobalDisparityNetwork(D, precision="fp32"), optimizer=lambda p: torch.optim.SGD(p, lr=1.0),
                   lr_scheduler=scheduler)
    trainer = Trainer(max_time={"seconds": 100}, max_steps=1000, limit_train_batches=3, max_epochs=1,
                      accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False,
                      default_root_dir=tmp_path, enable_checkpointing=False, limit_val_batches=0)
    trainer.fit(task, datamodule=_TileData())
    # 3 of 3 batches of a one-epoch budget: the epoch budget is the tightest (30 of 100 s, 3 of 1000 steps)
    assert schedules[0].progress == 1.0
    seen: list[tuple[float, float]] = []

    class _Record(Callback):
        def on_train_batch_end(self, trainer: Trainer, *args: object) -> None:
            seen.append((schedules[-1].progress, trainer.optimizers[0].param_groups[0]["lr"]))

    trainer2 = Trainer(max_time={"seconds": 100}, max_steps=10, max_epochs=100, accelerator="cpu", logger=False,
                       enable_progress_bar=False, enable_model_summary=False, default_root_dir=tmp_path,
                       enable_checkpointing=False, limit_val_batches=0, callbacks=[_Record()])
    trainer2.fit(GDNTask(GlobalDisparityNetwork(D, precision="fp32"), optimizer=lambda p: torch.optim.SGD(p, lr=1.0),
                         lr_scheduler=scheduler), datamodule=_TileData())
    assert seen[0] == (pytest.approx(0.3), pytest.approx(0.1))  # 30 of 100 s: the tightest budget after step 1
