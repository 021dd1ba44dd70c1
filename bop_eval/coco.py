"""BOP22 2D detection and segmentation (COCO AP/AR), scored as bop_toolkit's ``eval_bop22_coco.py``.

A result file is the toolkit's COCO JSON (``METHOD_DATASET-SPLIT[-TYPE][_ANY].json`` or ``.json.gz``):
a list of ``{scene_id, image_id, category_id, score, bbox [x, y, w, h] px, segmentation RLE, time s}``.
The GT is ``scene_gt_coco.json`` of each target scene as the toolkit's ``scripts/calc_gt_coco.py``
writes it (amodal box from ``mask/``, visible mask from ``mask_visib/``, ``ignore`` when
``visib_fract < 0.1``); a scene without the file gets it computed the same way (:func:`scene_gt_coco`).

What is followed, from the toolkit's code (thodan/bop_toolkit ``scripts/eval_bop22_coco.py``,
``bop_toolkit_lib/pycoco_utils.py``, ``inout.check_coco_results_`` / ``check_consistent_timings``):

* only the target images count; a track (``bbox`` or ``segm``) takes the entries whose ``bbox`` /
  ``segmentation`` is non-empty, in file order, grouped by target scene in the targets' order;
* scenes are merged into one COCO set (``merge_coco_annotations``: image ids shifted by the largest id so
  far + 1, annotation ids by the largest + 1), the results' image ids shifted alike;
* ``loadRes`` sets a detection's area from the kind of the first result: its box ``w * h`` when the first
  has a non-empty box (so in the segm track too), else the mask's pixel count;
* COCOeval as the toolkit runs it: MartinSmeyer/cocoapi, whose ``_prepare`` keeps a GT's ``ignore`` flag
  where PyPI's pycocotools overwrites it with ``iscrowd``; :func:`fork_cocoeval` is PyPI's COCOeval with
  that one line as the fork has it. Within an image, equal scores keep the file's order (mergesort);
* no result for a track, or a file whose entries are all outside the targets: every score -1 (the
  toolkit's ``IndexError`` branch);
* ``average_time_per_image`` is ``check_consistent_timings`` run over the whole file *after* the merge
  shifted, in place, the image ids of the entries it took (scenes after the first): the mean of the
  first time of each ``(scene_id, image_id)`` key, -1 when an entry before the end (or the stop) has no
  time or a negative one, and it stops at the first key whose time differs by more than 1 ms, which a
  shifted id can meet (a target image's shifted id equal to a non-target image's). :func:`toolkit_time`
  reproduces that, so the time can differ from the plain per-image mean and between the two tracks.

Decisions beyond the toolkit (bad input is refused, exit 2, naming the entry ``[i].key``): a NaN or
infinite score or time, a bool where an id is expected, a box that is not 4 finite numbers with
``w, h >= 0``, an RLE whose counts do not cover its ``size`` or whose ``size`` is not the image's, and
(segm) a result without a box when the first has one (the toolkit fails there: a KeyError, or for an
empty box an IndexError that it reports as -1 for every score), and
(segm) an uncompressed RLE with a ``bbox`` key when the first result has no box (the toolkit's
``maskUtils.area`` fails on it with a TypeError).
"""

from __future__ import annotations

import contextlib
import gzip
import io
import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nerfpose.datasets.coco_rle import (  # noqa: F401  (re-exported: the format helpers of this module)
    bbox_from_binary_mask,
    binary_mask_to_rle,
    rle_counts,
    rle_decode,
    rle_from_string,
    rle_to_string,
)
from nerfpose.errors import InputError, NerfposeError

log = logging.getLogger(__name__)

#: The toolkit's score keys, in its order (``res_types`` of eval_bop22_coco.py), then the time.
RES_TYPES = ("AP", "AP50", "AP75", "AP_small", "AP_medium", "AP_large",
             "AR1", "AR10", "AR100", "AR_small", "AR_medium", "AR_large")
TIME_KEY = "average_time_per_image"
ANN_TYPES = ("bbox", "segm")
#: GT instances less visible than this are flagged ``ignore`` (calc_gt_coco.py).
IGNORE_VISIB_FRACT = 0.1
#: Largest tolerated difference between the times of one image's entries (s), as the toolkit.
TIME_TOLERANCE_S = 0.001


# ------------------------------------------------------------------------------------------- results


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def read_coco_json(path: str | Path) -> Any:
    """Parse a ``.json`` / ``.json.gz`` file; InputError (line) when it is not JSON."""
    path = Path(path)
    try:
        raw = path.read_bytes()
        if path.name.endswith(".gz"):
            raw = gzip.decompress(raw)
        return json.loads(raw.decode("utf-8"))
    except FileNotFoundError:
        raise InputError("file not found", file=path) from None
    except json.JSONDecodeError as e:
        raise InputError(f"not valid JSON: {e.msg}", file=path, line=e.lineno) from None
    except (OSError, UnicodeDecodeError, EOFError) as e:
        raise InputError(f"cannot read: {e}", file=path) from None


def entry_problems(entries: Any, path: str | Path | None = None,
                   image_sizes: dict[tuple[int, int], tuple[int, int]] | None = None) -> list[InputError]:
    """Every problem of a COCO result list (the toolkit's ``check_coco_results_`` and the decisions of
    the module docstring), each naming the entry as ``[i].key``.

    Args:
        entries: the parsed JSON. image_sizes: (scene_id, image_id) -> (H, W) of the target images;
            when given, an RLE's ``size`` must be its image's.
    """
    probs: list[InputError] = []

    def bad(i: int, key: str, msg: str) -> None:
        probs.append(InputError(msg, file=path, field=f"[{i}]" + (f".{key}" if key else "")))

    if not isinstance(entries, list):
        return [InputError("a COCO result file is a JSON list of detections", file=path)]
    if not entries:
        return [InputError("no detections in the file (the toolkit refuses an empty file)", file=path)]
    times: dict[tuple[int, int], tuple[int, float]] = {}
    for i, r in enumerate(entries):
        if not isinstance(r, dict):
            bad(i, "", "an entry must be a JSON object")
            continue
        ok_ids = True
        for k in ("scene_id", "image_id", "category_id"):
            if k not in r:
                bad(i, k, f"'{k}' key missing")
                ok_ids = False
            elif not _is_int(r[k]):
                bad(i, k, f"'{k}' value should be of type 'int' (got {r[k]!r:.40})")
                ok_ids = False
        if "score" not in r:
            bad(i, "score", "'score' key missing")
        elif not _is_num(r["score"]) or not math.isfinite(r["score"]):
            bad(i, "score", f"'score' should be a finite number (got {r['score']!r:.40}); NaN would make the "
                            "ranking arbitrary")
        if "bbox" in r:
            b = r["bbox"]
            if not isinstance(b, list):
                bad(i, "bbox", "'bbox' should be a list [x, y, w, h] (px) or []")
            elif b and (len(b) != 4 or not all(_is_num(v) and math.isfinite(v) for v in b)):
                bad(i, "bbox", f"'bbox' should be 4 finite numbers [x, y, w, h] (got {b!r:.60})")
            elif b and (b[2] < 0 or b[3] < 0):
                bad(i, "bbox", f"'bbox' width and height must be >= 0 (got {b!r:.60})")
        if "segmentation" in r:
            s = r["segmentation"]
            if not isinstance(s, dict):
                bad(i, "segmentation", "Segmentation not in RLE format! (a dict {counts, size} is expected)")
            elif s:
                prob = _rle_problem(s)
                if prob is None and image_sizes is not None and ok_ids:
                    hw = image_sizes.get((r["scene_id"], r["image_id"]))
                    if hw is not None and tuple(int(v) for v in s["size"]) != tuple(hw):
                        prob = f"RLE size {list(s['size'])} is not the image's [H, W] {list(hw)}"
                if prob is not None:
                    bad(i, "segmentation", prob)
        if "time" in r:
            t = r["time"]
            if not _is_num(t) or not math.isfinite(t):
                bad(i, "time", f"'time' should be a finite number (got {t!r:.40})")
            elif ok_ids and t >= 0:
                key = (r["scene_id"], r["image_id"])
                if key in times and abs(times[key][1] - t) > TIME_TOLERANCE_S:
                    bad(i, "time", f"time {t!r} differs from {times[key][1]!r} of entry [{times[key][0]}] for the same "
                                   f"image (scene {key[0]}, image {key[1]}); all entries of an image must carry the "
                                   f"same time (within {TIME_TOLERANCE_S * 1000:g} ms)")
                times.setdefault(key, (i, float(t)))
    return probs


def _rle_problem(s: dict) -> str | None:
    if "counts" not in s or "size" not in s:
        return "Incorrect RLE format! (needs 'counts' and 'size')"
    size = s["size"]
    if not (isinstance(size, list) and len(size) == 2 and all(_is_int(v) and v >= 0 for v in size)):
        return f"RLE 'size' should be [H, W] (got {size!r:.40})"
    c = s["counts"]
    if isinstance(c, str):
        try:
            counts = rle_from_string(c)
        except ValueError as e:
            return f"RLE 'counts' string is malformed: {e}"
    elif isinstance(c, list) and all(_is_int(v) for v in c):
        counts = c
    else:
        return "RLE 'counts' should be a list of ints or a compressed string"
    if any(v < 0 for v in counts):
        return "RLE 'counts' has a negative run"
    if sum(counts) != size[0] * size[1]:
        return f"RLE runs cover {sum(counts)} pixels, its size {size} has {size[0] * size[1]}"
    return None


def tracks_present(entries: list[dict]) -> tuple[str, ...]:
    """The tracks a (checked) result list carries: ``bbox`` if an entry has a non-empty box, ``segm`` if
    one has a non-empty segmentation."""
    out = []
    if any(r.get("bbox") for r in entries):
        out.append("bbox")
    if any(r.get("segmentation") for r in entries):
        out.append("segm")
    return tuple(out)


def track_problems(entries: list[dict], ann_type: str, path: str | Path | None = None) -> list[InputError]:
    """What keeps the toolkit from scoring ``ann_type`` on a (checked) result list: it asserts the key in
    every entry (``check_coco_results_``)."""
    key = "bbox" if ann_type == "bbox" else "segmentation"
    out = []
    for i, r in enumerate(entries):
        if key not in r:
            out.append(InputError(f"ann_type '{ann_type}' needs a '{key}' key in every entry (the toolkit refuses "
                                  "the file)", file=path, field=f"[{i}].{key}"))
        elif ann_type == "segm" and not r[key]:
            out.append(InputError("Incorrect RLE format! (an empty segmentation in a file with masks; the toolkit "
                                  "refuses the file)", file=path, field=f"[{i}].{key}"))
    return out


def average_time_per_image(entries: list[dict]) -> float:
    """Mean of each (scene, image)'s first time over the whole file; -1.0 when an entry has no time or a
    negative one (what the toolkit means; see :func:`toolkit_time` for what it computes)."""
    return toolkit_time(entries, {})


def toolkit_time(entries: list[dict], id_shift: dict[int, int]) -> float:
    """eval_bop22_coco.py's ``average_time_per_image`` (``inout.check_consistent_timings``).

    Args:
        entries: the whole result file. id_shift: entry index -> the image id shift the merge applied to
            it in place (:func:`merge_scenes`); the keys are ``(scene_id, image_id + shift)``.

    Walks the entries in order: an entry without a time or with a negative one marks the times as not
    available; the first key whose time differs from its first by more than 1 ms stops the walk; the
    result is the mean of the first time of each key seen, -1.0 when not available or none.
    """
    times: dict[tuple[int, int], float] = {}
    available = True
    for i, r in enumerate(entries):
        key = (r["scene_id"], r["image_id"] + id_shift.get(i, 0))
        t = r.get("time")
        if t is None or t < 0:
            available = False
            continue
        if key in times:
            if abs(times[key] - t) > TIME_TOLERANCE_S:
                break
        else:
            times[key] = float(t)
    return float(np.mean(list(times.values()))) if available and times else -1.0


def load_coco_results(path: str | Path) -> list[dict]:
    """Read and check a COCO result file; raises the first problem (InputError naming ``[i].key``)."""
    entries = read_coco_json(path)
    probs = entry_problems(entries, path)
    if probs:
        e = probs[0]
        more = len(probs) - 1
        if more:
            e = InputError(e.message + f" [and {more} more problem{'s' if more > 1 else ''}; "
                           "`nerfpose check-results` lists them all]", file=e.file, field=e.field)
        raise e
    return entries


# ------------------------------------------------------------------------------------------------ GT


@dataclass
class CocoGt:
    """The GT side of a BOP22 evaluation: per target scene, its COCO dict (target images only).

    Attributes:
        scenes: scene_id -> COCO GT dict (``images``, ``annotations``, ``categories``), target images only,
            in the targets' scene order. target_images: scene_id -> target image ids (targets' order).
        image_sizes: (scene_id, im_id) -> (H, W). sources: scene_id -> the file read or "computed".
    """

    scenes: dict[int, dict]
    target_images: dict[int, list[int]]
    image_sizes: dict[tuple[int, int], tuple[int, int]]
    sources: dict[int, str] = field(default_factory=dict)


def scene_gt_coco(scene_gt: dict, scene_gt_info: dict, mask_path, mask_visib_path, im_ids, obj_ids,
                  im_size: tuple[int, int], bbox_type: str = "amodal") -> dict:
    """A scene's COCO GT as calc_gt_coco.py writes it.

    Args:
        scene_gt: im_id -> [GtInstance]; scene_gt_info: im_id -> [GtInfo] (visib_fract).
        mask_path, mask_visib_path: callables (im_id, gt_id) -> Path of the full / visible mask PNG.
        im_ids: the images to include (those of ``scene_gt`` that are targets, in scene_gt order).
        obj_ids: the dataset's objects (the categories). im_size: (W, H) px.
        bbox_type: ``amodal`` (box of the full mask) or ``modal`` (of the visible mask).

    Annotations are numbered from 1 in image then gt_id order; an instance with an empty visible mask
    (or, amodal, an empty full mask) has none and takes no number; ``ignore`` is visib_fract < 0.1.
    """
    from nerfpose.datasets.bop_io import load_mask

    if bbox_type not in ("amodal", "modal"):
        raise InputError(f"bbox type '{bbox_type}' is not amodal or modal", field="bbox_type")
    out = {"info": {"description": "nerfpose (calc_gt_coco.py)"}, "licenses": [],
           "categories": [{"id": int(o), "name": str(o), "supercategory": ""} for o in obj_ids],
           "images": [], "annotations": []}
    ann_id = 1
    for im in im_ids:
        out["images"].append({"id": int(im), "file_name": "", "width": int(im_size[0]), "height": int(im_size[1])})
        for gid, (g, gi) in enumerate(zip(scene_gt[im], scene_gt_info[im])):
            mv = load_mask(mask_visib_path(im, gid))
            if mv.sum() < 1:
                continue
            if bbox_type == "amodal":
                mf = load_mask(mask_path(im, gid))
                if mf.sum() < 1:
                    continue
                box = bbox_from_binary_mask(mf)
            else:
                box = bbox_from_binary_mask(mv)
            out["annotations"].append({
                "id": ann_id, "image_id": int(im), "category_id": int(g.obj_id), "iscrowd": 0,
                "area": int(mv.sum()), "bbox": box, "segmentation": binary_mask_to_rle(mv),
                "width": int(mv.shape[1]), "height": int(mv.shape[0]),
                "ignore": bool(gi.visib_fract < IGNORE_VISIB_FRACT)})
            ann_id += 1
    return out


def load_coco_gt(datasets_root: str | Path, dataset: str, split: str = "test", split_type: str | None = None,
                 targets: str | Path | None = None, bbox_type: str = "amodal", stream: str | None = None) -> CocoGt:
    """The COCO GT of every target scene: ``scene_gt_coco[_STREAM][_modal].json`` where present, else
    computed from the masks (:func:`scene_gt_coco`). Images are filtered to the targets, as the toolkit."""
    from nerfpose.bop_eval.data import dataset_split
    from nerfpose.datasets.bop_io import load_scene_gt, load_scene_gt_info
    from nerfpose.datasets.streams import scene_stream, stream_file, stream_image_size

    root, info, split_dir, targets_path, tlist = dataset_split(datasets_root, dataset, split, split_type, targets)
    target_images: dict[int, dict[int, None]] = {}
    for t in tlist:
        target_images.setdefault(t.scene_id, {})[t.im_id] = None
    obj_ids = list(info.obj_ids)
    if not obj_ids:
        from nerfpose.datasets.bop_io import load_models_info

        obj_ids = sorted(load_models_info(root / info.models_eval_dir / "models_info.json"))
    scenes: dict[int, dict] = {}
    sizes: dict[tuple[int, int], tuple[int, int]] = {}
    sources: dict[int, str] = {}
    for scene_id, ims in target_images.items():
        sdir = split_dir / f"{scene_id:06d}"
        if not sdir.is_dir():
            raise InputError(f"scene {scene_id} of the targets file has no folder", file=sdir, field="scene_id",
                             hint=f"targets: {targets_path}")
        st = scene_stream(dataset, sdir, scene_id, stream)
        gt_path = stream_file(sdir, "scene_gt_coco", st)
        if bbox_type == "modal":
            gt_path = gt_path.with_name(gt_path.name.replace("scene_gt_coco", "scene_gt_coco_modal"))
        if gt_path.is_file():
            d = _checked_gt(read_coco_json(gt_path), gt_path)
            sources[scene_id] = str(gt_path)
        else:
            suffix = f"_{st}" if st else ""
            if not (sdir / f"mask_visib{suffix}").is_dir():
                raise InputError(f"no {gt_path.name} and no mask_visib{suffix}/ to compute it from", file=gt_path,
                                 hint="the BOP22 tracks need the COCO GT (bop_toolkit scripts/calc_gt_coco.py) "
                                      "or the instance masks")
            gt = load_scene_gt(stream_file(sdir, "scene_gt", st))
            gti = load_scene_gt_info(stream_file(sdir, "scene_gt_info", st))
            for im in ims:
                for name, dd in (("scene_gt", gt), ("scene_gt_info", gti)):
                    if im not in dd:
                        raise InputError(f"target image {im} (scene {scene_id}) is missing",
                                         file=stream_file(sdir, name, st), field=str(im))
            im_size = stream_image_size(root, info.width, info.height, st)
            if im_size is None:
                raise InputError("image size unknown: the dataset is not in the registry and has no camera.json"
                                 + (f" nor camera_{st}.json" if st else ""), file=root / info.camera_file)
            im_ids = [im for im in gt if im in ims]
            d = scene_gt_coco(
                gt, gti, lambda im, g, s=suffix, sd=sdir: sd / f"mask{s}" / f"{im:06d}_{g:06d}.png",
                lambda im, g, s=suffix, sd=sdir: sd / f"mask_visib{s}" / f"{im:06d}_{g:06d}.png",
                im_ids, obj_ids, im_size, bbox_type)
            sources[scene_id] = "computed from masks"
        d["images"] = [img for img in d["images"] if img["id"] in ims]
        d["annotations"] = [a for a in d["annotations"] if a["image_id"] in ims]
        for img in d["images"]:
            sizes[(scene_id, int(img["id"]))] = (int(img["height"]), int(img["width"]))
        for a in d["annotations"]:
            # A GT mask's own size wins over the nominal one (per-stream image sizes, e.g. HOT3D).
            seg = a["segmentation"]
            if isinstance(seg, dict) and isinstance(seg.get("size"), list) and len(seg["size"]) == 2:
                sizes[(scene_id, int(a["image_id"]))] = (int(seg["size"][0]), int(seg["size"][1]))
        scenes[scene_id] = d
    return CocoGt(scenes=scenes, target_images={s: list(v) for s, v in target_images.items()},
                  image_sizes=sizes, sources=sources)


def _checked_gt(d: Any, path: Path) -> dict:
    if not isinstance(d, dict):
        raise InputError("a COCO GT file is a JSON object", file=path)
    for k in ("images", "annotations", "categories"):
        if not isinstance(d.get(k), list):
            raise InputError(f"'{k}' (a list) missing", file=path, field=k)
    for i, img in enumerate(d["images"]):
        for k in ("id", "width", "height"):
            if not isinstance(img, dict) or not _is_int(img.get(k)):
                raise InputError(f"image needs an int '{k}'", file=path, field=f"images[{i}].{k}")
    for i, a in enumerate(d["annotations"]):
        for k in ("id", "image_id", "category_id"):
            if not isinstance(a, dict) or not _is_int(a.get(k)):
                raise InputError(f"annotation needs an int '{k}'", file=path, field=f"annotations[{i}].{k}")
        for k in ("area", "bbox", "segmentation"):
            if k not in a:
                raise InputError(f"annotation needs '{k}'", file=path, field=f"annotations[{i}].{k}")
    for i, c in enumerate(d["categories"]):
        if not isinstance(c, dict) or not _is_int(c.get("id")):
            raise InputError("category needs an int 'id'", file=path, field=f"categories[{i}].id")
    return d


# ------------------------------------------------------------------------------------------ evaluate


def merge_scenes(gt: CocoGt, entries: list[dict], ann_type: str) -> tuple[dict, list[dict], dict[int, int]]:
    """One COCO GT dict and result list over all target scenes, as eval_bop22_coco.py merges them
    (``pycoco_utils.merge_coco_annotations`` / ``merge_coco_results``), and entry index -> the image id
    shift applied to it (for :func:`toolkit_time`). Inputs are not modified."""
    key = "bbox" if ann_type == "bbox" else "segmentation"
    by_scene: dict[int, list[int]] = {}
    for j, r in enumerate(entries):
        if r.get(key):
            by_scene.setdefault(r["scene_id"], []).append(j)
    cats: list[dict] = []
    images: list[dict] = []
    anns: list[dict] = []
    results: list[dict] = []
    shift: dict[int, int] = {}
    for i, (scene_id, d) in enumerate(gt.scenes.items()):
        ims = set(gt.target_images[scene_id])
        s_idx = [j for j in by_scene.get(scene_id, []) if entries[j]["image_id"] in ims]
        s_res = [dict(entries[j]) for j in s_idx]
        s_imgs = [dict(img) for img in d["images"]]
        s_anns = [dict(a) for a in d["annotations"]]
        if i == 0:
            img_off = ann_off = 0
        else:
            img_off = max(img["id"] for img in images) + 1
            ann_off = max(a["id"] for a in anns) + 1 if anns else 0
        for c in d["categories"]:
            if c not in cats:
                cats.append(c)
        for img in s_imgs:
            img["id"] += img_off
        for a in s_anns:
            a["id"] += ann_off
            a["image_id"] += img_off
        for j, r in zip(s_idx, s_res):
            r["image_id"] += img_off
            shift[j] = img_off
        images += s_imgs
        anns += s_anns
        results += s_res
    return {"images": images, "annotations": anns, "categories": cats}, results, shift


def fork_cocoeval():
    """PyPI pycocotools' COCOeval with MartinSmeyer/cocoapi's ``_prepare`` (cocoeval.py there): a GT's
    ``ignore`` stays as its file gives it (0 when absent) and ``iscrowd`` becomes a bool, where PyPI's
    sets ``ignore = iscrowd``. Everything else (matching, accumulate, summarize) is the same code."""
    try:
        from pycocotools.cocoeval import COCOeval
    except ImportError:
        raise NerfposeError("the BOP22 tracks need pycocotools: pip install 'nerfpose[coco]'") from None

    class ForkCOCOeval(COCOeval):
        def _prepare(self):
            super()._prepare()
            for gts in self._gts.values():
                for g in gts:
                    g["ignore"] = g["_bop_ignore"]
                    g["iscrowd"] = bool(g["_bop_iscrowd"])

    return ForkCOCOeval


def _coco(dataset: dict):
    from pycocotools.coco import COCO

    c = COCO()
    c.dataset = dataset
    with contextlib.redirect_stdout(io.StringIO()):
        c.createIndex()
    return c


def coco_scores(gt_dict: dict, results: list[dict], ann_type: str) -> dict[str, float]:
    """The toolkit's 12 COCO stats of merged GT and results (``merge_scenes``); -1 each when no result."""
    if not results:
        return {k: -1.0 for k in RES_TYPES}
    if ann_type == "segm" and results[0].get("bbox"):
        for i, r in enumerate(results):
            if not r.get("bbox"):
                raise InputError("segm track: this result has no box while the first has one; the toolkit's "
                                 "loadRes fails here (no 'bbox': KeyError; an empty one: IndexError, and it "
                                 "reports -1 for every score); give every mask a box, or none",
                                 field=f"result {i} (scene {r['scene_id']}, image {r['image_id']}).bbox")
    if ann_type == "segm" and not results[0].get("bbox"):
        for i, r in enumerate(results):
            if "bbox" in r and isinstance(r["segmentation"].get("counts"), list):
                raise InputError("segm track: the first result has no box, so the toolkit's loadRes takes the "
                                 "mask areas from the RLEs and fails on this uncompressed one (TypeError: Expected "
                                 "bytes); give compressed RLE strings or boxes", field=f"result {i} (scene "
                                 f"{r['scene_id']}, image {r['image_id']}).segmentation")
    from pycocotools import mask as mask_utils

    gt_dict = {k: ([dict(a) for a in v] if k == "annotations" else v) for k, v in gt_dict.items()}
    for a in gt_dict["annotations"]:
        a["_bop_ignore"] = a["ignore"] if "ignore" in a else 0
        a["_bop_iscrowd"] = "iscrowd" in a and a["iscrowd"]
        a.setdefault("iscrowd", 0)
    coco_gt = _coco(gt_dict)
    dts = []
    first_box = bool(results[0].get("bbox"))
    for i, r in enumerate(results):
        d = {"image_id": r["image_id"], "category_id": r["category_id"], "score": r["score"], "id": i + 1,
             "iscrowd": 0}
        seg = r.get("segmentation")
        if seg:
            h, w = (int(v) for v in seg["size"])
            rle = {"counts": rle_to_string(rle_counts(seg)).encode("ascii"), "size": [h, w]}
            d["segmentation"] = rle
        if first_box:
            bb = r["bbox"]
            d["bbox"] = list(bb)
            d["area"] = bb[2] * bb[3]
        else:
            d["area"] = float(mask_utils.area(d["segmentation"]))
            d["bbox"] = list(mask_utils.toBbox(d["segmentation"]))
        dts.append(d)
    coco_dt = _coco({"images": list(gt_dict["images"]), "categories": gt_dict["categories"], "annotations": dts})
    ev = fork_cocoeval()(coco_gt, coco_dt, ann_type)
    ev.params.imgIds = sorted(coco_gt.getImgIds())
    with contextlib.redirect_stdout(io.StringIO()):
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return {k: float(v) for k, v in zip(RES_TYPES, ev.stats)}


def evaluate_bop22(entries: list[dict], gt: CocoGt, ann_types=ANN_TYPES) -> dict[str, dict[str, float]]:
    """Scores per track: ann_type -> {the toolkit's 12 keys, ``average_time_per_image``}.

    ``entries``: a checked result list (:func:`load_coco_results`). The time is -1 where the scores are
    (no result of the track in the targets), as the toolkit's error branch.
    """
    out = {}
    for at in ann_types:
        gt_dict, res, shift = merge_scenes(gt, entries, at)
        s = coco_scores(gt_dict, res, at)
        s[TIME_KEY] = toolkit_time(entries, shift) if res else -1.0
        out[at] = s
    return out
