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
