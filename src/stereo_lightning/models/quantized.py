"""int8 inference of a plain convolution tower (MC-CNN fast), the CPU default where a calibration exists.

``STEREO_LIGHTNING_TOWER_PRECISION`` picks it: ``auto`` (default) runs the int8 tower for a network it applies to
(below) whose weights have a calibration (shipped, or the file of ``STEREO_LIGHTNING_TOWER_CALIBRATION``) and the
float tower for every other network; ``int8`` requires it (an error where it does not apply); ``float`` is the
float reference. On the project's Middlebury dev pairs the int8 towers change the mean bad-2 of the whole fast
pipeline by +0.003 (``sl_fast_mb``) and +0.016 points (``mccnn_fast_mb``), and cut the fast KITTI pair's time on
2 AVX2 cores by about a fifth (``docs/benchmarks.md``).

The full-image description tower of :class:`~stereo_lightning.models.matching.mccnn.MCCNNFast` (3×3 convolutions
with ReLU between them) runs as PyTorch's quantized convolutions (the ``x86`` engine: FBGEMM / oneDNN, AVX2 or
AVX-512 VNNI): the first convolution (one or three input channels, ≈ 0.4 % of the work) stays float32, its ReLU
output is quantized to ``quint8``, every later convolution takes ``quint8`` activations and ``qint8`` weights
(symmetric, one scale per output channel) and accumulates in int32, the ReLU inside the convolution; the last
output is dequantized to float32 before the L2 normalisation and the dot-product volume, which stay as they are.

Activation ranges come from a calibration (:func:`calibrate_tower`: PyTorch's histogram observer of the ``x86``
engine, 7-bit activations (``reduce_range``) so that AVX2's 16-bit pair sums do not saturate inside the calibrated
range; beyond it an AVX2 and a VNNI CPU may differ by a step or two) on the training pairs of
``../shared/realdata`` (not the validation scenes of ``REALDATA_VAL_IDS``; ``benchmarks/calibrate_int8.py``).
:data:`SHIPPED_CALIBRATIONS` holds the result for the shipped / pretrained fast networks, keyed by a digest of
their weights; another network needs a calibration file (``STEREO_LIGHTNING_TOWER_CALIBRATION=<file.json>``,
written by :meth:`TowerCalibration.save`).

Where it applies: CPU networks whose tower is a plain stack of 3×3 stride-1 convolutions (``MCCNNFast``); elsewhere
(CUDA, λ-ResMatch, the accurate networks' decision head) ``auto`` takes the float tower and ``int8`` is refused with
an :class:`InputError` naming the variable. ``auto`` also falls back to the float tower, with a warning, where this
torch build cannot run the quantized convolutions (``torch.ao.quantization`` is deprecated upstream). The accuracy
and speed on this project's pairs are in ``docs/benchmarks.md``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import warnings
import weakref
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor, nn

from stereo_lightning.checks import check_choice
from stereo_lightning.errors import InputError
from stereo_lightning.files import atomic_write_text

__all__ = ["CALIBRATION_ENV", "PRECISION_ENV", "SHIPPED_CALIBRATIONS", "TOWER_PRECISIONS", "Int8Tower",
           "TowerCalibration", "build_int8_tower", "calibrate_tower", "int8_tower", "supports_int8",
           "tower_precision", "weights_digest"]

#: Environment variable selecting the tower precision of the CPU fast networks: ``auto`` (default), ``float`` or
#: ``int8``.
PRECISION_ENV = "STEREO_LIGHTNING_TOWER_PRECISION"
#: Environment variable naming a calibration file (:meth:`TowerCalibration.save`) for networks not in
#: :data:`SHIPPED_CALIBRATIONS`.
CALIBRATION_ENV = "STEREO_LIGHTNING_TOWER_CALIBRATION"
#: Accepted values of :data:`PRECISION_ENV`.
TOWER_PRECISIONS: tuple[str, ...] = ("auto", "float", "int8")
_ENGINE = "x86"


@dataclass(frozen=True)
class TowerCalibration:
    """Activation quantization of a tower: the ``quint8`` scale and zero point of each quantized tensor.

    Attributes:
        digest: :func:`weights_digest` of the network calibrated.
        scales: ``num_layers`` scales: the first convolution's (ReLU) output, then each later convolution's output.
        zero_points: the matching zero points (0 … 127: 7-bit activations).
        source: how the calibration was made (data and observer), for the record.
    """

    digest: str
    scales: tuple[float, ...]
    zero_points: tuple[int, ...]
    source: str = ""

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the calibration as JSON (atomically)."""
        atomic_write_text(path, json.dumps({"digest": self.digest, "scales": list(self.scales),
                                            "zero_points": list(self.zero_points), "source": self.source},
                                           indent=1) + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike[str], owner: str = CALIBRATION_ENV) -> TowerCalibration:
        """Read a file of :meth:`save`.

        Raises:
            InputError: a missing file or one that is not such a calibration.
        """
        try:
            content = json.loads(Path(path).read_text())
            calib = cls(str(content["digest"]), tuple(float(s) for s in content["scales"]),
                        tuple(int(z) for z in content["zero_points"]), str(content.get("source", "")))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"{owner}: {path} is not a tower calibration file ({exc})") from exc
        if len(calib.scales) != len(calib.zero_points) or not all(s > 0 for s in calib.scales):
            raise InputError(f"{owner}: {path} has {len(calib.scales)} scales and {len(calib.zero_points)} zero "
                             "points; expected as many, all scales positive")
        return calib


#: Calibrations of the fast networks this package loads by name (``benchmarks/calibrate_int8.py``), by digest.
_CALIBRATION_PAIRS = ("kitti2012_000070, eth3d_terrace_2s, mb2001_barn1, mb2001_poster, mb2005h_dolls, mbe3q_artl, "
                      "mbe3q_pianol, mb2006t3_lampshade2")
SHIPPED_CALIBRATIONS: dict[str, TowerCalibration] = {
    "fd9c7bc9dd721302": TowerCalibration(  # mccnn_fast_mb (the CNES MC-CNN fast Middlebury weights)
        "fd9c7bc9dd721302", (0.040083971, 0.037757456, 0.018307446, 0.01069048, 0.012014343), (0, 0, 0, 0, 63),
        f"mccnn_fast_mb: both views of {_CALIBRATION_PAIRS}"),
    "252cbf8695b321af": TowerCalibration(  # sl_fast_mb (shipped)
        "252cbf8695b321af", (0.040122114, 0.039213423, 0.017222855, 0.0085664, 0.009843139), (0, 0, 0, 0, 64),
        f"sl_fast_mb: both views of {_CALIBRATION_PAIRS}"),
}


def _convs(network: nn.Module) -> list[nn.Conv2d] | None:
    """The tower's convolutions when it is a plain stack of 3×3 stride-1 ungrouped convolutions, else ``None``."""
    convs = getattr(network, "convs", None)
    if not isinstance(convs, nn.ModuleList) or len(convs) < 2 or getattr(network, "relu_last", True):
        return None
    if getattr(network, "kind", None) != "fast":
        return None
    out: list[nn.Conv2d] = []
    for conv in convs:
        if not (isinstance(conv, nn.Conv2d) and tuple(conv.kernel_size) == (3, 3) and tuple(conv.stride) == (1, 1)
                and tuple(conv.dilation) == (1, 1) and conv.groups == 1 and conv.bias is not None):
            return None
        out.append(conv)
    return out


def supports_int8(network: nn.Module) -> bool:
    """Whether ``network``'s tower can run in int8 here: an MC-CNN-fast-like tower on the CPU, an x86 torch build."""
    params = next(network.parameters(), None)
    return (_convs(network) is not None and params is not None and params.device.type == "cpu"
            and _ENGINE in torch.backends.quantized.supported_engines)


def weights_digest(network: nn.Module) -> str:
    """SHA-256 (first 16 hex digits) of the tower's float32 weights and biases, in layer order."""
    convs = _convs(network)
    if convs is None:
        raise InputError(f"{PRECISION_ENV}: {type(network).__name__} has no plain 3x3 convolution tower")
    h = hashlib.sha256()
    for conv in convs:
        for t in (conv.weight, conv.bias):
            assert t is not None
            h.update(t.detach().to("cpu", torch.float32).contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


@contextlib.contextmanager
def _engine() -> Iterator[None]:
    """The quantized engine set to ``x86`` (weights are packed for the engine current at build time), restored."""
    previous = torch.backends.quantized.engine
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        warnings.filterwarnings("ignore", category=UserWarning, module=r"torch\.ao")
        warnings.filterwarnings("ignore", message=".*quantize_per_tensor.*")
        try:
            torch.backends.quantized.engine = _ENGINE
            yield
        finally:
            torch.backends.quantized.engine = previous


def _float_layer(conv: nn.Conv2d, x: Tensor, relu: bool = True) -> Tensor:
    """One same-padded float32 convolution (and ReLU) in the channels-last layout."""
    x = x.to(torch.float32).contiguous(memory_format=torch.channels_last)
    w = conv.weight.to(torch.float32).contiguous(memory_format=torch.channels_last)
    b = conv.bias.to(torch.float32) if conv.bias is not None else None
    y = nn.functional.conv2d(x, w, b, padding=1)
    return torch.relu_(y) if relu else y


def calibrate_tower(network: nn.Module, images: Iterable[Tensor], source: str = "") -> TowerCalibration:
    """Observe the float32 activations of ``network``'s full-image tower on ``images`` and fix their quantization.

    Args:
        network: an MC-CNN-fast-like network (:func:`supports_int8`).
        images: ``(1, C, H, W)`` network inputs (normalised as the pipeline feeds them), e.g. both views of the
            training pairs.
        source: a note stored with the result (what the images were).

    Returns:
        The calibration (the ``x86`` engine's histogram observer, 7-bit ``quint8``).

    Raises:
        InputError: a network without a plain tower, or no image.
    """
    from torch.ao.quantization import HistogramObserver

    convs = _convs(network)
    if convs is None:
        raise InputError(f"calibrate_tower: {type(network).__name__} has no plain 3x3 convolution tower")
    with _engine():
        observers = [HistogramObserver(dtype=torch.quint8, reduce_range=True) for _ in convs]
    seen = 0
    with torch.inference_mode():
        for image in images:
            x = image
            for i, conv in enumerate(convs):
                x = _float_layer(conv, x, relu=i < len(convs) - 1)
                observers[i](x)
            seen += 1
    if seen == 0:
        raise InputError("calibrate_tower: no calibration image")
    scales, zeros = [], []
    for obs in observers:
        scale, zero = obs.calculate_qparams()
        scales.append(float(scale.reshape(-1)[0]))
        zeros.append(int(zero.reshape(-1)[0]))
    return TowerCalibration(weights_digest(network), tuple(scales), tuple(zeros), source)


class Int8Tower(nn.Module):
    """The quantized full-image tower of one network (built by :func:`build_int8_tower`).

    ``forward`` takes the ``(B, C, H, W)`` network input and returns the ``(B, F, H, W)`` float32 channels-last
    descriptors of the same-padded tower (before the L2 normalisation).
    """

    def __init__(self, first: nn.Conv2d, body: nn.Sequential, scale: float, zero_point: int) -> None:
        """The float first convolution, the quantized layers and the quantization of the first one's output."""
        super().__init__()
        self.first = first
        self.body = body
        self.scale = scale
        self.zero_point = zero_point

    def forward(self, x: Tensor) -> Tensor:
        """Descriptors of ``x`` (float32, channels-last)."""
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*quantize_per_tensor.*")
            q = torch.quantize_per_tensor(_float_layer(self.first, x), self.scale, self.zero_point, torch.quint8)
        y = self.body(q).dequantize()
        return y.contiguous(memory_format=torch.channels_last)


def build_int8_tower(network: nn.Module, calibration: TowerCalibration) -> Int8Tower:
    """The quantized tower of ``network`` with ``calibration``'s activation ranges.

    Weights: symmetric ``qint8``, one scale per output channel (``max |w| / 127.5``, PyTorch's per-channel
    min-max observer); biases float32 (quantized inside the kernel).

    Raises:
        InputError: a network without a plain tower, or a calibration of other weights / another depth.
    """
    from torch.ao.nn.intrinsic.quantized import ConvReLU2d
    from torch.ao.nn.quantized import Conv2d as QConv2d
    from torch.ao.quantization import PerChannelMinMaxObserver

    convs = _convs(network)
    if convs is None:
        raise InputError(f"{PRECISION_ENV}: {type(network).__name__} has no plain 3x3 convolution tower")
    digest = weights_digest(network)
    if calibration.digest != digest or len(calibration.scales) != len(convs):
        raise InputError(f"{PRECISION_ENV}: the calibration is of weights {calibration.digest} with "
                         f"{len(calibration.scales)} layers, the network's are {digest} with {len(convs)}: "
                         f"calibrate this network (calibrate_tower) and name the file in {CALIBRATION_ENV}")
    layers: list[nn.Module] = []
    with _engine(), torch.no_grad():
        for i, conv in enumerate(convs[1:], start=1):
            weight = conv.weight.detach().to("cpu", torch.float32)
            obs = PerChannelMinMaxObserver(ch_axis=0, dtype=torch.qint8, qscheme=torch.per_channel_symmetric)
            obs(weight)
            w_scale, w_zero = obs.calculate_qparams()
            qweight = torch.quantize_per_channel(weight, w_scale.to(torch.float64), w_zero.to(torch.int64), 0,
                                                 torch.qint8)
            cls = ConvReLU2d if i < len(convs) - 1 else QConv2d
            q = cls(conv.in_channels, conv.out_channels, 3, padding=1)  # type: ignore[no-untyped-call]
            assert conv.bias is not None
            q.set_weight_bias(qweight, conv.bias.detach().to("cpu", torch.float32))
            q.scale = calibration.scales[i]
            q.zero_point = calibration.zero_points[i]
            layers.append(q)
    first = nn.Conv2d(convs[0].in_channels, convs[0].out_channels, 3, padding=1)
    first.load_state_dict({k: v.detach().to("cpu", torch.float32) for k, v in convs[0].state_dict().items()})
    return Int8Tower(first, nn.Sequential(*layers), calibration.scales[0], calibration.zero_points[0]).eval()


def tower_precision() -> str:
    """``$STEREO_LIGHTNING_TOWER_PRECISION`` (``auto`` when unset).

    Raises:
        InputError: a value other than ``auto`` / ``float`` / ``int8``.
    """
    value = os.environ.get(PRECISION_ENV, "").strip().lower() or "auto"
    return check_choice(value, TOWER_PRECISIONS, PRECISION_ENV, "the matching network")


_CACHE: weakref.WeakKeyDictionary[nn.Module, tuple[str, str, Int8Tower]] = weakref.WeakKeyDictionary()
#: The error of a failed ``auto`` build in this process (then ``auto`` keeps to the float tower).
_AUTO_FAILED: list[str] = []


def _calibration_for(network: nn.Module, digest: str, strict: bool = True) -> TowerCalibration | None:
    """The calibration of ``$STEREO_LIGHTNING_TOWER_CALIBRATION``, else the shipped one of these weights.

    ``strict`` (``int8``): the file whatever weights it is of (a mismatch is refused by :func:`build_int8_tower`)
    and an error without any; otherwise (``auto``) only a calibration of these weights, or ``None``.
    """
    path = os.environ.get(CALIBRATION_ENV, "").strip()
    if path:
        calibration = TowerCalibration.load(path)
        if strict or calibration.digest == digest:
            return calibration
    if digest in SHIPPED_CALIBRATIONS:
        return SHIPPED_CALIBRATIONS[digest]
    if not strict:
        return None
    raise InputError(f"{PRECISION_ENV}=int8: no calibration for the weights of this {type(network).__name__} "
                     f"(digest {digest}; shipped: {', '.join(sorted(SHIPPED_CALIBRATIONS)) or 'none'}): write one "
                     f"with stereo_lightning.models.quantized.calibrate_tower(...).save(path) and set "
                     f"{CALIBRATION_ENV}=path")


def int8_tower(network: nn.Module) -> Int8Tower | None:
    """The int8 tower to use for ``network``'s full-image descriptors, or ``None`` for the float tower.

    ``$STEREO_LIGHTNING_TOWER_PRECISION``: ``float`` gives ``None``; ``auto`` (default) the int8 tower where it
    applies (:func:`supports_int8`) and a calibration of these weights exists (the file of
    ``$STEREO_LIGHTNING_TOWER_CALIBRATION`` when it is of these weights, else a shipped one), else ``None``;
    ``int8`` the int8 tower. The tower is built once per network and calibration (cached; rebuilt when the weights
    change).

    Raises:
        InputError: ``int8`` for a network or device where it does not apply, or without a calibration.
    """
    precision = tower_precision()
    if precision == "float":
        return None
    strict = precision == "int8"
    if not supports_int8(network):
        if not strict:
            return None
        raise InputError(f"{PRECISION_ENV}=int8 applies to MC-CNN-fast-like towers (3x3 convolutions) on an x86 "
                         f"CPU; this {type(network).__name__} is not one (unset the variable)")
    if not strict and _AUTO_FAILED:
        return None
    digest = weights_digest(network)
    source = os.environ.get(CALIBRATION_ENV, "").strip()
    cached = _CACHE.get(network)
    if cached is not None and cached[0] == digest and cached[1] == source:
        return cached[2]  # built for these weights and calibration source: no file read per pair
    calibration = _calibration_for(network, digest, strict)
    if calibration is None:
        return None
    try:
        tower = build_int8_tower(network, calibration)
    except (ImportError, AttributeError, RuntimeError, NotImplementedError) as err:
        if strict:
            raise
        _AUTO_FAILED.append(repr(err))
        warnings.warn(f"{PRECISION_ENV}=auto: the int8 tower could not be built here ({err!r}); the float "
                      f"tower runs instead (set {PRECISION_ENV}=float to silence this)", stacklevel=2)
        return None
    _CACHE[network] = (digest, source, tower)
    return tower

