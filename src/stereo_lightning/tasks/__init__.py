"""LightningModules (tasks) and their shared base."""

from stereo_lightning.tasks.base import StereoTask
from stereo_lightning.tasks.cost_patches import CostVolumeExportTask
from stereo_lightning.tasks.gdn import GDNTask
from stereo_lightning.tasks.matching_cost import MatchingCostTask
from stereo_lightning.tasks.pipeline import PipelineTask

__all__ = ["CostVolumeExportTask", "GDNTask", "MatchingCostTask", "PipelineTask", "StereoTask"]
