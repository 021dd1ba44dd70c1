"""COCO detections of the regressor's masks (``nerfpose predict --coco``): the BOP22 result format.

Each regressed detection gives one entry ``{scene_id, image_id, category_id, score, bbox, segmentation,
time}``, the toolkit's ``inout.save_coco_results`` layout, so that ``nerfpose eval --task bop22`` (and
the BOP server) grade the pipeline's 2D output: the mask is the network's mask probability warped from
its n x n output grid back to the image and thresholded (``SolverConfig.mask_threshold``, the
threshold the solver uses), the box is that mask's COCO box, the segmentation its uncompressed RLE
(``pycoco_utils.binary_mask_to_rle``). An empty mask gives no entry.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from nerfpose.datasets.coco_rle import bbox_from_binary_mask, binary_mask_to_rle


def mask_in_image(mask_prob: np.ndarray, crop_from_image: np.ndarray, width: int, height: int,
                  threshold: float = 0.5) -> np.ndarray:
    """The (H, W) bool image mask of a crop's mask probability.

    Args:
        mask_prob: (n, n) probabilities on the output grid. crop_from_image: (2, 3) image px -> grid px
            (OpenCV pixel centres, :func:`nerfpose.regress.functional.crop_affine`). width, height: image px.
    """
    A = np.asarray(crop_from_image, np.float64).reshape(2, 3)
    warped = cv2.warpAffine(np.asarray(mask_prob, np.float32), A, (int(width), int(height)),
                            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
                            borderValue=0.0)
    return warped > threshold


def coco_entry(scene_id: int, im_id: int, obj_id: int, score: float, mask: np.ndarray, time_s: float) -> dict | None:
    """One BOP22 COCO result entry of an image mask (None when the mask is empty)."""
    m = np.asarray(mask, bool)
    if not m.any():
        return None
    return {"scene_id": int(scene_id), "image_id": int(im_id), "category_id": int(obj_id), "score": float(score),
            "bbox": bbox_from_binary_mask(m), "segmentation": binary_mask_to_rle(m), "time": float(time_s)}


def coco_filename(csv_name: str) -> str:
    """``METHOD_DATASET-SPLIT.json`` next to the CSV ``METHOD_DATASET-SPLIT.csv``."""
    return Path(csv_name).with_suffix(".json").name


def save_coco_results(path: str | Path, entries: list[dict]) -> None:
    """Write the entries as one JSON list (atomically)."""
    from nerfpose.atomic import write_text

    write_text(path, json.dumps(entries) + "\n")


def coco_detections(masks: list, time_s: float, threshold: float) -> list[dict]:
    """Entries of one image's regressed detections, as ``predict`` collects them.

    Args:
        masks: (scene_id, im_id, Detection, mask_prob (n, n), crop_from_image (2, 3), PoseResult or None,
            image shape) per detection. time_s: the image's time (s), as in the CSV.
        threshold: mask probability threshold.

    Score: the CSV row's score (pose score x detection score) when a (finite) pose was found, else 0
    (the mask is still a detection; it ranks last).
    """
    out = []
    for sid, im_id, det, mp, A, res, shape in masks:
        m = mask_in_image(mp, A, shape[1], shape[0], threshold)
        posed = res is not None and bool(np.all(np.isfinite(res.R)) and np.all(np.isfinite(res.t)))
        score = float(res.score * det.score) if posed else 0.0
        e = coco_entry(sid, im_id, det.obj_id, score, m, time_s)
        if e is not None:
            out.append(e)
    return out
