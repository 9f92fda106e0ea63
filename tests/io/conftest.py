"""The io tests' shared run: ``glopro track ... --rrd`` on the test clip, once per session."""

from __future__ import annotations

import pytest
from helpers import track_clip


@pytest.fixture(scope="session")
def tracked(clip, tmp_path_factory):
    """(tracks file, Rerun recording) of the clip, both from one ``glopro track --rrd``."""
    d = tmp_path_factory.mktemp("tracked")
    r = track_clip(clip, d / "tracks.h5", "--rrd", d / "run.rrd")
    assert r.returncode == 0, r.stderr
    return d / "tracks.h5", d / "run.rrd"
