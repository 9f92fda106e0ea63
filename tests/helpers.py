"""Test helpers: a random SMPL-format model, random states, and an independent numpy LBS."""

from __future__ import annotations

import numpy as np
import torch

from glopro_cli.body.joints import SMPL_PARENTS
from glopro_cli.body.state import BodyState

GAP = range(30, 40)  # frames of the test clip without person 0's detections (up to TrackerConfig.max_vanished: in plain view)

# A rough SMPL-like rest skeleton (metres, Y up, facing +Z) to hang random vertices on.
REST_JOINTS = np.array(
    [
        [0.00, -0.22, 0.03],
        [0.07, -0.31, 0.02],
        [-0.07, -0.31, 0.02],
        [0.00, -0.11, 0.00],
        [0.10, -0.68, 0.02],
        [-0.11, -0.67, 0.02],
        [0.00, 0.03, 0.03],
        [0.09, -1.07, -0.03],
        [-0.09, -1.07, -0.03],
        [0.00, 0.08, 0.03],
        [0.11, -1.13, 0.09],
        [-0.12, -1.13, 0.10],
        [0.00, 0.30, 0.01],
        [0.08, 0.21, 0.01],
        [-0.08, 0.21, 0.01],
        [0.00, 0.38, 0.05],
        [0.17, 0.25, 0.01],
        [-0.17, 0.25, 0.01],
        [0.44, 0.23, -0.02],
        [-0.43, 0.23, -0.03],
        [0.71, 0.23, -0.02],
        [-0.70, 0.23, -0.03],
        [0.78, 0.22, -0.04],
        [-0.79, 0.22, -0.03],
    ]
)


def make_random_model_arrays(n_vertices: int = 300, seed: int = 0, posedirs: bool = True) -> dict:
    """SMPL-layout arrays of a random but well-formed model (float64)."""
    rng = np.random.default_rng(seed)
    owner = rng.integers(0, 24, n_vertices)
    v = REST_JOINTS[owner] + rng.normal(0, 0.04, (n_vertices, 3))
    d = np.linalg.norm(v[:, None] - REST_JOINTS[None], axis=-1)
    w = np.exp(-((d / 0.06) ** 2))
    w /= w.sum(1, keepdims=True)
    Jreg = np.exp(-((d.T / 0.05) ** 2))
    Jreg /= Jreg.sum(1, keepdims=True)
    faces = rng.integers(0, n_vertices, (2 * n_vertices, 3))
    kintree = np.stack([np.array(SMPL_PARENTS) % (2**32), np.arange(24)]).astype(np.int64)
    return {
        "v_template": v,
        "shapedirs": rng.normal(0, 0.01, (n_vertices, 3, 10)),
        "posedirs": rng.normal(0, 0.005, (n_vertices, 3, 207)) if posedirs else np.zeros((n_vertices, 3, 207)),
        "J_regressor": Jreg,
        "weights": w,
        "kintree_table": kintree,
        "f": faces,
        "extra_joint_vertex_ids": rng.choice(n_vertices, 21, replace=False),
    }


def random_state(batch: int, seed: int = 0, dtype=torch.float64, scale: float = 0.4) -> BodyState:
    g = torch.Generator().manual_seed(seed)
    s = BodyState.neutral(batch, dtype=dtype, depth=3.0)
    d = torch.randn(batch, 85, generator=g, dtype=dtype) * scale
    d[:, 79:82] *= 0.2
    return s.boxplus(d)


def rodrigues(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrices (...,3,3) from axis-angle (...,3), written out independently of roma."""
    theta = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    k = rotvec / np.maximum(theta, 1e-12)
    kx, ky, kz = k[..., 0], k[..., 1], k[..., 2]
    z = np.zeros_like(kx)
    K = np.stack([np.stack([z, -kz, ky], -1), np.stack([kz, z, -kx], -1), np.stack([-ky, kx, z], -1)], -2)
    s, c = np.sin(theta)[..., None], np.cos(theta)[..., None]
    return np.eye(3) + s * K + (1 - c) * (K @ K)


def numpy_lbs(arrays: dict, betas, body_pose, global_orient, transl):
    """Classic SMPL with axis-angle inputs (body_pose (23,3), global_orient (3,), transl (3,)):
    returns vertices (V,3) and the 24 posed joints. Independent of glopro_cli's LBS."""
    v = arrays["v_template"] + arrays["shapedirs"][:, :, :10] @ betas
    J = arrays["J_regressor"] @ v
    R = rodrigues(np.concatenate([global_orient[None], body_pose], 0))
    feat = (R[1:] - np.eye(3)).reshape(-1)
    v = v + arrays["posedirs"] @ feat
    parents = np.asarray(arrays["kintree_table"][0]).astype(np.int64)
    G = np.zeros((24, 4, 4))
    for k in range(24):
        local = np.eye(4)
        local[:3, :3] = R[k]
        local[:3, 3] = J[k] - (J[parents[k]] if k > 0 else 0)
        G[k] = local if k == 0 else G[parents[k]] @ local
    joints = G[:, :3, 3] + transl
    A = G.copy()
    A[:, :3, 3] -= np.einsum("kab,kb->ka", G[:, :3, :3], J)
    T = np.einsum("vk,kab->vab", arrays["weights"], A)
    verts = np.einsum("vab,vb->va", T[:, :3, :3], v) + T[:, :3, 3] + transl
    return verts, joints


def run_cli(*args: str, **kw):
    """Run the real `glopro` entry point in a subprocess (exit codes, stderr as a user sees them)."""
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "glopro_cli.cli", *map(str, args)], capture_output=True, text=True, **kw)


# One Python process that runs the real entry point (``glopro_cli.cli.main``) once per argument
# list, each with its own sys.argv, stdout and stderr, and reports what each run printed and its
# exit status: what a subprocess per run gives, without paying torch's import every time.
_BATCH_DRIVER = r"""
import contextlib, io, json, sys, traceback
from glopro_cli import cli
results = []
for argv in json.load(sys.stdin):
    out, err, code = io.StringIO(), io.StringIO(), 0
    sys.argv = ["glopro", *argv]
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            cli.main()
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
        except BaseException:
            traceback.print_exc()  # what an uncaught exception prints, then exit status 1
            code = 1
    cli._DEBUG["on"] = False
    results.append({"returncode": code, "stdout": out.getvalue(), "stderr": err.getvalue()})
sys.__stdout__.write("\n@@glopro-batch@@" + json.dumps(results))  # after anything a library wrote to fd 1
"""


def run_cli_batch(*runs) -> list:
    """Several `glopro` command lines (each a sequence of arguments) run one after another in a
    single subprocess; returns one CompletedProcess-like result per run (returncode, stdout,
    stderr). For the refusals and quick commands whose test is their exit status and message:
    a run that needs a fresh process (signals, locks held by pid, environment) takes
    :func:`run_cli`."""
    import json
    import subprocess
    import sys
    from types import SimpleNamespace

    argvs = [[str(a) for a in run] for run in runs]
    proc = subprocess.run(
        [sys.executable, "-c", _BATCH_DRIVER], input=json.dumps(argvs), capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        raise RuntimeError(f"the batch driver failed ({proc.returncode}): {proc.stderr}")
    return [SimpleNamespace(args=a, **r) for a, r in zip(argvs, json.loads(proc.stdout.rsplit("@@glopro-batch@@", 1)[-1]))]


def track_args(clip, out, *extra) -> list:
    """The arguments of `glopro track` on a test clip with its trajectory, intrinsics and
    detections JSON."""
    return [
        "track",
        clip / "video.mp4",
        "--poses",
        clip / "traj.txt",
        "--intrinsics",
        clip / "intrinsics.json",
        "--detections",
        clip / "dets.json",
        "-o",
        out,
        *extra,
    ]


def track_clip(clip, out, *extra, **kw):
    """`glopro track` on a test clip (see :func:`track_args`)."""
    return run_cli(*track_args(clip, out, *extra), **kw)


def tracked_with(clip, out, **options) -> tuple[dict, dict]:
    """``run_track`` on a test clip (its detections JSON) with these TrackOptions fields: the
    tracks file read back, and the run's config from its attributes."""
    import json

    import h5py

    from glopro_cli.io.hdf5_tracks import read_tracks
    from glopro_cli.tracking.run import TrackOptions, run_track

    opts = TrackOptions(detections=str(clip / "dets.json"), **options)
    run_track(clip / "video.mp4", out, clip / "intrinsics.json", clip / "traj.txt", opts)
    with h5py.File(out) as f:
        cfg = json.loads(f.attrs["config"])
    return read_tracks(out), cfg


def tiny_splits(root, splits, frames: int = 30) -> None:
    """Tiny one-person synthetic sequences under ``root``: ``splits`` [(split, seed, sequences)]."""
    from glopro_cli.body.model import load_body_model
    from glopro_cli.synth.scene import SynthConfig, make_sequence

    body = load_body_model()
    for split, seed, n in splits:
        cfg = SynthConfig(
            sequences=n,
            frames=frames,
            persons=1,
            camera="static",
            resolution=(160, 120),
            seed=seed,
            images=False,
            occluders=0,
            split=split,
            prefix=split,
        )
        for i in range(n):
            make_sequence(body, cfg, i, root, single=False)
