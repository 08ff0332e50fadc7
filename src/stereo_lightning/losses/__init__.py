"""Training losses (the ``__all__`` of :mod:`~stereo_lightning.losses.matching`)."""

from stereo_lightning.losses import matching
from stereo_lightning.losses.matching import *

__all__ = [*matching.__all__]
