"""SMPL-format body models: loading (official SMPL ``.pkl``, ``.npz`` conversions, the project's
open model) and the model's arrays as torch tensors.

Keys (SMPL's): ``v_template (V,3)``, ``shapedirs (V,3,B)``, ``posedirs (V,3,207)``,
``J_regressor (24,V)`` (dense or scipy sparse), ``weights (V,24)``, ``kintree_table (2,24)``,
``f (F,3)``; optional ``extra_joint_vertex_ids (21,)`` (the open model stores its own).
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..errors import GloProError
from ..paths import sha256_of, weights_dir
from .joints import N_SMPL_JOINTS, SMPL_EXTRA_JOINT_VERTEX_IDS, SMPL_PARENTS
from .restricted_pickle import load_restricted
from .state import N_BETAS

DEFAULT_MODEL_NAME = "open_body_model.npz"
REQUIRED_KEYS = ("v_template", "shapedirs", "J_regressor", "weights", "kintree_table", "f")


def default_model_path() -> Path:
    return weights_dir() / DEFAULT_MODEL_NAME


@dataclass
class BodyModel:
    """A loaded SMPL-format model (numpy float64 arrays) with cached torch copies.

    v_template (V,3) m; shapedirs (V,3,10); posedirs (V,3,207) or None when all zero;
    J_regressor (24,V); weights (V,24); parents (24,) with -1 at the root; faces (F,3);
    extra_vertex_ids (21,).
    """

    v_template: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray | None
    J_regressor: np.ndarray
    weights: np.ndarray
    parents: np.ndarray
    faces: np.ndarray
    extra_vertex_ids: np.ndarray
    name: str = "body model"
    sha256: str = ""
    _torch: dict = field(default_factory=dict, repr=False)

    @property
    def n_vertices(self) -> int:
        return self.v_template.shape[0]

    def tensors(self, dtype=torch.float32, device=None) -> dict[str, torch.Tensor]:
        """The model's arrays as torch tensors of one dtype/device (cached), plus the constant
        ``J_template (24,3)`` and ``dJ_dbetas (24,3,10)`` (the joint regressor applied to the
        template and the shape directions, so rest joints need no full shape blend) and ``subtree
        (24,24)`` with ``subtree[j, k] = 1`` when joint k is j or one of its descendants."""
        key = (dtype, str(device))
        if key not in self._torch:
            t = lambda a: torch.as_tensor(a, dtype=dtype, device=device)  # noqa: E731
            sub = np.zeros((N_SMPL_JOINTS, N_SMPL_JOINTS))
            for k in range(N_SMPL_JOINTS):
                j = k
                while j >= 0:
                    sub[j, k] = 1.0
                    j = int(self.parents[j])
            depth = np.zeros(N_SMPL_JOINTS, dtype=np.int64)
            for k in range(1, N_SMPL_JOINTS):
                depth[k] = depth[self.parents[k]] + 1
            levels = [np.nonzero(depth == d)[0] for d in range(1, depth.max() + 1)]
            self._torch[key] = {
                # joints grouped by tree depth, so the kinematic chain runs level by level
                "levels": [
                    (torch.as_tensor(ix, device=device), torch.as_tensor(self.parents[ix], device=device)) for ix in levels
                ],
                "v_template": t(self.v_template),
                "shapedirs": t(self.shapedirs),
                "posedirs": None if self.posedirs is None else t(self.posedirs),
                "J_regressor": t(self.J_regressor),
                "weights": t(self.weights),
                "J_template": t(self.J_regressor @ self.v_template),
                "dJ_dbetas": t(np.einsum("jv,vcb->jcb", self.J_regressor, self.shapedirs)),
                "subtree": t(sub),
                "faces": torch.as_tensor(self.faces.astype(np.int64), device=device),
                "extra_vertex_ids": torch.as_tensor(self.extra_vertex_ids, device=device),
            }
        return self._torch[key]

    def info(self) -> dict:
        return {
            "name": self.name,
            "sha256": self.sha256,
            "vertices": int(self.n_vertices),
            "faces": int(self.faces.shape[0]),
            "joints": N_SMPL_JOINTS + int(len(self.extra_vertex_ids)),
            "kinematic_joints": N_SMPL_JOINTS,
            "betas": int(self.shapedirs.shape[-1]),
            "pose_blend_shapes": self.posedirs is not None,
        }


def _read_arrays(path: Path) -> dict:
    suffix = path.suffix.lower()
    try:
        data = path.read_bytes()
    except OSError as e:
        raise GloProError(f"cannot read body model: {e.strerror}", path) from None
    if suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
            raise GloProError(f"not a readable .npz body model ({e})", path) from None
    if suffix == ".pkl":
        try:
            obj = load_restricted(data)
        except Exception as e:  # the restricted unpickler or a corrupt stream
            raise GloProError(f"not a loadable SMPL pickle ({e})", path) from None
        if not isinstance(obj, dict):
            raise GloProError("an SMPL pickle must hold a dict of arrays", path)
        return obj
    raise GloProError(f"unknown body model format '{suffix}' (expected .pkl or .npz)", path)


def _dense(a) -> np.ndarray:
    if hasattr(a, "toarray"):
        return np.asarray(a.toarray(), dtype=np.float64)
    return np.asarray(a, dtype=np.float64)


def load_body_model(path: str | Path | None = None) -> BodyModel:
    """Load an SMPL-format model; ``None`` loads the shipped open model.

    Raises GloProError (one line, naming the file) for missing, corrupt, hostile or
    malformed files.
    """
    path = Path(path) if path is not None else default_model_path()
    if not path.is_file():
        raise GloProError("body model file not found", path)
    raw = _read_arrays(path)
    missing = [k for k in REQUIRED_KEYS if k not in raw]
    if missing:
        raise GloProError(f"body model lacks the keys {', '.join(missing)}", path)
    try:
        v_template = _dense(raw["v_template"])
        V = v_template.shape[0]
        shapedirs = _dense(raw["shapedirs"])
        if shapedirs.ndim != 3 or shapedirs.shape[:2] != (V, 3) or shapedirs.shape[2] < N_BETAS:
            raise ValueError(f"shapedirs must be ({V}, 3, >= {N_BETAS}), got {shapedirs.shape}")
        shapedirs = shapedirs[:, :, :N_BETAS]
        posedirs = None
        if "posedirs" in raw:
            posedirs = _dense(raw["posedirs"])
            if posedirs.shape != (V, 3, 207):
                raise ValueError(f"posedirs must be ({V}, 3, 207), got {posedirs.shape}")
            if not np.any(posedirs):
                posedirs = None
        J_regressor = _dense(raw["J_regressor"])
        weights = _dense(raw["weights"])
        kintree = np.asarray(raw["kintree_table"]).astype(np.int64)
        faces = np.asarray(raw["f"]).astype(np.int64)
        if v_template.shape != (V, 3):
            raise ValueError(f"v_template must be (V, 3), got {v_template.shape}")
        if J_regressor.shape != (N_SMPL_JOINTS, V):
            raise ValueError(f"J_regressor must be (24, {V}), got {J_regressor.shape}")
        if weights.shape != (V, N_SMPL_JOINTS):
            raise ValueError(f"weights must be ({V}, 24), got {weights.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= V:
            raise ValueError("faces must be (F, 3) vertex indices")
        parents = kintree[0].copy()
        parents[parents > 23] = -1  # SMPL stores the root's parent as uint32 max
        if tuple(parents.tolist()) != SMPL_PARENTS:
            raise ValueError("kintree_table is not SMPL's 24-joint tree")
        if "extra_joint_vertex_ids" in raw:
            extra = np.asarray(raw["extra_joint_vertex_ids"]).astype(np.int64)
        elif V == 6890:
            extra = np.asarray(SMPL_EXTRA_JOINT_VERTEX_IDS, dtype=np.int64)
        else:
            raise ValueError("no extra_joint_vertex_ids and not the SMPL topology (6890 vertices)")
        if extra.shape != (21,) or extra.min() < 0 or extra.max() >= V:
            raise ValueError("extra_joint_vertex_ids must be 21 vertex indices")
        arrays = (v_template, shapedirs, J_regressor, weights)
        if not all(np.isfinite(a).all() for a in arrays):
            raise ValueError("non-finite numbers in the model arrays")
    except (ValueError, TypeError, IndexError, AttributeError) as e:
        raise GloProError(f"malformed body model: {e}", path) from None
    return BodyModel(
        v_template=v_template,
        shapedirs=shapedirs,
        posedirs=posedirs,
        J_regressor=J_regressor,
        weights=weights,
        parents=parents,
        faces=faces,
        extra_vertex_ids=extra,
        name=path.name,
        sha256=sha256_of(path),
    )


GENDERED_FILES = {"m": "SMPL_MALE", "f": "SMPL_FEMALE", "n": "SMPL_NEUTRAL"}  # 3DPW's genders


def load_gendered_models(folder: str | Path) -> dict[str, BodyModel]:
    """The body models of real 3DPW's ground truth by gender ('m', 'f', 'n'), from the official
    ``SMPL_{MALE,FEMALE,NEUTRAL}.pkl`` (or ``.npz``) files in ``folder``; at least one must exist."""
    folder = Path(folder)
    out = {}
    for g, stem in GENDERED_FILES.items():
        for ext in (".pkl", ".npz"):
            if (folder / f"{stem}{ext}").is_file():
                out[g] = load_body_model(folder / f"{stem}{ext}")
                break
    if not out:
        raise GloProError("expected SMPL_MALE / SMPL_FEMALE / SMPL_NEUTRAL (.pkl or .npz) here", folder)
    return out
