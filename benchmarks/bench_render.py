"""Renderer benchmark: frames per second at 640x480 with 1 and 2 people (skinning excluded,
background, occluder and shading included), measured in one run.

    python benchmarks/bench_render.py [--frames 60] [--json]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from glopro_cli.body.lbs import skin
from glopro_cli.body.model import load_body_model
from glopro_cli.synth.cameras import camera_trajectory, draw_intrinsics
from glopro_cli.synth.motion import generate_people
from glopro_cli.synth.render import Background, Mesh, Renderer, box_mesh, person_face_colors


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.set_flush_denormal(True)
    model = load_body_model()
    rows = {}
    for persons in (1, 2):
        rng = np.random.default_rng(persons)
        people = generate_people(model, persons, args.frames, rng)
        T_CW = np.linalg.inv(camera_trajectory("static", people, rng))
        K = draw_intrinsics(rng, (640, 480))
        renderer = Renderer(K, Background(rng))
        head_y = float((model.J_regressor[15] @ model.v_template)[1])
        colors = [person_face_colors(model.weights, model.v_template, model.faces, head_y, rng) for _ in people]
        with torch.inference_mode():
            verts = [skin(model, p.state(torch.float32)).vertices.numpy().astype(np.float64) for p in people]
        occ = box_mesh(np.array([0.0, 0.0, 0.0]), np.array([1.0, 2.2, 0.3]), 0.0, (90, 60, 50))
        t0 = time.perf_counter()
        for k in range(args.frames):
            renderer.render(T_CW[k], [Mesh(v[k], model.faces, c) for v, c in zip(verts, colors)] + [occ])
        rows[f"render_fps_640x480_{persons}p"] = args.frames / (time.perf_counter() - t0)
    rows["ratio_1p_to_2p"] = rows["render_fps_640x480_1p"] / rows["render_fps_640x480_2p"]
    if args.json:
        print(json.dumps(rows))
    else:
        for k, v in rows.items():
            print(f"{k:30s} {v:.2f}")


if __name__ == "__main__":
    main()
