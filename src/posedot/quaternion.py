"""Quaternion helpers on numpy arrays.

Convention, stated once for the whole package: Hamilton quaternions, scalar
first ``[w, x, y, z]``, rotating body -> world, so that
``p_world = q ⊙ [0, p_body] ⊙ q̄``. All functions broadcast over leading axes.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊙ b."""
    a0, a1, a2, a3 = np.moveaxis(np.asarray(a, float), -1, 0)
    b0, b1, b2, b3 = np.moveaxis(np.asarray(b, float), -1, 0)
    return np.stack(
        [
            a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0,
        ],
        axis=-1,
    )


def conjugate(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix R (body -> world) of unit quaternions, shape (..., 3, 3)."""
    q = np.asarray(q, float)
    w, x, y, z = np.moveaxis(q, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    r = np.empty(q.shape[:-1] + (3, 3))
    r[..., 0, 0] = 1 - 2 * (yy + zz)
    r[..., 0, 1] = 2 * (xy - wz)
    r[..., 0, 2] = 2 * (xz + wy)
    r[..., 1, 0] = 2 * (xy + wz)
    r[..., 1, 1] = 1 - 2 * (xx + zz)
    r[..., 1, 2] = 2 * (yz - wx)
    r[..., 2, 0] = 2 * (xz - wy)
    r[..., 2, 1] = 2 * (yz + wx)
    r[..., 2, 2] = 1 - 2 * (xx + yy)
    return r


def from_rotvec(rv: np.ndarray) -> np.ndarray:
    """Unit quaternion of rotation vectors (axis * angle), shape (..., 4)."""
    rv = np.asarray(rv, float)
    angle = np.linalg.norm(rv, axis=-1)
    half = 0.5 * angle
    # sin(x)/x written to stay accurate at tiny angles
    k = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 0, angle, 1.0), 0.5 - angle**2 / 48)
    return np.concatenate([np.cos(half)[..., None], rv * k[..., None]], axis=-1)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Body -> world: q ⊙ [0, v] ⊙ q̄."""
    return np.einsum("...ij,...j->...i", to_matrix(q), v)


def rotate_inverse(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """World -> body: q̄ ⊙ [0, v] ⊙ q."""
    return np.einsum("...ji,...j->...i", to_matrix(q), v)


def make_continuous(q: np.ndarray) -> np.ndarray:
    """Flip signs so that consecutive quaternions along axis 0 have a non-negative dot product.

    q and -q are the same rotation; a regression on the components needs them
    on one side of the sphere.
    """
    out = np.array(q, dtype=float)
    if out.ndim != 2 or out.shape[1] != 4:
        raise ValueError(f"expected quaternions of shape (n, 4), got {out.shape}")
    _continuous_inplace(out)
    return out


@njit(cache=True)
def _continuous_inplace(q):
    for i in range(1, len(q)):
        if q[i, 0] * q[i - 1, 0] + q[i, 1] * q[i - 1, 1] + q[i, 2] * q[i - 1, 2] + q[i, 3] * q[i - 1, 3] < 0:
            for c in range(4):
                q[i, c] = -q[i, c]
