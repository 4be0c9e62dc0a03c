"""One error type for bad input: the CLI turns it into a one-line message and exit code 2."""

from __future__ import annotations


class CattrajError(Exception):
    """Bad input or an unmet precondition, with a message that names the file, table, token or field.

    The CLI prints ``error: <message>`` and exits with :attr:`exit_code` (2), without a traceback
    unless ``--debug`` is given. Raise it for anything a user can fix; let real bugs raise anything else.
    """

    exit_code: int = 2

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def __str__(self) -> str:  # pragma: no cover - trivial
        return self.message
