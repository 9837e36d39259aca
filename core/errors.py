"""The error base every nerfhub package derives its typed errors from.

An error carries what went wrong in words a user can act on. The CLI maps any
``NerfhubError`` to its message on stderr and exit status 2 (bad input); the server maps
them to a JSON body with ``http_status`` (always a 4xx for bad input).
"""

from __future__ import annotations


class NerfhubError(Exception):
    """Base of every expected, user-facing failure (bad input, missing files, ...)."""

    #: HTTP status used when the error crosses the server boundary.
    http_status: int = 400
    #: Exit status used when the error ends a CLI command.
    exit_code: int = 2

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:
        return self.message


class InputError(NerfhubError):
    """Something the user gave us (a file, a folder, an option) is missing or malformed."""
