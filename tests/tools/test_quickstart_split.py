"""The scored pairs of the quickstart and of configs/gdn_realdata.yaml never train or validate, nor their siblings."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
import yaml

from stereo_lightning.data.splits import REALDATA_VAL_IDS
from stereo_lightning.tools.quickstart import HELD_OUT

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _stem(scene: str) -> str:
    """The scene of an id without its dataset prefix, index and variant: ``mbe3q_pianol`` -> ``piano``."""
    name = re.sub(r"\d+$", "", scene.split("_", 1)[1])
    return re.sub(r"(?<=[a-z]{4})[le]$", "", name) if scene.startswith("mbe3q_") else name


def _data(config: str) -> dict[str, Any]:
    spec = yaml.safe_load((CONFIGS / config).read_text())
    data: dict[str, Any] = spec["data"]["init_args"]
    return data


def test_stem_groups_siblings() -> None:
    assert {_stem(s) for s in ("mb2006t3_cloth1", "mb2006h_cloth3")} == {"cloth"}
    assert [_stem(s) for s in ("mbe3q_pianol", "mbe3q_piano", "mbe3q_motorcyclee", "mb2014q_motorcycle")] == \
        ["piano", "piano", "motorcycle", "motorcycle"]


@pytest.mark.parametrize(("config", "scored"), [("quickstart/gdn.yaml", HELD_OUT),
                                                ("gdn_realdata.yaml", REALDATA_VAL_IDS),
                                                ("gdn3d_realdata.yaml", REALDATA_VAL_IDS)])
def test_scored_scenes_and_their_siblings_neither_train_nor_validate(config: str, scored: tuple[str, ...]) -> None:
    data = _data(config)
    used = [*data["train_ids"], *data["val_ids"]]
    assert not {_stem(s) for s in scored} & {_stem(s) for s in used}
    assert not set(data["train_ids"]) & set(data["val_ids"])


def test_the_quickstart_scores_the_realdata_validation_scenes_it_holds_out() -> None:
    assert set(HELD_OUT) <= set(REALDATA_VAL_IDS)
