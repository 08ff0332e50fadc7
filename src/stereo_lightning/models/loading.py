"""Where a network's weights come from: a training checkpoint or the pretrained CNES weights.

Matching-cost weights are named one way everywhere: a **source**, a checkpoint path or a pretrained name
(:data:`PRETRAINED_NAMES`: ``mccnn_fast_mb``, ``mccnn_acrt_mb``, the CNES MC-CNN Middlebury weights).
:func:`load_matching_network` is the one loader of such a source, whatever option names it
(``MatchingCostTask(init_weights=...)``, ``PipelineTask(checkpoint=..., pretrained=...)``, the GDN data modules'
``matching``, ``build-cost-patches --matching``, the tools). A checkpoint path is a Lightning checkpoint of a
``MatchingCostTask`` (``stereo-lightning fit`` records the network's ``class_path``, so the architecture is rebuilt
from it) or a plain state dict, loaded into an architecture that is given. :func:`build_network` resolves the
``network`` / ``checkpoint`` / ``pretrained`` arguments of :class:`~stereo_lightning.tasks.PipelineTask` with it;
:func:`load_gdn` reads the Global Disparity Network of a ``GDNTask`` checkpoint.
"""

from __future__ import annotations

import inspect
import os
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

__all__ = ["PRETRAINED_NAMES", "MatchingSource", "PretrainedName", "build_network", "load_gdn",
           "load_matching_network", "load_weights", "network_from_checkpoint", "read_torch_file"]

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


#: A source of matching-cost weights: a checkpoint path or a pretrained name (a ``str``); a ``Path`` is always a
#: file.
MatchingSource = str | os.PathLike[str]


def load_matching_network(source: MatchingSource | MatchingNetwork, *, network: MatchingNetwork | None = None,
                          map_location: str = "cpu", pretrained_path: str | None = None,
                          owner: str = "load_matching_network") -> MatchingNetwork:
    """The matching-cost network of a checkpoint path or a pretrained name: the one loader of matching weights.

    ``source`` is, in this order: a pretrained name (:data:`PRETRAINED_NAMES`, a ``str``), the CNES weights built
    as their ``MCCNNFast`` / ``MCCNNAccurate``; or a checkpoint file: a Lightning checkpoint of a
    ``MatchingCostTask`` (its ``network.*`` weights; without ``network`` the architecture is rebuilt from the
    ``class_path`` the checkpoint records) or a plain state dict (``torch.save(net.state_dict())``, with or
    without the ``network.`` prefix), which needs ``network``. A network instance is returned as it is. The
    network's mode (training or eval) is left as built.

    Args:
        source: the checkpoint path or pretrained name (or a network).
        network: the architecture to fill (the weights must fit it exactly); ``None``: built from the source.
        map_location: where the checkpoint's tensors are loaded (a network built here is moved there).
        pretrained_path: a weight file in the ``mccnn`` format for a pretrained name (default: the package's).
        owner: the caller named in error messages (e.g. ``MatchingCostTask.init_weights``).

    Returns:
        The network (``network`` itself when given).

    Raises:
        MissingFileError: ``source`` is neither a pretrained name nor an existing file.
        InputError: a file that is not a checkpoint, a checkpoint of another network (a ``GDNTask``'s), a state dict
            without ``network``, weights that do not fit ``network``; each message is one line naming the file and
            what it holds.
    """
    if network is not None and not isinstance(network, MatchingNetwork):
        raise TypeError(f"{owner}: network must be a MatchingNetwork, got {type(network).__name__}")
    if isinstance(source, MatchingNetwork):
        if network is not None or pretrained_path is not None:
            raise ValueError(f"{owner}: an architecture or pretrained_path only goes with a checkpoint path or a "
                             "pretrained name, not with a network")
        return source
    if isinstance(source, str) and source in PRETRAINED_NAMES:
        return _pretrained_network(source, network, pretrained_path, owner)
    if pretrained_path is not None:
        raise InputError(f"{owner}: pretrained_path needs a pretrained name ({', '.join(PRETRAINED_NAMES)}), got "
                         f"{os.fspath(source)!r}")
    path = Path(source).expanduser()
    if not path.is_file():
        raise MissingFileError(f"{owner}: checkpoint {path} not found (expected a MatchingCostTask checkpoint or a "
                               f"pretrained name: {', '.join(PRETRAINED_NAMES)})")
    return _checkpoint_network(path, network, owner, map_location)


def network_from_checkpoint(network: MatchingNetwork | None, checkpoint: str | os.PathLike[str],
                            owner: str = "PipelineTask", map_location: str = "cpu") -> MatchingNetwork:
    """:func:`load_matching_network` of a checkpoint file (never a pretrained name); the older spelling.

    Args:
        network: the architecture to fill; ``None`` rebuilds the one the checkpoint records.
        checkpoint: the ``.ckpt`` file (or a state dict file, with ``network``).
        owner: the caller named in error messages.
        map_location: where the weights are loaded.
    """
    return load_matching_network(Path(checkpoint), network=network, owner=owner, map_location=map_location)


def _pretrained_network(name: str, network: MatchingNetwork | None, pretrained_path: str | None,
                        owner: str) -> MatchingNetwork:
    from stereo_lightning.models.pretrained import load_mccnn_pretrained

    loaded = load_mccnn_pretrained(_PRETRAINED_VARIANT[name], path=pretrained_path)  # type: ignore[arg-type]
    if network is None:
        return loaded
    load_weights(network, loaded.state_dict(), f"pretrained weights {name!r}", owner)
    return network


def _checkpoint_network(path: Path, network: MatchingNetwork | None, owner: str,
                        map_location: str) -> MatchingNetwork:
    content = read_torch_file(path, owner, map_location)
    if network is None:
        if _is_state_dict(content):
            raise InputError(f"{owner}: {path} is a bare state dict, not a Lightning checkpoint: it does not record "
                             "its architecture; inject it with --model.network (the weights are then loaded)")
        if not isinstance(content, dict) or "pytorch-lightning_version" not in content:
            raise InputError(f"{owner}: {path} is not a Lightning checkpoint (no 'pytorch-lightning_version')")
    _, weights = _checkpoint_weights(content, path, owner, "MatchingCostTask")
    spec = _network_spec(content)
    other = _not_a_matching_network(spec, weights)
    if other is not None:
        raise InputError(f"{owner}: {path} holds {other}, not matching-cost weights: expected a MatchingCostTask "
                         f"checkpoint or a pretrained name ({', '.join(PRETRAINED_NAMES)})")
    if network is None:
        network = _build_recorded_network(spec, path, owner)
        device = next(iter(weights.values())).device
        load_weights(network, weights, f"the weights of {path}", owner)
        return network.to(device)
    load_weights(network, weights, f"the weights of {path}", owner)
    return network


def _network_spec(content: Any) -> Any:
    """The ``network`` entry of a checkpoint's hyper-parameters (``class_path`` / ``init_args``), if any."""
    hparams = content.get("hyper_parameters") if isinstance(content, dict) else None
    return hparams.get("network") if isinstance(hparams, dict) else None


def _not_a_matching_network(spec: Any, weights: dict[str, Tensor]) -> str | None:
    """What a checkpoint holds when it is recognisably not a matching-cost network (a GDN), else ``None``."""
    class_path = str(spec.get("class_path", "")) if isinstance(spec, dict) else ""
    if class_path.rsplit(".", 1)[-1] == GlobalDisparityNetwork.__name__ or "conf_out.weight" in weights:
        return "a GDNTask checkpoint (the weights of a GlobalDisparityNetwork)"
    return None


def _build_recorded_network(spec: Any, path: Path, owner: str) -> MatchingNetwork:
    """The network a ``stereo-lightning fit`` checkpoint records, built as ``load_from_checkpoint`` builds it."""
    from jsonargparse import ArgumentParser

    if not isinstance(spec, dict) or "class_path" not in spec:
        raise InputError(f"{owner}: {path} does not record its network's configuration (no hyper_parameters "
                         "'network' class_path); inject the architecture with --model.network and keep "
                         "--model.checkpoint for the weights")
    parser = ArgumentParser(exit_on_error=False)
    parser.add_argument("--network", type=MatchingNetwork)
    try:
        built = parser.instantiate_classes(parser.parse_object({"network": spec})).network
    except Exception as err:  # jsonargparse reports a bad class_path / init_args with several exception types
        raise InputError(f"{owner}: {path} records a network ({spec.get('class_path')}) that does not build as a "
                         f"MatchingNetwork: {_first_line(err)}") from err
    assert isinstance(built, MatchingNetwork)
    return built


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
    """The content of a checkpoint file and its ``network.*`` weights (:func:`_checkpoint_weights`)."""
    return _checkpoint_weights(read_torch_file(path, owner, map_location), path, owner, task)


def _checkpoint_weights(content: Any, path: Path, owner: str, task: str) -> tuple[dict[str, Any], dict[str, Tensor]]:
    """The content of a checkpoint and its ``network.*`` weights (prefix removed).

    A Lightning checkpoint gives the ``network.*`` entries of its ``state_dict``; a bare state dict (``torch.save``
    of a network's ``state_dict()``) gives its entries, without a ``network.`` prefix where it has one.
    """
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
    given; or, with only a ``checkpoint``, the network saved in it. The loading is
    :func:`load_matching_network`'s.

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
        InputError: contradictory or missing sources, or weights that do not fit.
    """
    if network is not None and not isinstance(network, MatchingNetwork):
        raise TypeError(f"{owner}: network must be a MatchingNetwork, got {type(network).__name__}")
    if pretrained is not None and checkpoint is not None:
        raise InputError(f"{owner}: give pretrained or checkpoint, not both")
    if pretrained_path is not None and pretrained is None:
        raise InputError(f"{owner}: pretrained_path needs pretrained='mccnn_fast_mb' or 'mccnn_acrt_mb'")
    if pretrained is not None:
        check_choice(pretrained, PRETRAINED_NAMES, "pretrained", owner)
        return load_matching_network(pretrained, network=network, pretrained_path=pretrained_path, owner=owner)
    if checkpoint is not None:
        return load_matching_network(Path(checkpoint), network=network, owner=owner)
    if network is None:
        raise InputError(f"{owner}: no network; pass network (class_path), checkpoint or pretrained")
    return network
