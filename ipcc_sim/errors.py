"""User-facing error type: raised for bad input, printed by the CLI without a traceback."""

from __future__ import annotations


class UserError(Exception):
    """A mistake in user input (file, field, argument) with a message that says what was expected.

    The CLI prints ``error: <message>`` and exits with status 2; library callers get a normal
    exception they can catch.
    """


class DataError(UserError):
    """A dataset file on disk is missing, corrupt or does not match the data contract."""

    def __init__(self, path: object, message: str) -> None:
        self.path = str(path)
        super().__init__(f"{self.path}: {message}")
