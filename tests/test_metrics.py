"""nerfpose.metrics: the measures the demo, benchmarks and tests share, on hand-made cases."""

from __future__ import annotations

import numpy as np
import pytest

from nerfpose.geometry import make_T, rotvec_to_R
from nerfpose.metrics import add_error, adi_error, box_edge_errors, camera_pose_errors, mask_iou


def test_mask_iou():
    a = np.zeros((10, 10), bool)
    b = a.copy()
    assert mask_iou(a, b) == 1.0  # both empty: nothing missed
    a[2:6, 2:6] = True  # 16 px
    b[4:8, 2:6] = True  # 16 px, 8 shared
    assert mask_iou(a, b) == pytest.approx(8 / 24)
    assert mask_iou(a, np.zeros_like(a)) == 0.0


def test_box_edge_errors_are_signed_per_edge():
    gt = np.zeros((20, 30), bool)
    gt[5:10, 4:12] = True
    m = gt.copy()
    m[5:10, 12:14] = True  # reaches 2 px further right
    m[5, :] = False  # top row cut: 1 px lower
    assert box_edge_errors(m, gt).tolist() == [0.0, 1.0, 2.0, 0.0]


def test_camera_pose_errors():
    rng = np.random.default_rng(0)
    gt = {i: make_T(rotvec_to_R(rng.normal(size=3)), rng.normal(size=3) * 100) for i in range(4)}
    dR = rotvec_to_R(np.array([0.0, 0.0, np.radians(2.0)]))
    est = {i: make_T(dR @ T[:3, :3], T[:3, 3] + [3.0, 4.0, 0.0]) for i, T in gt.items() if i != 2}
    est[9] = gt[0]  # not in GT: not graded
    e = camera_pose_errors(est, gt)
    assert e.ids == [0, 1, 3]
    np.testing.assert_allclose(e.rot_deg, 2.0, atol=1e-9)
    np.testing.assert_allclose(e.t_mm, 5.0, atol=1e-9)
    for k, i in enumerate(e.ids):  # camera centres: -R^T t
        c_est, c_gt = -est[i][:3, :3].T @ est[i][:3, 3], -gt[i][:3, :3].T @ gt[i][:3, 3]
        assert e.centre_mm[k] == pytest.approx(np.linalg.norm(c_est - c_gt))


def test_add_and_adi():
    pts = np.array([[10.0, 0, 0], [-10.0, 0, 0], [0, 5.0, 0]])
    R, t = np.eye(3), np.zeros(3)
    assert add_error(R, t + [0, 0, 2.0], R, t, pts) == pytest.approx(2.0)
    flip = rotvec_to_R(np.array([0.0, np.pi, 0.0]))  # swaps the first two points
    pts2 = pts[:2]
    assert add_error(flip, t, R, t, pts2) == pytest.approx(20.0)
    assert adi_error(flip, t, R, t, pts2) == pytest.approx(0.0, abs=1e-9)
