"""`glopro bench`: per-stage latency and memory of the pipeline, the sampling alternative for
uncertainty, and how cost grows with people and frames — all measured in one run, so compare
the ratios (these machines are noisy)."""

from __future__ import annotations

import resource
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from ..body.model import load_body_model
from ..body.propagation import monte_carlo, propagate_joints, propagate_vertices
from ..errors import GloProError
from ..models.checkpoint import load_checkpoint
from ..models.inputs import lift_input


def median_ms(fn, repeats: int) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1000 * statistics.median(ts)


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _gt_clip(body, frames: int, persons: int, seed: int = 0):
    """A synthetic scene's ground truth (no rendering): intrinsics, T_WC and per-frame
    detections made from the GT 2D keypoints."""
    from ..detect.sources import ThreeDPWSource
    from ..synth.scene import SynthConfig, plan_sequence

    cfg = SynthConfig(frames=frames, persons=persons, camera="handheld", resolution=(1280, 720), seed=seed, occluders=0)
    plan = plan_sequence(body, cfg, 0)
    src = ThreeDPWSource(plan.seq)
    return plan.K, plan.T_WC, [src(k) for k in range(frames)]


def _tracker_seconds(model, body, K, T_WC, dets, block: int = 100) -> tuple[float, list[float]]:
    """Total seconds of the tracker over the clip and the seconds of each ``block`` frames."""
    from ..tracking.tracker import Tracker

    tr = Tracker(model, body, K)
    blocks = []
    t0 = tb = time.perf_counter()
    for k, d in enumerate(dets):
        tr.step(k, d, T_WC[k])
        if (k + 1) % block == 0:
            now = time.perf_counter()
            blocks.append(now - tb)
            tb = now
    return time.perf_counter() - t0, blocks


_MEMORY_PROBE = """
import resource, sys, torch
torch.set_num_threads(1)
from glopro_cli.body.model import load_body_model
from glopro_cli.body.lbs import skin
from glopro_cli.body.propagation import monte_carlo, propagate_vertices
from glopro_cli.body.state import BodyState
body = load_body_model()
s = BodyState.neutral(1, depth=3.0)
var = torch.full((1, 85), 1e-3)
skin(body, s)  # warm-up: libraries and the model's tensors loaded before the baseline


def status_kb(key):
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith(key + ":"))


try:  # Linux: reset the peak-RSS mark (ru_maxrss keeps the parent's peak across exec)
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
    base, peak = status_kb("VmRSS"), lambda: status_kb("VmHWM")
except OSError:
    base, peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
if sys.argv[1] == "linear":
    propagate_vertices(body, s, var)
else:
    monte_carlo(body, s, var, int(sys.argv[2]), what="mesh", chunk=256)
print(max(peak() - base, 0) / 1024)
"""


def _extra_peak_mb(kind: str, samples: int) -> float:
    """Peak RSS growth (MB) of one full-mesh propagation, linear or by sampling, in a fresh process."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", _MEMORY_PROBE, kind, str(samples)], capture_output=True, text=True)
    return float(r.stdout.strip()) if r.returncode == 0 else float("nan")


def run_bench(weights: Path, video: Path | None = None, repeats: int = 30, samples: int = 4096, log=lambda m: None) -> dict:
    """Every stage's speed and memory, in one run (compare ratios within it)."""
    torch.set_flush_denormal(True)
    torch.set_num_threads(1)  # as `glopro track` runs
    body = load_body_model()
    model, _ = load_checkpoint(weights)
    model.eval()
    video = video or Path(__file__).resolve().parents[2] / "examples" / "demo" / "video.mp4"
    if not video.is_file():
        raise GloProError("benchmark video not found", video)
    out: dict = {"threads": torch.get_num_threads(), "weights": weights.name}
    log("decode + detection")
    out.update(_bench_decode_detect(video))
    log("models and propagation")
    per_person, d, g, T_WC = _bench_models(model, body, repeats)
    out.update(per_person)
    log(f"sampling baseline ({samples} samples)")
    out.update(_bench_sampling(body, g, samples, out["propagate_mesh_ms_per_person"]))
    out.update(_bench_hdf5(body, d, g, T_WC))
    log("scaling")
    out.update(_bench_scaling(model, body))
    log("end to end")
    out.update(_bench_end_to_end(video, weights))
    log(f"crowded clip ({CROWD['persons']} people, {CROWD['resolution'][0]}x{CROWD['resolution'][1]}, rendered)")
    out.update({f"crowd_{k}": v for k, v in _bench_crowd(weights, body).items()})
    out["peak_rss_MB"] = _peak_rss_mb()
    return out


def _bench_decode_detect(video: Path) -> dict:
    """Decoding, the BlazePose detector per frame and the landmark model per person."""
    from ..detect.blazepose import BlazePose
    from ..io import video as video_io

    t0 = time.perf_counter()
    images = [img for k, _, img in video_io.frames(video) if k < 60]
    out = {"decode_ms_per_frame": 1000 * (time.perf_counter() - t0) / len(images)}
    det = BlazePose(track_rois=False)
    det_times, lm_times = [], []
    for img in images[::6]:
        t0 = time.perf_counter()
        det.detect(img)
        det_times.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        found = det(img)
        lm_times.append((time.perf_counter() - t0 - det_times[-1]) / max(len(found), 1))
    out["detection_ms_per_frame"] = 1000 * statistics.median(det_times)
    out["landmarks_ms_per_person"] = 1000 * max(statistics.median(lm_times), 0.0)
    return out


@torch.inference_mode()
def _bench_models(model, body, repeats: int):
    """GloPro's own per-person work: virtual-camera input, image model, motion model, fusion,
    propagation. Returns the timings, a detection, its image prior and the clip's poses."""
    K, T_WC, dets = _gt_clip(body, 12, 1)
    d = next(x for x in dets if x)[0]
    kp, cov, conf, box = (
        d.keypoints[None, :, :2],
        d.kp_cov[None] + 1e-3 * np.eye(2),
        (d.keypoints[:, 2] * d.presence)[None],
        d.bbox[None],
    )
    from ..body.lbs import skin

    out = {}
    obs = lift_input(kp, cov, conf, box, K)
    out["lift_input_ms_per_person"] = median_ms(lambda: lift_input(kp, cov, conf, box, K), repeats)
    out["image_model_ms_per_person"] = median_ms(lambda: model.image_model(obs), repeats)
    g = model.image_model(obs)
    T = torch.as_tensor(T_WC[:5], dtype=torch.float32)
    hist = [g] * 4
    out["motion_model_ms_per_person"] = median_ms(lambda: model.motion_model(hist, T[None, :4], T[4:5]), repeats)
    gm = model.motion_model(hist, T[None, :4], T[4:5])
    out["fusion_ms_per_person"] = median_ms(lambda: model.fusion(g, gm), repeats)
    out["propagate_joints45_ms_per_person"] = median_ms(lambda: propagate_joints(body, g.mean, g.var), repeats)
    out["propagate_mesh_ms_per_person"] = median_ms(lambda: propagate_vertices(body, g.mean, g.var), repeats)
    out["body_forward_mesh_ms"] = median_ms(lambda: skin(body, g.mean), repeats)
    from ..body.footlock import FootLock

    lock, up = FootLock(), -np.asarray(T_WC[0][:3, 1], np.float64)
    # the same mean again and again: a foot that stands, so every call plants and solves the legs
    out["foot_lock_ms_per_person"] = median_ms(lambda: lock.apply(body, g.mean, np.asarray(T_WC[0], np.float64), up), repeats)
    from ..body.smoothing import OrientationSmoother

    heading = OrientationSmoother()
    out["orientation_smoothing_ms_per_person"] = median_ms(
        lambda: heading.apply(g.mean, np.asarray(T_WC[0], np.float64)), repeats
    )
    return out, d, g, T_WC


@torch.inference_mode()
def _bench_sampling(body, g, samples: int, linear_ms: float) -> dict:
    """The ProHMR-style alternative: ``samples`` draws of the same Gaussian, each skinned."""
    t0 = time.perf_counter()
    _, mc_cov = monte_carlo(body, g.mean, g.var, samples, what="mesh", chunk=256)
    out = {"sampling_mesh_ms": 1000 * (time.perf_counter() - t0)}
    _, lin_cov = propagate_vertices(body, g.mean, g.var)
    out["sampling_extra_peak_MB"] = _extra_peak_mb("sampling", samples)
    out["linear_extra_peak_MB"] = _extra_peak_mb("linear", samples)
    tr_lin = torch.diagonal(lin_cov[0], dim1=-2, dim2=-1).sum(-1)
    tr_mc = torch.diagonal(mc_cov, dim1=-2, dim2=-1).sum(-1)
    rel = ((tr_mc - tr_lin).abs() / tr_lin).numpy()
    out["sampling_vs_linear_variance_rel_diff_median"] = float(np.median(rel))
    out["sampling_vs_linear_variance_rel_diff_p95"] = float(np.percentile(rel, 95))
    out["ratio_sampling_to_linear_mesh"] = out["sampling_mesh_ms"] / linear_ms
    return out


def _bench_hdf5(body, d, g, T_WC) -> dict:
    """Encoding and writing 100 track rows, as `track` does at a flush."""
    from ..io.hdf5_tracks import TracksWriter
    from ..io.tracks_codec import encode
    from ..tracking.run import track_rows
    from ..tracking.tracker import FrameResult

    ts = np.arange(200) / 30.0
    rows = [FrameResult(k, True, d.bbox, d.keypoints, g, T_WC[0]) for k in range(100)]
    with tempfile.TemporaryDirectory() as tmp:
        w = TracksWriter(Path(tmp) / "b.h5", {"bench": True})
        t0 = time.perf_counter()
        w.add_rows(0, encode(body, track_rows(rows), ts))
        w.checkpoint(100, {"bench": torch.zeros(1)})
        out = {"hdf5_write_ms_per_row": 1000 * (time.perf_counter() - t0) / 100}
        w.finish(100)
    return out


def _bench_scaling(model, body) -> dict:
    """The tracker on GT detections (no decoding or detection) with 1, 2, 4 people, and 1,000
    frames in one run: linear cost means the total is 10× the first 100 frames' time."""
    out = {}
    for P in (1, 2, 4):
        K, T_WC, dets = _gt_clip(body, 100, P, seed=P)
        s, _ = _tracker_seconds(model, body, K, T_WC, dets)
        out[f"tracker_ms_per_frame_{P}p"] = 1000 * s / 100
    K, T_WC, dets = _gt_clip(body, 1000, 2, seed=7)
    s1000, blocks = _tracker_seconds(model, body, K, T_WC, dets)
    out["tracker_seconds_first_100_frames"] = blocks[0]
    out["tracker_seconds_1000_frames"] = s1000
    out["tracker_seconds_per_100_block"] = [round(b, 3) for b in blocks]
    out["ratio_1000_to_100_frames"] = s1000 / blocks[0]
    return out


def floor_seconds(video: Path, opts) -> tuple[float, int]:
    """Seconds and frames of what `glopro track` cannot do without: decoding the video and the
    detector with its landmark model (``opts``' tiles and people cap, its ROI state reset at
    the same flush boundaries), over the same frames, with none of GloPro's own work."""
    from ..detect.sources import BlazePoseSource, strongest
    from ..io import video as video_io

    src = BlazePoseSource(tiles=opts.tiles, max_people=opts.max_people)
    n = 0
    t0 = time.perf_counter()
    for k, _t, image in video_io.frames(video):
        if k % opts.flush_every == 0:
            src.reset()
        strongest(src(k, image), opts.max_people)
        n += 1
    return time.perf_counter() - t0, n


def _bench_end_to_end(video: Path, weights: Path) -> dict:
    """`glopro track` on the video with the real detector, and the floor under it (decode,
    detector and landmarks alone over the same frames): their ratio is GloPro's own overhead."""
    from ..tracking.run import TrackOptions, run_track

    side = video.parent
    opts = TrackOptions(weights=str(weights))
    seconds, frames = floor_seconds(video, opts)
    with tempfile.TemporaryDirectory() as tmp:
        s = run_track(video, Path(tmp) / "t.h5", side / "intrinsics.json", side / "traj.txt", opts)
    floor_fps = frames / seconds
    return {
        "floor_fps": floor_fps,
        "end_to_end_fps": s["fps"],
        "end_to_end_over_floor": s["fps"] / floor_fps,
        "end_to_end_frames": s["frames"],
        "end_to_end_person_frames_per_s": s["fps"] * (s["observed"] + s["predicted"]) / max(s["frames"], 1),
    }


# the crowded clip: a static camera, 7 people, PAL-sized frames
CROWD = {"persons": 7, "resolution": (768, 576), "frames": 90, "seed": 4242}


def _bench_crowd(weights: Path, body) -> dict:
    """The floor and `glopro track` on a rendered crowded clip (``CROWD``), made in a temporary
    folder with `glopro synth`'s renderer."""
    from ..synth.scene import SynthConfig, make_sequence

    cfg = SynthConfig(
        frames=CROWD["frames"],
        persons=CROWD["persons"],
        camera="static",
        resolution=CROWD["resolution"],
        seed=CROWD["seed"],
        occluders=0,
        images=False,
    )
    with tempfile.TemporaryDirectory() as tmp:
        make_sequence(body, cfg, 0, Path(tmp), single=True)
        res = _bench_end_to_end(Path(tmp) / "video.mp4", weights)
    return {"persons": CROWD["persons"], **res}
