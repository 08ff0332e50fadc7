"""The contract shared by every matching-cost network (MC-CNN, λ-ResMatch).

A matching-cost network has a *description* tower (shared by both views, "two towers with tied weights")
and one or two heads:

* a similarity head (``kind`` ``"fast"`` and ``"hybrid"``): ``similarity = <û_L, û_R>``, the dot product of
  the (L2-normalised) descriptors; the matching cost is ``-similarity``;
* a decision head (``"accurate"`` and ``"hybrid"``): an MLP on ``concat(u_L, u_R)`` giving a ``logit``; the
  matching cost is ``sigmoid(logit)`` (trained with target 0 for a positive pair, 1 for a negative pair).

Training runs on ``patch_size × patch_size`` patches without padding, so each patch gives one descriptor;
inference (:meth:`MatchingNetwork.cost_volume`) runs the tower on the full image with every convolution
zero-padded to keep ``H × W`` and scores all disparities.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Literal

import torch
from torch import Tensor, nn

from stereo_lightning.checks import check_choice, check_positive_int
from stereo_lightning.errors import InputError
from stereo_lightning.models.candidate_volume import candidate_decision_cost_volume
from stereo_lightning.models.cost_volume import dot_product_cost_volume, dot_product_left_volume, fix_border
from stereo_lightning.models.decision_volume import decision_cost_volume
from stereo_lightning.models.layers import DecisionMLP, l2_normalize
from stereo_lightning.models.quantized import int8_tower

__all__ = ["NETWORK_KINDS", "MatchingNetwork", "NetworkKind"]

NetworkKind = Literal["fast", "accurate", "hybrid"]
#: The accepted values of :attr:`MatchingNetwork.kind`.
NETWORK_KINDS: tuple[NetworkKind, ...] = ("fast", "accurate", "hybrid")


class MatchingNetwork(nn.Module):
    """Base class of the matching-cost networks.

    Subclasses build the description tower and implement :meth:`_describe`; they set :attr:`decision`
    (a :class:`~stereo_lightning.models.layers.DecisionMLP`) for the accurate and hybrid kinds.

    Attributes:
        in_channels: image channels (1 gray, 3 RGB).
        patch_size: training receptive field ``p``: a ``(B, C, p, p)`` patch gives a ``(B, F, 1, 1)`` descriptor.
        num_features: descriptor size ``F``.
        kind: ``"fast"`` (similarity head), ``"accurate"`` (decision head) or ``"hybrid"`` (both; the decision
            head gives the test-time cost).
        normalize: whether the similarity head L2-normalises the descriptors before the dot product.
        decision: the decision network, or ``None`` for fast networks.
        one_sided_decision: the decision head was trained with negatives on one side of the match only (the CNES
            ``mccnn`` accurate weights, set by their loader), so its cost minimum leans towards larger
            disparities; ``StereoPipeline(symmetric_decision="auto")`` then scores both input orders. ``False``
            for every network built or trained here (its negatives have a random sign).
    """

    in_channels: int
    patch_size: int
    num_features: int
    kind: NetworkKind
    normalize: bool
    decision: DecisionMLP | None
    one_sided_decision: bool

    def __init__(
        self, in_channels: int, patch_size: int, num_features: int, kind: NetworkKind, normalize: bool = True
    ) -> None:
        """Record the attributes shared by every network (``normalize``: :attr:`normalize`).

        Raises:
            InputError: on a non-positive size or an unknown ``kind``.
        """
        super().__init__()
        name = type(self).__name__
        self.in_channels = check_positive_int(in_channels, "in_channels", name, minimum=1)
        self.patch_size = patch_size
        self.num_features = check_positive_int(num_features, "num_features", name, minimum=1)
        self.kind = check_choice(kind, NETWORK_KINDS, "kind", name)
        self.normalize = normalize
        self.decision = None
        self.one_sided_decision = False

    # ------------------------------------------------------------------ description
    @property
    def has_similarity(self) -> bool:
        """Whether :meth:`forward` returns ``"similarity"``."""
        return self.kind in ("fast", "hybrid")

    @property
    def has_decision(self) -> bool:
        """Whether :meth:`forward` returns ``"logit"``."""
        return self.kind in ("accurate", "hybrid")

    @property
    def full_receptive_field(self) -> int:
        """Receptive field of the full-image (same-padded) tower, ≥ :attr:`patch_size`.

        Equal to :attr:`patch_size` for MC-CNN; larger for λ-ResMatch, whose padded inner convolutions see
        beyond the training patch once the whole image is available. A full-image descriptor equals the
        patch-wise one (``describe(patch, same_padding=False)`` at the patch centre) for patches of this size.
        """
        return self.patch_size

    def _describe(self, x: Tensor, same_padding: bool) -> Tensor:
        raise NotImplementedError

    def describe(self, image: Tensor, same_padding: bool = False) -> Tensor:
        """Run the description tower (no head-specific normalisation).

        Args:
            image: ``(B, C, H, W)`` normalised image or patches, ``C = in_channels``.
            same_padding: ``False`` (training) shrinks each side by ``(patch_size - 1) / 2``, so a
                ``(B, C, p, p)`` patch gives ``(B, F, 1, 1)``; ``True`` zero-pads every convolution and keeps
                ``H × W``.

        Returns:
            ``(B, F, H', W')`` descriptors, in the dtype of ``image``.

        Raises:
            ValueError: on a bad shape, channel count, or an input smaller than the patch without padding.
        """
        name = type(self).__name__
        if image.dim() != 4:
            raise ValueError(f"{name}.describe: image must be (B, C, H, W), got shape {tuple(image.shape)}")
        if image.shape[1] != self.in_channels:
            raise ValueError(
                f"{name}.describe: image has {image.shape[1]} channels, the network expects {self.in_channels}"
            )
        if not same_padding and min(image.shape[-2:]) < self.patch_size:
            raise ValueError(
                f"{name}.describe: image of size {tuple(image.shape[-2:])} is smaller than the "
                f"{self.patch_size}x{self.patch_size} receptive field (use same_padding=True for full images)"
            )
        if not image.is_floating_point():
            raise TypeError(f"{name}.describe: image must be floating point, got {image.dtype}")
        return self._describe(image, same_padding)

    def similarity_features(self, desc: Tensor) -> Tensor:
        """Descriptors as used by the similarity head: L2-normalised along dim 1 when :attr:`normalize`."""
        return l2_normalize(desc, dim=1) if self.normalize else desc

    # ------------------------------------------------------------------ heads
    def score(self, desc_left: Tensor, desc_right: Tensor) -> dict[str, Tensor]:
        """Apply the head(s) to descriptor pairs.

        Args:
            desc_left: ``(B, F)`` or ``(B, F, 1, 1)`` left descriptors.
            desc_right: same shape, right descriptors.

        Returns:
            ``{"similarity": (B,)}`` and/or ``{"logit": (B,)}`` depending on :attr:`kind`.

        Raises:
            ValueError: on a shape mismatch or a wrong descriptor size.
        """
        name = type(self).__name__
        ul, ur = desc_left.flatten(1), desc_right.flatten(1)
        if ul.shape != ur.shape or ul.shape[1] != self.num_features:
            raise ValueError(
                f"{name}.score: desc_left and desc_right must both be (B, {self.num_features}) or "
                f"(B, {self.num_features}, 1, 1), got {tuple(desc_left.shape)} and {tuple(desc_right.shape)}"
            )
        out: dict[str, Tensor] = {}
        if self.has_similarity:
            out["similarity"] = (self.similarity_features(ul) * self.similarity_features(ur)).sum(dim=1)
        if self.has_decision:
            assert self.decision is not None
            out["logit"] = self.decision(ul, ur)
        return out

    def _check_patches(self, tensors: dict[str, Tensor]) -> None:
        name = type(self).__name__
        p = self.patch_size
        ref = None
        for key, t in tensors.items():
            if t.dim() != 4 or t.shape[1] != self.in_channels or tuple(t.shape[-2:]) != (p, p):
                raise ValueError(
                    f"{name}.forward: {key} must be (B, {self.in_channels}, {p}, {p}) patches, got {tuple(t.shape)}"
                )
            if ref is not None and t.shape[0] != ref:
                raise ValueError(f"{name}.forward: batch sizes differ ({key} has {t.shape[0]}, expected {ref})")
            ref = t.shape[0]

    def forward(self, left: Tensor, right: Tensor) -> dict[str, Tensor]:
        """Score patch pairs (training mode: unpadded convolutions).

        Args:
            left: ``(B, C, p, p)`` left patches, ``p = patch_size``.
            right: ``(B, C, p, p)`` right patches.

        Returns:
            ``"similarity"`` ``(B,)`` (fast, hybrid) and/or ``"logit"`` ``(B,)`` (accurate, hybrid).
        """
        self._check_patches({"left": left, "right": right})
        ul = self.describe(left, same_padding=False)
        ur = self.describe(right, same_padding=False)
        return self.score(ul, ur)

    def forward_triplet(self, left: Tensor, pos: Tensor, neg: Tensor) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
        """Score the positive and negative pair of the same left patches, describing every patch once.

        Equivalent to ``(self(left, pos), self(left, neg))`` but runs the tower on ``3B`` patches instead of
        ``4B``.

        Args:
            left: ``(B, C, p, p)`` left patches.
            pos: ``(B, C, p, p)`` matching right patches.
            neg: ``(B, C, p, p)`` non-matching right patches.

        Returns:
            ``(out_pos, out_neg)``, each as returned by :meth:`forward`.
        """
        self._check_patches({"left": left, "pos": pos, "neg": neg})
        desc = self.describe(torch.cat([left, pos, neg]), same_padding=False)
        ul, up, un = desc.chunk(3)
        return self.score(ul, up), self.score(ul, un)

    def pair_cost(self, out: dict[str, Tensor]) -> Tensor:
        """The test-time matching cost of :meth:`forward` outputs (lower is better).

        ``sigmoid(logit)`` when the network has a decision head (accurate, hybrid), else ``-similarity``.

        Raises:
            KeyError: if ``out`` lacks the key this network's cost needs.
        """
        key = "logit" if self.has_decision else "similarity"
        if key not in out:
            raise KeyError(f"{type(self).__name__}.pair_cost: output has no {key!r} (keys: {sorted(out)})")
        return torch.sigmoid(out[key]) if key == "logit" else -out[key]

    # ------------------------------------------------------------------ inference
    def cost_volume(
        self,
        left: Tensor,
        right: Tensor,
        max_disp: int,
        *,
        chunk: int | None = None,
        border_fix: bool = True,
        dtype: torch.dtype | None = None,
        out: tuple[Tensor, Tensor] | None = None,
        symmetric: bool = False,
        candidates: int | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Full-image cost volumes for both reference views (Shaked & Wolf, CVPR 2017, §3).

        Runs in eval and inference mode. The tower runs once per image with same padding; fast networks
        score ``-<û_L, û_R>`` (:func:`~stereo_lightning.models.cost_volume.dot_product_cost_volume`),
        accurate and hybrid networks their decision head
        (:func:`~stereo_lightning.models.decision_volume.decision_cost_volume`). Entries without a partner
        pixel are 1; then :func:`~stereo_lightning.models.cost_volume.fix_border` with
        ``n = (patch_size - 1) // 2``.

        Args:
            left: ``(B, C, H, W)`` normalised left image.
            right: ``(B, C, H, W)`` normalised right image.
            max_disp: ``D``, exclusive bound of the disparities.
            chunk: disparities per decision step (accurate/hybrid; default: sized to ≲ 1 GiB, or to the cache
                on CPU).
            border_fix: apply the border fix (``fix_border``).
            dtype: compute dtype, e.g. ``torch.bfloat16`` (~2-3x faster on CPUs with AVX-512-BF16, but ~10x
                slower than float32 on CPUs that only emulate it, e.g. AVX2-only); default the parameters' dtype.
                The volumes are always float32.
            out: optional preallocated float32 contiguous ``(B, D, H, W)`` pair to write into (saves the
                allocation and first touch of two large tensors per call, ~0.1-0.2 s each for KITTI on CPU).
            symmetric: decision networks only: the mean of the scores of both input orders (``symmetric`` of
                :func:`~stereo_lightning.models.decision_volume.decision_cost_volume`; twice the decision work).
                Ignored by dot-product networks, whose cost is symmetric already.
            candidates: decision networks only: score just this many disparities per pixel and view, the lowest
                cosine costs of the network's descriptors, and give the other pairs cost 1
                (:func:`~stereo_lightning.models.candidate_volume.candidate_decision_cost_volume`; ``out`` is
                not used). ``None`` scores every pair.

        Returns:
            ``(cost_left, cost_right)``: ``C_L[b, d, y, x] = cost(L(x), R(x - d))`` and
            ``C_R[b, d, y, x] = cost(R(x), L(x + d))``, each ``(B, D, H, W)`` float32. When computed into fresh
            tensors they are inference tensors: use ``.clone()`` before feeding them to a graph that records
            gradients (e.g. when training a network on them).

        Raises:
            ValueError: on mismatched images or a bad ``max_disp``.
        """
        name = type(self).__name__
        if left.dim() != 4 or left.shape[1] != self.in_channels:
            raise InputError(f"{name}.cost_volume: left must be (B, {self.in_channels}, H, W), got {tuple(left.shape)}")
        if right.shape != left.shape:
            raise ValueError(
                f"{name}.cost_volume: right must have the shape of left {tuple(left.shape)}, got {tuple(right.shape)}"
            )
        if isinstance(max_disp, bool) or not isinstance(max_disp, int) or max_disp < 1:
            raise ValueError(f"{name}.cost_volume: max_disp must be a positive int, got {max_disp!r}")
        work = dtype or next(self.parameters()).dtype
        with self._inference():
            ul, ur = self._full_image_descriptors(left, right, work)
            if self.has_decision and candidates is not None:
                assert self.decision is not None
                cost_l, cost_r = candidate_decision_cost_volume(self.decision, ul, ur, max_disp, candidates,
                                                                dtype=work, symmetric=symmetric)
            elif self.has_decision:
                assert self.decision is not None
                cost_l, cost_r = decision_cost_volume(self.decision, ul, ur, max_disp, chunk=chunk, dtype=work, out=out,
                                                      symmetric=symmetric)
            else:
                ul, ur = self.similarity_features(ul), self.similarity_features(ur)
                cost_l, cost_r = dot_product_cost_volume(ul, ur, max_disp, dtype=ul.dtype, out=out)
            if border_fix:
                fix_border(cost_l, cost_r, self.border_width)
        return cost_l, cost_r

    @contextlib.contextmanager
    def _inference(self) -> Iterator[None]:
        """Evaluation mode and ``torch.inference_mode`` for a full-image pass; the training flag is restored."""
        was_training = self.training
        self.eval()
        try:
            with torch.inference_mode():
                yield
        finally:
            self.train(was_training)

    def _full_image_descriptors(self, left: Tensor, right: Tensor, work: torch.dtype) -> tuple[Tensor, Tensor]:
        """The same-padded towers of both images on the network's device, in ``work``, channels-last.

        With ``STEREO_LIGHTNING_TOWER_PRECISION=int8`` the int8 tower of :mod:`~stereo_lightning.models.quantized`
        (float32 descriptors).
        """
        tower = int8_tower(self)
        if tower is not None:
            return tower(left), tower(right)
        device = next(self.parameters()).device
        ul, ur = (self.describe(x.to(device, work).contiguous(memory_format=torch.channels_last), True)
                  for x in (left, right))
        return ul, ur

    @property
    def border_width(self) -> int:
        """``n = (patch_size - 1) // 2``, the columns of the border fix (``fix_border``)."""
        return (self.patch_size - 1) // 2

    def left_cost_volume(
        self,
        left: Tensor,
        right: Tensor,
        max_disp: int,
        *,
        dtype: torch.dtype | None = None,
        storage: torch.dtype = torch.float32,
    ) -> Tensor:
        """The raw left-reference volume of a fast network: no border fix, in ``storage`` (one volume only).

        Both views and the border fix are read from it through the index map of
        :mod:`~stereo_lightning.postprocess.one_volume` (:attr:`border_width` columns); the values are those of
        :meth:`cost_volume` (Zbontar & LeCun 2016, §3) before ``fix_border``.

        Args:
            left: ``(B, C, H, W)`` normalised left image.
            right: ``(B, C, H, W)`` normalised right image.
            max_disp: ``D``.
            dtype: compute dtype of the tower and the products (default: the parameters').
            storage: ``torch.float32`` or ``torch.float16``, the dtype of the volume.

        Returns:
            ``(B, D, H, W)`` inference tensor of dtype ``storage``.

        Raises:
            ValueError: on mismatched images, a bad ``max_disp``, or a network with a decision head.
        """
        name = type(self).__name__
        if self.has_decision:
            raise InputError(f"{name}.left_cost_volume: only fast (dot-product) networks; use cost_volume")
        if left.dim() != 4 or left.shape[1] != self.in_channels or right.shape != left.shape:
            raise ValueError(f"{name}.left_cost_volume: left and right must be (B, {self.in_channels}, H, W) images "
                             f"of one shape, got {tuple(left.shape)} and {tuple(right.shape)}")
        work = dtype or next(self.parameters()).dtype
        with self._inference():
            ul, ur = self._full_image_descriptors(left, right, work)
            ul, ur = self.similarity_features(ul), self.similarity_features(ur)  # float32 from the int8 tower
            return dot_product_left_volume(ul, ur, max_disp, dtype=ul.dtype, storage=storage)

    # ------------------------------------------------------------------ λ reporting
    def lambda_values(self) -> dict[str, float]:
        """Every learnable λ gate by a readable name (empty for networks without λ)."""
        return {}

    def outer_lambda_products(self) -> dict[str, float]:
        """Per outer block, the unrolled skip weight ``λ0 + λ1·λ2`` (empty without outer blocks)."""
        return {}
