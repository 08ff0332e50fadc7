"""Confidence evaluation: per-map scores against hand-computed values, means, the table and one real run."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from stereo_lightning.data.datasets.synthetic import SyntheticStereoDataset
from stereo_lightning.models import MCCNNFast
from stereo_lightning.postprocess import StereoPipeline
from stereo_lightning.tools.confidence import (
    CLASSIC_MEASURES,
    confidence_maps,
    evaluate_pair,
    format_confidence_table,
    score_confidence,
    summarize,
)


def _case(seed: int = 0, n: int = 400) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    target = torch.rand(1, 1, 20, n // 20, generator=g) * 30
    error = torch.rand(target.shape, generator=g) * 8
    disp = target + error
    valid = torch.rand(target.shape, generator=g) > 0.1
    return disp, target, valid, error


def test_score_confidence_perfect_and_reversed() -> None:
    disp, target, valid, error = _case()
    best = score_confidence(-error, disp, target, valid, threshold=3.0)
    worst = score_confidence(error, disp, target, valid, threshold=3.0)
    wrong = (error > 3.0) & valid
    rate = float(wrong.sum()) / float(valid.sum())
    assert best["error_rate"] == pytest.approx(rate)
    assert best["roc_auc"] == pytest.approx(1.0)
    assert worst["roc_auc"] == pytest.approx(0.0)
    # the discrete optimum lies within 2.5 % of eps of the closed form (metrics.confidence docstring)
    assert abs(best["sparsification_auc"] - best["optimal_auc"]) < 0.025 * rate + 1e-9
    assert worst["sparsification_auc"] > best["sparsification_auc"]
    assert len(best["curve"]) == 20 and best["curve"][-1] == pytest.approx(rate)


def test_score_confidence_matches_a_plain_reference() -> None:
    disp, target, valid, error = _case(seed=3)
    conf = torch.randn(disp.shape, generator=torch.Generator().manual_seed(5))
    got = score_confidence(conf, disp, target, valid, threshold=2.0)
    c, e = conf[valid].numpy(), (error[valid] > 2.0).numpy()
    correct, wrong = c[~e], c[e]
    pairs = (correct[:, None] > wrong[None, :]).sum() + 0.5 * (correct[:, None] == wrong[None, :]).sum()
    assert got["roc_auc"] == pytest.approx(pairs / (len(correct) * len(wrong)))
    order = np.argsort(-c, kind="stable")
    for i, fraction in enumerate(np.arange(1, 21) / 20):
        k = max(1, int(np.floor(fraction * len(c) + 0.5)))
        assert got["curve"][i] == pytest.approx(e[order[:k]].mean())


def test_score_confidence_rejects_mismatched_shapes() -> None:
    disp, target, valid, _ = _case()
    with pytest.raises(ValueError, match="must have one shape"):
        score_confidence(torch.zeros(3), disp, target, valid)


def test_summarize_skips_nan_and_formats() -> None:
    disp, target, valid, error = _case()
    good = score_confidence(-error, disp, target, valid)
    empty = score_confidence(-error, disp, target, torch.zeros_like(valid))
    assert math.isnan(empty["roc_auc"]) and math.isnan(empty["error_rate"])
    rows = [{"measures": {"msm": good}}, {"measures": {"msm": empty}}]
    summary = summarize(rows, ["msm", "lrd"])
    assert list(summary) == ["msm"] and summary["msm"]["images"] == 2
    assert summary["msm"]["roc_auc"] == pytest.approx(good["roc_auc"])
    table = format_confidence_table(summary, "t")
    assert "| ROC-AUC (↑) | 1.000 |" in table and "MSM" in table


def test_confidence_maps_shapes_and_wta() -> None:
    cost = torch.rand(1, 6, 5, 7, generator=torch.Generator().manual_seed(0))
    disp, maps = confidence_maps(cost, cost.flip(-1))
    assert torch.equal(disp, cost.argmin(1, keepdim=True).float())
    assert set(maps) == set(CLASSIC_MEASURES)
    assert all(m.shape == (1, 1, 5, 7) for m in maps.values())
    assert "lrd" not in confidence_maps(cost, None)[1]
    with pytest.raises(ValueError, match="unknown measure"):
        confidence_maps(cost, None, ["bogus"])


def test_evaluate_pair_end_to_end() -> None:
    sample = SyntheticStereoDataset(num_pairs=1, height=32, width=48, max_disp=8, seed=1)[0]
    network = MCCNNFast(in_channels=3, num_layers=2, num_features=8).eval()
    row = evaluate_pair(network, StereoPipeline.preset("middlebury_fast"), sample, threshold=1.0)
    assert row["id"] == sample["id"]
    assert set(row["measures"]) == set(CLASSIC_MEASURES)
    for scores in row["measures"].values():
        assert 0.0 <= scores["roc_auc"] <= 1.0
        assert scores["optimal_auc"] <= scores["sparsification_auc"] + 1e-9


def test_evaluate_pair_scores_the_gdn_measures() -> None:
    from stereo_lightning.models.gdn import GlobalDisparityNetwork
    from stereo_lightning.postprocess.gdn import GDNSelector

    sample = SyntheticStereoDataset(num_pairs=1, height=32, width=48, max_disp=8, seed=1)[0]
    network = MCCNNFast(in_channels=3, num_layers=2, num_features=8).eval()
    gdn = GDNSelector.from_network(GlobalDisparityNetwork(10, precision="fp32").eval())
    row = evaluate_pair(network, StereoPipeline.preset("middlebury_fast"), sample, gdn, threshold=1.0)
    assert list(row["measures"])[:2] == ["ref", "prob"]
    assert set(row["measures"]) == {"ref", "prob", *CLASSIC_MEASURES}
    # every measure of one map shares its error rate; the GDN's map is another one than WTA's
    assert row["measures"]["ref"]["error_rate"] == row["measures"]["prob"]["error_rate"]
    assert row["measures"]["msm"]["error_rate"] == row["measures"]["lrd"]["error_rate"]


def test_evaluate_pair_scores_all_and_noc_side_by_side() -> None:
    sample = SyntheticStereoDataset(num_pairs=1, height=32, width=48, max_disp=8, seed=1)[0]
    assert not bool(sample["nonocc"].all())
    torch.manual_seed(0)
    network = MCCNNFast(in_channels=3, num_layers=2, num_features=8).eval()
    pipeline = StereoPipeline.preset("middlebury_fast")
    both = evaluate_pair(network, pipeline, sample, threshold=1.0, mask="both")
    for mask, field in (("all", "measures"), ("noc", "measures_noc")):
        alone = evaluate_pair(network, pipeline, sample, threshold=1.0, mask=mask)  # type: ignore[arg-type]
        for name, scores in alone["measures"].items():
            assert both[field][name]["roc_auc"] == pytest.approx(scores["roc_auc"])
            assert both[field][name]["error_rate"] == pytest.approx(scores["error_rate"])
    assert both["measures"]["msm"]["error_rate"] != both["measures_noc"]["msm"]["error_rate"]
    rows = [both]
    table = format_confidence_table(summarize(rows, CLASSIC_MEASURES), "t",
                                    summarize(rows, CLASSIC_MEASURES, "measures_noc"))
    lines = table.splitlines()
    assert [line.split(" |")[0] for line in lines[4:6]] == ["| ROC-AUC ALL (↑)", "| ROC-AUC NOC (↑)"]
    assert sum("NOC" in line for line in lines) == 4
