"""Install a fitted variance calibration into the shipped weights: the calibration of a
checkpoint written by `glopro train --stage calibrate` goes into ``weights/glopro_lift.pt`` (its
weights stay as they are), and the checkpoints that share that file's motion model and fusion
(``glopro_hmr.pt``) are re-pointed at its new sha256.

    python tools/install_calibration.py runs/glopro_lift_calibrated.pt --weights weights/

With ``--whole`` the calibrated checkpoint is installed whole, in fp16 (an image model retrained
from the shipped one): its motion model and fusion must equal the target's, which the sharing
checkpoints use. Where they differ (a fusion stage retrained them), ``--unshare`` lets them: each
sharing checkpoint is first rewritten to hold its own copy of the target's old motion model and
fusion, so it keeps running exactly as it was validated.

    python tools/install_calibration.py runs/fusion_ft_cal.pt --weights weights/ --whole --unshare
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from glopro_cli.io.atomic import atomic_path
from glopro_cli.models.checkpoint import SHARED_PARTS, load_checkpoint, save_checkpoint, write_calibration
from glopro_cli.paths import sha256_of


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("calibrated", type=Path)
    ap.add_argument("--weights", type=Path, default=Path("weights"))
    ap.add_argument("--into", default="glopro_lift.pt", help="the shipped checkpoint that gets the calibration")
    ap.add_argument("--whole", action="store_true", help="install the weights too (same motion model and fusion)")
    ap.add_argument(
        "--unshare",
        action="store_true",
        help="with --whole: where the motion model or fusion differ, the sharing checkpoints keep their own copy of the old ones",
    )
    args = ap.parse_args()
    target = args.weights / args.into
    new, extra = load_checkpoint(args.calibrated)
    cal = new.calibration
    sharing = []
    for other in sorted(args.weights.glob("*.pt")):
        blob = torch.load(other, map_location="cpu", weights_only=True)
        shared = json.loads(blob.get("shared", "null") or "null")
        if shared and shared["file"] == target.name:
            load_checkpoint(other)  # loads with the old file: nothing is re-pointed that was broken
            sharing.append((other, blob, shared))
    if args.unshare and not args.whole:
        raise SystemExit("--unshare goes with --whole")
    if args.whole:
        old = load_checkpoint(target)[0].state_dict()
        differs = [
            k for k, v in new.state_dict().items() if k.startswith(SHARED_PARTS) and not torch.equal(v.half().float(), old[k])
        ]
        if differs and sharing and not args.unshare:
            raise SystemExit(
                f"{differs[0]} of {args.calibrated} differs from {target.name}'s, which "
                f"{', '.join(o.name for o, _, _ in sharing)} share(s); --unshare gives them their own copy"
            )
        if differs:
            for other, _, _ in sharing:  # rewritten while the old target still stands beside them
                model, other_extra = load_checkpoint(other)
                save_checkpoint(
                    other, model, {**other_extra, "motion_fusion_from": f"{target.name} {sha256_of(target)}"}, half=True
                )
                print(f"{other.name} now holds its own motion model and fusion (those of the old {target.name})")
            sharing = []
        save_checkpoint(target, new, {**extra, "installed_from": args.calibrated.name}, half=True)
    else:
        write_calibration(target, target, cal)
    for other, blob, shared in sharing:
        blob["shared"] = json.dumps({**shared, "sha256": sha256_of(target)})
        with atomic_path(other) as tmp:
            torch.save(blob, tmp)
        load_checkpoint(other)
        print(f"re-pointed {other.name} at {target.name}")
    print(
        f"{target}: calibration of {args.calibrated} ({cal.fitted_on.get('split')}: {', '.join(cal.fitted_on.get('sequences', []))})"
    )


if __name__ == "__main__":
    main()
