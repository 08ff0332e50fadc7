"""Networks: matching-cost networks (MC-CNN, λ-ResMatch), their building blocks and pretrained weights.

The package re-exports :mod:`~stereo_lightning.models.matching` and :mod:`~stereo_lightning.models.pretrained`.
"""

from stereo_lightning.models import matching, pretrained
from stereo_lightning.models.matching import *
from stereo_lightning.models.pretrained import *

__all__ = [*matching.__all__, *pretrained.__all__]
