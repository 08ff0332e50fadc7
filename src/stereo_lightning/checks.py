"""Argument checks shared by the public entry points (tensor shapes, choices, integer ranges).

Every check raises with a message that names the calling function (``fn``), the argument and what was wrong, e.g.
``semi_global_matching: cost must be (B, D, H, W), got shape (2, 3)``. Shapes are written as space-separated
dimension names, as in::

    check_shape(cost, "B D H W", "cost", "semi_global_matching")
    check_shape(disp, "B 1 H W", "disp", "median_filter")   # a number fixes the size of that dimension

The checks run where a value enters the library (functions and module constructors of ``postprocess``, the tasks);
internal helpers trust their callers.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, TypeVar

import numpy as np
from torch import Tensor

from stereo_lightning.errors import InputError

__all__ = [
    "BACKENDS",
    "channel0",
    "check_channels",
    "check_choice",
    "check_cost_volume",
    "check_direction",
    "check_float_tensor",
    "check_fraction",
    "check_intensity",
    "check_max_disp",
    "check_optional_int",
    "check_positive",
    "check_positive_int",
    "check_same_shape",
    "check_shape",
    "check_size",
    "check_tensor",
    "format_choices",
]

T = TypeVar("T")

#: Implementations of CBCA and SGM (``postprocess.cbca``, ``postprocess.sgm``).
BACKENDS: tuple[str, ...] = ("auto", "torch", "native")


def format_choices(choices: Iterable[Any]) -> str:
    """``('a', 'b', 'c')`` -> ``"'a', 'b' or 'c'"``."""
    items = [repr(c) for c in choices]
    return items[0] if len(items) == 1 else f"{', '.join(items[:-1])} or {items[-1]}"


def check_choice(value: T, choices: Iterable[Any], name: str, fn: str) -> T:
    """Check that ``value`` is one of ``choices`` (the runtime check of a ``Literal`` argument).

    Args:
        value: the argument.
        choices: the accepted values.
        name: argument name, for the message.
        fn: the calling function or class, for the message.

    Returns:
        ``value``.

    Raises:
        ValueError: ``"{fn}: {name} must be 'a', 'b' or 'c', got 'x'"``.
    """
    options = tuple(choices)
    if isinstance(value, bool) or value not in options:
        raise InputError(f"{fn}: {name} must be {format_choices(options)}, got {value!r}")
    return value


def check_positive_int(value: object, name: str, fn: str, minimum: int = 0) -> int:
    """Check that ``value`` is an ``int`` (not a ``bool``) ``>= minimum``.

    Raises:
        ValueError: ``"{fn}: {name} must be an int >= {minimum}, got {value!r}"``.
    """
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise InputError(f"{fn}: {name} must be an int >= {minimum}, got {value!r}")
    return value


def check_optional_int(value: object, name: str, fn: str, minimum: int = 0) -> int | None:
    """``None``, or :func:`check_positive_int`.

    Raises:
        InputError: ``"{fn}: {name} must be None or an int >= {minimum}, got {value!r}"``.
    """
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise InputError(f"{fn}: {name} must be None or an int >= {minimum}, got {value!r}")
    return value


def check_channels(value: object, fn: str, name: str = "channels") -> int:
    """Check an image channel count: 1 (gray) or 3 (RGB).

    Raises:
        InputError: ``"{fn}: {name} must be 1 or 3, got {value!r}"``.
    """
    if isinstance(value, bool) or value not in (1, 3):
        raise InputError(f"{fn}: {name} must be 1 or 3, got {value!r}")
    return 1 if value == 1 else 3


def check_fraction(value: object, name: str, fn: str) -> float:
    """Check a fraction in ``[0, 1)`` (e.g. the validation share of a split).

    Raises:
        InputError: ``"{fn}: {name} must be in [0, 1), got {value!r}"``.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= float(value) < 1.0:
        raise InputError(f"{fn}: {name} must be in [0, 1), got {value!r}")
    return float(value)


def check_size(value: object, name: str, fn: str) -> tuple[int, int]:
    """Check an ``(H, W)`` size with positive integer sides.

    Raises:
        InputError: ``"{fn}: {name} must be (H, W) with positive sides, got {value!r}"``.
    """
    if (not isinstance(value, (tuple, list)) or len(value) != 2
            or any(isinstance(v, bool) or not isinstance(v, int) or v < 1 for v in value)):
        raise InputError(f"{fn}: {name} must be (H, W) with positive sides, got {value!r}")
    return int(value[0]), int(value[1])


def check_max_disp(value: object, fn: str) -> int:
    """Check the exclusive disparity bound ``D`` (a positive ``int``).

    Raises:
        ValueError: ``"{fn}: max_disp must be a positive int (exclusive bound), got {value!r}"``.
    """
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputError(f"{fn}: max_disp must be a positive int (exclusive bound), got {value!r}")
    return value


def check_direction(direction: object, fn: str) -> int:
    """Check a volume direction: ``-1`` (left-reference volume) or ``+1`` (right-reference volume).

    Raises:
        ValueError: on any other value.
    """
    if isinstance(direction, bool) or direction not in (-1, 1):
        raise ValueError(f"{fn}: direction must be -1 (left volume) or +1 (right volume), got {direction!r}")
    return int(direction)


def check_tensor(value: object, name: str, fn: str) -> Tensor:
    """Check that ``value`` is a tensor.

    Raises:
        TypeError: ``"{fn}: {name} must be a torch.Tensor, got <type>"``.
    """
    if not isinstance(value, Tensor):
        raise TypeError(f"{fn}: {name} must be a torch.Tensor, got {type(value).__name__}")
    return value


def _pattern(shape: str) -> list[str]:
    return shape.replace(",", " ").split()


def check_shape(value: object, shape: str, name: str, fn: str, hint: str = "") -> Tensor:
    """Check that ``value`` is a tensor of the given named shape (kornia's ``KORNIA_CHECK_SHAPE`` style).

    Args:
        value: the argument.
        shape: space-separated dimension names (any size) or numbers (that exact size), e.g. ``"B D H W"`` or
            ``"B 1 H W"``.
        name: argument name, for the message.
        fn: the calling function or class, for the message.
        hint: optional words after the expected shape, e.g. ``"(channel 0 of the normalised image)"``.

    Returns:
        ``value``.

    Raises:
        TypeError: ``value`` is not a tensor.
        ValueError: ``"{fn}: {name} must be (B, D, H, W), got shape (...)"``.
    """
    tensor = check_tensor(value, name, fn)
    dims = _pattern(shape)
    ok = tensor.dim() == len(dims) and all(
        not d.isdigit() or tensor.shape[i] == int(d) for i, d in enumerate(dims)
    )
    if not ok:
        extra = f" {hint}" if hint else ""
        raise ValueError(f"{fn}: {name} must be ({', '.join(dims)}){extra}, got shape {tuple(tensor.shape)}")
    return tensor


def check_same_shape(first: Tensor | np.ndarray, second: Tensor | np.ndarray, names: tuple[str, str], fn: str) -> None:
    """``first`` and ``second`` have the same shape.

    Raises:
        ValueError: ``"{fn}: `first` (shape) and `second` (shape) have different shapes"``.
    """
    if tuple(first.shape) != tuple(second.shape):
        raise ValueError(f"{fn}: `{names[0]}` {tuple(first.shape)} and `{names[1]}` {tuple(second.shape)} have "
                         "different shapes")


def check_positive(value: float, name: str, fn: str) -> float:
    """``value`` is a number ``> 0`` (NaN is not); returns it."""
    if not value > 0:
        raise InputError(f"{fn}: `{name}` must be positive, got {value}")
    return value


def check_float_tensor(value: Tensor, name: str, fn: str, *, allow_empty: bool = True) -> Tensor:
    """Check that a tensor is floating point (and, with ``allow_empty=False``, has no zero-size dimension).

    Raises:
        TypeError: not floating point.
        ValueError: empty while ``allow_empty`` is false.
    """
    if not value.is_floating_point():
        raise TypeError(f"{fn}: {name} must be a floating point tensor, got {value.dtype}")
    if not allow_empty and (value.dim() == 0 or min(value.shape) == 0):
        raise ValueError(f"{fn}: {name} must not be empty, got shape {tuple(value.shape)}")
    return value


def channel0(image: object, name: str, fn: str) -> Tensor:
    """Intensity plane of a normalised image: ``(B, C, H, W)`` -> channel 0 ``(B, H, W)``; ``(B, H, W)`` as is.

    Raises:
        TypeError: not a floating point tensor.
        ValueError: neither 3-D nor 4-D.
    """
    tensor = check_tensor(image, name, fn)
    if tensor.dim() == 4:
        tensor = tensor[:, 0]
    elif tensor.dim() != 3:
        raise ValueError(f"{fn}: {name} must be (B, C, H, W) or (B, H, W) (channel 0 of the normalised image), "
                         f"got shape {tuple(tensor.shape)}")
    return check_float_tensor(tensor, name, fn)


def check_cost_volume(cost: object, fn: str, name: str = "cost") -> Tensor:
    """Check a non-empty floating point ``(B, D, H, W)`` cost volume.

    Raises:
        TypeError: not a floating point tensor.
        ValueError: wrong number of dimensions, or empty.
    """
    return check_float_tensor(check_shape(cost, "B D H W", name, fn), name, fn, allow_empty=False)


def check_intensity(image: object, name: str, fn: str) -> Tensor:
    """Check a floating point ``(B, H, W)`` intensity plane (channel 0 of a normalised image).

    Raises:
        TypeError: not a floating point tensor.
        ValueError: not 3-D.
    """
    tensor = check_shape(image, "B H W", name, fn, hint="(channel 0 of the normalised image)")
    return check_float_tensor(tensor, name, fn)
