"""The native kernels run on torch's own OpenMP runtime: one thread pool in the process, not two."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch

from stereo_lightning.errors import InputError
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


_KERNELS = """
import torch
from stereo_lightning.models.cost_volume import dot_product_left_volume
from stereo_lightning.postprocess import native
from stereo_lightning.postprocess.sgm import semi_global_matching

def kernels():
    g = torch.Generator().manual_seed(5)
    fl, fr = torch.randn(1, 24, 6, 45, generator=g), torch.randn(1, 24, 6, 45, generator=g)
    vol = dot_product_left_volume(fl, fr, 19, storage=torch.float32, invalid_value=1.0, backend="native")
    img_l, img_r = torch.rand(1, 6, 45, generator=g), torch.rand(1, 6, 45, generator=g)
    agg = semi_global_matching(vol, img_l, img_r, -1, 1.3, 18.0, 4.5, 9.0, 2.0, 0.13, backend="native")
    return {"vol": vol, "agg": agg, "flags": native.build_flags()}
"""


@NATIVE
@pytest.mark.skipif(not ({"avx2", "fma", "f16c"} <= set(Path("/proc/cpuinfo").read_text().split())
                         if Path("/proc/cpuinfo").exists() else False),
                    reason="needs an x86 CPU with AVX2, FMA and F16C (/proc/cpuinfo)")
def test_kernels_built_for_another_target_give_the_native_build_s_values(tmp_path: Path) -> None:
    """``STEREO_LIGHTNING_NATIVE_MARCH=x86-64-v3`` builds the AVX2 code paths, cached apart from ``native``."""
    env = {**os.environ, "STEREO_LIGHTNING_NATIVE_MARCH": "x86-64-v3", "STEREO_LIGHTNING_CACHE": str(tmp_path),
           "OMP_NUM_THREADS": "1"}
    out = tmp_path / "avx2.pt"
    script = _KERNELS + "\nimport sys\ntorch.save(kernels(), sys.argv[1])\n"
    subprocess.run([sys.executable, "-c", script, str(out)], env=env, check=True, timeout=600)
    other = torch.load(out)
    assert "-march=x86-64-v3" in other["flags"]
    assert len(list(tmp_path.glob("libstereo_lightning_*.so"))) == 1
    namespace: dict[str, Any] = {}
    exec(_KERNELS, namespace)  # the same code in this process, on the default (-march=native) build
    here = namespace["kernels"]()
    torch.testing.assert_close(other["vol"], here["vol"], rtol=0, atol=1e-5)
    torch.testing.assert_close(other["agg"], here["agg"], rtol=1e-6, atol=1e-5)


def test_a_target_that_is_not_a_name_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("STEREO_LIGHTNING_NATIVE_MARCH", "native -O0; rm")
    with pytest.raises(InputError, match="STEREO_LIGHTNING_NATIVE_MARCH"):
        native.build_flags()
    monkeypatch.setenv("STEREO_LIGHTNING_NATIVE_MARCH", "x86-64-v3")
    assert "-march=x86-64-v3" in native.build_flags()
    monkeypatch.delenv("STEREO_LIGHTNING_NATIVE_MARCH")
    assert "-march=native" in native.build_flags()
