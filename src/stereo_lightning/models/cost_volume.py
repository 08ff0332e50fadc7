r"""Full-image matching-cost volumes from descriptor maps, for both reference views.

Conventions (0-indexed disparities ``d in [0, D)``, costs: lower is better)::

    C_L[b, d, y, x] = cost(L(x, y), R(x - d, y))      valid for x - d >= 0
    C_R[b, d, y, x] = cost(R(x, y), L(x + d, y))      valid for x + d <  W

Both volumes hold the *same* pair scores, ``C_R[d, y, x - d] = C_L[d, y, x]``, so every function here scores
each pair once and scatters it into both views. Invalid entries are set to ``invalid_value`` (1, the maximum
cost, as in the resmatch code; MC-CNN's NaN fill caused its known border bug).

* :func:`dot_product_cost_volume`: ``-<u_L, u_R>`` (MC-CNN-fast, ResMatch-fast), as tiled batched matrix
  products whose diagonal band is read out through a strided view, or on the CPU by the native kernel
  (``backend``, below).
* :func:`dot_product_left_volume`: the left volume alone, raw (no border fix), in float32 or float16 storage, for
  the one-volume chain of :mod:`~stereo_lightning.postprocess.one_volume`.
* :func:`~stereo_lightning.models.decision_volume.decision_cost_volume` (its own module): the decision network of
  the accurate/hybrid architectures, on the helpers of this module.
* :func:`fix_border`: MC-CNN's ``fixBorder``.

The dot-product volumes take ``backend="auto" | "torch" | "native"``: ``native`` is one OpenMP region over the
image rows (``postprocess/native/dot_volume.c``: register-blocked vector products, float16 stored directly), which
the post-processing hands to this module when it is imported (:func:`register_native_dot_volume`; the networks do
not import the post-processing); ``auto`` uses it for CPU tensors where it builds, ``torch`` the tiled matrix
products everywhere. The native kernel sums in float32 whatever ``dtype`` (the features are rounded to ``dtype``
first); in ``torch.bfloat16`` the tensor code also rounds each product sum to bfloat16, so the native volume is the
more precise of the two.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence

import torch
from torch import Tensor

from stereo_lightning.checks import BACKENDS, check_choice, check_max_disp
from stereo_lightning.errors import InputError

__all__ = [
    "dot_product_cost_volume",
    "dot_product_left_volume",
    "fill_invalid",
    "fix_border",
    "register_native_dot_volume",
]

NativeDotVolume = Callable[[Tensor, Tensor, Tensor, float, bool], bool]
"""``(left_rows, right_rows, out, invalid, required) -> built``: fills the contiguous ``(B, D, H, W)`` float32 or
float16 ``out`` with ``-<l(x), r(x - d)>`` from float32 ``(B, H, W, F)`` rows (``invalid`` where ``x < d``); returns
``False`` where the kernel is unavailable (raises instead when ``required``)."""

_native_dot_volume: NativeDotVolume | None = None

CPU_STEP_BYTES = 48 * 2**20
"""Activation budget of one decision step on CPU: about the size of a last-level cache (1 GiB steps were ~2.5x
slower in bfloat16), large enough that a step's GEMMs, not its synchronisation points, dominate (24 MiB steps
were up to 1.3x slower on a loaded 2-core machine)."""
DEVICE_STEP_BYTES = 2**30
"""Activation budget of one decision step on accelerators (≲ 1 GiB)."""


def register_native_dot_volume(builder: NativeDotVolume | None) -> None:
    """Install (or, with ``None``, remove) the native CPU builder of the dot-product volumes (``backend``)."""
    global _native_dot_volume
    _native_dot_volume = builder


def _native_dot(feat_l: Tensor, feat_r: Tensor, work: torch.dtype, out: Tensor, invalid_value: float, backend: str,
                fn: str) -> bool:
    """Fill ``out`` (the left volume) with the native kernel if ``backend`` picks it; whether it did."""
    check_choice(backend, BACKENDS, "backend", fn)
    if backend == "torch":
        return False
    applies = (feat_l.device.type == "cpu" and out.dtype in (torch.float32, torch.float16)
               and work in (torch.float32, torch.bfloat16, torch.float16))  # float64 products stay in float64
    builder = _native_dot_volume
    if backend == "native" and (not applies or builder is None):
        why = ("no native builder is registered (import stereo_lightning.postprocess)" if applies
               else f"CPU features with products in float32 or less, got {work} on {feat_l.device}")
        raise InputError(f"{fn}: backend='native' needs {why}")
    if not applies or builder is None:
        return False
    rows = []
    for feat in (feat_l, feat_r):
        r = _channels_last_rows(feat, work)  # rounded to the product dtype, as the tensor code's operands
        rows.append(r if r.dtype == torch.float32 else r.to(torch.float32))
    return builder(rows[0], rows[1], out, float(invalid_value), backend == "native")


def _check_features(feat_l: Tensor, feat_r: Tensor, max_disp: int, fn: str) -> None:
    if feat_l.dim() != 4:
        raise ValueError(f"{fn}: feat_l must be (B, F, H, W), got shape {tuple(feat_l.shape)}")
    if feat_r.shape != feat_l.shape:
        raise ValueError(
            f"{fn}: feat_r must have the shape of feat_l {tuple(feat_l.shape)}, got {tuple(feat_r.shape)}"
        )
    if feat_r.device != feat_l.device:
        raise ValueError(f"{fn}: feat_l and feat_r are on different devices ({feat_l.device}, {feat_r.device})")
    if not feat_l.is_floating_point() or not feat_r.is_floating_point():
        raise TypeError(f"{fn}: features must be floating point, got {feat_l.dtype} and {feat_r.dtype}")
    check_max_disp(max_disp, fn)


def _check_out(
    out: Sequence[Tensor] | None, shape: tuple[int, int, int, int], device: torch.device, fn: str
) -> tuple[Tensor, Tensor]:
    if out is None:
        return (
            torch.empty(shape, dtype=torch.float32, device=device),
            torch.empty(shape, dtype=torch.float32, device=device),
        )
    if len(out) != 2:
        raise ValueError(f"{fn}: out must be a pair (cost_left, cost_right), got {len(out)} tensors")
    for name, t in zip(("out[0]", "out[1]"), out, strict=True):
        if tuple(t.shape) != shape or t.dtype != torch.float32 or t.device != device or not t.is_contiguous():
            raise ValueError(
                f"{fn}: {name} must be a contiguous float32 {shape} tensor on {device}, "
                f"got {t.dtype} {tuple(t.shape)} on {t.device}"
            )
    if out[0].data_ptr() == out[1].data_ptr():
        raise ValueError(f"{fn}: out[0] and out[1] must not share memory")
    return out[0], out[1]


def fill_invalid(cost_left: Tensor | None, cost_right: Tensor | None, value: float = 1.0) -> None:
    """Set the entries without a partner pixel to ``value``, in place.

    ``C_L[:, d, :, x]`` for ``x < d`` and ``C_R[:, d, :, x]`` for ``x >= W - d``.

    Args:
        cost_left: ``(B, D, H, W)`` left-reference volume, or ``None``.
        cost_right: ``(B, D, H, W)`` right-reference volume, or ``None``.
        value: the fill value (1 = maximum cost for the networks' conventions).
    """
    for vol, name in ((cost_left, "cost_left"), (cost_right, "cost_right")):
        if vol is not None and vol.dim() != 4:
            raise ValueError(f"fill_invalid: {name} must be (B, D, H, W), got shape {tuple(vol.shape)}")
    for vol, left in ((cost_left, True), (cost_right, False)):
        if vol is None:
            continue
        width = vol.shape[-1]
        for d in range(1, vol.shape[1]):
            k = min(d, width)
            if left:
                vol[:, d, :, :k] = value
            else:
                vol[:, d, :, width - k :] = value


def fix_border(cost_left: Tensor | None, cost_right: Tensor | None, border: int) -> tuple[Tensor | None, Tensor | None]:
    """MC-CNN ``fixBorder``: replicate a column into the ``border`` outermost columns, in place.

    With ``n = border`` (``(patch_size - 1) // 2``): in ``C_L`` the last ``n`` columns take the values of
    column ``W - n - 1``; in ``C_R`` the first ``n`` columns take column ``n``. Every disparity is fixed; the
    top and bottom rows are left alone (as in the reference code).

    Args:
        cost_left: ``(B, D, H, W)`` left-reference volume, or ``None``.
        cost_right: ``(B, D, H, W)`` right-reference volume, or ``None``.
        border: ``n >= 0``; must be smaller than ``W``.

    Returns:
        The two (modified) volumes.

    Raises:
        ValueError: on a bad shape or ``border``.
    """
    if isinstance(border, bool) or not isinstance(border, int) or border < 0:
        raise ValueError(f"fix_border: border must be a non-negative int, got {border!r}")
    for vol, name in ((cost_left, "cost_left"), (cost_right, "cost_right")):
        if vol is None:
            continue
        if vol.dim() != 4:
            raise ValueError(f"fix_border: {name} must be (B, D, H, W), got shape {tuple(vol.shape)}")
        if border >= vol.shape[-1]:
            raise ValueError(f"fix_border: border {border} must be smaller than the width of {name} ({vol.shape[-1]})")
    if border == 0:
        return cost_left, cost_right
    if cost_left is not None:
        w = cost_left.shape[-1]
        cost_left[..., w - border :] = cost_left[..., w - border - 1 : w - border]
    if cost_right is not None:
        cost_right[..., :border] = cost_right[..., border : border + 1]
    return cost_left, cost_right


def dot_product_cost_volume(
    feat_l: Tensor,
    feat_r: Tensor,
    max_disp: int,
    *,
    dtype: torch.dtype | None = None,
    invalid_value: float = 1.0,
    block_rows: int = 32,
    block_cols: int = 64,
    out: Sequence[Tensor] | None = None,
    backend: str = "auto",
) -> tuple[Tensor, Tensor]:
    r"""Dot-product cost volumes ``C[d, y, x] = -<u_L, u_R>`` for both reference views in one pass.

    The image is cut into tiles of ``block_rows × block_cols`` right-image pixels. For a tile starting at
    column ``x0`` one batched product over its rows,
    ``P[y, m, i] = <u_L(y, x0 + m), u_R(y, x0 + i)>`` with ``m in [0, block_cols + D - 1)``, holds every
    disparity of the tile: ``C_R[d, y, x0 + i] = -P[y, i + d, i]``, a diagonal band that is read through a
    strided view (strides ``(bx, ·, bx + 1)``) and written to ``C_R``. ``C_L`` is then the same data shifted
    by ``d`` columns per disparity plane. The waste is ``(block_cols - 1) / D`` extra products and the memory
    traffic is two writes of each volume. The native backend computes ``C_L`` (module docstring) and shifts it
    into ``C_R``.

    Args:
        feat_l: ``(B, F, H, W)`` left descriptors (already normalised if the network normalises them).
        feat_r: ``(B, F, H, W)`` right descriptors.
        max_disp: ``D``, exclusive bound of the disparities.
        dtype: dtype of the products (default: the features' dtype); ``torch.bfloat16`` is ~2x faster on
            CPUs with AVX-512-BF16/AMX. The output is always float32.
        invalid_value: value of the entries without a partner pixel.
        block_rows: tile height (rows per batched product).
        block_cols: tile width.
        out: optional preallocated ``(cost_left, cost_right)`` float32 contiguous ``(B, D, H, W)`` tensors,
            reused to avoid allocating (and page-faulting) two fresh volumes per call.
        backend: ``"auto"``, ``"torch"`` or ``"native"`` (module docstring).

    Returns:
        ``(cost_left, cost_right)``, each ``(B, D, H, W)`` float32.

    Raises:
        ValueError: on mismatched or non-4D features, a bad ``max_disp``, block size or ``out``.
        InputError: an unknown ``backend``, or ``"native"`` where it does not apply.
    """
    fn = "dot_product_cost_volume"
    _check_features(feat_l, feat_r, max_disp, fn)
    if block_rows < 1 or block_cols < 1:
        raise ValueError(f"{fn}: block_rows and block_cols must be >= 1, got {block_rows}, {block_cols}")
    bsz, _nf, height, width = feat_l.shape
    num_d = max_disp
    cost_l, cost_r = _check_out(out, (bsz, num_d, height, width), feat_l.device, fn)
    work = dtype or feat_l.dtype
    with torch.no_grad():
        if _native_dot(feat_l, feat_r, work, cost_l, invalid_value, backend, fn):
            for d in range(min(num_d, width)):
                cost_r[:, d, :, : width - d] = cost_l[:, d, :, d:]
            fill_invalid(None, cost_r, invalid_value)
            return cost_l, cost_r
        # (B, H, W, F) rows; free views when the descriptors are channels-last (as the networks return them).
        lrows = _channels_last_rows(feat_l, work)
        rrows = _channels_last_rows(feat_r, work)
        for b, y0, x0, band in _dot_product_bands(lrows, rrows, num_d, block_rows, block_cols):
            cost_r[b, :, y0 : y0 + band.shape[1], x0 : x0 + band.shape[2]].copy_(band)
        del lrows, rrows
        for d in range(min(num_d, width)):
            cost_l[:, d, :, d:] = cost_r[:, d, :, : width - d]
        fill_invalid(cost_l, cost_r, invalid_value)  # also covers planes d >= W (no valid entry at all)
    return cost_l, cost_r


def dot_product_left_volume(
    feat_l: Tensor,
    feat_r: Tensor,
    max_disp: int,
    *,
    dtype: torch.dtype | None = None,
    storage: torch.dtype = torch.float32,
    invalid_value: float = 1.0,
    block_rows: int = 32,
    block_cols: int = 64,
    backend: str = "auto",
) -> Tensor:
    r"""The left-reference dot-product volume ``C_L[d, y, x] = -<u_L(x), u_R(x - d)>`` alone, without border fix.

    The same tiled products as :func:`dot_product_cost_volume` (equal values), but each tile's diagonal band is
    written straight into its place in ``C_L``: the band entry ``(d, y, i)`` of the tile at right column ``x0`` is
    ``C_L[d, y, x0 + i + d]``, a view of strides ``(H·W + 1, W, 1)``. Entries with ``x0 + i + d >= W`` run into the
    first ``d`` columns of the next row (or of the next plane), which are entries without a partner pixel
    (set afterwards), or, past the last plane of a batch item, into the first row of the next item, which that
    item's own tiles overwrite later; a few slack elements after the volume take the very end. One volume is
    written once, in ``storage``.

    Args:
        feat_l: ``(B, F, H, W)`` left descriptors.
        feat_r: ``(B, F, H, W)`` right descriptors.
        max_disp: ``D``.
        dtype: dtype of the products (default: the features').
        storage: dtype of the volume, ``torch.float32`` or ``torch.float16``.
        invalid_value: value of the entries without a partner pixel.
        block_rows: tile height.
        block_cols: tile width.
        backend: ``"auto"``, ``"torch"`` or ``"native"`` (module docstring; the native kernel writes each entry
            once, in ``storage``, with no slack).

    Returns:
        ``(B, D, H, W)`` contiguous volume of dtype ``storage``.

    Raises:
        ValueError: on mismatched features, a bad ``max_disp``, block size or storage dtype.
        InputError: an unknown ``backend``, or ``"native"`` where it does not apply.
    """
    fn = "dot_product_left_volume"
    _check_features(feat_l, feat_r, max_disp, fn)
    if block_rows < 1 or block_cols < 1:
        raise ValueError(f"{fn}: block_rows and block_cols must be >= 1, got {block_rows}, {block_cols}")
    if storage not in (torch.float32, torch.float16):
        raise ValueError(f"{fn}: storage must be torch.float32 or torch.float16, got {storage}")
    bsz, _nf, height, width = feat_l.shape
    num_d = max_disp
    plane = height * width
    numel = bsz * num_d * plane
    flat = torch.empty(numel + num_d, dtype=storage, device=feat_l.device)
    cost_l = flat[:numel].view(bsz, num_d, height, width)
    work = dtype or feat_l.dtype
    with torch.no_grad():
        if _native_dot(feat_l, feat_r, work, cost_l, invalid_value, backend, fn):
            return cost_l
        lrows = _channels_last_rows(feat_l, work)
        rrows = _channels_last_rows(feat_r, work)
        for b, y0, x0, band in _dot_product_bands(lrows, rrows, num_d, block_rows, block_cols):
            target = flat.as_strided(band.shape, (plane + 1, width, 1), b * num_d * plane + y0 * width + x0)
            target.copy_(band)
        del lrows, rrows
        fill_invalid(cost_l, None, invalid_value)
    return cost_l


def _dot_product_bands(
    lrows: Tensor, rrows: Tensor, num_d: int, block_rows: int, block_cols: int
) -> Iterator[tuple[int, int, int, Tensor]]:
    """The tiles of the dot-product volume: ``(b, y0, x0, band)`` per block of rows and of right columns.

    ``band[d, y - y0, i] = -<u_L(x0 + i + d), u_R(x0 + i)>`` (``(D, y1 - y0, bx)``, a strided view of one batched
    matrix product), i.e. ``C_R[d, y, x0 + i]`` and ``C_L[d, y, x0 + i + d]``; left columns beyond the image give
    zeros there (entries without a partner pixel, set by the caller).
    """
    bsz, height, width, _ = lrows.shape
    for b in range(bsz):
        for y0 in range(0, height, block_rows):
            y1 = min(height, y0 + block_rows)
            rows = slice(y0, y1)
            for x0 in range(0, width, block_cols):
                bx = min(block_cols, width - x0)
                nc = bx + num_d - 1
                avail = min(nc, width - x0)  # left columns beyond the image give invalid entries
                right_t = rrows[b, rows, x0 : x0 + bx].neg().transpose(1, 2)  # cost = -similarity
                if avail == nc:
                    prod = torch.bmm(lrows[b, rows, x0 : x0 + nc], right_t)
                else:
                    prod = lrows.new_zeros((y1 - y0, nc, bx))
                    prod[:, :avail] = torch.bmm(lrows[b, rows, x0 : x0 + avail], right_t)
                yield b, y0, x0, prod.as_strided((num_d, y1 - y0, bx), (bx, nc * bx, bx + 1),
                                                 prod.storage_offset())


def _channels_last_rows(feat: Tensor, dtype: torch.dtype) -> Tensor:
    rows = feat.permute(0, 2, 3, 1)
    if rows.dtype != dtype:
        rows = rows.to(dtype)
    return rows if rows.is_contiguous() else rows.contiguous()

