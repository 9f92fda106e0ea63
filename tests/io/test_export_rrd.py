"""The Rerun recording read back through the Rerun SDK: entities, the one timeline and its times."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest
from helpers import run_cli

from glopro_cli.errors import GloProError
from glopro_cli.io.hdf5_tracks import read_tracks

# ``tracked`` (tests/io/conftest.py): the tracks file and the recording of glopro track --rrd


def load(path) -> dict:
    """entity path -> {"static": [record batches], "timed": [record batches]} of a .rrd file."""
    from rerun.chunk import RrdReader

    out = defaultdict(lambda: {"static": [], "timed": [], "timelines": set()})
    for chunk in RrdReader(str(path)).store().stream():
        e = out[str(chunk.entity_path)]
        e["static" if chunk.is_static else "timed"].append(chunk.to_record_batch())
        e["timelines"] |= set(chunk.timeline_names)
    return dict(out)


def times_ns(entity: dict) -> np.ndarray:
    return np.sort(np.concatenate([np.asarray(b.column("timestamp").cast("int64")) for b in entity["timed"]]))


def column(entity: dict, name: str, kind: str = "timed") -> list:
    return [v for b in entity[kind] if name in b.schema.names for v in b.column(name).to_pylist()]


def test_recording_has_the_entities_on_the_video_timeline(tracked):
    tracks_file, rrd = tracked
    data = read_tracks(tracks_file)
    rec = load(rrd)
    ids = list(data["tracks"])
    expected = {"/world", "/about", "/world/camera", "/world/camera/image", "/world/camera_path"}
    for tid in ids:
        expected |= {f"/world/tracks/{tid}/{part}" for part in ("mesh", "joints", "sigma")} | {f"/tracks/{tid}/observed"}
    assert expected <= set(rec), expected - set(rec)
    assert set().union(*(e["timelines"] for e in rec.values())) == {"timestamp"}  # one timeline
    ts_ns = np.round(data["frames"]["timestamp"] * 1e9).astype(np.int64)
    # the video frame of every frame, at the file's timestamps
    assert np.array_equal(times_ns(rec["/world/camera/image"]), ts_ns)
    assert any("Pinhole:image_from_camera" in b.schema.names for b in rec["/world/camera/image"]["static"])
    assert "EncodedImage:blob" in rec["/world/camera/image"]["timed"][0].schema.names
    for tid, tr in data["tracks"].items():
        own = ts_ns[tr["frame_index"]]
        assert np.array_equal(times_ns(rec[f"/tracks/{tid}/observed"]), own)
        obs = rec[f"/tracks/{tid}/observed"]
        pairs = sorted(zip(times_ns(obs), [v[0] if isinstance(v, list) else v for v in column(obs, "Scalars:scalars")]))
        assert [bool(v) for _, v in pairs] == list(tr["observed"])
        mesh = rec[f"/world/tracks/{tid}/mesh"]
        assert np.array_equal(times_ns(mesh), own)
        assert column(mesh, "Mesh3D:triangle_indices", "static") and column(mesh, "Mesh3D:vertex_colors")
        joints = column(rec[f"/world/tracks/{tid}/joints"], "Points3D:positions")
        assert len(joints) == len(own) and all(len(j) == 45 for j in joints)
        k = len(own) // 2  # the joints at one frame are the file's world joints
        assert np.allclose(np.array(joints[k]), tr["world/joints"][k], atol=1e-5)
        assert all(len(h) == 45 for h in column(rec[f"/world/tracks/{tid}/sigma"], "Ellipsoids3D:half_sizes"))
    assert "ground-plane" in str(column(rec["/about"], "TextDocument:text", "static"))


def test_export_rrd_without_video_and_refusals(tracked, tmp_path):
    from glopro_cli.io.export_rrd import export_rrd_file

    tracks_file, _ = tracked
    out = tmp_path / "novideo.rrd"
    assert export_rrd_file(tracks_file, out, None, None, None) == len(read_tracks(tracks_file)["tracks"])
    rec = load(out)
    assert not rec["/world/camera/image"]["timed"] and rec["/world/camera/image"]["static"]
    r = run_cli("export", "rrd", tracks_file, "-o", tracks_file)  # the output is the input
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    with pytest.raises(GloProError, match="exists"):
        export_rrd_file(tracks_file, out, None, None, None, overwrite=False)
