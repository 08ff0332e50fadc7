"""One-volume chain: the index map, the fused SGM + winner-takes-all kernel vs the plain-loop references."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from stereo_lightning.models import MCCNNFast
from stereo_lightning.models.cost_volume import (
    dot_product_cost_volume,
    dot_product_left_volume,
    fill_invalid,
    fix_border,
)
from stereo_lightning.postprocess.one_volume import select_view, view_volume
from stereo_lightning.postprocess.sgm import SemiGlobalMatching
from tests.postprocess.helpers import BACKENDS, NATIVE
from tests.postprocess.reference import sgm_reference, wta_reference

# pi1, pi2, q1, q2, alpha1, tau_so
PARAMS = (1.3, 4.5, 2.0, 3.0, 1.7, 0.3)
#: Relative rounding of one float16 store; a stored value is rounded at most three times (module docstring).
F16_BOUND = 3 * 2.0**-11


def raw_case(shape: tuple[int, int, int, int], seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    batch, _, height, width = shape
    g = torch.Generator().manual_seed(seed)
    raw = torch.rand(shape, generator=g) * 3
    fill_invalid(raw, None, 1.0)
    return raw, torch.rand(batch, height, width, generator=g), torch.rand(batch, height, width, generator=g)


def classic_views(raw: torch.Tensor, border: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The two volumes the network's ``cost_volume`` gives: C_R from the same scores, then ``fix_border``."""
    width = raw.shape[-1]
    right = torch.ones_like(raw)
    for d in range(min(raw.shape[1], width)):
        right[:, d, :, : width - d] = raw[:, d, :, d:]
    left = raw.clone()
    fix_border(left, right, border)
    return left, right


CASES = [((1, 5, 6, 7), 2), ((2, 6, 7, 9), 1), ((1, 8, 9, 11), 0), ((1, 12, 4, 5), 1), ((1, 40, 4, 60), 3)]


@pytest.mark.parametrize(("shape", "border"), CASES)
def test_view_volume_is_the_border_fixed_volume_of_each_view(shape: tuple[int, int, int, int], border: int) -> None:
    raw, _, _ = raw_case(shape, 3)
    left, right = classic_views(raw, border)
    assert torch.equal(view_volume(raw, -1, border), left)
    assert torch.equal(view_volume(raw, 1, border), right)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("shape", "border"), CASES)
@pytest.mark.parametrize("direction", [-1, 1])
def test_float32_views_match_reference(shape: tuple[int, int, int, int], border: int, direction: int,
                                       backend: str) -> None:
    raw, left, right = raw_case(shape, sum(shape) + direction)
    vol = classic_views(raw, border)[0 if direction < 0 else 1]
    expected = sgm_reference(vol.numpy(), left.numpy(), right.numpy(), direction, *PARAMS)
    disp, post = select_view(raw, None, left, right, direction, SemiGlobalMatching(*PARAMS), border,
                             write_back=True, backend=backend)
    assert post is not None
    np.testing.assert_allclose(post.numpy(), expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(disp.numpy(), wta_reference(expected))
    disp_only, none = select_view(raw, None, left, right, direction, SemiGlobalMatching(*PARAMS), border,
                                  backend=backend)
    assert none is None and torch.equal(disp_only, disp)


@NATIVE
@pytest.mark.parametrize("direction", [-1, 1])
def test_native_winner_is_the_first_minimum_on_ties(direction: int) -> None:
    """Integer costs and penalties: the aggregated values tie often, and the winner is the first minimum."""
    g = torch.Generator().manual_seed(7 + direction)
    raw = torch.randint(0, 3, (1, 37, 5, 90), generator=g).float()
    fill_invalid(raw, None, 2.0)
    left, right = (torch.randint(0, 2, (1, 5, 90), generator=g).float() for _ in range(2))
    params = (1.0, 2.0, 1.0, 1.0, 1.0, 0.5)  # P1 = 1, P2 = 2 whatever the gradients
    vol = classic_views(raw, 1)[0 if direction < 0 else 1]
    expected = sgm_reference(vol.numpy(), left.numpy(), right.numpy(), direction, *params)
    ties = (expected == expected.min(axis=1, keepdims=True)).sum(axis=1)
    assert (ties > 1).mean() > 0.05  # the case is one of ties
    disp, _ = select_view(raw, None, left, right, direction, SemiGlobalMatching(*params), 1, backend="native")
    np.testing.assert_array_equal(disp.numpy(), wta_reference(expected))


@NATIVE
@pytest.mark.parametrize("threads", [1, 2, 3])
@pytest.mark.parametrize("direction", [-1, 1])
def test_native_tiles_of_a_wide_volume_match_reference(threads: int, direction: int) -> None:
    """1100 columns: five vertical tasks of 224 columns at one thread, six of 192 at two and three (last narrower)."""
    raw, left, right = raw_case((1, 9, 4, 1100), 40 + threads + direction)
    vol = classic_views(raw, 2)[0 if direction < 0 else 1]
    expected = sgm_reference(vol.numpy(), left.numpy(), right.numpy(), direction, *PARAMS)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        disp, post = select_view(raw, None, left, right, direction, SemiGlobalMatching(*PARAMS), 2,
                                 write_back=True, backend="native")
    finally:
        torch.set_num_threads(before)
    assert post is not None
    np.testing.assert_allclose(post.numpy(), expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(disp.numpy(), wta_reference(expected))


@NATIVE
@pytest.mark.parametrize(("shape", "border"), CASES)
@pytest.mark.parametrize("direction", [-1, 1])
def test_float16_storage_within_the_rounding_bound(shape: tuple[int, int, int, int], border: int,
                                                   direction: int) -> None:
    raw, left, right = raw_case(shape, sum(shape) - direction)
    raw16 = raw.half()
    vol = view_volume(raw16, direction, border).numpy()  # the float16-rounded input, exactly
    expected = sgm_reference(vol, left.numpy(), right.numpy(), direction, *PARAMS)
    shifted = expected - expected.min(axis=1, keepdims=True)  # the stored volume is shifted by its minimum
    work = torch.empty_like(raw16)
    disp, post = select_view(raw16, work, left, right, direction, SemiGlobalMatching(*PARAMS), border,
                             write_back=True, backend="native")
    assert post is work and post.dtype == torch.float16
    bound = F16_BOUND * shifted.max(axis=1, keepdims=True)
    assert (np.abs(post.float().numpy() - shifted) <= bound).all()
    # The winner is a minimum up to the same bound (it may differ on near-ties only).
    chosen = np.take_along_axis(shifted, disp.numpy().astype(np.int64), axis=1)
    assert (chosen <= 2 * bound).all()
    assert (disp.numpy() == wta_reference(expected)).mean() > 0.98


def test_select_view_errors() -> None:
    raw, left, right = raw_case((1, 4, 5, 6), 0)
    sgm = SemiGlobalMatching(*PARAMS)
    with pytest.raises(ValueError, match="border must be an int"):
        select_view(raw, None, left, right, -1, sgm, 6)
    with pytest.raises(ValueError, match="float32 or float16"):
        select_view(raw.double(), None, left, right, -1, sgm, 1)
    with pytest.raises(ValueError, match="one SGM iteration"):
        select_view(raw, None, left, right, -1, SemiGlobalMatching(*PARAMS, iterations=2), 1)
    with pytest.raises(ValueError, match="direction"):
        select_view(raw, None, left, right, 0, sgm, 1)


@pytest.mark.parametrize(("batch", "width", "max_disp", "block_rows", "block_cols"),
                         [(1, 23, 7, 4, 5), (2, 17, 9, 3, 64), (2, 9, 14, 2, 4), (1, 40, 40, 32, 64)])
def test_left_volume_equals_the_two_view_volume(batch: int, width: int, max_disp: int, block_rows: int,
                                                block_cols: int) -> None:
    g = torch.Generator().manual_seed(width + max_disp)
    feat_l, feat_r = torch.randn(batch, 6, 5, width, generator=g), torch.randn(batch, 6, 5, width, generator=g)
    left, _ = dot_product_cost_volume(feat_l, feat_r, max_disp, block_rows=block_rows, block_cols=block_cols)
    raw = dot_product_left_volume(feat_l, feat_r, max_disp, block_rows=block_rows, block_cols=block_cols)
    assert raw.is_contiguous() and torch.equal(raw, left)
    raw16 = dot_product_left_volume(feat_l, feat_r, max_disp, storage=torch.float16, block_rows=block_rows,
                                    block_cols=block_cols)
    assert raw16.dtype == torch.float16 and torch.equal(raw16, left.half())
    with pytest.raises(ValueError, match="storage"):
        dot_product_left_volume(feat_l, feat_r, max_disp, storage=torch.bfloat16)


def test_network_left_volume_gives_both_border_fixed_views() -> None:
    torch.manual_seed(0)
    net = MCCNNFast(in_channels=1, num_layers=3, num_features=8)
    g = torch.Generator().manual_seed(1)
    left, right = torch.randn(1, 1, 14, 33, generator=g), torch.randn(1, 1, 14, 33, generator=g)
    cost_l, cost_r = net.cost_volume(left, right, 9)
    raw = net.left_cost_volume(left, right, 9)
    assert net.border_width == 3
    assert torch.equal(view_volume(raw, -1, net.border_width), cost_l)
    assert torch.equal(view_volume(raw, 1, net.border_width), cost_r)


_MEASURE = """
import json, sys, torch
from stereo_lightning.models import MCCNNFast
from stereo_lightning.postprocess import StereoPipeline


def status(key):
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(key):
                return int(line.split()[1]) * 1024
    raise KeyError(key)


torch.manual_seed(0)
net = MCCNNFast(in_channels=1, num_layers=4, num_features=16)
pipe = StereoPipeline.preset("middlebury_fast", volume_storage=sys.argv[1])
g = torch.Generator().manual_seed(0)
pipe.run_network(net, torch.rand(1, 1, 16, 40, generator=g), torch.rand(1, 1, 16, 40, generator=g), 8)  # warm-up
height, width, max_disp = 160, 240, 160
left, right = torch.rand(1, 1, height, width, generator=g), torch.rand(1, 1, height, width, generator=g)
with open("/proc/self/clear_refs", "w") as fh:
    fh.write("5")  # VmHWM := VmRSS
base = status("VmRSS:")
pipe.run_network(net, left, right, max_disp)
print(json.dumps({"peak": status("VmHWM:") - base, "estimate": pipe.memory_estimate(net, height, width, max_disp)}))
"""


@pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(), reason="needs Linux /proc/self/clear_refs")
@pytest.mark.parametrize("storage", ["float16", "float32"])
def test_memory_estimate_matches_the_measured_peak(storage: str) -> None:
    # Random images: almost every pixel is a mismatch, the worst case the estimate budgets for.
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")}
    run = subprocess.run([sys.executable, "-c", _MEASURE, storage], capture_output=True, text=True, env=env,
                         check=False, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(run.stdout.strip().splitlines()[-1])
    peak, scaled = result["peak"], result["estimate"] - 128 * 2**20  # without the fixed allocator allowance
    # The estimate covers the peak above the process baseline, and its size-dependent part is not far above it:
    # the measured peak is 1.0-2.2x below it depending on what the allocator kept from the warm-up (pages freed
    # then reused do not raise the RSS), so the bound is 3x.
    assert peak <= result["estimate"]
    assert scaled <= 3.0 * peak
