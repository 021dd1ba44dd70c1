"""The hand-held preset of ``nerfpose synth`` (small, foreshortened markers, the whole board in view) and
the capture's accuracy-based keep rule on it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nerfpose.app.cli import main
from nerfpose.capture.board import BoardSpec
from nerfpose.capture.detect import FrameDetection, predict_pose_errors
from nerfpose.capture.select import SelectConfig, quality_reasons, why_dropped
from nerfpose.datasets.bop_io import load_scene_camera
from nerfpose.geometry import rotation_angle_deg

synth = pytest.importorskip("nerfpose.synth.generate")


@pytest.mark.parametrize("size", [(640, 480), (1280, 720)])
def test_handheld_far_frames_the_whole_board_with_small_markers(size):
    board = BoardSpec()
    cfg = synth.SynthConfig(width=size[0], height=size[1])
    K = synth.camera_K(cfg)
    rng = np.random.default_rng(7)
    T = synth.make_trajectory("handheld_far", 40, board.centre_mm, 300.0, rng, board=board, K=K, size=size)
    bw, bh = board.size_mm
    outline = np.array([[0, 0, 0], [bw, 0, 0], [bw, bh, 0], [0, bh, 0.0]])
    p = np.einsum("nij,kj->nki", T[:, :3, :3], outline) + T[:, None, :3, 3]
    uv = (p @ K.T)[..., :2] / (p @ K.T)[..., 2:]
    assert (uv >= 0.03 * size[0]).all() and (uv[..., 0] <= size[0] * 0.97).all() and (uv[..., 1] <= size[1] - 0.03 * size[0]).all()
    # markers: 20 mm at the camera's distance, in px per 640 px of width; foreshortening: 20-50 deg views
    dist = np.linalg.norm(p.mean(1), axis=1)
    marker_px = K[0, 0] * board.marker_mm / dist * 640 / size[0]
    assert 10 <= np.median(marker_px) <= 25
    normal = T[:, :3, 2]  # board z axis in the camera
    view = p.mean(1) / dist[:, None]
    el = np.degrees(np.arcsin(np.abs(np.sum(normal * view, 1))))
    assert el.min() >= 15 and el.max() <= 55 and np.median(el) < 45
    # a hand: frame-to-frame rotation jitter beyond the smooth path
    step = [rotation_angle_deg(T[i, :3, :3], T[i + 1, :3, :3]) for i in range(39)]
    assert np.std(np.diff(step)) > 0.1


def test_handheld_capture_keeps_every_frame_accurately(tmp_path):
    root = tmp_path / "hh"
    synth.make_capture(root, synth.SynthConfig(object="box", frames=6, test_frames=0, seed=11, trajectory="handheld_far"))
    cap = root / "capture"
    out = tmp_path / "scene"
    assert main(["capture", str(cap / "frames"), "--board", str(cap / "board.yaml"), "--camera",
                 str(cap / "camera.json"), "--out", str(out)]) == 0
    gt = load_scene_camera(root / "gt" / "train" / "000001" / "scene_camera.json")
    sc = load_scene_camera(out / "scene_camera.json")
    assert len(sc) == 6
    rot = np.array([rotation_angle_deg(c.R_cam_from_world, gt[i].R_cam_from_world) for i, c in sc.items()])
    assert np.median(rot) <= 0.05 and rot.max() <= 0.5
    rep = json.loads((out / "capture_report.json").read_text())
    assert rep["keep_rule"]["max_rot_err_deg"] == 0.5
    for f in rep["frames"]:
        assert f["why"] is None and f["predicted_rot_err_deg"] <= 0.5 and f["n_recovered"] >= 0


def test_keep_rule_uses_the_predicted_error_and_says_why():
    cov = np.diag([1e-6, 1e-6, 1e-6, 1e-3, 1e-3, 1e-3])  # rad^2 / mm^2 per px^2 of image noise
    T = np.eye(4)
    T[2, 3] = 500.0

    def det(i, ssr, dof, method="charuco"):
        return FrameDetection(index=i, name=str(i), width=640, height=480, cam_from_board=T, method=method,
                              rms_px=0.05, n_points=(dof + 6) // 2, cov_unit=cov * (100 if i == 3 else 1),
                              res_ssr=ssr, res_dof=dof, blur=100.0)

    # the capture's noise is 0.05 px (median); frame 2 has 10x worse corners, frame 3 a weak geometry
    dets = [det(0, 0.05**2 * 20, 20), det(1, 0.05**2 * 6, 6), det(2, 0.5**2 * 6, 6), det(3, 0.05**2 * 20, 20)]
    dets = predict_pose_errors(dets)
    assert dets[0].noise_px == pytest.approx(0.05) and dets[2].noise_px > 0.25
    cfg = SelectConfig(max_rot_err_deg=0.05)
    reasons = quality_reasons(dets, cfg)
    assert reasons[0] is None and reasons[1] is None  # same corners and geometry: same verdict
    assert reasons[2] == "pose_uncertain" and reasons[3] == "pose_uncertain"
    why = why_dropped(dets[3], reasons[3], cfg)
    assert "predicted error" in why and "exceeds the bound 0.05 deg" in why
