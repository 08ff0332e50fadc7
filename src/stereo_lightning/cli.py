"""Command line: ``stereo-lightning <fit|validate|test|predict|tool> ...``.

The Lightning verbs go through :class:`~stereo_lightning.lightning_cli.StereoLightningCLI` (``--config``,
``--print_config``, a saved ``config.yaml`` next to the logs). The tools are typed functions exposed with
``jsonargparse.CLI``. This module is the top of the package: it imports the tools, and nothing below imports it
(a tool that runs a Lightning verb calls :func:`stereo_lightning.lightning_cli.main`).
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

import jsonargparse

from stereo_lightning.cli_errors import pop_traceback_flag, pop_verbose_flag, raise_usage_error, run_reporting_errors
from stereo_lightning.errors import UsageError
from stereo_lightning.lightning_cli import (
    LIGHTNING_VERBS,
    StereoArgumentParser,
    StereoLightningCLI,
    command_line_options,
    predict_default_config,
    quiet_lightning,
    replace_config_source,
    with_predict_defaults,
)
from stereo_lightning.lightning_cli import main as run_verb
from stereo_lightning.signals import exit_on_stop

__all__ = ["LIGHTNING_VERBS", "StereoArgumentParser", "StereoLightningCLI", "command_line_options", "dispatch", "main",
           "predict_default_config", "replace_config_source", "with_predict_defaults"]


def _tool_parser(name: str) -> type[jsonargparse.ArgumentParser]:
    """The parser class of a tool: one-line errors, as :class:`StereoArgumentParser`."""

    def error(self: jsonargparse.ArgumentParser, message: str, ex: Exception | None = None) -> NoReturn:
        if not self.exit_on_error:
            jsonargparse.ArgumentParser.error(self, message, ex)
        raise_usage_error(message, name)

    return type("ToolArgumentParser", (jsonargparse.ArgumentParser,), {"error": error})


def _tools() -> dict[str, Callable[..., Any]]:
    from stereo_lightning.tools.build_cost_patches import build_cost_patches
    from stereo_lightning.tools.build_patches import build_patches
    from stereo_lightning.tools.confidence import confidence
    from stereo_lightning.tools.evaluate import evaluate
    from stereo_lightning.tools.export import export
    from stereo_lightning.tools.quickstart import quickstart
    from stereo_lightning.tools.score import score
    from stereo_lightning.tools.sgbm import sgbm

    return {"build-cost-patches": build_cost_patches, "build-patches": build_patches, "confidence": confidence,
            "evaluate": evaluate, "export": export, "quickstart": quickstart, "score": score, "sgbm": sgbm}


def main(args: Sequence[str] | None = None) -> Any:
    """Dispatch on the first token: a Lightning verb or one of the tools.

    Called with ``args`` (from Python) it returns the CLI object or the tool's result and raises what fails; called
    without (the ``stereo-lightning`` console script, which passes the return value to ``sys.exit``) it returns
    ``None`` so that a successful run exits with status 0, and reports a failure in one line with exit status 2
    (the user's input) or 1 (anything else; :mod:`stereo_lightning.cli_errors`). ``--traceback`` anywhere on the
    command line (or ``STEREO_LIGHTNING_TRACEBACK=1``) shows the full trace too. Lightning's banners and tips
    ("GPU available: ...", "💡 Tip: ...", the seed messages) are left out unless ``--verbose`` is given anywhere (or
    ``STEREO_LIGHTNING_VERBOSE=1``; :func:`~stereo_lightning.lightning_cli.quiet_lightning`).

    SIGINT / SIGTERM stop the command after its current unit of work with one line and status ``128 + signal``
    (:func:`stereo_lightning.signals.exit_on_stop`).
    """
    from_console = args is None
    argv = list(sys.argv[1:] if args is None else args)
    show_traceback = pop_traceback_flag(argv)
    verbose = pop_verbose_flag(argv)
    if not from_console:
        with quiet_lightning(verbose):
            return dispatch(argv, from_console=False)
    sys.argv[1:] = argv  # LightningCLI reads sys.argv itself

    def run() -> Any:
        with quiet_lightning(verbose):
            return dispatch(argv, from_console=True)

    return run_reporting_errors(run, show_traceback)


def dispatch(argv: list[str], from_console: bool) -> Any:
    """Run the verb or tool named by ``argv[0]`` (:func:`main` without the error reporting).

    The output-folder locks the command took are released when it ends, also by an error
    (:func:`~stereo_lightning.files.release_locks`).
    """
    from stereo_lightning.files import release_locks

    try:
        return _dispatch(argv, from_console)
    finally:
        release_locks()


def _dispatch(argv: list[str], from_console: bool) -> Any:
    tools = _tools()
    if not argv or argv[0] in ("-h", "--help"):
        names = ", ".join([*LIGHTNING_VERBS, *tools])
        print(f"usage: stereo-lightning {{{names}}} [--help] [--traceback] [--verbose] ...")
        return None
    result: Any
    if argv[0] in LIGHTNING_VERBS:
        # From the console LightningCLI reads sys.argv itself (passing it again only triggers a warning).
        result = run_verb(None if from_console else argv)
        return None if from_console else result
    if argv[0] in tools:
        from jsonargparse import CLI

        result = exit_on_stop(
            lambda: CLI(tools[argv[0]], args=argv[1:], as_positional=False, parser_class=_tool_parser(argv[0]))
        )
        return None if from_console else result
    raise UsageError(f"unknown command {argv[0]!r}; expected one of {[*LIGHTNING_VERBS, *tools]}")


if __name__ == "__main__":  # pragma: no cover
    main()
