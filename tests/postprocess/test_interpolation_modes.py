"""``interpolate="occlusions"`` (the occlusion fill alone) and the accurate Middlebury preset's ``ours`` values."""

from __future__ import annotations

from typing import Any

import pytest
import torch

from stereo_lightning.errors import InputError
from stereo_lightning.postprocess import StereoPipeline, preset_parameters
from stereo_lightning.postprocess.chain_inputs import check_interpolation, interpolation
from stereo_lightning.postprocess.outliers import (
    CORRECT,
    MISMATCH,
    OCCLUSION,
    interpolate_mismatches,
    interpolate_occlusions,
)
from tests.postprocess.test_pipeline import noisy_case, run


def labelled_map(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """A random disparity map with random correct / mismatch / occlusion labels (every kind present)."""
    g = torch.Generator().manual_seed(seed)
    disp = 10 * torch.rand(1, 1, 12, 20, generator=g)
    labels = torch.randint(0, 3, (1, 12, 20), generator=g).to(torch.int8)
    assert {int(v) for v in labels.unique()} == {CORRECT, MISMATCH, OCCLUSION}
    return disp, labels


def test_occlusion_mode_fills_occlusions_and_keeps_mismatches() -> None:
    disp, labels = labelled_map()
    out = interpolation(disp, labels, "occlusions", "torch")
    torch.testing.assert_close(out, interpolate_occlusions(disp, labels))
    mismatch = (labels == MISMATCH)[:, None]
    torch.testing.assert_close(out[mismatch], disp[mismatch])
    occluded = (labels == OCCLUSION)[:, None]
    assert not torch.equal(out[occluded], disp[occluded])
    full = interpolation(disp, labels, True, "torch")
    torch.testing.assert_close(full, interpolate_mismatches(interpolate_occlusions(disp, labels), labels, "torch"))
    assert not torch.equal(full[mismatch], disp[mismatch])
    assert interpolation(disp, labels, False, "torch") is disp


def test_pipeline_occlusion_mode_differs_from_full_interpolation_only_at_mismatches() -> None:
    case = noisy_case()
    base: dict[str, Any] = {"subpixel": False, "median": False, "bilateral": False}
    full = run(StereoPipeline(**base, interpolate=True), case)
    occl = run(StereoPipeline(**base, interpolate="occlusions"), case)
    raw = run(StereoPipeline(**base, interpolate=False), case)
    assert torch.equal(full["labels"], occl["labels"])
    mismatch = (occl["labels"] == MISMATCH)[:, None]
    assert mismatch.any()
    torch.testing.assert_close(occl["disp"][mismatch], raw["disp"][mismatch])
    torch.testing.assert_close(occl["disp"][~mismatch], full["disp"][~mismatch])
    assert not torch.equal(occl["disp"], full["disp"])


@pytest.mark.parametrize("value", ["yes", 1.0, None])
def test_interpolate_rejects_other_values(value: Any) -> None:
    with pytest.raises(InputError, match="interpolate must be true, false or 'occlusions'"):
        StereoPipeline(interpolate=value)


def test_interpolation_needs_the_left_right_check() -> None:
    with pytest.raises(InputError, match="interpolate='occlusions' needs left_right_check"):
        check_interpolation("occlusions", False)
    assert check_interpolation(False, False) is False


def test_accurate_middlebury_ours_departs_from_the_table() -> None:
    ours, parity = preset_parameters("middlebury_accurate"), preset_parameters("middlebury_accurate", "parity")
    assert parity["cbca_iterations_post"] == 16 and parity["interpolate"] is False
    assert "decision_candidates" not in parity
    assert (ours["cbca_iterations_post"], ours["interpolate"], ours["decision_candidates"]) == (4, "occlusions", 8)
    changed = ("cbca_iterations_post", "interpolate", "decision_candidates", "left_right_check", "symmetric_decision")
    assert {k: v for k, v in ours.items() if k not in changed} == {k: v for k, v in parity.items() if k not in changed}
    pipe = StereoPipeline.preset("mb_acrt")
    assert pipe.interpolate == "occlusions" and pipe.decision_candidates == 8 and pipe.cbca_iterations_post == 4
    assert preset_parameters("middlebury_fast")["interpolate"] is True
