"""The package root: light to import, and the huge-page hint it gives torch when it comes first."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

_PROBE = """
import os, sys
import stereo_lightning
print("torch" in sys.modules, os.environ.get("THP_MEM_ALLOC_ENABLE"))
import torch
big = torch.empty(48 << 20)  # 192 MiB
big.fill_(1.0)
kb = [int(line.split()[1]) for line in open("/proc/self/smaps_rollup") if line.startswith("AnonHugePages")]
print(kb[0] if kb else -1)
"""


def _probe(**env: str) -> list[str]:
    clean = {k: v for k, v in os.environ.items() if k != "THP_MEM_ALLOC_ENABLE"}
    out = subprocess.run([sys.executable, "-c", _PROBE], env={**clean, **env}, capture_output=True, text=True,
                         check=True, timeout=300)
    return out.stdout.split()


def _thp_mode() -> str:
    path = Path("/sys/kernel/mm/transparent_hugepage/enabled")
    text = path.read_text() if path.exists() else ""
    return text[text.find("[") + 1 : text.find("]")] if "[" in text else ""


@pytest.mark.skipif(not Path("/proc/self/smaps_rollup").exists(), reason="needs /proc/self/smaps_rollup (Linux)")
def test_importing_the_package_first_enables_huge_pages_for_torch_s_large_tensors() -> None:
    light, value, huge_kb = _probe()
    assert (light, value) == ("False", "1")  # torch not imported by the package root; the variable set for it
    if _thp_mode() in ("madvise", "always"):
        assert int(huge_kb) >= 64 << 10  # most of the 192 MiB tensor is on 2 MiB pages
    _, value, huge_kb = _probe(THP_MEM_ALLOC_ENABLE="0")
    assert value == "0"  # an explicit choice is kept
    if _thp_mode() == "madvise":
        assert int(huge_kb) < 64 << 10
