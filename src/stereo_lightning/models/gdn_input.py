r"""The input and the compute precision of the Global Disparity Network.

The network input is :math:`x = 1 - \tanh(C)` of a cost volume, the disparity planes the volume lacks padded with
:data:`OUT_OF_RANGE_COST`; the precision is bfloat16 where the device runs it natively (:func:`native_bf16`). The
network (:class:`~stereo_lightning.models.gdn.GlobalDisparityNetwork`) and its selectors build on these; every name is
re-exported by :mod:`stereo_lightning.models.gdn`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Literal

import torch
from torch import Tensor

from stereo_lightning.errors import InputError

__all__ = [
    "OUT_OF_RANGE_COST",
    "InputWriter",
    "Precision",
    "cost_to_gdn_input",
    "native_bf16",
    "pad_disparity_planes",
    "write_gdn_input",
]

Precision = Literal["auto", "bf16", "fp32"]
"""Compute precision: ``auto`` = bfloat16 where the device runs it natively, else float32."""

InputWriter = Callable[[Tensor, Tensor], None]
"""``writer(rows_of_volume, out)``: write the network input of a band of rows into the ``(B, D, rows, W)`` view
``out`` (see :meth:`GlobalDisparityNetwork.forward_dense`)."""

#: Cost of a disparity plane that the volume does not have (``d >= D_volume``): an infinitely bad match, network
#: input ``1 - tanh(inf) = 0``, the value no real entry reaches and the zero fill outside the image. The raw
#: invalid-entry cost 1 of :mod:`stereo_lightning.models.cost_volume` has no fixed meaning after SGM, which
#: adds its path penalties to it. The cost-patch files pad with the same value
#: (:data:`stereo_lightning.data.cost_patches.PAD_VALUE`), so training and inference agree.
OUT_OF_RANGE_COST = math.inf


@functools.cache
def _cpu_native_bf16() -> bool:
    if not torch.backends.mkldnn.is_available():  # type: ignore[no-untyped-call]  # unannotated in torch
        return False
    probes = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    cpu = getattr(torch, "cpu", None)
    for name in probes:
        probe = getattr(cpu, name, None)
        if probe is not None:
            try:
                if bool(probe()):
                    return True
            except RuntimeError:  # a build without the probe compiled in
                pass
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as fh:
            flags = fh.read()
    except OSError:
        return False
    return " avx512_bf16" in flags or " amx_bf16" in flags


def native_bf16(device: torch.device | str) -> bool:
    """Whether ``device`` computes bfloat16 convolutions natively (fast), not by emulation.

    CPU: oneDNN is available and the CPU has AVX512-BF16 or AMX-BF16 (torch's CPU capability probes, else the
    ``/proc/cpuinfo`` flags). CUDA: ``torch.cuda.is_bf16_supported(including_emulation=False)`` (compute
    capability 8.0 and later). Other devices: ``False``.

    Args:
        device: the device the network runs on.
    """
    dev = torch.device(device)
    if dev.type == "cpu":
        return _cpu_native_bf16()
    if dev.type == "cuda":
        try:
            return bool(torch.cuda.is_bf16_supported(including_emulation=False))
        except TypeError:  # older signature without including_emulation
            return bool(torch.cuda.is_bf16_supported())
    return False


def pad_disparity_planes(x: Tensor, num_disp: int, value: float, *, name: str = "x") -> Tensor:
    """Extend ``x`` along dim 1 to ``num_disp`` planes filled with ``value``.

    Args:
        x: ``(B, D_x, ...)`` tensor with ``D_x <= num_disp``.
        num_disp: number of planes of the result.
        value: fill value of the added planes.
        name: what ``x`` is, for the error message.

    Returns:
        ``x`` itself when ``D_x == num_disp``, else a new ``(B, num_disp, ...)`` tensor.

    Raises:
        ValueError: if ``x`` has more than ``num_disp`` planes.
    """
    planes = x.shape[1]
    if planes > num_disp:
        raise InputError(
            f"{name} has {planes} disparity planes but the Global Disparity Network scores num_disp={num_disp}: "
            f"a volume with more disparities than the network was trained for cannot be processed"
        )
    if planes == num_disp:
        return x
    shape = (x.shape[0], num_disp - planes, *x.shape[2:])
    return torch.cat([x, x.new_full(shape, value)], dim=1)


def write_gdn_input(cost: Tensor, out: Tensor, pad_cost: float = OUT_OF_RANGE_COST, *, name: str = "cost") -> None:
    r"""Write the network input :math:`1 - \tanh(C)` of ``cost`` into ``out``, padding the extra planes.

    ``out[:, :D_volume] = 1 - tanh(cost)`` and ``out[:, D_volume:] = 1 - tanh(pad_cost)``: planes the volume lacks
    look like planes of impossible matches (default :data:`OUT_OF_RANGE_COST`: input 0). ``out`` may be a strided
    view of another dtype (e.g. a band of a channels-last bfloat16 buffer).

    Args:
        cost: ``(B, D_volume, ...)`` post-aggregation cost volume (lower is better).
        out: ``(B, num_disp, ...)`` destination with ``num_disp >= D_volume``.
        pad_cost: cost of the added planes.
        name: what ``cost`` is, for the error message.

    Raises:
        ValueError: if ``cost`` has more planes than ``out`` or the other dimensions differ.
    """
    planes, num_disp = cost.shape[1], out.shape[1]
    if planes > num_disp:
        raise ValueError(
            f"{name} has {planes} disparity planes but the Global Disparity Network scores num_disp={num_disp}: "
            f"a volume with more disparities than the network was trained for cannot be processed"
        )
    if cost.shape[0] != out.shape[0] or cost.shape[2:] != out.shape[2:]:
        raise ValueError(f"write_gdn_input: {name} {tuple(cost.shape)} does not fit out {tuple(out.shape)}")
    # 1 - tanh in float32 before any rounding to out's dtype: near C >> 1 the input is small and a rounded
    # tanh would lose its relative precision.
    tanh = torch.tanh(cost.float())
    torch.sub(tanh.new_ones(()), tanh, out=out[:, :planes])
    if planes < num_disp:
        out[:, planes:] = 1.0 - math.tanh(pad_cost)


def cost_to_gdn_input(
    cost: Tensor, num_disp: int | None = None, pad_cost: float = OUT_OF_RANGE_COST, *, name: str = "cost"
) -> Tensor:
    r"""The network input :math:`1 - \tanh(C)` of a cost volume, padded to ``num_disp`` planes (a new tensor).

    Args:
        cost: ``(B, D_volume, ...)`` post-aggregation cost volume (lower is better).
        num_disp: planes of the result (``None``: keep ``D_volume``).
        pad_cost: cost of the added planes (see :func:`write_gdn_input`).
        name: what ``cost`` is, for the error message.

    Returns:
        ``(B, num_disp, ...)`` tensor of ``cost``'s dtype.

    Raises:
        ValueError: if ``cost`` has more than ``num_disp`` planes.
    """
    out = cost.new_empty((cost.shape[0], num_disp or cost.shape[1], *cost.shape[2:]))
    write_gdn_input(cost, out, pad_cost, name=name)
    return out
