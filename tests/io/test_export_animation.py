"""BVH and glTF exports read back by independent readers: a BVH parser and glTF skinning written
here from the formats' definitions, checked against the tracks file's world joints."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import rodrigues, run_cli

from glopro_cli.body.joints import SMPL_JOINT_NAMES
from glopro_cli.io.hdf5_tracks import read_tracks


@pytest.fixture(scope="module")
def tracks_file(tracked):
    return tracked[0]


def _axis(axis: str, deg: np.ndarray) -> np.ndarray:
    e = np.zeros((*deg.shape, 3))
    e[..., "XYZ".index(axis)] = np.deg2rad(deg)
    return rodrigues(e)


def parse_bvh(text: str) -> dict:
    """A BVH file -> joints (name, parent, offset, channels), frame time and the motion (N, C)."""
    tokens = text.split()
    i = 0
    joints, stack = [], []

    def take():
        nonlocal i
        i += 1
        return tokens[i - 1]

    assert take() == "HIERARCHY"
    while True:
        t = take()
        if t in ("ROOT", "JOINT"):
            joints.append({"name": take(), "parent": stack[-1] if stack else -1})
            stack.append(len(joints) - 1)
            assert take() == "{" and take() == "OFFSET"
            joints[-1]["offset"] = np.array([float(take()) for _ in range(3)])
            assert take() == "CHANNELS"
            joints[-1]["channels"] = [take() for _ in range(int(take()))]
        elif t == "End":
            assert take() == "Site" and take() == "{" and take() == "OFFSET"
            i += 3
            assert take() == "}"
        elif t == "}":
            stack.pop()
        elif t == "MOTION":
            break
    assert take() == "Frames:"
    n = int(take())
    assert take() == "Frame" and take() == "Time:"
    frame_time = float(take())
    rows = text.split("\n")
    start = next(k for k, r in enumerate(rows) if r.startswith("Frame Time:")) + 1
    motion = np.array([[float(x) for x in r.split()] for r in rows[start : start + n]])
    return {"joints": joints, "frame_time": frame_time, "motion": motion, "header": rows[start - 1]}


def bvh_forward_kinematics(bvh: dict) -> np.ndarray:
    """Global joint positions (N, 24, 3) in SMPL's joint order (the file's is depth-first): a
    joint's translation is its position channels when it has them (else its OFFSET), then its
    rotation channels in the listed order."""
    N = len(bvh["motion"])
    col = 0
    pos = np.zeros((N, len(bvh["joints"]), 3))
    R = np.zeros((N, len(bvh["joints"]), 3, 3))
    for j, jt in enumerate(bvh["joints"]):
        t = np.tile(jt["offset"], (N, 1))
        Rl = np.tile(np.eye(3), (N, 1, 1))
        for ch in jt["channels"]:
            v = bvh["motion"][:, col]
            col += 1
            if ch.endswith("position"):
                t[:, "XYZ".index(ch[0])] = v
            else:
                Rl = Rl @ _axis(ch[0], v)
        p = jt["parent"]
        if p < 0:
            pos[:, j], R[:, j] = t, Rl
        else:
            pos[:, j] = pos[:, p] + (R[:, p] @ t[..., None])[..., 0]
            R[:, j] = R[:, p] @ Rl
    order = [j["name"] for j in bvh["joints"]]
    return pos[:, [order.index(name) for name in SMPL_JOINT_NAMES]]


def test_bvh_forward_kinematics_reproduces_the_world_joints(tracks_file, tmp_path):
    r = run_cli("export", "bvh", tracks_file, "-o", tmp_path / "bvh", "--frame", "world")
    assert r.returncode == 0, r.stderr
    data = read_tracks(tracks_file)
    assert sorted(p.name for p in (tmp_path / "bvh").glob("*.bvh")) == [f"track{t:03d}.bvh" for t in data["tracks"]]
    for tid, tr in data["tracks"].items():
        bvh = parse_bvh((tmp_path / "bvh" / f"track{tid:03d}.bvh").read_text())
        assert len(bvh["joints"]) == 24 and bvh["joints"][0]["name"] == "pelvis"
        assert bvh["frame_time"] == pytest.approx(1 / data["attrs"]["fps"], rel=1e-6)
        assert "metres" in bvh["header"] and len(bvh["motion"]) == len(tr["frame_index"])
        err = np.linalg.norm(bvh_forward_kinematics(bvh) - tr["world/joints"][:, :24], axis=-1)
        assert err.max() < 1e-3, err.max()


def test_bvh_in_the_camera_frame_reproduces_the_camera_joints(tracks_file, tmp_path):
    r = run_cli("export", "bvh", tracks_file, "-o", tmp_path / "bvh", "--frame", "camera")
    assert r.returncode == 0, r.stderr
    data = read_tracks(tracks_file)
    T = data["frames"]["T_WC"]
    for tid, tr in data["tracks"].items():
        bvh = parse_bvh((tmp_path / "bvh" / f"track{tid:03d}.bvh").read_text())
        Tk = T[tr["frame_index"]]
        in_W = np.einsum("nab,njb->nja", Tk[:, :3, :3], bvh_forward_kinematics(bvh)) + Tk[:, None, :3, 3]
        assert np.linalg.norm(in_W - tr["world/joints"][:, :24], axis=-1).max() < 1e-3


def _quat_rotmat(q: np.ndarray) -> np.ndarray:
    x, y, z, w = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - z * w),
            2 * (x * z + y * w),
            2 * (x * y + z * w),
            1 - 2 * (x * x + z * z),
            2 * (y * z - x * w),
            2 * (x * z - y * w),
            2 * (y * z + x * w),
            1 - 2 * (x * x + y * y),
        ],
        -1,
    ).reshape(*q.shape[:-1], 3, 3)


def _accessor(g, i: int) -> np.ndarray:
    """The values (count, width) of accessor ``i`` of a loaded .glb."""
    a = g.accessors[i]
    v = g.bufferViews[a.bufferView]
    dt = {5126: np.float32, 5123: np.uint16, 5125: np.uint32}[a.componentType]
    w = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[a.type]
    return np.frombuffer(g.binary_blob(), dt, a.count * w, v.byteOffset + (a.byteOffset or 0)).reshape(a.count, w)


def _world_vertices(body, fields: dict, T_WC: np.ndarray) -> np.ndarray:
    """The body model's mesh (T,V,3) in W for a track's fields, through the package's LBS."""
    from glopro_cli.body.lbs import skin
    from glopro_cli.io.tracks_codec import decode

    tr = decode(fields, T_WC)
    v = skin(body, tr.state.map(lambda a: a.double())).vertices.numpy()
    return np.einsum("tab,tvb->tva", tr.T_WC[:, :3, :3], v) + tr.T_WC[:, None, :3, 3]


def test_gltf_has_one_skin_of_24_joints_and_one_keyframe_per_row(tracks_file, tmp_path, open_model):
    import pygltflib
    import trimesh

    r = run_cli("export", "gltf", tracks_file, "-o", tmp_path / "glb", "--frame", "world")
    assert r.returncode == 0, r.stderr
    data = read_tracks(tracks_file)
    for tid, tr in data["tracks"].items():
        path = tmp_path / "glb" / f"track{tid:03d}.glb"
        g = pygltflib.GLTF2().load(str(path))
        assert len(g.skins) == 1 and len(g.skins[0].joints) == 24 and len(g.animations) == 1
        anim = g.animations[0]
        T = len(tr["frame_index"])
        assert {g.accessors[s.input].count for s in anim.samplers} == {T}
        scene = trimesh.load(path)
        assert sum(len(m.vertices) for m in scene.geometry.values()) == open_model.n_vertices

        # glTF's own FK from the keyframes: the joint nodes land on the world joints
        trs = {(c.target.node, c.target.path): _accessor(g, anim.samplers[c.sampler].output) for c in anim.channels}
        parent = {k: j for j, n in enumerate(g.nodes) for k in (n.children or [])}
        G = np.zeros((T, 24, 4, 4))
        for j in range(24):  # parents come first in SMPL's order
            L = np.tile(np.eye(4), (T, 1, 1))
            L[:, :3, :3] = _quat_rotmat(trs[(j, "rotation")].astype(np.float64))
            L[:, :3, 3] = trs[(j, "translation")]
            G[:, j] = L if j not in parent else G[:, parent[j]] @ L
        # float32 keyframes of world coordinates near the origin: well under 1 mm
        assert np.linalg.norm(G[:, :, :3, 3] - tr["world/joints"][:, :24], axis=-1).max() < 1e-3
        # glTF skinning of the morphed mesh (the spec's formula) follows the body model's LBS
        ibm = _accessor(g, g.skins[0].inverseBindMatrices).reshape(24, 4, 4).transpose(0, 2, 1)
        M = G @ ibm
        prim = g.meshes[0].primitives[0]
        morph = trs[(24, "weights")].reshape(T, -1)
        targets = np.stack([_accessor(g, t["POSITION"]) for t in prim.targets], -1)
        v_rest = _accessor(g, prim.attributes.POSITION)[None] + np.einsum("vcb,tb->tvc", targets, morph)
        joint, weight = _accessor(g, prim.attributes.JOINTS_0).astype(int), _accessor(g, prim.attributes.WEIGHTS_0)
        v = 0
        for c in range(4):
            Mc = M[:, joint[:, c]]  # (T,V,4,4)
            v = v + weight[None, :, c, None] * (np.einsum("tvab,tvb->tva", Mc[..., :3, :3], v_rest) + Mc[..., :3, 3])
        err = np.linalg.norm(v - _world_vertices(open_model, tr, data["frames"]["T_WC"]), axis=-1)
        assert err.mean() < 1e-3 and np.percentile(err, 99) < 1e-2, (err.mean(), np.percentile(err, 99))
        weights = _accessor(g, anim.samplers[[c.target.path for c in anim.channels].index("weights")].output)
        assert np.allclose(weights.reshape(T, -1), tr["camera/betas"], atol=1e-6)


def test_export_refuses_a_file_that_is_not_a_tracks_file(tmp_path):
    bad = tmp_path / "x.h5"
    bad.write_bytes(b"not hdf5")
    r = run_cli("export", "bvh", bad, "-o", tmp_path / "out")  # gltf shares the command's code
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "out").exists()


def test_a_track_with_a_gap_is_exported_as_one_animation_per_run(tracks_file):
    from glopro_cli.io.animation import contiguous_parts
    from glopro_cli.io.tracks_codec import decode_file

    tid, tr = next(iter(decode_file(read_tracks(tracks_file)).items()))
    assert [name for name, _ in contiguous_parts(tid, tr)] == [f"track{tid:03d}"]
    keep = np.r_[0:5, 15 : len(tr)]  # as a re-identified track: no rows while its person was unseen
    parts = contiguous_parts(tid, tr.select(keep))
    assert [name for name, _ in parts] == [f"track{tid:03d}_part1", f"track{tid:03d}_part2"]
    assert list(parts[0][1].frame_index) == list(tr.frame_index[:5]) and parts[1][1].frame_index[0] == tr.frame_index[15]
