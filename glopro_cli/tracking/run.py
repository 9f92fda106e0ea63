"""`glopro track`: video + intrinsics + camera trajectory -> tracks file (HDF5).

io → detect → models → tracking → io: frames are decoded in a background thread, detected,
tracked causally, converted to camera- and world-frame outputs and appended to the HDF5 file,
which is flushed (with the tracker's state) every ``flush_every`` frames, so that an
interrupted run leaves a valid partial file that ``--resume`` continues identically.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..body.model import BodyModel, default_model_path, load_body_model, sha256_of
from ..detect.sources import strongest
from ..errors import GloProError, GloProInterrupted
from ..io import video as video_io
from ..io.fingerprints import fingerprints
from ..io.hdf5_tracks import TracksWriter, partial_path
from ..io.intrinsics import intrinsics_to_dict, read_intrinsics
from ..io.outputs import claim_output
from ..io.tracks_codec import TrackRows, encode
from ..io.tum import Trajectory, read_tum, timestamp_unit
from ..models.checkpoint import load_checkpoint
from ..models.filter import FilterConfig
from ..models.gaussian import BodyGaussian
from ..options import DEFAULT_GROUND, check_device
from ..paths import weights_file
from .resume import check_resumable
from .tracker import TRACK_THREADS, FrameResult, Tracker, TrackerConfig


@dataclass
class TrackOptions:
    image_model: str = "lift"  # lift | hmr
    weights: str | None = None  # default: weights/glopro_<image_model>.pt
    body_model: str | None = None
    device: str = "cpu"
    fps: float | None = None  # fixed rate: frame k at start + k / fps; default: the container's presentation times
    start_time: float | None = None  # timestamp of frame 0; default: the trajectory's first
    time_offset: float = 0.0
    pose_tolerance: float = 0.05  # s beyond the trajectory's ends
    static_camera: bool = False
    detections: str | None = None
    tiles: str = "auto"
    max_people: int = 8
    flush_every: int = 100
    max_age: int | None = None  # default: the filter's (models.filter.FilterConfig)
    min_hits: int = 3
    ground: str = DEFAULT_GROUND  # auto | off | up:AXIS | a,b,c,d (options.parse_ground)
    foot_lock: bool = True  # standing feet held still in W on the emitted means (body.footlock)
    smooth_orientation: bool = True  # the emitted means' root orientation filtered in W (body.smoothing)
    resume: bool = False
    overwrite: bool = True  # replace an existing output (atomically, when the run succeeds)
    threads: int = TRACK_THREADS  # torch intra-op threads (see tracking.tracker)


def _tracker_config(cfg: TrackerConfig) -> dict:
    """The tracker's config as JSON-ready values (a given ground plane as its a, b, c, d)."""
    from ..models.ground import KnownUp, Plane

    d = dataclasses.asdict(dataclasses.replace(cfg, ground="off"))
    g = cfg.ground
    d["ground"] = [*g.normal.tolist(), -g.offset] if isinstance(g, Plane) else g.text if isinstance(g, KnownUp) else g
    return d


def check_numbers(opts: TrackOptions) -> None:
    """Refuse the numeric options that would silently give wrong clocks (inf freezes the
    camera, NaN stores NaN timestamps, 0 used to mean "the container's")."""
    import math

    if opts.fps is not None and not (math.isfinite(opts.fps) and opts.fps > 0):
        raise GloProError(f"--fps must be a positive, finite number of frames per second, got {opts.fps}")
    for flag, v in (("--start-time", opts.start_time), ("--time-offset", opts.time_offset)):
        if v is not None and not math.isfinite(v):
            raise GloProError(f"{flag} must be a finite number of seconds, got {v}")
    if not (math.isfinite(opts.pose_tolerance) and opts.pose_tolerance >= 0):
        raise GloProError(f"--pose-tolerance must be a finite number of seconds >= 0, got {opts.pose_tolerance}")


def video_clock(info: video_io.VideoInfo, fps: float, fixed_rate: bool) -> np.ndarray:
    """(F,) each frame's time since frame 0 in s: the container's presentation times relative to
    the first decoded frame's, or k / fps when ``fixed_rate`` (--fps) or the container has no
    timestamps. F covers the container's stated count too (a cut file states more than it holds);
    frames past the last timestamp continue at ``fps``."""
    n = max(info.frame_count, len(info.times), 1)
    if fixed_rate or info.first_time is None or not len(info.times):
        return np.arange(n) / fps
    rel = info.times - info.first_time
    rel = rel[rel > -1e-9]  # packets before the first frame the decoder gives (none, usually)
    if not len(rel):
        return np.arange(n) / fps
    extra = np.arange(1, n - len(rel) + 1) / fps
    return np.concatenate([rel, rel[-1] + extra])


def read_trajectory(opts: TrackOptions, poses: Path | None, duration: float, log=lambda m: None) -> Trajectory | None:
    """The camera trajectory in seconds (None: a static camera). Timestamps in nanoseconds or
    microseconds are converted (``log`` warns), judged against the video's ``duration`` s."""
    if poses is None:
        if not opts.static_camera:
            raise GloProError("no camera trajectory: pass --poses traj.txt, or --static-camera for a fixed camera")
        return None
    traj = read_tum(poses)
    unit, to_seconds = timestamp_unit(traj, duration, poses)
    if to_seconds != 1.0:
        log(
            f"warning: {poses}: the timestamps are in {unit}, not seconds (pose steps of "
            f"{np.median(np.diff(traj.timestamps)):.4g}): converted to seconds"
        )
        traj = Trajectory(traj.timestamps * to_seconds, traj.T_WC)
    return traj


def clock_start(opts: TrackOptions, traj: Trajectory | None) -> float:
    """The timestamp of frame 0 in the trajectory's clock: --start-time (default: the first
    pose's, or 0 for a static camera) plus --time-offset."""
    if opts.start_time is not None:
        t0 = opts.start_time
    else:
        t0 = 0.0 if traj is None else float(traj.timestamps[0])
    return t0 + opts.time_offset


def frame_poses(opts: TrackOptions, traj: Trajectory | None, ts: np.ndarray):
    """T_WC (F,4,4) with NaN where unknown and validity (F,) at the frame timestamps ``ts`` (F,)."""
    if traj is None:
        return np.broadcast_to(np.eye(4), (len(ts), 4, 4)).copy(), np.ones(len(ts), bool)
    return traj.at(ts, opts.pose_tolerance)


def world_origin(T_WC: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(3,) the first valid camera position: the tracker's networks see poses relative to it
    (``Tracker(origin=...)``), so a UTM-like or 1e9 m trajectory keeps millimetre precision."""
    ok = np.nonzero(valid)[0]
    return T_WC[ok[0], :3, 3].astype(np.float64).copy() if len(ok) else np.zeros(3)


def track_rows(results: list[FrameResult]) -> TrackRows:
    """The tracker's results of one track as rows for the tracks-file codec."""
    g = BodyGaussian.cat([r.posterior for r in results])
    return TrackRows(
        frame_index=np.array([r.frame for r in results], np.int64),
        observed=np.array([r.observed for r in results]),
        bbox=np.stack([r.bbox for r in results]),
        keypoints2d=np.stack([r.keypoints2d for r in results]),
        state=g.mean,
        var=g.var,
        T_WC=np.stack([r.T_WC for r in results]),
        root_cov=torch.stack([torch.as_tensor(r.root_cov) for r in results])
        if all(r.root_cov is not None for r in results)
        else None,
    )


class _Interrupt:
    """SIGINT/SIGTERM set a flag; the frame loop stops at a frame boundary."""

    def __init__(self):
        self.hit = None
        self._old = {}

    def __enter__(self):
        import threading

        if threading.current_thread() is not threading.main_thread():
            return self  # a Dask worker's task thread: signals are the worker's (tracking.cluster)
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum, frame):
        self.hit = signal.Signals(signum).name

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)


def _detection_source(opts: TrackOptions, info=None):
    if opts.detections:
        from ..detect.sources import DetectionsJsonSource

        src = DetectionsJsonSource(opts.detections)
        if info is not None:
            src.check_video(info.width, info.height, info.frame_count)
        return src
    from ..detect.sources import BlazePoseSource

    return BlazePoseSource(tiles=opts.tiles, max_people=opts.max_people)


def run_track(
    video: Path,
    out: Path,
    intrinsics: Path,
    poses: Path | None,
    opts: TrackOptions,
    progress: Callable[[int, int], None] | None = None,
    log: Callable[[str], None] = lambda m: None,
) -> dict:
    """Track every person in ``video``; write ``out`` (HDF5). Returns the run's summary.
    The output is checked against the inputs and locked first (``io.outputs.claim_output``)."""
    with claim_output(Path(out), _input_files(video, intrinsics, poses, opts).values(), overwrite=opts.overwrite):
        return _run_track(Path(video), Path(out), Path(intrinsics), poses, opts, progress, log)


def _input_files(video, intrinsics, poses, opts: TrackOptions) -> dict[str, Path | None]:
    """Every file a run reads, by role (None: not used), for the output guard and --resume."""
    return {
        "video": Path(video),
        "poses": None if poses is None else Path(poses),
        "intrinsics": Path(intrinsics),
        "detections": Path(opts.detections) if opts.detections else None,
        "weights": Path(opts.weights) if opts.weights else weights_file(opts.image_model),
        "body_model": Path(opts.body_model) if opts.body_model else default_model_path(),
    }


def _test_interrupt() -> tuple[int, int] | None:
    """GLOPRO_TEST_INTERRUPT_AT=FRAME:SIGNAME (tests only): the run sends itself that signal
    after frame FRAME, through os.kill, as a user's Ctrl-C or a scheduler's SIGTERM would."""
    spec = os.environ.get("GLOPRO_TEST_INTERRUPT_AT")
    if not spec:
        return None
    frame, name = spec.split(":")
    return int(frame), int(getattr(signal, name))


@dataclass
class _Run:
    """Everything one run works with, once its inputs are read and checked."""

    video: Path
    out: Path
    traj: Trajectory | None  # the camera trajectory in s (None: static camera)
    fps: float
    n_expected: int  # the container's frame count (0: unknown)
    fixed_rate: bool  # --fps: frame k is at t_base + k / fps, whatever the container says
    t_base: float  # the timestamp of frame 0 (--start-time or the first pose, plus --time-offset)
    first_time: float | None  # the container's presentation time of frame 0 (None: it has none)
    ts: np.ndarray  # (F,) frame timestamps in the trajectory's clock
    T_WC: np.ndarray  # (F,4,4) camera poses, NaN where none
    pose_valid: np.ndarray  # (F,)
    source: object  # the box source
    body: BodyModel
    tracker: Tracker
    meta: dict  # the tracks file's attributes


def _open_run(video: Path, out: Path, intrinsics: Path, poses: Path | None, opts: TrackOptions, log) -> _Run:
    """Read and check every input (the clock, the trajectory, the detections, the device, the
    weights) before any work, and build the tracker and the file's attributes."""
    check_numbers(opts)
    info = video_io.probe(video)
    fps = opts.fps if opts.fps is not None else info.fps
    if not fps or not np.isfinite(fps) or fps <= 0:
        raise GloProError("the video does not state its frame rate; pass --fps", video)
    K = read_intrinsics(intrinsics, (info.width, info.height))
    n_expected = info.frame_count if info.frame_count > 0 else 0
    fixed_rate = opts.fps is not None
    rel = video_clock(info, fps, fixed_rate)  # refined by each decoded frame's own time (_sync_clock)
    duration = float(rel[-1] - rel[0]) + (float(np.median(np.diff(rel))) if len(rel) > 1 else 1.0 / fps)
    traj = read_trajectory(opts, poses, duration, log)
    t_base = clock_start(opts, traj)
    ts = t_base + rel
    T_WC, pose_valid = frame_poses(opts, traj, ts)
    origin = world_origin(T_WC, pose_valid)
    if poses is not None and not pose_valid.all():
        log(
            f"warning: {int((~pose_valid).sum())} of {len(pose_valid)} frames lie outside the trajectory "
            f"(beyond {opts.pose_tolerance} s): they are tracked in the camera frame and flagged"
        )
    source = _detection_source(opts, info)
    check_device(opts.device)
    body = load_body_model(opts.body_model)
    weights = Path(opts.weights) if opts.weights else weights_file(opts.image_model)
    model, _ = load_checkpoint(weights, map_location=opts.device)
    if model.cfg.image.kind != opts.image_model:
        raise GloProError(f"these weights hold a '{model.cfg.image.kind}' image model, not '{opts.image_model}'", weights)
    life = FilterConfig() if opts.max_age is None else FilterConfig(max_age=opts.max_age)
    from ..body.footlock import FootLockConfig
    from ..body.smoothing import OrientationSmoothingConfig
    from ..options import parse_ground

    cfg = TrackerConfig(
        filter=life,
        min_hits=opts.min_hits,
        ground=parse_ground(opts.ground),
        foot_lock=FootLockConfig(enabled=opts.foot_lock),
        orientation=OrientationSmoothingConfig(enabled=opts.smooth_orientation),
    )
    tracker = Tracker(model, body, K, cfg, origin=origin)
    meta = {
        "intrinsics": intrinsics_to_dict(K),
        "fps": fps,
        "video": str(video),
        "video_width": info.width,
        "video_height": info.height,
        "body_model": body.name,
        "body_model_sha256": body.sha256,
        "weights": weights.name,
        "weights_sha256": sha256_of(weights),
        # the --ground the emitted variances' map was fitted with (its mode's, else auto's)
        "calibration_ground": model.calibration_ground(tracker.cfg.ground),
        "world_origin": origin.tolist(),
        "config": {"track": dataclasses.asdict(opts), "model": model.cfg.to_dict(), "tracker": _tracker_config(tracker.cfg)},
        "inputs": fingerprints(_input_files(video, intrinsics, poses, opts)),
    }
    return _Run(
        video, out, traj, fps, n_expected, fixed_rate, t_base, info.first_time, ts, T_WC, pose_valid, source, body, tracker, meta
    )


def _open_writer(run: _Run, opts: TrackOptions, log) -> tuple[TracksWriter, int]:
    """The partial file: a new one, or the one to resume (checked, truncated to its last flush,
    the tracker restored). Returns the writer and the first frame to process."""
    if not opts.resume and partial_path(run.out).exists():
        partial_path(run.out).unlink()
    writer = TracksWriter(run.out, run.meta, resume=opts.resume)
    if not opts.resume:
        return writer, 0
    check_resumable(writer.f.attrs, run.meta["inputs"], run.meta["config"], writer.tmp)
    start = writer.frames_done
    writer.truncate_after(start)
    state = writer.resume_state()
    if state is not None:
        run.tracker.load_state_dict(state)
    log(f"resuming at frame {start}")
    return writer, start


def _run_track(
    video: Path,
    out: Path,
    intrinsics: Path,
    poses: Path | None,
    opts: TrackOptions,
    progress: Callable[[int, int], None] | None,
    log: Callable[[str], None],
) -> dict:
    torch.set_num_threads(max(1, opts.threads))
    run = _open_run(video, out, intrinsics, poses, opts, log)
    writer, start = _open_writer(run, opts, log)
    stats = {"observed": 0, "predicted": 0}
    t_start = time.perf_counter()
    done = False
    try:
        n_frames = _frame_loop(run, writer, start, opts, stats, progress, log)
        writer.finish(n_frames, run.tracker.dropped_nonfinite)
        done = True
    finally:
        if not done:
            writer.close()
    elapsed = time.perf_counter() - t_start
    return {
        "output": str(out),
        "frames": n_frames,
        "tracks": int(run.tracker.next_id),
        "observed": stats["observed"],
        "predicted": stats["predicted"],
        "dropped_nonfinite": run.tracker.dropped_nonfinite,
        "fps": round((n_frames - start) / max(elapsed, 1e-9), 2),
        "pose_valid_frames": int(run.pose_valid[:n_frames].sum()),
    }


def _frame_loop(run: _Run, writer: TracksWriter, start: int, opts: TrackOptions, stats: dict, progress, log) -> int:
    """Decode, detect, track and write frames ``start``... to the end of the video, flushing
    every ``flush_every`` frames; returns the number of frames. SIGINT/SIGTERM stop it at a
    frame boundary with GloProInterrupted, the partial file kept at its last flush."""
    pending: dict[int, list[FrameResult]] = {}
    frames_buf: list[int] = []
    test_interrupt = _test_interrupt()
    tracker = run.tracker

    def flush(upto: int) -> None:
        for tid, rows in sorted(pending.items()):
            writer.add_rows(tid, encode(run.body, track_rows(rows), run.ts))
        pending.clear()
        if frames_buf:
            idx = np.array(frames_buf)
            writer.add_frames(run.ts[idx], np.where(run.pose_valid[idx, None, None], run.T_WC[idx], np.nan), run.pose_valid[idx])
            frames_buf.clear()
        writer.checkpoint(upto, tracker.state_dict(), tracker.dropped_nonfinite)

    k = start - 1
    with _Interrupt() as intr, torch.inference_mode():
        for k, t, image in video_io.frames(run.video, start=start):
            if k >= len(run.ts):  # the container under-reported its length: extend the clock
                _extend_clock(run, opts, k + 1)
            _sync_clock(run, opts, k, t)
            if k % opts.flush_every == 0 and hasattr(run.source, "reset"):
                run.source.reset()  # the same detector state at every flush, so resumed runs match
            dets = strongest(run.source(k, image), opts.max_people)
            for tid, row in tracker.step(k, dets, run.T_WC[k] if run.pose_valid[k] else None, image):
                pending.setdefault(tid, []).append(row)
                stats["observed" if row.observed else "predicted"] += 1
            frames_buf.append(k)
            if progress:
                progress(k + 1, len(run.ts))
            if (k + 1) % opts.flush_every == 0:
                flush(k + 1)
            if test_interrupt is not None and k == test_interrupt[0]:
                os.kill(os.getpid(), test_interrupt[1])
                while not intr.hit:  # the handler runs at the next bytecode boundary
                    time.sleep(0.001)
            if intr.hit:
                # The partial keeps the last flush boundary, not frame k + 1: the detector's ROI
                # tracking state is reset at boundaries only, so a run resumed from k + 1 would
                # see other boxes than the uninterrupted one (at most flush_every - 1 frames are
                # redone).
                saved = writer.frames_done
                writer.close()
                kept = f"frames 0-{saved - 1} are saved in" if saved else "no frame is saved yet in"
                raise GloProInterrupted(
                    f"interrupted ({intr.hit}) after frame {k}; {kept} {partial_path(run.out).name}: continue with --resume",
                    run.out,
                )
        n_frames = k + 1
        if run.n_expected and n_frames < run.n_expected - 1:
            log(
                f"warning: the video ended at frame {n_frames} of {run.n_expected} (decoding failed): the output covers the decoded frames"
            )
        tracker.flush_pending()
        flush(n_frames)
    return n_frames


def _extend_clock(run: _Run, opts: TrackOptions, n: int) -> None:
    """More frames than the container stated: timestamps (at --fps or the container's rate)
    and poses for frames up to ``n``."""
    extra = run.ts[-1] + np.arange(1, n - len(run.ts) + 1) / run.fps
    T, valid = frame_poses(opts, run.traj, extra)
    run.ts = np.concatenate([run.ts, extra])
    run.T_WC = np.concatenate([run.T_WC, T])
    run.pose_valid = np.concatenate([run.pose_valid, valid])


def _sync_clock(run: _Run, opts: TrackOptions, k: int, t: float | None) -> None:
    """Frame ``k`` as decoded is at its own presentation time ``t`` (s): where it differs from
    the clock read from the packets up front (a frame the decoder dropped), it wins, and the
    frame's camera pose follows it. With --fps the fixed-rate clock stands."""
    if run.fixed_rate or t is None or run.first_time is None:
        return
    ts = run.t_base + (t - run.first_time)
    if abs(ts - run.ts[k]) <= 1e-9:
        return
    run.ts[k] = ts
    T, valid = frame_poses(opts, run.traj, np.array([ts]))
    run.T_WC[k], run.pose_valid[k] = T[0], valid[0]


MANIFEST_COLUMNS = ("video", "poses", "intrinsics", "output")
STATIC = "static"  # the poses cell that asks for a fixed camera (T_WC = I)


def read_manifest(path: Path, static_camera: bool = False) -> list[dict]:
    """A CSV of jobs with exactly the columns ``video, poses, intrinsics, output``; relative
    paths are relative to the manifest's folder. ``poses`` is a TUM file, or ``static`` for a
    fixed camera (an empty cell means static only with ``static_camera``, i.e. --static-camera).

    The header is checked up front (GloProError); each row becomes a job, or a dict with
    ``line`` and ``error`` when the row itself is bad, so that one bad row stops no other."""
    import csv
    import difflib

    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:  # utf-8-sig: a BOM is not a column name
            reader = csv.DictReader(fh)
            rows = []
            for r in reader:
                rows.append((reader.line_num, r))
            header = reader.fieldnames or []
    except OSError as e:
        raise GloProError(f"cannot read manifest: {e.strerror}", path) from None
    except (UnicodeDecodeError, csv.Error) as e:
        raise GloProError(f"not a CSV text file ({type(e).__name__})", path) from None
    names = [h.strip() for h in header]
    for h in names:
        if h not in MANIFEST_COLUMNS:
            close = difflib.get_close_matches(h, MANIFEST_COLUMNS, n=1)
            hint = f"did you mean '{close[0]}'? " if close else ""
            raise GloProError(f"unknown column {h!r}: {hint}(expected {', '.join(MANIFEST_COLUMNS)})", path, "line 1")
    missing = [c for c in MANIFEST_COLUMNS if c not in names]
    if missing or len(set(names)) != len(names):
        what = f"lacks the columns {', '.join(missing)}" if missing else "repeats a column"
        raise GloProError(f"the header {what} (expected {', '.join(MANIFEST_COLUMNS)})", path, "line 1")
    if not rows:
        raise GloProError("the manifest has no rows", path)
    base = path.parent
    res = lambda p: Path(p) if Path(p).is_absolute() else base / p  # noqa: E731
    out = []
    for line, raw in rows:
        r = {k.strip(): (v.strip() if isinstance(v, str) else v) for k, v in raw.items() if k is not None}
        if None in raw:
            out.append({"line": line, "error": f"{len(header) + len(raw[None])} cells, but the header has {len(header)} columns"})
            continue
        if any(r[c] is None for c in MANIFEST_COLUMNS):
            out.append({"line": line, "error": f"fewer cells than the header's {len(header)} columns"})
            continue
        empty = [c for c in ("video", "intrinsics", "output") if not r[c]]
        if empty:
            out.append({"line": line, "error": f"empty {', '.join(empty)}"})
            continue
        if r["poses"].lower() == STATIC or (not r["poses"] and static_camera):
            poses = None
        elif not r["poses"]:
            out.append({"line": line, "error": f"empty poses: give a TUM trajectory, or '{STATIC}' for a fixed camera"})
            continue
        else:
            poses = res(r["poses"])
        out.append(
            {
                "video": res(r["video"]),
                "poses": poses,
                "intrinsics": res(r["intrinsics"]),
                "output": Path(r["output"]),
                "line": line,
            }
        )
    return out


def parse_shard(value: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in value.split("/"))
    except ValueError:
        raise GloProError(f"--shard expects i/n such as 0/4, got {value!r}") from None
    if n < 1 or not 0 <= i < n:
        raise GloProError(f"--shard {value}: need 0 <= i < n")
    return i, n


def plan_manifest(manifest: Path, out_dir: Path, shard: str, opts: TrackOptions) -> list[dict]:
    """The manifest's jobs of shard i/n (row index mod n == i), each with its output resolved
    against ``out_dir``; a bad row stays a ``{"line", "error"}`` job. Two rows writing one
    output are refused (GloProError) before any work, over all shards: every shard must agree
    on who writes what."""
    i, n = parse_shard(shard)
    manifest = Path(manifest)
    rows = read_manifest(manifest, static_camera=opts.static_camera)
    seen: dict[Path, int] = {}
    for j in rows:
        if "error" in j:
            continue
        j["output"] = j["output"] if j["output"].is_absolute() else out_dir / j["output"]
        key = j["output"].resolve()
        if key in seen:
            raise GloProError(
                f"lines {seen[key]} and {j['line']} both write {j['output']}: each row needs its own output", manifest
            )
        seen[key] = j["line"]
    jobs = [j for k, j in enumerate(rows) if k % n == i]
    out_dir.mkdir(parents=True, exist_ok=True)
    return jobs


def run_job(j: dict, opts: TrackOptions, log=lambda m: None) -> dict:
    """One manifest job: skipped when its output already holds a complete tracks file, resumed
    when its partial exists, run otherwise. Returns the run's summary with ``line``, or
    ``{"line", "error"}`` for a bad row or a run that failed with a GloProError (an interrupt
    propagates). Runs as it is on a Dask worker (tracking.cluster)."""
    from ..io.hdf5_tracks import is_complete_tracks

    if "error" in j:
        return {"line": j["line"], "error": j["error"]}
    out = j["output"]
    if is_complete_tracks(out):
        log(f"skip {out} (done)")
        return {"output": str(out), "skipped": True, "line": j["line"]}
    if out.exists() and not getattr(opts, "overwrite", False):
        msg = f"{out} exists and is not a complete glopro tracks file (not replaced: remove it or choose another output)"
        return {"line": j["line"], "error": msg}
    o = dataclasses.replace(opts, static_camera=j["poses"] is None, resume=partial_path(out).is_file())
    log(f"line {j['line']}: {j['video']} -> {out}")
    try:
        return {**run_track(j["video"], out, j["intrinsics"], j["poses"], o, log=log), "line": j["line"]}
    except GloProInterrupted:
        raise
    except GloProError as e:
        return {"line": j["line"], "error": str(e)}


def run_manifest(
    manifest: Path,
    out_dir: Path,
    shard: str,
    opts: TrackOptions,
    log=lambda m: None,
    scheduler: str | None = None,
    workers: int | None = None,
) -> list[dict]:
    """Run the manifest's jobs of shard i/n (``plan_manifest``, ``run_job``): one after the
    other here, or on a Dask cluster (``scheduler`` address, or a local one of ``workers``
    processes: tracking.cluster). Shards need no coordinator, so SLURM arrays or GNU parallel
    split the work too.

    A failed job is logged with its line number and the others go on; its result is
    ``{"line", "error"}``, and the caller exits non-zero when any failed."""
    manifest = Path(manifest)
    jobs = plan_manifest(manifest, Path(out_dir), shard, opts)

    def report(r: dict) -> dict:
        if "error" in r:
            log(f"error: {manifest}:line {r['line']}: {r['error']}")
        return r

    if scheduler is not None or workers is not None:
        from .cluster import run_on_dask

        return run_on_dask(jobs, opts, report, scheduler=scheduler, workers=workers, log=log)
    return [report(run_job(j, opts, log)) for j in jobs]
