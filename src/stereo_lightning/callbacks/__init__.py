"""Lightning callbacks."""

from stereo_lightning.callbacks.confidence import LogConfidence
from stereo_lightning.callbacks.disparity_images import LogDisparityImages
from stereo_lightning.callbacks.last_checkpoint import LastCheckpoint
from stereo_lightning.callbacks.progress import BudgetProgressBar
from stereo_lightning.callbacks.refinement_calibration import RefinementCalibration
from stereo_lightning.callbacks.start_checkpoint import StartCheckpoint
from stereo_lightning.callbacks.stop_on_signal import StopOnSignal
from stereo_lightning.callbacks.writer import DisparityWriter

__all__ = ["BudgetProgressBar", "DisparityWriter", "LastCheckpoint", "LogConfidence", "LogDisparityImages",
           "RefinementCalibration", "StartCheckpoint", "StopOnSignal"]
