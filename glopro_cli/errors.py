"""The one exception type for user mistakes (bad files, bad options)."""

from __future__ import annotations

from pathlib import Path


class GloProError(Exception):
    """A user-facing error: the message names the file, the line or frame, and what was expected.

    The CLI prints it as one line and exits with code 2 (no traceback unless --debug).
    """

    exit_code = 2

    def __init__(self, message: str, path: str | Path | None = None, where: str | None = None):
        self.path = None if path is None else str(path)
        self.where = where
        prefix = ""
        if self.path is not None:
            prefix = self.path + (f":{where}" if where else "") + ": "
        super().__init__(prefix + message)


class GloProInterrupted(GloProError):
    """A run stopped by SIGINT/SIGTERM after saving a resumable partial result (exit code 130)."""

    exit_code = 130
