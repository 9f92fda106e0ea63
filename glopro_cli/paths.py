"""Where the project's own files live (the shipped weights) and the user cache."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


def weights_dir() -> Path:
    """The folder holding the shipped weights (`GLOPRO_WEIGHTS` overrides)."""
    env = os.environ.get("GLOPRO_WEIGHTS")
    if env:
        return Path(env)
    return Path(__file__).resolve().parent.parent / "weights"


def weights_file(image_model: str, variant: str = "full", folder: Path | None = None) -> Path:
    """The shipped checkpoint of an image model and variant: ``glopro_<image_model>.pt`` for the
    full model, ``glopro_<image_model>_<variant>.pt`` for an ablation."""
    name = f"glopro_{image_model}.pt" if variant == "full" else f"glopro_{image_model}_{variant}.pt"
    return (folder or weights_dir()) / name


def cache_dir() -> Path:
    """User cache for fetched third-party models (`GLOPRO_CACHE` overrides)."""
    env = os.environ.get("GLOPRO_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "glopro"


def sha256_of(path: str | Path) -> str:
    """Hex sha256 of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
