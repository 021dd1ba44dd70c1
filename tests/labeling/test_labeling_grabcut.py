"""GrabCut from a box and refinement of a rough prior on a small synthetic image."""

from __future__ import annotations

import numpy as np
import pytest

from nerfpose.errors import InputError
from nerfpose.labeling.grabcut import grabcut_box, grabcut_refine
from nerfpose.metrics import mask_iou


def _image(seed=0):
    rng = np.random.default_rng(seed)
    H, W = 90, 120
    img = rng.integers(90, 140, (H, W, 3)).astype(np.uint8)
    img[..., 2] = rng.integers(150, 200, (H, W))  # bluish noisy background
    yy, xx = np.mgrid[0:H, 0:W]
    obj = ((xx - 60) / 28.0) ** 2 + ((yy - 45) / 20.0) ** 2 <= 1.0
    img[obj] = (rng.integers(180, 230, (obj.sum(), 1)) * np.array([[1.0, 0.5, 0.2]])).astype(np.uint8)
    return img, obj


def test_grabcut_box():
    img, obj = _image()
    m = grabcut_box(img, [28, 22, 65, 47])
    assert mask_iou(m, obj) > 0.9


def test_grabcut_refine_improves_a_dilated_prior():
    import cv2

    img, obj = _image(1)
    prior = cv2.dilate(obj.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    ref = grabcut_refine(img, prior, band_px=5)
    assert mask_iou(ref, obj) > mask_iou(prior, obj)
    assert mask_iou(ref, obj) > 0.93


def test_box_edges_follow_bop():
    """BOP's boxes: ``w = x_max - x_min``, so w = 0 is one column; [-1, -1, -1, -1] is "not visible"."""
    img, _ = _image()
    img[10:16, 10] = (250, 125, 50)  # a one-column object
    m = grabcut_box(img, [10, 10, 0, 5])
    assert m.any() and not m[:, :10].any() and not m[:, 11:].any() and not m[:10].any() and not m[16:].any()
    assert not grabcut_box(img, [-1, -1, -1, -1]).any()
    assert not grabcut_box(img, None).any()
    for bad in ([10, 10, -3, 5], [10, 10, 5, -1], [-1, -1, -1, 5]):
        with pytest.raises(InputError):
            grabcut_box(img, bad)
