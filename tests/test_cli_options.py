"""Options shared by several commands are checked in one place (glopro_cli/options.py,
glopro_cli/config.py): the values a user can type work, the others are one line and exit 2."""

import json

import h5py
import pytest
from helpers import run_cli


def _one_line(r, *needles):
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = [ln for ln in r.stderr.strip().splitlines() if not ln.startswith("INFO")]
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])


@pytest.mark.parametrize("tiles", ["512", "off"])
def test_track_takes_a_tile_size_or_off(tiles, clip, tmp_path):
    """`--tiles 512` used to reach the detector as a string and be refused there."""
    out = tmp_path / "t.h5"
    r = run_cli(
        "track",
        clip / "video.mp4",
        "--poses",
        clip / "traj.txt",
        "--intrinsics",
        clip / "intrinsics.json",
        "--tiles",
        tiles,
        "-o",
        out,
    )
    assert r.returncode == 0, r.stderr
    with h5py.File(out) as f:
        assert json.loads(f.attrs["config"])["track"]["tiles"] == (int(tiles) if tiles.isdigit() else tiles)
        assert len(f["frames/timestamp"]) == 72


@pytest.mark.parametrize(
    "args, needles",
    [
        (["--tiles", "12"], ["--tiles", "at least 32"]),
        (["--tiles", "big"], ["--tiles", "auto, off or a tile side"]),
        (["--image-model", "vit"], ["--image-model", "lift", "hmr"]),
        (["--device", "tpu"], ["--device", "expected cpu, cuda"]),
    ],
)
def test_bad_shared_option_values_are_one_line(args, needles, clip, tmp_path):
    r = run_cli("track", clip / "video.mp4", "--intrinsics", clip / "intrinsics.json", *args, "-o", tmp_path / "t.h5")
    _one_line(r, *needles)
    assert not (tmp_path / "t.h5").exists()


def test_nested_set_overrides_resolve():
    r = run_cli("train", "--set", "model.motion.history=8", "--set", "epochs=2", "--print-config")
    assert r.returncode == 0, r.stderr
    cfg = json.loads(r.stdout)
    assert cfg["model"]["motion"]["history"] == 8 and cfg["epochs"] == 2
    assert cfg["model"]["image"]["kind"] == "lift"  # the rest keeps its defaults


def test_bundled_configs_resolve_from_any_directory(tmp_path):
    # run outside the repository: the default config and `-c hmr` are the package's own
    r = run_cli("train", "--print-config", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["model"]["image"]["kind"] == "lift"
    r = run_cli("train", "-c", "hmr", "--print-config", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["model"]["image"]["kind"] == "hmr"
    _one_line(run_cli("train", "-c", "nonesuch", "--print-config", cwd=tmp_path), "nonesuch", "cannot read training config")


@pytest.mark.parametrize(
    "item, needles",
    [
        ("model.motion.histroy=8", ["unknown config key model.motion.histroy", "did you mean model.motion.history"]),
        ("model.motoin.history=8", ["unknown config key model.motoin", "did you mean model.motion"]),
        ("epochs=two", ["epochs expects int"]),
        ("model=3", ["model must be a table"]),
        ("=3", ["--set expects key=value"]),
    ],
)
def test_bad_set_overrides_are_one_line(item, needles):
    _one_line(run_cli("train", "--set", item, "--print-config"), *needles)


def test_unknown_nested_toml_key_is_one_line(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('stage = "motion"\n[model.motion]\nhistory = 4\nlayrs = 2\n')
    _one_line(run_cli("train", "-c", cfg, "--print-config"), str(cfg), "model.motion.layrs", "did you mean model.motion.layers")


@pytest.mark.parametrize("option", ["--stage", "--dataset", "--prepare"])
def test_train_enums_refuse_unknown_values(option):
    _one_line(run_cli("train", option, "nonsense", "--print-config"), option)


def test_version_prints_and_exits_zero():
    r = run_cli("--version")
    assert r.returncode == 0 and r.stdout.strip()
