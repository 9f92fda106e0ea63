"""The `glopro` command line: parse options, call one function, map GloProError to exit code 2.

stdout carries only machine-readable results; logs and progress go to stderr.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from . import __version__
from .errors import GloProError

err = Console(stderr=True)
app = typer.Typer(
    help="GloPro: uncertainty-aware 3D human pose estimation and tracking from video.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
body_app = typer.Typer(help="Inspect and pose the body model.", no_args_is_help=True)
app.add_typer(body_app, name="body")

_DEBUG = {"on": False}

ModelOpt = typer.Option(
    None, "--model", "-m", help="SMPL .pkl/.npz file (default: the shipped open body model)."
)


@app.callback()
def _root(
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks for errors."),
    version: bool = typer.Option(False, "--version", help="Print the version and exit."),
):
    _DEBUG["on"] = debug
    import torch

    torch.set_flush_denormal(True)  # denormal floats slow CPU kernels by an order of magnitude
    if version:
        typer.echo(__version__)
        raise typer.Exit()


@body_app.command("info")
def body_info(
    model: Optional[Path] = ModelOpt,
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
    model: Optional[Path] = ModelOpt,
):
    """Pose the body model at a state and write the mesh as PLY."""
    from .body.lbs import skin
    from .body.model import load_body_model
    from .io.mesh import write_ply
    from .io.state_json import read_state_json

    s = read_state_json(state)
    m = load_body_model(model)
    verts = skin(m, s).vertices[0].numpy()
    write_ply(out, verts, m.faces, comments=[f"glopro {__version__} body pose", f"model {m.name} sha256 {m.sha256}"])
    err.print(f"wrote {out} ({verts.shape[0]} vertices)")


def _resolution(value: Optional[str]) -> Optional[tuple[int, int]]:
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
    persons: int = typer.Option(2, "--persons", min=1, max=6, help="People per sequence."),
    camera: str = typer.Option("mixed", "--camera", help="static | follow | orbit | handheld | mixed."),
    resolution: Optional[str] = typer.Option(None, "--resolution", help="WxH, e.g. 640x480 (default: drawn per sequence)."),
    split: str = typer.Option("train", "--split", help="3DPW split folder under sequenceFiles/."),
    seed: int = typer.Option(0, "--seed", help="Random seed: the same seed gives identical files."),
    occluders: int = typer.Option(1, "--occluders", min=0, help="Moving occluders per sequence."),
    prefix: str = typer.Option("synth", "--prefix", help="Sequence names are PREFIX_000, PREFIX_001, ..."),
    no_images: bool = typer.Option(False, "--no-images", help="Skip imageFiles/ (frames stay in video.mp4)."),
):
    """Generate synthetic sequences in the 3DPW layout, with video.mp4, a TUM trajectory and
    intrinsics.json per sequence. One sequence is written flat into OUT; several go to OUT/NAME/."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from .body.model import load_body_model
    from .synth.scene import SynthConfig, make_sequence

    if camera not in ("static", "follow", "orbit", "handheld", "mixed"):
        raise typer.BadParameter(f"unknown camera {camera!r}", param_hint="--camera")
    cfg = SynthConfig(
        sequences=sequences, frames=frames, persons=persons, camera=camera, resolution=_resolution(resolution),
        split=split, seed=seed, images=not no_images, occluders=occluders, prefix=prefix,
    )  # fmt: skip
    model = load_body_model()
    out.mkdir(parents=True, exist_ok=True)
    summaries = []
    with Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), console=err
    ) as bar:
        task = bar.add_task("rendering", total=sequences * frames)
        for i in range(sequences):
            bar.update(task, description=f"{prefix}_{i:03d}")
            summaries.append(make_sequence(model, cfg, i, out, single=sequences == 1, progress=lambda n: bar.advance(task, n)))
    for s in summaries:
        typer.echo(json.dumps(s))


def _parse_set(items: list[str]) -> dict:
    """--set key=value (TOML value syntax; bare words are strings)."""
    import tomllib

    out = {}
    for item in items:
        if "=" not in item:
            raise typer.BadParameter(f"expected key=value, got {item!r}", param_hint="--set")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = tomllib.loads(f"x = {v}")["x"]
        except tomllib.TOMLDecodeError:
            out[k.strip()] = v
    return out


@app.command("train")
def train_cmd(
    config: Path = typer.Option(Path("configs/default.toml"), "--config", "-c", help="Training config (TOML)."),
    stage: Optional[str] = typer.Option(None, "--stage", help="image | motion | fusion | end2end (overrides the config)."),
    dataset: str = typer.Option("synth", "--dataset", help="synth | 3dpw (the layout is the same)."),
    root: Optional[Path] = typer.Option(None, "--root", help="Dataset root (overrides data_root)."),
    prepare: Optional[str] = typer.Option(None, "--prepare", help="Only build the observation cache: detector | gt."),
    set_: list[str] = typer.Option([], "--set", help="Override a config key, e.g. --set epochs=2 (repeatable)."),
):
    """Train GloPro's models stage by stage (checkpoints, CSV log, resume with --set resume=true)."""
    from .train.trainer import TrainConfig, train

    overrides = _parse_set(set_)
    if stage:
        overrides["stage"] = stage
    if root is not None:
        overrides["data_root"] = str(root)
    if dataset == "3dpw" and root is None:
        raise typer.BadParameter("--dataset 3dpw needs --root /path/to/3DPW", param_hint="--root")
    cfg = TrainConfig.from_toml(config, overrides)
    if prepare:
        _prepare_observations(cfg, prepare)
        return
    path = train(cfg, log=lambda m: err.print(m, highlight=False))
    typer.echo(json.dumps({"checkpoint": str(path), "stage": cfg.stage}))


def _prepare_observations(cfg, source: str) -> None:
    from rich.progress import Progress

    from .train.data import sequence_files
    from .train.observations import build_observations

    detector = None
    if source == "detector":
        from .detect.blazepose import BlazePose

        detector = BlazePose()
    files = sequence_files(cfg.data_root, cfg.train_split) + sequence_files(cfg.data_root, cfg.val_split)
    with Progress(console=err) as bar:
        task = bar.add_task(f"observations ({source})", total=len(files))
        for f in files:
            build_observations(f, source, detector, seed=cfg.seed)
            bar.advance(task)


def main() -> None:
    """Entry point: click handles usage errors (exit 2); GloProError becomes one line + exit 2."""
    try:
        app()
    except GloProError as e:
        if _DEBUG["on"]:
            raise
        err.print(f"[red]error:[/red] {e}", highlight=False, soft_wrap=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
