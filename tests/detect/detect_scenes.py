"""Synthetic test scenes for the detector, rendered with the project's own renderer: people of
the open body model standing far from a static camera (a wide shot)."""

from __future__ import annotations

import numpy as np
import torch

from glopro_cli.body.lbs import skin
from glopro_cli.geometry.camera import Intrinsics
from glopro_cli.io.threedpw import openpose18_from_joints45
from glopro_cli.synth.cameras import look_at
from glopro_cli.synth.motion import generate_people
from glopro_cli.synth.render import Background, Mesh, Renderer, person_face_colors


def wide_shot(model, n_people: int = 4, size=(1280, 720), person_px: float = 80.0, seed: int = 0, hidden=()):
    """A frame with ``n_people`` people about ``person_px`` tall spread across the view; the
    people listed in ``hidden`` are left out of the image (not of the keypoints), so that two
    calls give the frames before and after someone steps into view.

    Returns (image (H, W, 3) uint8 RGB, K Intrinsics, keypoints (P, 18, 2) OpenPose-18 pixels).
    """
    rng = np.random.default_rng(seed)
    w, h = size
    f = 0.8 * w
    K = Intrinsics(fx=f, fy=f, cx=w / 2, cy=h / 2, width=w, height=h)
    depth = f * 1.7 / person_px  # a ~1.7 m person at this depth is person_px tall
    people = generate_people(model, n_people, 8, rng)
    T_WC = look_at(np.array([0.0, 1.6, 0.0]), np.array([0.0, 0.9, depth]))
    T_CW = np.linalg.inv(T_WC)
    half_width = 0.8 * (w / 2) * depth / f  # keep everyone inside the central 80 %
    xs = np.linspace(-half_width, half_width, n_people) + rng.uniform(-0.3, 0.3, n_people)
    zs = depth + rng.uniform(-1.0, 1.0, n_people)
    head_y = float((model.J_regressor[15] @ model.v_template)[1])
    meshes, kps = [], []
    for i, (p, x, z) in enumerate(zip(people, xs, zs)):
        with torch.inference_mode():
            posed = skin(model, p.state(torch.float32))
        k = 4  # one frame of the motion
        shift = np.array([x, 0.0, z]) - p.r_WH[k] * [1, 0, 1]
        v = posed.vertices[k].numpy().astype(np.float64) + shift
        colors = person_face_colors(model.weights, model.v_template, model.faces, head_y, rng)
        if i not in hidden:
            meshes.append(Mesh(v, model.faces, colors))
        j = openpose18_from_joints45(posed.joints[k].numpy().astype(np.float64)) + shift
        pc = j @ T_CW[:3, :3].T + T_CW[:3, 3]
        kps.append(np.stack([f * pc[:, 0] / pc[:, 2] + K.cx, f * pc[:, 1] / pc[:, 2] + K.cy], 1))
    bg = Background(rng)
    # the background's buildings stand 16-24 m out, where these people are: push them back
    push = lambda b: Mesh(b.vertices + (depth / 12.0) * b.vertices.mean(0) * [1, 0, 1], b.faces, b.face_colors)  # noqa: E731
    bg.buildings = [push(b) for b in bg.buildings]
    image = Renderer(K, bg).render(T_CW, meshes)
    return image, K, np.stack(kps)
