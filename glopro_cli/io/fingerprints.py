"""Fingerprints of a run's input files, so that ``--resume`` continues only the run it interrupted.

A fingerprint is ``{"size", "sha256"}`` of the whole file when it is at most ``FULL_HASH_MAX``
bytes (poses, intrinsics, detections, weights, body models: always), else ``{"size",
"sha256_sampled"}``: the sha256 of the size and of three 1 MiB blocks (start, middle, end), so a
multi-gigabyte video costs three reads, not a full pass over slow storage. The mtime is
recorded for information but never compared: a copy or a checkout changes it while the content
stays the same, and an edit that keeps the size and the sampled blocks of a video is not a
mistake a user makes by accident.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from ..errors import GloProError

FULL_HASH_MAX = 256 << 20
BLOCK = 1 << 20


def fingerprint(path: str | Path) -> dict:
    path = Path(path)
    try:
        st = os.stat(path)
        with open(path, "rb") as f:
            if st.st_size <= FULL_HASH_MAX:
                h = hashlib.sha256()
                for chunk in iter(lambda: f.read(BLOCK), b""):
                    h.update(chunk)
                return {"size": st.st_size, "sha256": h.hexdigest(), "mtime_ns": st.st_mtime_ns}
            h = hashlib.sha256(str(st.st_size).encode())
            for at in (0, st.st_size // 2, st.st_size - BLOCK):
                f.seek(at)
                h.update(f.read(BLOCK))
            return {"size": st.st_size, "sha256_sampled": h.hexdigest(), "mtime_ns": st.st_mtime_ns}
    except OSError as e:
        raise GloProError(f"cannot read input: {e.strerror}", path) from None


def fingerprints(files: dict[str, str | Path | None]) -> dict[str, dict | None]:
    """``{role: fingerprint or None}`` for ``{role: path or None}`` (None: the run has no such input)."""
    return {role: None if p is None else fingerprint(p) for role, p in files.items()}


def _key(fp: dict | None):
    return None if fp is None else {k: v for k, v in fp.items() if k != "mtime_ns"}


def differences(recorded: dict, current: dict) -> list[str]:
    """The roles whose files differ between two ``fingerprints`` results (sorted)."""
    return sorted(r for r in set(recorded) | set(current) if _key(recorded.get(r)) != _key(current.get(r)))
