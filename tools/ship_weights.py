"""Assemble the shipped checkpoints from the training runs (fp16): the lift model for each
variant, and the hmr model (its image model with the full variant's motion model and fusion).

    python tools/ship_weights.py --runs runs/ --out weights/
"""

from __future__ import annotations

import argparse
from pathlib import Path

from glopro_cli.models.checkpoint import load_checkpoint, save_checkpoint


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, required=True)
    ap.add_argument("--out", type=Path, default=Path("weights"))
    args = ap.parse_args()
    for v in ("full", "no-world", "no-cov"):
        model, extra = load_checkpoint(args.runs / f"fusion_{v}.pt")
        name = "glopro_lift.pt" if v == "full" else f"glopro_lift_{v}.pt"
        save_checkpoint(args.out / name, model, {"stage": "fusion", "variant": v, **extra}, half=True)
        print(name, (args.out / name).stat().st_size)
    hmr_path = args.runs / "image_hmr.pt"
    if hmr_path.is_file():
        hmr, _ = load_checkpoint(hmr_path)
        # the motion model and fusion act on Gaussians: the hmr checkpoint uses the lift's
        save_checkpoint(
            args.out / "glopro_hmr.pt",
            hmr,
            {"stage": "image (hmr); motion model and fusion of glopro_lift.pt"},
            half=True,
            share_from=args.out / "glopro_lift.pt",
        )
        print("glopro_hmr.pt", (args.out / "glopro_hmr.pt").stat().st_size)


if __name__ == "__main__":
    main()
