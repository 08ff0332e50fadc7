"""stereo-lightning: learned stereo matching on PyTorch Lightning.

``stereo_lightning.StereoMatcher`` (:mod:`stereo_lightning.api`) is imported on first use, so that ``import
stereo_lightning`` stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

__all__ = ["StereoMatcher", "StereoResult", "__version__"]


def __getattr__(name: str) -> Any:
    if name in ("StereoMatcher", "StereoResult"):
        # by name: the package root is imported by every layer (``__version__``) and must not depend on the API
        return getattr(importlib.import_module("stereo_lightning.api"), name)
    raise AttributeError(f"module 'stereo_lightning' has no attribute {name!r}")
