"""Tuned post-processing parameters of MC-CNN / λ-ResMatch (Žbontar & LeCun, 2016) as :class:`StereoPipeline` arguments.

Six presets: ``{kitti2012, kitti2015, middlebury}_{fast, accurate}``. ``variant="parity"`` reproduces the reference
code, which for Middlebury processes only the left volume (no left-right check, no interpolation); ``variant="ours"``
(default) turns the check and the interpolation on for Middlebury as well. KITTI is identical in both variants, except
that ``"parity"`` also sets ``symmetric_decision=False`` (the decision network in the reference's left-first order
only, even for weights flagged ``one_sided_decision``; ``docs/pipeline.md``).

The YAML configs spell every value out under ``model.init_args.pipeline`` (so ``--print_config`` shows them);
``tests/test_configs.py`` checks that they match this table.
"""

from __future__ import annotations

from typing import Any, Literal

from stereo_lightning.checks import check_choice
from stereo_lightning.errors import InputError

__all__ = ["PRESETS", "PRESET_NAMES", "PRESET_VARIANTS", "PresetVariant", "canonical_preset_name", "preset_parameters"]

PresetVariant = Literal["ours", "parity"]
#: Accepted values of ``variant``.
PRESET_VARIANTS: tuple[str, ...] = ("ours", "parity")

# Tuned post-processing parameters of MC-CNN, reused unchanged by λ-ResMatch (Shaked & Wolf, CVPR 2017).
# Columns: cbca L1 / tau1, cbca_i1 / cbca_i2, pi1 / pi2, q1 / q2, alpha1 / tau_so, blur.
_TABLE: dict[str, tuple[float, ...]] = {
    #                     L1  tau1  i1  i2  pi1   pi2    q1   q2   alpha1 tau_so sigma t
    "kitti2012_fast": (0, 0.0, 0, 0, 4.0, 55.72, 3.0, 2.5, 1.5, 0.02, 7.74, 5.0),
    "kitti2015_fast": (0, 0.0, 0, 0, 2.3, 18.38, 3.0, 2.0, 1.25, 0.08, 4.64, 5.0),
    "middlebury_fast": (0, 0.0, 0, 0, 2.3, 24.3, 4.0, 2.0, 1.5, 0.08, 6.0, 2.0),
    "kitti2012_accurate": (5, 0.13, 2, 0, 1.32, 24.25, 3.0, 2.0, 2.0, 0.08, 5.99, 6.0),
    "kitti2015_accurate": (5, 0.03, 2, 4, 2.3, 24.25, 3.0, 2.0, 1.75, 0.08, 5.99, 5.0),
    "middlebury_accurate": (14, 0.02, 2, 16, 1.3, 13.9, 4.5, 2.0, 2.75, 0.13, 1.67, 2.0),
}
# ``variant="ours"`` departures from the table, measured on the training scenes of ``../shared/realdata`` (the scenes
# there are at most 741 px wide, half the width MC-CNN tuned its Middlebury values on; ``docs/pipeline.md``): the
# accurate chain runs 4 CBCA passes after SGM instead of 16, fills the occlusions but keeps the mismatched pixels'
# own disparities, and scores the decision network on 8 candidate disparities per pixel and view.
_OURS: dict[str, dict[str, Any]] = {
    "middlebury_accurate": {"cbca_iterations_post": 4, "interpolate": "occlusions", "decision_candidates": 8},
}
_KEYS = (
    "cbca_arm_length",
    "cbca_tau",
    "cbca_iterations_pre",
    "cbca_iterations_post",
    "sgm_penalty_p1",
    "sgm_penalty_p2",
    "sgm_q1",
    "sgm_q2",
    "sgm_alpha1",
    "sgm_tau_so",
    "blur_sigma",
    "blur_threshold",
)
_INT_KEYS = ("cbca_arm_length", "cbca_iterations_pre", "cbca_iterations_post")

#: Parameter dictionaries of the presets (before the variant is applied), by canonical name.
PRESETS: dict[str, dict[str, float | int]] = {
    name: {key: (int(v) if key in _INT_KEYS else float(v)) for key, v in zip(_KEYS, values, strict=True)}
    for name, values in _TABLE.items()
}
#: Canonical preset names.
PRESET_NAMES: tuple[str, ...] = tuple(PRESETS)

_DATASET_ALIASES = {
    "kitti2012": "kitti2012", "kitti12": "kitti2012", "k12": "kitti2012",
    "kitti2015": "kitti2015", "kitti15": "kitti2015", "k15": "kitti2015",
    "middlebury": "middlebury", "mb": "middlebury", "middeval3": "middlebury",
}
_MODE_ALIASES = {"fast": "fast", "accurate": "accurate", "acrt": "accurate"}


def canonical_preset_name(name: str) -> str:
    """``"mb_acrt"``, ``"kitti15-fast"``, ``"middlebury_accurate"`` -> canonical preset name.

    Raises:
        TypeError: ``name`` is not a string.
        ValueError: an unknown name.
    """
    if not isinstance(name, str):
        raise TypeError(f"preset: name must be a string, got {type(name).__name__}")
    key = name.strip().lower().replace("-", "_")
    if key in PRESETS:
        return key
    dataset, _, mode = key.rpartition("_")
    if dataset in _DATASET_ALIASES and mode in _MODE_ALIASES:
        return f"{_DATASET_ALIASES[dataset]}_{_MODE_ALIASES[mode]}"
    raise InputError(
        f"preset: unknown name {name!r}; expected one of {list(PRESET_NAMES)} (aliases: k12/k15/mb, acrt)"
    )


def preset_parameters(name: str, variant: PresetVariant = "ours") -> dict[str, Any]:
    """Constructor arguments of :class:`~stereo_lightning.postprocess.pipeline.StereoPipeline` for a preset.

    Args:
        name: ``{kitti2012, kitti2015, middlebury}_{fast, accurate}`` (aliases ``k12``, ``k15``, ``mb``, ``acrt``).
        variant: ``"parity"``: the reference code's behaviour (Middlebury: left volume only, no left-right check,
            no interpolation, ``symmetric_decision=False``); ``"ours"``: the left-right check and the interpolation
            on every dataset (``symmetric_decision`` left at its ``"auto"`` default), and for
            ``middlebury_accurate`` 4 CBCA passes after SGM, the occlusion fill only (``interpolate="occlusions"``)
            and ``decision_candidates=8`` (``_OURS``).

    Returns:
        A new dict of keyword arguments.

    Raises:
        ValueError: on an unknown name or variant.
    """
    canonical = canonical_preset_name(name)
    check_choice(variant, PRESET_VARIANTS, "variant", "preset")
    params: dict[str, Any] = dict(PRESETS[canonical])
    with_check = variant == "ours" or not canonical.startswith("middlebury")
    params["left_right_check"] = with_check
    params["interpolate"] = with_check
    if variant == "parity":
        params["symmetric_decision"] = False
    else:
        params.update(_OURS.get(canonical, {}))
    return params
