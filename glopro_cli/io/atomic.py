"""Write files so that nothing half-written ever sits under the final name."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from ..errors import GloProError


@contextlib.contextmanager
def atomic_path(final: str | Path, suffix: str = ".part"):
    """Yield a temporary path beside ``final``; rename it to ``final`` only if the block succeeds.
    ``suffix`` ends the temporary name (writers that pick a format by extension need it)."""
    final = Path(final)
    parent = final.parent if str(final.parent) else Path(".")
    if not parent.is_dir():
        raise GloProError("output folder does not exist", parent)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{final.name}.", suffix=suffix, dir=parent)
    except OSError as e:
        raise GloProError(f"cannot write here: {e.strerror}", parent) from None
    os.close(fd)
    tmp = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; outputs get the usual permissions
    try:
        yield tmp
        os.replace(tmp, final)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise GloProError(f"cannot write output: {e.strerror}", final) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
