"""Full-image matching-cost volumes: see :mod:`stereo_lightning.models.cost_volume`.

The builders sit next to the networks that call them (``MatchingNetwork.cost_volume``), so that the networks do not
import the post-processing; this module keeps the old import path.
"""

from stereo_lightning.models import cost_volume as _builders
from stereo_lightning.models import decision_volume as _decision
from stereo_lightning.models.cost_volume import *  # noqa: F403 (the old import path re-exports the builders)
from stereo_lightning.models.cost_volume import CPU_STEP_BYTES as CPU_STEP_BYTES
from stereo_lightning.models.cost_volume import DEVICE_STEP_BYTES as DEVICE_STEP_BYTES
from stereo_lightning.models.decision_volume import *  # noqa: F403

__all__: list[str] = []
__all__ += _builders.__all__ + _decision.__all__
