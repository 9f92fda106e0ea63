"""The one exception type for user mistakes (bad files, bad options)."""

from __future__ import annotations

from pathlib import Path


def one_line(text: str) -> str:
    """``text`` with line breaks and other control characters escaped, so a message that quotes
    user input (a key, a file name) stays one line on stderr."""
    return "".join(c if c.isprintable() or c == " " else repr(c)[1:-1] for c in text)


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
        super().__init__(one_line(prefix + message))


class GloProInterrupted(GloProError):
    """A run stopped by SIGINT/SIGTERM after saving a resumable partial result (exit code 130)."""

    exit_code = 130
