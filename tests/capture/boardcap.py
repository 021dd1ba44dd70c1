"""Tiny board captures rendered on the fly (plane homography warps of the board image, exact GT).

Imported by the capture tests as ``from boardcap import make_board_capture`` (pytest puts this folder on
sys.path).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from nerfpose.capture.board import BoardSpec, save_board
from nerfpose.capture.render_board import hemisphere_poses, render_board
from nerfpose.datasets.bop_io import CaptureCamera, save_capture_camera
from nerfpose.geometry import K_from_params


@dataclass
class BoardCapture:
    root: Path
    frames: Path
    board: Path
    camera: Path
    K: np.ndarray
    dist: np.ndarray
    poses: np.ndarray  # (N, 4, 4) cam_from_board, mm
    spec: BoardSpec


def make_board_capture(root: Path, n: int = 12, width: int = 640, height: int = 480, seed: int = 0,
                       dist=None, spec: BoardSpec | None = None, occlude: bool = False, ext: str = ".png",
                       render_spec: BoardSpec | None = None, noise: float = 1.0) -> BoardCapture:
    spec = spec or BoardSpec()
    render_spec = render_spec or spec
    K = K_from_params(560.0, 562.0, width / 2 - 0.5 + 4.0, height / 2 - 0.5 - 3.0)
    dist = np.zeros(5) if dist is None else np.asarray(dist, float)
    poses = hemisphere_poses(spec, n, seed=seed)
    frames = root / "frames"
    frames.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    for i, T in enumerate(poses):
        occ = None
        if occlude:
            c = K @ (T[:3, :3] @ spec.centre_mm + T[:3, 3])
            c = c[:2] / c[2]
            r = rng.uniform(25, 45)
            a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
            occ = np.stack([c[0] + 1.3 * r * np.cos(a), c[1] + r * np.sin(a)], 1)
        im = render_board(render_spec, K, T, width, height, px_per_mm=4.0, dist=dist, occluder=occ,
                          noise_sigma=noise, seed=seed * 1000 + i)
        cv2.imwrite(str(frames / f"{i:04d}{ext}"), cv2.cvtColor(im, cv2.COLOR_GRAY2BGR))
    save_board(root / "board.yaml", spec)
    save_capture_camera(root / "camera.json", CaptureCamera(K=K, dist=dist, width=width, height=height))
    return BoardCapture(root, frames, root / "board.yaml", root / "camera.json", K, dist, poses, spec)

