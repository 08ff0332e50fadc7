"""Networks: matching-cost networks (MC-CNN, λ-ResMatch), the Global Disparity Network, pretrained weights.

The package re-exports :mod:`~stereo_lightning.models.matching`, :mod:`~stereo_lightning.models.gdn`,
:mod:`~stereo_lightning.models.gdn3d` and :mod:`~stereo_lightning.models.pretrained`.
"""

from stereo_lightning.models import gdn, gdn3d, matching, pretrained
from stereo_lightning.models.gdn import *
from stereo_lightning.models.gdn3d import *
from stereo_lightning.models.matching import *
from stereo_lightning.models.pretrained import *

__all__ = [*matching.__all__, *gdn.__all__, *gdn3d.__all__, *pretrained.__all__]
