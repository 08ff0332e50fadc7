"""Cross construction and cross-based cost aggregation: kernels vs the plain-loop reference."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from stereo_lightning.errors import InputError
from stereo_lightning.postprocess.cbca import CrossBasedAggregation, cross_arms, cross_based_aggregation
from stereo_lightning.postprocess.disparity import winner_takes_all
from tests.postprocess.helpers import BACKENDS, NATIVE, SHAPES, ad_volume, shifted_pair
from tests.postprocess.reference import cbca_reference, cross_arms_reference


@pytest.mark.parametrize("arm_length", [0, 1, 2, 3, 5, 14])
@pytest.mark.parametrize("shape", [(1, 6, 7), (2, 9, 11), (1, 1, 5), (1, 5, 1)])
def test_cross_arms_matches_reference(arm_length: int, shape: tuple[int, int, int]) -> None:
    g = torch.Generator().manual_seed(arm_length * 31 + shape[1])
    image = torch.rand(shape, generator=g)
    for tau in (0.2, 0.5, 2.0):
        arms = cross_arms(image, arm_length, tau)
        assert arms.dtype == torch.long and arms.shape == (shape[0], 4, shape[1], shape[2])
        np.testing.assert_array_equal(arms.numpy(), cross_arms_reference(image.numpy(), arm_length, tau))


def test_cross_arms_constant_image_is_limited_by_length_and_border() -> None:
    height, width, arm_length = 7, 12, 4
    arms = cross_arms(torch.zeros(1, height, width), arm_length, tau=0.1)
    x = torch.arange(width)
    y = torch.arange(height)
    assert torch.equal(arms[0, 0, 0], (x - arm_length).clamp(min=-1))
    assert torch.equal(arms[0, 1, 0], (x + arm_length).clamp(max=width))
    assert torch.equal(arms[0, 2, :, 0], (y - arm_length).clamp(min=-1))
    assert torch.equal(arms[0, 3, :, 0], (y + arm_length).clamp(max=height))


def test_cross_arms_always_include_the_distance_one_neighbours() -> None:
    image = torch.rand(1, 6, 8) * 100  # every difference exceeds tau
    arms = cross_arms(image, 5, tau=1e-3)
    x = torch.arange(8).view(1, 1, 8)
    y = torch.arange(6).view(1, 6, 1)
    assert torch.equal(arms[:, 0], (x - 2).clamp(min=-1).expand(1, 6, 8))
    assert torch.equal(arms[:, 1], (x + 2).clamp(max=8).expand(1, 6, 8))
    assert torch.equal(arms[:, 2], (y - 2).clamp(min=-1).expand(1, 6, 8))
    assert torch.equal(arms[:, 3], (y + 2).clamp(max=6).expand(1, 6, 8))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("shape", [*SHAPES, (1, 12, 5, 6), (1, 3, 1, 8), (1, 4, 7, 1)])
@pytest.mark.parametrize("direction", [-1, 1])
@pytest.mark.parametrize("swap", [False, True])
def test_cbca_matches_reference(shape: tuple[int, int, int, int], direction: int, swap: bool, backend: str) -> None:
    batch, _num_disp, height, width = shape
    g = torch.Generator().manual_seed(sum(shape) + direction)
    left = torch.rand(batch, height, width, generator=g)
    right = torch.rand(batch, height, width, generator=g)
    cost = torch.rand(shape, generator=g)
    arms_l = cross_arms(left, 4, 0.4)
    arms_r = cross_arms(right, 4, 0.4)
    out = cross_based_aggregation(cost, arms_l, arms_r, direction, iterations=2, swap_right_roles=swap,
                                  backend=backend)
    ref_arms, other_arms = (arms_r, arms_l) if swap and direction == 1 else (arms_l, arms_r)
    expected = cost.numpy()
    for _ in range(2):
        expected = cbca_reference(expected, ref_arms.numpy(), other_arms.numpy(), direction)
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-5, atol=1e-6)


def test_cbca_swap_only_changes_the_right_volume() -> None:
    g = torch.Generator().manual_seed(3)
    left, right = torch.rand(1, 8, 10, generator=g), torch.rand(1, 8, 10, generator=g)
    cost = torch.rand(1, 6, 8, 10, generator=g)
    arms_l, arms_r = cross_arms(left, 5, 0.3), cross_arms(right, 5, 0.3)
    for direction, changes in ((-1, False), (1, True)):
        a = cross_based_aggregation(cost, arms_l, arms_r, direction)
        b = cross_based_aggregation(cost, arms_l, arms_r, direction, swap_right_roles=True)
        assert torch.equal(a, b) != changes


@pytest.mark.parametrize("backend", BACKENDS)
def test_cbca_keeps_out_of_image_matches_and_constant_volumes(backend: str) -> None:
    g = torch.Generator().manual_seed(4)
    image = torch.rand(1, 7, 9, generator=g)
    arms = cross_arms(image, 5, 0.5)
    cost = torch.rand(1, 6, 7, 9, generator=g)
    out = cross_based_aggregation(cost, arms, arms, -1, backend=backend)
    for d in range(6):
        assert torch.equal(out[0, d, :, :d], cost[0, d, :, :d])  # x - d < 0: unchanged
    const = torch.full((1, 6, 7, 9), 0.25)
    torch.testing.assert_close(cross_based_aggregation(const, arms, arms, 1, iterations=3, backend=backend), const)


@NATIVE
@pytest.mark.parametrize("direction", [-1, 1])
def test_native_cbca_equals_the_tensor_code_on_a_larger_volume(direction: int) -> None:
    # Middlebury-like arms (L1 = 14) on quantised images: long arms, many equal intensities, several threads.
    g = torch.Generator().manual_seed(24)
    left = torch.randint(0, 6, (2, 30, 90), generator=g).float() * 0.01
    right = torch.randint(0, 6, (2, 30, 90), generator=g).float() * 0.01
    cost = torch.rand(2, 40, 30, 90, generator=g)
    arms_l, arms_r = cross_arms(left, 14, 0.02), cross_arms(right, 14, 0.02)
    expected = cross_based_aggregation(cost, arms_l, arms_r, direction, iterations=2, backend="torch")
    out = cross_based_aggregation(cost, arms_l, arms_r, direction, iterations=2, backend="native")
    torch.testing.assert_close(out, expected, rtol=1e-6, atol=1e-7)


def test_cbca_backend_errors() -> None:
    cost = torch.rand(1, 3, 4, 5)
    arms = cross_arms(torch.rand(1, 4, 5), 3, 0.5)
    with pytest.raises(InputError, match="backend must be"):
        cross_based_aggregation(cost, arms, arms, -1, backend="gpu")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="float32 CPU volume"):
        cross_based_aggregation(cost.double(), arms, arms, -1, backend="native")
    with pytest.raises(InputError, match="backend must be"):
        CrossBasedAggregation(3, 0.5, backend="c")  # type: ignore[arg-type]


def test_cbca_zero_iterations_returns_a_copy() -> None:
    cost = torch.rand(1, 3, 4, 5)
    arms = cross_arms(torch.rand(1, 4, 5), 3, 0.5)
    out = cross_based_aggregation(cost, arms, arms, -1, iterations=0)
    assert torch.equal(out, cost) and out.data_ptr() != cost.data_ptr()


@pytest.mark.parametrize("direction", [-1, 1])
def test_cbca_keeps_the_disparity_of_a_shifted_texture(direction: int) -> None:
    d0, num_disp = 3, 7
    left, right = shifted_pair(10, 24, d0)
    cost = ad_volume(left, right, num_disp, direction)
    valid = slice(d0, None) if direction < 0 else slice(None, 24 - d0)
    assert (winner_takes_all(cost)[0, 0, :, valid] == d0).all()
    module = CrossBasedAggregation(arm_length=5, tau=0.5, iterations=2)
    out = module(cost, left, right, direction)
    assert (winner_takes_all(out)[0, 0, :, valid] == d0).all()


def test_cbca_float64_and_bfloat16() -> None:
    g = torch.Generator().manual_seed(5)
    image = torch.rand(1, 6, 8, generator=g)
    arms = cross_arms(image, 4, 0.5)
    cost = torch.rand(1, 5, 6, 8, generator=g, dtype=torch.float64)
    out = cross_based_aggregation(cost, arms, arms, -1)
    assert out.dtype == torch.float64
    np.testing.assert_allclose(out.numpy(), cbca_reference(cost.numpy(), arms.numpy(), arms.numpy(), -1),
                               rtol=1e-12)
    low = cross_based_aggregation(cost.to(torch.bfloat16), arms, arms, -1)
    assert low.dtype == torch.bfloat16
    torch.testing.assert_close(low.double(), out, atol=2e-2, rtol=2e-2)


def test_module_uses_channel_zero_and_matches_function() -> None:
    g = torch.Generator().manual_seed(6)
    left, right = torch.rand(1, 3, 6, 8, generator=g), torch.rand(1, 3, 6, 8, generator=g)
    cost = torch.rand(1, 5, 6, 8, generator=g)
    module = CrossBasedAggregation(arm_length=4, tau=0.3, iterations=2)
    expected = cross_based_aggregation(cost, cross_arms(left[:, 0], 4, 0.3), cross_arms(right[:, 0], 4, 0.3), 1, 2)
    torch.testing.assert_close(module(cost, left, right, 1), expected)
    assert CrossBasedAggregation(5, 0.1, iterations=0)(cost, left, right, -1) is cost
    assert "arm_length=4" in repr(module)


def test_errors_name_the_argument() -> None:
    image = torch.rand(1, 6, 8)
    arms = cross_arms(image, 3, 0.5)
    cost = torch.rand(1, 4, 6, 8)
    with pytest.raises(ValueError, match="image"):
        cross_arms(torch.rand(6, 8), 3, 0.5)
    with pytest.raises(InputError, match="arm_length"):
        cross_arms(image, -1, 0.5)
    with pytest.raises(TypeError, match="image"):
        cross_arms(torch.zeros(1, 6, 8, dtype=torch.long), 3, 0.5)
    with pytest.raises(ValueError, match="cost"):
        cross_based_aggregation(cost[0], arms, arms, -1)
    with pytest.raises(ValueError, match="arms_right"):
        cross_based_aggregation(cost, arms, arms[:, :, :5], -1)
    with pytest.raises(TypeError, match="arms_left"):
        cross_based_aggregation(cost, arms.int(), arms, -1)
    with pytest.raises(ValueError, match="direction"):
        cross_based_aggregation(cost, arms, arms, 0)
    with pytest.raises(InputError, match="iterations"):
        cross_based_aggregation(cost, arms, arms, 1, iterations=-1)
    with pytest.raises(InputError, match="iterations"):
        CrossBasedAggregation(5, 0.1, iterations=-2)
    with pytest.raises(ValueError, match="image_right"):
        CrossBasedAggregation(3, 0.5)(cost, image, torch.rand(1, 6, 9), -1)


@pytest.mark.gpu
@pytest.mark.parametrize("direction", [-1, 1])
def test_cuda_matches_cpu(direction: int) -> None:
    g = torch.Generator().manual_seed(7)
    left, right = torch.rand(2, 20, 30, generator=g), torch.rand(2, 20, 30, generator=g)
    cost = torch.rand(2, 9, 20, 30, generator=g)
    arms_l, arms_r = cross_arms(left, 5, 0.3), cross_arms(right, 5, 0.3)
    cpu = cross_based_aggregation(cost, arms_l, arms_r, direction, iterations=2)
    arms_lc, arms_rc = cross_arms(left.cuda(), 5, 0.3), cross_arms(right.cuda(), 5, 0.3)
    assert torch.equal(arms_lc.cpu(), arms_l) and torch.equal(arms_rc.cpu(), arms_r)
    gpu = cross_based_aggregation(cost.cuda(), arms_lc, arms_rc, direction, iterations=2)
    torch.testing.assert_close(gpu.cpu(), cpu, rtol=1e-5, atol=1e-6)
