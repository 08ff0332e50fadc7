"""Stereo pairs listed in a JSON manifest (the ``scenes.json`` format)."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from torch import Tensor

from stereo_lightning.data.datasets.base import DatasetOptions, SceneRecord, StereoDataset, Unpack, gt_fields
from stereo_lightning.errors import InputError, MissingFileError
from stereo_lightning.io import read_disparity, read_gray8
from stereo_lightning.types import StereoSample

__all__ = ["ManifestDataset"]

_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")
_ENCODINGS = ("png16", "png8", "pfm", "npz")
_INVALID = ("zero", "inf", "none")


class ManifestDataset(StereoDataset):
    """Stereo pairs described by a JSON manifest.

    The manifest is an object with a ``scenes`` list; paths are relative to the manifest's folder.
    Each scene::

        {"id": "mb2003_teddy",                 unique, file-system safe
         "family": "Middlebury 2003",          optional group name (matched by include/exclude)
         "left": "teddy/imL.png", "right": "teddy/imR.png",
         "disp": {"path": "teddy/groundtruth.png", "encoding": "png8",   optional: no GT keys without it
                  "scale": 4.0, "invalid": "zero"},
         "disp_right": {... same fields ...},  optional right-view GT
         "nonocc_mask": {"path": "teddy/nonocc.png", "valid_value": 255},   optional; or a plain path
         "max_disp": 64}                       exclusive bound; optional when disp is given

    ``disp = raw / scale``; ``encoding`` is ``png16``, ``png8`` (palettes converted to gray),
    ``pfm`` or ``npz`` (with an optional ``key``, default ``arr_0``); ``invalid`` is ``zero`` (raw 0
    = no GT), ``inf`` (non-finite = no GT) or ``none`` (dense). ``scale`` defaults to 1 and
    ``invalid`` to ``zero`` for PNGs and ``inf`` otherwise. A mask pixel is non-occluded where it
    equals ``valid_value``, or where it is non-zero when no ``valid_value`` is given. Without
    ``max_disp`` the bound is ``floor(max GT) + 1``. Other keys (``note``...) are ignored. A scene with
    ``disp_right`` and no mask gets ``nonocc`` from the ground-truth cross-check (``lr_check``).

    Args:
        root: path of the JSON manifest.
        split, ids, channels, val_fraction, split_seed, num_val, transform: see :class:`StereoDataset`
            (the split runs over the manifest order).
        include: regex; keep only scenes whose ``id`` or ``family`` matches (``re.search``).
        exclude: regex; drop scenes whose ``id`` or ``family`` matches.
        lr_check: for a scene with ``disp_right`` and no ``nonocc_mask``, derive ``nonocc`` by the ground-truth
            cross-check (:func:`~stereo_lightning.data.occlusion.cross_check_visibility`: a left pixel is visible
            when the right GT at ``round(x - d)`` is within 1 px of ``d``); ``False``: ``nonocc`` equals ``valid``
            there (NOC = ALL).

    The files are not opened at construction: :func:`~stereo_lightning.data.validation.validate_dataset` checks them
    (existence, headers, sizes) for every scene at once, and each sample reads its own.

    Layout::

        scenes.json                  {"scenes": [{"id", "left", "right", "disp", ...}, ...]}
        <paths relative to the folder of scenes.json>
    """

    name = "manifest"


    def __init__(
        self,
        root: str | Path,
        *,
        include: str | None = None,
        exclude: str | None = None,
        lr_check: bool = True,
        **kwargs: Unpack[DatasetOptions],
    ) -> None:
        self.include = include
        self.exclude = exclude
        self.lr_check = bool(lr_check)
        try:
            self._include_re = None if include is None else re.compile(include)
            self._exclude_re = None if exclude is None else re.compile(exclude)
        except re.error as err:
            raise InputError(f"ManifestDataset: bad include/exclude regex: {err}") from err
        super().__init__(root, **kwargs)

    def _options(self) -> dict[str, Any]:
        return {**super()._options(), "include": self.include, "exclude": self.exclude, "lr_check": self.lr_check}

    def _extra_files(self) -> list[Path]:
        assert self.root is not None
        return [self.root]

    # ------------------------------------------------------------------------------- parsing
    def _error(self, message: str, scene: str | None = None) -> ValueError:
        where = f"{self.root}" + (f", scene {scene!r}" if scene else "")
        return InputError(f"ManifestDataset: {where}: {message}")

    def _path(self, value: Any, field: str, scene: str) -> Path:
        if not isinstance(value, str) or not value:
            raise self._error(f"'{field}' must be a non-empty path string, got {value!r}", scene)
        assert self.root is not None
        return (self.root.parent / value).resolve() if not Path(value).is_absolute() else Path(value)

    def _disp_spec(self, spec: Any, field: str, scene: str) -> tuple[Path, dict[str, Any]]:
        if not isinstance(spec, Mapping):
            raise self._error(f"'{field}' must be an object with path/encoding/scale/invalid, got {spec!r}", scene)
        unknown = set(spec) - {"path", "encoding", "scale", "invalid", "key"}
        if unknown:
            raise self._error(f"'{field}' has unknown field(s) {sorted(unknown)}", scene)
        path = self._path(spec.get("path"), f"{field}.path", scene)
        encoding = spec.get("encoding")
        if encoding not in _ENCODINGS:
            raise self._error(f"'{field}.encoding' must be one of {_ENCODINGS}, got {encoding!r}", scene)
        scale = spec.get("scale", 1.0)
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (scale > 0 and math.isfinite(scale)):
            raise self._error(f"'{field}.scale' must be a positive number, got {scale!r}", scene)
        invalid = spec.get("invalid", "zero" if encoding in ("png16", "png8") else "inf")
        if invalid not in _INVALID:
            raise self._error(f"'{field}.invalid' must be one of {_INVALID}, got {invalid!r}", scene)
        key = spec.get("key", "arr_0")
        if not isinstance(key, str):
            raise self._error(f"'{field}.key' must be a string, got {key!r}", scene)
        return path, {"encoding": encoding, "scale": float(scale), "invalid": invalid, "key": key}

    def _scan(self) -> list[SceneRecord]:
        assert self.root is not None
        if not self.root.is_file():
            raise self._layout_error(f"{self.root} is not a manifest file")
        try:
            manifest = json.loads(self.root.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise self._error(f"not valid JSON ({err})") from err
        if not isinstance(manifest, Mapping) or not isinstance(manifest.get("scenes"), list):
            raise self._error("expected a JSON object with a 'scenes' list")
        if not manifest["scenes"]:
            raise self._error("the 'scenes' list is empty")
        records = []
        seen: set[str] = set()
        for index, scene in enumerate(manifest["scenes"]):
            if not isinstance(scene, Mapping):
                raise self._error(f"scene #{index} must be an object, got {type(scene).__name__}")
            sid = scene.get("id")
            if not isinstance(sid, str) or not _ID.match(sid):
                raise self._error(
                    f"scene #{index}: 'id' must be a file-system safe string ([A-Za-z0-9._-]), got {sid!r}"
                )
            if sid in seen:
                raise self._error("duplicate id", sid)
            seen.add(sid)
            family = scene.get("family", "")
            if not isinstance(family, str):
                raise self._error(f"'family' must be a string, got {family!r}", sid)
            files = {
                "left": self._path(scene.get("left"), "left", sid),
                "right": self._path(scene.get("right"), "right", sid),
            }
            meta: dict[str, Any] = {"family": family}
            for field in ("disp", "disp_right"):
                if field in scene:
                    files[field], meta[field] = self._disp_spec(scene[field], field, sid)
            if "disp_right" in files and "disp" not in files:
                raise self._error("'disp_right' given without 'disp'", sid)
            if "nonocc_mask" in scene:
                spec = scene["nonocc_mask"]
                if isinstance(spec, str):
                    spec = {"path": spec}
                if not isinstance(spec, Mapping) or set(spec) - {"path", "valid_value"}:
                    raise self._error(f"'nonocc_mask' must be a path or {{path, valid_value}}, got {spec!r}", sid)
                files["nonocc_mask"] = self._path(spec.get("path"), "nonocc_mask.path", sid)
                value = spec.get("valid_value")
                bad = isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 255
                if value is not None and bad:
                    raise self._error(f"'nonocc_mask.valid_value' must be an integer in [0, 255], got {value!r}", sid)
                meta["mask_value"] = value
            max_disp = scene.get("max_disp")
            if max_disp is not None and (isinstance(max_disp, bool) or not isinstance(max_disp, int) or max_disp <= 0):
                raise self._error(f"'max_disp' must be a positive integer, got {max_disp!r}", sid)
            if max_disp is None and "disp" not in files:
                raise self._error("a scene without 'disp' needs 'max_disp'", sid)
            if not self._keep(sid, family):
                continue
            records.append(SceneRecord(id=sid, files=files, max_disp=max_disp, meta=meta))
        if not records:
            raise self._error(f"no scene left after include={self.include!r} / exclude={self.exclude!r}")
        return records

    def _keep(self, sid: str, family: str) -> bool:
        if self._include_re is not None and not (self._include_re.search(sid) or self._include_re.search(family)):
            return False
        return not (self._exclude_re is not None and (self._exclude_re.search(sid) or self._exclude_re.search(family)))

    # ------------------------------------------------------------------------------- reading
    def _read_disparity(self, record: SceneRecord) -> dict[str, Tensor]:
        files, meta = record.files, record.meta
        if "disp" not in files:
            return {}
        disp, valid = read_disparity(files["disp"], **meta["disp"])
        disp_right = valid_right = None
        if "disp_right" in files:
            disp_right, valid_right = read_disparity(files["disp_right"], **meta["disp_right"])
            if disp_right.shape != disp.shape:
                raise InputError(
                    f"ManifestDataset: {self.root}, scene {record.id!r}: disp_right {files['disp_right']} shape "
                    f"{disp_right.shape} differs from disp {disp.shape}"
                )
        nonocc = None
        if "nonocc_mask" in files:
            mask = read_gray8(files["nonocc_mask"])
            if mask.shape != disp.shape:
                raise InputError(
                    f"ManifestDataset: {self.root}, scene {record.id!r}: mask {files['nonocc_mask']} shape "
                    f"{mask.shape} differs from disp {disp.shape}"
                )
            value = meta.get("mask_value")
            nonocc = mask != 0 if value is None else mask == value
        return gt_fields(disp, valid, nonocc, disp_right, valid_right if self.lr_check else None)

    def _load(self, record: SceneRecord) -> StereoSample:
        try:
            return super()._load(record)
        except ValueError as err:
            if str(self.root) in str(err):
                raise
            kind = MissingFileError if isinstance(err, FileNotFoundError) else InputError
            raise kind(f"ManifestDataset: {self.root}, scene {record.id!r}: {err}") from err

    def _check_sample(self, sample: Mapping[str, Any], record: SceneRecord) -> None:
        super()._check_sample(sample, record)
        if "disp" in sample and bool(sample["valid"].any()):
            top = float(sample["disp"][0][sample["valid"]].max())
            if top >= sample["max_disp"]:
                raise InputError(
                    f"ManifestDataset: {self.root}, scene {record.id!r}: ground truth reaches {top:.3f} but "
                    f"max_disp is {sample['max_disp']} (must be an exclusive bound)"
                )
