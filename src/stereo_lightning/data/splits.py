"""Seeded train/validation splits, as in the MC-CNN / λ-ResMatch preprocessing.

The reference code seeds the generator (``torch.manualSeed(42)``), draws a random permutation of
the training images and takes the **first** ``num_val`` of them for validation; the rest is
training. KITTI uses exactly 40 validation images (of 194 for 2012, 200 for 2015).

The permutation here is **PyTorch's** ``torch.randperm`` with a ``torch.Generator`` seeded by
``seed``, not Lua Torch's, so the actual scene ids differ from those of the reference code even
with the same seed; only the procedure and the sizes are the same.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import torch

__all__ = ["REALDATA_VAL_IDS", "Split", "num_val_items", "select_split", "split_indices"]

Split = Literal["all", "train", "val"]

#: The validation scenes of every configuration on ``../shared/realdata/scenes.json``, split by family so that no
#: sibling of a validation scene trains (Cloth1-4, Wood1-2, the 2005 scenes against their MiddEval3 versions):
#: three Middlebury 2005 half-size scenes, the 2006 Cloth and Wood families (half and third size), two Middlebury
#: 2014 quarter-size scenes. The configurations train on the rest that fits their D (``train_ids: null``).
REALDATA_VAL_IDS: tuple[str, ...] = (
    "mb2005h_laundry", "mb2005h_moebius", "mb2005h_reindeer", "mb2006h_cloth3", "mb2006t3_cloth1",
    "mb2006t3_cloth2", "mb2006t3_cloth4", "mb2006h_wood2", "mb2006t3_wood1", "mbe3q_playroom", "mbe3q_recycle",
)


def num_val_items(n: int, val_fraction: float = 0.2, num_val: int | None = None) -> int:
    """Number of validation items among ``n``.

    Args:
        n: number of items.
        val_fraction: fraction used when ``num_val`` is None; ``val_fraction * n`` rounded half up.
        num_val: exact count, overriding ``val_fraction``.

    Returns:
        The count, in ``[0, n]``.
    """
    if n < 0:
        raise ValueError(f"n must be non-negative, got {n}")
    if num_val is not None:
        if num_val < 0 or num_val > n:
            raise ValueError(f"num_val must be in [0, {n}] for {n} items, got {num_val}")
        return int(num_val)
    if not 0.0 <= val_fraction <= 1.0:
        raise ValueError(f"val_fraction must be in [0, 1], got {val_fraction}")
    return min(n, math.floor(val_fraction * n + 0.5))


def split_indices(
    n: int, val_fraction: float = 0.2, seed: int = 42, num_val: int | None = None
) -> tuple[list[int], list[int]]:
    """Split ``range(n)`` into training and validation indices.

    ``perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed))``; the first
    ``num_val`` entries of ``perm`` are validation, the others training.

    Args:
        n: number of items.
        val_fraction: validation fraction when ``num_val`` is None (rounded half up).
        seed: generator seed (42 in the reference code).
        num_val: exact number of validation items.

    Returns:
        ``(train, val)``: two disjoint lists of indices, each in increasing order.
    """
    k = num_val_items(n, val_fraction, num_val)
    generator = torch.Generator().manual_seed(int(seed))
    perm = torch.randperm(n, generator=generator).tolist()
    return sorted(perm[k:]), sorted(perm[:k])


def select_split(
    keys: Sequence[str],
    split: Split,
    val_fraction: float = 0.2,
    seed: int = 42,
    num_val: int | None = None,
) -> list[str]:
    """Keys of one split, in their original order.

    Args:
        keys: distinct item keys (e.g. scene names), in a fixed (sorted or manifest) order.
        split: ``"all"``, ``"train"`` or ``"val"``.
        val_fraction: see :func:`split_indices`.
        seed: see :func:`split_indices`.
        num_val: see :func:`split_indices`.

    Returns:
        The selected keys.
    """
    if len(set(keys)) != len(keys):
        raise ValueError("select_split: keys must be distinct")
    if split == "all":
        return list(keys)
    if split not in ("train", "val"):
        raise ValueError(f"split must be 'all', 'train' or 'val', got {split!r}")
    train, val = split_indices(len(keys), val_fraction, seed, num_val)
    return [keys[i] for i in (train if split == "train" else val)]
