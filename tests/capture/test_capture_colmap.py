"""COLMAP path on a small textured render: up to scale without a usable board, metric with it."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from nerfpose.app.cli import main
from nerfpose.capture.board import BoardSpec, save_board
from nerfpose.capture.render_board import hemisphere_poses, render_board
from nerfpose.datasets.bop_io import CaptureCamera, load_scene_camera, save_capture_camera
from nerfpose.geometry import K_from_params, invert_T, rotation_angle_deg

pytest.importorskip("pycolmap")


def _rel_rot_errors(sc, poses):
    ids = sorted(sc)
    out = []
    for a in ids:
        for b in ids:
            if a < b:
                Rr = sc[b].R_cam_from_world @ sc[a].R_cam_from_world.T
                Rg = poses[b][:3, :3] @ poses[a][:3, :3].T
                out.append(rotation_angle_deg(Rr, Rg))
    return np.array(out)


@pytest.mark.slow  # a pycolmap SfM run end to end
def test_colmap_unusable_board_then_metric(tmp_path):
    spec = BoardSpec()
    W, H = 400, 300
    K = K_from_params(350.0, 350.0, W / 2 - 0.5, H / 2 - 0.5)
    poses = hemisphere_poses(spec, 8, seed=5, max_tilt_deg=35)
    frames = tmp_path / "frames"
    frames.mkdir()
    for i, T in enumerate(poses):
        cv2.imwrite(str(frames / f"{i:03d}.png"), render_board(spec, K, T, W, H, px_per_mm=3, noise_sigma=1, seed=i,
                                                             table_mm=250))
    save_board(tmp_path / "board.yaml", spec)
    save_board(tmp_path / "wrong.yaml", BoardSpec(dictionary="DICT_4X4_50"))
    save_capture_camera(tmp_path / "camera.json", CaptureCamera(K=K, dist=np.zeros(5), width=W, height=H))
    base = ["capture", str(frames), "--camera", str(tmp_path / "camera.json"), "--poses", "colmap"]
    # board unusable (another dictionary): poses up to scale, the report says so
    out = tmp_path / "s1"
    assert main(base + ["--board", str(tmp_path / "wrong.yaml"), "--out", str(out)]) == 0
    rep = json.loads((out / "capture_report.json").read_text())
    assert rep["metric"] is False and "up to scale" in rep["world"]
    sc = load_scene_camera(out / "scene_camera.json")
    assert len(sc) >= 6
    assert np.median(_rel_rot_errors(sc, poses)) < 0.3
    assert (out / "colmap" / "sparse" / "0").is_dir()
    # board usable: aligned by a similarity, metric
    out2 = tmp_path / "s2"
    assert main(base + ["--board", str(tmp_path / "board.yaml"), "--out", str(out2)]) == 0
    rep = json.loads((out2 / "capture_report.json").read_text())
    assert rep["metric"] is True and rep["colmap"]["alignment"]["frames"] >= 3
    sc = load_scene_camera(out2 / "scene_camera.json")
    ids = sorted(sc)
    c = np.stack([invert_T(sc[i].cam_from_world)[:3, 3] for i in ids])
    g = np.stack([invert_T(poses[i])[:3, 3] for i in ids])
    dc = np.linalg.norm(c[:, None] - c[None], axis=-1)
    dg = np.linalg.norm(g[:, None] - g[None], axis=-1)
    iu = np.triu_indices(len(ids), 1)
    assert abs(np.median(dc[iu] / dg[iu]) - 1) < 0.005  # metric scale
    # importing that model gives the same poses
    out3 = tmp_path / "s3"
    assert main(base + ["--board", str(tmp_path / "board.yaml"), "--colmap-model", str(out2 / "colmap" / "sparse" / "0"),
                        "--out", str(out3)]) == 0
    sc3 = load_scene_camera(out3 / "scene_camera.json")
    assert set(sc3) == set(sc)
    assert max(rotation_angle_deg(sc3[i].R_cam_from_world, sc[i].R_cam_from_world) for i in sc) < 1e-3
