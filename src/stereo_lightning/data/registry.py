"""Dataset names used on the command line and in configs, with their per-dataset defaults.

This is the one place that maps a name such as ``"kitti2015"`` (the ``--dataset`` flag of the tools) to its
dataset class and to its data modules, whose class attributes hold the values the MC-CNN / λ-ResMatch recipes use
for it (patch-sampling preset, bottom crop). Configs name the data module class itself. Classes are imported only
when a name is resolved, so importing this module is cheap.

A name that is not registered but contains a dot is read as an import path, ``"package.module.ClassName"`` or
``"package.module:ClassName"``, so that any class following the dataset contract can be used without editing
the table.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from stereo_lightning.errors import InputError

if TYPE_CHECKING:
    from torch.utils.data import Dataset

    from stereo_lightning.data.datamodules.patch import PatchDataModule

@dataclass(frozen=True)
class DatasetEntry:
    """One registered dataset.

    Its defaults live on its patch data module (class attributes ``augmentation_preset`` and ``bottom_crop`` of
    :mod:`stereo_lightning.data.datamodules.benchmarks`).

    Attributes:
        name: registry name (lower case).
        class_name: class exported by :mod:`stereo_lightning.data.datasets`.
        patch_module: its patch data module in :mod:`stereo_lightning.data.datamodules.benchmarks`.
        pair_module: its pair data module there (``None``: none; use ``StereoPairDataModule(dataset=...)``).
        needs_root: the constructor needs a ``root`` folder / file.
    """

    name: str
    class_name: str
    patch_module: str
    pair_module: str | None = None
    needs_root: bool = True

    def patch_module_class(self) -> type[PatchDataModule]:
        """The patch data module class (imports Lightning)."""
        from stereo_lightning.data.datamodules import benchmarks

        return getattr(benchmarks, self.patch_module)


_ENTRIES: tuple[DatasetEntry, ...] = (
    DatasetEntry("kitti2012", "Kitti2012Dataset", "Kitti2012PatchDataModule", "Kitti2012PairDataModule"),
    DatasetEntry("kitti2015", "Kitti2015Dataset", "Kitti2015PatchDataModule", "Kitti2015PairDataModule"),
    DatasetEntry("middeval3", "MiddEval3Dataset", "MiddEval3PatchDataModule", "MiddEval3PairDataModule"),
    DatasetEntry("middlebury2014", "Middlebury2014Dataset", "Middlebury2014PatchDataModule",
                 "Middlebury2014PairDataModule"),
    DatasetEntry("middlebury_legacy", "MiddleburyLegacyDataset", "MiddleburyLegacyPatchDataModule",
                 "MiddleburyLegacyPairDataModule"),
    DatasetEntry("eth3d", "ETH3DDataset", "ETH3DPatchDataModule", "ETH3DPairDataModule"),
    DatasetEntry("manifest", "ManifestDataset", "ManifestPatchDataModule"),
    DatasetEntry("synthetic", "SyntheticStereoDataset", "SyntheticPatchDataModule", needs_root=False),
)

#: Registered datasets by name.
DATASETS: dict[str, DatasetEntry] = {entry.name: entry for entry in _ENTRIES}


def dataset_names() -> list[str]:
    """Registered dataset names, in table order."""
    return [entry.name for entry in _ENTRIES]


def get_entry(name: str) -> DatasetEntry | None:
    """The registry entry of ``name`` (case-insensitive), or ``None`` for an import path."""
    entry = DATASETS.get(name.lower())
    if entry is None and "." not in name:
        raise InputError(f"dataset: unknown name {name!r}; expected one of {dataset_names()} or 'module.ClassName'")
    return entry


def _import_class(path: str, what: str) -> type:
    """The class named by ``"package.module.ClassName"`` or ``"package.module:ClassName"``."""
    if ":" in path:
        module_name, class_name = path.split(":", 1)
    else:
        module_name, _, class_name = path.rpartition(".")
    cls = getattr(importlib.import_module(module_name), class_name, None)
    if cls is None:
        raise ImportError(f"{what} {path!r}: {module_name} has no attribute {class_name!r}")
    if not isinstance(cls, type):
        raise ImportError(f"{what} {path!r}: {module_name}.{class_name} is not a class")
    return cls


def get_dataset_class(name: str) -> type:
    """Resolve a registered name or an import path to the dataset class.

    Args:
        name: registry name (``"kitti2015"``) or ``"package.module.ClassName"`` / ``"package.module:ClassName"``.

    Returns:
        The class (not an instance).

    Raises:
        ValueError: unknown name.
        ImportError: the class cannot be imported.
    """
    entry = get_entry(name)
    path = f"stereo_lightning.data.datasets.{entry.class_name}" if entry is not None else name
    return _import_class(path, "dataset")


def make_dataset(name: str, root: str | None = None, **kwargs: Any) -> Dataset[Any]:
    """Instantiate a dataset by name.

    Args:
        name: registry name or import path (see :func:`get_dataset_class`).
        root: dataset root folder (for ``manifest``: the JSON file); ``None`` only for datasets that need none.
        **kwargs: constructor arguments (``split``, ``ids``, ``channels``, ``val_fraction``, ``split_seed``, and
            dataset-specific ones); ``None`` values are dropped so that the class defaults apply.

    Returns:
        The dataset instance.

    Raises:
        ValueError: unknown name, or a missing ``root`` for a dataset that needs one.
    """
    entry = get_entry(name)
    if entry is not None and entry.needs_root and root is None:
        raise InputError(f"dataset {name!r}: root is required (the dataset folder or manifest file)")
    cls = get_dataset_class(name)
    options = {key: value for key, value in kwargs.items() if value is not None}
    return cls(root, **options)


def patch_module_class(name: str) -> type[PatchDataModule]:
    """The patch data module of a registered name, or a :class:`PatchDataModule` subclass given by import path.

    Args:
        name: registry name (``"kitti2015"``: :class:`~stereo_lightning.data.Kitti2015PatchDataModule`) or
            ``"package.module.ClassName"`` / ``"package.module:ClassName"`` of a patch data module.

    Returns:
        The class (not an instance).

    Raises:
        ValueError: unknown name, or an import path that is not a :class:`PatchDataModule` subclass.
    """
    from stereo_lightning.data.datamodules.patch import PatchDataModule

    entry = get_entry(name)
    if entry is not None:
        return entry.patch_module_class()
    cls = _import_class(name, "data module")
    if not issubclass(cls, PatchDataModule):
        raise InputError(f"dataset {name!r}: expected a registered name or a PatchDataModule subclass, got {cls}")
    return cls
