"""Semi-global matching: kernel vs the plain-loop reference, conventions, invariants and a real pair."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from stereo_lightning.errors import InputError
from stereo_lightning.postprocess import native
from stereo_lightning.postprocess.disparity import winner_takes_all
from stereo_lightning.postprocess.sgm import SemiGlobalMatching, semi_global_matching
from tests.postprocess.helpers import BACKENDS, NATIVE, ad_volume, shifted_pair
from tests.postprocess.reference import sgm_reference

# pi1, pi2, q1, q2, alpha1, tau_so
PARAMS = (1.3, 4.5, 2.0, 3.0, 1.7, 0.3)


def random_case(shape: tuple[int, int, int, int], seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    batch, _, height, width = shape
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(shape, generator=g) * 3, torch.rand(batch, height, width, generator=g),
            torch.rand(batch, height, width, generator=g))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("shape", [(1, 5, 6, 7), (2, 6, 7, 9), (1, 8, 9, 11), (2, 7, 8, 10), (1, 6, 11, 7)])
@pytest.mark.parametrize("direction", [-1, 1])
def test_sgm_matches_reference(shape: tuple[int, int, int, int], direction: int, backend: str) -> None:
    cost, left, right = random_case(shape, sum(shape) + direction)
    out = semi_global_matching(cost, left, right, direction, *PARAMS, backend=backend)
    expected = sgm_reference(cost.numpy(), left.numpy(), right.numpy(), direction, *PARAMS)
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-5, atol=1e-5)


def assert_matches_reference(cost: torch.Tensor, left: torch.Tensor, right: torch.Tensor,
                             params: tuple[float, ...], backend: str) -> None:
    """Both directions of the kernel equal the plain-loop reference."""
    for direction in (-1, 1):
        out = semi_global_matching(cost, left, right, direction, *params, backend=backend)
        expected = sgm_reference(cost.numpy(), left.numpy(), right.numpy(), direction, *params)
        np.testing.assert_allclose(out.numpy(), expected, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("shape", [(1, 4, 1, 9), (1, 4, 8, 1), (1, 1, 5, 6), (1, 3, 1, 1), (1, 12, 4, 5)])
def test_sgm_degenerate_shapes_match_reference(shape: tuple[int, int, int, int], backend: str) -> None:
    cost, left, right = random_case(shape, 11)
    assert_matches_reference(cost, left, right, PARAMS, backend)


@pytest.mark.parametrize("backend", BACKENDS)
def test_sgm_gradient_equal_to_tau_uses_the_middle_penalty(backend: str) -> None:
    # Quarter-step intensities make many gradients exactly 0.25 == tau_so.
    g = torch.Generator().manual_seed(12)
    left = torch.randint(0, 4, (2, 7, 9), generator=g).float() / 4
    right = torch.randint(0, 4, (2, 7, 9), generator=g).float() / 4
    cost = torch.rand(2, 6, 7, 9, generator=g)
    params = (1.3, 4.5, 2.0, 3.0, 1.7, 0.25)
    assert_matches_reference(cost, left, right, params, backend)


@pytest.mark.parametrize("backend", BACKENDS)
def test_sgm_jmlr_convention_multiplies_p2_by_p1(backend: str) -> None:
    cost, left, right = random_case((1, 6, 7, 9), 13)
    pi1, pi2, q1, q2, alpha1, tau = PARAMS
    out = semi_global_matching(cost, left, right, -1, pi1, pi2, q1, q2, alpha1, tau, p2_convention="jmlr",
                               backend=backend)
    expected = sgm_reference(cost.numpy(), left.numpy(), right.numpy(), -1, pi1, pi1 * pi2, q1, q2, alpha1, tau)
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-5, atol=1e-5)
    kernel = semi_global_matching(cost, left, right, -1, *PARAMS)
    assert not torch.allclose(kernel, out)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("direction", [-1, 1])
def test_sgm_swap_right_roles(direction: int, backend: str) -> None:
    cost, left, right = random_case((2, 6, 7, 9), 14)
    out = semi_global_matching(cost, left, right, direction, *PARAMS, swap_right_roles=True, backend=backend)
    ref_img, other_img = (right, left) if direction == 1 else (left, right)
    expected = sgm_reference(cost.numpy(), ref_img.numpy(), other_img.numpy(), direction, *PARAMS)
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-5, atol=1e-5)


def test_sgm_alpha1_only_acts_on_vertical_paths() -> None:
    cost, left, right = random_case((1, 6, 1, 12), 15)  # a single row: only horizontal paths move
    a = semi_global_matching(cost, left, right, -1, 1.3, 4.5, 2.0, 3.0, 1.0, 0.3)
    b = semi_global_matching(cost, left, right, -1, 1.3, 4.5, 2.0, 3.0, 5.0, 0.3)
    torch.testing.assert_close(a, b)
    cost, left, right = random_case((1, 6, 12, 1), 15)
    a = semi_global_matching(cost, left, right, -1, 1.3, 4.5, 2.0, 3.0, 1.0, 0.3)
    b = semi_global_matching(cost, left, right, -1, 1.3, 4.5, 2.0, 3.0, 5.0, 0.3)
    assert not torch.allclose(a, b)


def test_sgm_constant_volume_is_a_fixed_point() -> None:
    cost = torch.full((1, 5, 6, 8), 0.7)
    out = semi_global_matching(cost, torch.rand(1, 6, 8), torch.rand(1, 6, 8), 1, *PARAMS)
    torch.testing.assert_close(out, cost)


@pytest.mark.parametrize("direction", [-1, 1])
def test_sgm_keeps_the_disparity_of_a_shifted_texture(direction: int) -> None:
    d0, num_disp, height, width = 4, 9, 12, 30
    left, right = shifted_pair(height, width, d0)
    cost = ad_volume(left, right, num_disp, direction)
    valid = slice(d0, None) if direction < 0 else slice(None, width - d0)
    assert (winner_takes_all(cost)[0, 0, :, valid] == d0).all()
    # Wrong disparities cost >= 1/(W + d0 - 1) on every path, so P2 below 4x that cannot flip the minimum.
    module = SemiGlobalMatching(0.02, 0.1, 2.0, 2.0, 1.5, 0.05)
    out = module(cost, left, right, direction)
    assert (winner_takes_all(out)[0, 0, :, valid] == d0).all()


def test_sgm_float64_matches_reference_tightly_and_bfloat16_runs() -> None:
    cost, left, right = random_case((1, 6, 7, 9), 16)
    kitti = (2.3, 24.25, 3.0, 2.0, 1.75, 0.3)  # divisions that are not exact in binary
    for params in (PARAMS, kitti):
        out = semi_global_matching(cost.double(), left.double(), right.double(), -1, *params)
        assert out.dtype == torch.float64
        expected = sgm_reference(cost.double().numpy(), left.double().numpy(), right.double().numpy(), -1, *params)
        np.testing.assert_allclose(out.numpy(), expected, rtol=1e-12, atol=1e-12)
    out = semi_global_matching(cost.double(), left.double(), right.double(), -1, *PARAMS)
    low = semi_global_matching(cost.to(torch.bfloat16), left, right, -1, *PARAMS)
    assert low.dtype == torch.bfloat16
    torch.testing.assert_close(low.double(), out, atol=0.1, rtol=0.05)


def test_module_iterations_and_channel_zero() -> None:
    cost, left, right = random_case((1, 5, 6, 8), 17)
    module = SemiGlobalMatching(*PARAMS, iterations=2)
    expected = semi_global_matching(semi_global_matching(cost, left, right, 1, *PARAMS), left, right, 1, *PARAMS)
    torch.testing.assert_close(module(cost, left.unsqueeze(1), right.unsqueeze(1), 1), expected)
    assert SemiGlobalMatching(*PARAMS, iterations=0)(cost, left, right, 1) is cost
    assert "p2_convention='kernel'" in repr(module)


@pytest.mark.parametrize("shape", [(1, 5, 6, 8), (1, 5, 1, 8), (1, 5, 6, 1)])
def test_input_is_not_modified(shape: tuple[int, int, int, int]) -> None:
    cost, left, right = random_case(shape, 18)
    before = cost.clone()
    out = semi_global_matching(cost, left, right, -1, *PARAMS)
    assert torch.equal(cost, before) and out.data_ptr() != cost.data_ptr()


def test_errors_name_the_argument() -> None:
    cost, left, right = random_case((1, 5, 6, 8), 19)
    with pytest.raises(ValueError, match="cost"):
        semi_global_matching(cost[0], left, right, -1, *PARAMS)
    with pytest.raises(ValueError, match="image_right"):
        semi_global_matching(cost, left, right[:, :5], -1, *PARAMS)
    with pytest.raises(ValueError, match="image_left"):
        semi_global_matching(cost, left.unsqueeze(1), right, -1, *PARAMS)
    with pytest.raises(ValueError, match="direction"):
        semi_global_matching(cost, left, right, 2, *PARAMS)
    with pytest.raises(ValueError, match="p2_convention"):
        semi_global_matching(cost, left, right, -1, *PARAMS, p2_convention="paper")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="q1"):
        semi_global_matching(cost, left, right, -1, 1.3, 4.5, 0.0, 3.0, 1.7, 0.3)
    with pytest.raises(ValueError, match="P2"):
        semi_global_matching(cost, left, right, -1, 1.3, 0.0, 2.0, 3.0, 1.7, 0.3)
    with pytest.raises(TypeError, match="cost"):
        semi_global_matching(cost.long(), left, right, -1, *PARAMS)


@pytest.mark.gpu
@pytest.mark.parametrize("direction", [-1, 1])
def test_cuda_matches_cpu(direction: int) -> None:
    cost, left, right = random_case((2, 16, 24, 40), 20)
    cpu = semi_global_matching(cost, left, right, direction, *PARAMS)
    gpu = semi_global_matching(cost.cuda(), left.cuda(), right.cuda(), direction, *PARAMS)
    torch.testing.assert_close(gpu.cpu(), cpu, rtol=1e-5, atol=1e-5)


def _census(image: np.ndarray, radius: int = 3) -> np.ndarray:
    """Census bit strings as a boolean ``(K, H, W)`` stack (test-only cost, not part of the package)."""
    padded = np.pad(image, radius, mode="edge")
    height, width = image.shape
    bits = []
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            if dy or dx:
                bits.append(padded[radius + dy : radius + dy + height, radius + dx : radius + dx + width] < image)
    return np.stack(bits)


@pytest.mark.realdata
def test_sgm_improves_census_matching_on_a_real_pair(realdata: Path) -> None:
    scenes = {s["id"]: s for s in json.loads((realdata / "scenes.json").read_text())["scenes"]}
    scene = next((s for s in scenes.values() if "teddy" in s["id"]), None)
    if scene is None:
        pytest.skip("teddy scene not listed in scenes.json")
    left = cv2.imread(str(realdata / scene["left"]), cv2.IMREAD_GRAYSCALE).astype(np.float32)
    right = cv2.imread(str(realdata / scene["right"]), cv2.IMREAD_GRAYSCALE).astype(np.float32)
    gt_raw = cv2.imread(str(realdata / scene["disp"]["path"]), cv2.IMREAD_GRAYSCALE).astype(np.float32)
    gt = gt_raw / scene["disp"]["scale"]
    num_disp = int(scene["max_disp"])
    # A 200-row band keeps the test quick; the whole width keeps every match inside the image.
    band = slice(100, 300)
    left, right, gt = left[band], right[band], gt[band]
    cl, cr = _census(left), _census(right)
    height, width = left.shape
    cost = np.ones((1, num_disp, height, width), dtype=np.float32)
    for d in range(num_disp):
        cost[0, d, :, d:] = (cl[:, :, d:] != cr[:, :, : width - d]).mean(axis=0)
    norm_l = torch.from_numpy((left - left.mean()) / left.std()).unsqueeze(0)
    norm_r = torch.from_numpy((right - right.mean()) / right.std()).unsqueeze(0)
    volume = torch.from_numpy(cost)
    valid = torch.from_numpy(gt > 0)
    gt_t = torch.from_numpy(gt)

    def bad(disp: torch.Tensor) -> float:
        return float(((disp[0, 0] - gt_t).abs() > 1)[valid].float().mean())

    raw = bad(winner_takes_all(volume))
    aggregated = semi_global_matching(volume, norm_l, norm_r, -1, 0.05, 0.6, 2.0, 2.0, 1.5, 0.1)
    after = bad(winner_takes_all(aggregated))
    print(f"teddy bad-1: WTA {raw:.3f} -> SGM {after:.3f}")
    assert after < 0.7 * raw, (raw, after)


@NATIVE
@pytest.mark.parametrize("direction", [-1, 1])
def test_native_matches_torch_on_a_larger_volume(direction: int) -> None:
    # Several tiles of the vertical paths (TILE = 256 columns at most), a width that is not a multiple of the
    # tile, more disparities than columns of the last tile, the KITTI parameters (divisions that are not exact in
    # binary) and gradients equal to tau.
    g = torch.Generator().manual_seed(21)
    cost = torch.rand(2, 40, 23, 530, generator=g) * 2
    cost[..., 520:] = torch.rand(2, 40, 23, 10, generator=g)  # the last columns differ from their neighbours
    left = torch.randint(0, 13, (2, 23, 530), generator=g).float() * 0.04
    right = torch.randint(0, 13, (2, 23, 530), generator=g).float() * 0.04
    params = (2.3, 24.25, 3.0, 2.0, 1.75, 0.08)
    expected = semi_global_matching(cost, left, right, direction, *params, backend="torch")
    out = semi_global_matching(cost, left, right, direction, *params, backend="native")
    torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-5)
    assert semi_global_matching(cost, left, right, direction, *params).data_ptr() != cost.data_ptr()


def test_backend_errors() -> None:
    cost, left, right = random_case((1, 4, 5, 6), 22)
    with pytest.raises(InputError, match="backend must be"):
        semi_global_matching(cost, left, right, -1, *PARAMS, backend="cuda")
    with pytest.raises(ValueError, match="float32 CPU volume"):
        semi_global_matching(cost.double(), left.double(), right.double(), -1, *PARAMS, backend="native")
    with pytest.raises(InputError, match="backend must be"):
        SemiGlobalMatching(*PARAMS, backend="fast")  # type: ignore[arg-type]
    # "auto" on a dtype the native kernel does not take runs the tensor code.
    out = semi_global_matching(cost.double(), left.double(), right.double(), -1, *PARAMS)
    assert out.dtype == torch.float64


def test_native_unavailable_is_reported(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setattr(native, "_library", None)
    monkeypatch.setattr(native, "_error", None)
    monkeypatch.setenv("STEREO_LIGHTNING_NATIVE", "0")
    assert not native.available()
    assert "STEREO_LIGHTNING_NATIVE" in (native.unavailable_reason() or "")
    cost, left, right = random_case((1, 4, 5, 6), 23)
    with pytest.raises(native.NativeUnavailableError, match="STEREO_LIGHTNING_NATIVE"):
        semi_global_matching(cost, left, right, -1, *PARAMS, backend="native")
    auto = semi_global_matching(cost, left, right, -1, *PARAMS)  # falls back to the tensor code
    torch.testing.assert_close(auto, semi_global_matching(cost, left, right, -1, *PARAMS, backend="torch"))
    # A compiler that fails: the reason names the command; nothing is left in the cache.
    monkeypatch.setattr(native, "_error", None)
    monkeypatch.setenv("STEREO_LIGHTNING_NATIVE", "1")
    monkeypatch.setenv("STEREO_LIGHTNING_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "false")
    assert not native.available()
    assert "false" in (native.unavailable_reason() or "") and list(tmp_path.iterdir()) == []
