"""Real photos: OpenCV's ChArUco tutorial images (../shared/data/opencv_aruco_charuco_tutorial)."""

from __future__ import annotations

import json

import cv2
import numpy as np

from nerfpose.app.cli import main
from nerfpose.capture.board import BoardSpec, save_board
from nerfpose.capture.detect import BoardDetector


def _yml_K(path):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    K = fs.getNode("camera_matrix").mat()
    fs.release()
    return K


def test_tutorial_detection_and_calibration(shared_data, tmp_path):
    d = shared_data / "opencv_aruco_charuco_tutorial"
    spec = BoardSpec(squares_x=5, squares_y=7, square_mm=40.0, marker_mm=20.0, dictionary="DICT_6X6_250")
    det = BoardDetector(spec)
    for p in sorted((d / "charuco_calibration").glob("*.jpg")):
        r = det.detect(cv2.imread(str(p)))
        assert r.n_corners == 24, p.name  # every corner of the clear views
    assert det.detect(cv2.imread(str(d / "charuco_detection" / "chocclusion_original.jpg"))).n_corners >= 12
    save_board(tmp_path / "board.yaml", spec)
    out = tmp_path / "scene"
    assert main(["capture", str(d / "charuco_calibration"), "--board", str(tmp_path / "board.yaml"), "--calibrate",
                 "--out", str(out)]) == 0
    cam = json.loads((out / "camera_calibrated.json").read_text())
    K = np.array(cam["cam_K"]).reshape(3, 3)
    K_cv = _yml_K(d / "tutorial_camera_charuco.yml")
    assert cam["rms_px"] <= 0.3
    assert abs(K[0, 0] / K_cv[0, 0] - 1) <= 0.01 and abs(K[1, 1] / K_cv[1, 1] - 1) <= 0.01
    rep = json.loads((out / "capture_report.json").read_text())
    assert rep["summary"]["kept"] == 4 and all(f["n_corners"] == 24 for f in rep["frames"])


def test_tutorial_legacy_setting_is_irrelevant_for_7_rows(shared_data):
    # 7 rows is odd: the legacy layout is the same board, so both settings find every corner
    d = shared_data / "opencv_aruco_charuco_tutorial" / "charuco_calibration"
    im = cv2.imread(str(sorted(d.glob("*.jpg"))[0]))
    for legacy in (False, True):
        spec = BoardSpec(squares_x=5, squares_y=7, square_mm=40.0, marker_mm=20.0, legacy_pattern=legacy)
        assert BoardDetector(spec).detect(im).n_corners == 24
