"""The comparison table of the quickstart: every method on ALL and NOC pixels side by side."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from stereo_lightning.baselines import sgbm_disparity
from stereo_lightning.data.datasets import SyntheticStereoDataset
from stereo_lightning.metrics.functional import bad_pixel_rate
from stereo_lightning.tasks.comparison import LABELS, MASKS, METHODS, format_table, mean_scores, score_key


def _rows() -> list[dict[str, object]]:
    rows: list[dict[str, object]] = []
    for index, pair in enumerate(("a", "b")):
        row: dict[str, object] = {"id": pair}
        for rank, method in enumerate(METHODS):
            row[method] = 10.0 + rank + index          # ALL
            row[score_key(method, "noc")] = 1.0 + rank  # NOC
        rows.append(row)
    return rows


def test_table_has_all_and_noc_side_by_side() -> None:
    rows = _rows()
    mean = mean_scores(rows)  # type: ignore[arg-type]
    assert mean["wta"] == pytest.approx(11.5) and mean["wta_noc"] == pytest.approx(2.0)
    table = format_table(rows, mean, 2.0, "two pairs")  # type: ignore[arg-type]
    header = table.splitlines()[2]
    assert header.split(" | ")[1:3] == [f"{LABELS['sgbm']} ALL", f"{LABELS['sgbm']} NOC"]
    assert header.count(" ALL") == header.count(" NOC") == len(METHODS)
    mean_line = table.splitlines()[-1]
    assert mean_line.split(" | ")[1:3] == ["**10.50**", "**1.00**"]
    # a caller that passes only the ALL means still gets the NOC means (from the rows)
    only_all = {m: mean[m] for m in METHODS}
    assert format_table(rows, only_all, 2.0, "two pairs") == table  # type: ignore[arg-type]


def test_compare_pipelines_scores_noc_on_the_generator_mask(tmp_path: Path) -> None:
    """On a synthetic pair NOC is the generator's exact visibility: the rates there differ from ALL."""
    pytest.importorskip("mc_cnn", reason="the pretrained weights come from `pip install --no-deps mccnn==1.4.1`")
    from stereo_lightning.tasks.comparison import compare_pipelines
    from tests.postprocess.gdn_checkpoint import save_gdn_checkpoint

    pair = SyntheticStereoDataset(num_pairs=1, height=48, width=80, max_disp=16, seed=3)[0]
    assert not bool(pair["nonocc"].all())
    gdn = save_gdn_checkpoint(tmp_path / "gdn.ckpt", num_disp=16)
    (row,) = compare_pipelines("mccnn_fast_mb", str(gdn), [pair], str(tmp_path / "out"), threshold=2.0)
    for method in METHODS:
        scores = [row[score_key(method, mask)] for mask in MASKS]
        assert all(0.0 <= s <= 100.0 for s in scores)
    assert any(row[m] != row[score_key(m, "noc")] for m in METHODS)
    # the NOC rate is the bad-2 over the generator's non-occluded pixels (SGBM, which is deterministic)
    sgbm = torch.from_numpy(sgbm_disparity(pair["left"], pair["right"], 16))[None, None]
    expected = 100.0 * float(bad_pixel_rate(sgbm, pair["disp"][None], pair["nonocc"][None], 2.0))
    assert row[score_key("sgbm", "noc")] == pytest.approx(expected)


def test_a_checkpoint_whose_calibration_switched_the_refinement_off_gives_gdn_cr_equal_to_gdn(tmp_path: Path) -> None:
    """The comparison's GDN + CR row applies the checkpoint's calibrated refinement: here ``enabled: False``."""
    pytest.importorskip("mc_cnn", reason="the pretrained weights come from `pip install --no-deps mccnn==1.4.1`")
    from stereo_lightning.postprocess.refinement_calibration import REFINEMENT_KEY
    from stereo_lightning.tasks.comparison import compare_pipelines
    from tests.postprocess.gdn_checkpoint import save_gdn_checkpoint

    pair = SyntheticStereoDataset(num_pairs=1, height=48, width=80, max_disp=16, seed=3)[0]
    path = save_gdn_checkpoint(tmp_path / "gdn.ckpt", num_disp=16)
    content = torch.load(path, map_location="cpu", weights_only=False)
    content[REFINEMENT_KEY] = {"tau_confidence": 0.5, "tau_margin": 0.05, "enabled": False}
    torch.save(content, path)
    (row,) = compare_pipelines("mccnn_fast_mb", str(path), [pair], str(tmp_path / "out"), threshold=2.0)
    for mask in MASKS:
        assert row[score_key("gdn_cr", mask)] == row[score_key("gdn", mask)]
