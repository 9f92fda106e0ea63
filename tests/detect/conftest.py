"""Fixtures for the detector tests: the BlazePose models fetched once per session through the
project's own fetch code (from PyPI) into a cache folder, and a detector on them."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from glopro_cli.detect.fetch import fetch_models


@pytest.fixture(scope="session")
def model_dir(tmp_path_factory) -> Path:
    # reuse a cache the developer points at; otherwise fetch into the session's temporary folder
    cache = os.environ.get("GLOPRO_CACHE")
    base = Path(cache) if cache else tmp_path_factory.mktemp("glopro-cache")
    return fetch_models(base / "models")


@pytest.fixture(scope="session")
def cache_env(model_dir) -> dict:
    """Environment for CLI subprocesses that finds the fetched models."""
    return {**os.environ, "GLOPRO_CACHE": str(model_dir.parent)}


@pytest.fixture(scope="session")
def detector(model_dir):
    from glopro_cli.detect.blazepose import BlazePose

    return BlazePose(track_rois=False, model_dir=model_dir)
