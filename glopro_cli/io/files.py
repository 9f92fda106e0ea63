"""Reading input files with one-line errors that name the file and what it should have been."""

from __future__ import annotations

from pathlib import Path

from ..errors import GloProError


def read_text(path: str | Path, what: str) -> str:
    """The file's text; ``what`` (e.g. "a TUM trajectory") goes into the error messages."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8-sig")  # a UTF-8 byte-order mark is not content
    except OSError as e:
        raise GloProError(f"cannot read {what}: {e.strerror}", path) from None
    except UnicodeDecodeError:
        raise GloProError(f"not a text file (expected {what})", path) from None


def read_bytes(path: str | Path, what: str) -> bytes:
    path = Path(path)
    try:
        return path.read_bytes()
    except OSError as e:
        raise GloProError(f"cannot read {what}: {e.strerror}", path) from None
