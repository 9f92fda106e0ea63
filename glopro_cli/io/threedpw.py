"""3DPW sequence files (von Marcard et al., ECCV 2018): ``sequenceFiles/<split>/<name>.pkl``
(a latin-1 pickle of numpy arrays, read with the restricted unpickler) and
``imageFiles/<name>/image_%05d.jpg``. The project's synthetic sequences use exactly this layout,
so one reader serves real 3DPW and synthetic data; frames come from ``imageFiles`` when present,
else from a ``video.mp4`` beside the sequence (``<root>/<name>/video.mp4`` or ``<root>/video.mp4``).

Keys: ``sequence``, ``genders`` (list of 'm'/'f'; 'n' = neutral, synthetic data), ``betas``
(list of (10,)), ``poses`` (list of (N,72) axis-angle, world frame), ``trans`` (list of (N,3)),
``cam_poses`` (N,4,4) world→camera (T_CW), ``cam_intrinsics`` (3,3), ``poses2d`` (list of
(N,3,18), OpenPose-18 x, y, confidence), ``jointPositions`` (list of (N,72), world),
``campose_valid`` (list of (N,)), ``img_frame_ids`` (N,); optional ``poses_60Hz``,
``trans_60Hz``, ``betas_clothed``, ``v_template_clothed``, ``texture_maps``.
"""

from __future__ import annotations

import pickle
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..body.restricted_pickle import load_restricted
from ..errors import GloProError
from ..keypoints import OPENPOSE18_FROM_45
from .atomic import atomic_path
from .files import read_bytes

REQUIRED_KEYS = (
    "sequence",
    "genders",
    "betas",
    "poses",
    "trans",
    "cam_poses",
    "cam_intrinsics",
    "poses2d",
    "jointPositions",
    "campose_valid",
    "img_frame_ids",
)


def openpose18_from_joints45(j45: np.ndarray) -> np.ndarray:
    """(…,45,D) body-model joints -> (…,18,D) OpenPose-18 keypoints."""
    idx = np.array(OPENPOSE18_FROM_45)
    out = j45[..., np.where(idx < 0, 0, idx), :].copy()
    out[..., 1, :] = 0.5 * (j45[..., 16, :] + j45[..., 17, :])
    return out


@dataclass
class Sequence3DPW:
    """One 3DPW-format sequence. P persons, N frames.

    betas (P,10); poses (P,N,72); trans (P,N,3); cam_poses (N,4,4) T_CW; K (3,3);
    poses2d (P,N,3,18); joint_positions (P,N,24,3) world; campose_valid (P,N) bool;
    img_frame_ids (N,) int.
    """

    name: str
    genders: list[str]
    betas: np.ndarray
    poses: np.ndarray
    trans: np.ndarray
    cam_poses: np.ndarray
    K: np.ndarray
    poses2d: np.ndarray
    joint_positions: np.ndarray
    campose_valid: np.ndarray
    img_frame_ids: np.ndarray
    path: Path | None = None

    @property
    def n_persons(self) -> int:
        return self.betas.shape[0]

    @property
    def n_frames(self) -> int:
        return self.cam_poses.shape[0]

    # -- frames ----------------------------------------------------------------------------
    def dataset_root(self) -> Path:
        assert self.path is not None
        return self.path.parent.parent.parent  # <root>/sequenceFiles/<split>/<name>.pkl

    def video_path(self) -> Path | None:
        root = self.dataset_root()
        for p in (root / self.name / "video.mp4", root / "video.mp4"):
            if p.is_file():
                return p
        return None

    def frames(self) -> Iterator[tuple[int, np.ndarray]]:
        """(frame index, RGB uint8 image) from imageFiles, else from the sequence's video."""
        import cv2

        img_dir = self.dataset_root() / "imageFiles" / self.name
        if img_dir.is_dir():
            for i in self.img_frame_ids:
                f = img_dir / f"image_{int(i):05d}.jpg"
                img = cv2.imread(str(f), cv2.IMREAD_COLOR)
                if img is None:
                    raise GloProError("cannot decode image", f)
                yield int(i), img[..., ::-1]
            return
        video = self.video_path()
        if video is None:
            raise GloProError(f"no imageFiles/{self.name} and no video.mp4 for the sequence", self.path)
        from .video import frames

        wanted = set(int(i) for i in self.img_frame_ids)
        for k, _t, img in frames(video):
            if k in wanted:
                yield k, img


def _person_array(obj: dict, key: str, path: Path, shape_tail: tuple | None, n_frames: int | None) -> np.ndarray:
    """One array per person stacked (P, ...); ``shape_tail`` None accepts any trailing shape."""
    v = obj[key]
    items = v if isinstance(v, (list, tuple)) else list(v)
    try:
        arr = np.stack([np.asarray(a, dtype=np.float64) for a in items])
    except (ValueError, TypeError):
        raise GloProError(f"'{key}' must hold one array per person of equal shape", path) from None
    if shape_tail is None:
        return arr
    want = (len(items), *(() if n_frames is None else (n_frames,)), *shape_tail)
    if arr.shape != want:
        raise GloProError(f"'{key}' has shape {arr.shape}, expected {want}", path)
    return arr


def read_3dpw(path: str | Path) -> Sequence3DPW:
    """Read a 3DPW(-format) sequence pickle through the restricted unpickler."""
    path = Path(path)
    data = read_bytes(path, "a 3DPW sequence")
    try:
        obj = load_restricted(data)
    except Exception as e:
        raise GloProError(f"not a loadable 3DPW sequence pickle ({e})", path) from None
    if not isinstance(obj, dict):
        raise GloProError("a 3DPW sequence file holds a dict", path)
    missing = [k for k in REQUIRED_KEYS if k not in obj]
    if missing:
        raise GloProError(f"missing 3DPW keys {', '.join(missing)}", path)
    cam_poses = np.asarray(obj["cam_poses"], dtype=np.float64)
    if cam_poses.ndim != 3 or cam_poses.shape[1:] != (4, 4):
        raise GloProError(f"'cam_poses' has shape {cam_poses.shape}, expected (N, 4, 4)", path)
    N = cam_poses.shape[0]
    K = np.asarray(obj["cam_intrinsics"], dtype=np.float64)
    if K.shape != (3, 3):
        raise GloProError(f"'cam_intrinsics' has shape {K.shape}, expected (3, 3)", path)
    betas = _person_array(obj, "betas", path, None, None)
    if betas.ndim != 2 or betas.shape[1] < 10:
        raise GloProError(f"'betas' has shape {betas.shape}, expected (persons, >= 10)", path)
    seq = Sequence3DPW(
        name=str(obj["sequence"]),
        genders=[str(g) for g in obj["genders"]],
        betas=betas[:, :10],
        poses=_person_array(obj, "poses", path, (72,), N),
        trans=_person_array(obj, "trans", path, (3,), N),
        cam_poses=cam_poses,
        K=K,
        poses2d=_person_array(obj, "poses2d", path, (3, 18), N),
        joint_positions=_person_array(obj, "jointPositions", path, (72,), N).reshape(-1, N, 24, 3),
        campose_valid=_person_array(obj, "campose_valid", path, (), N).astype(bool),
        img_frame_ids=np.asarray(obj["img_frame_ids"]).astype(np.int64).reshape(-1),
        path=path,
    )
    if len(seq.genders) != seq.n_persons or len(seq.img_frame_ids) != N:
        raise GloProError("'genders' or 'img_frame_ids' do not match the persons/frames", path)
    return seq


def write_3dpw(path: str | Path, seq: Sequence3DPW) -> None:
    """Write ``seq`` as a 3DPW pickle (protocol 2, numpy arrays, lists per person)."""
    P = seq.n_persons
    obj = {
        "sequence": seq.name,
        "genders": list(seq.genders),
        "betas": [seq.betas[i] for i in range(P)],
        "betas_clothed": [seq.betas[i] for i in range(P)],
        "poses": [seq.poses[i] for i in range(P)],
        "trans": [seq.trans[i] for i in range(P)],
        "cam_poses": seq.cam_poses,
        "cam_intrinsics": seq.K,
        "poses2d": [seq.poses2d[i] for i in range(P)],
        "jointPositions": [seq.joint_positions[i].reshape(seq.n_frames, 72) for i in range(P)],
        "campose_valid": [seq.campose_valid[i].astype(np.int64) for i in range(P)],
        "img_frame_ids": seq.img_frame_ids,
    }
    with atomic_path(path) as tmp:
        tmp.write_bytes(pickle.dumps(obj, protocol=2))
