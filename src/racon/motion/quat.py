"""Quaternion helpers. The project stores quaternions as wxyz (MuJoCo's order); scipy's
Rotation does the arithmetic."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def rot(q_wxyz: np.ndarray) -> Rotation:
    """A scipy Rotation (flattened over leading axes) from wxyz quaternions."""
    return Rotation.from_quat(np.asarray(q_wxyz, dtype=float).reshape(-1, 4), scalar_first=True)


def wxyz(r: Rotation, shape: tuple[int, ...]) -> np.ndarray:
    """wxyz quaternions of ``r`` reshaped to ``shape + (4,)``, with w >= 0."""
    q = r.as_quat(scalar_first=True)
    q = np.where(q[:, :1] < 0, -q, q)
    return q.reshape(*shape, 4)


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of wxyz quaternion arrays (broadcasting)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def conjugate(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross spends most of its time re-arranging axes on the small batches of the
    # environment's hot loop; the written-out product is several times faster.
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], axis=-1)


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` (..., 3) by unit quaternions ``q`` (..., 4)."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def rotate_z(angle: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v`` (..., 3) about +Z by ``angle`` (broadcast against ``v[..., 0]``):
    the same as :func:`rotate` by ``from_yaw(angle)``, as a 2D turn of x and y (the hot loop
    does many of these: headings and stitches)."""
    c, s = np.cos(angle), np.sin(angle)
    x, y = v[..., 0], v[..., 1]
    # Written into one output: np.stack's broadcast and copy were a sixth of the call.
    out = np.empty((*np.broadcast_shapes(x.shape, c.shape), 3), dtype=np.result_type(v, c))
    out[..., 0] = c * x - s * y
    out[..., 1] = s * x + c * y
    out[..., 2] = v[..., 2]
    return out


def yaw(q: np.ndarray) -> np.ndarray:
    """Heading angle about +Z of the body's +X axis, for wxyz quaternions (...,4)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    # The rotated +X axis is (1 - 2(y² + z²), 2(xy + wz), 2(xz - wy)).
    return np.arctan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))


def yaw_gap(q: np.ndarray, other: np.ndarray) -> np.ndarray:
    """(...) radians in [-pi, pi) from the heading of ``other`` to that of ``q`` (wxyz, ...,4)."""
    return (yaw(q) - yaw(other) + np.pi) % (2.0 * np.pi) - np.pi


def tilt_from_upright_deg(q: np.ndarray) -> np.ndarray:
    """(...) degrees between the body's up axis and the world's, for wxyz quaternions
    (..., 4): 0 standing, 90 on its side, 180 upside down."""
    x, y = q[..., 1], q[..., 2]
    # The rotated +Z axis's height is 1 - 2(x² + y²).
    return np.degrees(np.arccos(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0)))


def from_yaw(angle: np.ndarray) -> np.ndarray:
    """wxyz quaternions of rotations by ``angle`` about +Z."""
    half = 0.5 * np.asarray(angle)
    zeros = np.zeros_like(half)
    return np.stack([np.cos(half), zeros, zeros, np.sin(half)], axis=-1)


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical interpolation between wxyz quaternion arrays; ``t`` has shape (..., 1)."""
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)  # the shorter way round
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    near = sin < 1e-6  # nearly identical: linear interpolation is exact enough
    safe = np.where(near, 1.0, sin)
    w0 = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    w1 = np.where(near, t, np.sin(t * theta) / safe)
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def angle_between(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Rotation angle (radians) between wxyz quaternion arrays."""
    dot = np.abs(np.sum(q0 * q1, axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))
