#!/usr/bin/env python
"""Build an open, SMPL-layout body model from anny's CC0 MakeHuman/MPFB2 assets.

This is a one-off developer tool, NOT a runtime dependency of glopro_cli.  It needs
``anny``, ``fast_simplification``, ``scipy``, ``numpy`` and ``torch`` (and optionally
``trimesh`` for the watertightness check).  Run it once:

    ANNY_CACHE_DIR=/some/cache python tools/build_open_body_model.py \
        --out weights/open_body_model.npz

What it does
------------
1. Instantiates anny (topology ``anny-noeyes-notongue``: a watertight 13k-vertex
   MakeHuman mesh with a 104-bone rig).  Only the CC0 MakeHuman/MPFB2 assets shipped
   inside the anny wheel are used; anny's SMPL/SMPL-X topologies and its
   non-commercial data are never touched.
2. Samples adult phenotypes with anny's ``SimpleShapeDistribution`` (morphological
   age restricted to adults) and, for every sample, bakes an SMPL-like T-pose with
   anny's own linear blend skinning: the legs are brought in slightly, the upper
   arms, forearms and hands are rotated to point straight sideways.
3. Converts the axes (anny: Z up, facing -Y) to SMPL's (Y up, facing +Z, +X = the
   subject's left) and translates every sample so that its pelvis joint sits at the
   same place as SMPL's rest pelvis.
4. Decimates the mean mesh to 6,890 vertices with ``fast_simplification`` and
   expresses every decimated vertex as a barycentric combination of the original
   mesh (a sparse linear map), which transfers shapes and skinning weights.
5. PCA over the decimated training samples -> 10 shape directions scaled so that
   beta ~ N(0, 1) per component.
6. Joint targets per sample (anny bone heads, re-centred inside the limbs, with the
   hip/pelvis/knee conventions moved to where SMPL places them) and a non-negative
   least-squares ``J_regressor`` over nearby vertices, fitted across all samples so
   that the joints track the shape.
7. Merges anny's bone weights into SMPL's 24 joints, picks 21 extra keypoint
   vertices by geometry, and writes an ``.npz`` with SMPL's key layout plus a JSON
   build report next to it.

The result is NOT SMPL and contains no SMPL data; the SMPL joint numbers embedded
below are rough, publicly described rest-joint positions used only to place joint
targets by convention and to report distances.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

# --------------------------------------------------------------------------------------
# SMPL layout conventions
# --------------------------------------------------------------------------------------
SMPL_JOINTS = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
]
SMPL_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]
EXTRA_NAMES = [
    "nose",
    "right_eye",
    "left_eye",
    "right_ear",
    "left_ear",
    "left_big_toe",
    "left_small_toe",
    "left_heel",
    "right_big_toe",
    "right_small_toe",
    "right_heel",
    "left_thumb_tip",
    "left_index_tip",
    "left_middle_tip",
    "left_ring_tip",
    "left_pinky_tip",
    "right_thumb_tip",
    "right_index_tip",
    "right_middle_tip",
    "right_ring_tip",
    "right_pinky_tip",
]

# Approximate rest joints of a mean-shape SMPL-like body (metres, Y up, facing +Z,
# +X = subject's left).  Used for the hip / knee / pelvis placement convention and
# for the comparison in the report.  REF_FLOOR / REF_STATURE describe the rest mesh.
REF_JOINTS = np.array(
    [
        [0.00, -0.22, 0.03],
        [0.07, -0.31, 0.02],
        [-0.07, -0.31, 0.02],
        [0.00, -0.11, 0.00],
        [0.10, -0.68, 0.02],
        [-0.11, -0.67, 0.02],
        [0.00, 0.03, 0.03],
        [0.09, -1.07, -0.03],
        [-0.09, -1.07, -0.03],
        [0.00, 0.08, 0.03],
        [0.11, -1.13, 0.09],
        [-0.12, -1.13, 0.10],
        [0.00, 0.30, 0.01],
        [0.08, 0.21, 0.01],
        [-0.08, 0.21, 0.01],
        [0.00, 0.38, 0.05],
        [0.17, 0.25, 0.01],
        [-0.17, 0.25, 0.01],
        [0.44, 0.23, -0.02],
        [-0.43, 0.23, -0.03],
        [0.71, 0.23, -0.02],
        [-0.70, 0.23, -0.03],
        [0.78, 0.22, -0.04],
        [-0.79, 0.22, -0.03],
    ]
)
REF_FLOOR = -1.15
REF_TOP = 0.53
REF_STATURE = REF_TOP - REF_FLOOR
PELVIS_POSITION = np.array([0.0, -0.22, 0.03])  # where every sample's pelvis is put

N_VERTS_TARGET = 6890
N_BETAS = 10
N_POSEDIRS = 207
SPINE_CENTRING = 0.5  # 0 = anny's vertebral heads, 1 = torso cross-section centre
JREG_SPREAD = 0.005  # strength of the J_regressor's pull towards uniform weights

# anny (Z up, facing -Y, +X = subject's left)  ->  SMPL (Y up, facing +Z, +X = left).
# A proper rotation (det = +1), so face orientation is preserved.
AXES = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def log(msg: str) -> None:
    print(f"[build_open_body_model] {msg}", flush=True)


# --------------------------------------------------------------------------------------
# Rig helpers
# --------------------------------------------------------------------------------------
def smpl_joint_of_bone(name: str) -> int | None:
    """Map an anny/MakeHuman bone name onto one of SMPL's 24 joints (None = inherit)."""
    side = None
    if name.endswith(".L"):
        side, base = "L", name[:-2]
    elif name.endswith(".R"):
        side, base = "R", name[:-2]
    else:
        base = name

    def lr(left: int, right: int) -> int:
        return left if side == "L" else right

    if base in ("root", "pelvis", "spine05", "spine04"):
        return 0
    if base == "spine03":
        return 3
    if base == "spine02":
        return 6
    if base == "spine01":
        return 9
    if base in ("neck01", "neck02", "neck03"):
        return 12
    if base in ("head", "eye", "jaw"):
        return 15
    if side is None:
        return None
    if base in ("upperleg01", "upperleg02"):
        return lr(1, 2)
    if base in ("lowerleg01", "lowerleg02"):
        return lr(4, 5)
    if base == "foot":
        return lr(7, 8)
    if base.startswith("toe"):
        return lr(10, 11)
    if base in ("clavicle", "shoulder01"):
        return lr(13, 14)
    if base in ("upperarm01", "upperarm02"):
        return lr(16, 17)
    if base in ("lowerarm01", "lowerarm02"):
        return lr(18, 19)
    if base == "wrist" or base.startswith("metacarpal"):
        return lr(20, 21)
    if base.startswith("finger"):
        return lr(22, 23)
    return None


def bone_to_joint_map(labels, parents) -> np.ndarray:
    """Per-bone SMPL joint; unlisted bones inherit from their nearest listed ancestor."""
    out = np.full(len(labels), -1, dtype=np.int64)
    for b, name in enumerate(labels):  # anny's bones are topologically ordered
        j = smpl_joint_of_bone(name)
        if j is None:
            p = parents[b]
            j = out[p] if p >= 0 else 0
        out[b] = j
    return out


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched minimal rotation matrices taking directions a (B,3) onto b (B,3)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    vx = np.zeros(a.shape[:-1] + (3, 3))
    vx[..., 0, 1], vx[..., 0, 2] = -v[..., 2], v[..., 1]
    vx[..., 1, 0], vx[..., 1, 2] = v[..., 2], -v[..., 0]
    vx[..., 2, 0], vx[..., 2, 1] = -v[..., 1], v[..., 0]
    k = 1.0 / np.maximum(1.0 + c, 1e-9)
    return np.eye(3) + vx + (vx @ vx) * k[..., None, None]


def apply_h(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply batched 4x4 transforms (...,4,4) to points (...,3)."""
    return np.einsum("...ij,...j->...i", T[..., :3, :3], p) + T[..., :3, 3]


def axis_angle_fraction(R: np.ndarray, fraction: float) -> np.ndarray:
    """Batched rotation with the same axis as R and `fraction` of its angle."""
    from scipy.spatial.transform import Rotation

    rv = Rotation.from_matrix(R).as_rotvec()
    return Rotation.from_rotvec(rv * fraction).as_matrix()


# Share of the arm's elevation (A-pose -> T-pose) given to the clavicle, the rest to
# the shoulder: raising an arm sideways also elevates the shoulder girdle; without it
# the T-posed shoulders droop well below SMPL's.
CLAVICLE_SHARE = 0.35


def tpose_transforms(heads: np.ndarray, labels, parents) -> np.ndarray:
    """World bone transforms (B, nbones, 4, 4), in anny's frame, that turn anny's
    A-shaped rest pose into an SMPL-like T-pose.

    Each "driver" bone gets a rotation about its own (already posed) head; the
    rotation aligns the direction between two reference bone heads with a target
    direction (or a share of that rotation), and the bone's descendants inherit it.
    Legs: the hip->ankle line is brought in so that the ankle sits at 0.8x the hip's
    lateral offset (SMPL-like, legs slightly apart).  Arms: the clavicle takes
    CLAVICLE_SHARE of the elevation, then the upper arm (shoulder->elbow), forearm
    (elbow->wrist) and hand (wrist->middle knuckle) are made to point straight
    sideways.
    """
    idx = {n: i for i, n in enumerate(labels)}
    B, nb = heads.shape[:2]
    # driver bone -> (direction start bone, direction end bone, kind, side sign, share)
    drivers = {}
    for s, sign in (("L", 1.0), ("R", -1.0)):
        drivers[idx[f"upperleg01.{s}"]] = (idx[f"upperleg01.{s}"], idx[f"foot.{s}"], "leg", sign, 1.0)
        drivers[idx[f"clavicle.{s}"]] = (idx[f"upperarm01.{s}"], idx[f"lowerarm01.{s}"], "arm", sign, CLAVICLE_SHARE)
        drivers[idx[f"upperarm01.{s}"]] = (idx[f"upperarm01.{s}"], idx[f"lowerarm01.{s}"], "arm", sign, 1.0)
        drivers[idx[f"lowerarm01.{s}"]] = (idx[f"lowerarm01.{s}"], idx[f"wrist.{s}"], "arm", sign, 1.0)
        drivers[idx[f"wrist.{s}"]] = (idx[f"wrist.{s}"], idx[f"finger3-1.{s}"], "arm", sign, 1.0)
    T = np.tile(np.eye(4), (B, nb, 1, 1))
    for b in range(nb):
        p = parents[b]
        if p >= 0:
            T[:, b] = T[:, p]
        if b not in drivers:
            continue
        start, end, kind, sign, share = drivers[b]
        pivot = apply_h(T[:, b], heads[:, b])
        a = apply_h(T[:, b], heads[:, start])
        d = apply_h(T[:, b], heads[:, end]) - a
        if kind == "arm":
            target = np.tile(np.array([sign, 0.0, 0.0]), (B, 1))
        else:  # leg: keep front/back and length, set the lateral offset
            length = np.linalg.norm(d, axis=-1)
            dx = 0.8 * a[:, 0] - a[:, 0]
            dz = -np.sqrt(np.maximum(length**2 - dx**2 - d[:, 1] ** 2, 1e-12))
            target = np.stack([dx, d[:, 1], dz], axis=-1)
        R = rotation_between(d, target)
        if share != 1.0:
            R = axis_angle_fraction(R, share)
        G = np.tile(np.eye(4), (B, 1, 1))
        G[:, :3, :3] = R
        G[:, :3, 3] = pivot - np.einsum("bij,bj->bi", R, pivot)
        T[:, b] = G @ T[:, b]
    return T


# --------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------
def closest_point_barycentric(points, verts, faces, k=12):
    """For each query point, the closest point on a triangle mesh, returned as
    (face index, barycentric coordinates).  Candidate triangles are those around the
    k nearest mesh vertices (ample for a decimated copy of the same surface)."""
    from scipy.spatial import cKDTree

    nv = len(verts)
    # vertex -> incident faces (CSR)
    order = np.argsort(faces.ravel(), kind="stable")
    counts = np.bincount(faces.ravel(), minlength=nv)
    starts = np.concatenate([[0], np.cumsum(counts)])
    face_of = order // 3
    _, nn = cKDTree(verts).query(points, k=k)
    best_d = np.full(len(points), np.inf)
    best_f = np.zeros(len(points), dtype=np.int64)
    best_w = np.zeros((len(points), 3))
    for i, q in enumerate(points):
        cand = np.unique(np.concatenate([face_of[starts[v] : starts[v + 1]] for v in nn[i]]))
        a, b, c = (verts[faces[cand, j]] for j in range(3))
        w = _closest_on_triangles(q, a, b, c)
        proj = w[:, :1] * a + w[:, 1:2] * b + w[:, 2:] * c
        dist = np.linalg.norm(proj - q, axis=1)
        j = int(np.argmin(dist))
        best_d[i], best_f[i], best_w[i] = dist[j], cand[j], w[j]
    return best_f, best_w, best_d


def _closest_on_triangles(p, a, b, c):
    """Barycentric coordinates of the closest point to p on each triangle (a,b,c)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    n = len(a)
    w = np.zeros((n, 3))
    done = np.zeros(n, dtype=bool)

    def put(mask, val):
        nonlocal done
        m = mask & ~done
        w[m] = val[m] if val.ndim == 2 else val
        done |= m

    eps = 1e-30
    put((d1 <= 0) & (d2 <= 0), np.array([1.0, 0, 0]))
    put((d3 >= 0) & (d4 <= d3), np.array([0, 1.0, 0]))
    t = d1 / np.where(np.abs(d1 - d3) > eps, d1 - d3, eps)
    put((vc <= 0) & (d1 >= 0) & (d3 <= 0), np.stack([1 - t, t, 0 * t], 1))
    put((d6 >= 0) & (d5 <= d6), np.array([0, 0, 1.0]))
    t = d2 / np.where(np.abs(d2 - d6) > eps, d2 - d6, eps)
    put((vb <= 0) & (d2 >= 0) & (d6 <= 0), np.stack([1 - t, 0 * t, t], 1))
    den = (d4 - d3) + (d5 - d6)
    t = (d4 - d3) / np.where(np.abs(den) > eps, den, eps)
    put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), np.stack([0 * t, 1 - t, t], 1))
    s = va + vb + vc
    s = np.where(np.abs(s) > eps, s, eps)
    v_, w_ = vb / s, vc / s
    put(np.ones(n, dtype=bool), np.stack([1 - v_ - w_, v_, w_], 1))
    return w


def decimate(verts, faces, n_target):
    """Quadric decimation to exactly n_target vertices (genus 0: F = 2V - 4)."""
    import fast_simplification

    target_faces = 2 * n_target - 4
    tries = []
    for tf in [target_faces + d for d in (0, -2, 2, -4, 4, -6, 6, -8, 8, -10, 10)]:
        v, f = fast_simplification.simplify(verts.astype(np.float64), faces.astype(np.int64), target_count=tf)
        # drop unreferenced vertices, if any
        used = np.unique(f)
        if len(used) != len(v):
            remap = -np.ones(len(v), dtype=np.int64)
            remap[used] = np.arange(len(used))
            v, f = v[used], remap[f]
        tries.append(len(v))
        if len(v) == n_target:
            return v, f
    raise RuntimeError(f"could not hit {n_target} vertices, got {tries}")


def mesh_checks(verts, faces) -> dict:
    """Watertightness / orientation checks (edge-based, trimesh if available)."""
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), 1)
    _, cnt = np.unique(e, axis=0, return_counts=True)
    # directed edges must each appear exactly once for a consistently oriented 2-manifold
    de = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    _, dcnt = np.unique(de, axis=0, return_counts=True)
    tri = verts[faces]
    vol = np.sum(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))) / 6.0
    res = {
        "every_edge_shared_by_2_faces": bool(np.all(cnt == 2)),
        "directed_edges_unique": bool(np.all(dcnt == 1)),
        "euler_characteristic": int(len(verts) - len(cnt) + len(faces)),
        "signed_volume_m3": float(vol),
    }
    try:
        import trimesh

        tm = trimesh.Trimesh(verts, faces, process=False)
        res["trimesh_is_watertight"] = bool(tm.is_watertight)
        res["trimesh_is_winding_consistent"] = bool(tm.is_winding_consistent)
        res["trimesh_body_count"] = int(tm.body_count)
    except ImportError:
        pass
    return res


# --------------------------------------------------------------------------------------
# Main build
# --------------------------------------------------------------------------------------
def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--out", default="weights/open_body_model.npz", help="output .npz path (a .json build report is written next to it)"
    )
    ap.add_argument("--samples", type=int, default=1500, help="number of adult phenotype samples used for the PCA/regressor")
    ap.add_argument("--holdout", type=int, default=200, help="extra held-out samples for the reconstruction error")
    ap.add_argument("--seed", type=int, default=0, help="random seed")
    ap.add_argument("--min-age", type=float, default=18.0, help="minimum morphological age (years) of the sampled adults")
    ap.add_argument("--max-age", type=float, default=75.0, help="maximum morphological age (years) of the sampled adults")
    ap.add_argument("--batch", type=int, default=100, help="anny batch size")
    return ap.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    t_start = time.time()
    os.environ.setdefault("ANNY_CACHE_DIR", os.path.join(os.path.expanduser("~"), ".cache", "anny"))
    import anny
    import scipy.sparse as sp
    import torch
    from anny.shape_distribution import SimpleShapeDistribution
    from scipy.optimize import nnls

    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))

    # ---------------------------------------------------------------- anny model
    log("building anny model (first run builds a ~0.8 GB cache) ...")
    model = anny.Anny(topology="anny-noeyes-notongue")  # rig "anny", float64
    labels = list(model.bone_labels)
    parents = [int(p) for p in model.bone_parents]
    bidx = {n: i for i, n in enumerate(labels)}
    faces_full = model.get_triangular_faces().cpu().numpy().astype(np.int64)
    nv_full, nb = model.template_vertices.shape[0], len(labels)
    vbw = model.vertex_bone_weights.cpu().numpy()
    vbi = model.vertex_bone_indices.cpu().numpy()
    W_bones = np.zeros((nv_full, nb))
    np.add.at(W_bones, (np.repeat(np.arange(nv_full), vbw.shape[1]), vbi.ravel()), vbw.ravel())
    W_bones /= W_bones.sum(1, keepdims=True)
    dominant_bone_full = np.argmax(W_bones, 1)
    b2j = bone_to_joint_map(labels, parents)
    W24_full = np.zeros((nv_full, 24))
    for b in range(nb):
        W24_full[:, b2j[b]] += W_bones[:, b]
    log(f"anny {anny.__version__}: {nv_full} vertices, {len(faces_full)} faces, {nb} bones")

    # ---------------------------------------------------------------- phenotypes
    dist = SimpleShapeDistribution(
        model,
        morphological_age_distribution=torch.distributions.Uniform(
            torch.tensor(args.min_age, dtype=model.dtype), torch.tensor(args.max_age, dtype=model.dtype)
        ),
    )
    n_total = args.samples + args.holdout
    _, pheno = dist.sample(n_total)

    # ---------------------------------------------------------------- T-posed samples
    posed = np.zeros((n_total, nv_full, 3), dtype=np.float32)
    heads = np.zeros((n_total, nb, 3))
    t0 = time.time()
    with torch.no_grad():
        for s in range(0, n_total, args.batch):
            e = min(n_total, s + args.batch)
            out = model(phenotype_kwargs={k: v[s:e] for k, v in pheno.items()})
            rest_v = out["rest_vertices"]
            rest_h = out["rest_bone_heads"].cpu().numpy()
            T = tpose_transforms(rest_h, labels, parents)
            v = model.get_skinned_vertices(rest_vertices=rest_v, bone_transforms=torch.as_tensor(T, dtype=rest_v.dtype))
            h = apply_h(T, rest_h)  # a bone's head moves with its own transform
            posed[s:e] = (v.cpu().numpy() @ AXES.T).astype(np.float32)
            heads[s:e] = h @ AXES.T
    t_samples = time.time() - t0
    log(f"{n_total} T-posed samples in {t_samples:.1f} s")

    floor = posed[:, :, 1].min(1).astype(np.float64)
    stature = posed[:, :, 1].max(1) - floor

    # ---------------------------------------------------------------- joint targets
    tr = np.arange(args.samples)
    mean_full = posed[tr].mean(0).astype(np.float64)
    mean_heads = heads[tr].mean(0)
    targets = np.zeros((n_total, 24, 3))

    def H(name):
        return heads[:, bidx[name]]

    def ring(bone_names, axis, centre, half_width, box=None):
        """Vertex ids (on the training-mean mesh) of a slab across a limb."""
        ids = [bidx[n] for n in bone_names]
        m = np.isin(dominant_bone_full, ids) & (np.abs(mean_full[:, axis] - centre) < half_width)
        if box is not None:
            c, r = box
            m &= np.all(np.abs(mean_full - c) < r, axis=1)
        sel = np.nonzero(m)[0]
        if len(sel) < 6:
            raise RuntimeError(f"ring too small for {bone_names}")
        return sel

    # Conventions where anny's bone heads and SMPL's joints differ (hips, pelvis,
    # knees): the corrections are calibrated once on the training mean (in fractions
    # of stature, floor-relative, as in the reference) and then expressed with *local*
    # quantities (hip width, thigh and shin lengths) so that a regressor built from
    # nearby vertices can track them across shapes.
    hipL, hipR = H("upperleg01.L"), H("upperleg01.R")
    kneeL, kneeR = H("lowerleg01.L"), H("lowerleg01.R")
    ankL, ankR = H("foot.L"), H("foot.R")

    def mean_h_frac(yl, yr):
        return np.mean(((yl[tr] + yr[tr]) / 2 - floor[tr]) / stature[tr])

    def ref_h_frac(jl, jr):
        return (0.5 * (REF_JOINTS[jl, 1] + REF_JOINTS[jr, 1]) - REF_FLOOR) / REF_STATURE

    # hips: anny's upperleg heads, moved medially (x scaled) and down along the thigh
    hip_x_frac = np.mean((hipL[tr, 0] - hipR[tr, 0]) / 2 / stature[tr])
    ref_hip_x_frac = (REF_JOINTS[1, 0] - REF_JOINTS[2, 0]) / 2 / REF_STATURE
    kx_hip = ref_hip_x_frac / hip_x_frac
    thigh = 0.5 * ((hipL - kneeL)[:, 1] + (hipR - kneeR)[:, 1])  # vertical thigh length
    shin = 0.5 * ((kneeL - ankL)[:, 1] + (kneeR - ankR)[:, 1])
    dy_hip = ref_h_frac(1, 2) - mean_h_frac(hipL[:, 1], hipR[:, 1])  # x stature
    c_hip = dy_hip * np.mean(stature[tr]) / np.mean(thigh[tr])  # x thigh length
    for j, hh in ((1, hipL), (2, hipR)):
        targets[:, j, 0] = kx_hip * hh[:, 0]
        targets[:, j, 1] = hh[:, 1] + c_hip * thigh
        targets[:, j, 2] = hh[:, 2]
    # pelvis: between the hips, raised by SMPL's pelvis-hip offset, scaled with the
    # thigh length
    ref_pelvis_off = REF_JOINTS[0] - 0.5 * (REF_JOINTS[1] + REF_JOINTS[2])
    pelvis_scale = (np.mean(stature[tr]) / REF_STATURE) * thigh / np.mean(thigh[tr])
    targets[:, 0] = 0.5 * (targets[:, 1] + targets[:, 2]) + ref_pelvis_off * pelvis_scale[:, None]
    targets[:, 0, 0] = 0.0

    # knees: the centroid of a ring of leg vertices taken, on the training mean, at the
    # calibrated knee height (anny's knee head moved along the shin).  The same ring
    # then follows each sample's own knee surface.  (anny's bone heads come from
    # MakeHuman helper geometry that is not part of the skin, and its knee head does
    # not follow the knee's skin closely enough to be regressed from it.)
    rings = {}
    dy_knee = ref_h_frac(4, 5) - mean_h_frac(kneeL[:, 1], kneeR[:, 1])
    c_knee = dy_knee * np.mean(stature[tr]) / np.mean(shin[tr])
    for j, s, kh in ((4, "L", kneeL), (5, "R", kneeR)):
        y = kh[:, 1] + c_knee * shin
        sel = ring([f"upperleg02.{s}", f"lowerleg01.{s}", f"upperleg01.{s}", f"lowerleg02.{s}"], 1, y[tr].mean(), 0.012)
        rings[SMPL_JOINTS[j]] = sel
        targets[:, j] = posed[:, sel].mean(1)

    # ankles / feet / spine / neck / head: anny bone heads
    for j, name in ((7, "foot.L"), (8, "foot.R"), (12, "neck01"), (15, "head")):
        targets[:, j] = H(name)
    # spine: anny's vertebral heads lie close to the back; SMPL's spine joints sit
    # further inside the torso, so keep anny's heights and move them forward, half way
    # to the torso cross-section's centroid (vertices not skinned to limbs).
    torso_bones = [labels[b] for b in range(nb) if b2j[b] in (0, 3, 6, 9, 12, 13, 14)]
    for j, name in ((3, "spine03"), (6, "spine02"), (9, "spine01")):
        hb = H(name)
        sel = ring(
            torso_bones,
            1,
            mean_heads[bidx[name], 1],
            0.012,
            box=(np.array([0.0, mean_heads[bidx[name], 1], 0.0]), np.array([0.25, 1.0, 0.3])),
        )
        rings[SMPL_JOINTS[j]] = sel
        c = posed[:, sel].mean(1)
        z = (1.0 - SPINE_CENTRING) * hb[:, 2] + SPINE_CENTRING * c[:, 2]
        targets[:, j] = np.stack([np.zeros(n_total), hb[:, 1], z], 1)
    for j, s in ((10, "L"), (11, "R")):
        targets[:, j] = np.mean([H(f"toe{k}-1.{s}") for k in range(1, 6)], axis=0)
    # collars: between the clavicle and shoulder01 heads
    for j, s in ((13, "L"), (14, "R")):
        targets[:, j] = 0.5 * (H(f"clavicle.{s}") + H(f"shoulder01.{s}"))
    # shoulders/elbows/wrists: anny heads along the arm, centred in the arm's cross
    # section (the shoulder's cross-section is taken 5 cm further out, past the torso)
    for s, sign, js, je, jw in (("L", 1.0, 16, 18, 20), ("R", -1.0, 17, 19, 21)):
        arm = [f"upperarm01.{s}", f"upperarm02.{s}", f"shoulder01.{s}"]
        for j, bone, names, off, hw in (
            (js, f"upperarm01.{s}", arm, 0.05, 0.01),
            (je, f"lowerarm01.{s}", [f"upperarm02.{s}", f"lowerarm01.{s}", f"lowerarm02.{s}"], 0.0, 0.01),
            (jw, f"wrist.{s}", [f"lowerarm02.{s}", f"wrist.{s}"], 0.0, 0.008),
        ):
            hb = H(bone)
            cx = mean_heads[bidx[bone], 0] + sign * off
            sel = ring(names, 0, cx, hw, box=(mean_heads[bidx[bone]], np.array([1, 0.1, 0.1])))
            rings[SMPL_JOINTS[j]] = sel
            c = posed[:, sel].mean(1)
            targets[:, j] = np.stack([hb[:, 0], c[:, 1], c[:, 2]], 1)
    # hands: 3/4 of the way from the wrist to the knuckles (index..pinky)
    for j, jw, s in ((22, 20, "L"), (23, 21, "R")):
        knuckles = np.mean([H(f"finger{k}-1.{s}") for k in range(2, 6)], axis=0)
        targets[:, j] = targets[:, jw] + 0.75 * (knuckles - targets[:, jw])

    # ---------------------------------------------------------------- align on the pelvis
    shift = PELVIS_POSITION[None] - targets[:, 0]
    posed += shift[:, None, :].astype(np.float32)
    targets += shift[:, None, :]
    heads += shift[:, None, :]
    floor = floor + shift[:, 1]
    mean_full = posed[tr].mean(0).astype(np.float64)
    mean_heads = heads[tr].mean(0)

    # ---------------------------------------------------------------- decimation
    log("decimating ...")
    v_dec, f_dec = decimate(mean_full, faces_full, N_VERTS_TARGET)
    fid, bary, dist_to_surf = closest_point_barycentric(v_dec, mean_full, faces_full)
    rows = np.repeat(np.arange(len(v_dec)), 3)
    Bmap = sp.csr_matrix((bary.ravel(), (rows, faces_full[fid].ravel())), shape=(len(v_dec), nv_full))
    nv = len(v_dec)
    log(f"decimated to {nv} vertices / {len(f_dec)} faces; max projection {dist_to_surf.max() * 1e3:.2f} mm")

    # all samples on the decimated vertex set: (n_total, nv, 3)
    X = (Bmap @ posed.transpose(1, 0, 2).reshape(nv_full, -1)).reshape(nv, n_total, 3)
    X = np.ascontiguousarray(X.transpose(1, 0, 2))

    # ---------------------------------------------------------------- PCA
    Xtr = X[tr].reshape(args.samples, -1)
    mu = Xtr.mean(0)
    U, S, Vt = np.linalg.svd(Xtr - mu, full_matrices=False)
    var = S**2 / (args.samples - 1)
    std = np.sqrt(var[:N_BETAS])
    pcs = Vt[:N_BETAS].copy()
    # deterministic signs: beta0 = taller; others: largest |component| positive
    head_top = int(np.argmax(mu.reshape(nv, 3)[:, 1]))
    for k in range(N_BETAS):
        if k == 0:
            flip = pcs[0].reshape(nv, 3)[head_top, 1] < 0
        else:
            flip = pcs[k][np.argmax(np.abs(pcs[k]))] < 0
        if flip:
            pcs[k] = -pcs[k]
    shapedirs = (pcs * std[:, None]).reshape(N_BETAS, nv, 3).transpose(1, 2, 0)
    v_template = mu.reshape(nv, 3)
    expl = var[:N_BETAS] / var.sum()

    # held-out reconstruction error
    if args.holdout > 0:
        ho = np.arange(args.samples, n_total)
        Xho = X[ho].reshape(len(ho), -1) - mu
        betas_ho = (Xho @ pcs.T) / std
        rec = betas_ho @ (pcs * std[:, None])
        err = np.linalg.norm((rec - Xho).reshape(len(ho), nv, 3), axis=2)
        ho_mean_mm, ho_max_mm = float(err.mean() * 1e3), float(err.max() * 1e3)
    else:
        ho_mean_mm = ho_max_mm = float("nan")
    sd = shapedirs[:, :, 0]
    stature_pm2 = [float(np.ptp((v_template + k * sd)[:, 1])) for k in (-2.0, 2.0)]
    log(
        f"PC1-10 explain {100 * expl.sum():.3f} % ; held-out error {ho_mean_mm:.3f} mm "
        f"mean ; stature at beta0=-2/+2: {stature_pm2[0]:.3f}/{stature_pm2[1]:.3f} m"
    )

    # ---------------------------------------------------------------- J_regressor (NNLS)
    log("fitting J_regressor ...")
    from scipy.spatial import cKDTree

    kdt = cKDTree(v_template)
    mean_targets = targets[tr].mean(0)
    J_regressor = np.zeros((24, nv))
    fit_err = np.zeros(24)
    n_support = np.zeros(24, dtype=int)
    Xtr_v = X[tr]
    for j in range(24):
        d0, _ = kdt.query(mean_targets[j])
        radius = max(1.5 * d0, d0 + 0.03)
        b = targets[tr, j, :].reshape(-1)
        best = None
        for _attempt in range(6):
            # candidate vertices: a ball around the joint, grown until it encloses it
            cand = np.array(kdt.query_ball_point(mean_targets[j], radius), dtype=np.int64)
            K = len(cand)
            A = Xtr_v[:, cand, :].transpose(0, 2, 1).reshape(-1, K)  # (3N, K)
            lam = 10.0 * np.sqrt(len(tr))  # soft sum-to-one constraint
            # mild pull towards uniform weights, which spreads the support over more
            # vertices (smoother, less sensitive to any single vertex)
            alpha = JREG_SPREAD * np.sqrt(len(tr))
            # normal equations of the stacked system [A; lam 1^T; alpha I] w = [b; lam;
            # alpha/K], reduced to an equivalent K x K NNLS problem via Cholesky
            # (same minimiser, much smaller than the 3N x K system)
            G = A.T @ A + lam**2 + alpha**2 * np.eye(K)
            g = A.T @ b + lam**2 + alpha**2 / K
            Lc = np.linalg.cholesky(G)
            w, _ = nnls(Lc.T, np.linalg.solve(Lc, g), maxiter=50 * K)
            w[w < 1e-5] = 0.0
            w /= w.sum()
            pred = np.einsum("k,nkc->nc", w, Xtr_v[:, cand, :])
            err_j = np.linalg.norm(pred - targets[tr, j], axis=1).mean()
            if best is None or err_j < best[0] - 2e-4:  # keep the best (smallest) ball
                best = (err_j, cand, w)
            if err_j < 2e-3:
                break
            radius *= 1.25
        err_j, cand, w = best
        J_regressor[j, cand] = w
        fit_err[j] = err_j
        n_support[j] = int((w > 0).sum())
    log(
        f"J_regressor: support {n_support.min()}-{n_support.max()} vertices/joint, "
        f"mean fit error {fit_err.mean() * 1e3:.2f} mm (max joint {fit_err.max() * 1e3:.2f})"
    )
    if args.holdout > 0:
        Jho = np.einsum("jv,nvc->njc", J_regressor, X[ho])
        ho_joint_mm = float(np.linalg.norm(Jho - targets[ho], axis=2).mean() * 1e3)
    else:
        ho_joint_mm = float("nan")

    # ---------------------------------------------------------------- skinning weights
    weights = np.asarray(Bmap @ W24_full)
    weights[weights < 1e-6] = 0.0
    weights /= weights.sum(1, keepdims=True)
    dominant_dec = np.argmax(np.asarray(Bmap @ W_bones), 1)

    # ---------------------------------------------------------------- extra keypoints
    V = v_template
    Hm = {n: mean_heads[i] for n, i in bidx.items()}

    def verts_of(*bones):
        return np.nonzero(np.isin(dominant_dec, [bidx[b] for b in bones]))[0]

    def argbest(ids, score):
        return int(ids[np.argmax(score)])

    head_ids = verts_of("head", "neck03")
    extra = {}
    mid = head_ids[np.abs(V[head_ids, 0]) < 0.01]
    extra["nose"] = argbest(mid, V[mid, 2])
    for s, sign in (("L", 1.0), ("R", -1.0)):
        side = "left" if s == "L" else "right"
        eye = Hm[f"eye.{s}"]
        sel = head_ids[(np.abs(V[head_ids, 1] - eye[1]) < 0.01) & (np.abs(V[head_ids, 0] - eye[0]) < 0.012)]
        extra[f"{side}_eye"] = argbest(sel, V[sel, 2])
        sel = head_ids[(V[head_ids, 1] > eye[1] - 0.05) & (V[head_ids, 1] < eye[1] + 0.005) & (np.abs(V[head_ids, 0]) < 0.12)]
        extra[f"{side}_ear"] = argbest(sel, sign * V[sel, 0])
        toes = {1: "big_toe", 5: "small_toe"}
        for k, nm in toes.items():
            sel = verts_of(*[f"toe{k}-{i}.{s}" for i in (1, 2, 3) if f"toe{k}-{i}.{s}" in bidx])
            extra[f"{side}_{nm}"] = argbest(sel, V[sel, 2])
        sel = verts_of(f"foot.{s}")
        sel = sel[V[sel, 1] < floor[tr].mean() + 0.03]
        extra[f"{side}_heel"] = argbest(sel, -V[sel, 2])
        for k, nm in enumerate(["thumb", "index", "middle", "ring", "pinky"], start=1):
            sel = verts_of(f"finger{k}-3.{s}")
            direction = Hm[f"finger{k}-3.{s}"] - Hm[f"finger{k}-2.{s}"]
            extra[f"{side}_{nm}_tip"] = argbest(sel, V[sel] @ direction)
    extra_ids = np.array([extra[n] for n in EXTRA_NAMES], dtype=np.int64)

    # ---------------------------------------------------------------- checks & report
    checks = mesh_checks(v_template, f_dec)
    J = J_regressor @ v_template
    mean_stature = float(np.ptp(v_template[:, 1]))
    mean_floor = float(v_template[:, 1].min())

    def normalised(joints, floor_y, stat, pelvis_z):
        out = joints.copy()
        out[:, 1] -= floor_y
        out[:, 2] -= pelvis_z
        return out * (1.70 / stat)

    ours_n = normalised(J, mean_floor, mean_stature, J[0, 2])
    ref_n = normalised(REF_JOINTS, REF_FLOOR, REF_STATURE, REF_JOINTS[0, 2])
    cmp_names = ["pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "left_shoulder", "right_shoulder"]
    dist_norm = {
        n: round(float(np.linalg.norm(ours_n[SMPL_JOINTS.index(n)] - ref_n[SMPL_JOINTS.index(n)]) * 100), 2) for n in cmp_names
    }
    dist_abs = {
        n: round(float(np.linalg.norm(J[SMPL_JOINTS.index(n)] - REF_JOINTS[SMPL_JOINTS.index(n)]) * 100), 2) for n in cmp_names
    }
    dist_all_norm = {n: round(float(np.linalg.norm(ours_n[i] - ref_n[i]) * 100), 2) for i, n in enumerate(SMPL_JOINTS)}

    build_s = time.time() - t_start
    report = {
        "source": "anny (NAVER LABS Europe) with CC0 MakeHuman/MPFB2 assets; NOT SMPL, contains no SMPL data",
        "anny_version": anny.__version__,
        "anny_topology": "anny-noeyes-notongue",
        "anny_vertices": int(nv_full),
        "vertices": int(nv),
        "faces": int(len(f_dec)),
        "mesh_checks": checks,
        "samples": int(args.samples),
        "holdout_samples": int(args.holdout),
        "seed": int(args.seed),
        "morphological_age_range_years": [args.min_age, args.max_age],
        "sample_stature_m": {"min": float(stature.min()), "mean": float(stature.mean()), "max": float(stature.max())},
        "mean_shape_stature_m": mean_stature,
        "mean_shape_floor_y_m": mean_floor,
        "explained_variance_pc1_10": [float(x) for x in expl],
        "explained_variance_pc1_10_total": float(expl.sum()),
        "heldout_reconstruction_error_mm": {"mean": ho_mean_mm, "max": ho_max_mm},
        "stature_at_beta0_minus2_plus2_m": stature_pm2,
        "j_regressor_support_vertices": n_support.tolist(),
        "j_regressor_train_fit_error_mm": [round(float(x) * 1e3, 3) for x in fit_err],
        "j_regressor_heldout_error_mm": ho_joint_mm,
        "joint_convention": {
            "hip_x_scale": float(kx_hip),
            "hip_dy_frac_of_stature": float(dy_hip),
            "hip_dy_frac_of_thigh": float(c_hip),
            "knee_dy_frac_of_stature": float(dy_knee),
            "knee_dy_frac_of_shin": float(c_knee),
            "clavicle_share_of_arm_elevation": CLAVICLE_SHARE,
            "spine_centring": SPINE_CENTRING,
        },
        "joint_distance_vs_reference_cm_normalised": dist_norm,
        "joint_distance_vs_reference_cm_absolute": dist_abs,
        "joint_distance_vs_reference_cm_normalised_all": dist_all_norm,
        "comparison_note": "normalised: both skeletons with floor at y=0, pelvis z at 0, "
        "scaled to 1.70 m stature; absolute: raw rest coordinates",
        "mean_joints_m": {n: [round(float(c), 4) for c in J[i]] for i, n in enumerate(SMPL_JOINTS)},
        "extra_joint_vertex_ids": {n: int(i) for n, i in zip(EXTRA_NAMES, extra_ids)},
        "decimation_max_projection_mm": float(dist_to_surf.max() * 1e3),
        "sample_generation_s": round(t_samples, 1),
        "build_time_s": round(build_s, 1),
    }
    meta = {k: report[k] for k in ("source", "anny_version", "vertices", "faces", "samples", "seed")}
    meta.update(
        joint_names=SMPL_JOINTS,
        extra_joint_names=EXTRA_NAMES,
        up="+Y",
        forward="+Z",
        left="+X",
        units="m",
        license="CC0-1.0 (derived from CC0 MakeHuman/MPFB2 assets)",
    )

    kintree = np.stack([np.array(SMPL_PARENTS, dtype=np.int64), np.arange(24, dtype=np.int64)])
    arrays = dict(
        v_template=v_template.astype(np.float32),
        f=f_dec.astype(np.int32),
        shapedirs=shapedirs.astype(np.float32),
        posedirs=np.zeros((nv, 3, N_POSEDIRS), dtype=np.float32),
        J_regressor=J_regressor.astype(np.float32),
        weights=weights.astype(np.float32),
        kintree_table=kintree,
        extra_joint_vertex_ids=extra_ids,
        meta=np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8),
    )
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    np.savez_compressed(args.out, **arrays)
    report["npz_bytes"] = os.path.getsize(args.out)
    json_path = os.path.splitext(args.out)[0] + ".json"
    with open(json_path, "w") as fh:
        json.dump(report, fh, indent=2)
    log(f"wrote {args.out} ({report['npz_bytes'] / 1e6:.2f} MB) and {json_path} in {build_s:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
