"""Networks: matching-cost networks (MC-CNN, λ-ResMatch) and their building blocks."""

from stereo_lightning.models.matching import (
    LambdaResMatch,
    MatchingNetwork,
    MCCNNAccurate,
    MCCNNFast,
    ResMatchAccurate,
    ResMatchFast,
    ResMatchHybrid,
)

__all__ = [
    "LambdaResMatch",
    "MCCNNAccurate",
    "MCCNNFast",
    "MatchingNetwork",
    "ResMatchAccurate",
    "ResMatchFast",
    "ResMatchHybrid",
]

from stereo_lightning.models.pretrained import (
    convert_mccnn_state_dict,
    load_mccnn_pretrained,
    mccnn_weights_path,
)

__all__ += ["convert_mccnn_state_dict", "load_mccnn_pretrained", "mccnn_weights_path"]
