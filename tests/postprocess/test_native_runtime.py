"""The native kernels run on torch's own OpenMP runtime: one thread pool in the process, not two."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

from stereo_lightning.postprocess import native
from stereo_lightning.postprocess.disparity import gated_gaussian_filter
from tests.postprocess.helpers import NATIVE

_RUNTIME = re.compile(r"/(libgomp[^/]*\.so[^/]*|libiomp5[^/]*\.so[^/]*|libomp[^/]*\.so[^/]*)$")


@NATIVE
@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs /proc/self/maps (Linux)")
def test_one_openmp_runtime_is_loaded_after_the_native_kernels_ran() -> None:
    torch.ones(1000).sum()  # torch's runtime is loaded with torch itself
    gated_gaussian_filter(torch.rand(1, 1, 8, 9), 1.0, 2.0, backend="native")
    assert native.available()
    runtimes = set()
    for line in Path("/proc/self/maps").read_text().splitlines():
        parts = line.split(maxsplit=5)
        if len(parts) == 6 and _RUNTIME.search(parts[5]):
            runtimes.add(parts[5])
    assert len(runtimes) == 1, f"several OpenMP runtimes (two thread pools) in the process: {sorted(runtimes)}"
