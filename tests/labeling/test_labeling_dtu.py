"""Real calibrated views (DTU scan 37, ../shared/data): GrabCut from mask boxes, then the multi-view
refinement with the given cameras. Images are downscaled 4x to keep the test fast."""

from __future__ import annotations

import numpy as np

from nerfpose.labeling.grabcut import grabcut_box
from nerfpose.labeling.idr import load_idr_cameras
from nerfpose.labeling.multiview import multiview_refine
from nerfpose.labeling.scene import mask_box
from nerfpose.metrics import mask_iou

IDS = [0, 6, 12, 18, 24, 30, 36, 42]
S = 4


def test_dtu_grabcut_and_multiview(shared_data):
    import cv2

    d = shared_data / "dtu_scan37_neus_subset"
    K, T, radius = load_idr_cameras(d / "cameras_sphere.npz", IDS)
    K = K.copy()
    K[:, :2] /= S
    K[:, 0, 2] += 0.5 / S - 0.5  # pixel centres: u_small = (u + 0.5) / S - 0.5
    K[:, 1, 2] += 0.5 / S - 0.5
    imgs, gts = {}, {}
    for i in IDS:
        im = cv2.imread(str(d / "image" / f"{i:06d}.png"))[..., ::-1]
        imgs[i] = cv2.resize(im, None, fx=1 / S, fy=1 / S, interpolation=cv2.INTER_AREA)
        m = cv2.imread(str(d / "mask" / f"{i:03d}.png"))[..., 0].astype(np.float32) / 255
        gts[i] = cv2.resize(m, None, fx=1 / S, fy=1 / S, interpolation=cv2.INTER_AREA) >= 0.5
    gc = {i: grabcut_box(imgs[i], mask_box(gts[i])) for i in IDS}
    iou_gc = np.median([mask_iou(gc[i], gts[i]) for i in IDS])
    assert iou_gc >= 0.85, iou_gc
    mv, cons = multiview_refine(imgs.__getitem__, IDS, K, T, gc, n_voxels=300_000)
    iou_mv = np.median([mask_iou(mv[i], gts[i]) for i in IDS])
    assert iou_mv >= 0.90, iou_mv
    assert all(0 <= c <= 1 for c in cons.values())
