"""Pretrained MC-CNN weights: the CNES ``mccnn`` package's, and those trained here and shipped in this package.

The weights this project trained (:data:`SHIPPED_WEIGHTS`: ``sl_fast_mb``, provenance in docs/pretrained.md) lie in
``stereo_lightning/models/weights/`` as small self-describing files (:func:`save_matching_weights`,
:func:`load_matching_weights`: the architecture, the state dict and the provenance); they need no other package.

The ``mccnn`` 1.4.1 wheel (Apache-2.0, Centre National d'Études Spatiales) ships MC-CNN networks trained on
Middlebury (``mb``) and on the IEEE GRSS Data Fusion Contest satellite pairs (``dfc``). Its heavy dependencies
(numba, rasterio, onnxruntime, ...) are not needed to read the weights::

    pip install --no-deps mccnn==1.4.1

The checkpoints hold ``{"model": state_dict, "optimizer": ..., ...}`` with the layout of the package's
``FastMcCnn`` / ``AccMcCnn`` modules: ``conv_blocks`` is an ``nn.Sequential`` whose even entries are the 3×3
convolutions (odd entries are ReLUs) and ``fl_blocks`` holds the accurate decision network (even entries are the
``nn.Linear`` layers, then ReLU, and a final sigmoid). :func:`convert_mccnn_state_dict` maps them to our names::

    conv_blocks.{2i}.{weight,bias}  ->  convs.{i}.{weight,bias}
    fl_blocks.{2j}.{weight,bias}    ->  decision.layers.{j}.{weight,bias}   (last layer negated, see below)

Conventions of the package that our networks reproduce:

* **Input**: one gray channel, each image standardised on its own, ``(x - mean) / std``. The package uses the
  population standard deviation; :func:`~stereo_lightning.data.transforms.normalize_image` uses the unbiased one,
  a relative difference of ``1 / (2 N)`` for ``N`` pixels (below ``1e-5`` for every image of 0.1 Mpx or more).
* **Fast**: ReLU after every convolution except the last, L2 normalisation, cost ``-<û_L, û_R>``: identical
  to :class:`MCCNNFast`. The package normalises with ``x / max(|x|, 1e-12)`` and our networks with
  ``x / sqrt(|x|² + 1e-5)``; for the Middlebury weights the descriptor norms are large enough that the costs
  agree to ~1e-6 (measured in the tests).
* **Accurate**: ReLU after every convolution including the last, ``concat(u_L, u_R)`` (left first), three
  ``Linear + ReLU`` layers of 384 units, ``Linear -> 1`` and a sigmoid. The package was trained with target 1 for
  a *matching* pair (BCE), so its sigmoid is a similarity ``s`` and its cost is ``-s``. Our decision head outputs
  a logit whose sigmoid is a *cost* (target 0 for a match), so the output layer is negated:
  ``sigmoid(-z) = 1 - s``. Our accurate cost is therefore exactly the package's cost plus 1 (same ordering,
  values in ``[0, 1]``, and our fill value 1 for pixels without a partner stays the maximum cost).
* **One-sided negatives**: the package's training generators draw the negative right patch at
  ``x - d + U(neg_low, neg_high)``, always on the side of the smaller disparities, so the accurate cost at
  ``d + 1`` is nearly that at ``d``; the loaded accurate networks are flagged ``one_sided_decision`` and the
  pipeline scores them in both input orders by default (``StereoPipeline(symmetric_decision="auto")``).
* **Borders**: the package runs its convolutions unpadded (descriptors of ``(H - 10, W - 10)`` for 5 layers) and
  fills disparities without a partner pixel with NaN; our full-image tower zero-pads every convolution, so the
  costs agree wherever the 11×11 window lies inside both images, and the package's NaN entries are 1 here.
* **Disparity sign**: the package scores ``disp in [disp_min, disp_max] <= 0`` with the right pixel at
  ``x + disp``; our left volume ``C_L[d]`` is its ``disp = -d`` plane.
"""

from __future__ import annotations

import importlib.resources
import importlib.util
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import torch
from torch import Tensor

from stereo_lightning.errors import InputError, MissingFileError
from stereo_lightning.models.matching.mccnn import MCCNNAccurate, MCCNNFast

__all__ = [
    "MCCNN_PACKAGE",
    "MCCNN_PIP_HINT",
    "SHIPPED_FORMAT",
    "SHIPPED_WEIGHTS",
    "convert_mccnn_state_dict",
    "load_matching_weights",
    "load_mccnn_pretrained",
    "matching_weights_provenance",
    "mccnn_weights_path",
    "save_matching_weights",
    "shipped_weights_path",
]

MCCNN_PACKAGE = "mc_cnn"
"""Import name of the CNES ``mccnn`` distribution."""
MCCNN_PIP_HINT = "pip install --no-deps mccnn==1.4.1"
"""How to install the weights without the package's heavy dependencies."""

Variant = Literal["fast", "accurate"]
TrainingSet = Literal["mb", "dfc"]

_WEIGHT_FILES: dict[tuple[str, str], str] = {
    ("fast", "mb"): "mc_cnn_fast_mb_weights.pt",
    ("accurate", "mb"): "mc_cnn_accurate_mb_weights.pt",
    ("fast", "dfc"): "mc_cnn_fast_data_fusion_contest.pt",
    ("accurate", "dfc"): "mc_cnn_accurate_data_fusion_contest.pt",
}
_VARIANTS = ("fast", "accurate")
_DATASETS = ("mb", "dfc")
_KEY = re.compile(r"^(conv_blocks|fl_blocks)\.(\d+)\.(weight|bias)$")


def _check_variant(variant: object, fn: str) -> None:
    if variant not in _VARIANTS:
        raise InputError(f"{fn}: variant must be one of {_VARIANTS}, got {variant!r}")


def mccnn_weights_path(variant: Variant, dataset: TrainingSet = "mb") -> Path:
    """Path of a weight file shipped in the installed ``mccnn`` package (nothing is downloaded).

    Args:
        variant: ``"fast"`` or ``"accurate"``.
        dataset: training set of the weights: ``"mb"`` (Middlebury, the default) or ``"dfc"`` (Data Fusion
            Contest satellite images).

    Returns:
        The absolute path of the ``.pt`` file inside the package.

    Raises:
        ValueError: on an unknown ``variant`` or ``dataset``.
        ModuleNotFoundError: if the ``mc_cnn`` package is not installed (the message gives the pip command).
        FileNotFoundError: if the package is installed but lacks the file (another version, or not unpacked
            on the file system).
    """
    fn = "mccnn_weights_path"
    _check_variant(variant, fn)
    if dataset not in _DATASETS:
        raise InputError(f"{fn}: dataset must be one of {_DATASETS}, got {dataset!r}")
    if importlib.util.find_spec(MCCNN_PACKAGE) is None:
        raise ModuleNotFoundError(
            f"{fn}: the pretrained MC-CNN weights come from the CNES 'mccnn' package (import name "
            f"{MCCNN_PACKAGE!r}), which is not installed; install it with `{MCCNN_PIP_HINT}`",
            name=MCCNN_PACKAGE,
        )
    name = _WEIGHT_FILES[(variant, dataset)]
    resource = importlib.resources.files(MCCNN_PACKAGE).joinpath("weights").joinpath(name)
    path = Path(str(resource))
    if not isinstance(resource, Path) or not path.is_file():
        raise MissingFileError(
            f"{fn}: the installed {MCCNN_PACKAGE!r} package has no weight file {name} on the file system "
            f"(looked at {path}); install the expected version with `{MCCNN_PIP_HINT}`"
        )
    return path


def _indexed(entries: dict[int, dict[str, Tensor]], prefix: str) -> list[dict[str, Tensor]]:
    """Layers sorted by Sequential index; the indices must be 0, 2, 4, ... (a ReLU between parametric layers)."""
    indices = sorted(entries)
    expected = list(range(0, 2 * len(indices), 2))
    if indices != expected:
        raise InputError(
            f"{prefix} layers sit at Sequential indices {indices}, expected {expected} "
            "(one parametric layer followed by one ReLU, as in the mccnn modules)"
        )
    layers = []
    for i in indices:
        missing = {"weight", "bias"} - set(entries[i])
        if missing:
            raise InputError(f"{prefix}.{i} has no {sorted(missing)}")
        layers.append(entries[i])
    return layers


def convert_mccnn_state_dict(
    state: Mapping[str, Any],
) -> tuple[Literal["fast", "accurate"], dict[str, int], dict[str, Tensor]]:
    """Map an ``mccnn`` checkpoint to the state dict of our MC-CNN classes.

    The architecture is read off the tensor shapes: the number of convolutions, input channels and feature maps
    from ``conv_blocks``; the presence, depth and width of the decision network from ``fl_blocks``. ReLUs carry no
    parameters; their placement follows the package's modules (fast: none after the last convolution, accurate:
    one after every convolution), which is what :class:`MCCNNFast` and :class:`MCCNNAccurate` do. The output
    layer of the decision network is negated so that ``sigmoid(logit)`` is a cost (see the module docstring).

    Args:
        state: a checkpoint ``{"model": state_dict, ...}`` as saved by ``mccnn``, or the bare ``state_dict``;
            keys prefixed by ``module.`` (``DataParallel``) are accepted.

    Returns:
        ``(kind, kwargs, our_state)``: ``kind`` is ``"fast"`` or ``"accurate"``; ``kwargs`` the constructor
        arguments of :class:`MCCNNFast` (``in_channels``, ``num_layers``, ``num_features``) or
        :class:`MCCNNAccurate` (plus ``fc_layers``, ``fc_units``); ``our_state`` a new ``state_dict`` with our
        key names (the tensors are copies).

    Raises:
        TypeError: if ``state`` is not a mapping of tensors.
        ValueError: on any key that matches no layer of the mapping, a missing weight or bias, non-consecutive
            layers, or a tensor of unexpected shape (the message names the key).
    """
    if not isinstance(state, Mapping):
        raise TypeError(f"expected a state dict (mapping), got {type(state).__name__}")
    if "model" in state and isinstance(state["model"], Mapping):
        state = state["model"]
    if any(isinstance(k, str) and k.startswith("module.") for k in state):
        state = {k.removeprefix("module.") if isinstance(k, str) else k: v for k, v in state.items()}
    if not state:
        raise InputError("the state dict is empty")

    blocks: dict[str, dict[int, dict[str, Tensor]]] = {"conv_blocks": {}, "fl_blocks": {}}
    unmatched = []
    for key, value in state.items():
        match = _KEY.match(key) if isinstance(key, str) else None
        if match is None:
            unmatched.append(key)
            continue
        if not isinstance(value, Tensor) or not value.is_floating_point():
            raise TypeError(f"{key} must be a floating-point tensor, got {type(value).__name__}")
        group, index, param = match.group(1), int(match.group(2)), match.group(3)
        blocks[group].setdefault(index, {})[param] = value
    if unmatched:
        raise InputError(
            f"unmatched key(s) {unmatched}: an MC-CNN checkpoint holds only conv_blocks.<i>.weight/bias and "
            "fl_blocks.<i>.weight/bias"
        )
    if not blocks["conv_blocks"]:
        raise InputError("no conv_blocks.<i>.weight found: not an MC-CNN checkpoint")

    ours: dict[str, Tensor] = {}
    convs = _indexed(blocks["conv_blocks"], "conv_blocks")
    first = convs[0]["weight"]
    if first.dim() != 4 or tuple(first.shape[-2:]) != (3, 3):
        raise InputError(f"conv_blocks.0.weight must be (F, C, 3, 3), got {tuple(first.shape)}")
    in_channels, num_features = int(first.shape[1]), int(first.shape[0])
    for i, layer in enumerate(convs):
        c_in = in_channels if i == 0 else num_features
        _expect(layer["weight"], (num_features, c_in, 3, 3), f"conv_blocks.{2 * i}.weight")
        _expect(layer["bias"], (num_features,), f"conv_blocks.{2 * i}.bias")
        ours[f"convs.{i}.weight"] = layer["weight"].detach().clone()
        ours[f"convs.{i}.bias"] = layer["bias"].detach().clone()
    kwargs = {"in_channels": in_channels, "num_layers": len(convs), "num_features": num_features}
    if not blocks["fl_blocks"]:
        return "fast", kwargs, ours

    fcs = _indexed(blocks["fl_blocks"], "fl_blocks")
    if len(fcs) < 2:
        raise InputError(f"fl_blocks must hold >= 2 linear layers (hidden + output), got {len(fcs)}")
    fc_units = int(fcs[0]["weight"].shape[0]) if fcs[0]["weight"].dim() == 2 else -1
    for j, layer in enumerate(fcs):
        last = j == len(fcs) - 1
        n_in = 2 * num_features if j == 0 else fc_units
        n_out = 1 if last else fc_units
        _expect(layer["weight"], (n_out, n_in), f"fl_blocks.{2 * j}.weight")
        _expect(layer["bias"], (n_out,), f"fl_blocks.{2 * j}.bias")
        # The package's sigmoid is a similarity (BCE target 1 = match); ours is a cost: sigmoid(-z) = 1 - s.
        sign = -1.0 if last else 1.0
        ours[f"decision.layers.{j}.weight"] = layer["weight"].detach().clone() * sign
        ours[f"decision.layers.{j}.bias"] = layer["bias"].detach().clone() * sign
    kwargs.update(fc_layers=len(fcs) - 1, fc_units=fc_units)
    return "accurate", kwargs, ours


def _expect(t: Tensor, shape: tuple[int, ...], key: str) -> None:
    if tuple(t.shape) != shape:
        raise InputError(f"{key} has shape {tuple(t.shape)}, expected {shape}")


def load_mccnn_pretrained(
    variant: Variant,
    path: str | Path | None = None,
    map_location: str | torch.device = "cpu",
    *,
    dataset: TrainingSet = "mb",
) -> MCCNNFast | MCCNNAccurate:
    """Build an MC-CNN network with pretrained ``mccnn`` weights.

    Example:
        >>> from stereo_lightning.data.transforms import normalize_image, to_gray
        >>> net = load_mccnn_pretrained("fast")  # doctest: +SKIP
        >>> left, right = (normalize_image(to_gray(sample[k]))[None] for k in ("left", "right"))  # doctest: +SKIP
        >>> cost_left, cost_right = net.cost_volume(left, right, sample["max_disp"])  # doctest: +SKIP

    Args:
        variant: ``"fast"`` (:class:`MCCNNFast`) or ``"accurate"`` (:class:`MCCNNAccurate`); must match the
            architecture stored in the file.
        path: a checkpoint in the ``mccnn`` format; default: the file shipped in the installed package
            (:func:`mccnn_weights_path`).
        map_location: device of the returned network.
        dataset: training set of the shipped weights used when ``path`` is ``None`` (``"mb"`` or ``"dfc"``).

    Returns:
        The network, in eval mode, on ``map_location``; the input is a 1-channel gray image normalised by
        :func:`~stereo_lightning.data.transforms.normalize_image`.

    Raises:
        ValueError: on an unknown ``variant``, a file that is not a readable checkpoint, an unmatched key or
            shape, or a file holding the other variant (each message names the file).
        FileNotFoundError: if ``path`` does not exist.
        ModuleNotFoundError: if ``path`` is ``None`` and ``mccnn`` is not installed.
    """
    fn = "load_mccnn_pretrained"
    _check_variant(variant, fn)
    file = mccnn_weights_path(variant, dataset) if path is None else Path(path)
    if not file.is_file():
        raise MissingFileError(f"{fn}: weight file {file} not found")
    try:
        checkpoint = torch.load(file, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises pickle, zip and runtime errors for foreign files
        raise InputError(f"{fn}: {file} is not a readable PyTorch checkpoint ({type(err).__name__}: {err})") from err
    try:
        kind, kwargs, state = convert_mccnn_state_dict(checkpoint)
    except (TypeError, ValueError) as err:
        raise InputError(f"{fn}: {file} is not an mccnn MC-CNN checkpoint: {err}") from err
    if kind != variant:
        raise InputError(f"{fn}: {file} holds MC-CNN-{kind} weights, but variant={variant!r} was requested")
    net: MCCNNFast | MCCNNAccurate = MCCNNFast(**kwargs) if kind == "fast" else MCCNNAccurate(**kwargs)
    target = net.state_dict()
    missing = sorted(set(target) - set(state))
    extra = sorted(set(state) - set(target))
    wrong = [k for k in target if k in state and state[k].shape != target[k].shape]
    if missing or extra or wrong:
        raise InputError(
            f"{fn}: {file}: the mapped weights do not fit {type(net).__name__}({kwargs}): missing {missing}, "
            f"unexpected {extra}, wrong shape {wrong}"
        )
    net.load_state_dict(state, strict=True)
    net.one_sided_decision = kind == "accurate"  # the package draws its negatives at x - d + U(neg_low, neg_high)
    return net.to(map_location).eval()


# ------------------------------------------------------------------------------------------- weights shipped here
SHIPPED_FORMAT = "stereo_lightning.matching_weights/1"
"""The ``format`` entry of a weight file of :func:`save_matching_weights` (a ``torch.save`` dict)."""

#: The pretrained names whose weights ship inside this package (``stereo_lightning/models/weights/<name>.pt``):
#: trained by this project's ``fit`` (docs/pretrained.md), read without the ``mccnn`` package.
SHIPPED_WEIGHTS: dict[str, str] = {"sl_fast_mb": "sl_fast_mb.pt"}

_ARCHITECTURES: dict[str, type[MCCNNFast] | type[MCCNNAccurate]] = {"MCCNNFast": MCCNNFast,
                                                                      "MCCNNAccurate": MCCNNAccurate}
_ARCHITECTURE_ARGS = {"MCCNNFast": ("in_channels", "num_layers", "num_features"),
                      "MCCNNAccurate": ("in_channels", "num_layers", "num_features", "fc_layers", "fc_units")}


def shipped_weights_path(name: str) -> Path:
    """Path of the weight file of a pretrained name shipped in this package (:data:`SHIPPED_WEIGHTS`).

    Raises:
        InputError: ``name`` is not a shipped name.
        MissingFileError: the package was installed without the file (its package data).
    """
    if name not in SHIPPED_WEIGHTS:
        raise InputError(f"shipped_weights_path: {name!r} is not a pretrained name shipped in stereo_lightning "
                         f"(shipped: {', '.join(SHIPPED_WEIGHTS)})")
    resource = importlib.resources.files("stereo_lightning.models").joinpath("weights").joinpath(SHIPPED_WEIGHTS[name])
    path = Path(str(resource))
    if not isinstance(resource, Path) or not path.is_file():
        raise MissingFileError(f"shipped_weights_path: the weight file of {name!r} is missing from the installed "
                               f"package (looked at {path}); reinstall stereo-lightning with its package data")
    return path


def save_matching_weights(network: MCCNNFast | MCCNNAccurate, path: str | Path,
                          provenance: Mapping[str, str | int | float]) -> Path:
    """Write ``network``'s weights as a small self-describing file that :func:`load_matching_weights` reads.

    The file is a ``torch.save`` dict of plain entries only (readable with ``weights_only=True``): ``format``
    (:data:`SHIPPED_FORMAT`), ``architecture`` (the class name), ``init_args`` (its constructor arguments),
    ``one_sided_decision``, ``state_dict`` (float32 tensors on the CPU) and ``provenance`` (where the weights come
    from: base weights, data, command, commit, validation numbers). Written atomically.

    Args:
        network: an :class:`MCCNNFast` or :class:`MCCNNAccurate`.
        path: the file to write.
        provenance: plain facts about the weights, kept in the file.

    Returns:
        ``path`` as a :class:`Path`.
    """
    from stereo_lightning.files import atomic_path

    kind = type(network).__name__
    if kind not in _ARCHITECTURES:
        raise InputError(f"save_matching_weights: only {', '.join(_ARCHITECTURES)} networks are supported, "
                         f"got {kind}")
    init_args = {key: int(_architecture_value(network, key)) for key in _ARCHITECTURE_ARGS[kind]}
    bad = {k: type(v).__name__ for k, v in provenance.items() if not isinstance(v, (str, int, float))}
    if bad:
        raise InputError(f"save_matching_weights: provenance values must be str, int or float, got {bad}")
    content = {
        "format": SHIPPED_FORMAT,
        "architecture": kind,
        "init_args": init_args,
        "one_sided_decision": bool(getattr(network, "one_sided_decision", False)),
        "state_dict": {k: v.detach().to("cpu", torch.float32).clone() for k, v in network.state_dict().items()},
        "provenance": dict(provenance),
    }
    target = Path(path)
    with atomic_path(target) as tmp:
        torch.save(content, tmp)
    return target


def _architecture_value(network: MCCNNFast | MCCNNAccurate, key: str) -> int:
    """One constructor argument of an MC-CNN network, read off its layers."""
    first = network.convs[0]
    assert isinstance(first, torch.nn.Conv2d)
    if key == "in_channels":
        return int(first.in_channels)
    if key == "num_features":
        return int(first.out_channels)
    if key == "num_layers":
        return len(network.convs)
    layers = network.decision.layers  # type: ignore[union-attr]
    if key == "fc_layers":
        return len(layers) - 1
    hidden = layers[0]
    assert isinstance(hidden, torch.nn.Linear)
    return int(hidden.out_features)  # fc_units


def load_matching_weights(path: str | Path, map_location: str | torch.device = "cpu") -> MCCNNFast | MCCNNAccurate:
    """The network of a weight file written by :func:`save_matching_weights`, in eval mode.

    Raises:
        MissingFileError: no such file.
        InputError: not a readable ``torch.save`` file, or not one of this format (a training checkpoint, an
            ``mccnn`` file, other keys or shapes); the message names the file.
    """
    fn = "load_matching_weights"
    file = Path(path)
    content = _read_weight_file(file, fn)
    kind = content.get("architecture")
    if kind not in _ARCHITECTURES:
        raise InputError(f"{fn}: {file} holds an unknown architecture {kind!r} (known: {', '.join(_ARCHITECTURES)})")
    init_args = content.get("init_args")
    if not isinstance(init_args, dict) or sorted(init_args) != sorted(_ARCHITECTURE_ARGS[kind]):
        raise InputError(f"{fn}: {file}: init_args {init_args!r} are not those of {kind} "
                         f"({', '.join(_ARCHITECTURE_ARGS[kind])})")
    net: MCCNNFast | MCCNNAccurate = _ARCHITECTURES[kind](**init_args)
    state = content.get("state_dict")
    if not isinstance(state, dict):
        raise InputError(f"{fn}: {file} has no state_dict")
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as err:  # torch lists the missing, unexpected and mis-shaped keys over several lines
        detail = " ".join(line.strip() for line in str(err).splitlines() if line.strip())
        raise InputError(f"{fn}: {file}: the weights do not fit {kind}({init_args}): {detail[:300]}") from err
    net.one_sided_decision = bool(content.get("one_sided_decision", False))
    return net.to(map_location).eval()


def _read_weight_file(file: Path, fn: str) -> dict[str, Any]:
    """The dict of a weight file of :func:`save_matching_weights`, or one :class:`InputError` line naming it."""
    if not file.is_file():
        raise MissingFileError(f"{fn}: weight file {file} not found")
    try:
        content = torch.load(file, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises pickle, zip and runtime errors for foreign files
        first = str(err).strip().splitlines()
        raise InputError(f"{fn}: {file} is not a readable PyTorch weight file ({type(err).__name__}: "
                         f"{first[0] if first else ''})") from err
    if not isinstance(content, dict) or content.get("format") != SHIPPED_FORMAT:
        found = content.get("format") if isinstance(content, dict) else type(content).__name__
        raise InputError(f"{fn}: {file} is not a stereo_lightning weight file (format {found!r}, expected "
                         f"{SHIPPED_FORMAT!r}; a training checkpoint goes to --model.checkpoint)")
    return content


def matching_weights_provenance(path: str | Path) -> dict[str, str | int | float]:
    """The ``provenance`` entry of a weight file of :func:`save_matching_weights`."""
    return dict(_read_weight_file(Path(path), "matching_weights_provenance").get("provenance") or {})
