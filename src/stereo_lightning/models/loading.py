"""Where a network's weights come from: the pretrained CNES weights or a training checkpoint.

:func:`build_network` resolves the ``network`` / ``checkpoint`` / ``pretrained`` arguments of
:class:`~stereo_lightning.tasks.PipelineTask` (and of the tools), :func:`network_from_checkpoint` reads the
``network.*`` weights of a :class:`~stereo_lightning.tasks.MatchingCostTask` checkpoint and :func:`load_gdn` the
Global Disparity Network of a ``GDNTask`` checkpoint.
"""

from __future__ import annotations

import inspect
import pickle
import zipfile
from pathlib import Path
from typing import Any, Literal

import torch
from torch import Tensor, nn

from stereo_lightning.checks import check_choice
from stereo_lightning.errors import InputError, MissingFileError
from stereo_lightning.models.gdn import GlobalDisparityNetwork, Precision
from stereo_lightning.models.matching.base import MatchingNetwork

__all__ = ["PRETRAINED_NAMES", "PretrainedName", "build_network", "load_gdn", "load_weights",
           "network_from_checkpoint", "read_torch_file"]

PretrainedName = Literal["mccnn_fast_mb", "mccnn_acrt_mb"]
_PRETRAINED_VARIANT = {"mccnn_fast_mb": "fast", "mccnn_acrt_mb": "accurate"}
#: Accepted values of ``pretrained``.
PRETRAINED_NAMES: tuple[str, ...] = tuple(_PRETRAINED_VARIANT)


def load_weights(network: nn.Module, state: dict[str, Tensor], what: str, owner: str = "PipelineTask") -> None:
    """Load ``state`` into ``network`` strictly, with one message listing every mismatch.

    Args:
        network: the module to fill.
        state: its state dict.
        what: where the weights come from (for the message).
        owner: the caller named in the message.

    Raises:
        ValueError: missing, unexpected or wrongly shaped entries.
    """
    target = network.state_dict()
    missing = sorted(set(target) - set(state))
    extra = sorted(set(state) - set(target))
    wrong = [k for k in target if k in state and tuple(state[k].shape) != tuple(target[k].shape)]
    if missing or extra or wrong:
        raise InputError(
            f"{owner}: {what} do not fit {type(network).__name__}: missing {missing[:8]}, unexpected "
            f"{extra[:8]}, wrong shape {wrong[:8]}"
        )
    network.load_state_dict(state, strict=True)


def network_from_checkpoint(network: MatchingNetwork | None, checkpoint: str | Path, owner: str = "PipelineTask",
                            map_location: str = "cpu") -> MatchingNetwork:
    """The network of a ``MatchingCostTask`` checkpoint.

    Args:
        network: the architecture to fill with the checkpoint's ``network.*`` weights; ``None`` rebuilds the
            network the checkpoint records (checkpoints written by ``stereo-lightning fit``).
        checkpoint: the ``.ckpt`` file.
        owner: the caller named in error messages.
        map_location: where the weights are loaded.

    Returns:
        The network.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a readable Lightning checkpoint, no ``network.*`` weights, weights that do not fit, or a
            checkpoint that does not record its architecture while ``network`` is ``None``.
    """
    path = Path(checkpoint).expanduser()
    if network is None:
        from stereo_lightning.tasks.matching_cost import MatchingCostTask

        content = read_torch_file(path, owner, map_location)
        if _is_state_dict(content):
            raise InputError(f"{owner}: {path} is a bare state dict, not a Lightning checkpoint: it does not record "
                             "its architecture; inject it with --model.network (the weights are then loaded)")
        if not isinstance(content, dict) or "pytorch-lightning_version" not in content:
            raise InputError(f"{owner}: {path} is not a Lightning checkpoint (no 'pytorch-lightning_version')")
        try:
            task = MatchingCostTask.load_from_checkpoint(path, map_location=map_location)
        except TypeError as err:
            raise InputError(
                f"{owner}: {path} does not record its network's configuration ({err}); inject the "
                "architecture with --model.network and keep --model.checkpoint for the weights"
            ) from err
        return task.network
    _, weights = _read_checkpoint(path, owner, map_location, "MatchingCostTask")
    load_weights(network, weights, f"the weights of {path}", owner)
    return network


def read_torch_file(path: Path, owner: str, map_location: str = "cpu") -> Any:
    """Load a ``torch.save`` file, or raise one ``ValueError`` line that names the file and what is wrong with it.

    A truncated or corrupt archive, a file that is not a torch file at all (text, an image, ...) and a missing file
    each get their own message; torch's own advice about ``weights_only`` is never passed on.
    """
    if not path.is_file():
        raise MissingFileError(f"{owner}: checkpoint {path} not found")
    try:
        # A checkpoint is a trusted local file here, as for Lightning's ``load_from_checkpoint``.
        return torch.load(path, map_location=map_location, weights_only=False)
    except (pickle.UnpicklingError, UnicodeDecodeError) as err:
        raise InputError(f"{owner}: {path} is not a PyTorch checkpoint (its content is not a torch.save file: "
                         f"{_first_line(err)})") from err
    except (RuntimeError, EOFError, OSError, zipfile.BadZipFile) as err:
        raise InputError(f"{owner}: {path} is a truncated or corrupt checkpoint ({path.stat().st_size} bytes; "
                         f"{_first_line(err)})") from err


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}".strip()


def _is_state_dict(content: Any) -> bool:
    return isinstance(content, dict) and bool(content) and all(isinstance(v, Tensor) for v in content.values())


def _read_checkpoint(path: Path, owner: str, map_location: str, task: str) -> tuple[dict[str, Any], dict[str, Tensor]]:
    """The content of a checkpoint and its ``network.*`` weights (prefix removed).

    A Lightning checkpoint gives the ``network.*`` entries of its ``state_dict``; a bare state dict (``torch.save``
    of a network's ``state_dict()``) gives its entries, without a ``network.`` prefix where it has one.
    """
    content = read_torch_file(path, owner, map_location)
    if _is_state_dict(content):
        prefixed = all(k.startswith("network.") for k in content)
        return {}, {k[len("network."):] if prefixed else k: v for k, v in content.items()}
    state = content.get("state_dict") if isinstance(content, dict) else None
    if not isinstance(state, dict):
        raise InputError(f"{owner}: {path} holds a {type(content).__name__} without a 'state_dict' "
                         "(not a Lightning checkpoint nor a state dict)")
    weights = {k[len("network."):]: v for k, v in state.items() if k.startswith("network.")}
    if not weights:
        raise InputError(f"{owner}: {path} holds no 'network.*' weights (not a {task} checkpoint)")
    return content, weights


def load_gdn(path: str | Path, map_location: str = "cpu", *, precision: Precision | None = None,
             owner: str = "load_gdn") -> GlobalDisparityNetwork:
    """The Global Disparity Network of a ``GDNTask`` checkpoint, in eval mode.

    The architecture comes from the checkpoint's ``hyper_parameters["network"]`` (``class_path`` / ``init_args``,
    what ``stereo-lightning fit`` records); a checkpoint without it (a task built from Python) gives ``num_disp`` and
    ``fc_bias`` through its weights, the other options keep their defaults. The weights (``network.*`` of the
    ``state_dict``) must fit exactly.

    Args:
        path: the ``.ckpt`` file.
        map_location: where the weights are loaded.
        precision: the network's compute precision (``"auto"``: bfloat16 where the device runs it natively);
            ``None`` keeps the checkpoint's.
        owner: the caller named in error messages.

    Returns:
        The network.

    Raises:
        FileNotFoundError: no such file.
        ValueError: a truncated or unreadable file, not a Lightning checkpoint, or one whose network is not a
            Global Disparity Network (each message names the file).
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise MissingFileError(f"{owner}: GDN checkpoint {path} not found")
    content, weights = _read_checkpoint(path, owner, map_location, "GDNTask")
    hparams = content.get("hyper_parameters")
    spec = hparams.get("network") if isinstance(hparams, dict) else None
    init_args: dict[str, Any] = {}
    if isinstance(spec, dict):
        class_path = str(spec.get("class_path", ""))
        if class_path and class_path.rsplit(".", 1)[-1] != GlobalDisparityNetwork.__name__:
            raise InputError(f"{owner}: {path} is not a GDNTask checkpoint: its network is {class_path}, not a "
                             "GlobalDisparityNetwork")
        init_args = dict(spec.get("init_args") or {})
    first = weights.get("convs.0.weight")
    if first is None or first.dim() != 4 or first.shape[0] != first.shape[1]:
        raise InputError(f"{owner}: {path} is not a GDNTask checkpoint: its network.* weights ({sorted(weights)[:3]}"
                         " ...) are not those of a GlobalDisparityNetwork")
    init_args.setdefault("num_disp", int(first.shape[0]))
    init_args.setdefault("fc_bias", "fc.0.bias" in weights)
    if precision is not None:
        init_args["precision"] = precision
    known = set(inspect.signature(GlobalDisparityNetwork.__init__).parameters) - {"self"}
    unknown = sorted(set(init_args) - known)
    if unknown:
        raise InputError(f"{owner}: {path} records network options {unknown} that GlobalDisparityNetwork does not "
                         "take")
    try:
        network = GlobalDisparityNetwork(**init_args)
    except (TypeError, ValueError) as err:
        raise InputError(f"{owner}: {path} records a network configuration that does not build ({err})") from err
    load_weights(network, weights, f"the weights of {path}", owner)
    return network.eval()


def build_network(network: MatchingNetwork | None = None, checkpoint: str | None = None,
                  pretrained: PretrainedName | None = None, pretrained_path: str | None = None,
                  owner: str = "PipelineTask") -> MatchingNetwork:
    """Resolve a network from an injected architecture, a checkpoint or the pretrained CNES weights.

    In this order: ``pretrained`` (optionally from ``pretrained_path``), loaded into ``network`` when one is given
    (the architectures must match); or ``network``, whose weights are replaced by those of ``checkpoint`` when
    given; or, with only a ``checkpoint``, the network saved in it.

    Args:
        network: a :class:`~stereo_lightning.models.matching.base.MatchingNetwork`.
        checkpoint: a ``MatchingCostTask`` checkpoint (``.ckpt``).
        pretrained: ``"mccnn_fast_mb"`` or ``"mccnn_acrt_mb"``.
        pretrained_path: a weight file in the ``mccnn`` format (default: the one shipped with the package).
        owner: the caller named in error messages.

    Returns:
        The network.

    Raises:
        TypeError: ``network`` is not a ``MatchingNetwork``.
        ValueError: contradictory or missing sources, or weights that do not fit.
    """
    if network is not None and not isinstance(network, MatchingNetwork):
        raise TypeError(f"{owner}: network must be a MatchingNetwork, got {type(network).__name__}")
    if pretrained is not None and checkpoint is not None:
        raise InputError(f"{owner}: give pretrained or checkpoint, not both")
    if pretrained_path is not None and pretrained is None:
        raise InputError(f"{owner}: pretrained_path needs pretrained='mccnn_fast_mb' or 'mccnn_acrt_mb'")
    if pretrained is not None:
        check_choice(pretrained, PRETRAINED_NAMES, "pretrained", owner)
        from stereo_lightning.models.pretrained import load_mccnn_pretrained

        loaded = load_mccnn_pretrained(_PRETRAINED_VARIANT[pretrained], path=pretrained_path)  # type: ignore[arg-type]
        if network is None:
            return loaded
        load_weights(network, loaded.state_dict(), f"pretrained weights {pretrained!r}", owner)
        return network
    if checkpoint is not None:
        return network_from_checkpoint(network, checkpoint, owner)
    if network is None:
        raise InputError(f"{owner}: no network; pass network (class_path), checkpoint or pretrained")
    return network
