"""Evaluation metrics: masked disparity errors and confidence evaluation (functional core + torchmetrics classes).

The package re-exports the public names (``__all__``) of :mod:`~stereo_lightning.metrics.functional`,
:mod:`~stereo_lightning.metrics.disparity` and :mod:`~stereo_lightning.metrics.confidence`.
"""

from stereo_lightning.metrics import calibration, confidence, disparity, functional
from stereo_lightning.metrics.calibration import *
from stereo_lightning.metrics.confidence import *
from stereo_lightning.metrics.disparity import *
from stereo_lightning.metrics.functional import *

__all__ = [*functional.__all__, *disparity.__all__, *confidence.__all__, *calibration.__all__]
