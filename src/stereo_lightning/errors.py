"""The exception types of the user's input: what the command line reports in one line (exit status 2).

:class:`InputError` marks an error the user can fix by changing an argument, a config value or a file (a missing
image, a malformed manifest, an option out of range); its message names what was wrong. It derives from
:class:`ValueError`, so code that catches ``ValueError`` keeps working. :class:`MissingFileError` is also a
:class:`FileNotFoundError`, :class:`NotAFolderError` a :class:`NotADirectoryError`, :class:`UnknownKeyError` a
:class:`KeyError`.
"""

from __future__ import annotations

__all__ = ["InputError", "MissingFileError", "NotAFolderError", "UnknownKeyError", "UsageError"]


class InputError(ValueError):
    """A bad argument, option value or input file; the message says which and what was wrong."""


class MissingFileError(InputError, FileNotFoundError):
    """A file named by the user's input does not exist."""


class NotAFolderError(InputError, NotADirectoryError):
    """A path the user's input names as a folder is a file."""


class UsageError(InputError):
    """The command line does not parse (an unknown option, a value of the wrong type or out of range)."""


class UnknownKeyError(InputError, KeyError):
    """An id or name the user asked for is not there (the message lists what is)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""
