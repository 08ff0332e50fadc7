"""The ``stereo-lightning`` console script and ``python -m stereo_lightning``: the process settings, then the CLI.

Runs before torch is imported (the package root does not import it), because the OpenMP runtime reads its settings
once, when torch loads it. For the inference commands (``predict``, ``test``, ``evaluate``: the matching network
and the post-processing chain over whole images) it sets ``OMP_WAIT_POLICY=PASSIVE`` unless the variable is set:
threads that wait at the end of a parallel region sleep instead of spinning, so a process sharing the cores with
other work does not burn its time slices spinning. On 2 cores with one competing busy process the fast KITTI pair
took 3.08 s instead of 3.41 to 3.73 s (1.59x its quiet time instead of 1.6x to 1.95x), and the same 1.9 to 2.2 s
quiet (``docs/benchmarks.md``). Training and the other tools keep the runtime's default (not measured with it).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from typing import Any

__all__ = ["INFERENCE_COMMANDS", "main", "process_settings"]

#: Commands that run the whole-image chain and get ``OMP_WAIT_POLICY=PASSIVE``.
INFERENCE_COMMANDS = ("predict", "test", "evaluate")


def process_settings(argv: Sequence[str]) -> dict[str, str]:
    """The environment defaults for the command of ``argv`` (arguments without the program name)."""
    command = next((token for token in argv if not token.startswith("-")), None)
    return {"OMP_WAIT_POLICY": "PASSIVE"} if command in INFERENCE_COMMANDS else {}


def main() -> Any:
    """Apply :func:`process_settings` (where the variables are unset), then run :func:`stereo_lightning.cli.main`."""
    if "torch" not in sys.modules:
        for key, value in process_settings(sys.argv[1:]).items():
            os.environ.setdefault(key, value)
    from stereo_lightning.cli import main as cli_main

    return cli_main()
