r"""Export the networks to ONNX or TorchScript, with dynamic image sizes, for use outside PyTorch.

Three graphs, each a small :class:`torch.nn.Module` over the network's own weights:

* :class:`TowerGraph` (every matching network): ``image`` ``(B, C, H, W)`` float32, the image standardised on its
  own (zero mean, unit standard deviation; gray for ``C = 1``, as
  :func:`~stereo_lightning.data.transforms.normalize_image`) -> ``features`` ``(B, F, H, W)``, the full-image
  (same-padded) descriptors. For a fast network they are L2-normalised along ``F``, so that the matching cost of
  disparity ``d`` is :math:`C_L(d, y, x) = -\sum_f f_L(f, y, x)\, f_R(f, y, x - d)`; for an accurate or hybrid network
  they are the raw descriptors that the decision graph takes.
* :class:`DecisionGraph` (accurate and hybrid networks): ``desc_left``, ``desc_right`` ``(N, F)`` descriptor pairs
  (a pixel's feature vector and that of its candidate match) -> ``cost`` ``(N,)``, the matching cost
  :math:`\sigma(\text{logit})` (lower is better).
* :class:`GDNGraph` (a trained Global Disparity Network): ``cost`` ``(B, D, H, W)`` post-aggregation cost volume
  (after CBCA + SGM + CBCA, lower is better; ``D`` is the network's ``num_disp``, planes that a smaller volume does
  not have are ``+inf``) -> ``log_prob`` ``(B, D, H, W)``, ``confidence`` ``(B, 1, H, W)`` and ``disparity``
  ``(B, 1, H, W)`` (the argmax, float32). The graph is the dense mode with ``border="pad"`` in one pass, the input
  transform :math:`1 - \tanh(C)` included: what :class:`~stereo_lightning.postprocess.gdn.GDNSelector` computes
  band by band (the bands bound the memory of a PyTorch run; they are not a fixed-size graph).

:func:`export_network` writes a matching network's tower to ``output`` and, when it has a decision network, the
decision graph to :func:`decision_path` (``net.onnx`` -> ``net.decision.onnx``); a GDN goes to ``output``. Height,
width and batch (``N`` for the decision graph) are dynamic; channels, ``F`` and ``D`` are fixed by the network.
Every file records what it holds (``stereo_lightning`` metadata: ONNX ``metadata_props``, a TorchScript extra file
``stereo_lightning.json``) and is written atomically. Each graph is traced, written, read back and run on a second
input size; :func:`check_export` gives the largest absolute difference to PyTorch (ONNX needs ``onnxruntime``).
"""

from __future__ import annotations

import copy
import io
import json
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.jit import TracerWarning  # type: ignore[attr-defined]  # not in torch.jit's __all__

from stereo_lightning.checks import check_choice
from stereo_lightning.errors import InputError, MissingFileError
from stereo_lightning.files import atomic_paths
from stereo_lightning.models.gdn import GlobalDisparityNetwork
from stereo_lightning.models.loading import (
    PRETRAINED_NAMES,
    MatchingSource,
    describe_checkpoint,
    load_gdn,
    load_matching_network,
    read_torch_file,
)
from stereo_lightning.models.matching.base import MatchingNetwork

__all__ = ["EXPORT_FORMATS", "METADATA_KEY", "DecisionGraph", "ExportFormat", "ExportedGraph", "GDNGraph",
           "TowerGraph", "check_export", "decision_path", "export_network", "load_export_source", "run_exported"]

ExportFormat = Literal["onnx", "torchscript"]
#: Accepted values of ``format``.
EXPORT_FORMATS: tuple[str, ...] = ("onnx", "torchscript")
#: The metadata key (ONNX) and extra-file stem (TorchScript) of the description each exported file carries.
METADATA_KEY = "stereo_lightning"
#: The ONNX operator set of the exported graphs.
ONNX_OPSET = 17
_PIP_HINT = 'pip install "stereo-lightning[export]"'


class TowerGraph(nn.Module):
    """The full-image description tower of a matching network: ``image`` -> ``features`` (see the module doc)."""

    def __init__(self, network: MatchingNetwork) -> None:
        super().__init__()
        self.network = copy.deepcopy(network)
        self.network.decision = None  # the tower's file does not carry the decision network's weights
        self.normalize = network.kind == "fast" and network.normalize

    def forward(self, image: Tensor) -> Tensor:
        """``(B, C, H, W)`` standardised image -> ``(B, F, H, W)`` descriptors (L2-normalised for fast networks)."""
        features = self.network.describe(image, same_padding=True)
        if self.normalize:
            features = self.network.similarity_features(features)
        return features.contiguous()


class DecisionGraph(nn.Module):
    """The decision network of an accurate / hybrid network: descriptor pairs -> matching cost ``sigmoid(logit)``."""

    def __init__(self, network: MatchingNetwork) -> None:
        super().__init__()
        if network.decision is None:
            raise InputError(f"DecisionGraph: {type(network).__name__} ({network.kind}) has no decision network")
        self.decision = network.decision

    def forward(self, desc_left: Tensor, desc_right: Tensor) -> Tensor:
        """``(N, F)`` left and right descriptors -> ``(N,)`` costs in ``(0, 1)``, lower is better."""
        return torch.sigmoid(self.decision(desc_left, desc_right))


class GDNGraph(nn.Module):
    """A Global Disparity Network's dense mode (``border="pad"``) on a raw cost volume, in one pass."""

    def __init__(self, network: GlobalDisparityNetwork) -> None:
        super().__init__()
        self.network = network

    def forward(self, cost: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``(B, D, H, W)`` cost -> ``log_prob`` ``(B, D, H, W)``, ``confidence`` and ``disparity`` ``(B, 1, H, W)``."""
        net = self.network
        h = 1.0 - torch.tanh(cost)
        for conv in net.convs:
            assert isinstance(conv, nn.Conv2d)
            h = F.relu(F.conv2d(h, conv.weight, None, padding=1))
        for i, fc in enumerate(net.fc):
            assert isinstance(fc, nn.Conv2d)
            h = F.conv2d(h, fc.weight, fc.bias)
            if i < 2 or net.relu_after_fc3:
                h = F.relu(h)
        hidden = F.relu(F.conv2d(h, net.conf_hidden.weight[:, :, None, None], net.conf_hidden.bias))
        logit = F.conv2d(hidden, net.conf_out.weight[:, :, None, None], net.conf_out.bias)
        log_prob = F.log_softmax(h, dim=1)
        disparity = torch.argmax(h, dim=1, keepdim=True).to(torch.float32)
        return log_prob, torch.sigmoid(logit), disparity


@dataclass(frozen=True)
class ExportedGraph:
    """One written file: what it holds and how to call it.

    Attributes:
        path: the file.
        graph: ``"tower"``, ``"decision"`` or ``"gdn"``.
        module: the PyTorch module that was exported (the reference of :func:`check_export`).
        inputs: the input names, in order.
        outputs: the output names, in order.
        metadata: the description recorded in the file.
        max_abs_diff: the largest absolute difference to PyTorch on an input of another size than the traced one
            (``None`` when not checked: ONNX without ``onnxruntime``).
    """

    path: Path
    graph: str
    module: nn.Module
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    metadata: dict[str, Any] = field(default_factory=dict)
    max_abs_diff: float | None = None


def decision_path(output: str | os.PathLike[str]) -> Path:
    """Where the decision graph of an accurate network goes next to its tower: ``net.onnx`` -> ``net.decision.onnx``."""
    path = Path(output)
    return path.with_name(f"{path.stem}.decision{path.suffix}")


def load_export_source(source: MatchingSource, map_location: str = "cpu") -> MatchingNetwork | GlobalDisparityNetwork:
    """The network of a pretrained name, a ``MatchingCostTask`` checkpoint or a ``GDNTask`` checkpoint, float32, eval.

    Matching networks come from :func:`~stereo_lightning.models.loading.load_matching_network`, a GDN from
    :func:`~stereo_lightning.models.loading.load_gdn` (in float32); which one is read from the file.

    Raises:
        InputError: a missing or unreadable file, or one that holds neither kind of network (naming the file).
    """
    owner = "export"
    if isinstance(source, str) and source in PRETRAINED_NAMES:
        return load_matching_network(source, owner=owner).float().eval()
    path = Path(source).expanduser()
    expected = (f"expected a MatchingCostTask or GDNTask checkpoint, or a pretrained name "
                f"({', '.join(PRETRAINED_NAMES)})")
    if not path.is_file():
        raise MissingFileError(f"{owner}: checkpoint {path} not found: {expected}")
    kind, _ = describe_checkpoint(read_torch_file(path, owner, map_location, expected=expected))
    if kind == "gdn":
        return load_gdn(path, map_location, precision="fp32", owner=owner).float().eval()
    return load_matching_network(path, map_location=map_location, owner=owner).float().eval()


def _sample_inputs(graph: str, module: nn.Module, height: int, width: int, batch: int) -> tuple[Tensor, ...]:
    """Random inputs of one size for ``graph`` (reproducible: a fixed seed per size)."""
    generator = torch.Generator().manual_seed(height * 1009 + width * 31 + batch)
    param = next(module.parameters())
    if graph == "tower":
        assert isinstance(module, TowerGraph)
        shape: tuple[int, ...] = (batch, module.network.in_channels, height, width)
        return (torch.randn(shape, generator=generator).to(param.device),)
    if graph == "decision":
        assert isinstance(module, DecisionGraph)
        rows = (batch * height * width, module.decision.num_features)
        return (torch.randn(rows, generator=generator).to(param.device),
                torch.randn(rows, generator=generator).to(param.device))
    assert isinstance(module, GDNGraph)
    cost = torch.randn((batch, module.network.num_disp, height, width), generator=generator)
    return (cost.to(param.device),)


_IO = {"tower": (("image",), ("features",)), "decision": (("desc_left", "desc_right"), ("cost",)),
       "gdn": (("cost",), ("log_prob", "confidence", "disparity"))}


def _dynamic_axes(graph: str) -> dict[str, dict[int, str]]:
    if graph == "decision":
        return {"desc_left": {0: "pairs"}, "desc_right": {0: "pairs"}, "cost": {0: "pairs"}}
    inputs, outputs = _IO[graph]
    return {name: {0: "batch", 2: "height", 3: "width"} for name in (*inputs, *outputs)}


def _metadata(graph: str, network: nn.Module) -> dict[str, Any]:
    inputs, outputs = _IO[graph]
    meta: dict[str, Any] = {"graph": graph, "network": type(network).__name__, "inputs": list(inputs),
                            "outputs": list(outputs)}
    if isinstance(network, MatchingNetwork):
        meta.update(kind=network.kind, in_channels=network.in_channels, num_features=network.num_features,
                    patch_size=network.patch_size, border_width=network.border_width,
                    one_sided_decision=network.one_sided_decision,
                    image="each image standardised on its own (zero mean, unit std), gray for in_channels=1")
        if graph == "tower":
            meta["features"] = ("L2-normalised: cost(d) = -<f_L(x), f_R(x - d)>" if network.kind == "fast"
                                else "raw descriptors for the decision graph")
    elif isinstance(network, GlobalDisparityNetwork):
        meta.update(num_disp=network.num_disp, border="pad",
                    cost="post-aggregation cost volume, lower is better; planes beyond the volume +inf")
    return meta


def _write_onnx(module: nn.Module, graph: str, sample: tuple[Tensor, ...], path: Path, meta: dict[str, Any]) -> None:
    onnx = _require("onnx")
    inputs, outputs = _IO[graph]
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        # The TorchScript-based exporter: the torch.export one needs onnxscript, and traces no better here.
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("ignore", category=TracerWarning)
        torch.onnx.export(module, sample, buffer,  # type: ignore[arg-type]  # a file object is accepted
                          input_names=list(inputs), output_names=list(outputs),
                          dynamic_axes=_dynamic_axes(graph), opset_version=ONNX_OPSET, dynamo=False)
    model = onnx.load_from_string(buffer.getvalue())
    entry = model.metadata_props.add()
    entry.key, entry.value = METADATA_KEY, json.dumps(meta, sort_keys=True)
    onnx.checker.check_model(model)
    path.write_bytes(model.SerializeToString())


def _write_torchscript(module: nn.Module, sample: tuple[Tensor, ...], path: Path, meta: dict[str, Any]) -> None:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=TracerWarning)
        traced = torch.jit.trace(module, sample, check_trace=False)  # type: ignore[no-untyped-call]
    extra = {f"{METADATA_KEY}.json": json.dumps(meta, sort_keys=True)}
    torch.jit.save(traced, str(path), _extra_files=extra)


def _require(name: str) -> Any:
    import importlib

    try:
        return importlib.import_module(name)
    except ImportError as err:
        raise InputError(f"export: the ONNX format needs the {name!r} package ({_PIP_HINT})") from err


def run_exported(path: str | os.PathLike[str], inputs: Sequence[Tensor], format: ExportFormat) -> list[Tensor]:
    """Run an exported file on CPU: onnxruntime for ONNX, ``torch.jit.load`` for TorchScript.

    Returns:
        The outputs, in the order of the graph's output names, as CPU tensors.
    """
    check_choice(format, EXPORT_FORMATS, "format", "export")
    if format == "torchscript":
        loaded = torch.jit.load(str(path), map_location="cpu")  # type: ignore[no-untyped-call]
        with torch.no_grad():
            result = loaded(*[t.cpu() for t in inputs])
        return list(result) if isinstance(result, tuple) else [result]
    ort = _require("onnxruntime")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    feeds = {arg.name: t.detach().cpu().numpy() for arg, t in zip(session.get_inputs(), inputs, strict=True)}
    return [torch.from_numpy(out) for out in session.run(None, feeds)]


def check_export(exported: ExportedGraph, format: ExportFormat, size: tuple[int, int], batch: int = 1) -> float:
    """The largest absolute difference between the exported file and PyTorch on random inputs of ``size``.

    Args:
        exported: a written graph (:func:`export_network`).
        format: its format.
        size: ``(H, W)`` of the inputs (the decision graph takes ``batch * H * W`` pairs).
        batch: the batch size.
    """
    sample = _sample_inputs(exported.graph, exported.module, size[0], size[1], batch)
    with torch.no_grad():
        reference = exported.module(*sample)
    expected = list(reference) if isinstance(reference, tuple) else [reference]
    got = run_exported(exported.path, sample, format)
    if len(got) != len(expected):
        raise RuntimeError(f"export: {exported.path} gives {len(got)} outputs, PyTorch {len(expected)}")
    worst = 0.0
    for out, ref in zip(got, expected, strict=True):
        if tuple(out.shape) != tuple(ref.shape):
            raise RuntimeError(f"export: {exported.path} gives shape {tuple(out.shape)} at size {size}, PyTorch "
                               f"{tuple(ref.shape)}")
        worst = max(worst, float((out.float() - ref.detach().cpu().float()).abs().max()))
    return worst


#: The traced input size and the size each written graph is checked at (another one: dynamic sizes are proven).
TRACE_SIZE, CHECK_SIZE = (24, 40), (19, 33)


def export_network(source: MatchingSource | MatchingNetwork | GlobalDisparityNetwork, format: ExportFormat,
                   output: str | os.PathLike[str], *, force: bool = False,
                   check: bool = True) -> list[ExportedGraph]:
    """Export a matching network (tower, and decision graph when it has one) or a GDN (see the module doc).

    Args:
        source: a pretrained name, a ``MatchingCostTask`` / ``GDNTask`` checkpoint or a network (on any device: a
            float32 CPU copy is traced, so the files hold no device).
        format: ``"onnx"`` or ``"torchscript"``.
        output: the file of the tower or the GDN; an accurate network's decision graph goes to
            :func:`decision_path` of it.
        force: replace existing files.
        check: run each written file on an input of another size than the traced one and record the largest
            absolute difference to PyTorch (ONNX: only where ``onnxruntime`` is installed).

    Returns:
        The written graphs, the tower (or GDN) first.

    Raises:
        InputError: an unknown format, an unreadable checkpoint, an existing output without ``force``, a missing
            ``onnx`` package.
    """
    check_choice(format, EXPORT_FORMATS, "format", "export")
    target = Path(output).expanduser()
    # A copy of a given network: tracing runs on the CPU in float32 and eval mode, the caller's module stays as it is.
    network = copy.deepcopy(source) if isinstance(source, nn.Module) else load_export_source(source)
    network = network.float().cpu().eval()
    graphs: list[tuple[str, nn.Module, Path]]
    if isinstance(network, GlobalDisparityNetwork):
        graphs = [("gdn", GDNGraph(network), target)]
    elif isinstance(network, MatchingNetwork):
        graphs = [("tower", TowerGraph(network), target)]
        if network.decision is not None:
            graphs.append(("decision", DecisionGraph(network), decision_path(target)))
    else:
        raise InputError(f"export: cannot export a {type(network).__name__}: expected a MatchingNetwork or a "
                         "GlobalDisparityNetwork")
    for _, _, path in graphs:
        if path.is_dir():
            raise InputError(f"export: --output {path} is a folder; give a file name")
        if path.exists() and not force:
            raise InputError(f"export: {path} exists; pass --force true to replace it")
    if format == "onnx":
        _require("onnx")
    written: list[ExportedGraph] = []
    with atomic_paths([path for _, _, path in graphs]) as temporaries:
        for (graph, module, path), tmp in zip(graphs, temporaries, strict=True):
            module.eval()
            sample = _sample_inputs(graph, module, *TRACE_SIZE, batch=1)
            meta = _metadata(graph, network)
            if format == "onnx":
                _write_onnx(module, graph, sample, tmp, meta)
            else:
                _write_torchscript(module, sample, tmp, meta)
            inputs, outputs = _IO[graph]
            exported = ExportedGraph(tmp, graph, module, inputs, outputs, meta)
            diff = None
            if check and (format == "torchscript" or _available("onnxruntime")):
                diff = check_export(exported, format, CHECK_SIZE, batch=2)
            written.append(ExportedGraph(path, graph, module, inputs, outputs, meta, diff))
    return written


def _available(name: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(name) is not None
