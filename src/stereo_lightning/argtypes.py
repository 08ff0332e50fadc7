"""Number types the command line checks: jsonargparse's restricted numbers, plain ``int`` / ``float`` to mypy.

Annotating an ``__init__`` argument ``PositiveInt`` makes ``--data.batch_size -3`` a parse error (before anything
is built) and shows the constraint in ``--help``; called from Python the argument is an ordinary ``int``. Values
parsed from the command line are instances of these ``int`` / ``float`` subclasses: :func:`plain_value` turns them
back into builtins (for hyper-parameters saved in checkpoints, which load with ``weights_only=True``).
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    PositiveInt = int
    NonNegativeInt = int
    PositiveFloat = float
    NonNegativeFloat = float
    ClosedUnitInterval = float
    OpenUnitInterval = float
else:
    from jsonargparse.typing import (
        ClosedUnitInterval,
        NonNegativeFloat,
        NonNegativeInt,
        OpenUnitInterval,
        PositiveFloat,
        PositiveInt,
    )

__all__ = [
    "ClosedUnitInterval",
    "NonNegativeFloat",
    "NonNegativeInt",
    "OpenUnitInterval",
    "PositiveFloat",
    "PositiveInt",
    "plain_hyperparameters",
    "plain_value",
]


def plain_value(value: Any) -> Any:
    """``value`` with every ``int`` / ``float`` subclass instance (bools excepted) replaced by the builtin, recursively.

    Lists, tuples and dicts are rebuilt; anything else is returned as it is.
    """
    if isinstance(value, bool) or value is None:
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return float(value)
    if type(value) in (list, tuple):
        return type(value)(plain_value(v) for v in value)
    if isinstance(value, dict):
        return type(value)({k: plain_value(v) for k, v in value.items()})
    return value


def plain_hyperparameters(module: Any) -> None:
    """Replace the number subclasses in a Lightning module's / data module's saved hyper-parameters by builtins.

    Both ``hparams`` (checkpointed) and the initial copy (logged, ``hparams.yaml``) are rewritten.
    """
    for key, value in list(module.hparams.items()):
        module.hparams[key] = plain_value(value)
    if hasattr(module, "_hparams_initial"):
        module._hparams_initial = copy.deepcopy(module.hparams)
