import hashlib
import pickle

import numpy as np
import pytest
import torch
from helpers import run_cli

from glopro_cli.body.lbs import joints45, pose_chain
from glopro_cli.body.state import BodyState
from glopro_cli.geometry.rotations import rotvec_to_quat
from glopro_cli.io.intrinsics import read_intrinsics
from glopro_cli.io.threedpw import openpose18_from_joints45, read_3dpw
from glopro_cli.io.tum import read_tum
from glopro_cli.synth.joint_limits import euler_to_quat, respects_limits
from glopro_cli.synth.motion import SOLE, generate_person
from glopro_cli.synth.scene import SynthConfig, make_sequence


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory, open_model):
    out = tmp_path_factory.mktemp("synth")
    cfg = SynthConfig(frames=45, persons=2, camera="follow", resolution=(320, 240), seed=5, split="test")
    make_sequence(open_model, cfg, 0, out, single=True)
    return out


def _state_from_3dpw(seq, i: int) -> BodyState:
    """Body states in the world frame from a 3DPW person (poses/trans), via the open model."""
    poses = torch.as_tensor(seq.poses[i])
    N = poses.shape[0]
    return BodyState(
        betas=torch.as_tensor(seq.betas[i]).expand(N, 10).clone(),
        theta=rotvec_to_quat(poses[:, 3:].reshape(N, 23, 3)),
        r_CH=torch.zeros(N, 3, dtype=torch.float64),
        q_CH=rotvec_to_quat(poses[:, :3]),
    )


def test_pickle_has_3dpw_keys_shapes_and_dtypes(synth_dir):
    with open(synth_dir / "sequenceFiles/test/synth_000.pkl", "rb") as fh:
        raw = pickle.load(fh, encoding="latin1")
    for key in (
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
    ):
        assert key in raw
    assert isinstance(raw["sequence"], str) and len(raw["genders"]) == 2
    N = 45
    assert raw["cam_poses"].shape == (N, 4, 4) and raw["cam_poses"].dtype == np.float64
    assert raw["cam_intrinsics"].shape == (3, 3)
    for i in range(2):
        assert raw["betas"][i].shape == (10,)
        assert raw["poses"][i].shape == (N, 72) and raw["poses"][i].dtype == np.float64
        assert raw["trans"][i].shape == (N, 3)
        assert raw["poses2d"][i].shape == (N, 3, 18)
        assert raw["jointPositions"][i].shape == (N, 72)
        assert raw["campose_valid"][i].shape == (N,)
    assert raw["img_frame_ids"].shape == (N,)


def test_ground_truth_reprojects_to_poses2d(synth_dir, open_model):
    seq = read_3dpw(synth_dir / "sequenceFiles/test/synth_000.pkl")
    for i in range(seq.n_persons):
        st = _state_from_3dpw(seq, i)
        # SMPL's convention: root joint rotates about J_0, then `trans` is added
        J0 = torch.as_tensor(open_model.J_regressor[0] @ (open_model.v_template + open_model.shapedirs @ seq.betas[i]))
        st.r_CH = torch.as_tensor(seq.trans[i]) + J0
        j45 = joints45(open_model, pose_chain(open_model, st)).numpy()
        assert np.allclose(j45[:, :24], seq.joint_positions[i], atol=1e-5)
        op = openpose18_from_joints45(j45)
        pc = np.einsum("nab,nkb->nka", seq.cam_poses[:, :3, :3], op) + seq.cam_poses[:, None, :3, 3]
        uv = np.einsum("ab,nkb->nka", seq.K, pc)
        uv = uv[..., :2] / uv[..., 2:]
        conf = seq.poses2d[i, :, 2] > 0
        assert conf.sum() > 100
        err = np.abs(uv - seq.poses2d[i, :, :2].transpose(0, 2, 1))[conf]
        assert err.max() < 1e-3


def test_tum_trajectory_is_the_inverse_of_cam_poses(synth_dir):
    seq = read_3dpw(synth_dir / "sequenceFiles/test/synth_000.pkl")
    traj = read_tum(synth_dir / "traj.txt")
    assert np.allclose(traj.timestamps, np.arange(45) / 30.0)
    assert np.allclose(traj.T_WC @ seq.cam_poses, np.eye(4), atol=1e-6)
    K = read_intrinsics(synth_dir / "intrinsics.json", image_size=(320, 240))
    assert np.allclose(K.K, seq.K)


def test_frames_come_from_images_or_the_video(synth_dir):
    seq = read_3dpw(synth_dir / "sequenceFiles/test/synth_000.pkl")
    frames = list(seq.frames())
    assert len(frames) == 45 and frames[0][1].shape == (240, 320, 3)


def test_same_seed_gives_identical_files(tmp_path, open_model):
    def digest(out):
        files = sorted(p for p in out.rglob("*") if p.is_file())
        return {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files}

    cfg = SynthConfig(frames=12, persons=2, camera="orbit", resolution=(160, 120), seed=9)
    a, b = tmp_path / "a", tmp_path / "b"
    make_sequence(open_model, cfg, 0, a, single=True)
    make_sequence(open_model, cfg, 0, b, single=True)
    assert digest(a) == digest(b) and len(digest(a)) >= 6


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_motion_respects_joint_limits_and_plants_the_feet(seed, open_model):
    p = generate_person(open_model, 240, np.random.default_rng(seed), np.zeros(2))
    assert respects_limits(p.theta).all()
    j45 = joints45(open_model, pose_chain(open_model, p.state())).numpy()
    for f, side in enumerate(("left", "right")):
        sole = j45[:, list(SOLE[side])]
        c = p.contact[:, f]
        assert c.sum() > 40
        height = sole[:, :, 1].min(1)
        assert np.abs(height[c]).max() < 0.02  # on the ground within 2 cm
        speed = np.linalg.norm(np.diff(sole.mean(1), axis=0), axis=1)
        assert speed[c[1:] & c[:-1]].max() < 0.02  # no skating: < 2 cm/frame
    walking = np.linalg.norm(np.diff(p.r_WH[:, [0, 2]], axis=0), axis=1).max() * 30
    assert 0.3 < walking < 5.0  # peak pelvis speed, m/s


def test_joint_limit_check_rejects_an_overbent_elbow():
    e = np.zeros((23, 3))
    e[17, 1] = -2.5  # left elbow bent 143°: allowed
    assert respects_limits(euler_to_quat(e)).all()
    e[17, 1] = -2.9  # 166°: beyond the limit
    assert not respects_limits(euler_to_quat(e))[17]


def test_synth_cli_writes_the_layout(tmp_path):
    r = run_cli(
        "synth",
        "--out",
        tmp_path,
        "--sequences",
        "2",
        "--frames",
        "6",
        "--persons",
        "1",
        "--resolution",
        "160x120",
        "--no-images",
        "--camera",
        "static",
    )
    assert r.returncode == 0, r.stderr
    assert len(r.stdout.strip().splitlines()) == 2
    for name in ("synth_000", "synth_001"):
        assert (tmp_path / "sequenceFiles/train" / f"{name}.pkl").is_file()
        for f in ("video.mp4", "traj.txt", "intrinsics.json"):
            assert (tmp_path / name / f).is_file()
    assert not (tmp_path / "imageFiles").exists()


def test_synth_cli_rejects_a_bad_resolution(tmp_path):
    r = run_cli("synth", "--out", tmp_path, "--resolution", "640by480")
    assert r.returncode == 2 and "WIDTHxHEIGHT" in r.stderr


def test_demo_ground_truth_is_what_its_documented_command_makes(open_model):
    """examples/README.md's command (seed 7, ...) reproduces the committed demo ground truth."""
    from pathlib import Path

    from glopro_cli.synth.scene import plan_sequence

    root = Path(__file__).resolve().parents[2] / "examples" / "demo"
    committed = read_3dpw(root / "sequenceFiles/test/demo_000.pkl")
    cfg = SynthConfig(
        frames=300, persons=2, camera="follow", resolution=(640, 480), seed=7, split="test", images=False, prefix="demo"
    )
    plan = plan_sequence(open_model, cfg, 0)
    # to the last bits the arithmetic depends on the numpy build (numpy 2.4.6 against the one the
    # demo was made with: 1e-15 m in the camera poses, 2e-13 px in the 2D keypoints)
    np.testing.assert_allclose(plan.seq.poses, committed.poses, rtol=0, atol=1e-12)
    np.testing.assert_allclose(plan.seq.cam_poses, committed.cam_poses, rtol=0, atol=1e-12)
    np.testing.assert_allclose(plan.seq.poses2d, committed.poses2d, rtol=0, atol=1e-9)
    assert (
        "glopro synth --out examples/demo --frames 300 --persons 2 --camera follow --resolution 640x480 --seed 7 --split test --prefix demo --no-images"
        in (root.parent / "README.md").read_text()
    )


def test_a_crowd_of_eight_is_placed_without_collisions(open_model):
    from glopro_cli.synth.motion import generate_people

    people = generate_people(open_model, 8, 60, np.random.default_rng(4242))
    assert len(people) == 8
    for i, p in enumerate(people):
        for q in people[i + 1 :]:
            assert np.linalg.norm((p.r_WH - q.r_WH)[:, [0, 2]], axis=1).min() >= 0.9
