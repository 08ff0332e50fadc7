"""stereo-lightning: learned stereo matching on PyTorch Lightning.

``stereo_lightning.StereoMatcher`` (:mod:`stereo_lightning.api`) is imported on first use, so that ``import
stereo_lightning`` stays light.

Imported before torch (the command line always is), the package sets ``THP_MEM_ALLOC_ENABLE=1`` unless it is set
already: torch then backs its large CPU tensors (the cost volumes, the towers' activations) with transparent huge
pages where the kernel allows them (``madvise`` mode), which saves most of the page faults of the fresh volumes of
every pair (the fast KITTI pair on 2 cores: 2.54 -> 2.10 s, ``docs/benchmarks.md``). torch reads the variable once,
at its first allocation, so it has no effect once torch is loaded; ``THP_MEM_ALLOC_ENABLE=0`` keeps torch's default.
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import Any

if "torch" not in sys.modules:
    os.environ.setdefault("THP_MEM_ALLOC_ENABLE", "1")

__version__ = "0.1.0"

__all__ = ["StereoMatcher", "StereoResult", "__version__"]


def __getattr__(name: str) -> Any:
    if name in ("StereoMatcher", "StereoResult"):
        # by name: the package root is imported by every layer (``__version__``) and must not depend on the API
        return getattr(importlib.import_module("stereo_lightning.api"), name)
    raise AttributeError(f"module 'stereo_lightning' has no attribute {name!r}")
