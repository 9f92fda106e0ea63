"""A synthetic sequence end to end: people, camera, occluders, rendering, ground truth in the
3DPW layout, video, TUM trajectory and intrinsics."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from ..body.lbs import skin
from ..body.model import BodyModel
from ..errors import GloProError
from ..io.atomic import atomic_path
from ..io.intrinsics import write_intrinsics
from ..io.outputs import verify_video
from ..io.threedpw import Sequence3DPW, openpose18_from_joints45, write_3dpw
from ..io.tum import write_tum
from .cameras import CAMERA_KINDS, camera_trajectory, draw_intrinsics
from .motion import FPS, PersonMotion, generate_people
from .render import Background, Mesh, Renderer, box_mesh, person_face_colors


@dataclass
class SynthConfig:
    """What `glopro synth` makes; every field has a CLI flag."""

    sequences: int = 1
    frames: int = 300
    persons: int = 2
    camera: str = "mixed"  # static | follow | orbit | handheld | mixed
    resolution: tuple[int, int] | None = None  # (W, H); None draws a realistic one
    split: str = "train"
    seed: int = 0
    images: bool = True
    occluders: int = 1
    prefix: str = "synth"


@dataclass
class Occluder:
    """A box moving on a straight line across the ground: position at frame k is
    ``start + k * velocity``; size (x, y, z) metres; yaw about Y."""

    start: np.ndarray
    velocity: np.ndarray
    size: np.ndarray
    yaw: float
    color: tuple[float, float, float]

    def centre(self, k: int) -> np.ndarray:
        return self.start + k * self.velocity

    def mesh(self, k: int) -> Mesh:
        return box_mesh(self.centre(k), self.size, self.yaw, self.color)

    def blocks(self, k: int, eye: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Whether the segments eye -> points (M,3) pass through the box (slab test)."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        centre = self.centre(k) + np.array([0.0, self.size[1] / 2, 0.0])
        o = (eye - centre) @ R  # box frame
        d = (points - centre) @ R - o
        half = self.size / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-half - o) / d
            t2 = (half - o) / d
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        return (tmax >= np.maximum(tmin, 0)) & (tmin < 1)


def _occluders(n: int, people: list[PersonMotion], T_WC: np.ndarray, rng: np.random.Generator) -> list[Occluder]:
    """Boxes that cross the line of sight to a person, each at a random moment."""
    out = []
    N = T_WC.shape[0]
    for _ in range(n):
        p = people[int(rng.integers(len(people)))]
        k = int(rng.integers(int(0.15 * N), max(int(0.85 * N), int(0.15 * N) + 1)))
        eye, target = T_WC[k, :3, 3], p.r_WH[k]
        mid = eye + rng.uniform(0.55, 0.8) * (target - eye)
        los = (target - eye) * [1, 0, 1]
        side = np.array([-los[2], 0.0, los[0]]) / max(np.linalg.norm(los), 1e-6)
        speed = rng.uniform(0.8, 1.6) / FPS * rng.choice([-1, 1])
        start = mid * [1, 0, 1] - k * speed * side
        size = np.array([rng.uniform(0.6, 1.2), rng.uniform(1.9, 2.4), rng.uniform(0.25, 0.5)])
        yaw = float(np.arctan2(side[0], side[2]) + np.pi / 2)
        out.append(Occluder(start, speed * side, size, yaw, tuple(rng.uniform(40, 220, 3))))
    return out


def _people_block(eye: np.ndarray, points: np.ndarray, others: list[np.ndarray]) -> np.ndarray:
    """Segments eye -> points (M,3) that pass through another person, approximated by a vertical
    cylinder (radius 0.2 m) around each other pelvis (3,), from the ground to 1.9 m."""
    blocked = np.zeros(len(points), bool)
    for q in others:
        d = points - eye
        dx, dz = d[:, 0], d[:, 2]
        ox, oz = q[0] - eye[0], q[2] - eye[2]
        L2 = np.maximum(dx * dx + dz * dz, 1e-9)
        t = np.clip((ox * dx + oz * dz) / L2, 0, 1)
        dist = np.hypot(eye[0] + t * dx - q[0], eye[2] + t * dz - q[2])
        y = eye[1] + t * d[:, 1]
        blocked |= (dist < 0.2) & (t < 0.97) & (y > 0) & (y < 1.9)
    return blocked


def _smpl_world_params(model: BodyModel, p: PersonMotion) -> tuple[np.ndarray, np.ndarray]:
    """3DPW's ``poses`` (N,72) and ``trans`` (N,3) in the world frame."""
    st = p.state()
    J0 = torch.as_tensor(model.J_regressor[0] @ (model.v_template + model.shapedirs @ p.betas))
    smpl = st.to_smpl(J0[None])
    poses = torch.cat([smpl["global_orient"], smpl["body_pose"].reshape(-1, 69)], 1).numpy()
    return poses, smpl["transl"].numpy()


@dataclass
class SequencePlan:
    """Everything about a sequence except its pixels: ground truth, camera, occluders, look."""

    name: str
    camera: str
    people: list[PersonMotion]
    T_WC: np.ndarray
    K: object
    occluders: list[Occluder]
    background: Background
    colors: list[np.ndarray]
    vertices: list[np.ndarray]  # per person (N,V,3) world
    seq: Sequence3DPW
    summary: dict


def plan_sequence(model: BodyModel, cfg: SynthConfig, index: int) -> SequencePlan:
    """Draw sequence ``index`` of ``cfg``: motion, camera, occluders, visibility, 3DPW arrays."""
    rng = np.random.default_rng([cfg.seed, index])
    name = f"{cfg.prefix}_{index:03d}"
    N = cfg.frames
    people = generate_people(model, cfg.persons, N, rng)
    kind = cfg.camera if cfg.camera != "mixed" else str(rng.choice(CAMERA_KINDS))
    if kind not in CAMERA_KINDS:
        raise GloProError(f"unknown camera '{kind}' (expected {', '.join(CAMERA_KINDS)} or mixed)")
    T_WC = camera_trajectory(kind, people, rng, follow=int(rng.integers(len(people))))
    T_CW = np.linalg.inv(T_WC)
    K = draw_intrinsics(rng, cfg.resolution)
    occluders = _occluders(cfg.occluders, people, T_WC, rng)
    background = Background(rng)
    head_y = float((model.J_regressor[15] @ model.v_template)[1])
    colors = [person_face_colors(model.weights, model.v_template, model.faces, head_y, rng) for _ in people]

    with torch.inference_mode():
        posed = [skin(model, p.state(torch.float32)) for p in people]
    verts = [ps.vertices.numpy().astype(np.float64) for ps in posed]
    j45 = [ps.joints.numpy().astype(np.float64) for ps in posed]

    # ground-truth 2D keypoints with visibility
    P = len(people)
    poses2d = np.zeros((P, N, 3, 18))
    vis_joints = np.zeros((P, N), int)
    in_view = np.zeros((P, N), int)
    occluded_by_box = np.zeros((P, N), bool)
    for i in range(P):
        op = openpose18_from_joints45(j45[i])  # (N,18,3) world
        for k in range(N):
            pc = op[k] @ T_CW[k, :3, :3].T + T_CW[k, :3, 3]
            front = pc[:, 2] > 0.1
            uv = K.project(pc)
            inside = front & (uv[:, 0] >= 0) & (uv[:, 0] < K.width) & (uv[:, 1] >= 0) & (uv[:, 1] < K.height)
            eye = T_WC[k, :3, 3]
            box = np.zeros(18, bool)
            for occ in occluders:
                box |= occ.blocks(k, eye, op[k])
            others = [people[q].r_WH[k] for q in range(P) if q != i]
            blocked = box | _people_block(eye, op[k], others)
            visible = inside & ~blocked
            poses2d[i, k, 0] = np.where(front, uv[:, 0], 0)
            poses2d[i, k, 1] = np.where(front, uv[:, 1], 0)
            poses2d[i, k, 2] = visible.astype(float)
            vis_joints[i, k] = visible.sum()
            in_view[i, k] = inside.sum()
            occluded_by_box[i, k] = (box & inside).any()

    poses, trans = zip(*[_smpl_world_params(model, p) for p in people])
    seq = Sequence3DPW(
        name=name,
        genders=["n"] * P,
        betas=np.stack([p.betas for p in people]),
        poses=np.stack(poses),
        trans=np.stack(trans),
        cam_poses=T_CW,
        K=K.K,
        poses2d=poses2d,
        joint_positions=np.stack([j[:, :24] for j in j45]),
        campose_valid=np.ones((P, N), bool),
        img_frame_ids=np.arange(N),
    )
    summary = {
        "sequence": name,
        "camera": kind,
        "frames": N,
        "persons": P,
        "resolution": [K.width, K.height],
        "focal": round(K.fx, 1),
        "activities": [sorted(set(p.activity)) for p in people],
        # per person: frames with all 18 keypoints visible, with none in view, hidden by a box
        "fully_visible_frames": [int((vis_joints[i] == 18).sum()) for i in range(P)],
        "out_of_view_frames": [int((in_view[i] == 0).sum()) for i in range(P)],
        "occluded_frames": [int(occluded_by_box[i].sum()) for i in range(P)],
    }
    return SequencePlan(name, kind, people, T_WC, K, occluders, background, colors, verts, seq, summary)


def write_sequence(
    model: BodyModel,
    plan: SequencePlan,
    cfg: SynthConfig,
    out: Path,
    single: bool,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """Render ``plan`` and write its files under ``out``; returns its summary."""
    name, K, N = plan.name, plan.K, plan.seq.n_frames
    T_CW = plan.seq.cam_poses
    renderer = Renderer(K, plan.background)
    seq_dir = out / "sequenceFiles" / cfg.split
    seq_dir.mkdir(parents=True, exist_ok=True)
    side = out if single else out / name
    side.mkdir(parents=True, exist_ok=True)
    img_dir = out / "imageFiles" / name
    if cfg.images:
        img_dir.mkdir(parents=True, exist_ok=True)

    with atomic_path(side / "video.mp4", suffix=".part.mp4") as tmp_video:
        writer = cv2.VideoWriter(str(tmp_video), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (K.width, K.height))
        if not writer.isOpened():
            raise GloProError("OpenCV cannot open an mp4 video writer", side / "video.mp4")
        try:
            for k in range(N):
                meshes = [Mesh(v[k], model.faces, c) for v, c in zip(plan.vertices, plan.colors)]
                meshes += [o.mesh(k) for o in plan.occluders]
                bgr = np.ascontiguousarray(renderer.render(T_CW[k], meshes)[..., ::-1])
                writer.write(bgr)
                if cfg.images and not cv2.imwrite(str(img_dir / f"image_{k:05d}.jpg"), bgr, [cv2.IMWRITE_JPEG_QUALITY, 90]):
                    raise GloProError("cannot write the frame image (disk full?)", img_dir / f"image_{k:05d}.jpg")
                if progress:
                    progress(1)
        finally:
            writer.release()
        verify_video(tmp_video, N, side / "video.mp4")  # OpenCV drops frames silently on a full disk
    write_3dpw(seq_dir / f"{name}.pkl", plan.seq)
    write_tum(side / "traj.txt", np.arange(N) / FPS, plan.T_WC, comment=f"glopro synth {name}, camera {plan.camera}")
    write_intrinsics(side / "intrinsics.json", K)
    with atomic_path(side / "synth.json") as tmp:
        tmp.write_text(json.dumps({"config": asdict(cfg), "summary": plan.summary}, indent=2) + "\n")
    return plan.summary


def make_sequence(
    model: BodyModel,
    cfg: SynthConfig,
    index: int,
    out: Path,
    single: bool,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """Plan, render and write sequence ``index`` of ``cfg`` under ``out``; returns a summary."""
    return write_sequence(model, plan_sequence(model, cfg, index), cfg, out, single, progress)
