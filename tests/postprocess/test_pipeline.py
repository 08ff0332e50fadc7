"""StereoPipeline: recovery of a known disparity, every switch, presets, memory budget, run_network."""

from __future__ import annotations

import pytest
import torch
from torch import Tensor

from stereo_lightning.errors import InputError
from stereo_lightning.models import MCCNNFast
from stereo_lightning.postprocess import (
    PRESETS,
    STAGES,
    DisparitySelector,
    MemoryBudgetError,
    StereoPipeline,
    estimate_pipeline_memory,
    preset_parameters,
    winner_takes_all,
)

OFF = {"sgm": False, "left_right_check": False, "interpolate": False, "subpixel": False, "median": False,
       "bilateral": False}


def shifted_texture(height: int, width: int, d0: int, seed: int = 0, channels: int = 1) -> tuple[Tensor, Tensor]:
    """``(1, C, H, W)`` pair with ``L(x) = R(x - d0)``: random texture, rows without repeated values."""
    g = torch.Generator().manual_seed(seed)
    levels = torch.arange(width + d0, dtype=torch.float32) / (width + d0 - 1)
    rows = torch.stack([levels[torch.randperm(width + d0, generator=g)] for _ in range(height * channels)])
    texture = rows.view(channels, height, width + d0)
    return texture[None, :, :, :width].contiguous(), texture[None, :, :, d0:].contiguous()


def ad_volumes(left: Tensor, right: Tensor, num_disp: int) -> tuple[Tensor, Tensor]:
    """Absolute-difference volumes of both views (channel 0); entries without a partner cost 1."""
    left0, right0 = left[:, 0], right[:, 0]
    batch, height, width = left0.shape
    cost_l = torch.ones(batch, num_disp, height, width)
    cost_r = torch.ones(batch, num_disp, height, width)
    for d in range(num_disp):
        diff = (left0[..., d:] - right0[..., : width - d]).abs()
        cost_l[:, d, :, d:] = diff
        cost_r[:, d, :, : width - d] = diff
    return cost_l, cost_r


def noisy_case(seed: int = 0, num_disp: int = 8) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """AD volumes of a shifted texture plus strong noise: every step has something to change."""
    left, right = shifted_texture(14, 24, 3, seed)
    cost_l, cost_r = ad_volumes(left, right, num_disp)
    g = torch.Generator().manual_seed(seed + 1)
    cost_l = cost_l + 0.6 * torch.rand(cost_l.shape, generator=g)
    cost_r = cost_r + 0.6 * torch.rand(cost_r.shape, generator=g)
    return cost_l, cost_r, left, right


def run(pipe: StereoPipeline, case: tuple[Tensor, Tensor, Tensor, Tensor], num_disp: int = 8) -> dict:
    cost_l, cost_r, left, right = case
    return pipe(cost_l.clone(), cost_r.clone(), left, right, num_disp)


# ------------------------------------------------------------------------------------------------- recovery
def test_wta_only_recovers_an_integer_shift_exactly() -> None:
    left, right = shifted_texture(12, 40, 5)
    cost_l, cost_r = ad_volumes(left, right, 10)
    out = StereoPipeline(**OFF)(cost_l, cost_r, left, right, 10)
    assert out["disp"].shape == (1, 1, 12, 40) and out["disp"].dtype == torch.float32
    assert torch.equal(out["disp"][..., 5:], torch.full((1, 1, 12, 35), 5.0))
    assert out["labels"] is None and out["confidence"] is None


def test_full_chain_recovers_the_shift() -> None:
    """CBCA + SGM + LR check + interpolation keep the shift; the unmatched left border is labelled and filled."""
    left, right = shifted_texture(16, 48, 4)
    cost_l, cost_r = ad_volumes(left, right, 12)
    pipe = StereoPipeline.preset("kitti2015_accurate", cbca_tau=0.5, subpixel=False, median=False, bilateral=False)
    out = pipe(cost_l, cost_r, left, right, 12)
    disp, labels = out["disp"], out["labels"]
    assert torch.equal(disp[..., 4:], torch.full((1, 1, 16, 44), 4.0))
    assert labels.shape == (1, 16, 48) and labels.dtype == torch.int8
    assert bool((labels[..., 4:] == 0).all())  # every pixel with a match in the image passes the check
    assert bool((labels[..., :3] == 2).all())  # the border: occlusions, filled from the right
    assert bool(((disp[..., :4] - 4).abs() <= 1).all())
    # The refinement steps only smooth the filled border.
    full = StereoPipeline.preset("kitti2015_accurate", cbca_tau=0.5, subpixel=False)(cost_l, cost_r, left, right, 12)
    assert bool(((full["disp"] - 4).abs() <= 0.5).all())
    assert torch.allclose(full["disp"][..., 24:], torch.full((1, 1, 16, 24), 4.0))


def test_subpixel_recovers_a_fractional_shift() -> None:
    """A smooth texture shifted by 2.3 px with a squared-difference cost: the parabola finds the fraction."""
    height, width, d_true = 8, 64, 2.3
    x = torch.arange(width, dtype=torch.float64)

    def texture(u: Tensor) -> Tensor:  # strictly increasing, so the squared difference is close to a parabola
        return 0.01 * u + 0.003 * torch.sin(0.37 * u)

    rows = torch.linspace(0, 3, height, dtype=torch.float64).view(-1, 1)
    left = texture(x + rows)[None, None].float()
    right = texture(x + d_true + rows)[None, None].float()
    cost_l = torch.ones(1, 6, height, width)
    for d in range(6):
        cost_l[0, d, :, d:] = ((left[0, 0, :, d:] - right[0, 0, :, : width - d]) ** 2) * 100
    pipe = StereoPipeline(**{**OFF, "subpixel": True})
    disp = pipe(cost_l, None, left, right, 6)["disp"][..., 8:]
    assert torch.allclose(disp, torch.full_like(disp, d_true), atol=0.02)
    integer = StereoPipeline(**OFF)(cost_l, None, left, right, 6)["disp"][..., 8:]
    assert set(integer.unique().tolist()) == {2.0}


# ------------------------------------------------------------------------------------------------- switches
SWITCHES = [
    ("cbca_iterations_pre", {"cbca_arm_length": 5, "cbca_tau": 0.3, "cbca_iterations_pre": 1}),
    ("cbca_iterations_post", {"cbca_arm_length": 5, "cbca_tau": 0.3, "cbca_iterations_post": 1}),
    ("sgm", {"sgm": True}),
    ("left_right_check", {"left_right_check": True, "interpolate": True}),
    ("subpixel", {"subpixel": True}),
    ("disparity_offset", {"disparity_offset": 0.4}),
    ("median", {"median": True}),
    ("bilateral", {"bilateral": True, "blur_sigma": 2.0, "blur_threshold": 3.0}),
]


@pytest.mark.parametrize("name,switch", SWITCHES, ids=[s[0] for s in SWITCHES])
def test_every_switch_changes_the_chain(name: str, switch: dict) -> None:
    case = noisy_case()
    base = run(StereoPipeline(**OFF), case)
    changed = run(StereoPipeline(**{**OFF, **switch}), case)
    assert not torch.equal(base["disp"], changed["disp"]), f"turning on {name} changed nothing"


def test_disparity_offset_shifts_and_clamps() -> None:
    case = noisy_case()
    base = run(StereoPipeline(**OFF), case)["disp"]
    shifted = run(StereoPipeline(**{**OFF, "disparity_offset": 0.4}), case)["disp"]
    assert torch.allclose(shifted, (base - 0.4).clamp_min(0))
    assert bool((shifted == 0).any()) and bool((shifted >= 0).all())


def test_left_right_check_without_interpolation_only_labels() -> None:
    case = noisy_case()
    base = run(StereoPipeline(**OFF), case)
    checked = run(StereoPipeline(**{**OFF, "left_right_check": True}), case)
    assert torch.equal(base["disp"], checked["disp"])
    assert checked["labels"] is not None and bool((checked["labels"] != 0).any())
    assert checked["disp_right"] is not None


@pytest.mark.parametrize("option", [{"p2_convention": "jmlr"}, {"swap_right_roles": True}])
def test_sgm_and_role_options_change_the_chain(option: dict) -> None:
    cost_l, cost_r, left, _ = noisy_case(seed=3)
    right = torch.rand(left.shape, generator=torch.Generator().manual_seed(9))  # images with different edges
    params = {**OFF, "sgm": True, "left_right_check": True, "cbca_arm_length": 5, "cbca_tau": 0.3,
              "cbca_iterations_pre": 1, "sgm_penalty_p1": 0.3, "sgm_penalty_p2": 2.0, "sgm_tau_so": 0.3}
    base = run(StereoPipeline(**params), (cost_l, cost_r, left, right))
    other = run(StereoPipeline(**{**params, **option}), (cost_l, cost_r, left, right))
    assert not torch.equal(base["disp_right"], other["disp_right"])


class ConfidentArgmin(DisparitySelector):
    """WTA with a confidence that is high on the left view only (so the confidence clause of the check fires)."""

    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def forward(self, cost: Tensor) -> tuple[Tensor, Tensor | None]:
        self.calls += 1
        conf = torch.full_like(cost[:, :1], 0.95 if self.calls % 2 == 0 else 0.1)
        return winner_takes_all(cost), conf


def test_selector_and_its_confidence_reach_the_left_right_check() -> None:
    case = noisy_case()
    params = {**OFF, "left_right_check": True}
    plain = run(StereoPipeline(**params), case)
    selector = ConfidentArgmin()
    confident = run(StereoPipeline(**params, selector=selector), case)
    assert selector.calls == 2  # right view, then left view
    assert torch.equal(confident["confidence"], torch.full((1, 1, 14, 24), 0.95))
    assert int((confident["labels"] == 0).sum()) > int((plain["labels"] == 0).sum())
    assert bool((confident["labels"][..., 8:] == 0).all())


@pytest.mark.parametrize("comparison", ["strict", "inclusive"])
@pytest.mark.parametrize("confident", [False, True], ids=["wta", "with-confidence"])
def test_pipeline_thresholds_reach_the_check(comparison: str, confident: bool) -> None:
    """The four thresholds (τ4 != τ1) and the comparison reach the labels; WTA leaves the confidence clause off."""
    import numpy as np

    from tests.postprocess.reference import left_right_labels_reference

    thresholds = {"tau_consistency": 2.0, "tau_confidence": 0.5, "tau_margin": 0.9, "tau_mismatch": 1.0}
    case = noisy_case(seed=5)
    selector = ConfidentArgmin() if confident else None
    out = run(StereoPipeline(**{**OFF, "left_right_check": True}, selector=selector, tau_comparison=comparison,
                             **thresholds), case)
    conf = (torch.full_like(out["disp"], 0.95).numpy(), torch.full_like(out["disp"], 0.1).numpy()) if confident \
        else (None, None)
    expected = left_right_labels_reference(out["disp"].numpy(), out["disp_right"].numpy(), 8, *conf,
                                           inclusive=comparison == "inclusive", **thresholds)
    np.testing.assert_array_equal(out["labels"].numpy(), expected)
    assert (out["confidence"] is not None) == confident
    default = run(StereoPipeline(**{**OFF, "left_right_check": True}, selector=selector), case)
    assert not torch.equal(default["labels"], out["labels"])


def test_left_only_pipeline_ignores_the_right_volume() -> None:
    cost_l, _, left, right = noisy_case()
    out = StereoPipeline.preset("middlebury_fast", "parity")(cost_l, None, left, right, 8)
    assert out["labels"] is None and out["disp_right"] is None


# ------------------------------------------------------------------------------------------------- presets
def test_preset_table_values() -> None:
    mb = preset_parameters("middlebury_accurate", "parity")
    assert (mb["cbca_arm_length"], mb["cbca_tau"], mb["cbca_iterations_pre"], mb["cbca_iterations_post"]) == (
        14, 0.02, 2, 16)
    assert (mb["sgm_penalty_p1"], mb["sgm_penalty_p2"], mb["sgm_q1"], mb["sgm_q2"]) == (1.3, 13.9, 4.5, 2.0)
    assert (mb["sgm_alpha1"], mb["sgm_tau_so"], mb["blur_sigma"], mb["blur_threshold"]) == (2.75, 0.13, 1.67, 2.0)
    assert not mb["left_right_check"] and not mb["interpolate"]
    k12 = preset_parameters("k12_fast")
    assert (k12["sgm_penalty_p1"], k12["sgm_penalty_p2"], k12["sgm_q2"], k12["sgm_tau_so"]) == (4.0, 55.72, 2.5, 0.02)
    assert (k12["blur_sigma"], k12["cbca_iterations_pre"]) == (7.74, 0)
    k15 = preset_parameters("kitti15-acrt")
    assert (k15["cbca_tau"], k15["cbca_iterations_post"], k15["sgm_alpha1"]) == (0.03, 4, 1.75)
    assert len(PRESETS) == 6


def test_preset_variants() -> None:
    for name in PRESETS:
        ours, parity = StereoPipeline.preset(name, "ours"), StereoPipeline.preset(name, "parity")
        assert ours.left_right_check and ours.interpolate
        assert parity.left_right_check == (not name.startswith("middlebury"))
    pipe = StereoPipeline.preset("mb_acrt", bilateral=False, left_right_check=False)
    assert pipe.bilateral is None and not pipe.interpolate and pipe.sgm.penalty_p2 == 13.9


@pytest.mark.parametrize("bad,match", [("kitti2013_fast", "unknown name"), ("mb_slow", "unknown name")])
def test_preset_errors(bad: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        StereoPipeline.preset(bad)
    with pytest.raises(ValueError, match="variant"):
        preset_parameters("mb_fast", "paper")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="unknown override"):
        StereoPipeline.preset("mb_fast", sgm_p1=2.0)


# ------------------------------------------------------------------------------------------------- errors
def test_bad_inputs_raise_clear_errors() -> None:
    cost_l, cost_r, left, right = noisy_case()
    pipe = StereoPipeline(**{**OFF, "left_right_check": True})
    with pytest.raises(ValueError, match="cost_right is required"):
        pipe(cost_l, None, left, right, 8)
    with pytest.raises(ValueError, match="cost_right must have the shape"):
        pipe(cost_l, cost_r[:, :4], left, right, 8)
    with pytest.raises(ValueError, match="max_disp is 9"):
        pipe(cost_l, cost_r, left, right, 9)
    with pytest.raises(ValueError, match="image_left must be"):
        pipe(cost_l, cost_r, left[..., :10], right, 8)
    with pytest.raises(ValueError, match="cost_left must be"):
        pipe(cost_l[0], cost_r, left, right, 8)
    with pytest.raises(InputError, match="interpolate=True needs left_right_check"):
        StereoPipeline(left_right_check=False, interpolate=True)
    with pytest.raises(TypeError, match="selector must be a DisparitySelector"):
        StereoPipeline(selector=torch.nn.Identity())  # type: ignore[arg-type]
    with pytest.raises(InputError, match="cbca_iterations_pre"):
        StereoPipeline(cbca_iterations_pre=-1)


# ------------------------------------------------------------------------------------------------- end to end
def tiny_network() -> MCCNNFast:
    torch.manual_seed(0)
    return MCCNNFast(in_channels=1, num_layers=2, num_features=8)


@pytest.mark.parametrize("storage", ["float32", "float16"])
def test_run_network_matches_forward_and_reports_stages(storage: str) -> None:
    left, right = shifted_texture(12, 30, 3, channels=3)
    net = tiny_network()
    pipe = StereoPipeline.preset("kitti2015_fast", volume_storage=storage)
    assert pipe.uses_one_volume(net)
    seen: list[tuple[str, float | None]] = []
    out = pipe.run_network(net, left, right, 6, stage_callback=lambda s, t: seen.append((s, t)),
                           memory_budget="auto")
    assert out["disp"].shape == (1, 1, 12, 30)
    timings = out["timings"]
    assert next(iter(timings)) == "cost_volume" and timings["total"] >= timings["sgm"] > 0
    assert set(timings) - {"total"} <= set(STAGES)
    # The one-volume chain selects inside SGM: no separate selection stage.
    assert {"sgm", "left_right", "interpolation", "subpixel", "median", "bilateral"} <= set(timings)
    starts = [s for s, t in seen if t is None]
    ends = [s for s, t in seen if t is not None]
    assert starts == ends and starts[0] == "cost_volume" and starts.count("sgm") == 2
    # Same result as computing both volumes by hand (gray, normalised) and calling forward.
    from stereo_lightning.data.transforms import normalize_image, to_gray

    lg, rg = normalize_image(to_gray(left)), normalize_image(to_gray(right))
    cost_l, cost_r = net.cost_volume(lg, rg, 6)
    ref = pipe(cost_l.clone(), cost_r.clone(), lg, rg, 6)
    if storage == "float32":  # float32 rounding (the four paths are summed in another order)
        torch.testing.assert_close(out["disp"], ref["disp"], atol=1e-4, rtol=0)
        assert torch.equal(out["labels"], ref["labels"])
    else:  # float16 storage: a few pixels may change
        assert (out["disp"] - ref["disp"]).abs().gt(0.5).float().mean() < 0.05


def test_run_network_two_volume_chain_reports_selection() -> None:
    left, right = shifted_texture(12, 30, 3)
    net = tiny_network()
    pipe = StereoPipeline.preset("kitti2015_accurate")
    assert not pipe.uses_one_volume(net)
    out = pipe.run_network(net, left, right, 6)
    assert {"cbca_pre", "sgm", "cbca_post", "selection"} <= set(out["timings"])


class ExplodingNetwork(MCCNNFast):
    def cost_volume(self, *args: object, **kwargs: object) -> tuple[Tensor, Tensor]:
        raise AssertionError("the volumes must not be computed when the budget is exceeded")

    def left_cost_volume(self, *args: object, **kwargs: object) -> Tensor:
        raise AssertionError("the volume must not be computed when the budget is exceeded")


@pytest.mark.parametrize("preset", ["middlebury_fast", "middlebury_accurate"])
def test_memory_budget_fails_before_allocating(preset: str) -> None:
    torch.manual_seed(0)
    net = ExplodingNetwork(in_channels=1, num_layers=2, num_features=8)
    left = torch.rand(1, 1, 40, 50)
    pipe = StereoPipeline.preset(preset)
    need = pipe.memory_estimate(net, 40, 50, 16)
    one = pipe.uses_one_volume(net)
    assert one == (preset == "middlebury_fast")
    assert need == estimate_pipeline_memory(40, 50, 16, num_features=8, one_volume="float16" if one else None)
    assert need > (2 * 16 * 40 * 50 * 2 if one else 5 * 16 * 40 * 50 * 4)
    with pytest.raises(MemoryBudgetError, match=r"40x50 pair with max_disp=16 needs about .* budget"):
        pipe.run_network(net, left, left, 16, memory_budget=need - 1)
    parity = StereoPipeline.preset(preset, "parity")
    if one:  # the two views share the work volume: the right view adds nothing
        assert parity.memory_estimate(net, 40, 50, 16) == need
    else:
        assert parity.memory_estimate(net, 40, 50, 16) < need


def test_run_network_input_errors() -> None:
    net = tiny_network()
    pipe = StereoPipeline(**OFF)
    with pytest.raises(ValueError, match="same shape"):
        pipe.run_network(net, torch.rand(1, 1, 8, 9), torch.rand(1, 1, 8, 10), 4)
    with pytest.raises(ValueError, match="max_disp must be a positive int"):
        pipe.run_network(net, torch.rand(1, 1, 8, 9), torch.rand(1, 1, 8, 9), 0)
    rgb_net = MCCNNFast(in_channels=3, num_layers=2, num_features=8)
    with pytest.raises(InputError, match="2 channels"):
        pipe.run_network(rgb_net, torch.rand(1, 2, 8, 9), torch.rand(1, 2, 8, 9), 4)


@pytest.mark.gpu
def test_pipeline_runs_on_cuda_like_on_cpu() -> None:
    left, right = shifted_texture(12, 30, 3)
    net = tiny_network()
    pipe = StereoPipeline.preset("kitti2015_accurate")
    cpu = pipe.run_network(net, left, right, 6)["disp"]
    gpu = pipe.to("cuda").run_network(net.to("cuda"), left, right, 6)["disp"]
    assert torch.allclose(cpu, gpu.cpu(), atol=1e-3)


def test_the_pipeline_backend_reaches_the_refinement_filters() -> None:
    pipe = StereoPipeline(backend="torch")
    assert pipe.median is not None and pipe.median.backend == "torch"
    assert pipe.bilateral is not None and pipe.bilateral.backend == "torch"
    assert "backend='auto'" in repr(StereoPipeline().median)
