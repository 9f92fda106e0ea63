"""The shared ground, the world root filter's triangulation, and β accumulated over a track."""

import math

import numpy as np
import pytest
import torch

from glopro_cli.errors import GloProError
from glopro_cli.models import root_filter as RF
from glopro_cli.models.filter import FilterConfig, FilterState, step
from glopro_cli.models.gaussian import BodyGaussian
from glopro_cli.models.glopro import GloPro
from glopro_cli.models.ground import GroundConfig, GroundEstimator, parse_plane
from glopro_cli.options import parse_ground


def test_the_ground_converges_to_a_known_plane_from_noisy_feet_with_outliers():
    rng = np.random.default_rng(0)
    n_true = np.array([0.1, 0.98, -0.15])
    n_true /= np.linalg.norm(n_true)
    c_true = -1.3  # the camera 1.3 m above the floor, world origin at the camera
    est = GroundEstimator()
    for k in range(200):  # two people walking, plus one on stairs now and then
        feet, ups = [], []
        for _person in range(2):
            x = rng.uniform(-4, 4, 3)
            x -= (x @ n_true - c_true) * n_true  # on the plane
            feet.append(x + rng.normal(0, 0.05, 3))
            ups.append(n_true + rng.normal(0, 0.08, 3))
        if k % 7 == 0:
            feet.append(rng.uniform(-4, 4, 3) + n_true * rng.uniform(0.5, 2.0))  # an outlier (stairs, a bad body)
            ups.append(rng.normal(0, 1, 3))
        est.add(np.array(ups), np.array(feet))
    plane = est.plane
    assert plane is not None
    angle = math.degrees(math.acos(min(1.0, float(plane.normal.numpy() @ n_true))))
    assert angle < 2.0
    assert abs(plane.offset - c_true) < 0.02
    assert plane.sigma < 0.02


def test_a_known_up_direction_is_the_normal_and_only_the_height_is_estimated():
    rng = np.random.default_rng(2)
    up = parse_ground("up:-z")  # a z-down world frame: up is -z
    assert up.normal == (0.0, 0.0, -1.0) and up.text == "up:0,0,-1"
    est, free = GroundEstimator(GroundConfig(up=up.normal)), GroundEstimator()
    for _ in range(100):  # the bodies lean 6 degrees the same way (the image model's bias)
        lean = np.array([np.sin(np.radians(6)), 0.0, -np.cos(np.radians(6))])
        ups = lean + rng.normal(0, 0.03, (2, 3))
        # two people standing close (too little spread for a plane fit), the floor at z = 1.4
        feet = np.c_[rng.uniform(-0.3, 0.3, (2, 2)), 1.4 + rng.normal(0, 0.03, 2)]
        est.add(ups, feet)
        free.add(ups, feet)
    np.testing.assert_allclose(est.plane.normal.numpy(), [0, 0, -1])
    est.add_camera(np.eye(3))  # the camera's rows are not kept where the normal is known
    assert not est.cam_x
    assert abs(est.plane.offset - (-1.4)) < 0.02
    assert abs(est.plane.normal_sigma - np.radians(GroundConfig().up_sigma_deg)) < 1e-12
    free_tilt = math.degrees(math.acos(float(free.plane.normal.numpy() @ [0, 0, -1])))
    assert free_tilt > 3.0  # without it, the lean tilts the plane
    for bad in ("up:w", "up:0,0,0", "up:1,2"):
        with pytest.raises(GloProError, match="up:AXIS"):
            parse_ground(bad)


def _tilt_deg(plane, n_true) -> float:
    return math.degrees(math.acos(min(1.0, abs(float(plane.normal.numpy() @ n_true)))))


def _leaning_people(est_list, rng, lean_axis, cameras):
    """100 frames of two people standing close on y = 0 whose up axes lean 6° about
    ``lean_axis`` (the image model's bias), seen by cameras with the rotations ``cameras(k)``."""
    from scipy.spatial.transform import Rotation

    lean = Rotation.from_rotvec(np.radians(6) * np.asarray(lean_axis, float)).apply([0.0, 1.0, 0.0])
    for k in range(100):
        ups = lean + rng.normal(0, 0.02, (2, 3))
        feet = np.c_[rng.uniform(-0.3, 0.3, 2), rng.normal(0, 0.02, 2), rng.uniform(-0.3, 0.3, 2)]
        for est in est_list:
            if cameras is not None and est is not est_list[-1]:
                est.add_camera(cameras(k))
            est.add(ups, feet)


def test_level_cameras_take_the_lean_out_of_the_normal():
    from scipy.spatial.transform import Rotation

    y = np.array([0.0, 1.0, 0.0])
    # a camera turning about the vertical (orbiting): its x axes span the floor's plane
    orbit = lambda k: Rotation.from_rotvec([0.0, 0.02 * k, 0.0]).as_matrix()  # noqa: E731
    est, free = GroundEstimator(), GroundEstimator()
    _leaning_people([est, free], np.random.default_rng(3), [0, 0, 1], orbit)
    assert _tilt_deg(free.plane, y) > 4.0  # the bodies' lean tilts the plane
    # the prior's weight: mean x xᵀ is ½ on the floor's axes, so σ 3°·√2 against the bodies' 8°
    assert _tilt_deg(est.plane, y) < 2.0
    assert len(est.state_dict()["cam_x"]) == 100
    # a still camera looking along z: it fixes the tilt about its viewing direction (a lean
    # sideways, about z), not the tilt towards it (about x)
    still = lambda k: np.eye(3)  # noqa: E731
    side, towards = GroundEstimator(), GroundEstimator()
    _leaning_people([side, GroundEstimator()], np.random.default_rng(4), [0, 0, 1], still)
    _leaning_people([towards, GroundEstimator()], np.random.default_rng(4), [1, 0, 0], still)
    assert _tilt_deg(side.plane, y) < 1.5
    assert _tilt_deg(towards.plane, y) > 4.0
    # a camera rolled 20° (a tilted mount): its rows are not level, the bodies' normal stands
    rolled = lambda k: Rotation.from_rotvec([0.0, 0.0, np.radians(20)]).as_matrix()  # noqa: E731
    est, free = GroundEstimator(), GroundEstimator()
    _leaning_people([est, free], np.random.default_rng(5), [0, 0, 1], rolled)
    np.testing.assert_allclose(est.plane.normal.numpy(), free.plane.normal.numpy())
    restored = GroundEstimator()
    restored.load_state_dict(est.state_dict())
    np.testing.assert_allclose(restored.plane.normal.numpy(), est.plane.normal.numpy())


def test_a_level_camera_keeps_the_floor_sure_far_out_where_its_rows_fix_the_tilt():
    # a still camera looking along z: its rows (x) fix the floor's tilt about z, so the
    # height stays sure far out along x; along z (the tilt towards the camera) only the bodies'
    # normal σ holds, as without the camera
    cam, free = GroundEstimator(), GroundEstimator()
    _leaning_people([cam, free], np.random.default_rng(7), [0, 0, 1], lambda k: np.eye(3))
    far_x = cam.plane.centre[None] + torch.tensor([[6.0, 0.0, 0.0]], dtype=torch.float64)
    far_z = cam.plane.centre[None] + torch.tensor([[0.0, 0.0, 6.0]], dtype=torch.float64)
    s_x, s_z = float(cam.plane.sigma_at(far_x)[0]), float(cam.plane.sigma_at(far_z)[0])
    free_x = float(free.plane.sigma_at(far_x)[0])
    assert cam.plane.normal_cov is not None and free.plane.normal_cov is None
    # σ 3° roll against the bodies' 8°: the combined σ about z is 2.8°, 0.29 m at 6 m (0.83 m at 8°)
    assert s_x < 0.35 < 0.6 < s_z
    assert s_x < 0.5 * free_x
    assert abs(s_z - free_x) < 0.1 * free_x
    # the plane moved to another origin keeps its per-direction σ
    moved = cam.plane.shifted(np.array([1.0, 2.0, 3.0]))
    assert torch.equal(moved.normal_cov, cam.plane.normal_cov)


def test_an_estimated_plane_is_less_sure_of_its_height_far_from_the_feet_it_saw():
    rng = np.random.default_rng(1)
    est = GroundEstimator()
    for _ in range(100):  # one person's feet within 1 m of the origin, on y = 0
        est.add(rng.normal([0, 1, 0], 0.05, (1, 3)), np.array([[rng.uniform(-1, 1), rng.normal(0, 0.02), rng.uniform(-1, 1)]]))
    plane = est.plane
    near, far = plane.sigma_at(torch.tensor([[0.5, 0.0, 0.0], [0.0, 0.0, 8.0]], dtype=torch.float64))
    assert float(near) < 0.1
    assert float(far) > 2 * float(near)  # a normal off by a few degrees: decimetres at 8 m
    assert (
        abs(float(plane.shifted(np.array([0.0, 0.0, 8.0])).sigma_at(torch.zeros(1, 3, dtype=torch.float64))) - float(far)) < 1e-9
    )


def test_a_given_plane_parses_and_moves_with_the_origin():
    p = parse_plane("0,2,0,-2")  # 2y - 2 = 0: the floor at y = 1
    np.testing.assert_allclose(p.normal.numpy(), [0, 1, 0])
    assert abs(p.offset - 1.0) < 1e-12
    assert abs(p.shifted(np.array([5.0, 3.0, 0.0])).offset - (-2.0)) < 1e-12


def _track_depth_sigma(camera_speed: float, frames: int = 60) -> tuple[float, float]:
    """A person standing 5 m ahead (the motion model says so: zero displacement), seen by a
    camera moving sideways at ``camera_speed`` m/frame: the depth σ along the last view's ray
    after the first frame and after ``frames``."""
    cfg = RF.RootFilterConfig()
    p = torch.tensor([0.0, 0.0, 5.0])
    var = torch.tensor([[0.02**2, 0.02**2, 0.5**2]])
    b, first = None, None
    for k in range(frames):
        T = torch.eye(4)[None].clone()
        T[0, 0, 3] = camera_speed * k
        r_C = (p - T[0, :3, 3])[None]
        if b is None:
            b = RF.birth(r_C, var, T, cfg)
        else:
            b, _ = RF.velocity_measurement(RF.predict(b, cfg), torch.zeros(1, 3), torch.tensor([True]), cfg)
            b, _ = RF.image_measurement(b, r_C, var, T, torch.tensor([True]), cfg)
        rc, cov = RF.in_camera(b, T)
        u = rc[0] / rc[0].norm()
        sigma = float(u @ cov[0] @ u) ** 0.5
        first = sigma if first is None else first
    return first, sigma


def test_triangulation_narrows_depth_when_the_camera_moves_sideways_and_not_when_it_stands_still():
    first, still = _track_depth_sigma(0.0)
    _, moving = _track_depth_sigma(0.06)
    assert still > 0.8 * first  # one place: the image's depth bias cannot be averaged away
    assert moving < 0.5 * still  # rays from places 3.5 m apart intersect


def test_the_ground_fixes_the_depth_of_a_person_too_far_along_the_ray():
    cfg = RF.RootFilterConfig(sole_clearance=0.0)  # the posture's sole is the true one here
    T = torch.eye(4)[None]
    r_true = torch.tensor([[0.0, 1.0, 5.0]])  # the camera at 1.9 m, y down; the pelvis 0.9 m above the floor
    r_C = r_true * 1.12  # the image prior: 12 % too far, frame after frame
    var = torch.tensor([[0.02**2, 0.02**2, 0.6**2]])
    floor = parse_plane("0,-1,0,1.9")  # y = 1.9, normal up (−y)
    foot = torch.tensor([[0.0, 0.9, 0.0]]) * 1.12  # the lowest sole point below the pelvis, at the image's scale
    b = RF.birth(r_C, var, T, cfg)
    for _ in range(20):
        b, _ = RF.ground_measurement(b, foot, floor, torch.tensor([True]), cfg)
        b, _ = RF.image_measurement(RF.predict(b, cfg), r_C, var, T, torch.tensor([True]), cfg)
    b, _ = RF.ground_measurement(b, foot, floor, torch.tensor([True]), cfg)
    err = (RF.in_camera(b, T)[0] - r_true).norm()
    assert err < 0.15 * (r_C - r_true).norm()
    assert abs(float(b.x[0, 6]) - 0.12) < 0.03  # the image's depth bias, learned


def _depth_error_with_short_legs(clearance: float) -> float:
    """A person 5 m ahead whose estimated posture holds the lowest sole 5 cm short of the true
    one (legs less extended than they are); the image's depth is right. The depth error (m)
    after 20 frames with the known floor."""
    cfg = RF.RootFilterConfig(sole_clearance=clearance)
    T = torch.eye(4)[None]
    r_true = torch.tensor([[0.0, 1.0, 5.0]])  # the camera at 1.9 m, y down; the pelvis 0.9 m above the floor
    var = torch.tensor([[0.02**2, 0.02**2, 0.6**2]])
    floor = parse_plane("0,-1,0,1.9")
    foot = torch.tensor([[0.0, 0.85, 0.0]])  # the estimated sole: 0.85 m below the pelvis, the true one 0.9
    b = RF.birth(r_true, var, T, cfg)
    for _ in range(20):
        b, _ = RF.ground_measurement(b, foot, floor, torch.tensor([True]), cfg)
        b, _ = RF.image_measurement(RF.predict(b, cfg), r_true, var, T, torch.tensor([True]), cfg)
    b, _ = RF.ground_measurement(b, foot, floor, torch.tensor([True]), cfg)
    return float((RF.in_camera(b, T)[0] - r_true).norm())


def test_the_sole_clearance_keeps_short_estimated_legs_from_pushing_a_person_away():
    biased, corrected = _depth_error_with_short_legs(0.0), _depth_error_with_short_legs(0.05)
    assert biased > 0.1  # 5 cm too low on a ray that drops 0.9 m over 5 m: up to 0.28 m too far
    assert corrected < 0.1 * biased


def test_beta_variance_shrinks_over_a_track():
    torch.manual_seed(0)
    model = GloPro().eval()
    cfg = FilterConfig()
    state = FilterState.empty(1, model.cfg.motion.history)
    T = torch.eye(4)[None]
    var_beta = []
    from glopro_cli.body.state import BodyState

    for k in range(12):
        xi_I = BodyGaussian(BodyState.neutral(1, depth=4.0), torch.full((1, 85), math.log(0.05**2)))
        xi_I.mean.betas[:] = torch.randn(1, 10) * 0.3  # each frame's image guesses the shape anew
        observed = torch.tensor([k % 4 != 3])  # every 4th frame unseen
        with torch.no_grad():
            post, valid, state = step(model, state, xi_I if observed[0] else None, observed, T, cfg)
        var_beta.append(float(post.var[0, :10].mean()))
    assert all(b <= a * (1 + 1e-6) for a, b in zip(var_beta, var_beta[1:]))
    assert var_beta[-1] < 0.2 * var_beta[0]


def test_an_unseen_person_s_velocity_fades_faster_than_a_seen_one_s():
    cfg = RF.RootFilterConfig()
    assert 0 < cfg.gap_velocity_tau < cfg.velocity_tau
    b = RF.birth(torch.tensor([[0.0, 0.0, 5.0]] * 2), torch.full((2, 3), 0.04), torch.eye(4).expand(2, 4, 4), cfg)
    b.x[:, 3:6] = torch.tensor([0.03, 0.0, 0.01])
    out = RF.predict(b, cfg, unseen=torch.tensor([False, True]))
    torch.testing.assert_close(out.x[0, 3:6], b.x[0, 3:6] * math.exp(-1 / cfg.velocity_tau))
    torch.testing.assert_close(out.x[1, 3:6], b.x[1, 3:6] * math.exp(-1 / cfg.gap_velocity_tau))
    torch.testing.assert_close(out.x[:, :3], b.x[:, :3] + b.x[:, 3:6])  # both moved by the old velocity
    torch.testing.assert_close(RF.predict(b, cfg).x, RF.predict(b, cfg, unseen=torch.tensor([False, False])).x)


def test_in_a_gap_only_the_velocity_along_the_viewing_ray_fades_fast():
    cfg = RF.RootFilterConfig()
    assert cfg.gap_along_ray
    b = RF.birth(torch.tensor([[0.0, 0.0, 5.0]]), torch.full((1, 3), 0.04), torch.eye(4)[None], cfg)
    b.x[0, 3:6] = torch.tensor([0.03, 0.0, 0.02])  # across the ray (x) and along it (z, the camera at the origin)
    out = RF.predict(b, cfg, unseen=torch.tensor([True]), eye_W=torch.zeros(1, 3))
    torch.testing.assert_close(float(out.x[0, 3]), 0.03 * math.exp(-1 / cfg.velocity_tau))
    torch.testing.assert_close(float(out.x[0, 5]), 0.02 * math.exp(-1 / cfg.gap_velocity_tau))
    seen = RF.predict(b, cfg, unseen=torch.tensor([False]), eye_W=torch.zeros(1, 3))
    torch.testing.assert_close(seen.x[0, 3:6], b.x[0, 3:6] * math.exp(-1 / cfg.velocity_tau))
