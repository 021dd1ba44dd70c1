"""2D detections for ``nerfpose predict``: boxes from the dataset, a BOP detections JSON, or masks.

* ``gt``: ``bbox_visib`` of ``scene_gt_info.json`` with the object ids of ``scene_gt.json`` (an oracle
  detector; score 1, time 0).
* a BOP default-detections JSON: a list of ``{"scene_id", "image_id", "category_id", "bbox": [x, y, w,
  h], "score", optional "time"}`` (the format of the BOP challenge's default detections).
* ``masks:DIR``: a mask-based detector: for every mask PNG ``SCENE/DIR/IIIIII_GGGGGG.png`` (e.g. the
  output of a segmenter, or ``mask_visib``) the box of its largest connected component; object ids
  from ``scene_gt.json`` when present, else the single object given.

Boxes are ``(x, y, w, h)`` px in the BOP convention; empty boxes (w or h <= 0) are dropped, so an
image without any detection gives no estimate.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from nerfpose.datasets import bop_io
from nerfpose.errors import InputError


@dataclass(frozen=True)
class Detection:
    """One 2D detection. ``time_s``: the detector's time for the whole image (same for its boxes)."""

    scene_id: int
    im_id: int
    obj_id: int
    bbox: tuple[float, float, float, float]
    score: float = 1.0
    time_s: float = 0.0


Detections = dict[tuple[int, int], list[Detection]]


def _add(out: Detections, d: Detection) -> None:
    if d.bbox[2] > 0 and d.bbox[3] > 0:
        out.setdefault((d.scene_id, d.im_id), []).append(d)


def from_scene_gt_info(root, split: str, scene_dirs: list[Path], default_obj_id: int | None = None) -> Detections:
    """Oracle boxes (``bbox_visib``) of every GT instance."""
    out: Detections = {}
    for sdir in scene_dirs:
        sid = int(sdir.name)
        infos = bop_io.load_scene_gt_info(sdir / "scene_gt_info.json")
        gts = bop_io.load_scene_gt(sdir / "scene_gt.json") if (sdir / "scene_gt.json").is_file() else None
        for im_id, lst in infos.items():
            for gt_id, info in enumerate(lst):
                if gts is not None and im_id in gts and gt_id < len(gts[im_id]):
                    oid = gts[im_id][gt_id].obj_id
                elif default_obj_id is not None:
                    oid = default_obj_id
                else:
                    raise InputError("no scene_gt.json to give object ids of the boxes", file=sdir / "scene_gt.json",
                                     hint="pass --obj-id")
                _add(out, Detection(sid, im_id, oid, tuple(float(v) for v in info.bbox_visib)))
    return out


def from_bop_json(path) -> Detections:
    """Read a BOP default-detections JSON (see the module docstring)."""
    path = Path(path)
    d = bop_io.load_json(path)
    if not isinstance(d, list):
        raise InputError("expected a JSON list of detections", file=path)
    out: Detections = {}
    for i, e in enumerate(d):
        if not isinstance(e, dict):
            raise InputError("detection must be an object", file=path, field=str(i))
        try:
            box = [float(v) for v in e["bbox"]]
            if len(box) != 4 or not np.all(np.isfinite(box)):
                raise ValueError
            det = Detection(int(e["scene_id"]), int(e["image_id"]), int(e["category_id"]), tuple(box),
                            float(e.get("score", 1.0)), float(e.get("time", 0.0)))
        except KeyError as k:
            raise InputError(f"missing key {k}", file=path, field=f"{i}/{k.args[0]}") from None
        except (TypeError, ValueError):
            raise InputError("bad value (bbox must be 4 finite numbers; ids integers; score a number)",
                             file=path, field=str(i)) from None
        _add(out, det)
    return out


def from_masks(scene_dirs: list[Path], mask_dir: str, default_obj_id: int | None = None) -> Detections:
    """Mask-based detector: the largest connected component's box of each mask PNG (timed per image), in
    BOP's ``bbox_visib`` convention (``w = x_max - x_min``)."""
    out: Detections = {}
    for sdir in scene_dirs:
        sid = int(sdir.name)
        mdir = sdir / mask_dir
        if not mdir.is_dir():
            raise InputError("mask folder not found", file=mdir)
        gts = bop_io.load_scene_gt(sdir / "scene_gt.json") if (sdir / "scene_gt.json").is_file() else None
        files: dict[int, list[Path]] = {}
        for p in sorted(mdir.glob("*.png")):
            parts = p.stem.split("_")
            if len(parts) == 2 and all(s.isdigit() for s in parts):
                files.setdefault(int(parts[0]), []).append(p)
        for im_id, ps in files.items():
            t0 = time.perf_counter()
            dets = []
            for p in ps:
                gt_id = int(p.stem.split("_")[1])
                if gts is not None and im_id in gts and gt_id < len(gts[im_id]):
                    oid = gts[im_id][gt_id].obj_id
                elif default_obj_id is not None:
                    oid = default_obj_id
                else:
                    raise InputError("no object id for a mask", file=p, hint="pass --obj-id")
                m = bop_io.load_mask(p).astype(np.uint8)
                n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
                if n <= 1:
                    continue
                k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
                x, y, w, h = (int(stats[k, j]) for j in (cv2.CC_STAT_LEFT, cv2.CC_STAT_TOP, cv2.CC_STAT_WIDTH,
                                                         cv2.CC_STAT_HEIGHT))
                # the box as scene_gt_info's bbox_visib (calc_2d_bbox: w = x_max - x_min)
                dets.append((oid, (x, y, w - 1, h - 1), float(stats[k, cv2.CC_STAT_AREA])))
            dt = time.perf_counter() - t0
            for oid, box, _area in dets:
                _add(out, Detection(sid, im_id, oid, tuple(float(v) for v in box), 1.0, dt))
    return out


def save_bop_json(path, dets: Detections) -> None:
    """Write detections as a BOP detections JSON."""
    from nerfpose.atomic import write_text

    rows = [{"scene_id": d.scene_id, "image_id": d.im_id, "category_id": d.obj_id, "bbox": list(d.bbox),
             "score": d.score, "time": d.time_s} for k in sorted(dets) for d in dets[k]]
    write_text(path, json.dumps(rows) + "\n")
