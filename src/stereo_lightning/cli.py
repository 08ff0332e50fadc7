"""Command line: ``stereo-lightning <fit|validate|test|predict|tool> ...``.

The Lightning verbs go through :class:`StereoLightningCLI` (``--config``, ``--print_config``, a saved
``config.yaml`` next to the logs). The tools are typed functions exposed with ``jsonargparse.CLI``.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from jsonargparse import ActionYesNo
from lightning.pytorch import LightningDataModule, LightningModule
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI

LIGHTNING_VERBS = ("fit", "validate", "test", "predict")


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

    def add_arguments_to_parser(self, parser: LightningArgumentParser) -> None:
        """Add ``--output_dir``, ``--overwrite`` and ``--resume``.

        ``--output_dir`` is where ``predict`` writes disparities (``test`` its per-pair results); ``--overwrite`` and
        ``--resume`` say what ``predict`` does with a folder that already holds predictions.
        """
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

    def before_instantiate_classes(self) -> None:
        """``predict``: check the output folder against its run record before the network is built."""
        super().before_instantiate_classes()
        self._run_plan = None
        config = self.config.get(self.subcommand) if self.subcommand else self.config
        if config is None:
            return
        if self.subcommand != "predict":
            if config.get("overwrite") or config.get("resume"):
                raise SystemExit(f"stereo-lightning: error: --overwrite / --resume are predict options, not "
                                 f"{self.subcommand}'s")
            return
        from stereo_lightning.callbacks.run_record import OutputDirError, plan_predict_run

        try:
            self._run_plan = plan_predict_run(config)
        except (OutputDirError, NotADirectoryError, ValueError) as err:
            raise SystemExit(f"stereo-lightning: error: {err}") from None

    def after_instantiate_classes(self) -> None:
        """Make the patch size of the data follow the network's receptive field; attach ``--output_dir``.

        The patch side is a property of the network (9 for a 4-layer MC-CNN, 11 for 5 scaling layers), so the
        datamodule takes it from the model instead of asking the user to keep two numbers in sync.
        """
        super().after_instantiate_classes()
        network = getattr(self.model, "network", None)
        patch_size = getattr(network, "patch_size", None)
        if patch_size is not None and hasattr(self.datamodule, "patch_size"):
            self.datamodule.patch_size = int(patch_size)
        self._attach_output_dir()

    def _attach_output_dir(self) -> None:
        config = self.config.get(self.subcommand) if self.subcommand else self.config
        output_dir = config.get("output_dir") if config is not None else None
        if output_dir is None:
            if self.subcommand == "predict":
                self._hand_plan_to_configured_writer()
            return
        if Path(output_dir).exists() and not Path(output_dir).is_dir():  # before any work, not after the first pair
            raise SystemExit(f"stereo-lightning: error: --output_dir {output_dir} is a file, not a folder")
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
        elif self.subcommand in ("test", "validate") and hasattr(self.model, "results_file"):
            if getattr(self.model, "results_file", None) is None:
                self.model.results_file = str(Path(output_dir) / "results.json")

    def _hand_plan_to_configured_writer(self) -> None:
        plan = getattr(self, "_run_plan", None)
        if plan is None:
            return
        from stereo_lightning.callbacks.writer import DisparityWriter

        for writer in self.trainer.callbacks:  # type: ignore[attr-defined]
            if isinstance(writer, DisparityWriter) and writer.output_dir == plan.folder:
                writer.plan = plan


def _tools() -> dict[str, Callable[..., Any]]:
    from stereo_lightning.tools.build_cost_patches import build_cost_patches
    from stereo_lightning.tools.build_patches import build_patches
    from stereo_lightning.tools.confidence import confidence
    from stereo_lightning.tools.evaluate import evaluate
    from stereo_lightning.tools.quickstart import quickstart
    from stereo_lightning.tools.score import score
    from stereo_lightning.tools.sgbm import sgbm

    return {"build-cost-patches": build_cost_patches, "build-patches": build_patches, "confidence": confidence,
            "evaluate": evaluate, "quickstart": quickstart, "score": score, "sgbm": sgbm}


def main(args: Sequence[str] | None = None) -> Any:
    """Dispatch on the first token: a Lightning verb or one of the tools.

    Called with ``args`` (from Python) it returns the CLI object or the tool's result; called without (the
    ``stereo-lightning`` console script, which passes the return value to ``sys.exit``) it returns ``None`` so that
    a successful run exits with status 0.
    """
    from_console = args is None
    argv = list(sys.argv[1:] if args is None else args)
    tools = _tools()
    if not argv or argv[0] in ("-h", "--help"):
        names = ", ".join([*LIGHTNING_VERBS, *tools])
        print(f"usage: stereo-lightning {{{names}}} [--help] ...")
        return None
    result: Any
    if argv[0] in LIGHTNING_VERBS:
        # From the console LightningCLI reads sys.argv itself (passing it again only triggers a warning).
        result = StereoLightningCLI(args=None if from_console else argv)
        return None if from_console else result
    if argv[0] in tools:
        from jsonargparse import CLI

        result = CLI(tools[argv[0]], args=argv[1:], as_positional=False)
        return None if from_console else result
    raise SystemExit(f"stereo-lightning: unknown command {argv[0]!r}; expected one of {[*LIGHTNING_VERBS, *tools]}")


if __name__ == "__main__":  # pragma: no cover
    main()
