r"""Both views of the fast chain from one left-reference volume.

The two cost volumes of a pair hold the same scores (:mod:`~stereo_lightning.postprocess.cost_volume`),
``C_R(d, y, x) = C_L(d, y, x + d)``, and MC-CNN's border fix (``fixBorder``, Žbontar & LeCun 2016) only repeats a
column of each. So both views are read from the one *raw* left volume (entries without a partner pixel set, no
border fix) through an index map with ``n = border``::

    left view  (direction -1):  C_L(d, y, x) = raw(d, y, min(x, W - n - 1))
    right view (direction +1):  C_R(d, y, x) = raw(d, y, max(x, n) + d)      (invalid where max(x, n) + d >= W)

which are exactly the volumes of the network's ``cost_volume`` after ``fix_border``.

:func:`select_view` runs SGM and winner-takes-all on one view. The native kernel (``native/sgm_one_volume.c``)
reads the raw volume through the map, keeps its state in float32 whatever the storage, and needs one work volume
of the storage dtype: it holds the vertical paths, and afterwards (``write_back``) the post-SGM volume of the
view, which the sub-pixel step reads. With float16 storage every path is shifted by its per-pixel minimum over
``d`` before it is stored (the arg-min and the sub-pixel parabola do not change), so the values near the winner
are small, where float16 is most precise. The tensor code (every device) materialises the view in float32 and
runs :func:`~stereo_lightning.postprocess.sgm.semi_global_matching` and
:func:`~stereo_lightning.postprocess.disparity.winner_takes_all`.

Peak memory of the chain: the raw volume plus the work volume, ``2·B·D·H·W`` elements of the storage dtype
(float16: half of one float32 volume each), instead of the two raw float32 volumes plus SGM's working volumes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from stereo_lightning.checks import channel0, check_cost_volume, check_direction
from stereo_lightning.errors import InputError
from stereo_lightning.postprocess import native
from stereo_lightning.postprocess.disparity import WinnerTakesAll, winner_takes_all
from stereo_lightning.postprocess.sgm import (
    Backend,
    SemiGlobalMatching,
    image_roles,
    penalty_constants,
    semi_global_matching,
)
from stereo_lightning.postprocess.timing import StageCallback, StageClock

if TYPE_CHECKING:
    from stereo_lightning.models.matching.base import MatchingNetwork
    from stereo_lightning.postprocess.pipeline import StereoPipeline

__all__ = ["STORAGE_DTYPES", "chain_one_volume", "select_view", "takes_one_volume", "view_volume"]

#: Storage dtypes of the raw and work volumes.
STORAGE_DTYPES: dict[str, torch.dtype] = {"float32": torch.float32, "float16": torch.float16}

_FN = "select_view"


def view_volume(raw: Tensor, direction: int, border: int, invalid_value: float = 1.0) -> Tensor:
    """One view of a raw left volume as a float32 tensor (the index map of the module docstring).

    Args:
        raw: ``(B, D, H, W)`` left-reference volume with the invalid entries set, no border fix.
        direction: ``-1`` for the left view, ``+1`` for the right one.
        border: ``n``, the columns of the border fix (``0 <= n < W``).
        invalid_value: cost of the entries without a partner pixel.

    Returns:
        ``(B, D, H, W)`` float32 volume on ``raw``'s device.

    Raises:
        ValueError: on a bad shape, direction or border.
    """
    fn = "view_volume"
    check_cost_volume(raw, fn)
    check_direction(direction, fn)
    num_disp, width = raw.shape[1], raw.shape[3]
    if isinstance(border, bool) or not isinstance(border, int) or not 0 <= border < width:
        raise ValueError(f"{fn}: border must be an int in [0, W = {width}), got {border!r}")
    cols = torch.arange(width, device=raw.device)
    if direction < 0:
        return raw.index_select(3, cols.clamp(max=width - border - 1)).to(torch.float32)
    out = torch.empty(raw.shape, dtype=torch.float32, device=raw.device)
    base = cols.clamp(min=border)
    for d in range(num_disp):
        src = base + d
        inside = src < width
        out[:, d] = raw[:, d].index_select(2, src.clamp(max=width - 1)).to(torch.float32)
        out[:, d, :, ~inside] = invalid_value
    return out


def select_view(
    raw: Tensor,
    work: Tensor | None,
    image_left: Tensor,
    image_right: Tensor,
    direction: int,
    sgm: SemiGlobalMatching,
    border: int,
    *,
    invalid_value: float = 1.0,
    write_back: bool = False,
    backend: Backend = "auto",
) -> tuple[Tensor, Tensor | None]:
    """SGM and winner-takes-all of one view of the raw left volume.

    Args:
        raw: ``(B, D, H, W)`` raw left volume (float32 or float16; see the module docstring).
        work: the native kernel's work volume, of ``raw``'s shape and dtype (allocated when ``None``); reused
            between the views so only two volumes ever exist.
        image_left: ``(B, H, W)`` channel 0 of the normalised left image.
        image_right: same for the right image.
        direction: ``-1`` (left view) or ``+1`` (right view).
        sgm: the SGM step (its penalties and image roles; one iteration).
        border: ``n`` of the border fix.
        invalid_value: cost of the entries without a partner pixel.
        write_back: also return the post-SGM volume of the view (the sub-pixel step needs the left one).
        backend: ``"auto"`` (native for CPU volumes where it builds), ``"torch"`` or ``"native"``.

    Returns:
        ``(disp, post)``: ``(B, 1, H, W)`` float32 disparities (first minimum) and, with ``write_back``, the
        post-SGM volume (natively: ``work``, shifted by its per-pixel minimum for float16 storage), else ``None``.

    Raises:
        ValueError: on a bad volume, storage dtype, view or ``sgm.iterations != 1``.
    """
    check_cost_volume(raw, _FN)
    check_direction(direction, _FN)
    if raw.dtype not in STORAGE_DTYPES.values():
        raise ValueError(f"{_FN}: raw must be stored as float32 or float16, got {raw.dtype}")
    if sgm.iterations != 1:
        raise InputError(f"{_FN}: one SGM iteration is supported, got iterations={sgm.iterations}")
    width = raw.shape[-1]
    if isinstance(border, bool) or not isinstance(border, int) or not 0 <= border < width:
        raise ValueError(f"{_FN}: border must be an int in [0, W = {width}), got {border!r}")
    applies = raw.device.type == "cpu"
    if backend == "native" and not applies:
        raise InputError(f"{_FN}: backend='native' needs a CPU volume, got {raw.device}")
    run_native = backend == "native" or (backend == "auto" and applies and native.available())
    ref, other = image_roles(image_left, image_right, direction, sgm.swap_right_roles)
    if not run_native:
        post = semi_global_matching(view_volume(raw, direction, border, invalid_value), image_left, image_right,
                                    direction, sgm.penalty_p1, sgm.penalty_p2, sgm.q1, sgm.q2, sgm.alpha1,
                                    sgm.tau_so, sgm.p2_convention, sgm.swap_right_roles, "torch")
        return winner_takes_all(post), post if write_back else None
    p2, ratio = penalty_constants(sgm.penalty_p1, sgm.penalty_p2, sgm.q1, sgm.q2, sgm.alpha1, sgm.p2_convention,
                                  _FN)
    raw = raw.contiguous()
    if work is None:
        work = torch.empty_like(raw)
    disp = native.sgm4_one_volume(raw, work, ref, other, direction, border, invalid_value, p2, ratio, sgm.q1,
                                  sgm.q2, sgm.alpha1, sgm.tau_so, normalize=raw.dtype == torch.float16,
                                  write_back=write_back)
    return disp, work if write_back else None


def takes_one_volume(pipeline: StereoPipeline, network: MatchingNetwork) -> bool:
    """Whether ``pipeline.run_network`` takes the one-volume chain for ``network``.

    It does for a fast (dot-product) network and a chain of one SGM pass and winner-takes-all, without CBCA
    (every fast preset): both views are then read from the one raw left volume, stored as
    ``pipeline.volume_storage``. With ``volume_storage="float32"`` the chain gives the results of
    ``pipeline.forward`` on the network's two volumes (the chain a learned selector takes).
    """
    sgm = pipeline.sgm
    return (not network.has_decision and sgm is not None and sgm.iterations == 1
            and pipeline.cbca_iterations_pre == 0 and pipeline.cbca_iterations_post == 0
            and type(pipeline.selector) is WinnerTakesAll)


def chain_one_volume(pipeline: StereoPipeline, volumes: list[Tensor], border: int, image_left: Tensor,
                     image_right: Tensor, max_disp: int, timings: dict[str, float],
                     stage_callback: StageCallback | None) -> dict[str, Any]:
    """``pipeline``'s chain on the raw left volume: right view, then left view, SGM fused with winner-takes-all.

    ``volumes = [raw]`` is emptied, so the raw volume is freed before the refinement steps
    (``pipeline.refine``). Returns the dict of ``pipeline.forward``.
    """
    sgm = pipeline.sgm
    assert sgm is not None
    raw = volumes.pop()
    fn = "StereoPipeline"
    left0 = channel0(image_left, "image_left", fn).to(raw.device, torch.float32)
    right0 = channel0(image_right, "image_right", fn).to(raw.device, torch.float32)
    clock = StageClock(raw.device, stage_callback, timings)
    work: Tensor | None = None
    if raw.device.type == "cpu" and pipeline.backend != "torch":
        work = torch.empty_like(raw)  # shared by both views: the vertical paths, then the left post-SGM volume
    disp_right = None
    if pipeline.needs_right_volume:
        clock.begin("sgm")
        disp_right, _ = select_view(raw, work, left0, right0, 1, sgm, border, backend=pipeline.backend)
        clock.end()
    clock.begin("sgm")
    disp, post_left = select_view(raw, work, left0, right0, -1, sgm, border, write_back=True,
                                  backend=pipeline.backend)
    clock.end()
    del raw, work
    assert post_left is not None
    disp, labels = pipeline.refine(disp, post_left, max_disp, disp_right, timings=timings,
                                   stage_callback=stage_callback)
    return {"disp": disp, "confidence": None, "labels": labels, "cost_left": post_left, "disp_right": disp_right}
