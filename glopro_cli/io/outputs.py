"""The one output guard of every command: an output never destroys an input, an existing output
is only replaced (atomically, by the writer) when asked, and one output has one writer.

    with claim_output(out, inputs=[video, poses], overwrite=True):
        ...  # write out (through atomic_path or a .partial renamed at the end)

Everything is checked before any work starts, and each refusal is one GloProError line.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import shutil
from collections.abc import Iterable, Iterator
from pathlib import Path

from ..errors import GloProError


def lock_path(out: Path) -> Path:
    """The lock file beside an output: ``.<name>.lock``."""
    return out.parent / f".{out.name}.lock"


def _stat(p: Path) -> os.stat_result | None:
    try:
        return os.stat(p)
    except (OSError, ValueError):
        return None


def same_file(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` are one file: the same path after resolving symlinks, or the
    same (device, inode) (hard links, bind mounts)."""
    sa, sb = _stat(a), _stat(b)
    if sa is not None and sb is not None and (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino):
        return True
    return os.path.realpath(a) == os.path.realpath(b)


def check_not_an_input(out: Path, inputs: Iterable[str | Path | None]) -> None:
    """Refuse an output that is (or resolves to) one of the command's inputs."""
    for inp in inputs:
        if inp is None:
            continue
        inp = Path(inp)
        if same_file(out, inp):
            what = "is an input" if os.path.abspath(out) == os.path.abspath(inp) else f"is the input {inp} (a link)"
            raise GloProError(f"{what} of this command: writing it would destroy it; choose another output", out)


def _writable_folder(folder: Path) -> None:
    """The folder (or, when it is still to be made, its nearest existing ancestor) accepts files."""
    probe = folder
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not os.access(probe, os.W_OK | os.X_OK):
        why = "read-only file system" if _read_only(probe) else "permission denied"
        raise GloProError(f"the output folder is not writable ({why})", probe)


def _read_only(p: Path) -> bool:
    try:
        return bool(os.statvfs(p).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def check_output(out: Path, inputs: Iterable[str | Path | None] = (), overwrite: bool = True, folder: bool = False) -> None:
    """Every refusal about ``out`` that can be made before work starts (see :func:`claim_output`)."""
    check_not_an_input(out, inputs)
    st = _stat(out)
    if folder:
        if st is not None and not os.path.isdir(out):
            raise GloProError("exists and is not a folder (this output is a folder)", out)
        if st is not None and not overwrite and any(True for _ in os.scandir(out)):
            raise GloProError("the output folder is not empty: pass --overwrite to write into it", out)
        _writable_folder(out)
        return
    if st is not None and os.path.isdir(out):
        raise GloProError("is a folder: the output must be a file path", out)
    if st is not None and not os.path.isfile(out):
        raise GloProError("exists and is not a regular file: refusing to replace it", out)
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise GloProError("output folder does not exist", parent)
    if st is not None and not overwrite:
        raise GloProError("exists: pass --overwrite to replace it", out)
    _writable_folder(parent)


class OutputLock:
    """An exclusive ``fcntl.flock`` on ``.<name>.lock`` beside the output, holding the writer's
    pid; removed on release. A lock file unlinked by its previous holder is detected (inode
    check) and taken again, so that two writers never hold two different locks."""

    def __init__(self, out: Path):
        self.out = out
        self.path = lock_path(out)
        self.fd: int | None = None

    def acquire(self) -> None:
        for _ in range(10):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise GloProError(f"cannot create the lock file: {e.strerror}", self.path) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                pid = self._holder(fd)
                os.close(fd)
                if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    who = f"pid {pid}" if pid else "pid unknown"
                    raise GloProError(f"is being written by another glopro process ({who})", self.out) from None
                raise GloProError(f"cannot lock the output: {e.strerror}", self.path) from None
            st, cur = os.fstat(fd), _stat(self.path)
            if cur is None or (cur.st_dev, cur.st_ino) != (st.st_dev, st.st_ino):
                os.close(fd)  # the previous holder removed it between our open and our lock
                continue
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            self.fd = fd
            return
        raise GloProError("cannot lock the output (the lock file keeps changing)", self.path)

    @staticmethod
    def _holder(fd: int) -> int | None:
        try:
            return int(os.pread(fd, 32, 0).decode().strip() or 0) or None
        except (OSError, ValueError):
            return None

    def release(self) -> None:
        if self.fd is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.path)  # while still locked: a waiting writer sees the inode change
        os.close(self.fd)
        self.fd = None


@contextlib.contextmanager
def claim_output(
    out: str | Path,
    inputs: Iterable[str | Path | None] = (),
    overwrite: bool = True,
    folder: bool = False,
) -> Iterator[Path]:
    """Check and lock the output ``out`` of a command for the duration of the block.

    Refused up front, one line each: ``out`` is one of ``inputs`` (same path, a symlink or a
    hard link to it); a file output that is a folder or not a regular file, or whose folder is
    missing or not writable; a folder output that is a file; an existing output without
    ``overwrite`` (a folder: a non-empty one); an output another glopro process is writing.
    The writer inside the block replaces the output atomically (``atomic_path`` or a
    ``.partial`` renamed at the end), so a failed run leaves the old output as it was. A folder
    this call made is removed again, with what the block wrote into it, if the block fails.
    """
    out = Path(out)
    inputs = list(inputs)
    check_output(out, inputs, overwrite, folder)
    made = None
    if folder and not out.exists():
        made = out
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise GloProError(f"cannot make the output folder: {e.strerror}", out.parent) from None
    lock = OutputLock(out)
    lock.acquire()
    try:
        if folder:
            try:
                out.mkdir(exist_ok=True)
            except OSError as e:
                raise GloProError(f"cannot make the output folder: {e.strerror}", out) from None
        yield out
    except BaseException:
        if made is not None:  # this run made the folder: a failure leaves nothing under its name
            shutil.rmtree(made, ignore_errors=True)
        raise
    finally:
        lock.release()


def verify_video(tmp: str | Path, frames: int, final: str | Path) -> None:
    """Refuse a video written short: writers can drop frames silently (OpenCV's) or fail at the
    end when the disk fills, so the container must hold ``frames`` frames and its last one must
    decode (read back with PyAV, the package's decoder: io.video)."""
    import av

    n, ok = 0, False
    try:
        with av.open(str(tmp), "r") as box:
            st = box.streams.video[0]
            n = int(st.frames or 0)
            ok = n == frames
            if ok and frames > 0:
                if st.duration is not None:  # the last keyframe onwards
                    box.seek((st.start_time or 0) + st.duration, stream=st, backward=True)
                ok = any(True for _ in box.decode(st))
    except (av.error.FFmpegError, OSError, IndexError):
        ok = False
    if not ok:
        free = _free_bytes(Path(tmp).parent)
        why = "the disk is full" if free is not None and free < (1 << 20) else "the video writer failed"
        raise GloProError(f"cannot write the video: {why} (it holds {n} of {frames} frames); nothing was written", final)


def _free_bytes(folder: Path) -> int | None:
    try:
        st = os.statvfs(folder)
        return st.f_bavail * st.f_frsize
    except OSError:
        return None
