"""Full-image matching-cost volumes: see :mod:`stereo_lightning.models.cost_volume`.

The builders sit next to the networks that call them (``MatchingNetwork.cost_volume``), so that the networks do not
import the post-processing; this module keeps the old import path.
"""

from __future__ import annotations

from stereo_lightning.models.cost_volume import CPU_STEP_BYTES as CPU_STEP_BYTES
from stereo_lightning.models.cost_volume import DEVICE_STEP_BYTES as DEVICE_STEP_BYTES
from stereo_lightning.models.cost_volume import (
    decision_cost_volume,
    decision_step_plan,
    dot_product_cost_volume,
    dot_product_left_volume,
    fill_invalid,
    fix_border,
)

__all__ = [
    "decision_cost_volume",
    "decision_step_plan",
    "dot_product_cost_volume",
    "dot_product_left_volume",
    "fill_invalid",
    "fix_border",
]
