"""Networks: matching-cost networks (MC-CNN, λ-ResMatch), the Global Disparity Network, pretrained weights.

The package re-exports :mod:`~stereo_lightning.models.matching`, :mod:`~stereo_lightning.models.gdn` and
:mod:`~stereo_lightning.models.pretrained`.
"""

from stereo_lightning.models import gdn, matching, pretrained
from stereo_lightning.models.gdn import *
from stereo_lightning.models.matching import *
from stereo_lightning.models.pretrained import *

__all__ = [*matching.__all__, *gdn.__all__, *pretrained.__all__]
