"""Board-guided corners: local homographies, the corner model fit, recovery of corners OpenCV missed."""

from __future__ import annotations

import numpy as np

from nerfpose.capture.board import BoardSpec
from nerfpose.capture.corners import (
    apply_homography,
    expected_contrast_sign,
    fit_corners,
    local_homographies,
    quadrant_sign,
)
from nerfpose.capture.detect import BoardDetector, DetectorConfig, estimate_pose
from nerfpose.capture.render_board import render_board
from nerfpose.geometry import K_from_params, look_at, project_points, rotation_angle_deg

SPEC = BoardSpec()


def _corner_image(c, A, size=40, ss=8, noise=1.0, seed=0):
    """A chessboard corner at c (px) whose board axes map to the columns of A (px per unit), box-filtered
    over ss x ss samples per pixel (a camera integrating light), with Gaussian noise."""
    o = (np.arange(ss) + 0.5) / ss - 0.5
    ys, xs = np.mgrid[0:size, 0:size].astype(float)
    acc = np.zeros((size, size))
    Ainv = np.linalg.inv(A)
    for dy in o:
        for dx in o:
            p = np.stack([xs + dx - c[0], ys + dy - c[1]], -1) @ Ainv.T
            acc += np.where(p[..., 0] * p[..., 1] > 0, 220.0, 30.0)
    acc /= ss * ss
    rng = np.random.default_rng(seed)
    return np.clip(acc + rng.normal(0, noise, acc.shape), 0, 255).astype(np.uint8)


def test_fit_corners_small_foreshortened_squares():
    # a 20 px x 9 px (foreshortened, sheared) square, markers of 10 px: +-0.22 of it is +-4 x +-2 px
    rng = np.random.default_rng(1)
    errs = []
    for k in range(12):
        A = np.array([[20.0, 4.0], [2.0, 9.0]]) / 40.0  # px per mm of a 40 mm square
        c = np.array([19.0, 20.0]) + rng.uniform(-0.5, 0.5, 2)
        img = _corner_image(c, A * 40.0, seed=k)
        fit = fit_corners(img, (c + rng.uniform(-0.7, 0.7, 2))[None], A[None], 40.0)
        assert fit["ok"][0] and fit["rms"][0] < 0.25
        # the (+x, +y) quadrant is white (220): the contrast has the sign the board predicts
        assert np.sign(fit["contrast"][0]) == expected_contrast_sign(np.array([1.0]), A[None])[0]
        errs.append(np.linalg.norm(fit["px"][0] - c))
    assert np.median(errs) < 0.05 and np.max(errs) < 0.12


def test_local_homography_is_exact_on_a_plane():
    H0 = np.array([[2.0, 0.3, 50.0], [-0.2, 1.5, 40.0], [1e-4, 3e-4, 1.0]])
    rng = np.random.default_rng(0)
    src = rng.uniform(0, 200, (40, 2))
    h = np.c_[src, np.ones(len(src))] @ H0.T
    px = h[:, :2] / h[:, 2:]
    targets = np.array([[100.0, 100.0], [20.0, 180.0], [1000.0, 1000.0]])
    H, used = local_homographies(targets, src, px, radius_mm=60.0)
    uv, J = apply_homography(H[:2], targets[:2])
    t = np.c_[targets[:2], np.ones(2)] @ H0.T
    assert np.allclose(uv, t[:, :2] / t[:, 2:], atol=1e-6) and used[0] >= 6
    assert np.isnan(H[2]).all() and used[2] == 0  # far from every point found: no prediction
    e = 1e-3
    t1, t2 = (np.c_[targets[:1] + [s, 0], 1.0] @ H0.T for s in (-e, e))
    assert np.allclose(J[0, :, 0], (t2[0, :2] / t2[0, 2] - t1[0, :2] / t1[0, 2]) / (2 * e), atol=1e-4)


def test_quadrant_sign_matches_the_board_image():
    det = BoardDetector(SPEC)
    q = quadrant_sign(SPEC, det.corner_obj)
    # corner 0 sits at (40, 40) mm: square (1, 1) on its (+x, +y) side is black on OpenCV's board
    # (the top-left square (0, 0) is black and colours alternate)
    assert q[0] == -1 and set(np.unique(q)) == {-1.0, 1.0}
    assert q[1] == 1  # (2, 1) is white


def _small_views(n=6, seed=0):
    """Renders with 12-18 px markers, strongly foreshortened (30-40 deg above the board)."""
    K = K_from_params(576.0, 577.0, 326.0, 235.0)
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        az = rng.uniform(0, 2 * np.pi)
        el = np.radians(rng.uniform(30, 40))
        d = rng.uniform(560, 640)
        eye = SPEC.centre_mm + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
        T = look_at(eye, SPEC.centre_mm, up=np.array([0.0, 0.0, -1.0]))
        out.append((T, render_board(SPEC, K, T, 640, 480, px_per_mm=6.0, noise_sigma=1.0, seed=seed * 100 + i)))
    return K, out


def test_recovery_and_fit_on_small_markers():
    K, views = _small_views(6, seed=2)
    plain = BoardDetector(SPEC, DetectorConfig(refine_markers=False, corner_fit=False, recover_corners=False))
    ours = BoardDetector(SPEC)
    n_plain, n_ours, err, rot = [], [], [], []
    for T, im in views:
        a, b = plain.detect(im), ours.detect(im)
        n_plain.append(a.n_corners)
        n_ours.append(b.n_corners)
        uv = project_points(K, T[:3, :3], T[:3, 3], ours.corner_obj[b.charuco_ids])
        err.append(np.linalg.norm(uv - b.charuco_px, axis=1))
        p = estimate_pose(b, ours, K, None)
        rot.append(rotation_angle_deg(p.cam_from_board[:3, :3], T[:3, :3]))
    err = np.concatenate(err)
    assert np.mean(n_ours) >= np.mean(n_plain) + 3 and np.mean(n_ours) >= 20
    assert np.median(err) < 0.06 and err.max() < 0.4  # no recovered corner is a wrong one
    assert np.median(rot) < 0.03


def test_recovery_leaves_hidden_corners_out():
    K, views = _small_views(4, seed=3)
    det = BoardDetector(SPEC)
    plain = BoardDetector(SPEC, DetectorConfig(corner_fit=False, recover_corners=False))
    n_rec = 0
    for T, im in views:
        c = project_points(K, T[:3, :3], T[:3, 3], SPEC.centre_mm[None])[0]
        a = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        occ = np.stack([c[0] + 45 * np.cos(a), c[1] + 30 * np.sin(a)], 1)
        im = render_board(SPEC, K, T, 640, 480, px_per_mm=6.0, noise_sigma=1.0, occluder=occ)
        d = det.detect(im)
        rec = ~np.isin(d.charuco_ids, plain.detect(im).charuco_ids)  # added by the board-guided fit
        assert rec.sum() == d.n_recovered
        n_rec += d.n_recovered
        uv = project_points(K, T[:3, :3], T[:3, 3], det.corner_obj[d.charuco_ids])
        assert np.linalg.norm(uv - d.charuco_px, axis=1)[rec].max(initial=0) < 0.3
        hidden = np.linalg.norm(project_points(K, T[:3, :3], T[:3, 3], det.corner_obj) - c, axis=1) < 25
        assert not np.isin(np.flatnonzero(hidden), d.charuco_ids).any()
        p = estimate_pose(d, det, K, None)
        assert rotation_angle_deg(p.cam_from_board[:3, :3], T[:3, :3]) < 0.1
    assert n_rec >= 20  # the occluder hides the markers beside many corners: OpenCV drops those


def test_small_markers_are_detected_again_at_twice_the_resolution():
    # markers of ~10 px (20 mm at 1.1-1.2 m, f 576 px): OpenCV at 1x finds almost none
    K = K_from_params(576.0, 577.0, 326.0, 235.0)
    det = BoardDetector(SPEC)
    once = BoardDetector(SPEC, DetectorConfig(upscale_below_px=0))
    for d in (1100.0, 1200.0):
        el = np.radians(50)
        eye = SPEC.centre_mm + d * np.array([np.cos(el), 0.3, -np.sin(el)])
        T = look_at(eye, SPEC.centre_mm, up=np.array([0.0, 0.0, -1.0]))
        im = render_board(SPEC, K, T, 640, 480, px_per_mm=6.0, noise_sigma=1.0, seed=1)
        a, b = det.detect(im), once.detect(im)
        assert a.upscaled and not b.upscaled
        assert a.n_markers >= 10 and b.n_markers <= 4 and a.n_corners >= 20
        # the corners are in the input's pixels (the 2x coordinates mapped back)
        uv = project_points(K, T[:3, :3], T[:3, 3], det.corner_obj[a.charuco_ids])
        assert np.median(np.linalg.norm(uv - a.charuco_px, axis=1)) < 0.1
        p = estimate_pose(a, det, K, None)
        assert rotation_angle_deg(p.cam_from_board[:3, :3], T[:3, :3]) < 0.15
