"""Cross-based cost aggregation (CBCA) as in the MC-CNN / λ-ResMatch post-processing.

Two steps, both vectorised over pixels (loops run over arm distances and disparities only):

1. :func:`cross_arms` builds, for every pixel of one image, an upright cross of four arms. Walking outwards from
   ``p``, the pixels at distance 1 are always part of the arm; the walk stops at the first ``q`` with
   ``|I(q) - I(p)| >= tau`` (τ1) or with distance ``>= arm_length`` (L1), or when it leaves the image. The arm is
   stored as the *exclusive* stop coordinate: ``left < x < right`` and ``up < y < down`` span the arm, so an arm
   that reaches the border stops at ``-1`` / ``W`` / ``H``. Only these two rules exist (no L2/τ2 rule).
2. :func:`cross_based_aggregation` replaces every cost ``C[d, y, x]`` by the mean of the costs of the same
   disparity over the support region of ``p = (x, y)`` and its match ``q = (x + d·direction, y)`` in the other
   image:

   * rows ``yy`` strictly between ``max(up_ref(p), up_other(q))`` and ``min(down_ref(p), down_other(q))``;
   * in each such row, the columns strictly between ``max(left_ref(x, yy), left_other(x + d·dir, yy) - d·dir)``
     and ``min(right_ref(x, yy), right_other(x + d·dir, yy) - d·dir)``, i.e. the horizontal span of the pixel
     ``(x, yy)`` of that row (not of ``p``), intersected with the shifted span of its match;
   * where ``q`` falls outside the image the cost is copied unchanged.

   This is exactly the region of the reference kernel, which loops over the rows of the vertical range and, per
   row, over the intersected horizontal span at ``(x, yy)``. Here it is evaluated per disparity, as whole-image
   ops, with two prefix sums: a row-wise cumulative sum of the costs gives the horizontal span sum
   ``S_h(d, yy, x)`` and its pixel count ``N_h(d, yy, x)`` for every pixel (two gathers), then column-wise
   cumulative sums of ``S_h`` and ``N_h`` (in a transposed layout, so the gathers run along the last axis) give the
   region sum and count as two differences. Sums are accumulated in float64 so that differences of large prefix
   sums keep the precision of a direct summation; the cost is O(1) per element whatever the arm length.

Image roles: the reference always passes the left image's arms as the reference arms (at ``p``) and the right
image's arms as the other ones (at ``q``), also for the right-reference volume (``direction=+1``), where ``p`` is in
fact a right-image pixel. ``swap_right_roles=True`` uses the geometrically consistent roles for that volume (right
arms at ``p``, left arms at ``q``); the default keeps the reference behaviour.

Backends: ``backend="torch"`` is the tensor code above (every device and dtype); ``"native"`` runs each pass in
one C/OpenMP kernel on float32 CPU volumes (:mod:`stereo_lightning.postprocess.native`, compiled on first use),
one task per disparity plane with the same two prefix sums in float64, about 3.5x faster on a KITTI-size volume
(``docs/benchmarks.md``); ``"auto"`` (default) takes the native kernel where it applies and could be built.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from stereo_lightning.checks import (
    BACKENDS,
    channel0,
    check_choice,
    check_cost_volume,
    check_direction,
    check_intensity,
    check_positive_int,
)
from stereo_lightning.errors import InputError
from stereo_lightning.postprocess import native
from stereo_lightning.postprocess.native import Backend
from stereo_lightning.types import TensorOptions

__all__ = ["CrossBasedAggregation", "cross_arms", "cross_based_aggregation"]

def cross_arms(image: Tensor, arm_length: int, tau: float) -> Tensor:
    """Exclusive stop coordinates of the four cross arms of every pixel.

    Args:
        image: ``(B, H, W)`` intensities (channel 0 of the normalised image; ``tau`` is in the same units).
        arm_length: L1, the walk stops at distance ``>= arm_length``, so an arm holds at most ``arm_length - 1``
            pixels. Distance-1 pixels are always included, hence values below 2 behave like 2 (one pixel per arm),
            as in the reference kernel.
        tau: τ1, the walk stops at the first pixel with ``|I(q) - I(p)| >= tau``.

    Returns:
        ``(B, 4, H, W)`` int64 tensor of ``[left, right, up, down]`` stop coordinates; ``left < x < right`` and
        ``up < y < down`` for every pixel, with ``-1`` / ``W`` / ``H`` where an arm reaches the border.

    Raises:
        ValueError: if ``image`` is not ``(B, H, W)`` or ``arm_length`` is negative.
        TypeError: if ``image`` is not a floating point tensor or ``arm_length`` is not an int.
    """
    check_intensity(image, "image", "cross_arms")
    if isinstance(arm_length, bool) or not isinstance(arm_length, int):
        raise TypeError(f"cross_arms: arm_length must be an int, got {type(arm_length).__name__}")
    if arm_length < 0:
        raise InputError(f"cross_arms: arm_length must be >= 0, got {arm_length}")
    batch, height, width = image.shape
    long_opts: TensorOptions = {"dtype": torch.long, "device": image.device}
    arms = torch.empty(batch, 4, height, width, **long_opts)
    max_dist = max(arm_length, 2)
    # (arm index, image dim, step sign, default stop when the walk leaves the image)
    specs = ((0, 2, -1, -1), (1, 2, 1, width), (2, 1, -1, -1), (3, 1, 1, height))
    for arm_index, dim, sign, border in specs:
        arm = arms[:, arm_index]
        arm.fill_(border)
        size = image.shape[dim]
        active = torch.ones(batch, height, width, dtype=torch.bool, device=image.device)
        for dist in range(2, min(max_dist, size - 1) + 1):
            n = size - dist
            # p runs over the pixels whose q = p + sign*dist is inside the image.
            p_start, q_start = (dist, 0) if sign < 0 else (0, dist)
            p_val = image.narrow(dim, p_start, n)
            q_val = image.narrow(dim, q_start, n)
            stop = (q_val - p_val).abs() >= tau
            if dist >= arm_length:
                stop = torch.ones_like(stop)
            act = active.narrow(dim, p_start, n)
            stop &= act
            coord = torch.arange(q_start, q_start + n, **long_opts)
            coord = coord.view(1, 1, n) if dim == 2 else coord.view(1, n, 1)
            arm_view = arm.narrow(dim, p_start, n)
            arm_view.copy_(torch.where(stop, coord, arm_view))
            act &= ~stop
    return arms


def _check_arms(arms: Tensor, name: str, cost: Tensor) -> None:
    fn = "cross_based_aggregation"
    if not isinstance(arms, Tensor):
        raise TypeError(f"{fn}: {name} must be a torch.Tensor, got {type(arms).__name__}")
    batch, _, height, width = cost.shape
    if arms.dim() != 4 or arms.shape[1] != 4 or arms.shape[0] != batch or tuple(arms.shape[2:]) != (height, width):
        raise ValueError(f"{fn}: {name} must be (B, 4, H, W) = ({batch}, 4, {height}, {width}) to match cost, "
                         f"got shape {tuple(arms.shape)}")
    if arms.dtype != torch.long:
        raise TypeError(f"{fn}: {name} must be int64 stop coordinates from cross_arms, got {arms.dtype}")


class _Arms:
    """The arms of one image in the two layouts the aggregation gathers from.

    ``lo_h`` / ``hi_h`` (``(B, H, W)``) are the first and the exclusive last column of the horizontal arm;
    ``lo_v`` / ``hi_v`` (``(B, W, H)``, transposed) the same rows of the vertical arm.
    """

    def __init__(self, arms: Tensor) -> None:
        self.lo_h = arms[:, 0] + 1
        self.hi_h = arms[:, 1]
        self.lo_v = (arms[:, 2] + 1).transpose(1, 2).contiguous()
        self.hi_v = arms[:, 3].transpose(1, 2).contiguous()


def _aggregate_once(cost: Tensor, ref: _Arms, other: _Arms, direction: int) -> Tensor:
    batch, num_disp, height, width = cost.shape
    device = cost.device
    acc = torch.float64
    out = torch.empty_like(cost)
    # Prefix sums with a leading zero: row_prefix[..., j] = sum of the first j costs of the row.
    row_prefix = torch.zeros(batch, height, width + 1, dtype=acc, device=device)
    col_prefix = torch.zeros(batch, width, height + 1, dtype=acc, device=device)
    cnt_prefix = torch.zeros(batch, width, height + 1, dtype=torch.long, device=device)
    for d in range(num_disp):
        shift = d * direction
        # Columns whose match x + shift is inside the other image; the others keep their cost.
        x0, x1 = max(0, -shift), min(width, width - shift)
        vol = cost[:, d]
        if x1 <= x0:
            out[:, d] = vol
            continue
        out[:, d, :, :x0] = vol[:, :, :x0]
        out[:, d, :, x1:] = vol[:, :, x1:]
        n = x1 - x0
        q0, q1 = x0 + shift, x1 + shift
        # Horizontal pass: the span of (x, yy) intersected with the shifted span of its match, for every row yy.
        x_lo = torch.maximum(ref.lo_h[:, :, x0:x1], other.lo_h[:, :, q0:q1] - shift)
        x_hi = torch.minimum(ref.hi_h[:, :, x0:x1], other.hi_h[:, :, q0:q1] - shift)
        torch.cumsum(vol, dim=-1, dtype=acc, out=row_prefix[..., 1:])
        span_sum = row_prefix.gather(-1, x_hi) - row_prefix.gather(-1, x_lo)  # (B, H, n)
        span_cnt = x_hi - x_lo
        # Vertical pass, transposed so that the gathers run along the last axis: rows strictly between the
        # intersected up/down arms of p and q.
        y_lo = torch.maximum(ref.lo_v[:, x0:x1], other.lo_v[:, q0:q1])  # (B, n, H)
        y_hi = torch.minimum(ref.hi_v[:, x0:x1], other.hi_v[:, q0:q1])
        cols = col_prefix[:, :n]
        cnts = cnt_prefix[:, :n]
        torch.cumsum(span_sum.transpose(1, 2), dim=-1, out=cols[..., 1:])
        torch.cumsum(span_cnt.transpose(1, 2), dim=-1, out=cnts[..., 1:])
        region_sum = cols.gather(-1, y_hi) - cols.gather(-1, y_lo)
        region_cnt = cnts.gather(-1, y_hi) - cnts.gather(-1, y_lo)
        out[:, d, :, x0:x1] = (region_sum / region_cnt).transpose(1, 2)
    return out


def cross_based_aggregation(
    cost: Tensor,
    arms_left: Tensor,
    arms_right: Tensor,
    direction: int,
    iterations: int = 1,
    swap_right_roles: bool = False,
    backend: Backend = "auto",
) -> Tensor:
    """Average a cost volume over the cross-based support regions (module docstring), ``iterations`` times.

    Args:
        cost: ``(B, D, H, W)`` cost volume, lower is better; left-reference for ``direction=-1``, right-reference
            for ``direction=+1``.
        arms_left: ``(B, 4, H, W)`` arms of the left image, from :func:`cross_arms`.
        arms_right: ``(B, 4, H, W)`` arms of the right image.
        direction: ``-1`` for the left volume (``q = x - d``), ``+1`` for the right volume (``q = x + d``).
        iterations: number of aggregation passes (``cbca_i1`` / ``cbca_i2``); 0 returns the input.
        swap_right_roles: for ``direction=+1`` use the right arms at ``p`` and the left arms at ``q`` (geometrically
            consistent); the default ``False`` keeps the reference kernels' left-at-``p`` roles for both volumes.
        backend: ``"auto"``, ``"torch"`` or ``"native"`` (see the module docstring).

    Returns:
        The aggregated ``(B, D, H, W)`` volume (a new tensor, same dtype and device as ``cost``).

    Raises:
        ValueError: on a shape mismatch, a bad ``direction``, ``backend`` or a negative ``iterations``, or
            ``backend="native"`` for a volume that is not float32 on the CPU.
        TypeError: on non-float costs or non-int64 arms.
        stereo_lightning.postprocess.native.NativeUnavailableError: ``backend="native"`` where the kernels could
            not be built.
    """
    fn = "cross_based_aggregation"
    check_cost_volume(cost, fn)
    _check_arms(arms_left, "arms_left", cost)
    _check_arms(arms_right, "arms_right", cost)
    check_direction(direction, fn)
    check_positive_int(iterations, "iterations", fn)
    if arms_left.device != cost.device or arms_right.device != cost.device:
        raise ValueError(f"{fn}: cost, arms_left and arms_right must be on the same device")
    run_native = native.use_native(backend, cost, fn)
    if swap_right_roles and direction == 1:
        ref_arms, other_arms = arms_right, arms_left
    else:
        ref_arms, other_arms = arms_left, arms_right
    if iterations == 0:
        return cost.clone()
    if run_native:
        ref_bounds, other_bounds = native.cbca_arms(ref_arms), native.cbca_arms(other_arms)
        out = cost
        for _ in range(iterations):
            out = native.cbca(out, ref_bounds, other_bounds, direction)
        return out
    ref, other = _Arms(ref_arms), _Arms(other_arms)
    out = cost
    for _ in range(iterations):
        out = _aggregate_once(out, ref, other, direction)
    return out


class CrossBasedAggregation(nn.Module):
    """Cross-based cost aggregation with the arms computed from the two images (see :mod:`.cbca`).

    Args:
        arm_length: L1 (``cbca_L1``), the maximum arm extent (exclusive), e.g. 5 for KITTI, 14 for Middlebury.
        tau: τ1 (``cbca_tau1``), the intensity threshold in normalised-image units, e.g. 0.03 (KITTI 2015).
        iterations: passes per call (``cbca_i1`` before SGM, ``cbca_i2`` after it).
        swap_right_roles: see :func:`cross_based_aggregation`; ``False`` keeps the reference behaviour.
        backend: ``"auto"``, ``"torch"`` or ``"native"`` (see :func:`cross_based_aggregation`).
    """

    def __init__(self, arm_length: int, tau: float, iterations: int = 1, swap_right_roles: bool = False,
                 backend: Backend = "auto") -> None:
        super().__init__()
        self.arm_length = check_positive_int(arm_length, "arm_length", "CrossBasedAggregation")
        check_positive_int(iterations, "iterations", "CrossBasedAggregation")
        self.tau = float(tau)
        self.iterations = iterations
        self.swap_right_roles = bool(swap_right_roles)
        check_choice(backend, BACKENDS, "backend", "CrossBasedAggregation")
        self.backend: Backend = backend

    def forward(self, cost: Tensor, image_left: Tensor, image_right: Tensor, direction: int) -> Tensor:
        """Aggregate ``cost`` (``(B, D, H, W)``).

        Args:
            cost: cost volume of the view selected by ``direction``.
            image_left: ``(B, H, W)`` channel 0 of the normalised left image; ``(B, C, H, W)`` uses channel 0.
            image_right: same for the right image.
            direction: ``-1`` for the left volume, ``+1`` for the right volume.

        Returns:
            The aggregated volume.
        """
        if self.iterations == 0:
            return cost
        fn = "CrossBasedAggregation"
        left = channel0(image_left, "image_left", fn)
        right = channel0(image_right, "image_right", fn)
        check_cost_volume(cost, fn)
        expected = (cost.shape[0], cost.shape[2], cost.shape[3])
        for name, img in (("image_left", left), ("image_right", right)):
            if tuple(img.shape) != expected:
                raise ValueError(f"{fn}: {name} must be (B, H, W) = {expected} (or (B, C, H, W)) to match cost "
                                 f"(B, D, H, W) = {tuple(cost.shape)}, got {tuple(img.shape)}")
        arms_left = cross_arms(left, self.arm_length, self.tau)
        arms_right = cross_arms(right, self.arm_length, self.tau)
        return cross_based_aggregation(cost, arms_left, arms_right, direction, self.iterations,
                                       self.swap_right_roles, self.backend)

    def extra_repr(self) -> str:
        """Hyperparameters shown by ``print(module)``."""
        return (f"arm_length={self.arm_length}, tau={self.tau}, iterations={self.iterations}, "
                f"swap_right_roles={self.swap_right_roles}, backend={self.backend!r}")
