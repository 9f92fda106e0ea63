"""Fuzzing of the text parsers: any input either parses or raises GloProError (never another
exception), and valid inputs round-trip."""

import json
import string

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from glopro_cli.errors import GloProError
from glopro_cli.io.intrinsics import read_intrinsics
from glopro_cli.io.tum import read_tum, write_tum

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
number_words = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-5, 5).map(str),
    st.text(string.ascii_letters + string.digits + ".-+e", max_size=6),
)
lines = st.lists(st.lists(number_words, min_size=0, max_size=10).map(" ".join), max_size=8)


def _accepts_or_glopro_error(fn, *args):
    try:
        fn(*args)
    except GloProError as e:
        assert "\n" not in str(e)


@FUZZ
@given(body=st.one_of(lines.map("\n".join), st.text(max_size=300)))
def test_tum_parser_raises_only_glopro_errors(tmp_path, body):
    p = tmp_path / "t.txt"
    p.write_text(body)
    _accepts_or_glopro_error(read_tum, p)


@FUZZ
@given(data=st.binary(max_size=200))
def test_tum_parser_on_binary_garbage(tmp_path, data):
    p = tmp_path / "t.txt"
    p.write_bytes(data)
    _accepts_or_glopro_error(read_tum, p)


@FUZZ
@given(n=st.integers(1, 20), seed=st.integers(0, 1000))
def test_tum_round_trip(tmp_path, n, seed):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    T[:, :3, 3] = rng.normal(size=(n, 3))
    ts = np.cumsum(rng.uniform(0.01, 1.0, n))
    write_tum(tmp_path / "t.txt", ts, T)
    back = read_tum(tmp_path / "t.txt")
    assert np.allclose(back.timestamps, ts) and np.allclose(back.T_WC, T, atol=1e-7)


json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.floats(allow_nan=True), st.integers(-(10**6), 10**6), st.text(max_size=5)),
    lambda c: st.one_of(st.lists(c, max_size=4), st.dictionaries(st.text(max_size=6), c, max_size=4)),
    max_leaves=12,
)
keys = st.sampled_from(["fx", "fy", "cx", "cy", "width", "height", "distortion", "x"])


@FUZZ
@given(obj=st.one_of(json_values, st.dictionaries(keys, json_values, max_size=8)))
def test_intrinsics_parser_raises_only_glopro_errors(tmp_path, obj):
    p = tmp_path / "K.json"
    p.write_text(json.dumps(obj))
    _accepts_or_glopro_error(read_intrinsics, p, (640, 480))


@FUZZ
@given(body=lines.map("\n".join))
def test_intrinsics_matrix_text_raises_only_glopro_errors(tmp_path, body):
    p = tmp_path / "K.txt"
    p.write_text(body)
    _accepts_or_glopro_error(read_intrinsics, p, (640, 480))


person = st.fixed_dictionaries(
    {"bbox": json_values},
    optional={"score": json_values, "keypoints": json_values, "presence": json_values, "kp_cov": json_values},
)
frames = st.lists(
    st.fixed_dictionaries({"frame": json_values, "persons": st.one_of(json_values, st.lists(person, max_size=3))}), max_size=3
)


@FUZZ
@given(
    obj=st.one_of(
        json_values,
        st.fixed_dictionaries(
            {
                "format": st.just("glopro-detections"),
                "version": json_values,
                "width": json_values,
                "height": json_values,
                "frames": frames,
            }
        ),
    )
)
def test_detections_json_parser_raises_only_glopro_errors(tmp_path, obj):
    from glopro_cli.detect.json_io import read_detections

    p = tmp_path / "d.json"
    p.write_text(json.dumps(obj))
    _accepts_or_glopro_error(read_detections, p)
