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
* :func:`decision_cost_volume`: the decision network of the accurate/hybrid architectures as matrix products
  over (pairs, channels) rows; the first layer is linear in ``concat(u_L, u_R)`` and is applied once per pixel.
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
from torch import Tensor, nn

from stereo_lightning.checks import BACKENDS, check_choice, check_max_disp
from stereo_lightning.errors import InputError

__all__ = [
    "decision_cost_volume",
    "decision_step_plan",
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


def _decision_layers(decision_net: nn.Module, num_features: int) -> list[nn.Linear]:
    layers = getattr(decision_net, "layers", None)
    if layers is None or len(layers) < 2 or not all(isinstance(m, nn.Linear) for m in layers):
        raise TypeError(
            "decision_cost_volume: decision_net must expose `layers`, a sequence of >= 2 nn.Linear "
            "(hidden layers with ReLU, then the output layer), e.g. models.layers.DecisionMLP"
        )
    first, last = layers[0], layers[-1]
    if first.in_features != 2 * num_features:
        raise ValueError(
            f"decision_cost_volume: the first decision layer takes {first.in_features} inputs, but the features "
            f"have {num_features} channels (expected 2 * F = {2 * num_features})"
        )
    if last.out_features != 1:
        raise ValueError(f"decision_cost_volume: the last decision layer must output 1 value, got {last.out_features}")
    return list(layers)


_fused_linear_failed: set[torch.dtype] = set()
"""Compute dtypes for which the oneDNN linear + ReLU primitive is unavailable on this CPU (e.g. bfloat16
without AVX-512); they use the unfused GEMM + in-place ReLU."""


def _linear_relu(x: Tensor, weight: Tensor, weight_t: Tensor, bias: Tensor | None, out: Tensor) -> Tensor:
    """``relu(x @ weight^T + bias)`` for ``(N, in)`` rows, written into ``out`` unless fused.

    On the CPU the oneDNN linear primitive with the ReLU as a post-op computes it in one parallel pass (the
    bias and the ReLU inside the GEMM); elsewhere, or when the primitive is unavailable for the dtype, an
    ``addmm`` into the preallocated ``out`` then an in-place ReLU. Both give the same values within rounding.
    """
    if x.device.type == "cpu" and x.dtype not in _fused_linear_failed:
        op = getattr(torch.ops.mkldnn, "_linear_pointwise", None)
        if op is not None:
            try:
                return op(x, weight, bias, "relu", [], "")
            except (RuntimeError, TypeError):  # no such kernel for this dtype/CPU, or another signature
                pass
        _fused_linear_failed.add(x.dtype)
    y = torch.mm(x, weight_t, out=out) if bias is None else torch.addmm(bias, x, weight_t, out=out)
    return y.relu_()


def _add_relu(a: Tensor, b: Tensor, out: Tensor) -> None:
    """``out = relu(a + b)``, in one pass where the backend has the fused kernel (CPU, float32)."""
    if out.device.type == "cpu" and out.dtype == torch.float32:
        torch.ops.aten._add_relu(a, b, out=out)
    else:
        torch.add(a, b, out=out).relu_()


class _FirstLayer:
    """The first decision layer of one input order, split over its two inputs and computed once per pixel.

    ``strided = first_rows W_first^T + b_first`` is read at pixel ``j + d`` for every disparity of a step (one
    strided view), ``broadcast = second_rows W_second^T + b_second`` at pixel ``j``; a pair's first hidden layer
    is ``relu(strided(j + d) + broadcast(j))``. For the left-first order the strided operand is the left image's
    (``U_L W_l + b``) and the broadcast one the right image's (``U_R W_r``); for the swapped order the strided
    operand is ``U_L W_r`` and the broadcast one ``U_R W_l + b``.
    """

    def __init__(self, strided_rows: Tensor, strided_weight: Tensor, strided_bias: Tensor | None,
                 broadcast_rows: Tensor, broadcast_weight: Tensor, broadcast_bias: Tensor | None,
                 band: int, pad: int, hidden: int) -> None:
        self.rows = (strided_rows, broadcast_rows)
        self.weights = (strided_weight, broadcast_weight)
        self.biases = (strided_bias, broadcast_bias)
        self.strided = strided_rows.new_empty((band + pad, hidden))
        self.strided[band:] = 0
        self.broadcast = strided_rows.new_empty((band, hidden))
        self.width = strided_rows.shape[2]
        self.hidden = hidden
        self.n_rows = 0

    def compute(self, b: int, y0: int, y1: int) -> None:
        """The products of the rows ``[y0, y1)`` of batch item ``b``."""
        nf = self.rows[0].shape[-1]
        band = (y1 - y0) * self.width
        self.n_rows = y1 - y0
        for rows, weight, bias, buf in zip(self.rows, self.weights, self.biases, (self.strided, self.broadcast),
                                           strict=True):
            x = rows[b, y0:y1].reshape(band, nf)
            if bias is None:
                torch.mm(x, weight, out=buf[:band])
            else:
                torch.addmm(bias, x, weight, out=buf[:band])

    def views(self, d0: int, shape: tuple[int, int, int, int]) -> tuple[Tensor, Tensor]:
        """``(strided[y, k, j] = strided(y, j + d0 + k), broadcast[y, k, j] = broadcast(y, j))`` of a step."""
        hidden, width = self.hidden, self.width
        strided = self.strided.as_strided(shape, (width * hidden, hidden, hidden, 1), d0 * hidden)
        broadcast = self.broadcast[: self.n_rows * width].view(self.n_rows, 1, width, hidden)[:, :, : shape[2]]
        return strided, broadcast.expand(shape)


def decision_step_plan(
    height: int, width: int, max_disp: int, hidden: int, itemsize: int, budget: int, chunk: int | None = None
) -> tuple[int, int]:
    """Disparities and rows of one step of :func:`decision_cost_volume`.

    A step scores ``rows`` image rows × ``chunk`` disparities: at most ``max_pairs = budget / (3 · hidden ·
    itemsize)`` pairs (two activation buffers of ``hidden`` channels plus the band's first-layer products), at
    least one row of one disparity. A step over disparities ``[d0, d0 + chunk)`` scores the ``W - d0`` columns
    of its first disparity for all of them (one rectangular block, so that it is one operation); the
    ``(chunk - 1) / 2`` columns per disparity without a partner are wasted work, so the default ``chunk`` is kept
    below ``1/16`` of the narrowest block (≲ 3 % waste).

    Args:
        height: image rows ``H``.
        width: image columns ``W``.
        max_disp: ``D``.
        hidden: the widest hidden layer.
        itemsize: bytes per element of the compute dtype.
        budget: activation bytes of one step.
        chunk: disparities per step, or ``None`` to choose as above.

    Returns:
        ``(chunk, rows)``, with ``chunk <= min(D, W)``.
    """
    max_pairs = max(width, budget // (3 * hidden * itemsize))
    num_valid_d = max(1, min(max_disp, width))
    if chunk is None:
        narrowest = width - num_valid_d + 1
        chunk = max(1, min(num_valid_d, max_pairs // width, 1 + narrowest // 16))
    chunk = min(chunk, num_valid_d)
    rows = max(1, min(height, max_pairs // (chunk * width)))
    return chunk, rows


def decision_cost_volume(
    decision_net: nn.Module,
    feat_l: Tensor,
    feat_r: Tensor,
    max_disp: int,
    *,
    chunk: int | None = None,
    dtype: torch.dtype | None = None,
    max_chunk_bytes: int | None = None,
    invalid_value: float = 1.0,
    out: Sequence[Tensor] | None = None,
    symmetric: bool = False,
) -> tuple[Tensor, Tensor]:
    r"""Cost volumes of a decision network, ``C = sigmoid(net(concat(u_L(x), u_R(x - d))))``, both views.

    The fully connected layers of the decision network (Žbontar & LeCun, JMLR 2016, §3.2) act on every pixel
    and disparity as matrix products over ``(pairs, channels)`` rows. The first one is linear in the
    concatenation, so its weight ``[W_l, W_r]`` is split: ``A = U_L W_l^T + b`` and ``B = U_R W_r^T`` are computed
    once per pixel (per band of rows), and a pair's first hidden layer is ``relu(A(x) + B(x - d))``: an add
    instead of a product, without the concatenation. The image is processed in bands of ``rows`` rows; in a
    band, a step over the disparities ``[d0, d0 + chunk)`` reads ``A(j + d)`` for all of them through one strided
    view of the band's ``A`` (``B(j)`` broadcast) and adds them into one preallocated ``(pairs, hidden)``
    buffer (with the ReLU), runs the remaining hidden layers as GEMMs (bias and ReLU fused on the CPU), the
    output layer as a matrix-vector product and an in-place sigmoid, and writes each score to
    ``C_L[d, y, x]`` and ``C_R[d, y, x - d]``: one pass fills both views. A step is a handful of large
    operations, whatever ``chunk``, so the decision layers' GEMMs dominate; only tensor operations are used,
    so the same code runs on any device.

    Args:
        decision_net: a module with ``layers``: hidden ``nn.Linear`` layers (each followed by a ReLU) and a
            final ``nn.Linear`` to one logit, e.g. :class:`stereo_lightning.models.layers.DecisionMLP`.
        feat_l: ``(B, F, H, W)`` left descriptors (channels-last avoids one copy).
        feat_r: ``(B, F, H, W)`` right descriptors.
        max_disp: ``D``, exclusive bound of the disparities.
        chunk: disparities per step (default: see :func:`decision_step_plan`).
        dtype: compute dtype (default: the features' dtype); the output is always float32.
        max_chunk_bytes: activation budget of one step (default: 48 MiB on CPU, about a last-level cache,
            1 GiB on accelerators); see :func:`decision_step_plan`.
        invalid_value: value of the entries without a partner pixel.
        out: optional preallocated ``(cost_left, cost_right)`` float32 contiguous ``(B, D, H, W)`` tensors.
        symmetric: score every pair in both input orders and store the mean,
            ``(sigmoid(net(concat(u_L(x), u_R(x - d)))) + sigmoid(net(concat(u_R(x - d), u_L(x))))) / 2`` (twice
            the work). A decision network trained with negatives on one side of the match only (the CNES
            Middlebury weights: right patches displaced to the right, i.e. smaller disparities) has a cost
            minimum that is lopsided towards larger disparities; the swapped order is lopsided the other way,
            and the mean is not (``docs/pipeline.md``, "The accurate weights' one-sided cost"). ``False`` (the
            reference) scores the left-first order only. Both orders use the same first-layer products
            (``U_L W_l``, ``U_R W_r``, ``U_R W_l``, ``U_L W_r``, once per pixel).

    Returns:
        ``(cost_left, cost_right)``, each ``(B, D, H, W)`` float32, in ``[0, 1]``.

    Raises:
        ValueError: on mismatched features, a bad ``max_disp``/``chunk``/``out``, or a decision network whose
            input size is not ``2F``.
        TypeError: if ``decision_net`` does not expose linear ``layers``.
    """
    fn = "decision_cost_volume"
    _check_features(feat_l, feat_r, max_disp, fn)
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1):
        raise ValueError(f"{fn}: chunk must be a positive int or None, got {chunk!r}")
    bsz, nf, height, width = feat_l.shape
    layers = _decision_layers(decision_net, nf)
    work = dtype or feat_l.dtype
    cost_l, cost_r = _check_out(out, (bsz, max_disp, height, width), feat_l.device, fn)
    widest = max(layer.out_features for layer in layers[:-1])
    itemsize = torch.empty((), dtype=work).element_size()
    budget = max_chunk_bytes or (CPU_STEP_BYTES if feat_l.device.type == "cpu" else DEVICE_STEP_BYTES)
    chunk, rows = decision_step_plan(height, width, max_disp, widest, itemsize, budget, chunk)
    num_valid_d = min(max_disp, width)

    with torch.no_grad():
        first = layers[0]
        hidden = first.out_features
        w1 = first.weight.detach().to(work)
        w_left, w_right = w1[:, :nf].t().contiguous(), w1[:, nf:].t().contiguous()  # (F, hidden) each
        b1: Tensor | None = first.bias.detach().to(work) if first.bias is not None else None
        middle = []
        for layer in layers[1:-1]:
            weight = layer.weight.detach().to(work).contiguous()
            middle.append((weight, weight.t(), layer.bias.detach().to(work) if layer.bias is not None else None))
        w_out = layers[-1].weight.detach().to(work)[0]  # (hidden,): the output layer is a matrix-vector product
        b_out: Tensor | None = layers[-1].bias.detach().to(work) if layers[-1].bias is not None else None
        # (B, H, W, F) rows; free views when the descriptors are channels-last (as the networks return them).
        lrows = _channels_last_rows(feat_l, work)
        rrows = _channels_last_rows(feat_r, work)
        # The first-layer products of a band, row after row. The strided operand (the pixel at j + d, read for
        # every disparity of a step) has chunk - 1 zero rows after the band: the last columns of a step (pairs
        # without a partner, overwritten by fill_invalid) may run past the band's last pixel.
        orders = [_FirstLayer(lrows, w_left, b1, rrows, w_right, None, rows * width, chunk - 1, hidden)]
        if symmetric:  # first input u_R(j), second input u_L(j + d)
            orders.append(_FirstLayer(lrows, w_right, None, rrows, w_left, b1, rows * width, chunk - 1, hidden))
        max_pairs = rows * chunk * width
        ping = lrows.new_empty(max_pairs * widest)
        pong = lrows.new_empty(max_pairs * widest)
        scores = [lrows.new_empty(max_pairs) for _ in orders]
        for b in range(bsz):
            for y0 in range(0, height, rows):
                y1 = min(height, y0 + rows)
                n_rows = y1 - y0
                for order in orders:
                    order.compute(b, y0, y1)
                for d0 in range(0, num_valid_d, chunk):
                    ds = range(d0, min(num_valid_d, d0 + chunk))
                    cols = width - d0  # block columns j: pairs (x = j + d, x - d = j), valid for j < W - d
                    shape = (n_rows, len(ds), cols, hidden)
                    num = n_rows * len(ds) * cols
                    for order, s in zip(orders, scores, strict=True):
                        x = ping[: num * hidden].view(num, hidden)
                        _add_relu(*order.views(d0, shape), x.view(shape))
                        for i, (weight, weight_t, bias) in enumerate(middle):  # ping -> pong -> ping ...
                            y = (pong, ping)[i % 2][: num * weight.shape[0]].view(num, weight.shape[0])
                            x = _linear_relu(x, weight, weight_t, bias, y)
                        if b_out is None:
                            torch.mv(x, w_out, out=s[:num])
                        else:
                            torch.addmv(b_out, x, w_out, out=s[:num])
                        s[:num].sigmoid_()
                    if symmetric:
                        scores[0][:num].add_(scores[1][:num]).mul_(0.5)
                    block = scores[0][:num].view(n_rows, len(ds), cols)
                    for k, d in enumerate(ds):
                        sv = block[:, k, : width - d]
                        cost_l[b, d, y0:y1, d:] = sv
                        cost_r[b, d, y0:y1, : width - d] = sv
        fill_invalid(cost_l, cost_r, invalid_value)  # also covers planes d >= W (no valid entry at all)
    return cost_l, cost_r
