"""Training losses: the ``__all__`` of :mod:`~stereo_lightning.losses.matching` and of :mod:`.gdn`."""

from stereo_lightning.losses import gdn, matching
from stereo_lightning.losses.gdn import *
from stereo_lightning.losses.matching import *

__all__ = [*matching.__all__, *gdn.__all__]
