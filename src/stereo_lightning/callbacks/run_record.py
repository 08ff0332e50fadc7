"""The run record of a prediction folder: which method wrote which files, so that two methods never mix silently.

``predict`` (and the ``sgbm`` tool) write ``<output_dir>/run.json`` next to the disparities::

    {"format": 1, "version": "<stereo_lightning version>", "fingerprint": "<sha256 of method>",
     "method": {"model": ..., "data": ..., "weights": {...}, "precision": ..., "writer": {...}},
     "config": {...},                        # the resolved command line configuration (for reading, not hashed)
     "started": "<UTC ISO time>", "finished": "<UTC ISO time>" | null,
     "scenes": {"<scene id>": ["<file relative to the folder>", ...], ...}}

``method`` holds what decides the predictions: the model configuration, the data options except the ones that only
select scenes (:data:`SCENE_SELECTION_KEYS`), the SHA-256 of every weight file the model configuration names (and
of ``ckpt_path``), the precision and the writer's file options. Its hash is the run *fingerprint*. The record is
rewritten atomically (temporary file, fsync, rename) after every pair, so it lists exactly the pairs whose files
are complete, also after a crash.

:func:`plan_run` decides, before any work, what a new run may do with a folder:

* empty, missing, or no prediction files: a new run;
* written by a run of the same fingerprint: the run goes on there (``resume`` skips the scenes already complete;
  otherwise every scene is written again, with the same method), and the record keeps the scenes of both;
* written by another run, or prediction files without a record: an :class:`OutputDirError` that describes both,
  unless ``overwrite`` (the old prediction files are then deleted when the run starts, so the folder holds only the
  new run's files) -- ``resume`` is refused there.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stereo_lightning.errors import InputError, NotAFolderError
from stereo_lightning.files import FileLock, atomic_write_text, file_sha256, json_sha256

__all__ = [
    "RUN_RECORD",
    "SCENE_SELECTION_KEYS",
    "OutputDirError",
    "RunPlan",
    "RunRecord",
    "file_digest",
    "method_fingerprint",
    "plan_run",
    "prediction_files",
    "read_run_record",
    "weights_fingerprint",
]

#: The record's file name inside the output folder.
RUN_RECORD = "run.json"
#: Version of the record's layout.
RECORD_FORMAT = 1
#: Data options that only choose which scenes run (not how): they may differ between runs into one folder.
SCENE_SELECTION_KEYS = ("include", "exclude", "ids", "split", "num_workers")
#: Model options that name files a run writes, not weights it reads (never hashed into the weights fingerprint).
OUTPUT_FILE_KEYS = ("results_file",)
#: Suffixes of the files the prediction writers produce (disparities, colour images, cost volumes).
PREDICTION_SUFFIXES = (".pfm", ".png", ".npy", ".ply")


class OutputDirError(InputError, FileExistsError):
    """An output folder holds predictions of another run (or unrecorded ones) and the run was not told what to do."""


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def file_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's content (hex)."""
    return file_sha256(path)


def _pretrained_file(name: str) -> Path | None:
    from stereo_lightning.models.loading import _PRETRAINED_VARIANT

    variant = _PRETRAINED_VARIANT.get(name)
    if variant is None:
        return None
    try:
        from stereo_lightning.models.pretrained import mccnn_weights_path

        return mccnn_weights_path(variant)  # type: ignore[arg-type]
    except (ImportError, FileNotFoundError, ValueError):
        return None


def weights_fingerprint(model_config: Any, ckpt_path: str | None = None) -> dict[str, str]:
    """SHA-256 of the weight files a model configuration names, by where they are named.

    Every string value of the configuration that names an existing file (``checkpoint``, ``gdn_checkpoint``,
    ``pretrained_path``, ...) is hashed, except the files a run writes (:data:`OUTPUT_FILE_KEYS`), and a
    ``pretrained`` name maps to the hash of the weight file it loads.

    Args:
        model_config: the ``model`` part of a configuration (nested dicts / lists).
        ckpt_path: Lightning's ``ckpt_path`` (hashed too).

    Returns:
        ``{"<dotted key>": "<file name> sha256:<hex>"}``; a ``pretrained`` name whose file cannot be found maps to
        ``"<name> (file not found)"``.
    """
    out: dict[str, str] = {}

    def walk(value: Any, key: str) -> None:
        if isinstance(value, Mapping):
            for k, v in value.items():
                walk(v, f"{key}.{k}" if key else str(k))
        elif isinstance(value, (list, tuple)):
            for i, v in enumerate(value):
                walk(v, f"{key}.{i}")
        elif isinstance(value, str) and value:
            if key.rsplit(".", 1)[-1] in OUTPUT_FILE_KEYS:
                return
            if key.rsplit(".", 1)[-1] == "pretrained":
                path = _pretrained_file(value)
                out[key] = f"{value} sha256:{file_digest(path)}" if path is not None else f"{value} (file not found)"
            elif len(value) < 4096 and Path(value).is_file():
                out[key] = f"{Path(value).name} sha256:{file_digest(value)}"

    walk(model_config, "model")
    if ckpt_path:
        walk(str(ckpt_path), "ckpt_path")
    return out


def plain_value(value: Any) -> Any:
    """A JSON-able copy (paths and other objects as strings), so hashing and writing see the same thing."""
    return json.loads(json.dumps(value, default=str, sort_keys=True))


def method_fingerprint(method: Mapping[str, Any]) -> str:
    """SHA-256 of the JSON of ``method`` (sorted keys)."""
    return json_sha256(plain_value(method))


def prediction_files(folder: str | os.PathLike[str]) -> list[Path]:
    """The prediction files under ``folder`` (:data:`PREDICTION_SUFFIXES`, MiddEval3 ``time*.txt``), not hidden."""
    root = Path(folder)
    if not root.is_dir():
        return []
    found = []
    for path in root.rglob("*"):
        rel = path.relative_to(root)
        if any(part.startswith(".") for part in rel.parts) or not path.is_file():
            continue
        if path.suffix.lower() in PREDICTION_SUFFIXES or (len(rel.parts) == 2 and rel.name.startswith("time")
                                                           and rel.suffix == ".txt"):
            found.append(path)
    return sorted(found)


def read_run_record(folder: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The run record of ``folder``, ``None`` when there is none or it cannot be read as one."""
    path = Path(folder) / RUN_RECORD
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or not isinstance(record.get("fingerprint"), str):
        return None
    return record


def _write_json_atomic(path: Path, content: Mapping[str, Any]) -> None:
    atomic_write_text(path, json.dumps(content, indent=1, sort_keys=True, default=str) + "\n", hidden=True)


@dataclass
class RunRecord:
    """The run record being written (see the module docstring); :meth:`save` after every change."""

    folder: Path
    fingerprint: str
    method: dict[str, Any]
    config: dict[str, Any] | None = None
    scenes: dict[str, list[str]] = field(default_factory=dict)
    started: str = field(default_factory=_now)
    finished: str | None = None

    def as_dict(self) -> dict[str, Any]:
        """The JSON content."""
        from stereo_lightning import __version__

        return {"format": RECORD_FORMAT, "version": __version__, "fingerprint": self.fingerprint,
                "method": self.method, "config": self.config, "started": self.started, "finished": self.finished,
                "scenes": dict(sorted(self.scenes.items()))}

    def save(self) -> None:
        """Write ``run.json`` atomically."""
        self.folder.mkdir(parents=True, exist_ok=True)
        _write_json_atomic(self.folder / RUN_RECORD, self.as_dict())

    def add(self, scene_id: str, files: Iterable[Path]) -> None:
        """Record the complete files of one scene and save."""
        self.scenes[str(scene_id)] = sorted(str(Path(f).relative_to(self.folder)) for f in files)
        self.finished = None
        self.save()

    def finish(self) -> None:
        """Mark the run finished and save."""
        self.finished = _now()
        self.save()


def _complete_scenes(folder: Path, record: Mapping[str, Any]) -> dict[str, list[str]]:
    scenes = record.get("scenes")
    if not isinstance(scenes, Mapping):
        return {}
    return {str(k): list(v) for k, v in scenes.items()
            if isinstance(v, list) and v and all((folder / str(f)).is_file() for f in v)}


def _describe(record: Mapping[str, Any]) -> str:
    method = record.get("method") if isinstance(record.get("method"), Mapping) else {}
    model = method.get("model") if isinstance(method, Mapping) else None
    model_class = model.get("class_path") if isinstance(model, Mapping) else None
    weights = method.get("weights") if isinstance(method, Mapping) else None
    names = ", ".join(str(v).split(" sha256:")[0] for v in weights.values()) if isinstance(weights, Mapping) else ""
    scenes = record.get("scenes") if isinstance(record.get("scenes"), Mapping) else {}
    return (f"{len(scenes or {})} scenes by {model_class or 'an unknown model'}"
            f"{f' with weights {names}' if names else ''} (fingerprint {str(record.get('fingerprint'))[:12]}, "
            f"started {record.get('started')}, version {record.get('version')})")


def _differences(old: Any, new: Any, key: str = "") -> list[str]:
    """Dotted keys where two JSON values differ (the deepest that still differ; lists as a whole)."""
    if isinstance(old, Mapping) and isinstance(new, Mapping):
        out: list[str] = []
        for k in sorted(set(old) | set(new), key=str):
            out += _differences(old.get(k), new.get(k), f"{key}.{k}" if key else str(k))
        return out
    return [] if old == new else [key]


def _difference_text(record: Mapping[str, Any], method: Mapping[str, Any]) -> str:
    keys = _differences(plain_value(record.get("method") or {}), plain_value(method))
    if not keys:
        return "its fingerprint"
    if "" in keys:  # a record whose method is not a mapping
        return "its whole method"
    return ", ".join(keys[:4]) + (f" and {len(keys) - 4} more" if len(keys) > 4 else "")


@dataclass
class RunPlan:
    """What a run does with its output folder (:func:`plan_run`); :meth:`begin` applies it when the run starts.

    Attributes:
        folder: the output folder.
        fingerprint: the run's fingerprint.
        method: what it hashes.
        config: the configuration to record.
        skip: scene ids whose files are complete from a run of the same fingerprint (``resume``).
        keep: those scenes' files (kept in the new record).
        remove: old prediction files deleted by :meth:`begin` (``overwrite``).
        lock: the advisory lock of the folder (:class:`~stereo_lightning.files.FileLock`), held from
            :func:`plan_run` until :meth:`release` (or the end of the process).
    """

    folder: Path
    fingerprint: str
    method: dict[str, Any]
    config: dict[str, Any] | None = None
    skip: set[str] = field(default_factory=set)
    keep: dict[str, list[str]] = field(default_factory=dict)
    remove: list[Path] = field(default_factory=list)
    lock: FileLock | None = None

    def release(self) -> None:
        """Release the folder's lock (the run is over)."""
        if self.lock is not None:
            self.lock.release()

    def begin(self) -> RunRecord:
        """Delete the files of the replaced run (if any) and write the new record; returns it."""
        for path in self.remove:
            path.unlink(missing_ok=True)
        for path in sorted({p.parent for p in self.remove}, key=lambda p: len(p.parts), reverse=True):
            if path != self.folder:
                with contextlib.suppress(OSError):
                    path.rmdir()  # only empty scene folders
        record = RunRecord(self.folder, self.fingerprint, self.method, self.config, dict(self.keep))
        record.save()
        return record


def plan_run(
    folder: str | os.PathLike[str],
    method: Mapping[str, Any],
    *,
    config: Mapping[str, Any] | None = None,
    overwrite: bool = False,
    resume: bool = False,
    what: str = "predict",
) -> RunPlan:
    """Lock an output folder, check it before any work and say what the run may do there (module docstring).

    The lock (``<folder>.lock``, :class:`~stereo_lightning.files.FileLock`) is held by the plan until
    :meth:`RunPlan.release`, an error of this check, or the end of the process.

    Args:
        folder: the output folder.
        method: what decides the predictions (hashed into the fingerprint).
        config: the configuration to write into the record.
        overwrite: replace the predictions of another run (deleted when the run starts).
        resume: skip the scenes already complete from a run of the same fingerprint.
        what: the command, for the messages.

    Returns:
        The plan.

    Raises:
        InputError: ``overwrite`` and ``resume`` together.
        InUseError: another live process writes the folder (an :class:`InputError`).
        OutputDirError: the folder holds predictions of another run, or prediction files without a record, and
            ``overwrite`` is not set (or ``resume`` is).
    """
    if overwrite and resume:
        raise InputError(f"{what}: --overwrite and --resume exclude each other")
    root = Path(folder)
    essentials: dict[str, Any] = plain_value(dict(method))
    fingerprint = method_fingerprint(essentials)
    plan = RunPlan(root, fingerprint, essentials, plain_value(dict(config)) if config is not None else None)
    if root.exists() and not root.is_dir():
        raise NotAFolderError(f"{what}: --output_dir {root} is a file, not a folder")
    plan.lock = FileLock(root, what=what).acquire()
    try:
        return _plan_folder(plan, overwrite=overwrite, resume=resume, what=what)
    except BaseException:
        plan.release()
        raise


def _plan_folder(plan: RunPlan, *, overwrite: bool, resume: bool, what: str) -> RunPlan:
    """The checks of :func:`plan_run` once the folder is locked."""
    root, essentials, fingerprint = plan.folder, plan.method, plan.fingerprint
    record = read_run_record(root)
    existing = prediction_files(root)
    if record is None and not existing:
        return plan
    if record is not None and record.get("fingerprint") == fingerprint:
        plan.keep = _complete_scenes(root, record)
        if resume:
            plan.skip = set(plan.keep)
        return plan
    if record is None:
        no_record = (f"a {RUN_RECORD} that is not a readable run record" if (root / RUN_RECORD).exists()
                     else f"no {RUN_RECORD}")
        holds = (f"holds {len(existing)} prediction files ({', '.join(str(p.relative_to(root)) for p in existing[:3])}"
                 f"{', ...' if len(existing) > 3 else ''}) but {no_record}, so what wrote them is unknown")
    else:
        holds = (f"was written by another run: {_describe(record)}; this run differs in "
                 f"{_difference_text(record, essentials)}")
    if resume:
        raise OutputDirError(f"{what}: --resume: {root} {holds}. Only a run with the same configuration and weights "
                             "resumes; use --overwrite to replace those predictions or choose another --output_dir")
    if not overwrite:
        raise OutputDirError(f"{what}: --output_dir {root} {holds}. Nothing was written. Use --overwrite to replace "
                             "them (the old prediction files are deleted), --resume to continue a run with the same "
                             "configuration, or another --output_dir")
    listed = [root / str(f) for files in ((record or {}).get("scenes") or {}).values() if isinstance(files, list)
              for f in files]
    inside = [p for p in listed if p.is_file() and p.resolve().is_relative_to(root.resolve())]
    plan.remove = sorted({*existing, *inside})
    return plan
