"""Full-image cost volumes: patch-wise equivalence, both views, invalid entries, border fix, chunking, bf16."""

from __future__ import annotations

import pytest
import torch

from stereo_lightning.models import MCCNNAccurate, MCCNNFast, ResMatchAccurate, ResMatchFast, ResMatchHybrid
from stereo_lightning.models.cost_volume import dot_product_cost_volume, fill_invalid, fix_border
from stereo_lightning.models.decision_volume import decision_cost_volume, decision_step_plan
from stereo_lightning.models.layers import DecisionMLP, l2_normalize
from stereo_lightning.models.matching.base import MatchingNetwork


def _small_nets() -> dict[str, MatchingNetwork]:
    torch.manual_seed(0)
    return {
        "mccnn_fast": MCCNNFast(num_features=16),
        "mccnn_accurate": MCCNNAccurate(num_features=12, fc_layers=2, fc_units=24),
        "resmatch_fast": ResMatchFast(num_stacks=2, num_features=8),
        "resmatch_accurate": ResMatchAccurate(num_stacks=2, num_features=8, fc_layers=2, fc_units=16),
        "resmatch_hybrid": ResMatchHybrid(in_channels=3, num_stacks=2, num_features=8, fc_layers=2, fc_units=16),
    }


def _randomise(net: MatchingNetwork) -> MatchingNetwork:
    """Make a freshly initialised network discriminative enough for exact comparisons.

    λ = 1 would hide a swapped or missing shortcut; the Torch-7 initialisation shrinks the activations of every
    layer, so the decision network's costs would hardly depend on the input (std ~5e-4): scale its layers up.
    """
    g = torch.Generator().manual_seed(11)
    with torch.no_grad():
        for p in net.parameters():
            if p.dim() == 0:
                p.copy_(0.3 + 1.4 * torch.rand((), generator=g))
        if net.decision is not None:
            for layer in net.decision.layers:
                layer.weight.mul_(3.0)
    return net


NETS = {name: _randomise(net) for name, net in _small_nets().items()}


def _patchwise_costs(net: MatchingNetwork, left, right, samples):
    """Reference costs: crop a full-receptive-field patch around each (y, x, d) and run the patch network."""
    r = net.full_receptive_field
    m = (r - 1) // 2
    pl = torch.stack([left[0, :, y - m : y + m + 1, x - m : x + m + 1] for y, x, d in samples])
    pr = torch.stack([right[0, :, y - m : y + m + 1, x - d - m : x - d + m + 1] for y, x, d in samples])
    net.train()  # training mode, unpadded scaling convolutions
    with torch.no_grad():
        if r == net.patch_size:
            out = net(pl, pr)  # the plain patch-pair forward
        else:
            ul, ur = net.describe(pl), net.describe(pr)
            c = ul.shape[-1] // 2
            out = net.score(ul[..., c, c], ur[..., c, c])
    return net.pair_cost(out)


@pytest.mark.parametrize("name", list(NETS))
def test_volume_matches_patchwise_network(name: str) -> None:
    net = NETS[name]
    r = net.full_receptive_field
    m = (r - 1) // 2
    h, w, max_disp = 2 * m + 6, 2 * m + 16, 9
    g = torch.Generator().manual_seed(1)
    left = torch.randn(1, net.in_channels, h, w, generator=g)
    right = torch.randn(1, net.in_channels, h, w, generator=g)
    cost_l, cost_r = net.cost_volume(left, right, max_disp, border_fix=False)
    assert cost_l.shape == cost_r.shape == (1, max_disp, h, w)
    assert cost_l.dtype == cost_r.dtype == torch.float32
    assert net.training  # restored after the inference pass
    samples = []
    for _ in range(80):  # interior pixels only: same padding differs at the image borders
        d = int(torch.randint(max_disp, (1,), generator=g))
        y = int(torch.randint(m, h - m, (1,), generator=g))
        x = int(torch.randint(m + d, w - m, (1,), generator=g))
        samples.append((y, x, d))
    ref = _patchwise_costs(net, left, right, samples)
    got_l = torch.stack([cost_l[0, d, y, x] for y, x, d in samples])
    got_r = torch.stack([cost_r[0, d, y, x - d] for y, x, d in samples])
    torch.testing.assert_close(got_l, ref, atol=2e-5, rtol=1e-4)
    torch.testing.assert_close(got_r, ref, atol=2e-5, rtol=1e-4)


@pytest.mark.parametrize("name", ["mccnn_fast", "resmatch_hybrid"])
def test_invalid_entries_are_one_and_views_agree(name: str) -> None:
    net = NETS[name]
    h, w, max_disp = 12, 30, 8
    left = torch.randn(1, net.in_channels, h, w)
    right = torch.randn(1, net.in_channels, h, w)
    cost_l, cost_r = net.cost_volume(left, right, max_disp, border_fix=False)
    for d in range(max_disp):
        assert torch.all(cost_l[0, d, :, :d] == 1)
        assert torch.all(cost_r[0, d, :, w - d :] == 1)
        # C_R[d, y, x - d] = C_L[d, y, x]: the same pair score in both views
        torch.testing.assert_close(cost_r[0, d, :, : w - d], cost_l[0, d, :, d:], rtol=0, atol=0)
        if d > 0:
            assert torch.all(cost_l[0, d, :, d:] < 1)


def test_fix_border_on_network_volume() -> None:
    net = NETS["mccnn_fast"]
    left, right = torch.randn(1, 1, 10, 25), torch.randn(1, 1, 10, 25)
    raw_l, raw_r = net.cost_volume(left, right, 6, border_fix=False)
    fixed_l, fixed_r = net.cost_volume(left, right, 6)
    n = (net.patch_size - 1) // 2
    assert n == 4
    w = left.shape[-1]
    torch.testing.assert_close(fixed_l[..., : w - n], raw_l[..., : w - n])
    torch.testing.assert_close(fixed_r[..., n:], raw_r[..., n:])
    for i in range(n):
        torch.testing.assert_close(fixed_l[..., w - 1 - i], raw_l[..., w - n - 1])
        torch.testing.assert_close(fixed_r[..., i], raw_r[..., n])


def test_fix_border_hand_computed() -> None:
    vol = torch.arange(2 * 1 * 6, dtype=torch.float32).view(1, 2, 1, 6)
    left, right = vol.clone(), vol.clone()
    fix_border(left, right, 2)
    assert left[0, 0, 0].tolist() == [0, 1, 2, 3, 3, 3]
    assert left[0, 1, 0].tolist() == [6, 7, 8, 9, 9, 9]
    assert right[0, 0, 0].tolist() == [2, 2, 2, 3, 4, 5]
    out = fix_border(vol.clone(), None, 0)
    torch.testing.assert_close(out[0], vol)
    with pytest.raises(ValueError, match="border"):
        fix_border(vol.clone(), None, 6)
    with pytest.raises(ValueError, match="cost_right"):
        fix_border(None, vol[0], 1)


def test_fill_invalid() -> None:
    left = torch.zeros(1, 4, 2, 3)
    right = torch.zeros(1, 4, 2, 3)
    fill_invalid(left, right, 1.0)
    assert left[0, :, 0].tolist() == [[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1]]
    assert right[0, :, 1].tolist() == [[0, 0, 0], [0, 0, 1], [0, 1, 1], [1, 1, 1]]


def _naive_dot_volumes(fl, fr, max_disp):
    b, _, h, w = fl.shape
    cl = torch.ones(b, max_disp, h, w)
    cr = torch.ones(b, max_disp, h, w)
    for d in range(min(max_disp, w)):
        s = -(fl[..., d:] * fr[..., : w - d]).sum(1)
        cl[:, d, :, d:] = s
        cr[:, d, :, : w - d] = s
    return cl, cr


@pytest.mark.parametrize(
    ("w", "max_disp", "block_rows", "block_cols"),
    [(23, 5, 4, 4), (23, 5, 32, 64), (17, 9, 3, 5), (6, 9, 2, 2), (40, 12, 7, 1)],
)
def test_dot_product_volume_matches_naive(w: int, max_disp: int, block_rows: int, block_cols: int) -> None:
    g = torch.Generator().manual_seed(3)
    fl = l2_normalize(torch.randn(2, 5, 7, w, generator=g))
    fr = l2_normalize(torch.randn(2, 5, 7, w, generator=g))
    ref_l, ref_r = _naive_dot_volumes(fl, fr, max_disp)
    cl, cr = dot_product_cost_volume(fl, fr, max_disp, block_rows=block_rows, block_cols=block_cols)
    torch.testing.assert_close(cl, ref_l, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(cr, ref_r, atol=1e-6, rtol=1e-5)
    # channels-last inputs (what the networks produce) and preallocated outputs give the same volumes
    out = (torch.full_like(ref_l, 7.0), torch.full_like(ref_r, 7.0))
    cl2, cr2 = dot_product_cost_volume(
        fl.contiguous(memory_format=torch.channels_last), fr.contiguous(memory_format=torch.channels_last),
        max_disp, block_rows=block_rows, block_cols=block_cols, out=out,
    )
    assert cl2 is out[0] and cr2 is out[1]
    torch.testing.assert_close(cl2, ref_l, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(cr2, ref_r, atol=1e-6, rtol=1e-5)


def _naive_decision_volumes(mlp: torch.nn.Module, fl, fr, max_disp, symmetric: bool = False):
    """Per-disparity loop: the decision score of concat(u_L(x), u_R(x - d)) (and, with ``symmetric``, its mean with
    the score of the swapped input order concat(u_R(x - d), u_L(x)))."""
    b, f, h, w = fl.shape
    cl = torch.ones(b, max_disp, h, w)
    cr = torch.ones(b, max_disp, h, w)
    for d in range(min(max_disp, w)):
        ul = fl[..., d:].permute(0, 2, 3, 1).reshape(-1, f)
        ur = fr[..., : w - d].permute(0, 2, 3, 1).reshape(-1, f)
        s = torch.sigmoid(mlp(ul, ur))
        if symmetric:
            s = (s + torch.sigmoid(mlp(ur, ul))) / 2
        s = s.view(b, h, w - d)
        cl[:, d, :, d:] = s
        cr[:, d, :, : w - d] = s
    return cl, cr


def test_decision_volume_chunked_equals_unchunked() -> None:
    torch.manual_seed(0)
    mlp = DecisionMLP(6, hidden=10, num_hidden=3)
    fl, fr = torch.randn(2, 6, 9, 21), torch.randn(2, 6, 9, 21)
    with torch.no_grad():
        ref_l, ref_r = _naive_decision_volumes(mlp, fl, fr, 11)
    variants = [
        {},
        {"chunk": 1},
        {"chunk": 4},
        {"chunk": 11},
        {"chunk": 50},
        {"chunk": 3, "max_chunk_bytes": 1},  # one row of one disparity group per step
        {"max_chunk_bytes": 3 * 10 * 4 * 21 * 4},  # four rows per step
    ]
    for kw in variants:
        cl, cr = decision_cost_volume(mlp, fl, fr, 11, **kw)
        torch.testing.assert_close(cl, ref_l, atol=1e-6, rtol=1e-5, msg=lambda m, kw=kw: f"{kw}: {m}")
        torch.testing.assert_close(cr, ref_r, atol=1e-6, rtol=1e-5, msg=lambda m, kw=kw: f"{kw}: {m}")
    # more disparities than columns: the extra planes are entirely invalid
    cl, cr = decision_cost_volume(mlp, fl[..., :5], fr[..., :5], 8)
    assert torch.all(cl[:, 5:] == 1) and torch.all(cr[:, 5:] == 1)


@pytest.mark.parametrize("name", ["mccnn_accurate", "resmatch_accurate", "resmatch_hybrid"])
@pytest.mark.parametrize("kw", [{}, {"chunk": 3}, {"chunk": 9, "max_chunk_bytes": 1}, {"max_chunk_bytes": 2**20}])
def test_accurate_volume_equals_straightforward_decision(name: str, kw: dict[str, int]) -> None:
    # every accurate architecture's whole decision head (the hybrid's has 6 layers; its dot-product head is a
    # training loss only), evaluated on concat(u_L(x), u_R(x - d)) pixel by pixel, disparity by disparity
    net = NETS[name]
    assert net.decision is not None
    g = torch.Generator().manual_seed(7)
    left = torch.randn(2, net.in_channels, 6, 17, generator=g)
    right = torch.randn(2, net.in_channels, 6, 17, generator=g)
    max_disp = 11
    net.eval()
    with torch.no_grad():
        ul, ur = net.describe(left, same_padding=True), net.describe(right, same_padding=True)
        ref_l, ref_r = _naive_decision_volumes(net.decision, ul, ur, max_disp)
        cl = torch.channels_last
        got = [decision_cost_volume(net.decision, ul.contiguous(memory_format=cl), ur.contiguous(memory_format=cl),
                                    max_disp, **kw)]
    net.train()
    if not kw:
        got.append(net.cost_volume(left, right, max_disp, border_fix=False))
    for cost_l, cost_r in got:
        torch.testing.assert_close(cost_l, ref_l, atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(cost_r, ref_r, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("kw", [{}, {"chunk": 1}, {"chunk": 4}, {"chunk": 3, "max_chunk_bytes": 1}])
def test_symmetric_decision_volume_is_the_mean_of_both_input_orders(kw: dict[str, int]) -> None:
    torch.manual_seed(3)
    mlp = DecisionMLP(6, hidden=10, num_hidden=3)
    with torch.no_grad():
        for layer in mlp.layers:
            layer.weight.mul_(3.0)
    fl, fr = torch.randn(2, 6, 7, 19), torch.randn(2, 6, 7, 19)
    with torch.no_grad():
        ref_l, ref_r = _naive_decision_volumes(mlp, fl, fr, 9, symmetric=True)
        one_l, _ = _naive_decision_volumes(mlp, fl, fr, 9)
    cl, cr = decision_cost_volume(mlp, fl, fr, 9, symmetric=True, **kw)
    torch.testing.assert_close(cl, ref_l, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(cr, ref_r, atol=1e-6, rtol=1e-5)
    assert (cl - one_l).abs().max() > 1e-2  # the swapped order does change the scores of this network
    # bias-free layers: the first layer's bias sits on the other operand in the swapped order
    bias_free = _BiasFreeDecision(6)
    with torch.no_grad():
        ref_l, ref_r = _naive_decision_volumes(bias_free, fl, fr, 9, symmetric=True)
    cl, cr = decision_cost_volume(bias_free, fl, fr, 9, symmetric=True, **kw)
    torch.testing.assert_close(cl, ref_l, atol=1e-6, rtol=1e-5)


def test_network_symmetric_volume() -> None:
    net = NETS["mccnn_accurate"]
    assert net.decision is not None
    g = torch.Generator().manual_seed(5)
    left, right = torch.randn(1, 1, 8, 23, generator=g), torch.randn(1, 1, 8, 23, generator=g)
    net.eval()
    with torch.no_grad():
        ul, ur = net.describe(left, same_padding=True), net.describe(right, same_padding=True)
        ref_l, ref_r = _naive_decision_volumes(net.decision, ul, ur, 7, symmetric=True)
    cl, cr = net.cost_volume(left, right, 7, symmetric=True, border_fix=False)
    net.train()
    torch.testing.assert_close(cl, ref_l, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(cr, ref_r, atol=1e-6, rtol=1e-5)
    fast = NETS["mccnn_fast"]  # dot-product networks are symmetric already: the flag changes nothing
    torch.testing.assert_close(fast.cost_volume(left, right, 7, symmetric=True), fast.cost_volume(left, right, 7))


class _BiasFreeDecision(torch.nn.Module):
    def __init__(self, num_features: int) -> None:
        super().__init__()
        self.layers = torch.nn.ModuleList(
            [torch.nn.Linear(2 * num_features, 7, bias=False), torch.nn.Linear(7, 5), torch.nn.Linear(5, 1, bias=False)]
        )

    def forward(self, desc_left: torch.Tensor, desc_right: torch.Tensor) -> torch.Tensor:
        x = torch.cat([desc_left, desc_right], dim=1)
        for layer in self.layers[:-1]:
            x = torch.relu(layer(x))
        return self.layers[-1](x).squeeze(1)


def test_decision_volume_bias_free_layers_of_different_widths() -> None:
    torch.manual_seed(2)
    mlp = _BiasFreeDecision(4)
    fl, fr = torch.randn(1, 4, 5, 13), torch.randn(1, 4, 5, 13)
    with torch.no_grad():
        ref_l, ref_r = _naive_decision_volumes(mlp, fl, fr, 6)  # type: ignore[arg-type]
    for chunk in (None, 2, 6):
        cl, cr = decision_cost_volume(mlp, fl, fr, 6, chunk=chunk)
        torch.testing.assert_close(cl, ref_l, atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(cr, ref_r, atol=1e-6, rtol=1e-5)


def test_decision_volume_unfused_path_equals_fused(monkeypatch: pytest.MonkeyPatch) -> None:
    # the addmm + in-place ReLU path (accelerators, or CPUs without the fused oneDNN primitive)
    from stereo_lightning.models import decision_volume

    torch.manual_seed(4)
    mlp = DecisionMLP(6, hidden=10, num_hidden=3)
    fl, fr = torch.randn(1, 6, 7, 19), torch.randn(1, 6, 7, 19)
    fused = decision_cost_volume(mlp, fl, fr, 9, chunk=4)
    monkeypatch.setattr(decision_volume, "_fused_linear_failed", {torch.float32})
    monkeypatch.setattr(decision_volume, "_add_relu", lambda a, b, out: torch.add(a, b, out=out).relu_())
    plain = decision_cost_volume(mlp, fl, fr, 9, chunk=4)
    torch.testing.assert_close(plain[0], fused[0], atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(plain[1], fused[1], atol=1e-6, rtol=1e-5)


def test_decision_step_plan() -> None:
    # Middlebury half size, MC-CNN accurate: 48 MiB -> 10922 pairs per step: 15 disparities of one row
    assert decision_step_plan(555, 695, 128, 384, 4, 48 * 2**20) == (15, 1)
    # a step over the disparities [d0, d0 + chunk) also scores chunk - 1 columns without a partner: the default
    # chunk stays below 1/16 of the narrowest block
    assert decision_step_plan(100, 40, 30, 8, 4, 2**30) == (1, 100)
    chunk, rows = decision_step_plan(16, 400, 64, 8, 4, 2**30)
    assert chunk == 1 + (400 - 64 + 1) // 16 and rows == 16
    # an explicit chunk is kept (clamped to the valid disparities); one row of one disparity at least
    assert decision_step_plan(10, 20, 50, 384, 4, 1, chunk=30) == (20, 1)
    assert decision_step_plan(10, 20, 5, 384, 4, 1) == (1, 1)


def test_network_chunked_equals_unchunked() -> None:
    net = NETS["resmatch_hybrid"]
    left, right = torch.randn(1, 3, 8, 20), torch.randn(1, 3, 8, 20)
    ref = net.cost_volume(left, right, 7)
    for chunk in (1, 2, 7):
        got = net.cost_volume(left, right, 7, chunk=chunk)
        torch.testing.assert_close(got[0], ref[0], atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(got[1], ref[1], atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("name", ["mccnn_fast", "mccnn_accurate", "resmatch_hybrid"])
def test_bfloat16_close_to_float32(name: str) -> None:
    net = NETS[name]
    g = torch.Generator().manual_seed(5)
    left = torch.randn(1, net.in_channels, 16, 40, generator=g)
    right = torch.randn(1, net.in_channels, 16, 40, generator=g)
    ref_l, ref_r = net.cost_volume(left, right, 10)
    got_l, got_r = net.cost_volume(left, right, 10, dtype=torch.bfloat16)
    assert got_l.dtype == got_r.dtype == torch.float32
    assert (got_l - ref_l).abs().max() < 0.05
    assert (got_r - ref_r).abs().max() < 0.05
    assert (got_l - ref_l).abs().mean() < 0.01
    assert torch.all(got_l[0, 9, :, :9] == 1)


def test_preallocated_output_reused() -> None:
    net = NETS["mccnn_accurate"]
    left, right = torch.randn(1, 1, 10, 20), torch.randn(1, 1, 10, 20)
    ref = net.cost_volume(left, right, 5)
    out = (torch.empty(1, 5, 10, 20), torch.empty(1, 5, 10, 20))
    got = net.cost_volume(left, right, 5, out=out)
    assert got[0] is out[0] and got[1] is out[1]
    torch.testing.assert_close(got[0], ref[0])
    torch.testing.assert_close(got[1], ref[1])


def test_batch_equals_per_sample() -> None:
    net = NETS["mccnn_fast"]
    left, right = torch.randn(3, 1, 10, 20), torch.randn(3, 1, 10, 20)
    cl, cr = net.cost_volume(left, right, 6)
    for i in range(3):
        one_l, one_r = net.cost_volume(left[i : i + 1], right[i : i + 1], 6)
        torch.testing.assert_close(cl[i : i + 1], one_l, atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(cr[i : i + 1], one_r, atol=1e-6, rtol=1e-5)


def test_bad_inputs_raise() -> None:
    f = torch.randn(1, 4, 5, 9)
    with pytest.raises(ValueError, match="feat_r"):
        dot_product_cost_volume(f, f[..., :8], 3)
    with pytest.raises(ValueError, match="feat_l"):
        dot_product_cost_volume(f[0], f[0], 3)
    with pytest.raises(ValueError, match="max_disp"):
        dot_product_cost_volume(f, f, 0)
    with pytest.raises(ValueError, match=r"out\[1\]"):
        dot_product_cost_volume(f, f, 3, out=(torch.empty(1, 3, 5, 9), torch.empty(1, 2, 5, 9)))
    with pytest.raises(ValueError, match="2 \\* F"):
        decision_cost_volume(DecisionMLP(3, 4, 1), f, f, 3)
    with pytest.raises(TypeError, match="layers"):
        decision_cost_volume(torch.nn.Linear(8, 1), f, f, 3)
    with pytest.raises(ValueError, match="chunk"):
        decision_cost_volume(DecisionMLP(4, 4, 1), f, f, 3, chunk=0)
    net = NETS["mccnn_fast"]
    with pytest.raises(ValueError, match="right"):
        net.cost_volume(torch.randn(1, 1, 8, 9), torch.randn(1, 1, 8, 10), 3)
    with pytest.raises(ValueError, match="left"):
        net.cost_volume(torch.randn(1, 3, 8, 9), torch.randn(1, 3, 8, 9), 3)
    with pytest.raises(ValueError, match="max_disp"):
        net.cost_volume(torch.randn(1, 1, 8, 9), torch.randn(1, 1, 8, 9), 2.5)


def test_default_size_networks_on_small_images() -> None:
    # the reference configurations, end to end on a small pair (shape and invalid-entry contract)
    for cls in (MCCNNFast, MCCNNAccurate, ResMatchFast):
        net = cls()
        cost_l, cost_r = net.cost_volume(torch.randn(1, 1, 12, 24), torch.randn(1, 1, 12, 24), 6)
        assert cost_l.shape == cost_r.shape == (1, 6, 12, 24)
        assert torch.isfinite(cost_l).all() and torch.isfinite(cost_r).all()
        assert torch.all(cost_l[0, 5, :, :5] == 1)


def test_the_old_import_path_gives_the_same_builders() -> None:
    from stereo_lightning import postprocess
    from stereo_lightning.models import cost_volume, decision_volume
    from stereo_lightning.postprocess import cost_volume as old

    assert set(old.__all__) == set(cost_volume.__all__) | set(decision_volume.__all__)
    for name in old.__all__:
        new = getattr(cost_volume, name, None) or getattr(decision_volume, name)
        assert getattr(old, name) is new is getattr(postprocess, name)
    assert (old.CPU_STEP_BYTES, old.DEVICE_STEP_BYTES) == (cost_volume.CPU_STEP_BYTES, cost_volume.DEVICE_STEP_BYTES)


@pytest.mark.parametrize("symmetric", [False, True])
def test_candidate_volume_scores_the_candidates_like_the_full_volume(symmetric: bool) -> None:
    from stereo_lightning.models.candidate_volume import candidate_decision_cost_volume, candidate_mask

    torch.manual_seed(4)
    mlp = DecisionMLP(6, hidden=10, num_hidden=3)
    fl, fr = torch.randn(2, 6, 7, 19), torch.randn(2, 6, 7, 19)
    full_l, full_r = decision_cost_volume(mlp, fl, fr, 9, symmetric=symmetric)
    every_l, every_r = candidate_decision_cost_volume(mlp, fl, fr, 9, 9, symmetric=symmetric)
    torch.testing.assert_close(every_l, full_l, atol=1e-6, rtol=1e-5)  # every disparity a candidate
    torch.testing.assert_close(every_r, full_r, atol=1e-6, rtol=1e-5)
    cl, cr = candidate_decision_cost_volume(mlp, fl, fr, 9, 3, symmetric=symmetric, fill_value=2.0)
    proxy_l, proxy_r = dot_product_cost_volume(l2_normalize(fl), l2_normalize(fr), 9)
    mask = candidate_mask(proxy_l, proxy_r, 3)
    assert 3 * 7 * 19 <= int(mask[0].sum()) <= 6 * 7 * 19  # a pixel's own 3 plus its partners'
    torch.testing.assert_close(cl[mask], full_l[mask], atol=1e-6, rtol=1e-5)
    valid = torch.ones_like(mask)
    fill_invalid(valid, None, 0.0)
    assert torch.all(cl[valid & ~mask] == 2.0) and torch.all(cl[~valid] == 1.0)
    for d in range(9):  # the right view holds the same pair scores
        torch.testing.assert_close(cr[:, d, :, : 19 - d], cl[:, d, :, d:])
    # each left pixel's own lowest cosine costs are scored, and so are each right pixel's
    top_l = proxy_l.topk(3, dim=1, largest=False).indices
    assert torch.all((mask | ~valid).gather(1, top_l))  # (entries without a partner are never scored)
