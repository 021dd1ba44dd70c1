"""Poses, cameras and projection (numpy, float64).

Conventions:
    * A rigid transform ``b_from_a`` maps points from frame ``a`` to frame ``b``: ``x_b = R x_a + t``.
      It is either a 4x4 matrix or a pair ``(R (3, 3), t (3,))``. Lengths in millimetres.
    * Camera: pinhole ``K`` (3, 3), OpenCV axes (x right, y down, z forward), the centre of pixel
      (col i, row j) at image coordinates (i, j) (integers).
    * BOP names: ``cam_R_m2c``/``cam_t_m2c`` is ``cam_from_obj``; ``cam_R_w2c``/``cam_t_w2c`` is
      ``cam_from_world``.
"""

from __future__ import annotations

import numpy as np

from nerfpose.errors import check_shape


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(R (..., 3, 3), t (..., 3)) -> 4x4 transforms (..., 4, 4)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(R.shape[:-2] + (3,))
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def split_T(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """4x4 transforms (..., 4, 4) -> (R (..., 3, 3), t (..., 3))."""
    T = np.asarray(T, dtype=np.float64)
    check_shape("T", T, (..., 4, 4))
    return T[..., :3, :3].copy(), T[..., :3, 3].copy()


def invert_T(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid 4x4 transforms (..., 4, 4)."""
    R, t = split_T(T)
    Rt = np.swapaxes(R, -1, -2)
    return make_T(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def transform_points(b_from_a: np.ndarray, pts_a: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform (4, 4) to points (N, 3) -> (N, 3)."""
    check_shape("b_from_a", b_from_a, (4, 4))
    check_shape("pts_a", pts_a, (None, 3))
    return pts_a @ b_from_a[:3, :3].T + b_from_a[:3, 3]


def project(K: np.ndarray, pts_cam: np.ndarray) -> np.ndarray:
    """Project camera-frame points (..., 3) with K (3, 3) -> pixel coordinates (..., 2).

    No check for points behind the camera (division by z as is).
    """
    check_shape("K", K, (3, 3))
    uvw = pts_cam @ np.asarray(K, dtype=np.float64).T
    return uvw[..., :2] / uvw[..., 2:3]


def project_points(K: np.ndarray, R: np.ndarray, t: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Project model points (N, 3) at pose (R (3,3), t (3,)) -> (N, 2) pixels."""
    return project(K, pts @ np.asarray(R).T + np.asarray(t).reshape(3))


def rotation_deviation(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """How far (..., 3, 3) matrices are from rotations.

    Returns:
        (max_abs(R^T R - I) (...,), det(R) (...,)).
    """
    R = np.asarray(R, dtype=np.float64)
    check_shape("R", R, (..., 3, 3))
    RtR = np.swapaxes(R, -1, -2) @ R
    dev = np.abs(RtR - np.eye(3)).max(axis=(-1, -2))
    return dev, np.linalg.det(R)


def axis_angle_to_R(axis: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
    """Rodrigues: rotation by ``angle`` (rad, (...,)) about unit ``axis`` ((..., 3) or (3,)) -> (..., 3, 3).

    Right-handed; ``axis`` is normalised here.
    """
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = np.asarray(angle, dtype=np.float64)
    shape = np.broadcast_shapes(axis.shape[:-1], angle.shape)
    axis = np.broadcast_to(axis, shape + (3,))
    angle = np.broadcast_to(angle, shape)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    Kx = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(shape + (3, 3))
    s = np.sin(angle)[..., None, None]
    c = np.cos(angle)[..., None, None]
    return np.eye(3) + s * Kx + (1 - c) * (Kx @ Kx)


def rotvec_to_R(rotvec: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) (axis * angle, rad) -> rotation matrices (..., 3, 3)."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(rotvec, axis=-1)
    safe = np.where(angle > 1e-12, angle, 1.0)
    axis = np.where(angle[..., None] > 1e-12, rotvec / safe[..., None], np.array([0.0, 0.0, 1.0]))
    return axis_angle_to_R(axis, angle)


def R_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) -> rotation vectors (..., 3) (via scipy, robust near pi)."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    return Rotation.from_matrix(flat).as_rotvec().reshape(R.shape[:-2] + (3,))


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Angle between rotations (..., 3, 3) in degrees: arccos((tr(R_a R_b^T) - 1) / 2), clipped."""
    R_a = np.asarray(R_a, dtype=np.float64)
    R_b = np.asarray(R_b, dtype=np.float64)
    tr = np.einsum("...ij,...ij->...", R_a, R_b)
    return np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))


def project_to_rotation(M: np.ndarray) -> np.ndarray:
    """Nearest rotation (..., 3, 3) to matrices M (..., 3, 3) in Frobenius norm (SVD, det +1)."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=np.float64))
    d = np.sign(np.linalg.det(U @ Vt))
    D = np.ones(U.shape[:-1])
    D[..., -1] = d
    return (U * D[..., None, :]) @ Vt


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """``cam_from_world`` (4, 4) of an OpenCV camera at ``eye`` looking at ``target`` (world, mm).

    The image's "up" (−y) points as close to the world ``up`` as possible.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up, dtype=np.float64)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in world coordinates
    return make_T(R, -R @ eye)


def scale_K(K: np.ndarray, s: float | tuple[float, float]) -> np.ndarray:
    """Intrinsics (..., 3, 3) of an image resized by factor ``s`` (or ``(sx, sy)``), OpenCV pixel
    centres: ``u' = (u + 0.5) * s - 0.5``."""
    sx, sy = (s, s) if np.isscalar(s) else s
    K = np.array(K, dtype=np.float64)
    K[..., 0, 0] *= sx
    K[..., 1, 1] *= sy
    K[..., 0, 1] *= sx
    K[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    K[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return K


def K_from_params(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Pinhole matrix (3, 3) from focal lengths and principal point (px)."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def pixel_rays(K: np.ndarray, us: np.ndarray, vs: np.ndarray) -> np.ndarray:
    """Camera-frame ray directions (N, 3) with z = 1 through pixel coordinates (us, vs) (N,)."""
    Kinv = np.linalg.inv(np.asarray(K, dtype=np.float64))
    uv1 = np.stack([us, vs, np.ones_like(us, dtype=np.float64)], axis=-1).astype(np.float64)
    d = uv1 @ Kinv.T
    return d / d[:, 2:3]
