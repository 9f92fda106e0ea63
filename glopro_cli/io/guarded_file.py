"""A file object for h5py that survives a full disk.

HDF5 does not recover from a failed write: the library keeps dirty metadata it can never flush,
every later call fails, and closing the file at exit spills "Can't decrement id ref count"
tracebacks or crashes the interpreter (seen: exit 139 on a full tmpfs). Handed to h5py as a
Python file object (its ``fileobj`` driver), :class:`WriteGuardedFile` turns the first failed
write (ENOSPC, EDQUOT, EFBIG under RLIMIT_FSIZE, EIO) into a recorded error and accepts every
later write without touching the disk, so HDF5 stays consistent in memory and closes cleanly;
the writer checks :attr:`error` after each flush and stops with one GloProError line. The file
on disk is then incomplete and must be deleted.
"""

from __future__ import annotations

import os

from ..errors import GloProError


class WriteGuardedFile:
    """Read/write/seek/truncate on a real file; a failed write or truncate is recorded once in
    ``error`` (an OSError) and later writes are dropped."""

    def __init__(self, path: str | os.PathLike, mode: str):
        flags = {"w": os.O_RDWR | os.O_CREAT | os.O_TRUNC, "r+": os.O_RDWR}[mode]
        self.path = os.fspath(path)
        self.fd = os.open(self.path, flags, 0o666)
        self.pos = 0
        self.error: OSError | None = None

    # the subset of io.RawIOBase that h5py's fileobj driver uses
    def seek(self, offset: int, whence: int = 0) -> int:
        if whence == 0:
            self.pos = offset
        elif whence == 1:
            self.pos += offset
        else:
            self.pos = os.fstat(self.fd).st_size + offset
        return self.pos

    def tell(self) -> int:
        return self.pos

    def readinto(self, buf) -> int:
        n = os.preadv(self.fd, [buf], self.pos)
        self.pos += n
        return n

    def read(self, size: int = -1) -> bytes:
        if size < 0:
            size = max(0, os.fstat(self.fd).st_size - self.pos)
        data = os.pread(self.fd, size, self.pos)
        self.pos += len(data)
        return data

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        n = len(view)
        if self.error is None:
            try:
                done = 0
                while done < n:
                    done += os.pwrite(self.fd, view[done:], self.pos + done)
            except OSError as e:
                self.error = e
        self.pos += n
        return n

    def truncate(self, size: int | None = None) -> int:
        size = self.pos if size is None else size
        if self.error is None:
            try:
                os.ftruncate(self.fd, size)
            except OSError as e:
                self.error = e
        return size

    def flush(self) -> None:
        pass

    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def fsync(self) -> None:
        """Push the file to the device (a full disk can surface only here, on some file systems)."""
        if self.error is None:
            try:
                os.fsync(self.fd)
            except OSError as e:
                self.error = e

    def check(self, what: str) -> None:
        """Raise one GloProError line if a write has failed."""
        if self.error is not None:
            raise GloProError(f"cannot write {what}: {self.error.strerror or self.error}", self.path)
