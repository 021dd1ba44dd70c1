"""COCO detections of the regressor's masks: the crop grid's mask back in the image, the entry's box/RLE."""

from __future__ import annotations

import cv2
import numpy as np

from nerfpose.datasets.coco_rle import rle_decode
from nerfpose.metrics import mask_iou
from nerfpose.regress.coco_out import coco_entry, coco_filename, mask_in_image
from nerfpose.regress.functional import crop_affine


def _ellipse_mask(w, h):
    m = np.zeros((h, w), np.uint8)
    cv2.ellipse(m, (70, 50), (25, 15), 30, 0, 360, 1, -1)
    return m > 0


def test_mask_back_in_image_is_exact_for_a_pixel_aligned_crop():
    m = _ellipse_mask(160, 120)
    A = crop_affine(70.5, 50.5, 64, 64)  # 1 crop px per image px, integer offset
    grid = cv2.warpAffine(m.astype(np.float32), A, (64, 64), flags=cv2.INTER_LINEAR)
    back = mask_in_image(grid, A, 160, 120, 0.5)
    assert np.array_equal(back, m)


def test_mask_back_in_image_from_a_coarser_grid():
    m = _ellipse_mask(160, 120)
    A = crop_affine(70.0, 50.0, 80, 40)  # 2 image px per crop px
    grid = cv2.warpAffine(m.astype(np.float32), A, (40, 40), flags=cv2.INTER_AREA)
    back = mask_in_image(grid, A, 160, 120, 0.5)
    assert mask_iou(back, m) > 0.93 and not back[:, :30].any()


def test_coco_entry():
    m = _ellipse_mask(160, 120)
    e = coco_entry(2, 7, 5, 0.25, m, 0.125)
    ys, xs = np.nonzero(m)
    assert e["bbox"] == [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
    assert np.array_equal(rle_decode(e["segmentation"]), m)
    assert (e["scene_id"], e["image_id"], e["category_id"], e["score"], e["time"]) == (2, 7, 5, 0.25, 0.125)
    assert coco_entry(2, 7, 5, 0.25, np.zeros_like(m), 0.1) is None
    assert coco_filename("nerfpose_lmo-test.csv") == "nerfpose_lmo-test.json"
