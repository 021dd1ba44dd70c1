"""An independent BOP22 COCO evaluator for the tests: plain Python + numpy, no pycocotools, no nerfpose.

Written line by line after the code the official evaluation runs, so that the production module
(:mod:`nerfpose.bop_eval.coco`, which drives PyPI's pycocotools) is checked against a second reading:

* thodan/bop_toolkit ``scripts/calc_gt_coco.py`` (GT from masks) and ``scripts/eval_bop22_coco.py``
  (target filtering, scene merge, the in-place image-id shift that ``check_consistent_timings`` then sees);
* MartinSmeyer/cocoapi ``PythonAPI/pycocotools/cocoeval.py`` (``_prepare`` keeping ``ignore``,
  ``computeIoU``, ``evaluateImg``, ``accumulate``, ``summarize``) and ``coco.py`` ``loadRes``;
* cocoapi ``common/maskApi.c`` (``rleFrString``, ``bbIou``; RLE IoU is counted here on decoded masks).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

RES_TYPES = ["AP", "AP50", "AP75", "AP_small", "AP_medium", "AP_large",
             "AR1", "AR10", "AR100", "AR_small", "AR_medium", "AR_large"]


def _decode_string(s):
    cnts = []
    p = 0
    while p < len(s):
        x = 0
        k = 0
        more = 1
        while more:
            c = ord(s[p]) - 48
            x |= (c & 0x1F) << 5 * k
            more = c & 0x20
            p += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << 5 * k
        if len(cnts) > 2:
            x += cnts[len(cnts) - 2]
        cnts.append(x)
    return cnts


def decode(seg):
    h, w = seg["size"]
    counts = seg["counts"]
    if isinstance(counts, str):
        counts = _decode_string(counts)
    flat = np.zeros(h * w, bool)
    pos = 0
    for i, c in enumerate(counts):
        if i % 2 == 1:
            flat[pos:pos + c] = True
        pos += c
    return flat.reshape(w, h).T


def _mask(p):
    return np.asarray(Image.open(p)) > 0


def _bbox(m):
    rows = np.any(m, axis=1)
    cols = np.any(m, axis=0)
    rmin, rmax = np.where(rows)[0][[0, -1]]
    cmin, cmax = np.where(cols)[0][[0, -1]]
    return [int(cmin), int(rmin), int(cmax - cmin + 1), int(rmax - rmin + 1)]


def gt_coco(dataset_dir, scene_id, target_ims, obj_ids, im_size, bbox_type):
    """calc_gt_coco.py for one scene (target images only)."""
    sdir = Path(dataset_dir) / "test" / f"{scene_id:06d}"
    scene_gt = {int(k): v for k, v in json.loads((sdir / "scene_gt.json").read_text()).items()}
    scene_gt_info = {int(k): v for k, v in json.loads((sdir / "scene_gt_info.json").read_text()).items()}
    out = {"categories": [{"id": o} for o in obj_ids], "images": [], "annotations": []}
    seg_id = 1
    for im_id, inst_list in scene_gt.items():
        if im_id not in target_ims:
            continue
        out["images"].append({"id": im_id, "width": im_size[0], "height": im_size[1]})
        for idx, inst in enumerate(inst_list):
            ignore = scene_gt_info[im_id][idx]["visib_fract"] < 0.1
            vis = _mask(sdir / "mask_visib" / f"{im_id:06d}_{idx:06d}.png")
            if vis.sum() < 1:
                continue
            if bbox_type == "amodal":
                full = _mask(sdir / "mask" / f"{im_id:06d}_{idx:06d}.png")
                if full.sum() < 1:
                    continue
                box = _bbox(full)
            else:
                box = _bbox(vis)
            out["annotations"].append({"id": seg_id, "image_id": im_id, "category_id": inst["obj_id"],
                                       "iscrowd": 0, "area": int(vis.sum()), "bbox": box, "mask": vis,
                                       "ignore": ignore})
            seg_id += 1
    return out


def _bb_iou(d, g):
    # maskApi.c bbIou, iscrowd 0.
    da = d[2] * d[3]
    ga = g[2] * g[3]
    w = min(d[2] + d[0], g[2] + g[0]) - max(d[0], g[0])
    if w <= 0:
        return 0.0
    h = min(d[3] + d[1], g[3] + g[1]) - max(d[1], g[1])
    if h <= 0:
        return 0.0
    i = w * h
    u = da + ga - i
    return i / u


def _mask_iou(d, g):
    i = np.logical_and(d, g).sum()
    u = np.logical_or(d, g).sum()
    return float(i) / float(u) if u > 0 else 0.0


def evaluate(dataset_dir, results, ann_type, bbox_type="amodal", obj_ids=(1, 5, 6, 8), im_size=(640, 480)):
    """The 13 keys eval_bop22_coco.py writes for ``results`` (a list of dicts, not modified)."""
    results = [dict(r) for r in results]
    targets = json.loads((Path(dataset_dir) / "test_targets_bop19.json").read_text())
    targets_org = {}
    for t in targets:
        targets_org.setdefault(t["scene_id"], {}).setdefault(t["im_id"], {})
    results_org = {}
    for r in results:
        if (ann_type == "bbox" and r["bbox"]) or (ann_type == "segm" and r["segmentation"]):
            results_org.setdefault(r["scene_id"], []).append(r)
    images, anns, dts = [], [], []
    for i, scene_id in enumerate(targets_org):
        ims = targets_org[scene_id].keys()
        sc = gt_coco(dataset_dir, scene_id, ims, obj_ids, im_size, bbox_type)
        s_res = [r for r in results_org.get(scene_id, []) if r["image_id"] in ims]
        if i == 0:
            img_off = 0
            ann_off = 0
        else:
            img_off = max(im["id"] for im in images) + 1
            ann_off = max(a["id"] for a in anns) + 1 if anns else 0
        for im in sc["images"]:
            im["id"] += img_off
        for a in sc["annotations"]:
            a["id"] += ann_off
            a["image_id"] += img_off
        for r in s_res:
            r["image_id"] += img_off  # in place, as merge_coco_results: check_consistent_timings sees it
        images += sc["images"]
        anns += sc["annotations"]
        dts += s_res
    # check_consistent_timings over the whole file, after the shift.
    times, available = {}, True
    for r in results:
        key = f"{r['scene_id']:06d}_{r['image_id']:06d}"
        if "time" not in r or r["time"] < 0:
            available = False
            continue
        if key in times:
            if abs(times[key] - r["time"]) > 0.001:
                break
        else:
            times[key] = r["time"]
    if not dts:
        out = {k: -1.0 for k in RES_TYPES}
        out["average_time_per_image"] = -1.0
        return out
    # loadRes: ids from 1, area from the first result's kind.
    first_box = "bbox" in dts[0] and not dts[0]["bbox"] == []
    for k, d in enumerate(dts):
        d["id"] = k + 1
        if ann_type == "segm":
            d["mask"] = decode(d["segmentation"])
        d["area"] = d["bbox"][2] * d["bbox"][3] if first_box else int(d["mask"].sum())
    stats = _cocoeval(images, anns, dts, ann_type, obj_ids)
    out = dict(zip(RES_TYPES, stats))
    out["average_time_per_image"] = float(np.mean(list(times.values()))) if available else -1.0
    return out


def _cocoeval(images, gts_all, dts_all, ann_type, cat_ids):
    iou_thrs = np.linspace(.5, 0.95, int(np.round((0.95 - .5) / .05)) + 1, endpoint=True)
    rec_thrs = np.linspace(.0, 1.00, int(np.round((1.00 - .0) / .01)) + 1, endpoint=True)
    max_dets = [1, 10, 100]
    area_rng = [[0 ** 2, 1e5 ** 2], [0 ** 2, 32 ** 2], [32 ** 2, 96 ** 2], [96 ** 2, 1e5 ** 2]]
    img_ids = sorted(im["id"] for im in images)
    cat_ids = sorted(cat_ids)
    gts, dts = {}, {}
    for g in gts_all:
        g["ignore"] = g["ignore"] if "ignore" in g else 0  # the fork keeps it
        gts.setdefault((g["image_id"], g["category_id"]), []).append(g)
    for d in dts_all:
        if d["category_id"] in cat_ids and d["image_id"] in img_ids:
            dts.setdefault((d["image_id"], d["category_id"]), []).append(d)

    def compute_iou(img, cat):
        gt = gts.get((img, cat), [])
        dt = dts.get((img, cat), [])
        if len(gt) == 0 and len(dt) == 0:
            return []
        inds = np.argsort([-d["score"] for d in dt], kind="mergesort")
        dt = [dt[i] for i in inds][:max_dets[-1]]
        if len(dt) == 0 or len(gt) == 0:
            return []
        f = _mask_iou if ann_type == "segm" else _bb_iou
        key = "mask" if ann_type == "segm" else "bbox"
        return np.array([[f(d[key], g[key]) for g in gt] for d in dt])

    ious = {(i, c): compute_iou(i, c) for i in img_ids for c in cat_ids}

    def evaluate_img(img, cat, a_rng, max_det):
        gt = gts.get((img, cat), [])
        dt = dts.get((img, cat), [])
        if len(gt) == 0 and len(dt) == 0:
            return None
        for g in gt:
            g["_ignore"] = 1 if (g["ignore"] or g["area"] < a_rng[0] or g["area"] > a_rng[1]) else 0
        gtind = np.argsort([g["_ignore"] for g in gt], kind="mergesort")
        gt = [gt[i] for i in gtind]
        dtind = np.argsort([-d["score"] for d in dt], kind="mergesort")
        dt = [dt[i] for i in dtind[0:max_det]]
        iou_m = ious[img, cat][:, gtind] if len(ious[img, cat]) > 0 else ious[img, cat]
        T, G, D = len(iou_thrs), len(gt), len(dt)
        gtm = np.zeros((T, G))
        dtm = np.zeros((T, D))
        gt_ig = np.array([g["_ignore"] for g in gt])
        dt_ig = np.zeros((T, D))
        if not len(iou_m) == 0:
            for tind, t in enumerate(iou_thrs):
                for dind, d in enumerate(dt):
                    iou = min([t, 1 - 1e-10])
                    m = -1
                    for gind in range(len(gt)):
                        if gtm[tind, gind] > 0:
                            continue
                        if m > -1 and gt_ig[m] == 0 and gt_ig[gind] == 1:
                            break
                        if iou_m[dind, gind] < iou:
                            continue
                        iou = iou_m[dind, gind]
                        m = gind
                    if m == -1:
                        continue
                    dt_ig[tind, dind] = gt_ig[m]
                    dtm[tind, dind] = gt[m]["id"]
                    gtm[tind, m] = d["id"]
        a = np.array([d["area"] < a_rng[0] or d["area"] > a_rng[1] for d in dt]).reshape((1, len(dt)))
        dt_ig = np.logical_or(dt_ig, np.logical_and(dtm == 0, np.repeat(a, T, 0)))
        return {"dtm": dtm, "dtIg": dt_ig, "gtIg": gt_ig, "scores": [d["score"] for d in dt]}

    E_all = {(k, a, i): evaluate_img(img, cat, ar, max_dets[-1])
             for k, cat in enumerate(cat_ids) for a, ar in enumerate(area_rng) for i, img in enumerate(img_ids)}
    T, R, K, A, M = len(iou_thrs), len(rec_thrs), len(cat_ids), len(area_rng), len(max_dets)
    precision = -np.ones((T, R, K, A, M))
    recall = -np.ones((T, K, A, M))
    for k in range(K):
        for a in range(A):
            for m, max_det in enumerate(max_dets):
                E = [E_all[k, a, i] for i in range(len(img_ids))]
                E = [e for e in E if e is not None]
                if len(E) == 0:
                    continue
                dt_scores = np.concatenate([e["scores"][0:max_det] for e in E])
                inds = np.argsort(-dt_scores, kind="mergesort")
                dtm = np.concatenate([e["dtm"][:, 0:max_det] for e in E], axis=1)[:, inds]
                dt_ig = np.concatenate([e["dtIg"][:, 0:max_det] for e in E], axis=1)[:, inds]
                gt_ig = np.concatenate([e["gtIg"] for e in E])
                npig = np.count_nonzero(gt_ig == 0)
                if npig == 0:
                    continue
                tps = np.logical_and(dtm, np.logical_not(dt_ig))
                fps = np.logical_and(np.logical_not(dtm), np.logical_not(dt_ig))
                tp_sum = np.cumsum(tps, axis=1).astype(np.float64)
                fp_sum = np.cumsum(fps, axis=1).astype(np.float64)
                for t, (tp, fp) in enumerate(zip(tp_sum, fp_sum)):
                    nd = len(tp)
                    rc = tp / npig
                    pr = tp / (fp + tp + np.spacing(1))
                    q = np.zeros((R,))
                    recall[t, k, a, m] = rc[-1] if nd else 0
                    pr = pr.tolist()
                    q = q.tolist()
                    for i in range(nd - 1, 0, -1):
                        if pr[i] > pr[i - 1]:
                            pr[i - 1] = pr[i]
                    ri_inds = np.searchsorted(rc, rec_thrs, side="left")
                    for ri, pi in enumerate(ri_inds):
                        if pi >= len(pr):
                            break
                        q[ri] = pr[pi]
                    precision[t, :, k, a, m] = np.array(q)

    def summ(ap, iou_thr=None, area=0, max_det=100):
        m = max_dets.index(max_det)
        if ap:
            s = precision
            if iou_thr is not None:
                s = s[np.where(iou_thr == iou_thrs)[0]]
            s = s[:, :, :, area, m]
        else:
            s = recall
            if iou_thr is not None:
                s = s[np.where(iou_thr == iou_thrs)[0]]
            s = s[:, :, area, m]
        return -1.0 if len(s[s > -1]) == 0 else float(np.mean(s[s > -1]))

    return [summ(1), summ(1, .5), summ(1, .75), summ(1, area=1), summ(1, area=2), summ(1, area=3),
            summ(0, max_det=1), summ(0, max_det=10), summ(0), summ(0, area=1), summ(0, area=2), summ(0, area=3)]
