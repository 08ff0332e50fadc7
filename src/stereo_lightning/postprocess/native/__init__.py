"""Optional native CPU kernels, compiled on first use with the system C compiler and loaded through ctypes.

The tensor implementations in :mod:`stereo_lightning.postprocess` are the reference and run on every device;
these kernels are a faster CPU path for the steps whose tensor form is a long chain of small ops (the SGM
recursion, CBCA's per-disparity prefix sums, the median's sort, the gated Gaussian's one op per window tap and the
fast networks' dot-product volume, whose tensor form is ≈ 240 tiles of matrix products per KITTI pair; that builder
is handed to :mod:`stereo_lightning.models.cost_volume` when this module is imported). The one-volume SGM also has an
int16 form (``sgm_int16.c``, opt-in: :func:`sgm_precision`).
Each kernel is one OpenMP region with a dynamic schedule, so a thread preempted by another process does not stall
the others at thousands of barriers. They are built from the C sources next to this file with
``cc -O3 -march=native -fopenmp`` into ``$STEREO_LIGHTNING_CACHE`` (default ``~/.cache/stereo_lightning``), keyed
by the source, the compiler flags and the CPU, so a cache shared between machines never runs code built for another
CPU. ``STEREO_LIGHTNING_NATIVE_MARCH`` replaces ``native`` in ``-march`` (e.g. ``x86-64-v3``: AVX2 + FMA + F16C
only, to build for an older CPU of a cluster or to measure the AVX2 code paths on an AVX-512 machine). Where
no compiler is found, the build fails, or ``STEREO_LIGHTNING_NATIVE=0`` is set, :func:`available` is ``False``
and callers use the tensor code (``backend="auto"``); asking for ``backend="native"`` then raises with the
reason.
"""

from __future__ import annotations

import ctypes
import os
import platform
import shutil
import subprocess
import threading
from pathlib import Path
from typing import Literal

import torch
from torch import Tensor

from stereo_lightning.checks import BACKENDS, check_choice
from stereo_lightning.errors import InputError
from stereo_lightning.files import atomic_path, bytes_sha256
from stereo_lightning.models import cost_volume as _cost_volume

__all__ = [
    "Backend",
    "NativeUnavailableError",
    "available",
    "build_flags",
    "cbca",
    "cbca_arms",
    "dot_left_volume",
    "gated_gaussian",
    "median",
    "mismatch_interpolation",
    "sgm4",
    "sgm4_one_volume",
    "sgm_precision",
    "unavailable_reason",
    "use_native",
]

SgmPrecision = Literal["float32", "int16"]
"""Arithmetic of the one-volume SGM kernel: ``float32`` (the reference) or ``int16`` (``sgm_int16.c``)."""
SGM_PRECISIONS: tuple[str, ...] = ("float32", "int16")

Backend = Literal["auto", "torch", "native"]
"""Implementation of a post-processing step: ``auto`` (the native CPU kernel for float32 CPU tensors where it
builds, else the tensor code), ``torch`` (the tensor code, every device) or ``native``."""

_SOURCES = ("sgm.c", "sgm_one_volume.c", "sgm_int16.c", "cbca.c", "refine.c", "dot_volume.c")
_HEADERS = ("sgm_common.h", "one_volume_view.h", "team.h")
_FLAGS = ("-fopenmp", "-ffp-contract=off", "-shared", "-fPIC", "-std=c99")  # after -O3 and -march (build_flags)
_MARCH_VARIABLE = "STEREO_LIGHTNING_NATIVE_MARCH"

_lock = threading.Lock()
_library: ctypes.CDLL | None = None
_error: str | None = None


class NativeUnavailableError(RuntimeError):
    """The native kernels could not be built or loaded (the message says why)."""


def _cache_dir() -> Path:
    root = os.environ.get("STEREO_LIGHTNING_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "stereo_lightning"


def _cpu_signature() -> str:
    """The CPU's model and feature flags (``-march=native`` code is only valid on the same kind of CPU)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return platform.processor() or platform.machine()
    wanted = [line for line in text.splitlines() if line.startswith(("model name", "flags", "Features"))]
    return "\n".join(sorted(set(wanted))) or platform.machine()


def build_flags() -> tuple[str, ...]:
    """The compiler flags of the kernels: ``_FLAGS`` and ``-march=$STEREO_LIGHTNING_NATIVE_MARCH`` (``native``).

    Raises:
        InputError: a target that is not a plain name (letters, digits, ``-``, ``_``, ``.``).
    """
    march = os.environ.get(_MARCH_VARIABLE, "").strip() or "native"
    if not march.replace("-", "").replace("_", "").replace(".", "").isalnum():
        raise InputError(f"{_MARCH_VARIABLE}={march!r}: expected a target name of the C compiler's -march "
                         "(e.g. native, x86-64-v3, znver4)")
    return ("-O3", f"-march={march}", *_FLAGS)


def _build(compiler: str) -> Path:
    here = Path(__file__).parent
    sources = [here / name for name in _SOURCES]
    flags = build_flags()
    digest = bytes_sha256(*(path.read_bytes() for path in [*sources, *(here / name for name in _HEADERS)]),
                          " ".join((compiler, *flags)).encode(), _cpu_signature().encode())
    target = _cache_dir() / f"libstereo_lightning_{digest[:16]}.so"
    if target.exists():
        return target
    # Build next to the target and rename: a concurrent or interrupted build never leaves a partial library.
    with atomic_path(target, durable=False) as tmp:
        cmd = [compiler, *flags, "-o", str(tmp), *map(str, sources), "-lm"]
        result = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
        if result.returncode != 0:
            raise NativeUnavailableError(f"`{' '.join(cmd)}` failed:\n{result.stderr.strip()[-2000:]}")
    return target


def _load() -> ctypes.CDLL | None:
    global _library, _error
    with _lock:
        if _library is not None or _error is not None:
            return _library
        if os.environ.get("STEREO_LIGHTNING_NATIVE", "1").strip().lower() in ("0", "false", "no", "off"):
            _error = "disabled by STEREO_LIGHTNING_NATIVE=0"
            return None
        compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
        if compiler is None:
            _error = "no C compiler found (set CC or install gcc)"
            return None
        try:
            lib = ctypes.CDLL(str(_build(compiler)))
        except (OSError, subprocess.SubprocessError, NativeUnavailableError) as err:
            _error = f"could not build or load the native kernels: {err}"
            return None
        f, i, p = ctypes.c_float, ctypes.c_int, ctypes.c_void_p
        lib.sl_sgm4.argtypes = [p, p, p, p, i, i, i, i, i, f, f, f, f, f, f, i]
        lib.sl_sgm4.restype = i
        lib.sl_sgm4_one_volume.argtypes = [p, p, p, p, p, i, i, i, i, i, i, i, f, f, f, f, f, f, f, i, i, i]
        lib.sl_sgm4_one_volume.restype = i
        lib.sl_cbca.argtypes = [p, p, p, p, i, i, i, i, i, i]
        lib.sl_cbca.restype = i
        lib.sl_gated_gaussian.argtypes = [p, p, i, i, i, p, i, f, i]
        lib.sl_gated_gaussian.restype = i
        lib.sl_median.argtypes = [p, p, i, i, i, i, i]
        lib.sl_median.restype = i
        lib.sl_mismatch.argtypes = [p, p, p, i, i, i, p, p, i, i]
        lib.sl_mismatch.restype = i
        lib.sl_sgm4_int16.argtypes = [p, p, p, p, p, i, i, i, i, i, i, i, f, f, f, i, p, p, p, f, i, i]
        lib.sl_sgm4_int16.restype = i
        lib.sl_dot_left_volume.argtypes = [p, p, p, i, i, i, i, i, i, f, i]
        lib.sl_dot_left_volume.restype = i
        _library = lib
        return _library


def available() -> bool:
    """Whether the native kernels are built and loaded (builds them on the first call)."""
    return _load() is not None


def use_native(backend: str, tensor: Tensor, fn: str, takes: bool = True, needs: str = "a float32 CPU volume") -> bool:
    """Whether ``backend`` runs a native kernel on ``tensor``: ``"native"``, or ``"auto"`` where it applies and builds.

    Args:
        backend: ``"auto"``, ``"torch"`` or ``"native"``.
        tensor: the kernel's main input: a ``(B, D, H, W)`` volume or a ``(B, 1, H, W)`` map (the kernels take
            float32 CPU tensors).
        fn: the public function, for the messages.
        takes: the kernel's other conditions on the inputs.
        needs: what the kernel takes, for the message of ``"native"`` on inputs it does not take.

    Raises:
        InputError: an unknown ``backend``, or ``"native"`` for inputs the kernel does not take (a tensor that is
            not float32 on the CPU).
    """
    check_choice(backend, BACKENDS, "backend", fn)
    applies = tensor.device.type == "cpu" and tensor.dtype == torch.float32 and takes
    if backend == "native" and not applies:
        raise InputError(f"{fn}: backend='native' needs {needs}, got {tensor.dtype} on {tensor.device}")
    return backend == "native" or (backend == "auto" and applies and available())


def unavailable_reason() -> str | None:
    """Why :func:`available` is ``False`` (``None`` when it is ``True``)."""
    _load()
    return _error


def _require() -> ctypes.CDLL:
    lib = _load()
    if lib is None:
        raise NativeUnavailableError(f"native CPU kernels unavailable: {_error}")
    return lib


def sgm4(cost: Tensor, ref: Tensor, other: Tensor, direction: int, p2: float, ratio: float, q1: float, q2: float,
         alpha1: float, tau: float) -> Tensor:
    """Four-path SGM of a float32 CPU volume; the arguments of :func:`..sgm.semi_global_matching` after its checks.

    ``cost`` is ``(B, D, H, W)``, ``ref`` / ``other`` ``(B, H, W)`` (the images of ``D1`` / ``D2``), ``p2`` the
    absolute large penalty and ``ratio = P1 / P2``. Returns a new ``(B, D, H, W)`` float32 tensor.
    """
    lib = _require()
    cost = cost.contiguous()
    ref = ref.to(torch.float32).contiguous()
    other = other.to(torch.float32).contiguous()
    batch, num_disp, height, width = cost.shape
    out = torch.empty_like(cost)
    status = lib.sl_sgm4(cost.data_ptr(), out.data_ptr(), ref.data_ptr(), other.data_ptr(), batch, num_disp,
                         height, width, int(direction), float(p2), float(ratio), float(q1), float(q2),
                         float(alpha1), float(tau), max(1, torch.get_num_threads()))
    if status != 0:
        raise MemoryError("sgm4: could not allocate the per-thread work buffers")
    return out


def sgm_precision(precision: str | None = None) -> str:
    """The one-volume SGM precision: ``precision``, else ``$STEREO_LIGHTNING_SGM_PRECISION``, else ``float32``.

    Raises:
        InputError: a value that is not ``float32`` or ``int16``.
    """
    if precision is None:
        precision = os.environ.get("STEREO_LIGHTNING_SGM_PRECISION", "").strip().lower() or "float32"
        return check_choice(precision, SGM_PRECISIONS, "STEREO_LIGHTNING_SGM_PRECISION", "sgm4_one_volume")
    return check_choice(precision, SGM_PRECISIONS, "precision", "sgm4_one_volume")


#: Largest quantised path value of the int16 kernel plus the small penalty (below ``INT16_MAX``, rounding slack).
INT16_PATH_LIMIT = 32000


def int16_quantisation(cost_min: float, cost_max: float, p2: float, ratio: float, q1: float, q2: float,
                       alpha1: float) -> tuple[float, float, int, list[int], list[int], list[int]]:
    """``(offset, scale, qmax, P2, P1 horizontal, P1 vertical α1)`` of the int16 SGM for costs in the range given.

    A path value is at most ``qmax + max P2`` and a step adds at most ``max P1`` to it before the minimum:
    ``scale`` is the largest with ``scale · (range + max P2 + max P1) <= INT16_PATH_LIMIT``; the penalties are
    ``round(scale · P)`` for the three gradient cases (both below τ, otherwise, both above).
    """
    p2s = [p2, p2 / q1, p2 / (q1 * q2)]
    small = max(ratio, ratio / alpha1)
    span = max(cost_max - cost_min, 0.0)
    scale = INT16_PATH_LIMIT / (span + max(p2s) * (1.0 + small))
    return (cost_min, scale, int(span * scale + 0.5), [int(scale * p + 0.5) for p in p2s],
            [int(scale * ratio * p + 0.5) for p in p2s], [int(scale * (ratio / alpha1) * p + 0.5) for p in p2s])


def sgm4_one_volume(cost: Tensor, acc: Tensor, ref: Tensor, other: Tensor, direction: int, border: int,
                    invalid: float, p2: float, ratio: float, q1: float, q2: float, alpha1: float, tau: float, *,
                    normalize: bool, write_back: bool, precision: str | None = None,
                    quantisation: tuple[float, float, int, list[int], list[int], list[int]] | None = None) -> Tensor:
    """Four-path SGM of one view of the raw left volume ``cost``, fused with winner-takes-all.

    ``cost`` and ``acc`` are contiguous ``(B, D, H, W)`` CPU tensors of the same dtype (float32 or float16):
    ``cost`` the left-reference volume without the border fix, ``acc`` the work volume, which holds the post-SGM
    volume of the view afterwards when ``write_back`` is set (shifted by its per-pixel minimum with
    ``normalize``). ``direction`` picks the view (``-1`` left, ``+1`` right, read through the index map of
    :mod:`~stereo_lightning.postprocess.one_volume`), ``border`` the columns of the border fix, ``invalid`` the
    cost of the entries without a partner pixel; the penalties are those of :func:`sgm4`. Returns the
    ``(B, 1, H, W)`` float32 arg-min disparities (first minimum).

    ``precision`` (:func:`sgm_precision`): ``"int16"`` runs ``sgm_int16.c``: the costs quantised to int16 over the
    range of ``cost`` and ``invalid`` (:func:`int16_quantisation`, or the given ``quantisation``), four-path sums in
    int32; the written-back volume is shifted by its per-pixel minimum whatever ``normalize``.
    """
    lib = _require()
    if sgm_precision(precision) == "int16":
        return _sgm4_int16(lib, cost, acc, ref, other, direction, border, invalid, p2, ratio, q1, q2, alpha1, tau,
                           write_back, quantisation)
    if cost.dtype not in (torch.float32, torch.float16) or acc.dtype != cost.dtype or acc.shape != cost.shape:
        raise ValueError(f"sgm4_one_volume: cost and acc must be float32 or float16 volumes of one shape and dtype, "
                         f"got {cost.dtype} {tuple(cost.shape)} and {acc.dtype} {tuple(acc.shape)}")
    if not cost.is_contiguous() or not acc.is_contiguous() or cost.device.type != "cpu":
        raise ValueError("sgm4_one_volume: cost and acc must be contiguous CPU tensors")
    ref = ref.to(torch.float32).contiguous()
    other = other.to(torch.float32).contiguous()
    batch, num_disp, height, width = cost.shape
    disp = torch.empty((batch, 1, height, width), dtype=torch.float32)
    status = lib.sl_sgm4_one_volume(cost.data_ptr(), acc.data_ptr(), disp.data_ptr(), ref.data_ptr(),
                                    other.data_ptr(), int(cost.dtype == torch.float16), batch, num_disp, height,
                                    width, int(direction), int(border), float(invalid), float(p2), float(ratio),
                                    float(q1), float(q2), float(alpha1), float(tau), int(normalize),
                                    int(write_back), max(1, torch.get_num_threads()))
    if status != 0:
        raise MemoryError("sgm4_one_volume: could not allocate the per-thread work buffers")
    return disp


def dot_left_volume(left_rows: Tensor, right_rows: Tensor, out: Tensor, invalid: float) -> None:
    """The left-reference dot-product volume ``out[b, d, y, x] = -<l[b, y, x], r[b, y, x - d]>``, in place.

    ``left_rows`` / ``right_rows`` are contiguous float32 ``(B, H, W, F)`` CPU descriptor rows, ``out`` a contiguous
    float32 or float16 ``(B, D, H, W)`` CPU tensor; entries with ``x < d`` get ``invalid``
    (:func:`stereo_lightning.models.cost_volume.dot_product_left_volume`).
    """
    lib = _require()
    if left_rows.dtype != torch.float32 or right_rows.shape != left_rows.shape or right_rows.dtype != torch.float32:
        raise ValueError("dot_left_volume: left_rows and right_rows must be float32 (B, H, W, F) tensors of one shape")
    if not left_rows.is_contiguous() or not right_rows.is_contiguous() or not out.is_contiguous():
        raise ValueError("dot_left_volume: the rows and out must be contiguous")
    if out.dtype not in (torch.float32, torch.float16) or out.device.type != "cpu" or left_rows.device.type != "cpu":
        raise ValueError(f"dot_left_volume: out must be a float32 or float16 CPU tensor, got {out.dtype} "
                         f"on {out.device}")
    batch, height, width, nf = left_rows.shape
    if out.dim() != 4 or out.shape[0] != batch or tuple(out.shape[2:]) != (height, width):
        raise ValueError(f"dot_left_volume: out must be ({batch}, D, {height}, {width}), got {tuple(out.shape)}")
    status = lib.sl_dot_left_volume(left_rows.data_ptr(), right_rows.data_ptr(), out.data_ptr(),
                                    int(out.dtype == torch.float16), batch, out.shape[1], height, width, nf,
                                    float(invalid), max(1, torch.get_num_threads()))
    if status != 0:
        raise MemoryError("dot_left_volume: could not allocate the per-thread work buffers")


def _dot_volume_hook(left_rows: Tensor, right_rows: Tensor, out: Tensor, invalid: float, required: bool) -> bool:
    """The native builder of :mod:`stereo_lightning.models.cost_volume` (``False`` where the kernels do not build).

    Raises:
        NativeUnavailableError: when ``required`` and the kernels do not build.
    """
    if not required and not available():
        return False
    dot_left_volume(left_rows, right_rows, out, invalid)
    return True


def _sgm4_int16(lib: ctypes.CDLL, cost: Tensor, acc: Tensor, ref: Tensor, other: Tensor, direction: int,
                border: int, invalid: float, p2: float, ratio: float, q1: float, q2: float, alpha1: float,
                tau: float, write_back: bool,
                quantisation: tuple[float, float, int, list[int], list[int], list[int]] | None) -> Tensor:
    if cost.dtype not in (torch.float32, torch.float16) or acc.dtype != cost.dtype or acc.shape != cost.shape:
        raise ValueError(f"sgm4_one_volume: cost and acc must be float32 or float16 volumes of one shape and dtype, "
                         f"got {cost.dtype} {tuple(cost.shape)} and {acc.dtype} {tuple(acc.shape)}")
    if not cost.is_contiguous() or not acc.is_contiguous() or cost.device.type != "cpu":
        raise ValueError("sgm4_one_volume: cost and acc must be contiguous CPU tensors")
    if quantisation is None:
        low, high = torch.aminmax(cost)
        quantisation = int16_quantisation(min(float(low), invalid), max(float(high), invalid), p2, ratio, q1, q2,
                                          alpha1)
    offset, scale, qmax, p2q, p1hq, p1vq = quantisation
    if max(p2q) + max(max(p1hq), max(p1vq)) + qmax > 32767:
        raise ValueError(f"sgm4_one_volume: int16 quantisation out of range (qmax {qmax}, P2 {p2q}, P1 {p1hq})")
    tables = [torch.tensor(t, dtype=torch.int16) for t in (p2q, p1hq, p1vq)]
    ref = ref.to(torch.float32).contiguous()
    other = other.to(torch.float32).contiguous()
    batch, num_disp, height, width = cost.shape
    disp = torch.empty((batch, 1, height, width), dtype=torch.float32)
    status = lib.sl_sgm4_int16(cost.data_ptr(), acc.data_ptr(), disp.data_ptr(), ref.data_ptr(), other.data_ptr(),
                               int(cost.dtype == torch.float16), batch, num_disp, height, width, int(direction),
                               int(border), float(invalid), float(offset), float(scale), int(qmax),
                               tables[0].data_ptr(), tables[1].data_ptr(), tables[2].data_ptr(), float(tau),
                               int(write_back), max(1, torch.get_num_threads()))
    if status != 0:
        raise MemoryError("sgm4_one_volume: could not allocate the per-thread work buffers")
    return disp


def cbca_arms(arms: Tensor) -> Tensor:
    """``(B, 4, H, W)`` int32 ``[first column, end column, first row, end row]`` of :func:`..cbca.cross_arms`."""
    bounds = torch.stack([arms[:, 0] + 1, arms[:, 1], arms[:, 2] + 1, arms[:, 3]], dim=1)
    return bounds.to(torch.int32).contiguous()


def cbca(cost: Tensor, ref_bounds: Tensor, other_bounds: Tensor, direction: int) -> Tensor:
    """One CBCA pass of a float32 CPU volume with the :func:`cbca_arms` bounds of the two images' arms.

    Returns a new ``(B, D, H, W)`` float32 tensor.
    """
    lib = _require()
    cost = cost.contiguous()
    batch, num_disp, height, width = cost.shape
    out = torch.empty_like(cost)
    status = lib.sl_cbca(cost.data_ptr(), out.data_ptr(), ref_bounds.data_ptr(), other_bounds.data_ptr(), batch,
                         num_disp, height, width, int(direction), max(1, torch.get_num_threads()))
    if status != 0:
        raise MemoryError("cbca: could not allocate the per-thread work buffers")
    return out


def gated_gaussian(disp: Tensor, weights: Tensor, threshold: float) -> Tensor:
    """Gated Gaussian of float32 CPU disparities; the arguments of :func:`..disparity.gated_gaussian_filter`.

    ``disp`` is ``(B, 1, H, W)`` (finite), ``weights`` the ``(2r+1, 2r+1)`` window. Returns a new float32 tensor.
    """
    lib = _require()
    disp = disp.contiguous()
    window = weights.to(torch.float32).contiguous()
    batch, _, height, width = disp.shape
    out = torch.empty_like(disp)
    status = lib.sl_gated_gaussian(disp.data_ptr(), out.data_ptr(), batch, height, width, window.data_ptr(),
                                   window.shape[0] // 2, float(threshold), max(1, torch.get_num_threads()))
    if status != 0:
        raise MemoryError("gated_gaussian: could not allocate the per-thread work buffers")
    return out


#: Largest window side of :func:`median` (the sorting network holds at most 256 keys).
MEDIAN_MAX_SIZE = 15


def median(disp: Tensor, size: int) -> Tensor:
    """``size x size`` border-aware median of float32 CPU disparities (:func:`..disparity.median_filter`).

    ``disp`` is ``(B, 1, H, W)`` without NaN; ``size`` odd, at most :data:`MEDIAN_MAX_SIZE`. Returns a new tensor.
    """
    lib = _require()
    if size > MEDIAN_MAX_SIZE:
        raise ValueError(f"median: size must be at most {MEDIAN_MAX_SIZE}, got {size}")
    disp = disp.contiguous()
    batch, _, height, width = disp.shape
    out = torch.empty_like(disp)
    status = lib.sl_median(disp.data_ptr(), out.data_ptr(), batch, height, width, int(size),
                           max(1, torch.get_num_threads()))
    if status != 0:
        raise MemoryError("median: could not allocate the per-thread work buffers")
    return out


def mismatch_interpolation(disp: Tensor, labels: Tensor, directions: Tensor) -> Tensor:
    """:func:`..disparity.interpolate_mismatches` of float32 CPU disparities with int8 ``(B, H, W)`` labels.

    ``directions`` is the ``(K, 2)`` int32 tensor of doubled ``(dx, dy)`` steps (``K <= 64``). Returns a new tensor.
    """
    lib = _require()
    disp = disp.contiguous()
    labels = labels.contiguous()
    steps = directions.to(torch.int32)
    dx2, dy2 = steps[:, 0].contiguous(), steps[:, 1].contiguous()
    batch, _, height, width = disp.shape
    out = torch.empty_like(disp)
    status = lib.sl_mismatch(disp.data_ptr(), labels.data_ptr(), out.data_ptr(), batch, height, width,
                             dx2.data_ptr(), dy2.data_ptr(), int(steps.shape[0]), max(1, torch.get_num_threads()))
    if status != 0:
        raise ValueError("mismatch_interpolation: at most 64 directions")
    return out


# The networks build their own volumes and do not import the post-processing: the native dot-product builder is
# handed to them here (the tensor code runs where this module is not imported or the kernels do not build).
_cost_volume.register_native_dot_volume(_dot_volume_hook)
