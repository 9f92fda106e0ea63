"""Where the project's own files live (the shipped weights) and the user cache."""

from __future__ import annotations

import os
from pathlib import Path


def weights_dir() -> Path:
    """The folder holding the shipped weights (`GLOPRO_WEIGHTS` overrides)."""
    env = os.environ.get("GLOPRO_WEIGHTS")
    if env:
        return Path(env)
    return Path(__file__).resolve().parent.parent / "weights"


def cache_dir() -> Path:
    """User cache for fetched third-party models (`GLOPRO_CACHE` overrides)."""
    env = os.environ.get("GLOPRO_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "glopro"
