"""Classical post-processing of matching-cost volumes: CBCA, SGM, disparity selection and refinement, the pipeline.

Functional kernels (``cross_based_aggregation``, ``semi_global_matching``, ``left_right_labels``, ...) sit next to
thin modules (``CrossBasedAggregation``, ``SemiGlobalMatching``, ``LeftRightCheck``, ...);
:class:`StereoPipeline` chains them in the order of the MC-CNN / λ-ResMatch code.
"""

from stereo_lightning.postprocess.cbca import CrossBasedAggregation, cross_arms, cross_based_aggregation
from stereo_lightning.postprocess.cost_volume import (
    decision_cost_volume,
    dot_product_cost_volume,
    fill_invalid,
    fix_border,
)
from stereo_lightning.postprocess.disparity import (
    CORRECT,
    MISMATCH,
    MISMATCH_DIRECTIONS,
    OCCLUSION,
    DisparitySelector,
    GatedGaussianFilter,
    LeftRightCheck,
    MedianFilter,
    OutlierInterpolation,
    SubpixelRefinement,
    WinnerTakesAll,
    gated_gaussian_filter,
    interpolate_mismatches,
    interpolate_occlusions,
    left_right_labels,
    median_filter,
    subpixel_refinement,
    winner_takes_all,
)
from stereo_lightning.postprocess.gdn import GDNSelector
from stereo_lightning.postprocess.memory import MemoryBudgetError, available_memory, estimate_pipeline_memory
from stereo_lightning.postprocess.pipeline import StereoPipeline
from stereo_lightning.postprocess.presets import PRESET_NAMES, PRESETS, preset_parameters
from stereo_lightning.postprocess.sgm import SemiGlobalMatching, semi_global_matching
from stereo_lightning.postprocess.timing import STAGES, StageCallback, StageClock

__all__ = [
    "CORRECT",
    "MISMATCH",
    "MISMATCH_DIRECTIONS",
    "OCCLUSION",
    "PRESETS",
    "PRESET_NAMES",
    "STAGES",
    "CrossBasedAggregation",
    "DisparitySelector",
    "GDNSelector",
    "GatedGaussianFilter",
    "LeftRightCheck",
    "MedianFilter",
    "MemoryBudgetError",
    "OutlierInterpolation",
    "SemiGlobalMatching",
    "StageCallback",
    "StageClock",
    "StereoPipeline",
    "SubpixelRefinement",
    "WinnerTakesAll",
    "available_memory",
    "cross_arms",
    "cross_based_aggregation",
    "decision_cost_volume",
    "dot_product_cost_volume",
    "estimate_pipeline_memory",
    "fill_invalid",
    "fix_border",
    "gated_gaussian_filter",
    "interpolate_mismatches",
    "interpolate_occlusions",
    "left_right_labels",
    "median_filter",
    "preset_parameters",
    "semi_global_matching",
    "subpixel_refinement",
    "winner_takes_all",
]
