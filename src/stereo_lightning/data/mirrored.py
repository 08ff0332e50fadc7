r"""Right views as left views: the mirrored pairs a left-trained selector also trains on.

Flipping both images along x and swapping their roles turns the right view into a left view: the flipped right
image ``L' = R[:, ::-1]`` is the new left image, the flipped left image ``R' = L[:, ::-1]`` the new right one, and
the right-view ground truth flipped, ``d'(x') = D_R(W - 1 - x')``, is the new left ground truth (``x'_right =
x' - d'``). The right-referenced cost volume flipped along x is the left-referenced volume of that pair
(:mod:`stereo_lightning.postprocess.right_view`), which is what the pipeline's ``right_selector: gdn_mirrored``
gives the Global Disparity Network at test time.

:func:`mirror_pair` builds that pair from a :class:`~stereo_lightning.types.StereoSample` with ``disp_right``;
its ``nonocc`` is the ground-truth cross-check of the mirrored pair
(:func:`~stereo_lightning.data.occlusion.cross_check_visibility`: visible when ``x' - d'`` is inside the image and
the mirrored right ground truth there agrees within 1 px) and ``valid`` is where the right ground truth is finite
and positive. The item carries :data:`MIRRORED_KEY` = True, which tells the cost-patch builder
(:func:`~stereo_lightning.tasks.cost_patches.compute_image_shard`) to store the flipped *right* volume of the
original pair (computed as at test time) rather than the left volume of the flipped images (a matching network is
not flip-equivariant, so the two differ).

:class:`MirroredRightViews` is a dataset of the pairs of a base dataset followed by the mirrored pairs of those
that have right-view ground truth: twice the training data for the scenes with ``disp_right`` (the cost-patch
data modules' ``mirror_right`` option).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from stereo_lightning.data.datasets.base import dataset_length
from stereo_lightning.data.occlusion import cross_check_visibility
from stereo_lightning.data.storage import dataset_fingerprint
from stereo_lightning.errors import InputError

__all__ = ["MIRRORED_KEY", "MIRRORED_SUFFIX", "MirroredRightViews", "mirror_pair"]

#: Sample key marking a mirrored right view (the builder stores the flipped right volume for it).
MIRRORED_KEY = "mirrored_right"
#: Appended to the scene id of a mirrored pair.
MIRRORED_SUFFIX = "~mirrored"


def _plane(value: Any) -> Tensor:
    """A ground-truth map as an ``(H, W)`` tensor (``(1, H, W)`` is squeezed)."""
    t = torch.as_tensor(value)
    return t[0] if t.dim() == 3 else t


def mirror_pair(sample: dict[str, Any]) -> dict[str, Any]:
    """The mirrored pair of ``sample`` (see the module docstring).

    Args:
        sample: a :class:`~stereo_lightning.types.StereoSample` dict with ``left``, ``right`` (``(C, H, W)``),
            ``disp`` and ``disp_right`` (``(1, H, W)`` or ``(H, W)``).

    Returns:
        ``{"left", "right", "disp": (1, H, W), "valid", "nonocc": (H, W), "disp_right", "id", "max_disp",
        MIRRORED_KEY: True}`` (other keys of ``sample`` that are not per-pixel are kept).

    Raises:
        InputError: no ``disp_right``, or shapes that disagree.
    """
    what = f"mirror_pair({sample.get('id', '?')!r})"
    if "disp_right" not in sample or "disp" not in sample:
        raise InputError(f"{what}: the sample needs 'disp' and 'disp_right' (right-view ground truth)")
    left, right = torch.as_tensor(sample["left"]), torch.as_tensor(sample["right"])
    disp_left, disp_right = _plane(sample["disp"]).float(), _plane(sample["disp_right"]).float()
    if disp_left.shape != disp_right.shape or left.shape[-2:] != disp_left.shape:
        raise InputError(f"{what}: left {tuple(left.shape)}, disp {tuple(disp_left.shape)} and disp_right "
                         f"{tuple(disp_right.shape)} must share (H, W)")
    valid_left = _plane(sample["valid"]).bool() if "valid" in sample else disp_left > 0
    valid_right = torch.isfinite(disp_right) & (disp_right > 0)
    new_disp = disp_right.flip(-1)
    new_valid = valid_right.flip(-1)
    new_disp = torch.where(new_valid, new_disp, torch.zeros_like(new_disp))
    other = disp_left.flip(-1)
    visible = cross_check_visibility(new_disp.cpu().numpy(), new_valid.cpu().numpy(), other.cpu().numpy(),
                                     valid_left.flip(-1).cpu().numpy())
    out = {k: v for k, v in sample.items()
           if k not in ("left", "right", "disp", "valid", "nonocc", "disp_right") and not isinstance(v, Tensor)}
    out.update({"left": right.flip(-1), "right": left.flip(-1), "disp": new_disp[None], "valid": new_valid,
                "nonocc": torch.from_numpy(np.ascontiguousarray(visible)) & new_valid, "disp_right": other[None],
                "id": f"{sample.get('id', '')}{MIRRORED_SUFFIX}", MIRRORED_KEY: True})
    return out


def _has_right_truth(dataset: Dataset[Any], k: int) -> bool:
    records = getattr(dataset, "records", None)
    if records is not None and getattr(records[k], "files", None):
        return "disp_right" in records[k].files
    return "disp_right" in dataset[k]


class MirroredRightViews(Dataset[Any]):
    """The pairs of ``dataset``, then the mirrored pairs (:func:`mirror_pair`) of those with right-view truth.

    Args:
        dataset: a map-style :class:`~stereo_lightning.types.StereoSample` dataset (a manifest dataset's records
            tell which scenes have ``disp_right`` without reading them; other datasets are read once).

    Attributes:
        base: ``dataset``.
        mirrored: indices into ``base`` of the mirrored items, in order (item ``len(base) + j`` mirrors
            ``base[mirrored[j]]``).
    """

    def __init__(self, dataset: Dataset[Any]) -> None:
        self.base = dataset
        self._length = dataset_length(dataset)
        self.mirrored = [k for k in range(self._length) if _has_right_truth(dataset, k)]

    def __len__(self) -> int:
        """Base pairs plus mirrored pairs."""
        return self._length + len(self.mirrored)

    def __getitem__(self, i: int) -> dict[str, Any]:
        """Base item ``i``, or the mirrored pair of ``base[mirrored[i - len(base)]]``."""
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(f"MirroredRightViews: index {i} out of range for {len(self)} items")
        if i < self._length:
            item: dict[str, Any] = self.base[i]
            return item
        return mirror_pair(self.base[self.mirrored[i - self._length]])

    @property
    def ids(self) -> list[str]:
        """Scene ids: the base's, then the mirrored ones with :data:`MIRRORED_SUFFIX`."""
        base_ids = [str(s) for s in getattr(self.base, "ids", range(self._length))]
        return base_ids + [base_ids[k] + MIRRORED_SUFFIX for k in self.mirrored]

    def fingerprint(self) -> str:
        """The base's fingerprint and the mirrored indices."""
        return f"{dataset_fingerprint(self.base)}|mirrored:{','.join(map(str, self.mirrored))}"
