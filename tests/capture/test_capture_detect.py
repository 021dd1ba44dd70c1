"""Board detection, board pose, selection and alignment on exact plane-homography renders."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from nerfpose.capture.board import BoardSpec
from nerfpose.capture.colmap import align_to_board, apply_similarity, umeyama
from nerfpose.capture.detect import (
    BoardDetector,
    blur_measure,
    corner_symmetry,
    estimate_pose,
    symmetry_inliers,
)
from nerfpose.capture.render_board import hemisphere_poses, render_board
from nerfpose.capture.select import SelectConfig, cover_view_sphere, drop_duplicates, select_frames
from nerfpose.geometry import (
    K_from_params,
    invert_T,
    look_at,
    make_T,
    project_points,
    rotation_angle_deg,
    rotvec_to_R,
)

SPEC = BoardSpec()
K = K_from_params(600.0, 600.0, 321.5, 238.5)


def _views(n=6, seed=0, occlude=False):
    poses = hemisphere_poses(SPEC, n, seed=seed)
    ims = []
    for i, T in enumerate(poses):
        occ = None
        if occlude:
            c = K @ (T[:3, :3] @ SPEC.centre_mm + T[:3, 3])
            c = c[:2] / c[2]
            a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
            occ = np.stack([c[0] + 70 * np.cos(a), c[1] + 45 * np.sin(a)], 1)
        ims.append(render_board(SPEC, K, T, 640, 480, px_per_mm=4, noise_sigma=1.0, seed=i, occluder=occ))
    return poses, ims


def test_all_corners_and_accurate_pose():
    det = BoardDetector(SPEC)
    poses, ims = _views(6)
    rot, cen, rms = [], [], []
    for T, im in zip(poses, ims):
        d = estimate_pose(det.detect(im), det, K, None)
        uv = project_points(K, T[:3, :3], T[:3, 3], det.corner_obj)
        inside = np.all((uv > 70) & (uv < np.array([640 - 70, 480 - 70])), axis=1)  # whole squares around it in view
        assert set(np.flatnonzero(inside)) <= set(d.charuco_ids.tolist()) and d.method == "charuco"
        rms.append(d.rms_px)
        rot.append(rotation_angle_deg(d.cam_from_board[:3, :3], T[:3, :3]))
        cen.append(np.linalg.norm(invert_T(d.cam_from_board)[:3, 3] - invert_T(T)[:3, 3]))
    assert np.median(rms) < 0.15 and np.max(rms) < 0.5
    assert np.median(rot) < 0.06 and np.max(rot) < 0.3
    assert np.median(cen) < 0.6


def test_occluded_board_falls_back_and_reasons():
    det = BoardDetector(SPEC)
    poses, ims = _views(8, seed=3, occlude=True)
    dets = [estimate_pose(det.detect(im, i, str(i)), det, K, None) for i, im in enumerate(ims)]
    assert all(d.n_corners < 24 for d in dets)
    ok = [d for d in dets if d.cam_from_board is not None]
    assert len(ok) >= 6
    errs = [rotation_angle_deg(d.cam_from_board[:3, :3], poses[d.index][:3, :3]) for d in ok]
    assert np.max(errs) < 1.0
    blank = det.detect(np.full((480, 640), 128, np.uint8))
    assert estimate_pose(blank, det, K, None).reason == "no_board"


def test_distortion_is_modelled():
    dist = np.array([-0.15, 0.08, 0.001, -0.001, 0.0])
    T = hemisphere_poses(SPEC, 1, seed=4)[0]
    im = render_board(SPEC, K, T, 640, 480, px_per_mm=4, dist=dist)
    det = BoardDetector(SPEC)
    d = det.detect(im)
    good = estimate_pose(d, det, K, dist)
    bad = estimate_pose(d, det, K, None)
    assert good.rms_px < 0.15 and good.rms_px < 0.7 * bad.rms_px
    assert rotation_angle_deg(good.cam_from_board[:3, :3], T[:3, :3]) < 0.15


def test_blur_measure_orders_sharpness():
    _, ims = _views(1)
    sharp = blur_measure(ims[0])
    assert blur_measure(cv2.GaussianBlur(ims[0], (0, 0), 2.0)) < 0.5 * sharp


def test_duplicates_and_coverage():
    T0 = look_at(np.array([140.0, 100.0, -500.0]), SPEC.centre_mm, up=np.array([0, 0, -1.0]))
    Ts = np.stack([T0, T0 @ make_T(rotvec_to_R(np.array([0.002, 0, 0])), np.zeros(3)), T0])
    Ts[2, :3, 3] += np.array([30.0, 0, 0])
    assert drop_duplicates(Ts, 1.0, 5.0).tolist() == [True, False, True]
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(200, 3))
    dirs[:150] = dirs[:150] * 0.05 + np.array([0, 0, 1.0])  # a crowd near one direction
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    pick = cover_view_sphere(dirs, 10)
    assert len(set(pick.tolist())) == 10
    assert np.sum(pick < 150) <= 3  # the crowd does not dominate the selection


def test_select_frames_drops_blur_and_uncertain():
    det = BoardDetector(SPEC)
    poses, ims = _views(6, seed=1)
    ims[2] = cv2.GaussianBlur(ims[2], (0, 0), 3.0)
    dets = [estimate_pose(det.detect(im, i, str(i)), det, K, None) for i, im in enumerate(ims)]
    dets[4].rot_std_deg = 2.0
    reasons = select_frames(dets, SPEC.centre_mm, SelectConfig())
    assert reasons[2] in ("blur", "high_rms", "pose_uncertain", "no_board", "too_few_corners")
    assert reasons[4] == "pose_uncertain"
    assert sum(r is None for r in reasons) >= 3
    reasons = select_frames(dets, SPEC.centre_mm, SelectConfig(max_frames=2))
    assert sum(r is None for r in reasons) == 2 and "not_selected" in reasons


def test_umeyama_and_alignment_round_trip():
    rng = np.random.default_rng(0)
    R = rotvec_to_R(np.array([0.3, -0.2, 0.5]))
    s, t = 37.0, np.array([10.0, -5.0, 3.0])
    src = rng.normal(size=(10, 3))
    s2, R2, t2 = umeyama(src, s * src @ R.T + t)
    assert s2 == pytest.approx(s) and np.allclose(R2, R) and np.allclose(t2, t)
    board = {f"{i}": T for i, T in enumerate(hemisphere_poses(SPEC, 6, seed=2))}
    # COLMAP frame = board frame scaled down by s and moved: x_board = s R x_col + t
    col = {}
    for k, T in board.items():
        Rc = T[:3, :3] @ R
        tc = (T[:3, :3] @ t + T[:3, 3]) / s
        col[k] = make_T(Rc, tc)
    sim = align_to_board(col, board)
    assert sim["scale"] == pytest.approx(s, rel=1e-9)
    for k in board:
        assert np.allclose(apply_similarity(col[k], sim["scale"], sim["R"], sim["t"]), board[k], atol=1e-6)
    assert align_to_board(dict(list(col.items())[:2]), board) is None


def test_corner_symmetry_flags_spoilt_corners():
    # a clean chessboard corner is point-symmetric; one with a shadow edge across it is not
    yy, xx = np.mgrid[0:128, 0:128].astype(float)
    x0, y0 = 64.3, 63.7  # the corner (smooth, anti-aliased edges)
    board = 115.0 + 85.0 * np.tanh((xx - x0) / 0.7) * np.tanh((yy - y0) / 0.7)
    rng = np.random.default_rng(0)
    img = np.clip(board + rng.normal(0, 1.5, board.shape), 0, 255).astype(np.uint8)
    shadow = img.copy()
    shadow[:, 67:] = (shadow[:, 67:] * 0.5).astype(np.uint8)
    c = np.array([[x0, y0], [x0 + 50, y0]])  # the corner, and a neighbour setting the window scale
    clean, spoilt = corner_symmetry(img, c)[0], corner_symmetry(shadow, c)[0]
    assert clean < 0.1 and spoilt > 3 * clean
    # capture-wide threshold: robust z-score over all corners
    vals = [np.r_[rng.normal(0.05, 0.01, 200), [0.5, 0.8]]]
    masks, thr = symmetry_inliers(vals)
    assert 0.06 < thr < 0.2 and masks[0][:200].mean() > 0.98 and not masks[0][200:].any()
    assert symmetry_inliers([np.array([0.1, 0.9])])[1] == np.inf  # too few corners to judge
