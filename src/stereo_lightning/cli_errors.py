"""How the command line reports errors: one line on stderr and an exit status, the trace on request.

* an error of the user's input (:class:`~stereo_lightning.errors.InputError`: a missing or malformed file, a bad
  option value, a command line that does not parse) prints ``stereo-lightning: error: <message>`` and exits with
  status 2;
* any other failure prints ``stereo-lightning: error: <type>: <message>`` with a hint to rerun with
  ``--traceback`` and exits with status 1;
* ``--traceback`` (anywhere on the command line) or ``STEREO_LIGHTNING_TRACEBACK=1`` shows the full trace as well.

Lightning's banners and tips (the accelerator lines, the advertisements, the seed messages) are kept out of every
command's output; ``--verbose`` (or ``STEREO_LIGHTNING_VERBOSE=1``) shows them
(:func:`stereo_lightning.lightning_cli.quiet_lightning`).

jsonargparse reports an error raised while it builds a class of the config (a data module whose ``__init__``
rejects an argument) inside "Does not validate against any of the Union subtypes"; :func:`unwrap_error` finds the
project's exception in that chain, so the message shown is the class's own.
"""

from __future__ import annotations

import os
import re
import sys
import traceback
from collections.abc import Callable
from typing import NoReturn, TypeVar

from stereo_lightning.errors import InputError, UsageError

__all__ = [
    "PROG",
    "TRACEBACK_ENV",
    "TRACEBACK_FLAG",
    "VERBOSE_ENV",
    "VERBOSE_FLAG",
    "condense_parser_message",
    "pop_flag",
    "pop_traceback_flag",
    "pop_verbose_flag",
    "raise_usage_error",
    "run_reporting_errors",
    "unwrap_error",
]

T = TypeVar("T")

PROG = "stereo-lightning"
TRACEBACK_FLAG = "--traceback"
TRACEBACK_ENV = "STEREO_LIGHTNING_TRACEBACK"
VERBOSE_FLAG = "--verbose"
VERBOSE_ENV = "STEREO_LIGHTNING_VERBOSE"

#: Exit status of an error of the user's input (argparse's status for a bad command line).
INPUT_ERROR_STATUS = 2
#: Exit status of any other failure.
FAILURE_STATUS = 1

_WRAPPERS = ("Does not validate against any of the Union subtypes", "Problem with given class_path")
_STRUCTURE = re.compile(
    r"^(Does not validate against any of the Union subtypes|Subtypes: |Errors:|Given value type: |Given value: |"
    r"Parser key \"|Problem with given class_path |Expected a <class 'NoneType'>)"
)
_RESTRICTION = re.compile(r"Not of type \w+: (?:(\S+) )?does not conform to restriction v([<>=!]+)(\S+)")
_INLINE_REASON = re.compile(r'^Parser key "[^"]+": (\S.*)$')
_PATH_PROBLEM = re.compile(r"^(File does not exist|Path is not a file|Path is not a directory): '(.+)'$")
_PATH_PROBLEMS = {"File does not exist": "file not found", "Path is not a file": "not a file (a folder?)",
                  "Path is not a directory": "not a folder"}
_NOT_A_NUMBER = re.compile(
    r"Not of type (\w+): (?:invalid literal for \w+\(\) with base 10|could not convert .*?): (.+)"
)


def pop_flag(argv: list[str], flag: str, env: str) -> bool:
    """Remove every ``flag`` from ``argv`` (in place); whether it was there or the variable ``env`` is set on."""
    wanted = flag in argv
    argv[:] = [a for a in argv if a != flag]
    return wanted or os.environ.get(env, "").strip().lower() in ("1", "true", "yes", "on")


def pop_traceback_flag(argv: list[str]) -> bool:
    """Remove every ``--traceback`` from ``argv`` (in place); whether the full trace is wanted (flag or env)."""
    return pop_flag(argv, TRACEBACK_FLAG, TRACEBACK_ENV)


def pop_verbose_flag(argv: list[str]) -> bool:
    """Remove every ``--verbose`` from ``argv`` (in place); whether Lightning's banners are wanted (flag or env)."""
    return pop_flag(argv, VERBOSE_FLAG, VERBOSE_ENV)


def unwrap_error(error: BaseException) -> BaseException:
    """The exception a jsonargparse instantiation message wraps (``raise ... from`` chain), else ``error``.

    The chain is followed while the message is one of jsonargparse's wrappers ("Does not validate against any of
    the Union subtypes", "Problem with given class_path"); the first exception that is not is returned.
    """
    current: BaseException = error
    seen: set[int] = set()
    while str(current).startswith(_WRAPPERS) and current.__cause__ is not None and id(current) not in seen:
        seen.add(id(current))
        current = current.__cause__
    if str(current).startswith(_WRAPPERS) or str(current).startswith("Expected a <class"):
        return error
    return current


def _reason(line: str, given: str | None) -> str:
    match = _PATH_PROBLEM.match(line)
    if match:
        return f"{match.group(2)}: {_PATH_PROBLEMS[match.group(1)]}"
    match = _RESTRICTION.search(line)
    if match:
        value = match.group(1) or given
        got = f", got {value}" if value is not None else ""
        return f"must be {match.group(2)} {match.group(3)}{got}"
    match = _NOT_A_NUMBER.search(line)
    if match:
        return f"expected a {match.group(1)}, got {match.group(2)}"
    line = re.sub(r"<class '([\w.]+)'>", r"\1", line).replace("typing.", "")
    if given is not None and "Got value" not in line and given not in line:
        line += f", got {given}"
    return line


def condense_parser_message(message: str) -> str:
    """Jsonargparse's nested parse error as one line: ``--data.max_disp: must be > 0, got 0``.

    The keys of the nested ``Parser key "..."`` lines make the option's name; the innermost error that is not
    structure (the Union's subtypes, the ``NoneType`` alternative, the given value) is the reason. A message
    without that structure has its lines joined.
    """
    lines = [line.strip() for line in message.splitlines() if line.strip()]
    keys = re.findall(r'Parser key "([^"]+)"', message)
    classes = re.findall(r"Problem with given class_path '([^']+)'", message)
    given = next((line[len("Given value: "):] for line in lines if line.startswith("Given value: ")
                  and not line.startswith(("Given value: Namespace(", "Given value: NestedArg("))), None)
    reasons = [line[2:] if line.startswith("- ") else line for line in lines]
    reasons = [line for line in reasons if not _STRUCTURE.match(line)]
    if not reasons:  # the reason on the key's own line: 'Parser key "config": File does not exist: ...'
        reasons = [m.group(1) for m in map(_INLINE_REASON.match, lines) if m]
    if not keys and not classes:
        return " ".join(lines)
    reason = _reason(reasons[0], given) if reasons else "invalid value"
    option = "--" + ".".join(keys) if keys else "the command line"
    if reason.startswith("Option '") and classes:
        reason += f" by {classes[-1]}"
    return f"{option}: {reason}"


def raise_usage_error(message: str, command: str | None = None) -> NoReturn:
    """Raise :class:`~stereo_lightning.errors.UsageError` with the condensed parser message and a ``--help`` hint."""
    where = f"{PROG} {command}" if command else PROG
    raise UsageError(f"{condense_parser_message(message)} (see `{where} --help`)")


def _one_line(error: BaseException) -> str:
    text = str(error).strip() or type(error).__name__
    lines = text.splitlines()
    return "\n".join([lines[0], *(f"  {line.strip()}" if line.strip() else "" for line in lines[1:])])


def run_reporting_errors(run: Callable[[], T], show_traceback: bool = False) -> T:
    """Run ``run()``; report an exception as ``stereo-lightning: error: ...`` on stderr and exit (module docstring).

    Args:
        run: the command.
        show_traceback: print the full trace before the message.

    Returns:
        What ``run`` returns.

    Raises:
        SystemExit: status 2 for an error of the user's input, 1 for any other failure; a ``SystemExit`` raised by
            ``run`` (``--help``, a finished command) passes through, with status 2 when it carries a
            ``stereo-lightning: error:`` message.
    """
    try:
        return run()
    except SystemExit as stop:
        if isinstance(stop.code, str) and stop.code.startswith(f"{PROG}: error:"):
            print(stop.code, file=sys.stderr)
            raise SystemExit(INPUT_ERROR_STATUS) from None
        raise
    except Exception as caught:
        error = unwrap_error(caught)
        if show_traceback:
            traceback.print_exception(type(error), error, error.__traceback__, file=sys.stderr)
        if isinstance(error, InputError):
            print(f"{PROG}: error: {_one_line(error)}", file=sys.stderr)
            raise SystemExit(INPUT_ERROR_STATUS) from None
        hint = "" if show_traceback else f" (run with {TRACEBACK_FLAG} for details)"
        print(f"{PROG}: error: {type(error).__name__}: {_one_line(error)}{hint}", file=sys.stderr)
        raise SystemExit(FAILURE_STATUS) from None
