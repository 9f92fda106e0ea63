import json

import numpy as np
import pytest

from glopro_cli.detect.detection import Detection
from glopro_cli.detect.json_io import default_kp_cov, read_detections, write_detections
from glopro_cli.detect.sources import BoxSource, DetectionsJsonSource, ThreeDPWSource
from glopro_cli.errors import GloProError
from glopro_cli.io.threedpw import Sequence3DPW
from glopro_cli.keypoints import BLAZEPOSE_FROM_OPENPOSE18


def _det(rng, x0=10.0) -> Detection:
    kps = np.concatenate([rng.uniform(x0, x0 + 50, (33, 2)), rng.uniform(0, 1, (33, 1))], 1)
    A = rng.normal(0, 2, (33, 2, 2))
    cov = A @ A.transpose(0, 2, 1) + np.eye(2)
    return Detection(np.array([x0, 5.0, x0 + 50, 80.0]), 0.87, kps, rng.uniform(0, 1, 33), cov)


def _write(path, doc):
    path.write_text(json.dumps(doc))
    return path


def test_detections_json_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    frames = {0: [_det(rng), _det(rng, 100)], 3: [], 7: [_det(rng)]}
    frames[0][1].world = rng.normal(0, 0.4, (33, 3))  # the landmark model's 3D landmarks, where it gave them
    p = tmp_path / "dets.json"
    write_detections(p, frames, 640, 480, video="clip.mp4")
    header, back = read_detections(p)
    assert header == {"video": "clip.mp4", "width": 640, "height": 480}
    assert sorted(back) == [0, 3, 7] and len(back[0]) == 2 and back[3] == []
    for a, b in zip(frames[0] + frames[7], back[0] + back[7]):
        np.testing.assert_allclose(a.bbox, b.bbox, atol=0.01)
        np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-3)
        np.testing.assert_allclose(a.presence, b.presence, atol=1e-3)
        np.testing.assert_allclose(a.kp_cov, b.kp_cov, atol=1e-3)
        assert abs(a.score - b.score) < 1e-4
        assert (a.world is None) == (b.world is None)
        if a.world is not None:
            np.testing.assert_allclose(a.world, b.world, atol=1e-4)
    assert not list(tmp_path.glob(".dets.json*"))  # no temporary file left


def test_box_only_persons_get_default_keypoints_and_covariances(tmp_path):
    p = _write(
        tmp_path / "d.json",
        {
            "format": "glopro-detections",
            "version": 1,
            "width": 100,
            "height": 100,
            "frames": [{"frame": 2, "persons": [{"bbox": [10, 20, 30, 70]}]}],
        },
    )
    _, frames = read_detections(p)
    d = frames[2][0]
    assert d.score == 1.0 and (d.keypoints[:, 2] == 0).all() and (d.presence == 0).all()
    np.testing.assert_allclose(d.keypoints[:, :2], np.tile([20, 45], (33, 1)))
    np.testing.assert_allclose(d.kp_cov, default_kp_cov(d.bbox))
    assert (np.linalg.eigvalsh(d.kp_cov) > 0).all()


def _doc(person):
    return {
        "format": "glopro-detections",
        "version": 1,
        "width": 100,
        "height": 100,
        "frames": [{"frame": 0, "persons": []}, {"frame": 5, "persons": [person]}],
    }


@pytest.mark.parametrize(
    "person, words",
    [
        ({"score": 0.5}, "bbox"),
        ({"bbox": [0, 0, 10]}, "shape"),
        ({"bbox": [10, 0, 0, 10]}, "x0 <= x1"),
        ({"bbox": [0, 0, 10, 10], "score": 1.5}, "score"),
        ({"bbox": [0, 0, 10, 10], "keypoints": [[0, 0, 1]] * 17}, "keypoints"),
        ({"bbox": [0, 0, 10, 10], "keypoints": [[0, 0, 2]] * 33}, "visibilities"),
        ({"bbox": [0, 0, 10, 10], "kp_cov": [[[1, 0], [0, -1]]] * 33}, "positive-definite"),
        ({"bbox": [0, "a", 10, 10]}, "bbox"),
    ],
)
def test_bad_person_entries_are_errors_naming_file_and_frame(tmp_path, person, words):
    p = _write(tmp_path / "bad.json", _doc(person))
    with pytest.raises(GloProError) as e:
        read_detections(p)
    msg = str(e.value)
    assert "bad.json" in msg and "frame 5" in msg and words in msg and "\n" not in msg


@pytest.mark.parametrize(
    "text, words",
    [
        ("{not json", "not valid JSON"),
        ('{"format": "other", "version": 1}', "glopro-detections"),
        ('{"format": "glopro-detections", "version": 9, "width": 1, "height": 1, "frames": []}', "version"),
        ('{"format": "glopro-detections", "version": 1, "width": 0, "height": 1, "frames": []}', "width"),
        ('{"format": "glopro-detections", "version": 1, "width": 1, "height": 1, "frames": {}}', "frames"),
        (
            '{"format": "glopro-detections", "version": 1, "width": 1, "height": 1, "frames": [{"frame": 1}, {"frame": 1}]}',
            "twice",
        ),
    ],
)
def test_malformed_detection_files_are_one_line_errors(tmp_path, text, words):
    p = tmp_path / "x.json"
    p.write_text(text)
    with pytest.raises(GloProError) as e:
        read_detections(p)
    assert words in str(e.value) and "x.json" in str(e.value) and "\n" not in str(e.value)


def test_missing_detection_file_is_an_error(tmp_path):
    with pytest.raises(GloProError, match="cannot read"):
        read_detections(tmp_path / "none.json")


def test_json_source_replays_frames_and_has_none_for_absent_ones(tmp_path):
    rng = np.random.default_rng(1)
    p = tmp_path / "d.json"
    write_detections(p, {4: [_det(rng)]}, 64, 64)
    src = DetectionsJsonSource(p)
    assert isinstance(src, BoxSource)
    assert len(src(4, None)) == 1 and src(5, None) == []


def _sequence(poses2d: np.ndarray) -> Sequence3DPW:
    P, N = poses2d.shape[:2]
    return Sequence3DPW(
        name="s",
        genders=["n"] * P,
        betas=np.zeros((P, 10)),
        poses=np.zeros((P, N, 72)),
        trans=np.zeros((P, N, 3)),
        cam_poses=np.tile(np.eye(4), (N, 1, 1)),
        K=np.eye(3),
        poses2d=poses2d,
        joint_positions=np.zeros((P, N, 24, 3)),
        campose_valid=np.ones((P, N), bool),
        img_frame_ids=np.arange(N),
    )


def test_3dpw_source_maps_openpose18_to_blazepose_and_skips_weak_persons():
    rng = np.random.default_rng(2)
    P, N = 3, 4
    poses2d = np.zeros((P, N, 3, 18))
    poses2d[:, :, 0] = rng.uniform(100, 200, (P, N, 18))
    poses2d[:, :, 1] = rng.uniform(50, 300, (P, N, 18))
    poses2d[:, :, 2] = 1.0
    poses2d[1, 2, 2, 2:] = 0.0  # person 1 in frame 2: only nose and neck confident
    src = ThreeDPWSource(_sequence(poses2d))
    dets = src(2)
    assert [d.person for d in dets] == [0, 2]
    d = dets[1]
    for b, o in BLAZEPOSE_FROM_OPENPOSE18.items():
        np.testing.assert_allclose(d.keypoints[b, :2], poses2d[2, 2, :2, o])
        assert d.keypoints[b, 2] == 1.0 and d.presence[b] == 1.0
    unmapped = sorted(set(range(33)) - set(BLAZEPOSE_FROM_OPENPOSE18))
    assert (d.keypoints[unmapped, 2] == 0).all() and (d.presence[unmapped] == 0).all()
    kp = poses2d[2, 2, :2].T
    assert (d.bbox[:2] <= kp.min(0)).all() and (d.bbox[2:] >= kp.max(0)).all()
    assert (np.linalg.eigvalsh(d.kp_cov) > 0).all()
    # mapped keypoints are trusted more than the stand-ins
    assert d.kp_cov[0, 0, 0] < d.kp_cov[unmapped[0], 0, 0]
    assert src(99) == []


def test_3dpw_source_on_the_demo_finds_both_people_in_a_shared_frame():
    from pathlib import Path

    from glopro_cli.io.threedpw import read_3dpw

    seq = read_3dpw(Path(__file__).resolve().parents[2] / "examples/demo/sequenceFiles/test/demo_000.pkl")
    both = np.flatnonzero((seq.poses2d[:, :, 2] > 0).sum(-1).min(0) >= 3)
    dets = ThreeDPWSource(seq)(int(seq.img_frame_ids[both[0]]))
    assert [d.person for d in dets] == [0, 1]
