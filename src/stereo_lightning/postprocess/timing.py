"""Per-stage wall-clock timing of the post-processing chain (CUDA-synchronised) and the stage progress callback."""

from __future__ import annotations

import time
from collections.abc import Callable

import torch

__all__ = ["STAGES", "StageCallback", "StageClock"]

#: ``callback(stage, seconds)``: called with ``seconds=None`` when a stage starts and with its duration when it ends.
StageCallback = Callable[[str, "float | None"], None]

#: Stage names, in chain order, as used in the timing dictionaries.
STAGES: tuple[str, ...] = (
    "cost_volume",
    "cbca_pre",
    "sgm",
    "cbca_post",
    "selection",
    "left_right",
    "interpolation",
    "subpixel",
    "median",
    "bilateral",
)


class StageClock:
    """Per-stage wall-clock timer; synchronises CUDA so that a stage's time is its own.

    Args:
        device: where the stages run (CUDA devices are synchronised at both ends of a stage).
        callback: optional progress callback (see :data:`StageCallback`).
        timings: dict receiving the seconds of every stage (summed when a stage runs twice).
    """

    def __init__(self, device: torch.device, callback: StageCallback | None, timings: dict[str, float]) -> None:
        self.sync = device.type == "cuda"
        self.callback = callback
        self.timings = timings
        self.stage = ""
        self.start = 0.0

    def begin(self, stage: str) -> None:
        """Start ``stage``."""
        if self.callback is not None:
            self.callback(stage, None)
        if self.sync:
            torch.cuda.synchronize()
        self.stage = stage
        self.start = time.perf_counter()

    def end(self) -> None:
        """End the running stage and record its seconds."""
        if self.sync:
            torch.cuda.synchronize()
        seconds = time.perf_counter() - self.start
        self.timings[self.stage] = self.timings.get(self.stage, 0.0) + seconds
        if self.callback is not None:
            self.callback(self.stage, seconds)
