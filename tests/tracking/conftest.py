"""A short synthetic clip with GT-derived detections; person 0's detections are removed for 12
frames (an occlusion the tracker must bridge with its motion model)."""

import pytest

from glopro_cli.detect.json_io import write_detections
from glopro_cli.detect.sources import ThreeDPWSource
from glopro_cli.io.threedpw import read_3dpw
from glopro_cli.synth.scene import SynthConfig, make_sequence

GAP = range(30, 42)


@pytest.fixture(scope="session")
def clip(tmp_path_factory, open_model):
    out = tmp_path_factory.mktemp("clip")
    cfg = SynthConfig(frames=72, persons=2, camera="handheld", resolution=(320, 240), seed=11, images=False,
                      occluders=0, split="test")  # fmt: skip
    make_sequence(open_model, cfg, 0, out, single=True)
    seq = read_3dpw(out / "sequenceFiles/test/synth_000.pkl")
    src = ThreeDPWSource(seq)
    frames = {}
    for k in range(seq.n_frames):
        dets = src(k)
        frames[k] = [d for d in dets if not (d.person == 0 and k in GAP)]
    write_detections(out / "dets.json", frames, 320, 240)
    return out
