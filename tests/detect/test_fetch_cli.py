import json

import cv2
import numpy as np
import pytest
from helpers import run_cli

from glopro_cli.detect.fetch import MODELS, ensure_models, fetch_models, model_status
from glopro_cli.detect.json_io import read_detections
from glopro_cli.errors import GloProError


def test_fetched_models_have_the_pinned_sha256(model_dir):
    rows = model_status(model_dir)
    assert [r["name"] for r in rows] == [m.name for m in MODELS]
    assert all(r["present"] and r["sha256_ok"] for r in rows)
    assert [r["size"] for r in rows] == [m.size for m in MODELS]
    assert not list(model_dir.glob("*.whl")) and not list(model_dir.glob("*.part"))


def test_a_corrupted_model_is_an_error_telling_what_to_run(model_dir, tmp_path):
    d = tmp_path / "models"
    d.mkdir()
    for m in MODELS:
        (d / m.name).write_bytes((model_dir / m.name).read_bytes())
    (d / MODELS[1].name).write_bytes(b"not a model")
    with pytest.raises(GloProError) as e:
        ensure_models(d)
    assert "glopro models fetch" in str(e.value) and MODELS[1].name in str(e.value)


def test_an_offline_fetch_is_a_one_line_error(tmp_path, monkeypatch):
    monkeypatch.setenv("PIP_NO_INDEX", "1")  # pip may not reach any index: as if offline
    monkeypatch.setenv("PIP_FIND_LINKS", "")
    with pytest.raises(GloProError) as e:
        fetch_models(tmp_path / "models")
    assert "glopro models fetch" in str(e.value) and "\n" not in str(e.value)
    assert not list((tmp_path / "models").glob("*"))


def test_models_list_reports_cached_files(cache_env):
    r = run_cli("models", "list", "--json", env=cache_env)
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    assert all(row["sha256_ok"] for row in rows)


@pytest.fixture(scope="module")
def short_clip(tmp_path_factory, open_model):
    from detect_scenes import wide_shot

    img, _, _ = wide_shot(open_model, n_people=2, size=(320, 240), person_px=100, seed=4)
    path = tmp_path_factory.mktemp("clip") / "clip.mp4"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (320, 240))
    for k in range(5):
        w.write(np.ascontiguousarray(np.roll(img, 2 * k, axis=1)[..., ::-1]))
    w.release()
    return path


def test_detect_writes_valid_json_for_a_short_clip(short_clip, cache_env, tmp_path):
    out = tmp_path / "dets.json"
    r = run_cli("detect", short_clip, "-o", out, "--every", "2", env=cache_env)
    assert r.returncode == 0, r.stderr
    assert r.stdout == ""  # results go to the file, progress to stderr
    header, frames = read_detections(out)
    assert header["width"] == 320 and header["height"] == 240 and header["video"] == "clip.mp4"
    assert sorted(frames) == [0, 2, 4]  # --every 2: the others are absent
    assert all(1 <= len(v) <= 2 for v in frames.values())  # the two people, one at the edge


def test_detect_rejects_an_unreadable_video(tmp_path, cache_env):
    bad = tmp_path / "bad.mp4"
    bad.write_text("not a video")
    r = run_cli("detect", bad, "-o", tmp_path / "o.json", env=cache_env)
    assert r.returncode == 2 and "bad.mp4" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "o.json").exists()
    r = run_cli("detect", tmp_path / "missing.mp4", "-o", tmp_path / "o.json", env=cache_env)
    assert r.returncode == 2 and "video not found" in r.stderr  # the one decoder's message (io.video.probe)
    r = run_cli("detect", bad, "-o", tmp_path / "o.json", "--tiles", "lots", env=cache_env)
    assert r.returncode == 2 and "--tiles" in r.stderr
