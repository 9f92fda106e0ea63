"""Body-model benchmark: per person-frame cost of a plain forward pass of the body model next to
the 45-joint and full-mesh uncertainty propagation, measured in one run (ratios matter; these
machines are noisy). Also the 4096-sample Monte-Carlo alternative for the 45 joints.

    python benchmarks/bench_body.py [--batch 1] [--repeats 50] [--json]
"""

from __future__ import annotations

import argparse
import json

import torch

from glopro_cli.body.lbs import joints45, pose_chain, skin
from glopro_cli.body.model import load_body_model
from glopro_cli.body.propagation import monte_carlo, propagate_joints, propagate_vertices
from glopro_cli.body.state import BodyState
from glopro_cli.eval.bench import median_ms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1, help="persons per call")
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    torch.set_flush_denormal(True)  # as the CLI does: denormals slow CPU kernels badly
    torch.manual_seed(0)
    model = load_body_model()
    B = args.batch
    state = BodyState.neutral(B, depth=3.0).boxplus(torch.randn(B, 85) * 0.3)
    var = torch.full((B, 85), 1e-3)

    with torch.inference_mode():
        rows = {
            "forward_mesh_ms": median_ms(lambda: skin(model, state), args.repeats) / B,
            "forward_joints45_ms": median_ms(lambda: joints45(model, pose_chain(model, state)), args.repeats) / B,
            "propagate_joints45_ms": median_ms(lambda: propagate_joints(model, state, var), args.repeats) / B,
            "propagate_mesh_ms": median_ms(lambda: propagate_vertices(model, state, var), args.repeats) / B,
        }
        one = state.map(lambda a: a[:1])
        rows["montecarlo4096_joints45_ms"] = median_ms(
            lambda: monte_carlo(model, one, var[:1], 4096, chunk=1024), max(3, args.repeats // 10)
        )
    rows["threads"] = torch.get_num_threads()
    rows["batch"] = B
    rows["vertices"] = model.n_vertices
    rows["ratio_propagate_joints45_to_forward_mesh"] = rows["propagate_joints45_ms"] / rows["forward_mesh_ms"]
    rows["ratio_propagate_mesh_to_forward_mesh"] = rows["propagate_mesh_ms"] / rows["forward_mesh_ms"]
    rows["ratio_montecarlo_to_linear_joints45"] = rows["montecarlo4096_joints45_ms"] / rows["propagate_joints45_ms"]
    if args.json:
        print(json.dumps(rows))
    else:
        for k, v in rows.items():
            print(f"{k:45s} {v:.3f}" if isinstance(v, float) else f"{k:45s} {v}")


if __name__ == "__main__":
    main()
