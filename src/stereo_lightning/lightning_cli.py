"""The Lightning verbs: ``stereo-lightning <fit|validate|test|predict> ...``.

:class:`StereoLightningCLI` is a :class:`~lightning.pytorch.cli.LightningCLI` taking any task and data module by
``class_path`` (``--config``, ``--print_config``, a saved ``config.yaml`` next to the logs). :func:`main` runs one
verb from Python, as the command line does, under the signal handling of :mod:`stereo_lightning.signals`; the
tools that run a verb (``quickstart``) call it. The console entry point :func:`stereo_lightning.cli.main` sits
above the tools and dispatches to them and to this module.
"""

from __future__ import annotations

import json
import logging
import re
import sys
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, NoReturn

import jsonargparse
from jsonargparse import ActionYesNo
from lightning.pytorch import LightningDataModule, LightningModule
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI
from typing_extensions import override

from stereo_lightning.callbacks.stop_on_signal import StopOnSignal
from stereo_lightning.cli_errors import raise_usage_error, unwrap_error
from stereo_lightning.errors import InputError, MissingFileError, UsageError
from stereo_lightning.signals import exit_on_stop, release_sigterm_under_slurm

__all__ = ["LIGHTNING_VERBS", "StereoArgumentParser", "StereoLightningCLI", "check_ckpt_path", "command_line_options",
           "main", "predict_default_config", "predict_output_options", "quiet_lightning", "replace_config_source",
           "with_predict_defaults"]

LIGHTNING_VERBS = ("fit", "validate", "test", "predict")

#: Lightning's banners and tips that :func:`quiet_lightning` keeps out of a command's output (the log records).
BANNERS = re.compile(
    r"^(?:\[rank: \d+\] )?(?:(?:GPU|TPU|HPU|IPU) available|💡 Tip:|Seed set to |"
    r"`Trainer\(\w+=1(?:\.0)?\)` was configured so |LOCAL_RANK: \d+ - CUDA_VISIBLE_DEVICES|"
    r"You are using a CUDA device )"
)
#: Lightning's warnings of the same kind: the seed it picked, the data loader worker tip, a deprecation inside
#: Lightning itself.
TIP_WARNINGS = (r"No seed found, seed set to", r".*does not have many workers which may be a bottleneck",
                r"`isinstance\(treespec, LeafSpec\)` is deprecated")
#: The loggers that emit them (records are filtered where they are made, whatever handlers are configured).
_BANNER_LOGGERS = ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero",
                   "lightning.fabric.utilities.seed")


class _DropBanners(logging.Filter):
    @override
    def filter(self, record: logging.LogRecord) -> bool:
        return not BANNERS.match(record.getMessage())


@contextmanager
def quiet_lightning(verbose: bool = False) -> Iterator[None]:
    """Keep Lightning's banners and tips out of the output while the block runs (nothing changes with ``verbose``).

    Dropped: the accelerator lines ("GPU available: ...", "TPU available: ..."), the advertisements ("💡 Tip: ...
    litlogger / litmodels"), the seed messages, "`Trainer(limit_val_batches=1)` was configured so ..." and the
    data-loader worker tip. Lightning's other messages (the model summary, why ``fit`` stopped) and every warning
    about the run itself stay.
    """
    if verbose:
        yield
        return
    dropper = _DropBanners()
    loggers = [logging.getLogger(name) for name in _BANNER_LOGGERS]
    for logger in loggers:
        logger.addFilter(dropper)
    try:
        with warnings.catch_warnings():
            for message in TIP_WARNINGS:
                warnings.filterwarnings("ignore", message=message)
            yield
    finally:
        for logger in loggers:
            logger.removeFilter(dropper)


class StereoArgumentParser(LightningArgumentParser):
    """The parser of the Lightning verbs: a bad command line raises a one-line ``UsageError``, not a usage dump."""

    @override
    def error(self, message: str, ex: Exception | None = None) -> NoReturn:
        """Raise :class:`~stereo_lightning.errors.UsageError` with the condensed message (nested parsers: as before)."""
        if not self.exit_on_error:  # a parser jsonargparse builds for a class inside the config
            super().error(message, ex)
        verb = next((word for word in reversed(self.prog.split()) if word in LIGHTNING_VERBS), None)
        raise_usage_error(message, verb)


class StereoLightningCLI(LightningCLI):
    """LightningCLI with the project's defaults: any LightningModule / DataModule chosen by ``class_path``."""

    def __init__(self, args: Sequence[str] | None = None, run: bool = True, **kwargs: Any) -> None:
        """Build the CLI.

        Args:
            args: command line (without the program name); ``None`` reads ``sys.argv``.
            run: run the subcommand (``False`` only instantiates, for tests and notebooks).
            **kwargs: forwarded to :class:`lightning.pytorch.cli.LightningCLI`.
        """
        kwargs.setdefault("save_config_kwargs", {"overwrite": True})
        kwargs.setdefault("parser_class", StereoArgumentParser)
        super().__init__(
            LightningModule,
            LightningDataModule,
            subclass_mode_model=True,
            subclass_mode_data=True,
            auto_configure_optimizers=False,
            args=list(args) if args is not None else None,
            run=run,
            **kwargs,
        )

    @override
    def parse_arguments(self, parser: LightningArgumentParser, args: Any) -> None:
        """Parse the command line, with the default pipeline of a bare ``predict`` (:func:`with_predict_defaults`).

        The command line is kept in :attr:`command_line`: the data source it names replaces the config's
        (:meth:`before_instantiate_classes`).
        """
        if isinstance(args, (dict, jsonargparse.Namespace)):
            self.command_line: list[str] = []
            super().parse_arguments(parser, args)
            return
        self.command_line = list(sys.argv[1:] if args is None else args)
        self.config = parser.parse_args(with_predict_defaults(self.command_line))

    @override
    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        """Link the data's patch size to the network; add ``--output_dir``, ``--overwrite`` and ``--resume``.

        The patch side is a property of the network (9 for a 4-layer MC-CNN, 11 for 5 scaling layers, the GDN's
        9×9 window): a data module with a ``patch_size`` argument gets the model's
        :attr:`~stereo_lightning.tasks.base.StereoTask.patch_size` when both are built, instead of asking the user
        to keep two numbers in sync. The link does nothing for a model without one or a data module without the
        argument.

        ``--output_dir`` is where ``predict`` writes disparities (``test`` its per-pair results); ``--overwrite`` and
        ``--resume`` say what ``predict`` does with a folder that already holds predictions.
        """
        parser.link_arguments("model.patch_size", "data.init_args.patch_size", apply_on="instantiate")
        parser.add_argument(
            "--output_dir",
            type=str | None,
            default=None,
            help="predict: write <id>.pfm / <id>.png there (adds a DisparityWriter, or sets the configured one's "
            "folder) with a run record run.json; test/validate: write the per-pair results (results.json / "
            "results.md) there",
        )
        parser.add_argument(
            "--overwrite",
            action=ActionYesNo,
            nargs="?",
            default=False,
            help="predict: replace the predictions of another run in the output folder (its prediction files are "
            "deleted when the run starts); without it such a folder is refused before any work",
        )
        parser.add_argument(
            "--resume",
            action=ActionYesNo,
            nargs="?",
            default=False,
            help="predict: skip the scenes already complete in the output folder from a run with the same "
            "configuration and weights (refused when they differ)",
        )

        _add_predict_output_arguments(parser)

    @override
    def before_instantiate_classes(self) -> None:
        """Before any class is built: the command line's data source, then ``predict``'s output folder.

        The config's data source is dropped when the command line names another (:func:`replace_config_source`);
        ``predict`` then checks its output folder against the folder's run record, so a refused folder costs no
        network build.
        """
        super().before_instantiate_classes()
        self._run_plan = None
        config = self.config.get(self.subcommand) if self.subcommand else self.config
        if config is None:
            return
        replace_config_source(config, getattr(self, "command_line", []))
        check_ckpt_path(config.get("ckpt_path"))
        outputs = predict_output_options(config)
        if self.subcommand != "predict":
            if config.get("overwrite") or config.get("resume"):
                raise UsageError(f"--overwrite / --resume are predict options, not {self.subcommand}'s")
            if outputs:
                raise UsageError(f"--{' / --'.join(outputs)}: predict options, not {self.subcommand}'s")
            return
        if outputs:
            from stereo_lightning.callbacks.writer import DisparityWriter

            DisparityWriter(".", **outputs)  # a bad value fails here, before the network is built
        from stereo_lightning.callbacks.run_record import OutputDirError
        from stereo_lightning.callbacks.writer import plan_predict_run

        try:
            self._run_plan = plan_predict_run(config)
        except (OutputDirError, NotADirectoryError, ValueError) as err:
            raise UsageError(str(err)) from None

    @override
    def instantiate_classes(self) -> None:
        """Build the classes, check the data's inputs, then build the trainer.

        An error of a class's ``__init__`` is raised as itself (jsonargparse wraps it in "Does not validate against
        any of the Union subtypes", :func:`~stereo_lightning.cli_errors.unwrap_error`). The input files of a
        ``test`` / ``validate`` / ``predict`` data module are checked before the trainer exists
        (:meth:`_check_inputs`).
        """
        try:
            self.config_init = self.parser.instantiate_classes(self.config)
        except ValueError as err:
            inner = unwrap_error(err)
            if inner is err:
                raise
            raise inner from None
        self.datamodule = self._get(self.config_init, "data")
        self.model = self._get(self.config_init, "model")
        self._add_configure_optimizers_method_to_model(self.subcommand)
        self._check_inputs()
        self.trainer = self.instantiate_trainer()

    def _check_inputs(self) -> None:
        """Check the pairs of a ``test`` / ``validate`` / ``predict`` data module before the trainer is built.

        A data module of pairs (one with a ``validate`` method, as
        :class:`~stereo_lightning.data.StereoPairDataModule`) checks every pair's files in ``setup``; calling it
        here makes a missing manifest or image fail before the trainer (and its device banner and log folder)
        exists; a model with a ``check_pairs`` rule (:meth:`~stereo_lightning.tasks.PipelineTask.check_pairs`: image
        sizes, a GDN's ``num_disp``) applies it then too. Training data modules check their source when they are
        built.
        """
        if self.subcommand in ("test", "validate", "predict") and callable(getattr(self.datamodule, "validate", None)):
            self.datamodule.setup(self.subcommand)
            check_pairs = getattr(self.model, "check_pairs", None)
            pairs = getattr(self.datamodule, "pairs", None)
            if callable(check_pairs) and pairs is not None:
                check_pairs(pairs)

    @override
    def after_instantiate_classes(self) -> None:
        """Give a cost-patch data module its builder; attach the output folder, the signal stop and the bar.

        Attaches ``--output_dir``, the stop on SIGINT / SIGTERM and the progress bar over what will run. A cost-patch
        data module configured with ``--data.matching`` / ``--data.pipeline`` builds its files with a
        :class:`~stereo_lightning.tasks.cost_patches.CostVolumeBuilder` (the data layer runs no network).
        """
        from stereo_lightning.tasks.cost_patches import attach_builder

        super().after_instantiate_classes()
        attach_builder(self.datamodule)
        self._attach_output_dir()
        self._attach_stop_on_signal()
        self._use_budget_progress_bar()

    def _use_budget_progress_bar(self) -> None:
        """Put :class:`~stereo_lightning.callbacks.BudgetProgressBar` in place of Lightning's default bar.

        Lightning's default is a ``TQDMProgressBar``, or a ``RichProgressBar`` where ``rich`` is installed; both
        count the epoch's batches. A bar the config names itself (``trainer.callbacks``) is kept; without a bar
        (``enable_progress_bar: false``) nothing is added.
        """
        from lightning.pytorch.callbacks import RichProgressBar, TQDMProgressBar

        from stereo_lightning.callbacks.progress import BudgetProgressBar

        given = self._get(self.config, "trainer.callbacks") or []
        named = " ".join(str(cb.get("class_path", "")) for cb in (given if isinstance(given, list) else [given]))
        callbacks = getattr(self.trainer, "callbacks", [])
        for index, callback in enumerate(callbacks):
            if type(callback) in (TQDMProgressBar, RichProgressBar) and type(callback).__name__ not in named:
                callbacks[index] = BudgetProgressBar()

    def _attach_output_dir(self) -> None:
        config = self.config.get(self.subcommand) if self.subcommand else self.config
        output_dir = config.get("output_dir") if config is not None else None
        if output_dir is None:
            if self.subcommand == "predict":
                self._hand_plan_to_configured_writer()
            return
        if Path(output_dir).exists() and not Path(output_dir).is_dir():  # before any work, not after the first pair
            raise UsageError(f"--output_dir {output_dir} is a file, not a folder")
        if self.subcommand == "predict":
            from stereo_lightning.callbacks.writer import DisparityWriter

            callbacks = self.trainer.callbacks  # type: ignore[attr-defined]  # set by Lightning, not declared
            writers = [cb for cb in callbacks if isinstance(cb, DisparityWriter)]
            if writers:
                for writer in writers:
                    writer.output_dir = Path(output_dir)
            else:
                writers = [DisparityWriter(output_dir)]
                callbacks.extend(writers)
            for writer in writers:  # the folder was checked before the network was built
                writer.plan = getattr(self, "_run_plan", None)
                writer.apply_options(predict_output_options(config))
        elif self.subcommand in ("test", "validate") and hasattr(self.model, "results_file"):
            if getattr(self.model, "results_file", None) is None:
                self.model.results_file = str(Path(output_dir) / "results.json")

    def _attach_stop_on_signal(self) -> None:
        """SIGINT / SIGTERM stop the run after the current batch (fit: with a resumable checkpoint)."""
        release_sigterm_under_slurm(self.trainer)  # SLURM auto-requeue: SIGTERM stays Lightning's
        unit = "pair" if self.subcommand == "predict" else "batch"
        self.trainer.callbacks.append(StopOnSignal(unit=unit))  # type: ignore[attr-defined]  # last: after writers

    def _hand_plan_to_configured_writer(self) -> None:
        plan = getattr(self, "_run_plan", None)
        if plan is None:
            return
        from stereo_lightning.callbacks.writer import DisparityWriter

        config = self.config.get(self.subcommand) if self.subcommand else self.config
        for writer in self.trainer.callbacks:  # type: ignore[attr-defined]
            if isinstance(writer, DisparityWriter) and writer.output_dir == plan.folder:
                writer.plan = plan
                writer.apply_options(predict_output_options(config))


def _add_predict_output_arguments(parser: LightningArgumentParser) -> None:
    """``predict``'s output options (:data:`~stereo_lightning.callbacks.writer.PREDICT_OUTPUT_OPTIONS`)."""
    parser.add_argument("--output_format", type=str | None, default=None,
                        help="predict: comma-separated files per pair among pfm, png, png16, depth, ply (default: "
                        "pfm,png); depth and ply need a calibration (--calib, the dataset's calib file, or "
                        "--focal/--baseline)")
    parser.add_argument("--write_confidence", action=ActionYesNo, nargs="?", default=False,
                        help="predict: also write <id>_conf.pfm/.png and the left-right classes <id>_lr.png/_lr8.png")
    parser.add_argument("--confidence_measure", type=str | None, default=None,
                        help="predict: auto (the GDN's, else PKRN), gdn, pkrn, lrd, msm, cur or nem")
    parser.add_argument("--density", type=float | None, default=None,
                        help="predict: also write <id>_semi.pfm / _semi_disp16.png keeping this share (0-1] of the "
                        "pixels, the most confident")
    parser.add_argument("--calib", type=str | None, default=None,
                        help="predict: calibration file of every pair (Middlebury/ETH3D calib.txt or KITTI's)")
    parser.add_argument("--focal", type=float | None, default=None, help="predict: focal length in pixels")
    parser.add_argument("--baseline", type=float | None, default=None, help="predict: baseline in metres")
    parser.add_argument("--doffs", type=float | None, default=None,
                        help="predict: x-difference of the principal points in pixels (Middlebury doffs)")


def predict_output_options(config: Any) -> dict[str, Any]:
    """The ``predict`` output options given on the command line (not at their defaults), by name."""
    from stereo_lightning.callbacks.writer import PREDICT_OUTPUT_OPTIONS

    if config is None:
        return {}
    values = {name: config.get(name) for name in PREDICT_OUTPUT_OPTIONS}
    return {name: value for name, value in values.items() if value is not None and value is not False}


#: ``--ckpt_path`` values Lightning resolves itself (not file names).
CKPT_PATH_NAMES = ("last", "best", "hpc")


def check_ckpt_path(ckpt_path: Any) -> None:
    """Refuse a ``--ckpt_path`` that names no file, before any work (Lightning finds out after the data is built).

    ``last`` / ``best`` / ``hpc``, ``registry`` names and URLs (``s3://...``) are Lightning's to resolve.

    Raises:
        MissingFileError: the path does not exist.
        InputError: it is a folder.
    """
    if ckpt_path is None:
        return
    text = str(ckpt_path)
    if text in CKPT_PATH_NAMES or text.startswith("registry") or "://" in text:
        return
    path = Path(text)
    if not path.exists():
        raise MissingFileError(f"--ckpt_path {text}: file not found")
    if not path.is_file():
        raise InputError(f"--ckpt_path {text}: a folder, not a checkpoint file")


def command_line_options(argv: Sequence[str], group: str) -> set[str]:
    """The options of ``group`` given on a command line: ``--data.left x`` / ``--data.init_args.left=x`` -> ``left``."""
    prefix = f"--{group}."
    names = set()
    for token in argv:
        if token.startswith(prefix):
            name = token[len(prefix):].split("=", 1)[0]
            names.add(name.removeprefix("init_args."))
    return names


def replace_config_source(config: jsonargparse.Namespace, argv: Sequence[str]) -> None:
    """Set the config's data source options to ``None`` when the command line names another source.

    The rule is :func:`~stereo_lightning.data.datamodules.pairs.options_replaced_by` (``--data.left`` /
    ``--data.right``, ``--data.folder``, ``--data.manifest`` or ``--data.dataset`` replace the config's source);
    data modules without these options are left alone.
    """
    from stereo_lightning.data.datamodules.pairs import options_replaced_by

    init_args = config.get("data.init_args") if config.get("data") is not None else None
    if init_args is None:
        return
    for key in options_replaced_by(command_line_options(argv, "data")):
        if key in init_args:
            init_args[key] = None


def predict_default_config() -> dict[str, Any]:
    """The config of ``stereo-lightning predict`` without ``--config``: configs/mb_sl_fast.yaml's pipeline.

    MC-CNN fast with the weights fine-tuned here (``sl_fast_mb``, shipped in the package: docs/pretrained.md) and
    the Middlebury fast post-processing (``StereoPipeline.preset('middlebury_fast', variant='ours')``) on the pairs
    of a :class:`~stereo_lightning.data.StereoPairDataModule` (the source comes from the command line).
    """
    from stereo_lightning.postprocess.presets import preset_parameters

    return {
        "trainer": {"accelerator": "auto", "devices": 1, "logger": False, "default_root_dir": "logs/predict"},
        "model": {"class_path": "stereo_lightning.tasks.PipelineTask",
                  "init_args": {"pretrained": "sl_fast_mb",
                                "pipeline": {"class_path": "stereo_lightning.postprocess.StereoPipeline",
                                             "init_args": preset_parameters("middlebury_fast", "ours")},
                                "memory_budget_gb": "auto"}},
        "data": {"class_path": "stereo_lightning.data.StereoPairDataModule", "init_args": {"channels": 3}},
    }


def with_predict_defaults(argv: Sequence[str]) -> list[str]:
    """``argv``, with :func:`predict_default_config` first when it is ``predict`` without ``--config``.

    The default's weights ship in the package, so it needs no other package.
    """
    argv = list(argv)
    if not argv or argv[0] != "predict" or any(a in ("-c", "--config") or a.startswith("--config=") for a in argv):
        return argv
    return [argv[0], "--config", json.dumps(predict_default_config()), *argv[1:]]


def main(args: Sequence[str] | None = None) -> StereoLightningCLI:
    """Run one Lightning verb (``args[0]``: ``fit``, ``validate``, ``test`` or ``predict``) and return its CLI object.

    As :func:`stereo_lightning.cli.main` called from Python with a Lightning verb: failures are raised, and a
    SIGINT / SIGTERM stops the run after the current batch (:func:`~stereo_lightning.signals.exit_on_stop`). A
    trainer option Lightning refuses (``--trainer.accelerator gpu`` without a GPU, ``--trainer.max_time abc``, a
    ``val_check_interval`` above the epoch's batches) is raised as an :class:`~stereo_lightning.errors.InputError`.

    Args:
        args: the command line without the program name; ``None`` reads ``sys.argv`` (as the console does).
    """
    argv = None if args is None else list(args)
    if argv is not None and (not argv or argv[0] not in LIGHTNING_VERBS):
        raise UsageError(f"expected one of {list(LIGHTNING_VERBS)} first, got {argv[:1]}")

    def run() -> StereoLightningCLI:
        from lightning.fabric.utilities.exceptions import MisconfigurationException

        try:
            return StereoLightningCLI(args=argv)
        except (MisconfigurationException, ValueError) as err:
            if isinstance(err, InputError) or not _refused_by_lightning(err):
                raise
            raise InputError(f"--trainer: {str(err).strip()}") from None

    return exit_on_stop(run)


def _refused_by_lightning(error: BaseException) -> bool:
    """Whether Lightning refused one of its own options (a bad value of the user's, not a failure).

    That is a MisconfigurationException, or a ValueError raised in Lightning's trainer or loops whose message starts
    with the option's name (```val_check_interval` (100000) must be ...``).
    """
    from lightning.fabric.utilities.exceptions import MisconfigurationException

    if isinstance(error, MisconfigurationException):
        return True
    tb = error.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    where = Path(tb.tb_frame.f_code.co_filename).as_posix() if tb is not None else ""
    return "/lightning/pytorch/" in where and str(error).lstrip().startswith("`")
