"""glTF export: a skinned, animated body mesh per track (``track<id>.glb``, binary glTF 2.0
written with pygltflib), metres and seconds, in the camera or the world frame as stored (glTF
viewers assume Y up: the camera frame has Y down, the world frame is the trajectory's).

Encoding. Nodes 0..23 are the body model's joints (node j = joint j, named as SMPL names it),
node 24 the mesh with one skin over them. The mesh is the model's template with the 10 shape
directions as morph targets, so each frame's own β drives the shape (animated morph weights);
the inverse bind matrices put the joints at J(β̄) for the track's median β, and the targets
carry the joints' own shape motion out of the shape directions (see ``gltf_of``), so that the
mesh follows joints whose offsets change with β. The animation has
one keyframe per row of the track at the video's timestamps (t = 0: the video's first frame):
every joint's rotation (θ; the root's q_CH or q_WH) and translation (its offset from its parent
for that frame's β; the root's: the pelvis). Skinning keeps each vertex's 4 largest weights
(glTF's JOINTS_0/WEIGHTS_0, all three.js reads), renormalised; pose blend shapes (SMPL's
posedirs; the open model has none) are not exported.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pygltflib as gl
import torch

from ..body.joints import N_SMPL_JOINTS
from ..body.model import BodyModel
from ..errors import GloProError
from .animation import Animation, contiguous_parts, rest_joints, track_animation
from .atomic import atomic_path
from .tracks_codec import decode_file

INFLUENCES = 4  # glTF's JOINTS_0 / WEIGHTS_0


class _Blob:
    """The binary buffer and the accessors that view it."""

    def __init__(self):
        self.data = bytearray()
        self.views: list[gl.BufferView] = []
        self.accessors: list[gl.Accessor] = []

    def add(self, array: np.ndarray, kind: str, target: int | None = None, minmax: bool = False) -> int:
        array = np.ascontiguousarray(array)
        ctype = {np.dtype(np.float32): gl.FLOAT, np.dtype(np.uint16): gl.UNSIGNED_SHORT, np.dtype(np.uint32): gl.UNSIGNED_INT}[
            array.dtype
        ]
        while len(self.data) % 4:
            self.data.append(0)
        self.views.append(gl.BufferView(buffer=0, byteOffset=len(self.data), byteLength=array.nbytes, target=target))
        self.data += array.tobytes()
        width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[kind]
        flat = array.reshape(-1, width)
        acc = gl.Accessor(bufferView=len(self.views) - 1, componentType=ctype, count=len(flat), type=kind)
        if minmax:
            acc.min, acc.max = flat.min(0).tolist(), flat.max(0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def skin_weights(weights: np.ndarray, k: int = INFLUENCES) -> tuple[np.ndarray, np.ndarray]:
    """Each vertex's k largest skinning weights (V,k), renormalised, and their joints (V,k)."""
    idx = np.argsort(-weights, 1)[:, :k]
    w = np.take_along_axis(weights, idx, 1)
    w = w / np.maximum(w.sum(1, keepdims=True), 1e-12)
    return idx.astype(np.uint16), w.astype(np.float32)


def vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (V,3) of a triangle mesh."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    out = np.zeros_like(v)
    for c in range(3):
        np.add.at(out, f[:, c], n)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def gltf_of(anim: Animation, body: BodyModel, t0: float, name: str) -> gl.GLTF2:
    """The glTF document of one animation (see the module docstring); ``t0``: the time of the
    video's first frame (keyframe times are relative to it)."""
    beta_med = np.median(anim.betas, 0)
    J_rest = rest_joints(body, torch.as_tensor(beta_med)[None])[0].numpy()
    blob = _Blob()
    faces = np.asarray(body.faces, np.uint32)
    v_rest = (body.v_template + body.shapedirs @ beta_med).astype(np.float32)
    joints, weights = skin_weights(body.weights)
    # Morph targets in the joints' frames: a joint's rest position moves with β, the inverse
    # bind matrices cannot (one bind pose), so each target is the shape direction minus the
    # skinning-weighted motion of the vertex's joints, dS_b = S_b − Σ_k w_k ∂J_k/∂β_b, and the
    # base absorbs the bind pose's share, T + Σ_k w_k ∂J_k/∂β · β̄. Unposed this is T + S β
    # for every β; posed, only the spread of ∂J_k/∂β between a vertex's joints remains.
    dJ = body.tensors(torch.float64)["dJ_dbetas"].numpy()  # (24,3,10)
    W = np.zeros((body.n_vertices, N_SMPL_JOINTS))
    np.put_along_axis(W, joints.astype(np.int64), weights.astype(np.float64), 1)
    carried = np.einsum("vk,kcb->vcb", W, dJ)  # (V,3,10)
    targets = body.shapedirs - carried
    v = (body.v_template + carried @ beta_med).astype(np.float32)
    prim = gl.Primitive(
        attributes=gl.Attributes(
            POSITION=blob.add(v, "VEC3", gl.ARRAY_BUFFER, minmax=True),
            NORMAL=blob.add(vertex_normals(v_rest, faces).astype(np.float32), "VEC3", gl.ARRAY_BUFFER),
        ),
        indices=blob.add(faces.reshape(-1), "SCALAR", gl.ELEMENT_ARRAY_BUFFER),
        material=0,
    )
    prim.attributes.JOINTS_0 = blob.add(joints, "VEC4", gl.ARRAY_BUFFER)
    prim.attributes.WEIGHTS_0 = blob.add(weights, "VEC4", gl.ARRAY_BUFFER)
    n_betas = body.shapedirs.shape[-1]
    prim.targets = [
        {"POSITION": blob.add(targets[:, :, b].astype(np.float32), "VEC3", gl.ARRAY_BUFFER, minmax=True)} for b in range(n_betas)
    ]
    mesh = gl.Mesh(
        name=name,
        primitives=[prim],
        weights=beta_med.astype(float).tolist(),
        extras={"targetNames": [f"beta{b}" for b in range(n_betas)]},
    )
    ibm = np.tile(np.eye(4, dtype=np.float32), (N_SMPL_JOINTS, 1, 1))
    ibm[:, :3, 3] = -J_rest
    skin = gl.Skin(
        name=name,
        joints=list(range(N_SMPL_JOINTS)),
        skeleton=0,
        inverseBindMatrices=blob.add(ibm.transpose(0, 2, 1).reshape(-1, 16), "MAT4"),
    )  # column-major
    nodes = []
    for j in range(N_SMPL_JOINTS):
        rest_t = J_rest[j] - (J_rest[anim.parents[j]] if j else 0)
        kids = [k for k in range(N_SMPL_JOINTS) if anim.parents[k] == j]
        nodes.append(gl.Node(name=anim.names[j], translation=rest_t.astype(float).tolist(), children=kids or None))
    nodes.append(gl.Node(name=f"{name}_mesh", mesh=0, skin=0))
    times = blob.add((anim.times - t0).astype(np.float32), "SCALAR", minmax=True)
    translation = anim.offsets.copy()
    translation[:, 0] = anim.root_position
    samplers, channels = [], []
    for j in range(N_SMPL_JOINTS):
        for path, values, kind in (("rotation", anim.local[:, j], "VEC4"), ("translation", translation[:, j], "VEC3")):
            samplers.append(gl.AnimationSampler(input=times, output=blob.add(values.astype(np.float32), kind)))
            channels.append(gl.AnimationChannel(sampler=len(samplers) - 1, target=gl.AnimationChannelTarget(node=j, path=path)))
    samplers.append(gl.AnimationSampler(input=times, output=blob.add(anim.betas.astype(np.float32).reshape(-1), "SCALAR")))
    channels.append(
        gl.AnimationChannel(sampler=len(samplers) - 1, target=gl.AnimationChannelTarget(node=N_SMPL_JOINTS, path="weights"))
    )
    doc = gl.GLTF2(
        asset=gl.Asset(generator="glopro export gltf", version="2.0"),
        scene=0,
        scenes=[gl.Scene(nodes=[0, N_SMPL_JOINTS])],
        nodes=nodes,
        meshes=[mesh],
        skins=[skin],
        materials=[
            gl.Material(
                name="body",
                pbrMetallicRoughness=gl.PbrMetallicRoughness(
                    baseColorFactor=[0.72, 0.74, 0.78, 1.0], metallicFactor=0.0, roughnessFactor=0.8
                ),
            )
        ],
        animations=[gl.Animation(name=name, samplers=samplers, channels=channels)],
        accessors=blob.accessors,
        bufferViews=blob.views,
        buffers=[gl.Buffer(byteLength=len(blob.data))],
    )
    doc.set_binary_blob(bytes(blob.data))
    return doc


def export_gltf(data: dict, body: BodyModel, out_dir: Path, frame: str = "world") -> int:
    """``track<id>.glb`` per track (per run of consecutive frames: ``animation.contiguous_parts``)
    into ``out_dir``; returns the number of files."""
    ts = data["frames"]["timestamp"]
    docs = {}
    for tid, track in decode_file(data).items():
        for name, tr in contiguous_parts(tid, track):
            docs[name] = gltf_of(track_animation(body, tr, ts, frame), body, float(ts[0]), name)
    if not docs:
        raise GloProError("nothing to export: the tracks file has no tracks")
    for name, doc in docs.items():
        with atomic_path(out_dir / f"{name}.glb", suffix=".part.glb") as tmp:
            doc.save_binary(str(tmp))
    return len(docs)
