"""The full post-processing chain from matching-cost volumes to a refined disparity map.

For each processed view (the left one, plus the right one when the left-right check is on)::

    cost volume -> CBCA x cbca_iterations_pre -> SGM -> CBCA x cbca_iterations_post -> disparity selection

(the right view's selection: ``right_selector``, :mod:`~stereo_lightning.postprocess.right_view`), then, on the left::

    [left-right labels (with the selector's confidences) -> occlusion fill -> mismatch interpolation]
    -> sub-pixel enhancement (left post-SGM volume) -> 5x5 median -> gated Gaussian ("bilateral")

Every step can be switched off. The cross-based aggregation (CBCA) and semi-global matching (SGM) compare
intensities on **channel 0 of the normalised images** (what the network sees), so their thresholds are in
normalised units.

Presets: :mod:`~stereo_lightning.postprocess.presets`; memory: :mod:`~stereo_lightning.postprocess.memory`; stage
clock: :mod:`~stereo_lightning.postprocess.timing`; images in, disparity out: :meth:`StereoPipeline.run_network`.
"""

from __future__ import annotations

import inspect
import time
from typing import TYPE_CHECKING, Any, Literal

import torch
from torch import Tensor, nn

from stereo_lightning.argtypes import NonNegativeFloat, NonNegativeInt, PositiveInt
from stereo_lightning.checks import (
    BACKENDS,
    channel0,
    check_choice,
    check_direction,
    check_max_disp,
    check_positive_int,
)
from stereo_lightning.errors import InputError
from stereo_lightning.postprocess.cbca import cross_arms, cross_based_aggregation
from stereo_lightning.postprocess.chain_inputs import (
    Interpolation,
    check_chain_inputs,
    check_interpolation,
    interpolation,
)
from stereo_lightning.postprocess.disparity import (
    DisparitySelector,
    GatedGaussianFilter,
    LeftRightCheck,
    MedianFilter,
    ThresholdComparison,
    WinnerTakesAll,
    subpixel_refinement,
)
from stereo_lightning.postprocess.memory import available_memory, check_memory_budget
from stereo_lightning.postprocess.one_volume import STORAGE_DTYPES, chain_one_volume, takes_one_volume
from stereo_lightning.postprocess.presets import PresetVariant, preset_parameters
from stereo_lightning.postprocess.right_view import (
    CONFIDENCE_REFINEMENTS,
    RIGHT_SELECTORS,
    ConfidenceRefinement,
    RightSelector,
    refinement_thresholds,
    right_mode,
    select_right,
)
from stereo_lightning.postprocess.runner import network_input, network_memory_estimate
from stereo_lightning.postprocess.sgm import Backend, P2Convention, SemiGlobalMatching
from stereo_lightning.postprocess.timing import StageCallback, StageClock

if TYPE_CHECKING:
    from stereo_lightning.models.matching.base import MatchingNetwork

__all__ = ["StereoPipeline", "VolumeStorage"]

_FN = "StereoPipeline"

#: Storage of the volumes of the one-volume chain.
VolumeStorage = Literal["float16", "float32"]


class StereoPipeline(nn.Module):
    """Cost volumes -> refined left disparity (see the module docstring for the chain).

    Every argument is a plain value (or an injected selector), so the pipeline can be configured from YAML.

    Args:
        cbca_arm_length: L1 (``cbca_L1``), maximum cross-arm extent (exclusive).
        cbca_tau: τ1 (``cbca_tau1``), cross-arm intensity threshold (normalised units).
        cbca_iterations_pre: ``cbca_i1``, CBCA passes before SGM (0 = off).
        cbca_iterations_post: ``cbca_i2``, CBCA passes after SGM (0 = off).
        sgm: run semi-global matching.
        sgm_penalty_p1: π1 (``sgm_P1``).
        sgm_penalty_p2: π2 (``sgm_P2``); a ratio to π1 under ``p2_convention="jmlr"``.
        sgm_q1: ``sgm_Q1``.
        sgm_q2: ``sgm_Q2``.
        sgm_alpha1: α1 (``sgm_V``).
        sgm_tau_so: τ_so (``sgm_D``).
        sgm_iterations: ``sgm_i`` (1 in every published configuration).
        backend: implementation of CBCA, SGM, the median and the gated Gaussian: ``"auto"`` (the native CPU kernels
            for float32 CPU tensors where they build, else the tensor code), ``"torch"`` or ``"native"``; see
            :func:`~stereo_lightning.postprocess.sgm.semi_global_matching`.
        p2_convention: ``"kernel"`` (P2 = π2, the reference kernels) or ``"jmlr"`` (P2 = π1·π2).
        swap_right_roles: on the right volume, use the right image's arms / gradients at ``p`` (geometrically
            consistent); ``False`` keeps the reference kernels' roles.
        selector: disparity selection, ``forward(cost) -> (disp, confidence | None)``; default
            :class:`~stereo_lightning.postprocess.disparity.WinnerTakesAll`.
        right_selector: the right view's selection with a learned ``selector`` (trained on left volumes):
            ``"gdn_mirrored"`` (on the right volume flipped along x, a left volume), ``"gdn"`` (as it is), ``"wta"``
            or ``"auto"`` (default: ``"gdn_mirrored"`` where the confidence clause applies, else ``"wta"``);
            :mod:`~stereo_lightning.postprocess.right_view`, numbers in ``docs/pipeline.md``.
        confidence_refinement: the confidence clause of the left-right check: ``"auto"`` (default: the selector's
            calibrated τ2 / τ3, its ``refinement`` attribute, else ``tau_confidence`` / ``tau_margin``), ``"on"``
            (always those two) or ``"off"``.
        left_right_check: process the right volume too and label the left pixels correct / mismatch / occlusion.
        interpolate: fill occlusions, then interpolate mismatches (needs ``left_right_check``); ``"occlusions"``:
            fill the occlusions only, the mismatched pixels keep their disparity (``configs/mb_mccnn_acrt.yaml``).
        tau_consistency: τ1 of the check: a pixel is correct when ``|d - D_R(x - d)| < τ1`` (code 1.1; the
            paper's τ1 = 1 with ``<=``).
        tau_confidence: τ2 of the confidence clause, which also makes a pixel correct when ``conf_L > τ2`` and
            ``conf_L - conf_R(x - d) > τ3`` (0.7; paper ``>=``). The clause is used only when the selector gives
            confidences (the Global Disparity Network); with winner-takes-all it is off, as the reference's
            ``t1 = t2 = 1000``.
        tau_margin: τ3 of the confidence clause (0.1; paper ``>=``).
        tau_mismatch: τ4: a failed pixel is a mismatch (not an occlusion) when some ``d'`` has
            ``|d' - D_R(x - d')| < τ4`` (code 1.1; the paper's τ4 = 1 with ``<=``).
        tau_comparison: ``"strict"`` (``<`` / ``>``, the code) or ``"inclusive"`` (``<=`` / ``>=``, the paper);
            :data:`~stereo_lightning.postprocess.disparity.PAPER_THRESHOLDS` holds the paper's four values and
            comparison as keyword arguments.
        subpixel: parabola sub-pixel enhancement on the left post-SGM volume.
        disparity_offset: subtracted from every disparity after the sub-pixel step (results clamped at 0), a
            calibration of a network's systematic shift (``symmetric_decision`` removes one's cause); 0 = off.
        median: 5×5 median (``median_size``).
        median_size: odd median window.
        bilateral: the gated Gaussian filter (``blur_sigma``, ``blur_threshold``).
        blur_sigma: σ of the gated Gaussian, in pixels.
        blur_threshold: ``blur_t``, its disparity gate.
        symmetric_decision: a decision network scores every pair in both input orders, the volume holds the
            mean (twice the work; removes the +0.4 px shift of weights trained with one-sided negatives,
            ``docs/pipeline.md``); ``False`` = the reference; ``"auto"``: for networks flagged ``one_sided_decision``.
        decision_candidates: a decision network scores only this many disparities per pixel and view, picked by
            the cosine of its descriptors; the others cost 1 (``candidates`` of ``MatchingNetwork.cost_volume``,
            accuracy in ``docs/pipeline.md``). ``None`` (the reference) scores every pair.
        volume_storage: ``"float16"`` or ``"float32"``, the storage of the one-volume chain of :meth:`run_network`
            (every fast preset: both views read from one left volume, :mod:`~stereo_lightning.postprocess.one_volume`;
            SGM in float32 either way); float16 halves the peak memory, float32 gives :meth:`forward`'s results.
    """

    def __init__(
        self,
        cbca_arm_length: NonNegativeInt = 0,
        cbca_tau: NonNegativeFloat = 0.0,
        cbca_iterations_pre: NonNegativeInt = 0,
        cbca_iterations_post: NonNegativeInt = 0,
        sgm: bool = True,
        sgm_penalty_p1: NonNegativeFloat = 2.3,
        sgm_penalty_p2: NonNegativeFloat = 24.3,
        sgm_q1: float = 4.0,
        sgm_q2: float = 2.0,
        sgm_alpha1: float = 1.5,
        sgm_tau_so: float = 0.08,
        sgm_iterations: NonNegativeInt = 1,
        backend: Backend = "auto",
        p2_convention: P2Convention = "kernel",
        swap_right_roles: bool = False,
        selector: DisparitySelector | None = None,
        right_selector: RightSelector = "auto",
        confidence_refinement: ConfidenceRefinement = "auto",
        left_right_check: bool = True,
        interpolate: Interpolation = True,
        tau_consistency: float = 1.1,
        tau_confidence: float = 0.7,
        tau_margin: float = 0.1,
        tau_mismatch: float = 1.1,
        tau_comparison: ThresholdComparison = "strict",
        subpixel: bool = True,
        disparity_offset: float = 0.0,
        median: bool = True,
        median_size: PositiveInt = 5,
        bilateral: bool = True,
        blur_sigma: NonNegativeFloat = 6.0,
        blur_threshold: float = 2.0,
        symmetric_decision: bool | Literal["auto"] = "auto",
        decision_candidates: PositiveInt | None = None,
        volume_storage: VolumeStorage = "float16",
    ) -> None:
        super().__init__()
        self.cbca_arm_length = check_positive_int(cbca_arm_length, "cbca_arm_length", _FN)
        self.cbca_tau = float(cbca_tau)
        self.cbca_iterations_pre = check_positive_int(cbca_iterations_pre, "cbca_iterations_pre", _FN)
        self.cbca_iterations_post = check_positive_int(cbca_iterations_post, "cbca_iterations_post", _FN)
        self.swap_right_roles = bool(swap_right_roles)
        self.backend: Backend = check_choice(backend, BACKENDS, "backend", _FN)
        self.interpolate: Interpolation = check_interpolation(interpolate, left_right_check)
        if selector is not None and not isinstance(selector, DisparitySelector):
            raise TypeError(
                f"StereoPipeline: selector must be a DisparitySelector (forward(cost) -> (disp, conf)), got "
                f"{type(selector).__name__}"
            )
        self.sgm: SemiGlobalMatching | None = (
            SemiGlobalMatching(sgm_penalty_p1, sgm_penalty_p2, sgm_q1, sgm_q2, sgm_alpha1, sgm_tau_so,
                               iterations=check_positive_int(sgm_iterations, "sgm_iterations", _FN),
                               p2_convention=p2_convention, swap_right_roles=swap_right_roles, backend=backend)
            if sgm else None
        )
        self.selector: DisparitySelector = selector if selector is not None else WinnerTakesAll()
        self.right_selector: RightSelector = check_choice(right_selector, RIGHT_SELECTORS, "right_selector", _FN)
        self.confidence_refinement: ConfidenceRefinement = check_choice(
            confidence_refinement, CONFIDENCE_REFINEMENTS, "confidence_refinement", _FN)
        self.left_right: LeftRightCheck | None = (
            LeftRightCheck(tau_consistency, tau_confidence, tau_margin, tau_mismatch, tau_comparison)
            if left_right_check else None
        )
        self.subpixel = bool(subpixel)
        self.disparity_offset = float(disparity_offset)
        self.median: MedianFilter | None = MedianFilter(median_size, backend) if median else None
        self.bilateral: GatedGaussianFilter | None = (
            GatedGaussianFilter(blur_sigma, blur_threshold, backend) if bilateral else None
        )
        if symmetric_decision != "auto" and not isinstance(symmetric_decision, bool):
            raise InputError(f"{_FN}: symmetric_decision must be true, false or 'auto', got {symmetric_decision!r}")
        self.symmetric_decision: bool | Literal["auto"] = symmetric_decision
        self.decision_candidates = None if decision_candidates is None else check_positive_int(
            decision_candidates, "decision_candidates", _FN, minimum=1)
        self.volume_storage: VolumeStorage = check_choice(volume_storage, tuple(STORAGE_DTYPES), "volume_storage",
                                                          _FN)

    # ------------------------------------------------------------------ construction
    @classmethod
    def preset(cls, name: str, variant: PresetVariant = "ours", **overrides: Any) -> StereoPipeline:
        """The pipeline of a published configuration (the tuned MC-CNN parameters).

        Example:
            >>> pipe = StereoPipeline.preset("middlebury_accurate", variant="parity")
            >>> pipe.left_right is None, pipe.cbca_iterations_post
            (True, 16)

        Args:
            name: ``{kitti2012, kitti2015, middlebury}_{fast, accurate}`` (aliases ``k12``, ``k15``, ``mb``,
                ``acrt``).
            variant: ``"ours"`` or ``"parity"`` (see :func:`preset_parameters`).
            **overrides: constructor arguments replacing the preset's.

        Returns:
            A new pipeline.
        """
        params = preset_parameters(name, variant)
        unknown = set(overrides) - set(inspect.signature(cls.__init__).parameters) - {"self"}
        if unknown:
            raise InputError(f"StereoPipeline.preset: unknown override(s) {sorted(unknown)}")
        params.update(overrides)
        if not params.get("left_right_check", True):
            params["interpolate"] = False
        return cls(**params)

    @property
    def left_right_check(self) -> bool:
        """Whether the right volume is processed and the left-right check runs."""
        return self.left_right is not None

    @property
    def needs_right_volume(self) -> bool:
        """Whether :meth:`forward` uses ``cost_right``."""
        return self.left_right is not None

    # ------------------------------------------------------------------ chain
    def arms(self, image_left: Tensor, image_right: Tensor) -> tuple[Tensor, Tensor] | None:
        """Cross arms of both images for CBCA (``None`` when CBCA is off).

        Args:
            image_left: ``(B, C, H, W)`` normalised left image (channel 0 is used) or ``(B, H, W)``.
            image_right: same for the right image.
        """
        return self._arms(channel0(image_left, "image_left", _FN), channel0(image_right, "image_right", _FN))

    def _arms(self, left0: Tensor, right0: Tensor) -> tuple[Tensor, Tensor] | None:
        if self.cbca_iterations_pre == 0 and self.cbca_iterations_post == 0:
            return None
        return (cross_arms(left0.float(), self.cbca_arm_length, self.cbca_tau),
                cross_arms(right0.float(), self.cbca_arm_length, self.cbca_tau))

    def select(
        self,
        cost: Tensor,
        direction: int,
        image_left: Tensor,
        image_right: Tensor,
        arms: tuple[Tensor, Tensor] | None = None,
        *,
        timings: dict[str, float] | None = None,
        stage_callback: StageCallback | None = None,
    ) -> tuple[Tensor, Tensor, Tensor | None]:
        """Aggregate one volume (CBCA, SGM, CBCA) and select its disparity.

        Args:
            cost: ``(B, D, H, W)`` volume of the view given by ``direction``.
            direction: ``-1`` for the left volume, ``+1`` for the right one.
            image_left: ``(B, C, H, W)`` normalised left image (channel 0 is used) or ``(B, H, W)``.
            image_right: same for the right image.
            arms: the images' cross arms from :meth:`arms` (computed here when needed and not given).
            timings: optional dict receiving seconds per stage.
            stage_callback: optional progress callback.

        Returns:
            ``(post_cost, disp, confidence)``: the aggregated volume, the ``(B, 1, H, W)`` disparity and the
            selector's confidence (or ``None``).
        """
        fn = f"{_FN}.select"
        check_direction(direction, fn)
        left0 = channel0(image_left, "image_left", fn).to(cost.device, torch.float32)
        right0 = channel0(image_right, "image_right", fn).to(cost.device, torch.float32)
        clock = StageClock(cost.device, stage_callback, timings if timings is not None else {})
        return self._select(cost, direction, left0, right0, arms, clock)

    def _select(self, cost: Tensor, direction: int, left0: Tensor, right0: Tensor,
                arms: tuple[Tensor, Tensor] | None, clock: StageClock) -> tuple[Tensor, Tensor, Tensor | None]:
        if arms is None:
            arms = self._arms(left0, right0)
        if self.cbca_iterations_pre > 0:
            clock.begin("cbca_pre")
            cost = self._aggregate(cost, arms, self.cbca_iterations_pre, direction)
            clock.end()
        if self.sgm is not None and self.sgm.iterations > 0:
            clock.begin("sgm")
            cost = self.sgm(cost, left0, right0, direction)
            clock.end()
        if self.cbca_iterations_post > 0:
            clock.begin("cbca_post")
            cost = self._aggregate(cost, arms, self.cbca_iterations_post, direction)
            clock.end()
        clock.begin("selection")
        if direction > 0 and type(self.selector) is not WinnerTakesAll:
            mode = right_mode(self.right_selector, self.clause_thresholds() is not None)
            disp, conf = select_right(self.selector, cost, mode)
        else:
            disp, conf = self.selector(cost)
        clock.end()
        return cost, disp, conf

    def clause_thresholds(self) -> tuple[float, float] | None:
        """τ2 / τ3 of the confidence clause (``confidence_refinement``), or ``None`` where it is off."""
        if self.left_right is None:
            return None
        return refinement_thresholds(self.selector, self.confidence_refinement, self.left_right.tau_confidence,
                                     self.left_right.tau_margin)

    def refine(
        self,
        disp: Tensor,
        cost_left: Tensor,
        max_disp: int,
        disp_right: Tensor | None = None,
        confidence: Tensor | None = None,
        confidence_right: Tensor | None = None,
        *,
        timings: dict[str, float] | None = None,
        stage_callback: StageCallback | None = None,
    ) -> tuple[Tensor, Tensor | None]:
        """The steps after selection: left-right check, interpolation, sub-pixel (and offset), median, bilateral.

        Args:
            disp: ``(B, 1, H, W)`` left disparity from :meth:`select`.
            cost_left: the left post-aggregation volume (for the sub-pixel step).
            max_disp: ``D``.
            disp_right: the right view's disparity (required when ``left_right_check``).
            confidence: the selector's left confidence, or ``None``.
            confidence_right: its right confidence, or ``None`` (the confidence clause needs both, and
                ``confidence_refinement`` not ``"off"``).
            timings: optional dict receiving seconds per stage.
            stage_callback: optional progress callback.

        Returns:
            ``(disp, labels)``; ``labels`` is ``None`` without the left-right check.
        """
        clock = StageClock(disp.device, stage_callback, timings if timings is not None else {})
        labels = None
        if self.left_right is not None:
            if disp_right is None:
                raise ValueError("StereoPipeline.refine: disp_right is required when left_right_check=True")
            clock.begin("left_right")
            taus = self.clause_thresholds()
            if taus is None or confidence is None or confidence_right is None:
                labels = self.left_right(disp, disp_right, max_disp)
            else:
                labels = self.left_right(disp, disp_right, max_disp, confidence, confidence_right,
                                         tau_confidence=taus[0], tau_margin=taus[1])
            clock.end()
            if self.interpolate:
                clock.begin("interpolation")
                disp = interpolation(disp, labels, self.interpolate, self.backend)
                clock.end()
        if self.subpixel:
            clock.begin("subpixel")
            disp = subpixel_refinement(disp, cost_left)
            clock.end()
        if self.disparity_offset != 0.0:
            disp = (disp - self.disparity_offset).clamp_min(0.0)
        if self.median is not None:
            clock.begin("median")
            disp = self.median(disp)
            clock.end()
        if self.bilateral is not None:
            clock.begin("bilateral")
            disp = self.bilateral(disp)
            clock.end()
        return disp, labels

    def _aggregate(self, cost: Tensor, arms: tuple[Tensor, Tensor] | None, iterations: int, direction: int) -> Tensor:
        assert arms is not None
        return cross_based_aggregation(cost, arms[0], arms[1], direction, iterations, self.swap_right_roles,
                                       self.backend)

    def _chain(
        self,
        volumes: list[Tensor | None],
        image_left: Tensor,
        image_right: Tensor,
        max_disp: int,
        timings: dict[str, float],
        stage_callback: StageCallback | None,
    ) -> dict[str, Any]:
        """Run the chain; ``volumes = [cost_left, cost_right]`` is emptied so each raw volume is freed early."""
        cost_left, cost_right = volumes
        volumes.clear()
        cost_left, cost_right, left0, right0 = check_chain_inputs(cost_left, cost_right, image_left, image_right,
                                                                  max_disp, self.needs_right_volume)
        arms = self._arms(left0, right0)
        clock = StageClock(cost_left.device, stage_callback, timings)
        disp_right = conf_right = None
        if cost_right is not None:
            # The right view first, so that only its disparity map outlives its volumes.
            _, disp_right, conf_right = self._select(cost_right, 1, left0, right0, arms, clock)
            cost_right = None
        post_left, disp, conf = self._select(cost_left, -1, left0, right0, arms, clock)
        del cost_left
        disp, labels = self.refine(disp, post_left, max_disp, disp_right, conf, conf_right, timings=timings,
                                   stage_callback=stage_callback)
        return {"disp": disp, "confidence": conf, "labels": labels, "cost_left": post_left, "disp_right": disp_right}

    def forward(
        self,
        cost_left: Tensor,
        cost_right: Tensor | None,
        image_left: Tensor,
        image_right: Tensor,
        max_disp: int,
        *,
        timings: dict[str, float] | None = None,
        stage_callback: StageCallback | None = None,
    ) -> dict[str, Any]:
        """Post-process a pair of cost volumes.

        Args:
            cost_left: ``(B, D, H, W)`` left-reference volume ``C_L[d, y, x] = cost(L(x), R(x - d))``.
            cost_right: ``(B, D, H, W)`` right-reference volume, or ``None`` when ``left_right_check`` is off.
            image_left: ``(B, C, H, W)`` normalised left image (channel 0 is used) or ``(B, H, W)``.
            image_right: same for the right image.
            max_disp: ``D``.
            timings: optional dict that receives the seconds of every stage (summed over both views).
            stage_callback: optional ``callback(stage, seconds | None)`` (see :data:`StageCallback`).

        Returns:
            ``disp`` ``(B, 1, H, W)`` float32; ``confidence`` ``(B, 1, H, W)`` or ``None`` (the selector's left
            confidence); ``labels`` ``(B, H, W)`` int8 or ``None`` (0 correct, 1 mismatch, 2 occlusion);
            ``cost_left`` the left volume after CBCA/SGM (the one the sub-pixel step used); ``disp_right`` the
            right view's selected disparity or ``None``.

        Raises:
            ValueError: on inconsistent shapes, a missing right volume or a bad ``max_disp``.
        """
        return self._chain([cost_left, cost_right], image_left, image_right, max_disp,
                           timings if timings is not None else {}, stage_callback)

    def uses_one_volume(self, network: MatchingNetwork) -> bool:
        """Whether :meth:`run_network` reads both views from one raw left volume (:func:`takes_one_volume`)."""
        return takes_one_volume(self, network)

    def symmetric_for(self, network: MatchingNetwork) -> bool:
        """Whether :meth:`run_network` scores ``network``'s decision head in both input orders."""
        return network.one_sided_decision if self.symmetric_decision == "auto" else self.symmetric_decision

    # ------------------------------------------------------------------ end to end
    def memory_estimate(self, network: MatchingNetwork, height: int, width: int, max_disp: int, batch: int = 1,
                        dtype: torch.dtype | None = None) -> int:
        """:func:`~stereo_lightning.postprocess.memory.estimate_pipeline_memory` for this pipeline and ``network``."""
        one = self.uses_one_volume(network)
        return network_memory_estimate(network, height, width, max_disp, batch=batch, dtype=dtype,
                                       left_right_check=self.needs_right_volume,
                                       one_volume=self.volume_storage if one else None)

    def run_network(
        self,
        network: MatchingNetwork,
        left: Tensor,
        right: Tensor,
        max_disp: int,
        *,
        chunk: int | None = None,
        dtype: torch.dtype | None = None,
        memory_budget: int | Literal["auto"] | None = None,
        stage_callback: StageCallback | None = None,
    ) -> dict[str, Any]:
        """Images in, disparity out: convert, normalise, compute both volumes and run the chain.

        Images are converted to the network's channel count (BT.601 gray or repeated gray), moved to the network's
        device and normalised image by image (``(x - mean) / std``, the MC-CNN preprocessing,
        :func:`~stereo_lightning.postprocess.runner.network_input`).

        Args:
            network: a matching-cost network (:class:`~stereo_lightning.models.matching.base.MatchingNetwork`).
            left: ``(B, C, H, W)`` (or ``(C, H, W)``) left image in ``[0, 1]``.
            right: the right image, same shape.
            max_disp: ``D``, exclusive disparity bound.
            chunk: disparities per decision-network step (accurate networks); ``None`` lets the network choose.
            dtype: the network's compute dtype (e.g. ``torch.bfloat16``); the volumes are float32.
            memory_budget: bytes the pair may use; ``"auto"`` takes the free memory of the network's device
                (:func:`~stereo_lightning.postprocess.memory.available_memory`); ``None`` skips the check.
            stage_callback: optional progress callback (see :data:`~stereo_lightning.postprocess.timing.StageCallback`).

        Returns:
            The dict of :meth:`forward` plus ``timings``: seconds per stage (``cost_volume`` first, see
            :data:`~stereo_lightning.postprocess.timing.STAGES`) and ``total``.

        Raises:
            MemoryBudgetError: before any volume is allocated, when :meth:`memory_estimate` exceeds the budget.
            ValueError: on mismatched images or a bad ``max_disp``.
        """
        fn = f"{_FN}.run_network"
        if left.dim() == 3:
            left, right = left.unsqueeze(0), right.unsqueeze(0)
        if left.dim() != 4 or right.shape != left.shape:
            raise ValueError(f"{fn}: left and right must be (B, C, H, W) images of the same shape, got "
                             f"{tuple(left.shape)} and {tuple(right.shape)}")
        check_max_disp(max_disp, fn)
        device = next(network.parameters()).device
        batch, _, height, width = left.shape
        if memory_budget is not None:
            budget = available_memory(device) if memory_budget == "auto" else int(memory_budget)
            need = self.memory_estimate(network, height, width, max_disp, batch, dtype)
            check_memory_budget(need, budget, height=height, width=width, max_disp=max_disp, batch=batch,
                                both_views=self.needs_right_volume, device=device)
        timings: dict[str, float] = {}
        clock = StageClock(device, stage_callback, timings)
        start = time.perf_counter()
        clock.begin("cost_volume")
        images = [network_input(network, image) for image in (left, right)]
        if self.uses_one_volume(network):
            raw = [network.left_cost_volume(images[0], images[1], max_disp, dtype=dtype,
                                            storage=STORAGE_DTYPES[self.volume_storage])]
            clock.end()
            with torch.inference_mode():
                out = chain_one_volume(self, raw, network.border_width, images[0], images[1], max_disp, timings,
                                       stage_callback)
        else:
            volumes: list[Tensor | None] = list(network.cost_volume(images[0], images[1], max_disp, chunk=chunk,
                                                                    dtype=dtype, symmetric=self.symmetric_for(network),
                                                                    candidates=self.decision_candidates))
            clock.end()
            with torch.inference_mode():
                out = self._chain(volumes, images[0], images[1], max_disp, timings, stage_callback)
        if device.type == "cuda":
            torch.cuda.synchronize()
        timings["total"] = time.perf_counter() - start
        out["timings"] = timings
        return out

    def extra_repr(self) -> str:
        """CBCA settings (the other steps print as submodules)."""
        return (f"cbca_arm_length={self.cbca_arm_length}, cbca_tau={self.cbca_tau}, "
                f"cbca_iterations=({self.cbca_iterations_pre}, {self.cbca_iterations_post}), "
                f"interpolate={self.interpolate}, subpixel={self.subpixel}, disparity_offset={self.disparity_offset}, "
                f"swap_right_roles={self.swap_right_roles}, symmetric_decision={self.symmetric_decision!r}, "
                f"decision_candidates={self.decision_candidates}, backend={self.backend!r}, "
                f"volume_storage={self.volume_storage!r}, right_selector={self.right_selector!r}, "
                f"confidence_refinement={self.confidence_refinement!r}")
