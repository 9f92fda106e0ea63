import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from glopro_cli.detect.crops import BOX_SCALE, CROP_SIZE, _apply_h, crop_geometry, make_crop
from glopro_cli.detect.detection import Detection
from glopro_cli.errors import GloProError
from glopro_cli.geometry.camera import Intrinsics, project

K = Intrinsics(fx=600.0, fy=605.0, cx=322.0, cy=238.0, width=640, height=480)


def _detection(points_px: np.ndarray) -> Detection:
    lo, hi = points_px.min(0), points_px.max(0)
    kps = np.concatenate([points_px, np.ones((len(points_px), 1))], 1)
    return Detection(
        np.concatenate([lo, hi]), 0.9, kps, np.ones(len(points_px)), np.tile(np.eye(2) * 4.0, (len(points_px), 1, 1))
    )


def _person_points(rng, centre_C: np.ndarray) -> np.ndarray:
    return centre_C + rng.uniform([-0.3, -0.9, -0.2], [0.3, 0.9, 0.2], (33, 3))


@settings(max_examples=40, deadline=None)
@given(st.floats(-2.0, 2.0), st.floats(-1.2, 1.2), st.floats(3.0, 15.0), st.integers(0, 10_000))
def test_a_3d_point_keeps_its_ray_through_the_virtual_camera(x, y, z, seed):
    rng = np.random.default_rng(seed)
    p_C = _person_points(rng, np.array([x, y, z]))
    uv = project(torch.as_tensor(p_C), K.K_torch(torch.float64)).numpy()
    g = crop_geometry(
        K,
        np.concatenate([uv.min(0), uv.max(0)])[None],
        np.concatenate([uv, np.ones((33, 1))], 1)[None],
        np.tile(np.eye(2), (1, 33, 1, 1)),
    )
    # the same point seen by the virtual camera V (p_V = R_VC p_C) lands on the re-projected pixel
    p_V = p_C @ g.R_VC[0].T
    uv_V = project(torch.as_tensor(p_V), torch.as_tensor(g.K_V[0])).numpy()
    np.testing.assert_allclose(g.keypoints[0, :, :2], uv_V, atol=1e-6)
    # and the virtual optical axis passes through the box centre's ray
    centre = 0.5 * (uv.min(0) + uv.max(0))
    ray = np.linalg.inv(K.K) @ [centre[0], centre[1], 1.0]
    axis_C = g.R_VC[0].T @ [0, 0, 1]
    np.testing.assert_allclose(axis_C, ray / np.linalg.norm(ray), atol=1e-9)


def test_keypoint_covariance_follows_the_homography_jacobian():
    rng = np.random.default_rng(3)
    H = np.eye(3) + rng.normal(0, 0.05, (3, 3))
    H[2, :2] *= 0.001
    uv = rng.uniform(0, 400, (5, 2))
    _, J = _apply_h(H, uv)
    eps = 1e-4
    for c in range(2):
        d = np.zeros(2)
        d[c] = eps
        num = (_apply_h(H, uv + d)[0] - _apply_h(H, uv - d)[0]) / (2 * eps)
        np.testing.assert_allclose(J[:, :, c], num, rtol=1e-6, atol=1e-8)


def test_the_grown_box_fills_the_crop_at_any_distance():
    rng = np.random.default_rng(4)
    sizes = []
    for z in (3.0, 12.0):
        p_C = _person_points(rng, np.array([1.0, 0.2, z]))
        uv = project(torch.as_tensor(p_C), K.K_torch(torch.float64)).numpy()
        det = _detection(uv)
        g = crop_geometry(K, det.bbox[None], det.keypoints[None], det.kp_cov[None])
        span = g.keypoints[0, :, :2].max(0) - g.keypoints[0, :, :2].min(0)
        sizes.append(span.max())
        assert (g.keypoints[0, :, :2] > 0).all() and (g.keypoints[0, :, :2] < CROP_SIZE).all()
    # the person's larger extent is ~size / 1.2 however far away they stand
    np.testing.assert_allclose(sizes, CROP_SIZE / BOX_SCALE, rtol=0.03)


def test_crop_image_shows_what_the_homography_maps_there():
    img = np.zeros((480, 640, 3), np.uint8)
    img[200:220, 400:420] = (255, 0, 0)  # a red square
    det = _detection(np.array([[380.0, 150.0], [440.0, 300.0]] * 16 + [[410.0, 210.0]]))
    c = make_crop(img, K, det)
    assert c.image.shape == (CROP_SIZE, CROP_SIZE, 3) and c.focal > 0
    ph = c.H @ [409.5, 209.5, 1.0]
    u, v = (ph[:2] / ph[2]).round().astype(int)
    assert tuple(c.image[v, u]) == (255, 0, 0)
    np.testing.assert_allclose(c.K_V, [[c.focal, 0, CROP_SIZE / 2], [0, c.focal, CROP_SIZE / 2], [0, 0, 1]])
    assert (np.linalg.eigvalsh(c.kp_cov) > 0).all()


def test_batched_geometry_matches_single_crops():
    rng = np.random.default_rng(5)
    dets = [_detection(rng.uniform([50, 40], [200, 300], (33, 2)) + off) for off in ([0, 0], [350, 100])]
    img = np.zeros((480, 640, 3), np.uint8)
    g = crop_geometry(
        K, np.stack([d.bbox for d in dets]), np.stack([d.keypoints for d in dets]), np.stack([d.kp_cov for d in dets])
    )
    for i, d in enumerate(dets):
        c = make_crop(img, K, d)
        np.testing.assert_allclose(c.keypoints, g.keypoints[i])
        np.testing.assert_allclose(c.kp_cov, g.kp_cov[i])
        np.testing.assert_allclose(c.R_VC, g.R_VC[i])


def test_distortion_is_undone_before_the_reprojection():
    Kd = Intrinsics(fx=600.0, fy=600.0, cx=320.0, cy=240.0, width=640, height=480, distortion=(-0.2, 0.05, 0, 0, 0))
    import cv2

    p_C = _person_points(np.random.default_rng(6), np.array([1.5, 0.3, 5.0]))
    uv_d, _ = cv2.projectPoints(p_C, np.zeros(3), np.zeros(3), Kd.K, np.array(Kd.distortion))
    uv_d = uv_d.reshape(-1, 2)
    det = _detection(uv_d)
    c = make_crop(np.zeros((480, 640, 3), np.uint8), Kd, det)
    uv_V = project(torch.as_tensor(p_C @ c.R_VC.T), torch.as_tensor(c.K_V)).numpy()
    np.testing.assert_allclose(c.keypoints[:, :2], uv_V, atol=1e-3)


def test_frame_that_does_not_match_the_intrinsics_is_an_error():
    det = _detection(np.array([[10.0, 10.0], [50.0, 90.0]] * 16 + [[20.0, 20.0]]))
    with pytest.raises(GloProError, match="640x480"):
        make_crop(np.zeros((100, 100, 3), np.uint8), K, det)
