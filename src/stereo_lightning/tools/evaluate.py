"""``stereo-lightning evaluate``: winner-takes-all error of a matching-cost checkpoint on full stereo pairs.

The scoring is :class:`~stereo_lightning.tasks.MatchingCostTask`'s own ``test`` loop (a Lightning ``Trainer.test``
run), so the numbers are those the task reports during training.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Literal

import torch
from lightning.pytorch import Callback, LightningModule, Trainer
from torch.utils.data import DataLoader, Dataset

from stereo_lightning.callbacks.stop_on_signal import StopOnSignal
from stereo_lightning.data.transforms import ToChannels
from stereo_lightning.errors import InputError
from stereo_lightning.io import write_image
from stereo_lightning.models.loading import load_matching_network
from stereo_lightning.models.matching.base import MatchingNetwork
from stereo_lightning.viz import disparity_comparison

__all__ = ["evaluate", "format_table", "reinitialised", "wta_errors"]

MaskArg = Literal["all", "noc", "valid", "nonocc"]


def reinitialised(network: MatchingNetwork, seed: int = 0) -> MatchingNetwork:
    """A copy of ``network`` with freshly initialised weights (the "untrained" baseline of a comparison)."""
    fresh = copy.deepcopy(network)
    torch.manual_seed(seed)
    reset = getattr(fresh, "reset_parameters", None)
    if callable(reset):
        reset()
    else:
        for module in fresh.modules():
            module_reset = getattr(module, "reset_parameters", None)
            if module is not fresh and callable(module_reset):
                module_reset()
    return fresh


class _NetworkChannels(Dataset[Any]):
    """The pairs of a dataset in the channel count of the network (:class:`~.data.transforms.ToChannels`)."""

    def __init__(self, dataset: Any, in_channels: int) -> None:
        self.dataset = dataset
        self.to_channels = ToChannels(in_channels)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> dict[str, Any]:
        sample = dict(self.dataset[index])
        if "disp" not in sample:
            raise InputError(f"evaluate: pair {sample['id']} has no ground truth; evaluate needs GT")
        return self.to_channels(sample)


class _PairReport(Callback):
    """Prints one line per scored pair and writes its disparity / error picture."""

    def __init__(self, total: int, threshold: float, output_dir: Path | None, progress: bool) -> None:
        self.total = total
        self.threshold = threshold
        self.output_dir = output_dir
        self.progress = progress

    def on_test_batch_end(self, trainer: Trainer, pl_module: LightningModule, outputs: Any, batch: Any,
                          batch_idx: int, dataloader_idx: int = 0) -> None:
        """Report the pair just scored (``outputs`` is the task's row with ``disp``)."""
        if self.progress:
            print(f"[{batch_idx + 1}/{self.total}] {outputs['id']}: bad-{self.threshold:g} {outputs['bad']:.2f} %  "
                  f"EPE {outputs['epe']:.2f}  ({outputs['seconds']:.1f} s)")
        if self.output_dir is None:
            return
        disp = outputs["disp"][0, 0].float().cpu().numpy()
        target = batch["disp"][0, 0].float().cpu().numpy()
        mask = (batch["nonocc"] if pl_module.val_mask == "noc" else batch["valid"])[0].cpu().numpy()
        max_disp = float(torch.as_tensor(batch["max_disp"]).reshape(-1)[0])
        picture = disparity_comparison({"WTA": disp}, target, mask.astype(bool), max_disp=max_disp,
                                       threshold=self.threshold, rates={"WTA": float(outputs["bad"])})
        write_image(self.output_dir / f"{outputs['id']}_wta.png", picture)


def wta_errors(
    network: MatchingNetwork,
    dataset: Any,
    threshold: float = 2.0,
    mask: MaskArg = "all",
    device: torch.device | str = "cpu",
    output_dir: str | Path | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Winner-takes-all disparity and its errors on every pair of ``dataset``: a ``MatchingCostTask`` test run.

    Args:
        network: matching-cost network (its ``in_channels`` decides gray or colour input).
        dataset: a :class:`~stereo_lightning.data.datasets.StereoDataset` (items with ground truth).
        threshold: bad-pixel threshold in pixels.
        mask: score every GT pixel (``"all"``) or non-occluded ones only (``"noc"``; the old spellings
            ``"valid"`` / ``"nonocc"`` are accepted).
        device: torch device, or its name (``cpu``, ``cuda``, ``cuda:1``).
        output_dir: if given, writes ``<id>_wta.png`` (ground truth, the titled disparity, its error map, a colour
            bar and the error colours) per pair.
        progress: print one line per pair.

    Returns:
        One row per pair: ``id``, ``bad`` (percent), ``epe``, ``seconds``.
    """
    from stereo_lightning.tasks.matching_cost import MatchingCostTask

    task = MatchingCostTask(network=network, loss=torch.nn.Identity(), val_threshold=threshold, val_mask=mask,
                            extra_thresholds=(), num_logged_images=0)
    out = Path(output_dir) if output_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    dev = torch.device(device)
    trainer = Trainer(accelerator="gpu" if dev.type == "cuda" else "cpu",
                      devices=[dev.index or 0] if dev.type == "cuda" else 1, logger=False,
                      enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                      callbacks=[_PairReport(len(dataset), threshold, out, progress), StopOnSignal(
                          unit="pair", kept=(f"the pictures in {out} are complete; " if out is not None else "")
                          + "the table and --json_out come at the end, so none was written",
                          resume="rerun the same command")])
    loader = DataLoader(_NetworkChannels(dataset, network.in_channels), batch_size=1, shuffle=False)
    trainer.test(task, dataloaders=loader, verbose=False)
    return list(task.pair_rows)


def format_table(columns: dict[str, list[dict[str, Any]]], threshold: float) -> str:
    """Markdown table: one row per pair, one column per evaluated network, and the mean."""
    names = list(columns)
    ids = [r["id"] for r in columns[names[0]]]
    lines = [
        "| pair | " + " | ".join(f"{n} bad-{threshold:g} %" for n in names) + " |",
        "|---|" + "---:|" * len(names),
    ]
    for k, pair in enumerate(ids):
        lines.append(f"| {pair} | " + " | ".join(f"{columns[n][k]['bad']:.2f}" for n in names) + " |")
    means = [sum(r["bad"] for r in columns[n]) / max(len(columns[n]), 1) for n in names]
    lines.append("| **mean** | " + " | ".join(f"**{m:.2f}**" for m in means) + " |")
    return "\n".join(lines)


def evaluate(
    checkpoint: str,
    dataset: str = "manifest",
    root: str | None = "../shared/realdata/scenes.json",
    include: str | None = None,
    exclude: str | None = None,
    threshold: float = 2.0,
    mask: MaskArg = "all",
    compare_untrained: bool = False,
    output_dir: str | None = None,
    json_out: str | None = None,
    device: str = "cpu",
) -> dict[str, Any]:
    """Print the winner-takes-all bad-N table of a checkpoint on a dataset (default: the manifest of real pairs).

    Args:
        checkpoint: a ``MatchingCostTask`` checkpoint (``.ckpt``).
        dataset: dataset name (:attr:`~stereo_lightning.data.datasets.StereoDataset.name`: ``manifest``,
            ``kitti2012``, ``kitti2015``, ``middeval3``, ...) or the import path of a dataset class.
        root: dataset root (for ``manifest``: the JSON file).
        include: regex on scene id / family to keep (manifest only).
        exclude: regex on scene id / family to drop (manifest only).
        threshold: bad-pixel threshold in pixels.
        mask: ``all`` (every GT pixel) or ``noc`` (non-occluded); ``valid`` / ``nonocc`` are accepted.
        compare_untrained: also evaluate the same architecture with fresh weights.
        output_dir: folder for per-pair disparity / error pictures.
        json_out: write the rows as JSON there.
        device: torch device.

    Returns:
        ``{"trained": rows, "untrained": rows?}``.
    """
    from stereo_lightning.data.datasets import make_dataset
    from stereo_lightning.reporting import write_rows_json

    options: dict[str, Any] = {}
    if dataset == "manifest":
        options = {"include": include, "exclude": exclude}
    ds: Any = make_dataset(dataset, root, **options)
    if len(ds) == 0:
        raise InputError(f"evaluate: no pairs selected from {root} (include={include!r}, exclude={exclude!r})")
    network = load_matching_network(checkpoint, owner="evaluate")
    results = {"trained": wta_errors(network, ds, threshold, mask, device, output_dir)}
    if compare_untrained:
        results["untrained"] = wta_errors(reinitialised(network), ds, threshold, mask, device, None)
    print(format_table(results, threshold))
    if json_out is not None:
        write_rows_json(json_out, results)
    return results
