"""Command line: ``stereo-lightning <fit|validate|test|predict|tool> ...``.

The Lightning verbs go through :class:`StereoLightningCLI` (``--config``, ``--print_config``, a saved
``config.yaml`` next to the logs). The tools are typed functions exposed with ``jsonargparse.CLI``.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from lightning.pytorch import LightningDataModule, LightningModule
from lightning.pytorch.cli import LightningArgumentParser, LightningCLI

from stereo_lightning.signals import StopOnSignal, exit_on_stop, release_sigterm_under_slurm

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
        """Add ``--output_dir``: where ``predict`` writes disparities (and ``test`` its per-pair results)."""
        parser.add_argument(
            "--output_dir",
            type=str | None,
            default=None,
            help="predict: write <id>.pfm / <id>.png there (adds a DisparityWriter, or sets the configured one's "
            "folder); test/validate: write the per-pair results (results.json / results.md) there",
        )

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
        self._attach_stop_on_signal()

    def _attach_output_dir(self) -> None:
        config = self.config.get(self.subcommand) if self.subcommand else self.config
        output_dir = config.get("output_dir") if config is not None else None
        if output_dir is None:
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
                callbacks.append(DisparityWriter(output_dir))
        elif self.subcommand in ("test", "validate") and hasattr(self.model, "results_file"):
            if getattr(self.model, "results_file", None) is None:
                self.model.results_file = str(Path(output_dir) / "results.json")

    def _attach_stop_on_signal(self) -> None:
        """SIGINT / SIGTERM stop the run after the current batch (fit: with a resumable checkpoint)."""
        release_sigterm_under_slurm(self.trainer)  # SLURM auto-requeue: SIGTERM stays Lightning's
        unit = "pair" if self.subcommand == "predict" else "batch"
        self.trainer.callbacks.append(StopOnSignal(unit=unit))  # type: ignore[attr-defined]  # last: after writers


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

    SIGINT / SIGTERM stop the command after its current unit of work with one line and status ``128 + signal``
    (:func:`stereo_lightning.signals.exit_on_stop`).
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
        result = exit_on_stop(lambda: StereoLightningCLI(args=None if from_console else argv))
        return None if from_console else result
    if argv[0] in tools:
        from jsonargparse import CLI

        result = exit_on_stop(lambda: CLI(tools[argv[0]], args=argv[1:], as_positional=False))
        return None if from_console else result
    raise SystemExit(f"stereo-lightning: unknown command {argv[0]!r}; expected one of {[*LIGHTNING_VERBS, *tools]}")


if __name__ == "__main__":  # pragma: no cover
    main()
