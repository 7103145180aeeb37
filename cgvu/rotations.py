"""Rotation conversions: Euler angles <-> rotation matrices <-> the paper's 6D representation.

Conventions (written once here, pinned by tests/test_rotations.py):

* Rotation matrices act on **column vectors**: ``v_parent = R @ v_child``.
* Euler orders are BVH channel strings read left to right, **intrinsic**: the channels
  ``Zrotation Xrotation Yrotation`` mean ``R = Rz(z) @ Rx(x) @ Ry(y)``; in this module the order
  is the upper-case string ``"ZXY"`` (scipy's upper-case = intrinsic convention).
* Angles are **radians** inside the package; BVH files hold degrees, converted at the file edge
  (``cgvu.bvh``) only.
* **6D = the first two ROWS of the rotation matrix** (CGVU paper, sec. 3.1), flattened as
  ``(R[0,0], R[0,1], R[0,2], R[1,0], R[1,1], R[1,2])``. Zhou et al. (2019) and several libraries use
  the first two *columns* instead; mixing the two silently transposes every rotation.
  Back to a matrix by Gram-Schmidt on the two rows; the third row is their cross product.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

EULER_ORDERS = tuple(a + b + c for a in "XYZ" for b in "XYZ" for c in "XYZ" if a != b and b != c)
"""All 12 Euler orders (6 Tait-Bryan + 6 proper), as upper-case intrinsic strings."""


def _check_order(order: str) -> str:
    if order not in EULER_ORDERS:
        raise ValueError(f"Euler order must be one of {EULER_ORDERS}, got {order!r}")
    return order


def euler_to_matrix(angles_rad: np.ndarray, order: str) -> np.ndarray:
    """(..., 3) angles in ``order`` (intrinsic, radians) -> (..., 3, 3) rotation matrices."""
    angles_rad = np.asarray(angles_rad, dtype=np.float64)
    if angles_rad.shape[-1:] != (3,):
        raise ValueError(f"euler angles must have shape (..., 3), got {angles_rad.shape}")
    lead = angles_rad.shape[:-1]
    flat = angles_rad.reshape(-1, 3)
    mats = Rotation.from_euler(_check_order(order), flat, degrees=False).as_matrix()
    return mats.reshape(*lead, 3, 3)


def matrix_to_euler(matrix: np.ndarray, order: str, valid: bool = False) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 3) intrinsic Euler angles in ``order`` (radians).

    Near gimbal lock scipy picks one of the equivalent solutions (and may warn); the matrix it
    encodes is still the same. ``valid=True`` promises proper rotations to float precision (from
    Gram-Schmidt, Euler angles or products of those): scipy then skips its orthogonalisation and
    checks (4x faster; the same angles on the model's output, tested).
    """
    matrix = np.asarray(matrix, dtype=np.float64)
    if matrix.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices must have shape (..., 3, 3), got {matrix.shape}")
    lead = matrix.shape[:-2]
    flat = matrix.reshape(-1, 3, 3)
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Gimbal lock detected")
        angles = Rotation.from_matrix(flat, assume_valid=valid).as_euler(_check_order(order), degrees=False)
    return angles.reshape(*lead, 3)


def matrix_to_6d(matrix):
    """(..., 3, 3) -> (..., 6): the first two rows (paper sec. 3.1). numpy or torch."""
    if not isinstance(matrix, torch.Tensor):
        matrix = np.asarray(matrix)
    if matrix.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrices must have shape (..., 3, 3), got {tuple(matrix.shape)}")
    return matrix[..., :2, :].reshape(*matrix.shape[:-2], 6)


def sixd_to_matrix(d6):
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two rows. numpy or torch (differentiable).

    Row 1 is normalised; row 2 has its row-1 component removed and is normalised; row 3 is
    row1 x row2, so the result is a proper rotation (det +1) for any non-degenerate input.
    """
    if not isinstance(d6, torch.Tensor):
        d6 = np.asarray(d6, dtype=np.float64)
    if d6.shape[-1:] != (6,):
        raise ValueError(f"6D rotations must have shape (..., 6), got {tuple(d6.shape)}")
    if isinstance(d6, torch.Tensor):
        a1, a2 = d6[..., :3], d6[..., 3:]
        b1 = torch.nn.functional.normalize(a1, dim=-1)
        b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1)
        b3 = torch.cross(b1, b2, dim=-1)
        return torch.stack([b1, b2, b3], dim=-2)
    # numpy: component by component, each written once into the result (the same operations in the
    # same order as norm / dot / cross over the last axis, so the same bits; tested; 2x faster)
    x1, y1, z1, x2, y2, z2 = np.moveaxis(d6, -1, 0)
    n1 = np.maximum(np.sqrt(x1 * x1 + y1 * y1 + z1 * z1), 1e-12)
    bx, by, bz = x1 / n1, y1 / n1, z1 / n1
    dot = bx * x2 + by * y2 + bz * z2
    cx, cy, cz = x2 - dot * bx, y2 - dot * by, z2 - dot * bz
    n2 = np.maximum(np.sqrt(cx * cx + cy * cy + cz * cz), 1e-12)
    cx, cy, cz = cx / n2, cy / n2, cz / n2
    out = np.empty(d6.shape[:-1] + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 0, 2] = bx, by, bz
    out[..., 1, 0], out[..., 1, 1], out[..., 1, 2] = cx, cy, cz
    out[..., 2, 0] = by * cz - bz * cy  # row 1 x row 2
    out[..., 2, 1] = bz * cx - bx * cz
    out[..., 2, 2] = bx * cy - by * cx
    return out


def euler_to_6d(angles_rad: np.ndarray, order: str) -> np.ndarray:
    """(..., 3) Euler angles (radians) -> (..., 6)."""
    return matrix_to_6d(euler_to_matrix(angles_rad, order))


def sixd_to_euler(d6: np.ndarray, order: str) -> np.ndarray:
    """(..., 6) -> (..., 3) Euler angles (radians) in ``order``."""
    return matrix_to_euler(sixd_to_matrix(np.asarray(d6, dtype=np.float64)), order)


def slerp(m0: np.ndarray, m1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Rotations ``m0``, ``m1`` ((3, 3), or (n, 3, 3) pairs) and weights (n,) -> (n, 3, 3): the
    rotation ``w`` of the way from ``m0`` to ``m1`` along the shorter arc (0 gives ``m0``, 1 ``m1``)."""
    r0, r1 = Rotation.from_matrix(np.asarray(m0, dtype=np.float64)), Rotation.from_matrix(np.asarray(m1, dtype=np.float64))
    delta = (r0.inv() * r1).as_rotvec().reshape(-1, 3)  # (1, 3) for one pair, (n, 3) for n
    return (r0 * Rotation.from_rotvec(np.asarray(w, dtype=np.float64)[:, None] * delta)).as_matrix()
