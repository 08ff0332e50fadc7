"""Matching-cost networks: MC-CNN baselines and λ-ResMatch (the ``__all__`` of each module)."""

from stereo_lightning.models.matching import base, mccnn, resmatch
from stereo_lightning.models.matching.base import *
from stereo_lightning.models.matching.mccnn import *
from stereo_lightning.models.matching.resmatch import *

__all__ = [*base.__all__, *mccnn.__all__, *resmatch.__all__]
