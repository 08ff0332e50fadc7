"""Classical post-processing of matching-cost volumes: CBCA, SGM, disparity selection and refinement, the pipeline.

Functional kernels (``cross_based_aggregation``, ``semi_global_matching``, ``left_right_labels``, ...) sit next to
thin modules (``CrossBasedAggregation``, ``SemiGlobalMatching``, ``LeftRightCheck``, ...);
:class:`StereoPipeline` chains them in the order of the MC-CNN / λ-ResMatch code.
"""

from stereo_lightning.postprocess import cbca, cost_volume, disparity, gdn, memory, pipeline, presets, sgm, timing
from stereo_lightning.postprocess.cbca import *
from stereo_lightning.postprocess.cost_volume import *
from stereo_lightning.postprocess.disparity import *
from stereo_lightning.postprocess.gdn import *
from stereo_lightning.postprocess.memory import *
from stereo_lightning.postprocess.pipeline import *
from stereo_lightning.postprocess.presets import *
from stereo_lightning.postprocess.sgm import *
from stereo_lightning.postprocess.timing import *

__all__: list[str] = []
__all__ += cbca.__all__
__all__ += cost_volume.__all__
__all__ += disparity.__all__
__all__ += gdn.__all__
__all__ += memory.__all__
__all__ += pipeline.__all__
__all__ += presets.__all__
__all__ += sgm.__all__
__all__ += timing.__all__
