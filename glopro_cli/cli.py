"""The `glopro` command line: parse options, call one function, map GloProError to exit code 2.

stdout carries only machine-readable results; logs and progress go to stderr.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer
from rich.console import Console

from . import __version__
from .errors import GloProError
from .options import DEFAULT_GROUND, Boxes, Camera, Dataset, EvalVariant, Frame, ImageModel, Prepare, Stage

err = Console(stderr=True, markup=False, soft_wrap=True)  # user text (paths, file contents) is never markup
# ("[fx 0 cx]" stays), and a message stays one line however long its paths are
app = typer.Typer(
    help="GloPro: uncertainty-aware 3D human pose estimation and tracking from video.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
body_app = typer.Typer(help="Inspect and pose the body model.", no_args_is_help=True)
app.add_typer(body_app, name="body")
models_app = typer.Typer(help="Fetch and list the third-party detector models.", no_args_is_help=True)
app.add_typer(models_app, name="models")

_DEBUG = {"on": False}

ModelOpt = typer.Option(None, "--model", "-m", help="SMPL .pkl/.npz file (default: the shipped open body model).")
# file outputs: replaced by default (atomically, only when the run succeeds; an output that is an
# input is always refused), see README "Outputs"
OverwriteOpt = typer.Option(
    True, "--overwrite/--no-overwrite", help="Replace an existing output (atomically, when the run succeeds)."
)


def _ground(value: str):
    """--ground, checked while parsing (auto | off | up:AXIS | a,b,c,d)."""
    from .options import parse_ground

    try:
        parse_ground(value)
    except GloProError as e:
        raise typer.BadParameter(str(e).removeprefix("--ground: ")) from None
    return value


def _tiles(value: str):
    """--tiles, checked while parsing (auto | off | N >= 32)."""
    from .options import parse_tiles

    try:
        return parse_tiles(value)
    except GloProError as e:
        raise typer.BadParameter(str(e).removeprefix("--tiles ")) from None


def _device(value: str) -> str:
    """--device, checked while parsing: a device this machine has."""
    from .options import check_device

    try:
        return check_device(value)
    except GloProError as e:
        raise typer.BadParameter(str(e)) from None


def _body_model_file(path: Path | None) -> Path:
    from .body.model import default_model_path

    return path if path is not None else default_model_path()


def _print_version(value: bool) -> None:
    if value:
        typer.echo(__version__)
        raise typer.Exit()


@app.callback()
def _root(
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks for errors."),
    version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True, help="Print the version and exit."),
):
    _DEBUG["on"] = debug
    import torch

    torch.set_flush_denormal(True)  # denormal floats slow CPU kernels by an order of magnitude


@body_app.command("info")
def body_info(
    model: Path | None = ModelOpt,
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
):
    """Vertices, faces, joints, shape coefficients and sha256 of a body model."""
    from .body.model import load_body_model

    info = load_body_model(model).info()
    if as_json:
        typer.echo(json.dumps(info))
        return
    for k, v in info.items():
        typer.echo(f"{k:18s} {v}")


@body_app.command("pose")
def body_pose(
    state: Path = typer.Argument(..., help="State JSON: betas, body_pose (23x4 xyzw), global_orient, transl."),
    out: Path = typer.Option(..., "--out", "-o", help="Output PLY (camera coordinates, metres)."),
    model: Path | None = ModelOpt,
    overwrite: bool = OverwriteOpt,
):
    """Pose the body model at a state and write the mesh as PLY."""
    from .body.lbs import skin
    from .body.model import load_body_model
    from .io.mesh import write_ply
    from .io.outputs import claim_output
    from .io.state_json import read_state_json

    with claim_output(out, [state, _body_model_file(model)], overwrite):
        s = read_state_json(state)
        m = load_body_model(model)
        verts = skin(m, s).vertices[0].numpy()
        write_ply(out, verts, m.faces, comments=[f"glopro {__version__} body pose", f"model {m.name} sha256 {m.sha256}"])
    err.print(f"wrote {out} ({verts.shape[0]} vertices)")


def _resolution(value: str | None) -> tuple[int, int] | None:
    if value is None:
        return None
    try:
        w, h = (int(x) for x in value.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"expected WIDTHxHEIGHT such as 640x480, got {value!r}") from None
    if w < 64 or h < 64 or w > 8192 or h > 8192:
        raise typer.BadParameter("width and height must be between 64 and 8192 pixels")
    return w, h


@app.command("synth")
def synth(
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (3DPW layout)."),
    sequences: int = typer.Option(1, "--sequences", min=1, help="Number of sequences."),
    frames: int = typer.Option(300, "--frames", min=2, help="Frames per sequence (30 fps)."),
    persons: int = typer.Option(2, "--persons", min=1, max=8, help="People per sequence."),
    camera: Camera = typer.Option(Camera.mixed, "--camera", help="Camera rig (mixed: drawn per sequence)."),
    resolution: str | None = typer.Option(None, "--resolution", help="WxH, e.g. 640x480 (default: drawn per sequence)."),
    split: str = typer.Option("train", "--split", help="3DPW split folder under sequenceFiles/."),
    seed: int = typer.Option(0, "--seed", help="Random seed: the same seed gives identical files."),
    occluders: int = typer.Option(1, "--occluders", min=0, help="Moving occluders per sequence."),
    prefix: str = typer.Option("synth", "--prefix", help="Sequence names are PREFIX_000, PREFIX_001, ..."),
    no_images: bool = typer.Option(False, "--no-images", help="Skip imageFiles/ (frames stay in video.mp4)."),
    overwrite: bool = typer.Option(
        False, "--overwrite/--no-overwrite", help="Write into a non-empty OUT (files of the same names are replaced)."
    ),
):
    """Generate synthetic sequences in the 3DPW layout, with video.mp4, a TUM trajectory and
    intrinsics.json per sequence. One sequence is written flat into OUT; several go to OUT/NAME/."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from .body.model import load_body_model
    from .io.outputs import claim_output
    from .synth.scene import SynthConfig, make_sequence

    cfg = SynthConfig(
        sequences=sequences,
        frames=frames,
        persons=persons,
        camera=camera.value,
        resolution=_resolution(resolution),
        split=split,
        seed=seed,
        images=not no_images,
        occluders=occluders,
        prefix=prefix,
    )
    model = load_body_model()
    summaries = []
    with (
        claim_output(out, [], overwrite, folder=True),
        Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), console=err) as bar,
    ):
        task = bar.add_task("rendering", total=sequences * frames)
        for i in range(sequences):
            bar.update(task, description=f"{prefix}_{i:03d}")
            summaries.append(make_sequence(model, cfg, i, out, single=sequences == 1, progress=lambda n: bar.advance(task, n)))
    for s in summaries:
        typer.echo(json.dumps(s))


@app.command("train")
def train_cmd(
    config: Path | None = typer.Option(
        None, "--config", "-c", help="Training config (TOML): a path, or a bundled one by name (default, hmr). [default: default]"
    ),
    stage: Stage | None = typer.Option(None, "--stage", help="The training stage (overrides the config)."),
    dataset: Dataset = typer.Option(Dataset.synth, "--dataset", help="3DPW or the synthetic data (the layout is the same)."),
    root: Path | None = typer.Option(None, "--root", help="Dataset root (overrides data_root)."),
    prepare: Prepare | None = typer.Option(
        None, "--prepare", help="Only build a cache: landmarks, detector or gt observations, or crops (hmr)."
    ),
    set_: list[str] = typer.Option(
        [], "--set", help="Override a config key, e.g. --set epochs=2 or --set model.motion.history=8 (repeatable)."
    ),
    print_config: bool = typer.Option(False, "--print-config", help="Print the resolved config as JSON on stdout and exit."),
):
    """Train GloPro's models stage by stage (checkpoints, CSV log, resume with --set resume=true)."""
    from .config import parse_overrides, resolve_config
    from .train.trainer import TrainConfig, run_training

    config = resolve_config(config)
    overrides = parse_overrides(set_)
    if stage:
        overrides["stage"] = stage.value
    if root is not None:
        overrides["data_root"] = str(root)
    if dataset is Dataset.threedpw and root is None:
        raise typer.BadParameter("--dataset 3dpw needs --root /path/to/3DPW", param_hint="--root")
    cfg = TrainConfig.from_toml(config, overrides)
    if print_config:
        typer.echo(json.dumps(cfg.to_dict()))
        return
    if prepare:
        from .train.trainer import prepare_caches

        with _LazyBar() as bar:
            built = prepare_caches(cfg, prepare.value, progress=bar.tasks)
        err.print(f"{prepare.value}: built {built} cache(s) for the splits {cfg.train_split}, {cfg.val_split}", highlight=False)
        return
    path = run_training(cfg, config, log=lambda m: err.print(m, highlight=False))
    typer.echo(json.dumps({"checkpoint": str(path), "stage": cfg.stage}))


def _bar_progress(bar):
    """A data-layer progress callback on a rich Progress: (label, total) -> advance()."""

    def start(label: str, total: int):
        task = bar.add_task(label, total=total)
        return lambda: bar.advance(task)

    return start


class _LazyBar:
    """A rich progress display that starts at its first use: ``step(message)`` advances a
    spinner task, ``tasks(label, total)`` adds a counted task and returns its advance()."""

    def __init__(self):
        self.bar = None
        self.main = None

    def _start(self):
        if self.bar is None:
            self.bar = _progress()
            self.bar.start()
        return self.bar

    def step(self, message: str) -> None:
        bar = self._start()
        if self.main is None:
            self.main = bar.add_task(message, total=None)
        bar.update(self.main, description=message, advance=1)

    def tasks(self, label: str, total: int):
        return _bar_progress(self._start())(label, total)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.stop()


def _progress():
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), console=err)


@app.command("detect")
def detect(
    video: Path = typer.Argument(..., help="Input video (anything FFmpeg reads)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output detections JSON."),
    every: int = typer.Option(1, "--every", min=1, help="Process every N-th frame (others are absent from the JSON)."),
    max_people: int = typer.Option(8, "--max-people", min=1, help="At most this many people per frame."),
    tiles: str = typer.Option(
        "auto", "--tiles", callback=_tiles, help="Detector tiling: auto, off, or N (tiles down to N pixels, for small people)."
    ),
    overwrite: bool = OverwriteOpt,
):
    """Person boxes and 33 BlazePose keypoints with covariances per frame, as a detections JSON."""
    from .detect.run import detect_video
    from .io.outputs import claim_output

    with claim_output(out, [video], overwrite), _progress() as bar:
        task = bar.add_task(f"detect {video.name}", total=None)
        summary = detect_video(
            video,
            out,
            every=every,
            max_people=max_people,
            tiles=tiles,
            start=lambda n: bar.update(task, total=n or None),
            advance=lambda n: bar.advance(task, n),
        )
    err.print(f"wrote {out} ({summary['processed']} frames, {summary['detections']} detections)")


@models_app.command("fetch")
def models_fetch(force: bool = typer.Option(False, "--force", help="Download again even if the files are fine.")):
    """Download the BlazePose models (from the PyPI wheel mediapipe==0.10.14) into the user cache."""
    from .detect.fetch import fetch_models, model_status

    fetch_models(force=force, log=lambda m: err.print(m, highlight=False))
    for row in model_status():
        err.print(f"{row['name']}: {row['size']} bytes, sha256 {'ok' if row['sha256_ok'] else 'MISMATCH'}")


@models_app.command("list")
def models_list(as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table.")):
    """What is in the model cache: name, size, whether its sha256 matches."""
    from .detect.fetch import model_status

    rows = model_status()
    if as_json:
        typer.echo(json.dumps(rows))
        return
    for r in rows:
        state = ("sha256 ok" if r["sha256_ok"] else "sha256 MISMATCH") if r["present"] else "missing"
        typer.echo(f"{r['name']:28s} {r['size']:>10d} bytes  {state:16s} {r['path']}")


export_app = typer.Typer(
    help="Export a tracks file: PLY meshes, smplx-ready NPZ, BVH, glTF, a Rerun recording.", no_args_is_help=True
)
app.add_typer(export_app, name="export")


def _frames_range(value: str | None) -> tuple[int, int] | None:
    if value is None:
        return None
    try:
        a, b = value.split(":")
        return (int(a) if a else 0, int(b) if b else 1 << 62)
    except ValueError:
        raise typer.BadParameter(f"expected START:END frame indices such as 0:100, got {value!r}") from None


class _LazyProgress:
    """A progress bar with frames/s that appears at the first update, so that errors found
    before any work starts stay a single line on stderr."""

    def __init__(self, label: str):
        self.label = label
        self.bar = None
        self.t0 = None

    def update(self, k: int, n: int) -> None:
        import time

        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

        if self.bar is None:
            self.bar = Progress(
                TextColumn(self.label),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[rate]}"),
                TimeRemainingColumn(),
                console=err,
            )
            self.bar.start()
            self.task = self.bar.add_task(self.label, total=n or None, rate="")
            self.t0 = (time.perf_counter(), k)
        dt = time.perf_counter() - self.t0[0]
        rate = f"{(k - self.t0[1]) / dt:.1f} frames/s" if dt > 0 else ""
        self.bar.update(self.task, completed=k, total=n or None, rate=rate)

    def stop(self) -> None:
        if self.bar is not None:
            self.bar.stop()


@app.command("track")
def track_cmd(
    video: Path | None = typer.Argument(None, help="Input video (any format FFmpeg reads)."),
    poses: Path | None = typer.Option(None, "--poses", help="Camera trajectory, TUM format (T_WC)."),
    intrinsics: Path | None = typer.Option(None, "--intrinsics", help="Intrinsics JSON or a 3x3 matrix text file."),
    manifest: Path | None = typer.Option(
        None, "--manifest", help="CSV of video,poses,intrinsics,output jobs (instead of VIDEO)."
    ),
    out_dir: Path = typer.Option(Path("."), "--out-dir", help="With --manifest: folder for relative outputs."),
    shard: str = typer.Option(
        "0/1", "--shard", help="With --manifest: run rows i, i+n, ... (i/n); finished outputs are skipped."
    ),
    scheduler: str | None = typer.Option(
        None, "--scheduler", help="With --manifest: run the jobs on this Dask scheduler (tcp://HOST:8786)."
    ),
    workers: int | None = typer.Option(
        None, "--workers", min=1, help="With --manifest: run the jobs on a local Dask cluster of N processes."
    ),
    out: Path = typer.Option(Path("tracks.h5"), "--out", "-o", help="Output tracks file (HDF5)."),
    image_model: ImageModel = typer.Option(ImageModel.lift, "--image-model", help="lift (2D keypoints) or hmr (RGB crops)."),
    weights: Path | None = typer.Option(None, "--weights", help="GloPro checkpoint (default: weights/glopro_<image-model>.pt)."),
    body_model: Path | None = typer.Option(None, "--body-model", help="SMPL .pkl/.npz (default: the open model)."),
    device: str = typer.Option("cpu", "--device", callback=_device, help="cpu, cuda or cuda:N."),
    fps: float | None = typer.Option(
        None, "--fps", help="Fixed frame rate: frame k at start + k/fps (default: the container's timestamps)."
    ),
    start_time: float | None = typer.Option(
        None, "--start-time", help="Timestamp of frame 0 in the trajectory's clock (default: its first pose)."
    ),
    time_offset: float = typer.Option(0.0, "--time-offset", help="Seconds added to every frame timestamp."),
    pose_tolerance: float = typer.Option(0.05, "--pose-tolerance", help="Seconds a frame may lie outside the trajectory."),
    static_camera: bool = typer.Option(False, "--static-camera", help="No trajectory: the camera is fixed (T_WC = I)."),
    detections: Path | None = typer.Option(None, "--detections", help="Detections JSON (skips the detector)."),
    tiles: str = typer.Option(
        "auto", "--tiles", callback=_tiles, help="Detector tiling: auto, off, or N (tiles down to N pixels, for small people)."
    ),
    max_people: int = typer.Option(8, "--max-people", min=1, help="Most people per frame."),
    max_age: int | None = typer.Option(
        None, "--max-age", min=0, help="Frames a lost person is predicted before the track ends (default: 45, the filter's)."
    ),
    ground: str = typer.Option(
        DEFAULT_GROUND,
        "--ground",
        callback=_ground,
        help="The floor people stand on, a measurement of their depth: off, auto (estimated from their feet and up axes, "
        "and from the camera's level image rows), "
        "up:AXIS (a gravity-aligned trajectory, e.g. up:y or up:z: the floor's normal is AXIS, its height is estimated), "
        "or a,b,c,d for the plane a x + b y + c z + d = 0 in the trajectory's world frame, normal up (e.g. 0,1,0,0).",
    ),
    foot_lock: bool = typer.Option(
        True,
        "--foot-lock/--no-foot-lock",
        help="Hold a standing foot still in the world on the written means (the legs' posture).",
    ),
    smooth_orientation: bool = typer.Option(
        True,
        "--smooth-orientation/--no-smooth-orientation",
        help="Filter the written means' body orientation in the world (causal, a lag of about two frames).",
    ),
    resume: bool = typer.Option(False, "--resume", help="Continue an interrupted run from OUT.partial."),
    overwrite: bool = OverwriteOpt,
    as_json: bool = typer.Option(False, "--json", help="Print a JSON summary on stdout."),
    rrd: Path | None = typer.Option(
        None, "--rrd", help="Also write a Rerun recording of the finished tracks (as glopro export rrd --video VIDEO)."
    ),
):
    """Track every person in VIDEO causally and write their body-state Gaussians (HDF5)."""
    from .tracking.run import TrackOptions, run_manifest, run_track

    opts = TrackOptions(
        image_model=image_model.value,
        weights=str(weights) if weights else None,
        body_model=str(body_model) if body_model else None,
        device=device,
        fps=fps,
        start_time=start_time,
        time_offset=time_offset,
        pose_tolerance=pose_tolerance,
        static_camera=static_camera,
        detections=str(detections) if detections else None,
        tiles=tiles,
        max_people=max_people,
        max_age=max_age,
        ground=ground,
        foot_lock=foot_lock,
        smooth_orientation=smooth_orientation,
        resume=resume,
        overwrite=overwrite,
    )
    if manifest is not None and rrd is not None:
        raise typer.BadParameter("one recording per video: run glopro export rrd on each output", param_hint="--rrd")
    if manifest is not None:
        results = run_manifest(
            manifest, out_dir, shard, opts, log=lambda m: err.print(m, highlight=False), scheduler=scheduler, workers=workers
        )
        if as_json:
            typer.echo(json.dumps(results))
        failed = [str(r["line"]) for r in results if "error" in r]
        if failed:
            raise GloProError(f"{len(failed)} of {len(results)} rows failed (line {', '.join(failed)})", manifest)
        return
    if scheduler is not None or workers is not None:
        raise typer.BadParameter("--scheduler and --workers run the jobs of a --manifest")
    if video is None or intrinsics is None:
        raise typer.BadParameter("give VIDEO and --intrinsics (or --manifest)")
    if rrd is not None:  # refused before tracking, not after it
        from .io.outputs import check_output

        check_output(rrd, [video, poses, intrinsics, detections, out], overwrite)
    bar = _LazyProgress("tracking")
    try:
        summary = run_track(video, out, intrinsics, poses, opts, progress=bar.update, log=lambda m: err.print(m, highlight=False))
    finally:
        bar.stop()
    err.print(
        f"wrote {out}: {summary['tracks']} tracks over {summary['frames']} frames ({summary['fps']} frames/s)", highlight=False
    )
    if rrd is not None:  # from the finished file, exactly as glopro export rrd
        from .io.export_rrd import export_rrd_file

        export_rrd_file(out, rrd, video, body_model, None, overwrite)
        err.print(f"wrote {rrd} (open it with: rerun {rrd})", highlight=False)
    if as_json:
        typer.echo(json.dumps(summary))


@export_app.command("ply")
def export_ply_cmd(
    tracks_file: Path = typer.Argument(..., help="Tracks file (HDF5) from glopro track."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder."),
    frames: str | None = typer.Option(None, "--frames", help="START:END frame range (END excluded)."),
    tracks: str | None = typer.Option(None, "--tracks", help="Comma-separated track ids."),
    frame: Frame = typer.Option(Frame.camera, "--frame", help="Camera or world coordinates."),
    vmax: float | None = typer.Option(None, "--vmax", help="Top of the colour scale in metres (default: 99th percentile)."),
    body_model: Path | None = typer.Option(None, "--body-model", help="Body model (default: the open model)."),
    overwrite: bool = typer.Option(
        True, "--overwrite/--no-overwrite", help="Write into a non-empty OUT (meshes of the same names are replaced)."
    ),
):
    """One PLY per track and frame, vertices coloured by their positional standard deviation."""
    from .body.model import load_body_model
    from .io.exports import export_ply
    from .io.hdf5_tracks import read_tracks

    ids = None
    if tracks:
        try:
            ids = [int(x) for x in tracks.split(",")]
        except ValueError:
            raise typer.BadParameter("expected comma-separated integers", param_hint="--tracks") from None
    from .io.outputs import claim_output

    with claim_output(out, [tracks_file, _body_model_file(body_model)], overwrite, folder=True):
        n = export_ply(read_tracks(tracks_file), load_body_model(body_model), out, _frames_range(frames), ids, frame.value, vmax)
    err.print(f"wrote {n} meshes and legend.png to {out}")


@export_app.command("npz")
def export_npz_cmd(
    tracks_file: Path = typer.Argument(..., help="Tracks file (HDF5)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output .npz."),
    overwrite: bool = OverwriteOpt,
):
    """smplx-ready parameters (axis-angle global_orient/body_pose, betas, transl) per track."""
    from .io.exports import export_npz
    from .io.hdf5_tracks import read_tracks
    from .io.outputs import claim_output

    with claim_output(out, [tracks_file], overwrite):
        n = export_npz(read_tracks(tracks_file), out)
    err.print(f"wrote {n} tracks to {out}")


def _export_animation(kind: str, tracks_file: Path, out: Path, frame: Frame, body_model: Path | None, overwrite: bool) -> None:
    from .body.model import load_body_model
    from .io.hdf5_tracks import read_tracks
    from .io.outputs import claim_output

    if kind == "bvh":
        from .io.export_bvh import export_bvh as export
    else:
        from .io.export_gltf import export_gltf as export
    data = read_tracks(tracks_file)  # before the folder exists: a bad input leaves nothing behind
    body = load_body_model(body_model)
    with claim_output(out, [tracks_file, _body_model_file(body_model)], overwrite, folder=True):
        n = export(data, body, out, frame.value)
    err.print(f"wrote {n} .{'bvh' if kind == 'bvh' else 'glb'} files to {out}")


@export_app.command("bvh")
def export_bvh_cmd(
    tracks_file: Path = typer.Argument(..., help="Tracks file (HDF5)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (track<id>.bvh)."),
    frame: Frame = typer.Option(Frame.world, "--frame", help="World (root path in W) or camera coordinates."),
    body_model: Path | None = typer.Option(None, "--body-model", help="Body model (default: the open model)."),
    overwrite: bool = typer.Option(
        True, "--overwrite/--no-overwrite", help="Write into a non-empty OUT (files of the same names are replaced)."
    ),
):
    """One BVH skeleton animation per track: metres, degrees, one frame per video frame."""
    _export_animation("bvh", tracks_file, out, frame, body_model, overwrite)


@export_app.command("gltf")
def export_gltf_cmd(
    tracks_file: Path = typer.Argument(..., help="Tracks file (HDF5)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (track<id>.glb)."),
    frame: Frame = typer.Option(Frame.world, "--frame", help="World or camera coordinates."),
    body_model: Path | None = typer.Option(None, "--body-model", help="Body model (default: the open model)."),
    overwrite: bool = typer.Option(
        True, "--overwrite/--no-overwrite", help="Write into a non-empty OUT (files of the same names are replaced)."
    ),
):
    """One skinned, animated body mesh per track (.glb for Blender, three.js, ...)."""
    _export_animation("gltf", tracks_file, out, frame, body_model, overwrite)


@export_app.command("rrd")
def export_rrd_cmd(
    tracks_file: Path = typer.Argument(..., help="Tracks file (HDF5)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output Rerun recording (.rrd); open it with `rerun run.rrd`."),
    video: Path | None = typer.Option(None, "--video", help="The tracked video: its frames are shown in the camera frustum."),
    body_model: Path | None = typer.Option(None, "--body-model", help="Body model (default: the open model)."),
    vmax: float | None = typer.Option(
        None, "--vmax", help="Top of the mesh colour scale in metres (default: the 99th percentile of every row's vertex std)."
    ),
    overwrite: bool = OverwriteOpt,
):
    """A Rerun recording (camera, video, meshes by std, joints with 1-σ ellipsoids) to open with `rerun`."""
    from .io.export_rrd import export_rrd_file

    n = export_rrd_file(tracks_file, out, video, body_model, vmax, overwrite)
    err.print(f"wrote {out}: {n} tracks (open it with: rerun {out})")


@app.command("render")
def render_cmd(
    tracks_file: Path = typer.Argument(..., help="Tracks file (HDF5)."),
    video: Path = typer.Argument(..., help="The video the tracks came from."),
    out: Path = typer.Option(Path("overlay.mp4"), "--out", "-o", help="Output video."),
    vmax: float | None = typer.Option(
        None,
        "--vmax",
        help="Top of the uncertainty colour scale in metres (default: the 99th percentile of the file's vertex stds).",
    ),
    body_model: Path | None = typer.Option(None, "--body-model"),
    overwrite: bool = OverwriteOpt,
):
    """Draw the tracked meshes over the video, coloured by uncertainty, with track ids."""
    from rich.progress import Progress

    from .body.model import load_body_model
    from .io.hdf5_tracks import read_tracks
    from .io.outputs import claim_output
    from .io.overlay import render_overlay

    data = read_tracks(tracks_file)  # before the progress bar: a refused file stays one line
    with claim_output(out, [tracks_file, video, _body_model_file(body_model)], overwrite), Progress(console=err) as bar:
        task = bar.add_task("rendering", total=None)
        n = render_overlay(
            data,
            load_body_model(body_model),
            video,
            out,
            vmax=vmax,
            progress=lambda k, total: bar.update(task, completed=k, total=total or None),
        )
    err.print(f"wrote {out} ({n} frames)")


@app.command("eval")
def eval_cmd(
    dataset: Dataset = typer.Option(Dataset.synth, "--dataset", help="3DPW or the synthetic data (one loader for both)."),
    root: Path | None = typer.Option(None, "--root", help="Dataset root (3DPW layout)."),
    split: str = typer.Option("test", "--split", help="Split under sequenceFiles/."),
    boxes: Boxes = typer.Option(
        Boxes.gt,
        "--boxes",
        help="gt: each GT person localised from poses2d, landmarks measured by BlazePose; detector: the full tracker.",
    ),
    image_model: ImageModel = typer.Option(ImageModel.lift, "--image-model", help="lift (2D keypoints) or hmr (RGB crops)."),
    variant: EvalVariant = typer.Option(EvalVariant.all, "--variant", help="A variant, or all (with the box baseline)."),
    weights_dir_: Path | None = typer.Option(None, "--weights-dir", help="Folder with glopro_<model>[_<variant>].pt."),
    smpl_dir: Path | None = typer.Option(
        None, "--smpl-dir", help="Folder with SMPL_{MALE,FEMALE,NEUTRAL}.pkl: real 3DPW's GT meshes by gender."
    ),
    tracks: Path | None = typer.Option(None, "--tracks", help="Evaluate this tracks file instead (with --gt)."),
    gt: Path | None = typer.Option(None, "--gt", help="The 3DPW-format sequence pickle for --tracks."),
    ground: str = typer.Option(DEFAULT_GROUND, "--ground", callback=_ground, help="As glopro track --ground (with --boxes gt)."),
    foot_lock: bool = typer.Option(True, "--foot-lock/--no-foot-lock", help="As glopro track (with --boxes gt)."),
    smooth_orientation: bool = typer.Option(
        True, "--smooth-orientation/--no-smooth-orientation", help="As glopro track (with --boxes gt)."
    ),
    out: Path = typer.Option(Path("report"), "--out", "-o", help="Report folder."),
    overwrite: bool = typer.Option(
        True, "--overwrite/--no-overwrite", help="Write into a non-empty OUT (reports of the same names are replaced)."
    ),
):
    """Run the causal tracker on a benchmark (or evaluate a tracks file) and write CSV/Markdown/PNG reports."""
    from .eval.report import write_reports
    from .eval.runner import run_evaluation
    from .io.outputs import claim_output

    bar = _LazyBar()  # appears at the first progress: an error before any work stays one line
    with claim_output(out, [root, tracks, gt, weights_dir_, smpl_dir], overwrite, folder=True), bar:
        rows = run_evaluation(
            out,
            root,
            split,
            boxes.value,
            image_model.value,
            variant.value,
            weights_dir_,
            smpl_dir,
            tracks,
            gt,
            step=bar.step,
            cache_progress=bar.tasks,
            ground=ground,
            foot_lock=foot_lock,
            smooth_orientation=smooth_orientation,
        )
        if not rows:
            raise GloProError("nothing was evaluated (no person with enough frames)")
        summary = write_reports(rows, out)
    err.print(summary.to_string(float_format=lambda v: f"{v:.2f}"), highlight=False)
    typer.echo(json.dumps({"report": str(out), "rows": len(rows)}))


@app.command("bench")
def bench_cmd(
    weights: Path | None = typer.Option(None, "--weights", help="GloPro checkpoint (default: weights/glopro_lift.pt)."),
    video: Path | None = typer.Option(
        None, "--video", help="Video with traj.txt and intrinsics.json beside it (default: the demo)."
    ),
    samples: int = typer.Option(4096, "--samples", help="Samples of the sampling baseline."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON on stdout."),
):
    """Per-stage speed and memory, the sampling baseline, and scaling with people and frames."""
    from .eval.bench import run_bench
    from .paths import weights_file

    res = run_bench(weights or weights_file("lift"), video, samples=samples, log=lambda m: err.print(m))
    if as_json:
        typer.echo(json.dumps(res))
    else:
        for k, v in res.items():
            typer.echo(f"{k:48s} {v:.3f}" if isinstance(v, float) else f"{k:48s} {v}")


def main() -> None:
    """Entry point. A usage error (a bad option value, a missing argument) and a GloProError each
    become one plain line on stderr and exit code 2 (GloProInterrupted: 130); --debug shows the
    traceback of a GloProError instead."""
    try:
        from typer._click.exceptions import ClickException  # typer >= 0.16 vendors click
    except ImportError:  # pragma: no cover - older typer depends on click
        from click.exceptions import ClickException

    try:
        code = typer.main.get_command(app).main(prog_name="glopro", standalone_mode=False)
    except GloProError as e:
        if _DEBUG["on"]:
            raise
        _error_line(str(e))
        sys.exit(e.exit_code)
    except ClickException as e:
        if type(e).__name__ == "NoArgsIsHelpError":  # `glopro` or `glopro body` alone: the help
            err.print(e.ctx.get_help() if e.ctx else str(e))
        else:
            where = f"{e.ctx.command_path}: " if getattr(e, "ctx", None) else ""
            hint = f" (see {e.ctx.command_path} --help)" if getattr(e, "ctx", None) else ""
            _error_line(f"{where}{e.format_message()}{hint}")
        sys.exit(e.exit_code)
    except typer.Abort:
        _error_line("aborted")
        sys.exit(1)
    sys.exit(code if isinstance(code, int) else 0)


def _error_line(message: str) -> None:
    one_line = " ".join(ln.strip() for ln in message.splitlines() if ln.strip())  # e.g. torch's multi-line reasons
    err.print("error: ", style="red", end="")
    err.print(one_line, highlight=False, soft_wrap=True)


if __name__ == "__main__":
    main()
