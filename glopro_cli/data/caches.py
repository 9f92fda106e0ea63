"""Build the per-sequence caches that training and evaluation read (observations, hmr crops):
list the sequences of the splits, skip those whose cache exists, build the rest."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

from ..errors import GloProError
from ..io.threedpw import read_3dpw
from .observations import build_crops, build_observations, cache_is_current, cache_path, crops_path
from .sequences import sequence_files

# progress(label, total) -> advance(): called once per built sequence
Progress = Callable[[str, int], Callable[[], None]]


def _build_missing(
    root: Path,
    splits: Iterable[str],
    cached: Callable[[str], bool],
    build: Callable[[Path], object],
    label: str,
    progress: Progress | None,
) -> int:
    """Build every sequence of ``splits`` whose cache is missing (``cached(name)`` false); a
    current cache is kept (delete it to rebuild). Returns how many were built; no sequence in
    any of ``splits`` is an error (a wrong split name would otherwise build nothing, silently)."""
    splits = list(dict.fromkeys(splits))  # a split named twice (train_split = val_split) is built once
    files = [f for s in splits for f in sequence_files(root, s)]
    if not files:
        where = ", ".join(f"sequenceFiles/{s}/" for s in splits)
        raise GloProError(f"no sequences in {where}: nothing to prepare (--set train_split=NAME picks another split)", root)
    todo = [f for f in files if not cached(read_3dpw(f).name)]
    if not todo:
        return 0
    advance = progress(label, len(todo)) if progress else (lambda: None)
    for f in todo:
        build(f)
        advance()
    return len(todo)


def ensure_observations(root: Path, splits: Iterable[str], source: str, seed: int = 0, progress: Progress | None = None) -> int:
    """The observation cache of ``source`` (landmarks | detector | gt) for every sequence."""
    detector = None
    if source in ("detector", "landmarks"):
        from ..detect.blazepose import BlazePose

        detector = BlazePose()
    return _build_missing(
        root,
        splits,
        lambda name: cache_is_current(cache_path(root, source, name), source),
        lambda f: build_observations(f, source, detector, seed=seed),
        f"observations ({source})",
        progress,
    )


def ensure_crops(
    root: Path,
    splits: Iterable[str],
    size: int,
    source: str = "landmarks",
    every: int = 2,
    progress: Progress | None = None,
) -> int:
    """The hmr image model's virtual-camera crops (``size`` px) for every sequence."""
    return _build_missing(
        root,
        splits,
        lambda name: crops_path(root, name, size).is_file(),
        lambda f: build_crops(f, size, every=every, source=source),
        f"crops ({size} px)",
        progress,
    )
