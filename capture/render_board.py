"""Minimal exact renders of a board seen by a pinhole camera (for tests and quick benchmarks).

This is not the synthetic capture generator (``nerfpose.synth.generate``); it only warps OpenCV's
board image through the plane homography, which places the ChArUco corners to well under 0.1 px.

The board image pixel (u, v) covers board coordinates ``[u, u+1) / ppm`` mm, so its centre is at
``(u + 0.5) / ppm`` mm; the homography from board-image pixels to camera pixels is
``K [r1 r2 t] S`` with ``S = [[1/ppm, 0, 0.5/ppm - m], [0, 1/ppm, 0.5/ppm - m], [0, 0, 1]]`` (m: the
printed margin in mm, when drawn).
"""

from __future__ import annotations

import cv2
import numpy as np

from nerfpose.geometry import look_at

from .board import UP_IN_BOARD, BoardSpec, board_image


def board_homography(K: np.ndarray, cam_from_board: np.ndarray, px_per_mm: float, margin_mm: float = 0.0) -> np.ndarray:
    """(3, 3) homography: board-image pixel (u, v, 1) -> camera pixel, for ``cam_from_board`` (4, 4) mm."""
    R, t = cam_from_board[:3, :3], cam_from_board[:3, 3]
    S = np.array([[1.0 / px_per_mm, 0.0, 0.5 / px_per_mm - margin_mm],
                  [0.0, 1.0 / px_per_mm, 0.5 / px_per_mm - margin_mm],
                  [0.0, 0.0, 1.0]])
    return np.asarray(K, dtype=np.float64) @ np.column_stack([R[:, 0], R[:, 1], t]) @ S


def distort_image(img: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Resample a pinhole image (H, W[, C]) into the distorted geometry of (K, dist) (OpenCV model)."""
    h, w = img.shape[:2]
    us, vs = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pts = np.stack([us.ravel(), vs.ravel()], axis=-1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
    und = cv2.undistortPoints(pts, K, np.asarray(dist, dtype=np.float64), None, None, K, crit).reshape(h, w, 2)
    return cv2.remap(img, und[..., 0].astype(np.float32), und[..., 1].astype(np.float32),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def render_board(spec: BoardSpec, K: np.ndarray, cam_from_board: np.ndarray, width: int, height: int,
                 px_per_mm: float = 8.0, background: int = 90, dist: np.ndarray | None = None,
                 occluder: np.ndarray | None = None, noise_sigma: float = 0.0, seed: int = 0,
                 table_mm: float = 0.0, table_seed: int = 0) -> np.ndarray:
    """Grey image (height, width) uint8 of the printed board (with its white margin) on a plain table.

    Args:
        K: (3, 3) intrinsics; cam_from_board: (4, 4) mm.
        dist: optional OpenCV distortion (5,): the image is then in the distorted geometry.
        occluder: optional (P, 2) polygon in pinhole pixels filled with a mid-grey texture (an object).
        noise_sigma: Gaussian pixel noise (grey levels).
        table_mm: when > 0, the board lies on a textured table extending this far around it (a
            texture COLMAP can match; the same ``table_seed`` gives the same table in every frame).
    """
    src = board_image(spec, px_per_mm, margin=True)
    m = spec.margin_mm
    if table_mm > 0:
        tr = np.random.default_rng(table_seed)
        bh, bw = src.shape
        pad = int(round(table_mm * px_per_mm))
        tex = tr.integers(0, 256, ((bh + 2 * pad) // 8 + 1, (bw + 2 * pad) // 8 + 1)).astype(np.uint8)
        tex = cv2.resize(tex, ((bw + 2 * pad), (bh + 2 * pad)), interpolation=cv2.INTER_CUBIC)
        tex = cv2.GaussianBlur(tex, (0, 0), 1.5)
        tex = (0.25 * tex.astype(np.float32) + 60).astype(np.uint8)
        tex[pad:pad + bh, pad:pad + bw] = src
        src = tex
        m = spec.margin_mm + pad / px_per_mm
    H = board_homography(K, cam_from_board, px_per_mm, m)
    img = cv2.warpPerspective(src, H, (width, height), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=background)
    rng = np.random.default_rng(seed)
    if occluder is not None:
        tex = cv2.GaussianBlur(rng.integers(60, 200, (height, width)).astype(np.uint8), (0, 0), 3)
        mask = np.zeros((height, width), np.uint8)
        cv2.fillPoly(mask, [np.round(np.asarray(occluder)).astype(np.int32)], 255)
        img = np.where(mask > 0, tex, img)
    if dist is not None and np.any(np.asarray(dist) != 0):
        img = distort_image(img, K, dist)
    if noise_sigma > 0:
        img = np.clip(img + rng.normal(0, noise_sigma, img.shape), 0, 255).astype(np.uint8)
    return img


def hemisphere_poses(spec: BoardSpec, n: int, distance_mm: tuple[float, float] = (380.0, 600.0),
                     max_tilt_deg: float = 50.0, seed: int = 0, jitter_mm: float = 30.0) -> np.ndarray:
    """(n, 4, 4) ``cam_from_board`` poses of cameras above the board, looking near its centre."""
    rng = np.random.default_rng(seed)
    c = spec.centre_mm
    out = []
    for i in range(n):
        az = 2 * np.pi * (i / n) + rng.uniform(-0.2, 0.2)
        tilt = np.radians(rng.uniform(5.0, max_tilt_deg))
        d = rng.uniform(*distance_mm)
        eye = c + d * (np.cos(tilt) * UP_IN_BOARD + np.sin(tilt) * np.array([np.cos(az), np.sin(az), 0.0]))
        target = c + np.array([rng.uniform(-jitter_mm, jitter_mm), rng.uniform(-jitter_mm, jitter_mm), 0.0])
        T = look_at(eye, target, up=np.array([0.0, -1.0, 0.0]) if tilt < np.radians(8) else UP_IN_BOARD)
        # roll the camera a little
        roll = np.radians(rng.uniform(-15, 15))
        Rz = np.array([[np.cos(roll), -np.sin(roll), 0], [np.sin(roll), np.cos(roll), 0], [0, 0, 1.0]])
        T[:3, :3] = Rz @ T[:3, :3]
        T[:3, 3] = Rz @ T[:3, 3]
        out.append(T)
    return np.stack(out)
