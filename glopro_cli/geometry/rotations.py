"""Rotations in the project's conventions.

Quaternions are Hamilton, unit, stored ``x y z w``. Rotation errors are rotation vectors ``dphi``
(radians) in the left-perturbation convention of the paper (Sec. III-A, ``δq = q̃ ⊗ q⁻¹``):

    q_true = Exp(dphi) ⊗ q_hat          (boxplus)
    dphi   = Log(q_true ⊗ q_hat⁻¹)      (boxminus)

so ``dphi ≈ 2 δq_{1:3}`` for small errors.

The four conversions the filter calls per frame and joint (quaternion <-> rotation matrix,
rotation vector -> quaternion, the Hamilton product) are written here as products with constant
matrices: the entries of a rotation matrix are quadratic forms of its quaternion, those of a
product bilinear ones, and Markley's four candidate vectors of a matrix's quaternion linear in
its entries. Each is then a handful of tensor operations instead of roma's few dozen, 4-6×
faster on the tracker's small batches; they agree with roma to float precision (tested against
it). Not importing roma here also spares every command roma's import of ``torch._dynamo``
(~1.4 s); the BVH export, which needs its Euler angles, imports it when it runs.
"""

from __future__ import annotations

import torch


def _constants(dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(16,9) outer(q, q) -> R; (16,4) outer(p, q) -> p ⊗ q; (9,16) R -> Markley's 4×4 matrix
    4 q qᵀ (its part linear in R) and (16,) its constant part. Made once per dtype and device,
    outside inference mode (the first call may come from the tracker, and training would then
    refuse inference tensors in its graph)."""
    key = (dtype, device)
    found = _CONSTANTS.get(key)
    if found is None:  # the context manager costs more than the lookup: only on the first call
        with torch.inference_mode(False):
            found = _CONSTANTS[key] = _make_constants(dtype, device)
    return found


_CONSTANTS: dict = {}


def _make_constants(dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    to_R = torch.zeros(16, 9, dtype=torch.float64)

    def quad(r: int, c: int, *terms: tuple[float, int, int]) -> None:
        for coef, i, j in terms:
            to_R[4 * i + j, 3 * r + c] += coef

    x, y, z, w = range(4)  # the quaternion's components
    quad(0, 0, (1, w, w), (1, x, x), (-1, y, y), (-1, z, z))
    quad(1, 1, (1, w, w), (-1, x, x), (1, y, y), (-1, z, z))
    quad(2, 2, (1, w, w), (-1, x, x), (-1, y, y), (1, z, z))
    quad(0, 1, (2, x, y), (-2, w, z))
    quad(1, 0, (2, x, y), (2, w, z))
    quad(0, 2, (2, x, z), (2, w, y))
    quad(2, 0, (2, x, z), (-2, w, y))
    quad(1, 2, (2, y, z), (-2, w, x))
    quad(2, 1, (2, y, z), (2, w, x))

    prod = torch.zeros(16, 4, dtype=torch.float64)  # (p ⊗ q)_w = pw qw − pv·qv, _v = pw qv + qw pv + pv × qv
    prod[4 * w + w, 3] = 1
    for a in (x, y, z):
        prod[4 * a + a, 3] = -1
        prod[4 * w + a, a] = prod[4 * a + w, a] = 1
    for k, (a, b) in enumerate(((y, z), (z, x), (x, y))):
        prod[4 * a + b, k] = 1
        prod[4 * b + a, k] = -1

    # Markley (2008): with A = Rᵀ, row i of 4 q qᵀ from the entries of R (R[r][c] at 3r + c)
    lin = torch.zeros(9, 16, dtype=torch.float64)
    const = torch.zeros(16, dtype=torch.float64)

    def entry(i: int, j: int, *terms: tuple[float, int, int]) -> None:
        for coef, r, c in terms:
            lin[3 * r + c, 4 * i + j] += coef

    for i in range(4):
        const[5 * i] = 1
    entry(0, 0, (1, 0, 0), (-1, 1, 1), (-1, 2, 2))
    entry(1, 1, (1, 1, 1), (-1, 2, 2), (-1, 0, 0))
    entry(2, 2, (1, 2, 2), (-1, 0, 0), (-1, 1, 1))
    entry(3, 3, (1, 0, 0), (1, 1, 1), (1, 2, 2))
    for i, j in ((0, 1), (1, 0)):
        entry(i, j, (1, 1, 0), (1, 0, 1))
    for i, j in ((0, 2), (2, 0)):
        entry(i, j, (1, 2, 0), (1, 0, 2))
    for i, j in ((1, 2), (2, 1)):
        entry(i, j, (1, 2, 1), (1, 1, 2))
    for i, j in ((0, 3), (3, 0)):
        entry(i, j, (1, 2, 1), (-1, 1, 2))
    for i, j in ((1, 3), (3, 1)):
        entry(i, j, (1, 0, 2), (-1, 2, 0))
    for i, j in ((2, 3), (3, 2)):
        entry(i, j, (1, 1, 0), (-1, 0, 1))
    return tuple(t.to(dtype=dtype, device=device) for t in (to_R, prod, lin, const))


def quat_to_rotmat(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4)."""
    to_R = _constants(q.dtype, q.device)[0]
    return ((q[..., :, None] * q[..., None, :]).flatten(-2) @ to_R).unflatten(-1, (3, 3))


def quat_product(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``p ⊗ q`` (..., 4), broadcasting."""
    prod = _constants(q.dtype, q.device)[1]
    return (p[..., :, None] * q[..., None, :]).flatten(-2) @ prod


def rotmat_to_quat(R: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (..., 4) of rotation matrices (..., 3, 3), by Markley's variant of
    Shepperd's method (the best-conditioned of four candidates, normalised: a unit quaternion
    even for a slightly non-orthonormal R)."""
    _, _, lin, const = _constants(R.dtype, R.device)
    x = (R.flatten(-2) @ lin + const).unflatten(-1, (4, 4))
    i = x.diagonal(dim1=-2, dim2=-1).argmax(-1)
    best = torch.gather(x, -2, i[..., None, None].expand(*i.shape, 1, 4))[..., 0, :]
    return best / best.norm(dim=-1, keepdim=True)


def rotvec_to_quat(v: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (..., 4) of rotation vectors (..., 3)."""
    sq = (v * v).sum(-1, keepdim=True)
    angle = sq.clamp_min(1e-30).sqrt()
    small = angle < 1e-3
    # sin(θ/2)/θ, with its series near 0 (where the division would lose precision)
    k = torch.where(small, 0.5 - sq / 48.0, torch.sin(0.5 * angle) / angle)
    return torch.cat([k * v, torch.cos(0.5 * angle)], -1)


def quat_to_rotvec(q: torch.Tensor) -> torch.Tensor:
    """Shortest-arc rotation vector of a unit quaternion (..., 4) -> (..., 3)."""
    q = torch.where(q[..., 3:4] > 0, q, -q)  # w > 0: an angle in [0, π]
    vec = q[..., :3]
    n = (vec * vec).sum(-1, keepdim=True).clamp_min(1e-30).sqrt()
    half = torch.atan2(n, q[..., 3:4])
    # 2 · half / sin(half), sin(half) = |v| for a unit q; its series near 0
    scale = 2.0 * torch.where(half < 1e-3, 1.0 + half * half / 6.0, half / torch.sin(half).clamp_min(1e-30))
    return scale * vec


def quat_conj(q: torch.Tensor) -> torch.Tensor:
    """Inverse of a unit quaternion (..., 4)."""
    return q * q.new_tensor([-1.0, -1.0, -1.0, 1.0])


def quat_normalize(q: torch.Tensor) -> torch.Tensor:
    return q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def quat_canonical(q: torch.Tensor) -> torch.Tensor:
    """The sign of ``q`` with w >= 0 (q and -q are the same rotation)."""
    return torch.where(q[..., 3:4] < 0, -q, q)


def quat_identity(*shape: int, dtype=torch.float32, device=None) -> torch.Tensor:
    q = torch.zeros(*shape, 4, dtype=dtype, device=device)
    q[..., 3] = 1.0
    return q


def quat_boxplus(q: torch.Tensor, dphi: torch.Tensor) -> torch.Tensor:
    """``Exp(dphi) ⊗ q``: perturb q (..., 4) on the left by a rotation vector (..., 3)."""
    return quat_product(rotvec_to_quat(dphi), q)


def quat_boxminus(q1: torch.Tensor, q0: torch.Tensor) -> torch.Tensor:
    """``Log(q1 ⊗ q0⁻¹)``: the rotation vector that takes q0 to q1 (left convention)."""
    return quat_to_rotvec(quat_product(q1, quat_conj(q0)))


def skew(v: torch.Tensor) -> torch.Tensor:
    """Cross-product matrix ``[v]×`` of (..., 3) vectors -> (..., 3, 3)."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([torch.stack([o, -z, y], -1), torch.stack([z, o, -x], -1), torch.stack([-y, x, o], -1)], -2)
