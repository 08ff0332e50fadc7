"""Semi-global matching (``sgm2`` of MC-CNN / λ-ResMatch) over four scan paths.

For each path direction ``r`` (left→right, right→left, top→bottom, bottom→top) the aggregated cost is::

    L_r(p, d) = C(p, d) + min(L_r(p - r, d),
                              L_r(p - r, d - 1) + P1',  L_r(p - r, d + 1) + P1'',
                              min_k L_r(p - r, k) + P2) - min_k L_r(p - r, k)

with ``L_r = C`` on the first pixel of every path, and the result is the mean of the four paths.

Penalties adapt to the intensity gradients along the path, measured on channel 0 of the normalised images:
``D1 = |I_ref(p) - I_ref(p - r)|`` on the reference image and ``D2 = |I_other(p + d·dir) - I_other(p + d·dir - r)|``
on the other image at the matching pixel (``D2 = 10`` where either pixel is outside the image). With ``τ_so``
(``tau_so``, ``sgm_D``), ``q1`` and ``q2`` (``sgm_Q1`` / ``sgm_Q2`` ratios)::

    D1 < τ_so and D2 < τ_so  ->  P1 = π1,            P2 = π2
    D1 > τ_so and D2 > τ_so  ->  P1 = π1 / (q1·q2),  P2 = π2 / (q1·q2)
    otherwise (also equality) -> P1 = π1 / q1,        P2 = π2 / q1

``P1' = P1'' = P1`` except on the vertical paths: on top→bottom the ``d - 1 -> d`` transition uses ``P1 / α1``
(``alpha1``, ``sgm_V``), on bottom→top the ``d + 1 -> d`` transition does.

``p2_convention``: ``"kernel"`` (default, parity with the reference CUDA kernel) uses ``π2`` (``penalty_p2``) as the
absolute large penalty. ``"jmlr"`` reads ``penalty_p2`` as the ratio ``P2 / P1`` the way the MC-CNN JMLR paper and
``-print_args`` report it (``sgm_P2 = π1·π2``, ``sgm_Q2 = q1·q2``): the only change is ``P2 = π1·π2`` before the
division; the divisor of the "both above" case is ``q1·q2`` in both conventions, and ``P1``, ``α1`` and the
comparisons are unchanged.

Image roles: the reference uses the left image for ``D1`` and the right image for ``D2`` for both volumes, which
swaps the images for the right-reference volume (``direction=+1``). ``swap_right_roles=True`` uses the right image
for ``D1`` and the left one for ``D2`` on that volume instead.

Implementation: the two opposite paths of one orientation run together, one tensor op per step over
``(2, B, D, N)`` where ``N`` is the cross-scan axis, into preallocated buffers (the per-step tensors are views).
Horizontal paths scan a ``(B, D, W, H)`` copy of the volume, so every step reads ``D`` contiguous rows of ``H``
costs, and accumulate into a ``(B, D, W, H)`` buffer that is transposed once into the result (which reuses the
copy's memory); vertical paths scan the input layout directly and add into the result. Each path adds a quarter
of its costs, so no final division pass is needed. The per-step penalties are one select between two small
precomputed ``(B, ., .)`` images (``P2`` as a function of ``D2`` for a reference gradient below / above ``τ_so``),
never a volume. Peak memory is the input plus two volumes.

Backends: ``backend="torch"`` is the tensor implementation above (every device and dtype). ``"native"`` runs
the whole recursion in one C/OpenMP kernel on float32 CPU volumes
(:mod:`stereo_lightning.postprocess.native`, compiled on first use): each image row (horizontal paths) or
tile of 64 columns (vertical paths) is one task whose state stays in cache, about 2.5x faster than the chain of
tensor ops on a KITTI-size volume (``docs/benchmarks.md``), and peak memory is the input plus one volume.
``"auto"`` (default) takes the native kernel for float32 CPU volumes when it could be built, else the tensor code;
both give the same result to float32 rounding and are tested against the same plain-loop reference.
"""

from __future__ import annotations

from typing import Literal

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
from stereo_lightning.postprocess.native import Backend as Backend
from stereo_lightning.types import TensorOptions

__all__ = ["SemiGlobalMatching", "image_roles", "penalty_constants", "semi_global_matching"]

#: Gradient assigned to ``D2`` when the matching pixel (or its predecessor on the path) is outside the image.
OUT_OF_BOUNDS_GRADIENT = 10.0

P2Convention = Literal["kernel", "jmlr"]
P2_CONVENTIONS: tuple[str, ...] = ("kernel", "jmlr")


class _Penalties:
    """Per-edge P2 slabs of one orientation, built from small images.

    ``P2(e, d, n) = [D1 < τ]·A(e, n + d·s) + [D1 > τ]·G(e, n + d·s) + [D1 == τ]·c0`` where ``A`` / ``G`` hold the
    value of ``P2`` for a reference gradient below / above ``τ`` as a function of ``D2`` alone, and ``s`` shifts
    along the scan axis (horizontal paths) or across it (vertical paths). Exactly one indicator is 1, so the sum is
    the exact table value; when no reference gradient equals ``τ`` it reduces to one select. Edge ``e`` joins scan
    positions ``e - 1`` and ``e``; every per-edge operand is a view prepared once.
    """

    def __init__(self, d1: Tensor, d2_padded: Tensor, pad: int, tau: float, p2: float, q1: float, q2: float,
                 num_disp: int, direction: int, along_scan: bool, dtype: torch.dtype) -> None:
        c0 = p2 / q1
        below = d1 < tau
        above = d1 > tau
        equal = ~below & ~above
        # A reference gradient exactly equal to tau needs the third state; without one, P2 is a single select.
        self.tristate = bool(equal.any())
        # Per edge (index e - 1): (B, 1, N) rows broadcast over the disparities.
        self.below = below.unsqueeze(-2).unbind(1)
        if self.tristate:
            self.l1 = below.to(dtype).unsqueeze(-2).unbind(1)
            self.g1 = above.to(dtype).unsqueeze(-2).unbind(1)
            self.e0 = (equal.to(dtype) * c0).unsqueeze(-2).unbind(1)

        def select(mask: Tensor, yes: float, no: float) -> Tensor:
            # Scalars become tensors of the cost dtype, so float64 volumes get float64 penalties.
            opts: TensorOptions = {"dtype": dtype, "device": mask.device}
            return torch.where(mask, torch.scalar_tensor(yes, **opts), torch.scalar_tensor(no, **opts))

        a_img = select(d2_padded < tau, p2, c0)
        g_img = select(d2_padded > tau, p2 / (q1 * q2), c0)
        # For the vertical paths of the left volume the windows run in descending d; fill() reverses them.
        self.reverse = not along_scan and direction < 0
        if along_scan:
            # (B, K, N) images over the padded scan coordinate c + pad. The slab of edge e holds rows e + d*dir,
            # d = 0..D-1: an ascending window, after flipping the images for direction -1.
            if direction < 0:
                a_img, g_img = a_img.flip(1), g_img.flip(1)
            size = a_img.shape[1]
            a_win = a_img.contiguous().unfold(1, num_disp, 1).transpose(2, 3).unbind(1)  # (B, D, N) each
            g_win = g_img.contiguous().unfold(1, num_disp, 1).transpose(2, 3).unbind(1)
            starts = [e + pad if direction > 0 else size - 1 - pad - e for e in range(1, len(self.below) + 1)]
        else:
            # (B, E, K) images over the padded cross coordinate; the window starting at column w of edge e holds
            # A(e, w + n - pad), so d maps to w = pad + d*dir.
            n = d1.shape[-1]
            first = pad if direction > 0 else pad - num_disp + 1
            a_win = a_img.contiguous().unfold(2, n, 1)[:, :, first : first + num_disp].unbind(1)
            g_win = g_img.contiguous().unfold(2, n, 1)[:, :, first : first + num_disp].unbind(1)
            starts = list(range(len(self.below)))
            self.rev = torch.arange(num_disp - 1, -1, -1, device=d1.device)
            self.scratch: Tensor | None = None
        self.a_slabs = [a_win[i] for i in starts]
        self.g_slabs = [g_win[i] for i in starts]

    def fill(self, e: int, out: Tensor) -> None:
        """Write the ``(B, D, N)`` P2 slab of edge ``e`` into ``out``."""
        i = e - 1
        if self.reverse:
            if self.scratch is None or self.scratch.shape != out.shape:
                self.scratch = torch.empty_like(out)
            target = self.scratch
        else:
            target = out
        if self.tristate:
            torch.addcmul(self.e0[i], self.a_slabs[i], self.l1[i], out=target)
            target.addcmul_(self.g_slabs[i], self.g1[i])
        else:
            torch.where(self.below[i], self.a_slabs[i], self.g_slabs[i], out=target)
        if self.reverse:
            torch.index_select(target, 1, self.rev, out=out)


def _pad_gradient(grad: Tensor, pad: int, dim: int) -> Tensor:
    """Pad ``grad`` with ``pad`` out-of-bounds values on both sides of ``dim``."""
    shape = list(grad.shape)
    shape[dim] = pad
    fill = grad.new_full(shape, OUT_OF_BOUNDS_GRADIENT)
    return torch.cat([fill, grad, fill], dim=dim)


def _scan_pair(cost_v: Tensor, out_v: Tensor, pens: _Penalties, k_lo: Tensor | float, k_hi: Tensor | float) -> None:
    """Run the forward and backward paths along axis 2 of ``cost_v`` (``(B, D, L, N)``), adding into ``out_v``.

    Each path adds a quarter of its aggregated cost (exact, a power of two), so the mean needs no extra pass.

    ``k_lo`` / ``k_hi`` scale P2 into the P1 of the ``d - 1 -> d`` / ``d + 1 -> d`` transitions, per plane
    (forward, backward) when given as ``(2, 1, 1, 1)`` tensors.
    """
    batch, num_disp, length, n = cost_v.shape
    opts: TensorOptions = {"dtype": cost_v.dtype, "device": cost_v.device}
    prev = torch.empty(2, batch, num_disp, n, **opts)
    a_pad = torch.empty(2, batch, num_disp + 2, n, **opts)
    a_pad[:, :, 0] = float("inf")
    a_pad[:, :, -1] = float("inf")
    a = a_pad[:, :, 1:-1]
    a_lo, a_hi = a_pad[:, :, :-2], a_pad[:, :, 2:]  # L(d - 1), L(d + 1)
    best = torch.empty_like(prev)
    neighbour = torch.empty_like(prev)
    p2 = torch.empty_like(prev)
    low = torch.empty(2, batch, 1, n, **opts)
    scales = (k_lo, k_hi) if isinstance(k_lo, Tensor) and isinstance(k_hi, Tensor) else None
    if scales is None and k_lo != k_hi:
        raise ValueError("_scan_pair: different P1 scales per transition are given as (2, 1, 1, 1) tensors")

    costs, outs = cost_v.unbind(2), out_v.unbind(2)
    prev_f, prev_b, p2_f, p2_b, best_f, best_b = (*prev.unbind(0), *p2.unbind(0), *best.unbind(0))
    prev_f.copy_(costs[0])
    prev_b.copy_(costs[length - 1])
    outs[0].add_(prev_f, alpha=0.25)
    outs[length - 1].add_(prev_b, alpha=0.25)
    for step in range(1, length):
        fwd, bwd = step, length - 1 - step
        pens.fill(fwd, p2_f)  # edge (fwd - 1, fwd)
        pens.fill(bwd + 1, p2_b)  # edge (bwd, bwd + 1)
        torch.amin(prev, dim=2, keepdim=True, out=low)
        torch.sub(prev, low, out=a)
        torch.minimum(a, p2, out=best)
        if scales is None:
            torch.minimum(a_lo, a_hi, out=neighbour)
            neighbour.add_(p2, alpha=float(k_lo))
            torch.minimum(best, neighbour, out=best)
        else:
            torch.addcmul(a_lo, p2, scales[0], out=neighbour)
            torch.minimum(best, neighbour, out=best)
            torch.addcmul(a_hi, p2, scales[1], out=neighbour)
            torch.minimum(best, neighbour, out=best)
        torch.add(costs[fwd], best_f, out=prev_f)
        torch.add(costs[bwd], best_b, out=prev_b)
        outs[fwd].add_(prev_f, alpha=0.25)
        outs[bwd].add_(prev_b, alpha=0.25)


def penalty_constants(penalty_p1: float, penalty_p2: float, q1: float, q2: float, alpha1: float,
                      p2_convention: P2Convention, fn: str) -> tuple[float, float]:
    """Check the penalties and return ``(P2, P1 / P2)``: the absolute large penalty and the ratio of the small one.

    Raises:
        ValueError: a bad ``p2_convention``, non-positive divisors or penalties.
    """
    check_choice(p2_convention, P2_CONVENTIONS, "p2_convention", fn)
    for name, value in (("q1", q1), ("q2", q2), ("alpha1", alpha1)):
        if not value > 0:
            raise InputError(f"{fn}: {name} must be > 0, got {value!r}")
    if not penalty_p1 >= 0:
        raise InputError(f"{fn}: penalty_p1 must be >= 0, got {penalty_p1!r}")
    p2 = float(penalty_p2) if p2_convention == "kernel" else float(penalty_p1) * float(penalty_p2)
    if not p2 > 0:
        raise InputError(f"{fn}: the large penalty P2 must be > 0, got {p2!r} (penalty_p2={penalty_p2!r})")
    return p2, float(penalty_p1) / p2  # P1 and P2 share the divisor, so P1 = ratio * P2


def image_roles(image_left: Tensor, image_right: Tensor, direction: int,
                swap_right_roles: bool) -> tuple[Tensor, Tensor]:
    """``(ref, other)``: the images of ``D1`` and ``D2`` for the view of ``direction`` (module docstring)."""
    if swap_right_roles and direction == 1:
        return image_right, image_left
    return image_left, image_right


def semi_global_matching(
    cost: Tensor,
    image_left: Tensor,
    image_right: Tensor,
    direction: int,
    penalty_p1: float,
    penalty_p2: float,
    q1: float,
    q2: float,
    alpha1: float,
    tau_so: float,
    p2_convention: P2Convention = "kernel",
    swap_right_roles: bool = False,
    backend: Backend = "auto",
) -> Tensor:
    """Four-path semi-global matching of a cost volume (see the module docstring for the exact rules).

    Args:
        cost: ``(B, D, H, W)`` cost volume, lower is better (left-reference for ``direction=-1``, right-reference
            for ``direction=+1``).
        image_left: ``(B, H, W)`` channel 0 of the normalised left image.
        image_right: ``(B, H, W)`` channel 0 of the normalised right image.
        direction: ``-1`` (left volume, match at ``x - d``) or ``+1`` (right volume, match at ``x + d``).
        penalty_p1: π1 (``sgm_P1``), the small smoothness penalty.
        penalty_p2: π2 (``sgm_P2``), the large penalty; a ratio to π1 under ``p2_convention="jmlr"``.
        q1: ``sgm_Q1``, the divisor when one gradient exceeds ``tau_so``.
        q2: ``sgm_Q2`` factor; ``q1·q2`` divides the penalties when both gradients exceed ``tau_so``.
        alpha1: α1 (``sgm_V``), extra divisor of P1 on one transition of the vertical paths.
        tau_so: τ_so (``sgm_D``), the gradient threshold, in normalised intensity units.
        p2_convention: ``"kernel"`` (P2 = π2, reference default) or ``"jmlr"`` (P2 = π1·π2).
        swap_right_roles: on the right volume use the right image for D1 and the left image for D2.
        backend: ``"auto"``, ``"torch"`` or ``"native"`` (see the module docstring).

    Returns:
        ``(B, D, H, W)`` aggregated costs (mean of the four paths), same dtype and device as ``cost``.

    Raises:
        ValueError: on shape mismatches, bad ``direction`` / ``p2_convention`` / ``backend`` or non-positive
            divisors, or ``backend="native"`` for a volume that is not float32 on the CPU.
        TypeError: on non-tensor or non-float inputs.
        stereo_lightning.postprocess.native.NativeUnavailableError: ``backend="native"`` where the kernels could
            not be built.
    """
    fn = "semi_global_matching"
    check_cost_volume(cost, fn)
    check_intensity(image_left, "image_left", fn)
    check_intensity(image_right, "image_right", fn)
    check_direction(direction, fn)
    batch, num_disp, height, width = cost.shape
    for name, img in (("image_left", image_left), ("image_right", image_right)):
        if tuple(img.shape) != (batch, height, width):
            raise ValueError(f"{fn}: {name} must be (B, H, W) = ({batch}, {height}, {width}) to match cost "
                             f"(B, D, H, W) = {tuple(cost.shape)}, got {tuple(img.shape)}")
        if img.device != cost.device:
            raise ValueError(f"{fn}: {name} is on {img.device} but cost is on {cost.device}")
    run_native = native.use_native(backend, cost, fn)
    p2, ratio = penalty_constants(penalty_p1, penalty_p2, q1, q2, alpha1, p2_convention, fn)
    tau = float(tau_so)
    ref, other = image_roles(image_left, image_right, direction, swap_right_roles)
    if run_native:
        return native.sgm4(cost, ref, other, direction, p2, ratio, q1, q2, alpha1, tau)
    ref = ref.float() if ref.dtype in (torch.float16, torch.bfloat16) else ref
    other = other.float() if other.dtype in (torch.float16, torch.bfloat16) else other
    dtype = cost.dtype
    pad = num_disp

    # Horizontal edges e = 1..W-1 join columns e-1 and e; images in the scan frame (B, W, H).
    d1_h = (ref[:, :, 1:] - ref[:, :, :-1]).abs().transpose(1, 2)  # (B, W-1, H)
    grad_h = (other[:, :, 1:] - other[:, :, :-1]).abs()  # column c = 1..W-1
    grad_h = torch.cat([grad_h.new_full((batch, height, 1), OUT_OF_BOUNDS_GRADIENT), grad_h], dim=2)
    d2_h = _pad_gradient(grad_h, pad, dim=2).transpose(1, 2)  # (B, W + 2*pad, H), column c at c + pad
    # Vertical edges e = 1..H-1 join rows e-1 and e; images (B, H-1, W).
    d1_v = (ref[:, 1:] - ref[:, :-1]).abs()
    d2_v = _pad_gradient((other[:, 1:] - other[:, :-1]).abs(), pad, dim=2)  # (B, H-1, W + 2*pad)

    horizontal = _Penalties(d1_h, d2_h, pad, tau, p2, q1, q2, num_disp, direction, True, dtype)
    vertical = _Penalties(d1_v, d2_v, pad, tau, p2, q1, q2, num_disp, direction, False, dtype)

    # Horizontal pair in a (B, D, W, H) layout: each step reads D contiguous rows of H costs.
    # An explicit copy: ``.contiguous()`` would alias ``cost`` when H or W is 1, and the buffer is reused below.
    cost_t = cost.new_empty(batch, num_disp, width, height)
    cost_t.copy_(cost.transpose(2, 3))
    # Filled in memory order first: a fresh buffer first touched slab by slab (a page per row) costs more.
    out_t = torch.empty_like(cost_t).zero_()
    _scan_pair(cost_t, out_t, horizontal, ratio, ratio)
    # Reuse the transposed copy's memory for the result in the input layout.
    out = cost_t.view(batch, num_disp, height, width)
    out.copy_(out_t.transpose(2, 3))
    del out_t
    # Vertical pair; top->bottom: d-1 -> d uses P1/alpha1, bottom->top: d+1 -> d does.
    opts: TensorOptions = {"dtype": dtype, "device": cost.device}
    k_lo = torch.tensor([ratio / alpha1, ratio], **opts).view(2, 1, 1, 1)
    k_hi = torch.tensor([ratio, ratio / alpha1], **opts).view(2, 1, 1, 1)
    _scan_pair(cost, out, vertical, k_lo, k_hi)
    return out


class SemiGlobalMatching(nn.Module):
    """Four-path semi-global matching with adaptive penalties (see :func:`semi_global_matching`).

    Args:
        penalty_p1: π1 (``sgm_P1``).
        penalty_p2: π2 (``sgm_P2``).
        q1: ``sgm_Q1``.
        q2: ``sgm_Q2``.
        alpha1: α1 (``sgm_V``).
        tau_so: τ_so (``sgm_D``).
        iterations: ``sgm_i``, number of SGM passes (1 in every published configuration).
        p2_convention: ``"kernel"`` or ``"jmlr"``.
        swap_right_roles: see :func:`semi_global_matching`.
        backend: ``"auto"``, ``"torch"`` or ``"native"`` (see :func:`semi_global_matching`).
    """

    def __init__(self, penalty_p1: float, penalty_p2: float, q1: float, q2: float, alpha1: float, tau_so: float,
                 iterations: int = 1, p2_convention: P2Convention = "kernel", swap_right_roles: bool = False,
                 backend: Backend = "auto") -> None:
        super().__init__()
        check_positive_int(iterations, "iterations", "SemiGlobalMatching")
        check_choice(p2_convention, P2_CONVENTIONS, "p2_convention", "SemiGlobalMatching")
        self.penalty_p1 = float(penalty_p1)
        self.penalty_p2 = float(penalty_p2)
        self.q1 = float(q1)
        self.q2 = float(q2)
        self.alpha1 = float(alpha1)
        self.tau_so = float(tau_so)
        self.iterations = iterations
        self.p2_convention: P2Convention = p2_convention
        self.swap_right_roles = bool(swap_right_roles)
        check_choice(backend, BACKENDS, "backend", "SemiGlobalMatching")
        self.backend: Backend = backend

    def forward(self, cost: Tensor, image_left: Tensor, image_right: Tensor, direction: int) -> Tensor:
        """Aggregate ``cost``; images are ``(B, H, W)`` or ``(B, C, H, W)`` (channel 0 is used)."""
        left = channel0(image_left, "image_left", "SemiGlobalMatching")
        right = channel0(image_right, "image_right", "SemiGlobalMatching")
        for _ in range(self.iterations):
            cost = semi_global_matching(cost, left, right, direction, self.penalty_p1, self.penalty_p2, self.q1,
                                        self.q2, self.alpha1, self.tau_so, self.p2_convention,
                                        self.swap_right_roles, self.backend)
        return cost

    def extra_repr(self) -> str:
        """Hyperparameters shown by ``print(module)``."""
        return (f"penalty_p1={self.penalty_p1}, penalty_p2={self.penalty_p2}, q1={self.q1}, q2={self.q2}, "
                f"alpha1={self.alpha1}, tau_so={self.tau_so}, iterations={self.iterations}, "
                f"p2_convention={self.p2_convention!r}, swap_right_roles={self.swap_right_roles}, "
                f"backend={self.backend!r}")
