"""Writing the captured BOP scene: undistorted ``rgb/``, ``scene_camera.json``, preview of the camera path.

``scene_camera.json`` holds per image ``cam_K`` (the pinhole K the images were undistorted to),
``depth_scale`` 1 and ``cam_R_w2c`` / ``cam_t_w2c`` = ``cam_from_board`` (mm; world = board frame).
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from nerfpose.datasets.bop_io import SceneCamera, save_png, save_scene_camera
from nerfpose.geometry import invert_T

from .board import BoardSpec, board_image

PathLike = str | os.PathLike


class Undistorter:
    """Remaps (distorted) frames to the pinhole geometry of the same ``K`` (OpenCV model)."""

    def __init__(self, K: np.ndarray, dist: np.ndarray | None, width: int, height: int) -> None:
        self.K = np.asarray(K, dtype=np.float64)
        self.dist = None if dist is None else np.asarray(dist, dtype=np.float64).ravel()
        self.size = (int(width), int(height))
        self.maps = None
        if self.dist is not None and np.any(self.dist != 0):
            self.maps = cv2.initUndistortRectifyMap(self.K, self.dist, None, self.K, self.size, cv2.CV_32FC1)

    def __call__(self, image_bgr: np.ndarray) -> np.ndarray:
        if self.maps is None:
            return image_bgr
        return cv2.remap(image_bgr, self.maps[0], self.maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def rgb_name(im_id: int) -> str:
    return f"{im_id:06d}.png"


def write_rgb(scene_dir: PathLike, im_id: int, image_bgr: np.ndarray) -> Path:
    """Write ``rgb/IIIIII.png`` (input BGR, stored as an RGB PNG)."""
    p = Path(scene_dir) / "rgb" / rgb_name(im_id)
    im = image_bgr[..., ::-1] if image_bgr.ndim == 3 else image_bgr
    save_png(p, im)
    return p


def write_scene_camera(scene_dir: PathLike, K: np.ndarray, poses: dict[int, np.ndarray]) -> None:
    """``scene_camera.json`` from {im_id: cam_from_board (4, 4) mm}."""
    cams = {i: SceneCamera(K=np.asarray(K, np.float64), depth_scale=1.0, R_cam_from_world=T[:3, :3], t_cam_from_world=T[:3, 3])
            for i, T in poses.items()}
    save_scene_camera(Path(scene_dir) / "scene_camera.json", cams)


def preview_image(spec: BoardSpec | None, poses: dict[int, np.ndarray], size: int = 900) -> np.ndarray:
    """Top view (board frame x right, y down) of the board with the camera centres, their path and
    viewing directions; colour = height above the board (blue low, red high). (H, W, 3) uint8 RGB."""
    ids = sorted(poses)
    if not ids:
        return np.full((size, size, 3), 255, np.uint8)
    cam_from_w = np.stack([poses[i] for i in ids])
    w_from_cam = invert_T(cam_from_w)
    c = w_from_cam[:, :3, 3]
    z_axis = w_from_cam[:, :3, 2]
    pts = [c[:, :2]]
    if spec is not None:
        bw, bh = spec.size_mm
        pts.append(np.array([[0, 0], [bw, bh]]))
    allp = np.concatenate(pts)
    lo, hi = allp.min(0), allp.max(0)
    span = max(float((hi - lo).max()), 1e-6)
    lo = lo - 0.08 * span
    span *= 1.16
    ppm = size / span
    canvas = np.full((size, size, 3), 255, np.uint8)

    def to_px(xy):
        return np.round((np.asarray(xy) - lo) * ppm).astype(np.int32)

    if spec is not None:
        bimg = board_image(spec, px_per_mm=max(ppm, 0.5))
        bimg = cv2.resize(bimg, (max(int(round(spec.size_mm[0] * ppm)), 1), max(int(round(spec.size_mm[1] * ppm)), 1)),
                          interpolation=cv2.INTER_AREA)
        x0, y0 = to_px([0.0, 0.0])
        h, w = bimg.shape
        xa, ya = max(x0, 0), max(y0, 0)
        xb, yb = min(x0 + w, size), min(y0 + h, size)
        if xb > xa and yb > ya:
            canvas[ya:yb, xa:xb] = (0.35 * bimg[ya - y0:yb - y0, xa - x0:xb - x0, None] + 0.65 * 255).astype(np.uint8)
    height = -c[:, 2]
    hn = (height - height.min()) / max(float(np.ptp(height)), 1e-6)
    p = to_px(c[:, :2])
    cv2.polylines(canvas, [p.reshape(-1, 1, 2)], False, (120, 120, 120), 1, cv2.LINE_AA)
    for k in range(len(ids)):
        col = (int(255 * hn[k]), 60, int(255 * (1 - hn[k])))
        tip = to_px(c[k, :2] + z_axis[k, :2] * 0.06 * span)
        cv2.line(canvas, tuple(p[k]), tuple(tip), col, 1, cv2.LINE_AA)
        cv2.circle(canvas, tuple(p[k]), 4, col, -1, cv2.LINE_AA)
    cv2.putText(canvas, f"{len(ids)} cameras, height {height.min():.0f}-{height.max():.0f} mm (blue-red)",
                (10, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    return canvas
