"""stereo-lightning: learned stereo matching on PyTorch Lightning.

``stereo_lightning.StereoMatcher`` (:mod:`stereo_lightning.api`) is imported on first use, so that ``import
stereo_lightning`` stays light.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

__all__ = ["StereoMatcher", "StereoResult", "__version__"]


def __getattr__(name: str) -> Any:
    if name in ("StereoMatcher", "StereoResult"):
        from stereo_lightning import api

        return getattr(api, name)
    raise AttributeError(f"module 'stereo_lightning' has no attribute {name!r}")
