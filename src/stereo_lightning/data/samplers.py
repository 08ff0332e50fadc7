"""Samplers of patch training.

:class:`EpochShuffleSampler` yields ``(epoch, index)`` pairs so that
:class:`~stereo_lightning.data.patches.PatchPairDataset` keys its random numbers on the epoch in any worker process.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import torch
from torch.utils.data import Dataset, DistributedSampler

__all__ = ["EpochShuffleSampler"]


class EpochShuffleSampler(DistributedSampler[Any]):
    """A :class:`~torch.utils.data.DistributedSampler` that yields ``(epoch, index)`` pairs.

    The pairs let :class:`PatchPairDataset` key its random numbers on the epoch in any worker process. Being a
    ``DistributedSampler``, Lightning keeps it under DDP (it would replace a plain sampler) and calls
    :meth:`set_epoch` every epoch; the shuffled order is ``torch.randperm`` seeded with ``seed + epoch``, split
    across ranks.

    Args:
        dataset: the dataset (only its length is used).
        num_replicas: number of processes; ``None``: the initialised process group's world size, else 1.
        rank: this process's rank; ``None``: from the process group, else 0.
        shuffle: shuffle every epoch.
        seed: shuffle seed.
        drop_last: drop the tail instead of padding every rank to the same length.
    """

    def __init__(
        self,
        dataset: Dataset[Any],
        num_replicas: int | None = None,
        rank: int | None = None,
        shuffle: bool = True,
        seed: int = 0,
        drop_last: bool = False,
    ) -> None:
        """See the class docstring."""
        distributed = torch.distributed.is_available() and torch.distributed.is_initialized()
        if num_replicas is None:
            num_replicas = torch.distributed.get_world_size() if distributed else 1
        if rank is None:
            rank = torch.distributed.get_rank() if distributed else 0
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=shuffle, seed=seed,
                         drop_last=drop_last)

    # The base yields indices; this sampler yields (epoch, index) pairs for PatchPairDataset.__getitem__ (hence
    # ``DistributedSampler[Any]``: the items are not the base's ints).
    def __iter__(self) -> Iterator[tuple[int, int]]:
        """Yield ``(epoch, index)`` for this rank's share of the (shuffled) indices."""
        epoch = int(self.epoch)
        for index in super().__iter__():
            yield (epoch, int(index))
