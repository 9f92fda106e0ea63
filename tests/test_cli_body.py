import json

import numpy as np
import torch
import trimesh
from helpers import numpy_lbs, random_state, run_cli
from typer.testing import CliRunner

from glopro_cli.body.model import default_model_path
from glopro_cli.cli import app
from glopro_cli.io.state_json import state_to_json

runner = CliRunner()


def test_body_info_json_reports_the_open_model():
    r = runner.invoke(app, ["body", "info", "--json"])
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    assert info["joints"] == 45 and info["betas"] == 10 and len(info["sha256"]) == 64


def test_body_pose_matches_an_independent_numpy_lbs(tmp_path):
    s = random_state(1, seed=21)
    state_file = tmp_path / "state.json"
    state_file.write_text(json.dumps(state_to_json(s)))
    out = tmp_path / "mesh.ply"
    r = runner.invoke(app, ["body", "pose", str(state_file), "-o", str(out)])
    assert r.exit_code == 0, r.output
    mesh = trimesh.load(out, process=False)
    with np.load(default_model_path()) as z:
        a = {k: z[k].astype(np.float64) for k in z.files}
    betas = s.betas[0].numpy()
    J0 = a["J_regressor"][0] @ (a["v_template"] + a["shapedirs"] @ betas)
    p = s.to_smpl(torch.as_tensor(J0)[None])
    verts, _ = numpy_lbs(a, betas, p["body_pose"][0].numpy(), p["global_orient"][0].numpy(), p["transl"][0].numpy())
    # PLY stores float32: compare at 1e-5 m
    assert np.abs(np.asarray(mesh.vertices) - verts).max() < 1e-5
    assert len(mesh.faces) == len(a["f"])


def test_bad_model_file_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "SMPL_NEUTRAL.pkl"
    bad.write_bytes(b"\x80\x02cos\nsystem\nq\x00.")
    r = run_cli("body", "info", "--model", bad)
    assert r.returncode == 2
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and "refused" in lines[0]


def test_state_with_a_non_unit_quaternion_is_rejected(tmp_path):
    s = state_to_json(random_state(1, seed=1))
    s["body_pose"][4] = [0.0, 0.0, 0.0, 2.0]
    f = tmp_path / "s.json"
    f.write_text(json.dumps(s))
    r = run_cli("body", "pose", f, "-o", tmp_path / "m.ply")
    assert r.returncode == 2 and "body_pose[4]" in r.stderr
    assert not (tmp_path / "m.ply").exists()
