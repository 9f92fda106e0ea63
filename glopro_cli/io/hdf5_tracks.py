"""The tracks file (HDF5, schema ``glopro-tracks`` version 1; documented in the README).

    /                      attrs: format, format_version, glopro_version, created_utc,
                           intrinsics (JSON), fps, video_width, video_height, video,
                           body_model, body_model_sha256, weights, weights_sha256, config (JSON),
                           inputs (JSON: fingerprints of the input files, io.fingerprints),
                           complete (bool), frames_done, dropped_nonfinite
    /frames/timestamp      (F,)      seconds
    /frames/T_WC           (F,4,4)   camera pose in the world, NaN where no pose
    /frames/pose_valid     (F,)      bool
    /tracks/<id>/frame_index (T,) int, timestamp (T,), observed (T,) bool (False: motion only),
                 bbox (T,4) px, keypoints2d (T,33,3) x, y px and visibility (0 when unobserved)
    /tracks/<id>/camera/   betas (T,10), body_pose (T,23,4) xyzw, global_orient (T,4) xyzw = q_CH,
                           transl (T,3) = SMPL's transl (r_CH − J_0(β)), root (T,3) = r_CH,
                           and the diagonal variances betas_var (T,10), body_pose_var (T,23,3)
                           rad², global_orient_var (T,3) rad², transl_var (T,3) m² (= root's)
    /tracks/<id>/world/    transl (T,3) (SMPL's, world), root (T,3), global_orient (T,4) = q_WH,
                           transl_cov (T,3,3), global_orient_cov (T,3,3) rad² (left perturbation
                           in W), joints (T,45,3), joints_cov (T,45,3,3); all float64 (a UTM-like
                           origin needs more than float32's 7 digits). attrs world_origin (3,):
                           the tracker worked relative to it; world/* and T_WC already include it.

The file is written under ``<name>.partial`` and renamed when complete; every flush leaves a
readable file, and ``/_resume`` holds what a resumed run needs to continue identically.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
from datetime import UTC, datetime
from pathlib import Path

import h5py
import numpy as np
import torch

from .. import __version__
from ..errors import GloProError
from .guarded_file import WriteGuardedFile

FORMAT = "glopro-tracks"
FORMAT_VERSION = 1

TRACK_FIELDS = {
    "frame_index": ((), np.int64),
    "timestamp": ((), np.float64),
    "observed": ((), np.bool_),
    "bbox": ((4,), np.float32),
    "keypoints2d": ((33, 3), np.float32),
    "camera/betas": ((10,), np.float32),
    "camera/betas_var": ((10,), np.float32),
    "camera/body_pose": ((23, 4), np.float32),
    "camera/body_pose_var": ((23, 3), np.float32),
    "camera/global_orient": ((4,), np.float32),
    "camera/global_orient_var": ((3,), np.float32),
    "camera/transl": ((3,), np.float32),
    "camera/transl_var": ((3,), np.float32),
    "camera/root": ((3,), np.float32),
    "camera/root_cov": ((3, 3), np.float32),  # the root position's full covariance (world root filter)
    "world/transl": ((3,), np.float64),
    "world/root": ((3,), np.float64),
    "world/transl_cov": ((3, 3), np.float64),
    "world/global_orient": ((4,), np.float64),
    "world/global_orient_cov": ((3, 3), np.float64),
    "world/joints": ((45, 3), np.float64),
    "world/joints_cov": ((45, 3, 3), np.float64),
}


def partial_path(path: Path) -> Path:
    return path.with_name(path.name + ".partial")


class TracksWriter:
    """Appends frames and track rows; ``checkpoint`` flushes; ``finish`` renames into place."""

    def __init__(self, path: str | Path, meta: dict, resume: bool = False):
        self.path = Path(path)
        self.tmp = partial_path(self.path)
        if not self.path.parent.is_dir():
            raise GloProError("output folder does not exist", self.path.parent)
        self.raw = None
        try:
            if resume:
                if not self.tmp.is_file():
                    raise GloProError(f"nothing to resume: {self.tmp.name} does not exist", self.path)
                # h5py writes through a WriteGuardedFile: a full disk is one error, not a crash
                self.raw = WriteGuardedFile(self.tmp, "r+")
                self.f = h5py.File(self.raw, "r+")
                if self.f.attrs.get("format") != FORMAT:
                    raise GloProError("the partial file is not a glopro tracks file", self.tmp)
            else:
                self.raw = WriteGuardedFile(self.tmp, "w")
                self.f = h5py.File(self.raw, "w")
                with self._writing():
                    self._create(meta)
        except OSError as e:
            if self.raw is not None:
                self.raw.close()
            raise GloProError(f"cannot write output ({e.strerror or e})", self.tmp) from None

    @contextlib.contextmanager
    def _writing(self):
        """Around every write: a failed write (full disk, quota, file size limit) removes the
        partial file (its contents are incomplete) and becomes one GloProError."""
        try:
            yield
        except Exception:
            if self.raw is None or self.raw.error is None:
                raise
        if self.raw is not None and self.raw.error is not None:
            err = self.raw.error
            self.close()
            self.tmp.unlink(missing_ok=True)
            raise GloProError(
                f"cannot write the output: {err.strerror or err}; the incomplete "
                f"{self.tmp.name} was removed and {self.path.name} not written",
                self.tmp.parent,
            )

    def _create(self, meta: dict) -> None:
        a = self.f.attrs
        a["format"] = FORMAT
        a["format_version"] = FORMAT_VERSION
        a["glopro_version"] = __version__
        a["created_utc"] = datetime.now(UTC).isoformat(timespec="seconds")
        a["complete"] = False
        a["frames_done"] = 0
        for k, v in meta.items():
            a[k] = json.dumps(v) if isinstance(v, (dict, list)) else v
        fr = self.f.create_group("frames")
        fr.create_dataset("timestamp", (0,), np.float64, maxshape=(None,), chunks=(1024,))
        fr.create_dataset("T_WC", (0, 4, 4), np.float64, maxshape=(None, 4, 4), chunks=(256, 4, 4))
        fr.create_dataset("pose_valid", (0,), np.bool_, maxshape=(None,), chunks=(1024,))
        self.f.create_group("tracks")

    @property
    def frames_done(self) -> int:
        return int(self.f.attrs["frames_done"])

    def resume_state(self) -> dict | None:
        if "_resume" not in self.f:
            return None
        return torch.load(io.BytesIO(self.f["_resume"][()].tobytes()), weights_only=True)

    def add_frames(self, timestamps: np.ndarray, T_WC: np.ndarray, valid: np.ndarray) -> None:
        with self._writing():
            self._add_frames(timestamps, T_WC, valid)

    def _add_frames(self, timestamps: np.ndarray, T_WC: np.ndarray, valid: np.ndarray) -> None:
        fr = self.f["frames"]
        n = fr["timestamp"].shape[0]
        m = len(timestamps)
        for name, data in (("timestamp", timestamps), ("T_WC", T_WC), ("pose_valid", valid)):
            ds = fr[name]
            ds.resize(n + m, axis=0)
            ds[n:] = data

    def add_rows(self, track_id: int, rows: dict[str, np.ndarray]) -> None:
        """Append rows (each field (R, ...)) to track ``track_id``."""
        with self._writing():
            self._add_rows(track_id, rows)

    def _add_rows(self, track_id: int, rows: dict[str, np.ndarray]) -> None:
        name = str(track_id)
        tracks = self.f["tracks"]
        if name not in tracks:
            g = tracks.create_group(name)
            for field, (shape, dtype) in TRACK_FIELDS.items():
                g.create_dataset(field, (0, *shape), dtype, maxshape=(None, *shape), chunks=(64, *shape))
        g = tracks[name]
        R = len(rows["frame_index"])
        for field in TRACK_FIELDS:
            ds = g[field]
            n = ds.shape[0]
            ds.resize(n + R, axis=0)
            ds[n:] = rows[field]

    def checkpoint(self, frames_done: int, state: dict, dropped_nonfinite: int = 0) -> None:
        """Flush so the partial file is readable, with the state a resumed run continues from."""
        buf = io.BytesIO()
        torch.save(state, buf)
        with self._writing():
            if "_resume" in self.f:
                del self.f["_resume"]
            self.f.create_dataset("_resume", data=np.frombuffer(buf.getvalue(), np.uint8))
            self.f.attrs["frames_done"] = frames_done
            self.f.attrs["dropped_nonfinite"] = dropped_nonfinite
            self.f.flush()

    def truncate_after(self, frames_done: int) -> None:
        """Drop frames and rows written beyond ``frames_done`` (a run killed between flushes)."""
        fr = self.f["frames"]
        for name in ("timestamp", "T_WC", "pose_valid"):
            fr[name].resize(min(fr[name].shape[0], frames_done), axis=0)
        for name in list(self.f["tracks"]):
            g = self.f["tracks"][name]
            keep = int((g["frame_index"][()] < frames_done).sum())
            for field in TRACK_FIELDS:
                g[field].resize(keep, axis=0)
            if keep == 0:
                del self.f["tracks"][name]

    def finish(self, frames_done: int, dropped_nonfinite: int = 0) -> None:
        with self._writing():
            if "_resume" in self.f:
                del self.f["_resume"]
            self.f.attrs["frames_done"] = frames_done
            self.f.attrs["dropped_nonfinite"] = dropped_nonfinite
            self.f.attrs["complete"] = True
            self.f.close()
            self.raw.fsync()  # the data is on the device before the name says "complete"
        self.raw.close()
        try:
            os.replace(self.tmp, self.path)
        except OSError as e:
            raise GloProError(f"cannot move the finished output into place: {e.strerror}", self.path) from None

    def close(self) -> None:
        try:
            self.f.close()
        except Exception:
            pass
        if self.raw is not None:
            self.raw.close()


def _need(f, name: str, path: Path):
    """The group or dataset ``name``, or a one-line error naming what is missing."""
    if name not in f:
        raise GloProError(f"the {FORMAT} file lacks /{name}", path)
    return f[name]


def read_tracks(path: str | Path, allow_partial: bool = False) -> dict:
    """The whole file as nested dicts of numpy arrays plus ``attrs``; validates the format, its
    version, completeness (``allow_partial`` accepts ``complete = False``) and the schema."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT:
                raise GloProError(f"not a {FORMAT} file", path)
            version = f.attrs.get("format_version")
            if version != FORMAT_VERSION:
                raise GloProError(f"format_version {version}: this glopro reads version {FORMAT_VERSION}", path)
            if not allow_partial and not bool(f.attrs.get("complete", False)):
                raise GloProError(
                    "incomplete tracks file (complete = False, an interrupted run): finish it with glopro track --resume", path
                )
            out = {"attrs": {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}}
            out["frames"] = {k: _need(f, f"frames/{k}", path)[()] for k in ("timestamp", "T_WC", "pose_valid")}
            tracks = {}
            for tid in _need(f, "tracks", path):
                if not tid.isdigit():
                    raise GloProError(f"/tracks/{tid}: track names are integers", path)
                tracks[int(tid)] = {field: _need(f, f"tracks/{tid}/{field}", path)[()] for field in TRACK_FIELDS}
            out["tracks"] = dict(sorted(tracks.items()))
            return out
    except OSError as e:
        raise GloProError(f"not a readable HDF5 file ({e})", path) from None


def is_complete_tracks(path: str | Path) -> bool:
    """Whether ``path`` holds a finished glopro tracks file (format, version and complete = True)."""
    try:
        with h5py.File(path, "r") as f:
            a = f.attrs
            return a.get("format") == FORMAT and a.get("format_version") == FORMAT_VERSION and bool(a.get("complete", False))
    except (OSError, ValueError):
        return False
