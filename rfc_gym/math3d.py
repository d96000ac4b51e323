"""Rotation helpers on NumPy arrays. One convention everywhere:

* quaternions are **(w, x, y, z)**, MuJoCo's order (rerun wants (x, y, z, w): convert with
  :func:`wxyz_to_xyzw` at the logging boundary only);
* the world is **Z-up**; the humanoid's rest pose faces **+x** with its left side at +y;
* the **heading frame** at a root orientation q is the world frame rotated about +z by the yaw
  of q's forward (+x body) axis: z stays up, x points where the humanoid faces, projected on the
  ground plane.

All functions broadcast over leading axes (``q[..., 4]``, ``v[..., 3]``).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "quat_mul", "quat_conj", "quat_rotate", "quat_rotate_inv", "quat_from_axis_angle",
    "quat_to_mat", "mat_to_quat", "quat_angle", "quat_normalize", "heading_yaw", "heading_quat",
    "remove_heading", "yaw_quat", "wxyz_to_xyzw", "rot_x", "rot_y", "rot_z", "make_continuous",
]


def quat_normalize(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


# Speed (these run a few dozen times per env step on tiny arrays, where each NumPy call costs
# ~0.3 µs and np.cross / np.moveaxis / np.stack cost 4–20 µs): the products below are written
# with precomputed index and sign tables so that each is a handful of NumPy calls. They perform
# exactly the same floating-point operations in the same order as the textbook component
# formulas (x − y computed as x + (−y), which IEEE rounds identically; a sum over a length-4
# axis that is not the last one accumulates in index order), so results are bitwise unchanged.
# Hamilton product: (a ⊗ b)_k = Σ_i a_i · _MUL_SIGN[i, k] · b[_MUL_PERM[i, k]], summed over i = w, x, y, z.
_MUL_PERM = np.array([[0, 1, 2, 3], [1, 0, 3, 2], [2, 3, 0, 1], [3, 2, 1, 0]])
_MUL_SIGN = np.array([[1.0, 1.0, 1.0, 1.0], [-1.0, 1.0, -1.0, 1.0], [-1.0, 1.0, 1.0, -1.0], [-1.0, -1.0, 1.0, 1.0]])
_CONJ_SIGN = np.array([1.0, -1.0, -1.0, -1.0])
# Cross product u × v = u[_C1]·v[_C2] − u[_C2]·v[_C1] (component order of np.cross); _Q1 / _Q2
# pick u[_C1] / u[_C2] straight from a quaternion (w, u).
_C1 = np.array([1, 2, 0])
_C2 = np.array([2, 0, 1])
_Q1 = _C1 + 1
_Q2 = _C2 + 1
# Heading: (y·y, z·z, x·y, w·z) = q[_HEAD_A] · q[_HEAD_B].
_HEAD_A = np.array([2, 3, 1, 0])
_HEAD_B = np.array([2, 3, 2, 3])


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u.take(_C1, axis=-1) * v.take(_C2, axis=-1) - u.take(_C2, axis=-1) * v.take(_C1, axis=-1)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b (apply b first, then a)."""
    a = np.asarray(a)
    b = np.asarray(b)
    # (…, 4, 4): row i is a_i times b permuted and signed for each output component.
    return np.add.reduce(a[..., :, None] * (b.take(_MUL_PERM, axis=-1) * _MUL_SIGN), axis=-2)


def quat_conj(q: np.ndarray) -> np.ndarray:
    return q * _CONJ_SIGN


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v by unit quaternions q."""
    q = np.asarray(q)
    v = np.asarray(v)
    # v + w·t + u × t with t = 2 u × v (u = q's vector part).
    u1 = q.take(_Q1, axis=-1)
    u2 = q.take(_Q2, axis=-1)
    t = 2.0 * (u1 * v.take(_C2, axis=-1) - u2 * v.take(_C1, axis=-1))
    return v + q[..., :1] * t + (u1 * t.take(_C2, axis=-1) - u2 * t.take(_C1, axis=-1))


def quat_rotate_inv(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v by the inverse of unit quaternions q (world → frame of q)."""
    return quat_rotate(quat_conj(q), v)


def quat_from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle, dtype=float)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(q, -1, 0)
    m = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return m.reshape(q.shape[:-1] + (3, 3))


def mat_to_quat(m: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) → unit quaternions (..., 4), (w, x, y, z) with w ≥ 0.

    Vectorised Shepperd's method: per matrix, the largest of the four candidate components
    (w, x, y, z) is computed from the diagonal and the others from it, which is robust for every
    rotation (including 180° turns, where w ≈ 0).
    """
    m = np.asarray(m, dtype=float)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    pick = np.argmax(np.stack([tr, m00, m11, m22], axis=-1), axis=-1)[..., None]
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s01, s02, s12 = m[..., 0, 1] + m[..., 1, 0], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1]
    # Candidates that are not picked may divide by ~0; they are discarded by the selection below.
    with np.errstate(invalid="ignore", divide="ignore"):
        sw = 2.0 * np.sqrt(np.maximum(1.0 + tr, 0.0))
        sx = 2.0 * np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 0.0))
        sy = 2.0 * np.sqrt(np.maximum(1.0 + m11 - m00 - m22, 0.0))
        sz = 2.0 * np.sqrt(np.maximum(1.0 + m22 - m00 - m11, 0.0))
        qw = np.stack([0.25 * sw, d21 / sw, d02 / sw, d10 / sw], axis=-1)
        qx = np.stack([d21 / sx, 0.25 * sx, s01 / sx, s02 / sx], axis=-1)
        qy = np.stack([d02 / sy, s01 / sy, 0.25 * sy, s12 / sy], axis=-1)
        qz = np.stack([d10 / sz, s02 / sz, s12 / sz, 0.25 * sz], axis=-1)
    q = quat_normalize(np.where(pick == 0, qw, np.where(pick == 1, qx, np.where(pick == 2, qy, qz))))
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def quat_angle(q: np.ndarray) -> np.ndarray:
    """Geodesic rotation angle of q in radians, in [0, π] (sign of q ignored)."""
    q = np.asarray(q)
    v = q[..., 1:]
    # = np.linalg.norm(v, axis=-1) (the same sum of squares and square root), without its overhead.
    vec = np.sqrt(np.add.reduce(v * v, axis=-1))
    return 2.0 * np.arctan2(vec, np.abs(q[..., 0]))


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    """Rotation about world +z by ``yaw`` radians."""
    yaw = np.asarray(yaw, dtype=float)
    half = 0.5 * yaw
    out = np.zeros(yaw.shape + (4,))
    out[..., 0] = np.cos(half)
    out[..., 3] = np.sin(half)
    return out


def heading_yaw(q: np.ndarray) -> np.ndarray:
    """Yaw (radians, about world +z) of the body +x axis of orientation q."""
    q = np.asarray(q)
    # First column of the rotation matrix = body x axis in world coordinates:
    # fx = 1 − 2(y² + z²), fy = 2(xy + wz).
    p = q.take(_HEAD_A, axis=-1) * q.take(_HEAD_B, axis=-1)
    g = 2 * np.add.reduce(p.reshape(p.shape[:-1] + (2, 2)), axis=-1)
    return np.arctan2(g[..., 1], 1 - g[..., 0])


def heading_quat(q: np.ndarray) -> np.ndarray:
    """Pure-yaw quaternion of the heading frame of q."""
    return yaw_quat(heading_yaw(q))


def remove_heading(q: np.ndarray) -> np.ndarray:
    """q expressed in its own heading frame: heading(q)⁻¹ ⊗ q (heading-invariant)."""
    return quat_mul(quat_conj(heading_quat(q)), q)


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """MuJoCo (w, x, y, z) → rerun / scipy (x, y, z, w)."""
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def make_continuous(quats: np.ndarray) -> np.ndarray:
    """Flip signs along axis 0 so consecutive quaternions have a non-negative dot product
    (the sign of element t is the product of all flips up to t)."""
    q = np.asarray(quats, dtype=float)
    if len(q) < 2:
        return q.copy()
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    flips = np.concatenate([[1.0], np.cumprod(np.where(dots < 0, -1.0, 1.0))])
    return q * flips.reshape((-1,) + (1,) * (q.ndim - 1))

def _rot(axis: int, angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(c), np.zeros_like(c)
    if axis == 0:
        rows = [one, zero, zero, zero, c, -s, zero, s, c]
    elif axis == 1:
        rows = [c, zero, s, zero, one, zero, -s, zero, c]
    else:
        rows = [c, -s, zero, s, c, zero, zero, zero, one]
    return np.stack(rows, axis=-1).reshape(np.shape(angle) + (3, 3))


def rot_x(a):
    """Rotation matrix about x by a radians."""
    return _rot(0, np.asarray(a, dtype=float))


def rot_y(a):
    """Rotation matrix about y by a radians."""
    return _rot(1, np.asarray(a, dtype=float))


def rot_z(a):
    """Rotation matrix about z by a radians."""
    return _rot(2, np.asarray(a, dtype=float))
