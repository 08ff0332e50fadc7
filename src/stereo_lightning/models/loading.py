"""Where a network's weights come from: a training checkpoint or the pretrained CNES weights.

Matching-cost weights are named one way everywhere: a **source**, a checkpoint path or a pretrained name
(:data:`PRETRAINED_NAMES`: ``sl_fast_mb``, shipped in this package; ``mccnn_fast_mb``, ``mccnn_acrt_mb``, the CNES
MC-CNN Middlebury weights of the ``mccnn`` package).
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
from stereo_lightning.models.gdn3d import EquivariantGDN
from stereo_lightning.models.matching.base import MatchingNetwork

__all__ = ["PRETRAINED_NAMES", "CheckpointKind", "MatchingSource", "PretrainedName", "build_network",
           "describe_checkpoint", "load_gdn", "load_matching_network", "load_weights", "network_from_checkpoint",
           "read_torch_file"]

PretrainedName = Literal["sl_fast_mb", "mccnn_fast_mb", "mccnn_acrt_mb"]
#: The CNES MC-CNN weights of the ``mccnn`` package, by name.
_PRETRAINED_VARIANT = {"mccnn_fast_mb": "fast", "mccnn_acrt_mb": "accurate"}
#: Accepted values of ``pretrained``: the weights shipped in this package (``sl_fast_mb``, the MC-CNN fast
#: fine-tuned here on real Middlebury pairs; docs/pretrained.md), then the CNES weights.
PRETRAINED_NAMES: tuple[str, ...] = ("sl_fast_mb", *_PRETRAINED_VARIANT)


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

    ``source`` is, in this order: a pretrained name (:data:`PRETRAINED_NAMES`, a ``str``): the weights shipped in
    this package (``sl_fast_mb``) or the CNES weights, built as their ``MCCNNFast`` / ``MCCNNAccurate``; or a
    checkpoint file: a Lightning checkpoint of a ``MatchingCostTask`` (its ``network.*`` weights; without
    ``network`` the architecture is rebuilt from the ``class_path`` the checkpoint records) or a plain state dict
    (``torch.save(net.state_dict())``, with or without the ``network.`` prefix), which needs ``network``. A network
    instance is returned as it is. The network's mode (training or eval) is left as built.

    Args:
        source: the checkpoint path or pretrained name (or a network).
        network: the architecture to fill (the weights must fit it exactly); ``None``: built from the source.
        map_location: where the checkpoint's tensors are loaded (a network built here is moved there).
        pretrained_path: another weight file for a pretrained name, in the name's format: the ``mccnn`` package's
            for ``mccnn_*``, :func:`~stereo_lightning.models.pretrained.save_matching_weights`'s for ``sl_*``
            (default: the file shipped with the package).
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
    from stereo_lightning.models.pretrained import (
        SHIPPED_WEIGHTS,
        load_matching_weights,
        load_mccnn_pretrained,
        shipped_weights_path,
    )

    loaded: MatchingNetwork
    if name in SHIPPED_WEIGHTS:
        loaded = load_matching_weights(shipped_weights_path(name) if pretrained_path is None else pretrained_path)
    else:
        loaded = load_mccnn_pretrained(_PRETRAINED_VARIANT[name], path=pretrained_path)  # type: ignore[arg-type]
    if network is None:
        return loaded
    load_weights(network, loaded.state_dict(), f"pretrained weights {name!r}", owner)
    return network


def _checkpoint_network(path: Path, network: MatchingNetwork | None, owner: str,
                        map_location: str) -> MatchingNetwork:
    expected = f"expected a MatchingCostTask checkpoint or a pretrained name ({', '.join(PRETRAINED_NAMES)})"
    content = read_torch_file(path, owner, map_location, expected=expected)
    kind, holds = describe_checkpoint(content)
    if kind == "gdn":
        raise InputError(f"{owner}: {path} holds {holds}, not matching-cost weights: {expected}")
    if network is None:
        if kind == "state_dict":
            raise InputError(f"{owner}: {path} is a bare state dict, not a Lightning checkpoint: it does not record "
                             "its architecture; inject it with --model.network (the weights are then loaded)")
        if not isinstance(content, dict) or "pytorch-lightning_version" not in content:
            raise InputError(f"{owner}: {path} holds {holds}, not a Lightning checkpoint (no "
                             f"'pytorch-lightning_version'): {expected}")
    if kind in ("other", "no_weights"):
        raise InputError(f"{owner}: {path} holds {holds} (not a Lightning checkpoint nor a state dict of network "
                         f"weights): {expected}")
    _, weights = _checkpoint_weights(content, path, owner, "MatchingCostTask")
    spec = _network_spec(content)
    if network is None:
        network = _build_recorded_network(spec, path, owner)
        device = next(iter(weights.values())).device
        load_weights(network, weights, f"the weights of {path}", owner)
        return network.to(device)
    load_weights(network, weights, f"the weights of {path}", owner)
    return network


CheckpointKind = Literal["gdn", "network", "state_dict", "no_weights", "other"]


def describe_checkpoint(content: Any) -> tuple[CheckpointKind, str]:
    """What the content of a ``torch.save`` file holds, before it is interpreted as a network's weights.

    Returns:
        ``(kind, description)``; ``kind`` is ``"gdn"`` (the checkpoint or state dict of a Global Disparity Network),
        ``"network"`` (a Lightning checkpoint with other ``network.*`` weights: a ``MatchingCostTask``'s),
        ``"state_dict"`` (a bare state dict of another network), ``"no_weights"`` (a Lightning checkpoint without
        ``network.*`` weights) or ``"other"``; the description reads "a GDNTask checkpoint (a
        GlobalDisparityNetwork of num_disp=64)", "a MatchingCostTask checkpoint (MCCNNFast)", "a list", ...
    """
    if _is_state_dict(content):
        prefixed = all(k.startswith("network.") for k in content)
        weights = {k[len("network."):] if prefixed else k: v for k, v in content.items()}
        if _holds_gdn(None, weights):
            return "gdn", f"the state dict of {_gdn_name(weights)}"
        return "state_dict", f"a bare state dict ({len(content)} tensors)"
    if not isinstance(content, dict):
        return "other", f"a {type(content).__name__}"
    state = content.get("state_dict")
    if not isinstance(state, dict):
        keys = ", ".join(map(str, list(content)[:4])) + (", ..." if len(content) > 4 else "")
        return "other", f"a dict without a 'state_dict' (keys: {keys or 'none'})"
    hparams = content.get("hyper_parameters")
    task_path = hparams.get("_class_path") if isinstance(hparams, dict) else None
    task = str(task_path).rsplit(".", 1)[-1] if task_path else None
    spec = _network_spec(content)
    class_path = str(spec.get("class_path", "")) if isinstance(spec, dict) else ""
    weights = {k[len("network."):]: v for k, v in state.items() if isinstance(k, str) and k.startswith("network.")}
    if task == "GDNTask" or _holds_gdn(spec, weights):
        return "gdn", f"a GDNTask checkpoint ({_gdn_name(weights)})"
    owner = f"a {task} checkpoint" if task else "a Lightning checkpoint"
    if not weights:
        return "no_weights", f"{owner} with no 'network.*' weights"
    if class_path:
        return "network", f"{owner} ({class_path.rsplit('.', 1)[-1]})"
    names = sorted(weights)
    return "network", f"{owner} (network.* weights {', '.join(names[:2])}{', ...' if len(names) > 2 else ''})"


def _holds_gdn(spec: Any, weights: dict[str, Any]) -> bool:
    class_path = str(spec.get("class_path", "")) if isinstance(spec, dict) else ""
    return class_path.rsplit(".", 1)[-1] == GlobalDisparityNetwork.__name__ or "conf_out.weight" in weights


def _gdn_name(weights: dict[str, Any]) -> str:
    first = weights.get("convs.0.weight")
    size = f" of num_disp={first.shape[0]}" if isinstance(first, Tensor) and first.dim() == 4 else ""
    return f"a {GlobalDisparityNetwork.__name__}{size}"


def _network_spec(content: Any) -> Any:
    """The ``network`` entry of a checkpoint's hyper-parameters (``class_path`` / ``init_args``), if any."""
    hparams = content.get("hyper_parameters") if isinstance(content, dict) else None
    return hparams.get("network") if isinstance(hparams, dict) else None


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


def read_torch_file(path: Path, owner: str, map_location: str = "cpu", *, expected: str | None = None) -> Any:
    """Load a ``torch.save`` file, or raise one ``InputError`` line that names the file and what is wrong with it.

    The file is looked at before it is unpickled: an empty file, a text file, an image, an HDF5 file or a zip
    archive that is not a torch archive is named as such; a truncated or corrupt torch file and a missing file get
    their own message; torch's own advice about ``weights_only`` is never passed on.

    Args:
        path: the file.
        owner: the caller named in the messages.
        map_location: where the tensors are loaded.
        expected: what the caller expected (e.g. ``"expected a GDNTask checkpoint"``), appended to the messages.
    """
    if not path.is_file():
        raise MissingFileError(f"{owner}: checkpoint {path} not found")
    tail = f": {expected}" if expected else ""
    holds = _not_a_torch_file(path)
    if holds is not None:
        raise InputError(f"{owner}: {path} is not a PyTorch checkpoint: it is {holds}{tail}")
    try:
        # A checkpoint is a trusted local file here, as for Lightning's ``load_from_checkpoint``.
        return torch.load(path, map_location=map_location, weights_only=False)
    except (pickle.UnpicklingError, UnicodeDecodeError) as err:
        raise InputError(f"{owner}: {path} is not a PyTorch checkpoint (its content is not a torch.save file: "
                         f"{_first_line(err)}){tail}") from err
    except MemoryError:
        raise
    except Exception as err:  # a damaged pickle fails with whatever its first bad opcode raises
        raise InputError(f"{owner}: {path} is a truncated or corrupt checkpoint ({path.stat().st_size} bytes; "
                         f"{_first_line(err)}){tail}") from err


#: File signatures of what is most often given by mistake instead of a checkpoint.
_SIGNATURES = ((b"\x89PNG\r\n\x1a\n", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"),
               (b"\x89HDF\r\n\x1a\n", "an HDF5 file"), (b"PF\n", "a PFM image"), (b"Pf\n", "a PFM image"))


def _not_a_torch_file(path: Path) -> str | None:
    """What ``path`` holds when it is recognisably not a ``torch.save`` file, else ``None`` (it may be one)."""
    size = path.stat().st_size
    if size == 0:
        return "an empty file (0 bytes)"
    with open(path, "rb") as fh:
        head = fh.read(256)
    if head.startswith(b"PK\x03\x04"):
        try:
            with zipfile.ZipFile(path) as archive:
                names = archive.namelist()
        except (zipfile.BadZipFile, OSError):
            return None  # a truncated torch archive is reported by torch.load's failure
        if any(name == "data.pkl" or name.endswith("/data.pkl") for name in names):
            return None
        return f"a zip archive ({len(names)} files: {', '.join(names[:3])}{', ...' if len(names) > 3 else ''})"
    if head.startswith(b"\x80"):
        return None  # a pickle: torch's legacy format
    for signature, what in _SIGNATURES:
        if head.startswith(signature):
            return what
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return f"a {size}-byte binary file that is not a torch.save file"
    first = text.strip().splitlines()[0][:40] if text.strip() else ""
    return f"a text file (starting {first!r})"


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0] if text else ''}".strip()


def _is_state_dict(content: Any) -> bool:
    return isinstance(content, dict) and bool(content) and all(isinstance(v, Tensor) for v in content.values())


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
    what ``stereo-lightning fit`` records); a checkpoint without it (a task built from Python) gives ``num_disp``,
    ``fc_bias`` and the residual start through its weights, the other options keep their defaults. The weights
    (``network.*`` of the ``state_dict``) must fit exactly.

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
    expected = "expected the checkpoint of a GDNTask (stereo-lightning fit --config configs/gdn/...)"
    raw = read_torch_file(path, owner, map_location, expected=expected)
    kind, holds = describe_checkpoint(raw)
    if kind != "gdn":
        raise InputError(f"{owner}: {path} is not a GDNTask checkpoint: it holds {holds}; {expected}")
    content, weights = _checkpoint_weights(raw, path, owner, "GDNTask")
    hparams = content.get("hyper_parameters")
    spec = hparams.get("network") if isinstance(hparams, dict) else None
    init_args: dict[str, Any] = {}
    if isinstance(spec, dict):
        class_path = str(spec.get("class_path", ""))
        name = class_path.rsplit(".", 1)[-1]
        if class_path and name not in (GlobalDisparityNetwork.__name__, EquivariantGDN.__name__):
            raise InputError(f"{owner}: {path} is not a GDNTask checkpoint: its network is {class_path}, not a "
                             "GlobalDisparityNetwork or an EquivariantGDN")
        init_args = dict(spec.get("init_args") or {})
        if name == EquivariantGDN.__name__:
            return _load_equivariant(init_args, weights, path, owner, precision)
    first = weights.get("convs.0.weight")
    if first is None or first.dim() != 4 or first.shape[0] != first.shape[1]:
        raise InputError(f"{owner}: {path} is not a GDNTask checkpoint: its network.* weights ({sorted(weights)[:3]}"
                         " ...) are not those of a GlobalDisparityNetwork")
    init_args.setdefault("num_disp", int(first.shape[0]))
    init_args.setdefault("fc_bias", "fc.0.bias" in weights)
    if "residual_scale" in weights:  # the residual-to-WTA start; its learned value comes with the weights
        init_args.setdefault("residual_scale", 1.0)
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


def _load_equivariant(init_args: dict[str, Any], weights: dict[str, Tensor], path: Path, owner: str,
                      precision: Precision | None) -> EquivariantGDN:
    """The recorded :class:`~stereo_lightning.models.gdn3d.EquivariantGDN` filled with ``weights``, in eval mode."""
    if precision is not None:
        init_args["precision"] = precision
    try:
        network = EquivariantGDN(**init_args)
    except (TypeError, ValueError) as err:  # an unknown option is a TypeError
        raise InputError(f"{owner}: {path} records an EquivariantGDN configuration that does not build "
                         f"({err})") from err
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
        pretrained: a pretrained name (:data:`PRETRAINED_NAMES`).
        pretrained_path: another weight file of that name's format (default: the one shipped with the package).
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
        raise InputError(f"{owner}: pretrained_path needs a pretrained name ({', '.join(PRETRAINED_NAMES)})")
    if pretrained is not None:
        check_choice(pretrained, PRETRAINED_NAMES, "pretrained", owner)
        return load_matching_network(pretrained, network=network, pretrained_path=pretrained_path, owner=owner)
    if checkpoint is not None:
        return load_matching_network(Path(checkpoint), network=network, owner=owner)
    if network is None:
        raise InputError(f"{owner}: no network; pass network (class_path), checkpoint or pretrained")
    return network
