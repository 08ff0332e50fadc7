"""The OpenCV SGBM baseline (stereo_lightning.baselines) and the pipeline comparison of the quickstart."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from stereo_lightning.baselines import sgbm_disparity
from stereo_lightning.data.datasets import SyntheticStereoDataset
from stereo_lightning.errors import InputError
from stereo_lightning.tools.sgbm import sgbm


@pytest.fixture(scope="module")
def pair() -> dict:
    return SyntheticStereoDataset(num_pairs=1, height=48, width=80, max_disp=16, seed=3)[0]


@pytest.mark.parametrize(("options", "message"), [
    ({"block_size": 4}, r"sgbm_disparity: block_size must be odd and positive, got 4"),
    ({"block_size": 0}, r"block_size must be odd and positive, got 0"),
    ({"mode": "fast"}, r"sgbm_disparity: mode must be .*'hh'.*got 'fast'"),
    ({"max_disp": 0}, r"sgbm_disparity: max_disp must be a positive int, got 0"),
])
def test_bad_settings_are_input_errors(pair: dict, options: dict, message: str) -> None:
    args = {"max_disp": 16, **options}
    with pytest.raises(InputError, match=message):
        sgbm_disparity(pair["left"], pair["right"], **args)


def test_pairs_of_different_sizes_are_input_errors(pair: dict) -> None:
    with pytest.raises(InputError, match=r"sizes differ"):
        sgbm_disparity(pair["left"], pair["right"][:, :, :-8], 16)


def test_the_tool_checks_its_settings_before_reading_any_pair(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"^sgbm: block_size must be odd and positive, got 6"):
        sgbm(manifest=str(tmp_path / "nowhere.json"), block_size=6)


def test_compare_pipelines_scores_every_method(pair: dict, tmp_path: Path) -> None:
    """SGBM, WTA, GDN and GDN + CR on one pair: a bad-N percentage each, and the pair's picture."""
    pytest.importorskip("mc_cnn", reason="the pretrained weights come from `pip install --no-deps mccnn==1.4.1`")
    from stereo_lightning.tasks.comparison import METHODS, compare_pipelines, format_table
    from tests.postprocess.gdn_checkpoint import save_gdn_checkpoint

    gdn = save_gdn_checkpoint(tmp_path / "gdn.ckpt", num_disp=16)
    rows = compare_pipelines("mccnn_fast_mb", str(gdn), [pair], str(tmp_path / "out"), threshold=2.0)
    (row,) = rows
    assert row["id"] == pair["id"] and all(0.0 <= row[m] <= 100.0 for m in METHODS)
    assert (tmp_path / "out" / f"{pair['id']}.png").is_file()
    table = format_table(rows, {m: float(np.mean([r[m] for r in rows])) for m in METHODS}, 2.0, "one pair")
    assert "| **mean** |" in table and "OpenCV SGBM" in table
