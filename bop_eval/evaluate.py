"""The evaluation driver: results + dataset -> BOP19 recalls / AR and BOP24 mAP, in one process.

Every error is computed once per (estimate, GT) pair and reused by every threshold (and by both
tasks). See ``/BOP_EVAL_SPEC.md`` sections 3 (which estimates), 6 (valid GTs), 7 (matching), 8
(recall) and 9 (time); the BOP24 rules are in :mod:`nerfpose.bop_eval.scoring`.

Public API: :func:`evaluate` (and :data:`ERROR_SETTINGS` for what each error name means).
"""

from __future__ import annotations

import logging
import os
import time as _time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nerfpose.bop_eval.data import EvalData, load_eval_data
from nerfpose.bop_eval.errors.add import add as add_error
from nerfpose.bop_eval.errors.add import adi as adi_error
from nerfpose.bop_eval.errors.mspd import mspd as mspd_error
from nerfpose.bop_eval.errors.mssd import mssd as mssd_error
from nerfpose.bop_eval.errors.rete import rete as rete_error
from nerfpose.bop_eval.errors.vsd import BOP19_VSD_TAUS
from nerfpose.bop_eval.matching import bop19_gt_valid, greedy_match, gt_matches, unique_ints
from nerfpose.bop_eval.results_check import average_time_per_image, check_results, raise_first
from nerfpose.bop_eval.scoring import detection_ap, mean_ap, recall_scores
from nerfpose.datasets.bop_io import Results, load_depth
from nerfpose.errors import InputError

log = logging.getLogger(__name__)

#: BOP19 correctness thresholds (numpy arange values, float noise included).
BOP19_TH = tuple(float(x) for x in np.arange(0.05, 0.51, 0.05))
MSPD_TH = tuple(float(x) for x in np.arange(5, 51, 5))
#: BOP25 MSSD thresholds in mm (``eval_bop24_pose.py``'s "mssd_mm").
MSSD_MM_TH = tuple(float(x) for x in range(2, 21, 2))
#: (deg, cm) settings of the rotation/translation criterion.
RETE_TH = ((2.0, 2.0), (5.0, 5.0), (10.0, 10.0))

BOP19_ERRORS = ("vsd", "mssd", "mspd")
KNOWN_ERRORS = ("vsd", "mssd", "mspd", "add", "adi", "ad", "rete")
BOP24_ERRORS = ("mssd", "mspd")
#: Estimates per image kept by BOP24 (top by score); xyzibd: 200.
BOP24_MAX_PER_IMAGE = {"xyzibd": 200}
BOP24_DEFAULT_MAX_PER_IMAGE = 100


@dataclass(frozen=True)
class Setting:
    """Threshold settings of one error: labels and thresholds of the normalised error."""

    labels: tuple[str, ...]
    thresholds: tuple[float, ...]


def _settings(name: str) -> Setting:
    if name == "vsd":
        labels = tuple(f"tau={tau}_th={th}" for tau in BOP19_VSD_TAUS for th in BOP19_TH)
        return Setting(labels, BOP19_TH * len(BOP19_VSD_TAUS))
    if name in ("mssd", "add", "adi", "ad"):
        th = BOP19_TH if name == "mssd" else (0.1,)
        return Setting(tuple(f"th={x}" for x in th), th)
    if name == "mspd":
        return Setting(tuple(f"th={x:g}" for x in MSPD_TH), MSPD_TH)
    if name == "rete":
        return Setting(tuple(f"{d:g}deg_{c:g}cm" for d, c in RETE_TH), (1.0,) * len(RETE_TH))
    raise KeyError(name)


def parse_errors(errors: str | Sequence[str]) -> tuple[str, ...]:
    """``"vsd,mssd"`` or a sequence -> a tuple of known error names (InputError otherwise)."""
    names = [e.strip().lower() for e in (errors.split(",") if isinstance(errors, str) else errors)]
    names = [{"add-s": "adi", "adds": "adi", "re": "rete", "te": "rete", "ndeg_ncm": "rete"}.get(n, n)
             for n in names if n]
    bad = [n for n in names if n not in KNOWN_ERRORS]
    if bad or not names:
        raise InputError(f"unknown error type(s) {bad or names!r}; known: {', '.join(KNOWN_ERRORS)}", field="errors")
    return tuple(dict.fromkeys(names))


# --------------------------------------------------------------------------------------------------
# Which estimates, which pairs


def _row_images(res: Results, data: EvalData) -> np.ndarray:
    """(N,) target-image index of each result row, -1 when the image is not a target image."""
    keys = data.im_scene * (1 << 32) + data.im_id
    order = np.argsort(keys)
    rk = res.scene_id * (1 << 32) + res.im_id
    pos = np.searchsorted(keys[order], rk)
    pos = np.minimum(pos, len(keys) - 1) if len(keys) else pos
    out = np.full(len(res), -1, np.int64)
    if len(keys):
        hit = keys[order][pos] == rk
        out[hit] = order[pos[hit]]
    return out


def _select_bop19(res: Results, row_img: np.ndarray, data: EvalData) -> tuple[np.ndarray, int]:
    """Rows evaluated by BOP19 (top inst_count per target by score, stable) and the number of rows
    ignored for not being a target (image or object)."""
    is_target = np.array([(int(i), int(o)) in data.quota for i, o in zip(row_img, res.obj_id)], bool) \
        if len(res) else np.zeros(0, bool)
    is_target &= row_img >= 0
    rows = np.flatnonzero(is_target)
    if len(rows) == 0:
        return rows, int(len(res) - 0)
    # Sort by (image, obj, -score, file order) and keep the first inst_count of each group.
    o = rows[np.lexsort((rows, -res.score[rows], res.obj_id[rows], row_img[rows]))]
    gkey = row_img[o] * (1 << 32) + res.obj_id[o]
    starts = np.r_[0, np.flatnonzero(np.diff(gkey)) + 1]
    seg = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(o)]))
    rank_in_group = np.arange(len(o)) - starts[seg]
    k = np.array([data.quota[(int(row_img[o[s]]), int(res.obj_id[o[s]]))] for s in starts], np.int64)
    keep = o[rank_in_group < k[seg]]
    return np.sort(keep), int(len(res) - len(rows))


def _select_bop24(res: Results, row_img: np.ndarray, data: EvalData, max_per_image: int) -> np.ndarray:
    """Rows evaluated by BOP24: the best ``max_per_image`` rows of each image (by score, stable),
    of target images, whose object is present in the image's GT."""
    if len(res) == 0:
        return np.zeros(0, np.int64)
    keys = res.scene_id * (1 << 32) + res.im_id
    o = np.lexsort((np.arange(len(res)), -res.score, keys))
    starts = np.r_[0, np.flatnonzero(np.diff(keys[o])) + 1]
    seg = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(o)]))
    capped = np.zeros(len(res), bool)
    capped[o[(np.arange(len(o)) - starts[seg]) < max_per_image]] = True
    present = set(zip(data.gt_image.tolist(), data.gt_obj.tolist()))
    ok = capped & (row_img >= 0)
    ok &= np.array([(int(i), int(b)) in present for i, b in zip(row_img, res.obj_id)], bool)
    return np.flatnonzero(ok)


def _pairs(rows: np.ndarray, res: Results, row_img: np.ndarray, data: EvalData) -> tuple[np.ndarray, np.ndarray]:
    """All (row, GT) pairs with the same image and object; GTs in gt_id order within a row."""
    gkey = data.gt_image * (1 << 32) + data.gt_obj
    gorder = np.argsort(gkey, kind="stable")
    gs = gkey[gorder]
    rkey = row_img[rows] * (1 << 32) + res.obj_id[rows]
    lo = np.searchsorted(gs, rkey, side="left")
    hi = np.searchsorted(gs, rkey, side="right")
    n = hi - lo
    pair_row = np.repeat(rows, n)
    offs = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
    pair_gt = gorder[np.repeat(lo, n) + offs]
    return pair_row.astype(np.int64), pair_gt.astype(np.int64)


# --------------------------------------------------------------------------------------------------
# Errors per pair


def compute_errors(name: str, pair_row: np.ndarray, pair_gt: np.ndarray, res: Results, data: EvalData,
                   timing: dict | None = None, progress: Callable[[int], None] | None = None,
                   threads: int = 1) -> np.ndarray:
    """Raw errors of pairs: vsd (P, 10) unitless; mssd, add, adi, ad (P,) mm; mspd (P,) px; rete (P, 2).

    ``threads``: ray-casting threads of VSD (1: no thread pool is started, so the process can fork).
    """
    P = len(pair_row)
    if name == "vsd":
        return _vsd_errors(pair_row, pair_gt, res, data, timing, progress, threads)
    out = np.empty((P, 2)) if name == "rete" else np.empty(P)
    if P == 0:
        return out
    if name == "rete":
        out[:] = rete_error(res.R[pair_row], res.t[pair_row], data.gt_R[pair_gt], data.gt_t[pair_gt])
        return out
    objs = res.obj_id[pair_row]
    for o in unique_ints(objs):
        sel = np.flatnonzero(objs == o)
        m = data.model(int(o))
        args = (res.R[pair_row[sel]], res.t[pair_row[sel]], data.gt_R[pair_gt[sel]], data.gt_t[pair_gt[sel]])
        if name == "mssd":
            # Every vertex, as the toolkit (no convex hull: the pruning over symmetries makes the
            # hull's saving smaller than scipy's import and Qhull; the max is the same value).
            out[sel] = mssd_error(*args, m.pts, m.sym_R, m.sym_t, diameter=m.diameter)
        elif name == "mspd":
            K = data.im_K[data.gt_image[pair_gt[sel]]]
            out[sel] = mspd_error(*args, K, m.pts, m.sym_R, m.sym_t)
        elif name == "add" or (name == "ad" and int(o) not in data.info.symmetric_obj_ids):
            out[sel] = add_error(*args, m.pts, diameter=m.diameter)
        elif name in ("adi", "ad"):
            out[sel] = adi_error(*args, m.pts, diameter=m.diameter)
        else:
            raise KeyError(name)
        if progress:
            progress(len(sel))
    return out


def check_depth_available(data: EvalData) -> None:
    """VSD needs the test depth of every target image (the toolkit loads them all)."""
    missing = [data.depth_path(k) for k in range(len(data.im_id)) if not data.depth_path(k).is_file()]
    if missing:
        raise InputError(f"VSD needs the test depth images: {len(missing)} of {len(data.im_id)} target images "
                         "have none", file=missing[0], field="depth",
                         hint="leave VSD out with --errors mssd,mspd")


def _vsd_errors(pair_row, pair_gt, res: Results, data: EvalData, timing: dict | None, progress,
                threads: int = 1) -> np.ndarray:
    from nerfpose.bop_eval.vsd_render import VsdRenderer

    check_depth_available(data)
    out = np.ones((len(pair_row), len(BOP19_VSD_TAUS)))
    if len(pair_row) == 0:
        return out
    models = {int(o): data.model(int(o)) for o in unique_ints(res.obj_id[pair_row])}
    ren = VsdRenderer(models, data.width, data.height, data.info.vsd_delta, BOP19_VSD_TAUS, n_threads=threads)
    img = data.gt_image[pair_gt]
    durations = []
    for k in unique_ints(img):
        sel = np.flatnonzero(img == k)
        K = data.im_K[k]
        path = data.depth_path(int(k))
        depth = load_depth(path, float(data.im_depth_scale[k]))
        if depth.shape != (data.height, data.width):
            raise InputError(f"depth image is {depth.shape[1]}x{depth.shape[0]}, the dataset's image size is "
                             f"{data.width}x{data.height}", file=path, field="depth")
        for p in sel:
            r, g = pair_row[p], pair_gt[p]
            t0 = _time.perf_counter()
            out[p] = ren.vsd(int(res.obj_id[r]), K, res.R[r], res.t[r], data.gt_R[g], data.gt_t[g], depth,
                             gt_key=int(g))
            durations.append(_time.perf_counter() - t0)
        if progress:
            progress(len(sel))
    if timing is not None:
        timing["vsd_s_per_pair"] = durations
        timing["vsd_renders"] = ren.render_count
    return out


def _normalised(name: str, raw: np.ndarray, pair_row: np.ndarray, res: Results, data: EvalData) -> np.ndarray:
    """(P, T) errors in the units of the thresholds of :func:`_settings`."""
    st = _settings(name)
    T = len(st.thresholds)
    if name == "vsd":
        return np.repeat(raw, len(BOP19_TH), axis=1)  # tau-major, threshold-minor
    if name == "rete":
        deg = np.array([d for d, _ in RETE_TH])
        mm = np.array([10.0 * c for _, c in RETE_TH])
        return np.maximum(raw[:, :1] / deg[None], raw[:, 1:2] / mm[None])
    if name == "mspd":
        return np.repeat((raw * (640.0 / data.width))[:, None], T, axis=1)
    diam = np.array([data.models_info[int(o)].diameter for o in res.obj_id[pair_row]]) if len(pair_row) else np.zeros(0)
    return np.repeat((raw / diam)[:, None], T, axis=1)


# --------------------------------------------------------------------------------------------------
# Main entry


def evaluate(
    results: Results,
    datasets_root: str | Path,
    dataset: str,
    split: str = "test",
    errors: str | Sequence[str] = BOP19_ERRORS,
    targets: str | Path | None = None,
    *,
    tasks: Sequence[str] = ("bop19",),
    split_type: str | None = None,
    workers: int | None = 1,
    data: EvalData | None = None,
    progress: Callable[[int], None] | None = None,
    errors_fn: Callable[..., dict[str, np.ndarray]] | None = None,
) -> dict:
    """Evaluate pose estimates as the BOP toolkit's ``eval_bop19_pose.py`` / ``eval_bop24_pose.py``.

    Args:
        results: parsed result CSV (:func:`nerfpose.datasets.bop_io.load_results_csv`).
        datasets_root: folder holding the dataset folder ``dataset/``.
        dataset: dataset name (``lmo``...; unknown names use BOP defaults from the files).
        split: split name (``test``). split_type: e.g. ``primesense``.
        errors: error names, a subset of :data:`KNOWN_ERRORS` (``vsd, mssd, mspd`` for BOP19 AR;
            ``add`` (ADD, 0.1 d), ``adi`` (ADD-S), ``ad``, ``rete`` (n deg n cm) extra).
        targets: targets file (default ``test_targets_bop19.json`` of the dataset).
        tasks: ``bop19`` (localisation recalls) and/or ``bop24`` (detection mAP over mssd/mspd).
        workers: processes for the error computation (split by image); 1 = in this process; None =
            :func:`auto_workers` (one per available core when the run is large enough).
        data: already loaded dataset side (:func:`load_eval_data`), to evaluate many files fast.
        progress: called with the number of (pair, error) computations done (for progress bars).
        errors_fn: computes the raw errors instead of this process / ``workers``, with the arguments
            of :func:`image_chunk_errors` (e.g. :class:`nerfpose.bop_eval.ray_eval.RayErrors`: chunks
            of images as Ray tasks); it must return what :func:`image_chunk_errors` would.

    Returns:
        A JSON-ready dict: ``bop19`` (the official ``scores_bop19.json`` keys, per error ``recalls``
        per threshold and per object), ``bop24`` (``bop24_mAP*`` and AP per object), ``per_object``
        rows, ``counts`` and ``warnings``.

    Raises:
        InputError: bad results (first problem of :func:`check_results`), missing dataset files,
            missing depth for VSD.
    """
    t_start = _time.perf_counter()
    names = parse_errors(errors)
    tasks = tuple(dict.fromkeys(t.lower() for t in tasks))
    for t in tasks:
        if t not in ("bop19", "bop24"):
            raise InputError(f"unknown task '{t}' (bop19, bop24)", field="task")
    rep = check_results(results)
    raise_first(rep)
    if data is None:
        data = load_eval_data(datasets_root, dataset, split, split_type, targets)
    for w in rep.warnings[:10]:
        log.warning(w)
    if len(rep.warnings) > 10:
        log.warning("... and %d more warnings (`nerfpose check-results` lists them all)", len(rep.warnings) - 10)
    if "vsd" in names and "bop19" in tasks:
        check_depth_available(data)

    row_img = _row_images(results, data)
    sel19, n_ignored = (_select_bop19(results, row_img, data) if "bop19" in tasks else (np.zeros(0, np.int64), 0))
    if n_ignored:
        log.warning("%d of %d estimates are not for a target (scene, image, object) and are ignored, as the BOP "
                    "toolkit does", n_ignored, len(results))
    max_pi = BOP24_MAX_PER_IMAGE.get(data.info.name, BOP24_DEFAULT_MAX_PER_IMAGE)
    sel24 = _select_bop24(results, row_img, data, max_pi) if "bop24" in tasks else np.zeros(0, np.int64)
    names24 = tuple(n for n in BOP24_ERRORS if n in names) if "bop24" in tasks else ()
    if "bop24" in tasks and not names24:
        raise InputError("BOP24 needs mssd and/or mspd in --errors", field="errors")

    rows_all = unique_ints(np.concatenate([sel19, sel24]))
    pair_row, pair_gt = _pairs(rows_all, results, row_img, data)
    in19 = np.isin(pair_row, sel19)
    in24 = np.isin(pair_row, sel24)
    needed = {n: (in19 if n not in names24 else (in19 | in24)) for n in names}
    if "bop19" not in tasks:
        needed = {n: in24 for n in names24}

    timing: dict = {}
    t0 = _time.perf_counter()
    raw = (errors_fn(needed, pair_row, pair_gt, results, data, timing, progress) if errors_fn is not None
           else _all_errors(needed, pair_row, pair_gt, results, data, workers, timing, progress))
    timing["errors_wall_s"] = _time.perf_counter() - t0

    out: dict = {"dataset": data.info.name, "split": split, "split_type": split_type,
                 "targets_file": str(data.targets_path), "errors": list(names), "tasks": list(tasks),
                 "counts": {"estimates": len(results), "ignored_not_target": n_ignored,
                            "evaluated_bop19": int(len(sel19)), "evaluated_bop24": int(len(sel24)),
                            "pairs": int(len(pair_row)), "nonfinite_poses": int(len(rep.nonfinite_rows)),
                            "target_images": int(len(data.im_id)), "gt_instances": int(len(data.gt_obj))},
                 "warnings": list(rep.warnings)}
    avg_time = average_time_per_image(results)
    obj_ids = data.obj_ids()
    per_obj: dict[int, dict] = {o: {"obj_id": o} for o in obj_ids}

    if "bop19" in tasks:
        valid = bop19_gt_valid(data.gt_image, data.gt_obj, data.gt_visib, data.quota)
        scene_ids = data.scene_ids(split, split_type)
        gt_scene = data.im_scene[data.gt_image]
        b19: dict = {}
        per_error: dict = {}
        for n in names:
            m = in19
            res_scores = _score_localisation(n, raw[n][m], pair_row[m], pair_gt[m], results, row_img, data, valid,
                                             gt_scene, obj_ids, scene_ids)
            per_error[n] = res_scores
            for o in obj_ids:
                per_obj[o][f"recall_{n}"] = res_scores["obj_average_recalls"][o]
                per_obj[o]["targets"] = res_scores["obj_targets"][o]
        for n in BOP19_ERRORS:
            if n in per_error:
                b19[f"bop19_average_recall_{n}"] = per_error[n]["average_recall"]
        if all(n in per_error for n in BOP19_ERRORS):
            b19["bop19_average_recall"] = float(np.mean([per_error[n]["average_recall"] for n in BOP19_ERRORS]))
            for o in obj_ids:
                per_obj[o]["recall_bop19"] = float(np.mean([per_obj[o][f"recall_{n}"] for n in BOP19_ERRORS]))
        b19["bop19_average_time_per_image"] = avg_time
        ordered = {k: b19[k] for k in ("bop19_average_recall", "bop19_average_recall_mspd", "bop19_average_recall_mssd",
                                        "bop19_average_recall_vsd", "bop19_average_time_per_image") if k in b19}
        ordered["errors"] = per_error
        out["bop19"] = ordered

    if "bop24" in tasks:
        b24: dict = {}
        det: dict = {}
        m = in24
        for n in names24:
            variants = [(n, None)] + ([("mssd_mm", MSSD_MM_TH)] if n == "mssd" else [])
            for label, th_mm in variants:
                d = _score_detection(n, raw[n][m], pair_row[m], pair_gt[m], results, row_img, data, obj_ids,
                                     thresholds_mm=th_mm)
                det[label] = d
                b24[f"bop24_mAP_{label}"] = d["mAP"]
                for o in obj_ids:
                    per_obj[o][f"ap_{label}"] = d["obj_ap"][o]
        if "mssd" in det and "mspd" in det:
            b24["bop24_mAP"] = float(np.mean([det["mssd"]["mAP"], det["mspd"]["mAP"]]))
        if "mssd" in det:
            b24["bop25_mAP"] = det["mssd"]["mAP"]
            b24["bop25_mAP_mm"] = det["mssd_mm"]["mAP"]
        b24["bop24_average_time_per_image"] = avg_time
        b24["errors"] = det
        out["bop24"] = b24

    out["per_object"] = list(per_obj.values())
    vs = timing.pop("vsd_s_per_pair", None)
    if vs:
        timing["vsd_ms_per_pair_median"] = float(np.median(vs) * 1000.0)
        timing["vsd_pairs_rendered"] = len(vs)
    timing["total_s"] = _time.perf_counter() - t_start
    out["timing"] = timing
    return out


def _score_localisation(name, raw, pair_row, pair_gt, res, row_img, data: EvalData, valid, gt_scene, obj_ids,
                        scene_ids) -> dict:
    st = _settings(name)
    err = _normalised(name, raw, pair_row, res, data)
    est_rows, pair_est = np.unique(pair_row, return_inverse=True)
    # Rank within (image, object) groups: score descending, file order on ties.
    gkey = row_img[est_rows] * (1 << 32) + res.obj_id[est_rows]
    _, group = np.unique(gkey, return_inverse=True)
    rank = np.empty(len(est_rows), np.int64)
    rank[np.lexsort((est_rows, -res.score[est_rows], group))] = np.arange(len(est_rows))
    th = np.asarray(st.thresholds)
    em = greedy_match(pair_est, pair_gt, err, th, rank, group, valid, len(est_rows), len(valid))
    matched = gt_matches(em, len(valid)) >= 0
    sc = recall_scores(matched, valid, data.gt_obj, gt_scene, obj_ids, scene_ids)
    recalls = [s["recall"] for s in sc]
    obj_ar = {int(o): float(np.mean([s["obj_recalls"][int(o)] for s in sc])) for o in obj_ids}
    return {
        "average_recall": float(np.mean(recalls)),
        "thresholds": list(st.labels),
        "recalls": recalls,
        "tp_count": [s["tp_count"] for s in sc],
        "targets_count": sc[0]["targets_count"] if sc else 0,
        "gt_count": sc[0]["gt_count"] if sc else 0,
        "mean_obj_recall": [s["mean_obj_recall"] for s in sc],
        "mean_scene_recall": [s["mean_scene_recall"] for s in sc],
        "obj_recalls": {lab: s["obj_recalls"] for lab, s in zip(st.labels, sc)},
        "scene_recalls": {lab: s["scene_recalls"] for lab, s in zip(st.labels, sc)},
        "obj_average_recalls": obj_ar,
        "obj_targets": {int(o): int(np.sum(valid & (data.gt_obj == o))) for o in obj_ids},
    }


def _score_detection(name, raw, pair_row, pair_gt, res, row_img, data: EvalData, obj_ids, thresholds_mm=None) -> dict:
    if thresholds_mm is not None:  # raw mm thresholds (BOP25 "mssd_mm")
        th = np.asarray(thresholds_mm)
        err = np.repeat(raw[:, None], len(th), axis=1)
        labels = [f"th={x:g}mm" for x in th]
    else:
        st = _settings(name)
        th = np.asarray(st.thresholds)
        err = _normalised(name, raw, pair_row, res, data)
        labels = list(st.labels)
    est_rows, pair_est = np.unique(pair_row, return_inverse=True)
    gkey = row_img[est_rows] * (1 << 32) + res.obj_id[est_rows]
    _, group = np.unique(gkey, return_inverse=True)
    score = res.score[est_rows]
    match_rank = np.empty(len(est_rows), np.int64)
    match_rank[np.lexsort((est_rows, -score, group))] = np.arange(len(est_rows))
    allowed = np.ones(len(data.gt_obj), bool)
    em = greedy_match(pair_est, pair_gt, err, th, match_rank, group, allowed, len(est_rows), len(allowed))
    # The toolkit's list of estimates: by image (targets order), object (first appearance in the
    # image's GT), score (stable); the AP ranking is a stable sort of that list by score.
    first_pos = {}
    for g in range(len(data.gt_obj)):
        first_pos.setdefault((int(data.gt_image[g]), int(data.gt_obj[g])), int(data.gt_id[g]))
    obj_pos = np.array([first_pos[(int(i), int(o))] for i, o in zip(row_img[est_rows], res.obj_id[est_rows])],
                       np.int64) if len(est_rows) else np.zeros(0, np.int64)
    info_order = np.lexsort((est_rows, -score, obj_pos, row_img[est_rows]))
    info_pos = np.empty(len(est_rows), np.int64)
    info_pos[info_order] = np.arange(len(est_rows))
    ap_rank = np.empty(len(est_rows), np.int64)
    ap_rank[np.lexsort((info_pos, -score))] = np.arange(len(est_rows))
    aps, npos = detection_ap(em, res.obj_id[est_rows], ap_rank, data.gt_obj, data.gt_visib, obj_ids)
    return {
        "mAP": mean_ap(aps, npos),
        "thresholds": labels,
        "obj_ap": {int(o): (float(np.mean(aps[o])) if npos[o] else None) for o in obj_ids},
        "obj_ap_per_threshold": {int(o): [float(x) for x in aps[o]] for o in obj_ids},
        "obj_positives": {int(o): int(npos[o]) for o in obj_ids},
    }


# --------------------------------------------------------------------------------------------------
# The unit of work: errors of the pairs of a chunk of images (in this process, a worker or a task)


def _empty_raw(name: str, n: int) -> np.ndarray:
    return np.full((n, 10), np.nan) if name == "vsd" else (np.full((n, 2), np.nan) if name == "rete"
                                                             else np.full(n, np.nan))


def image_chunk_errors(needed: dict[str, np.ndarray], pair_row: np.ndarray, pair_gt: np.ndarray, res: Results,
                       data: EvalData, timing: dict | None = None,
                       progress: Callable[[int], None] | None = None, threads: int = 1) -> dict[str, np.ndarray]:
    """Raw errors of the (estimate, GT) pairs of a chunk of target images: THE unit of error work.

    Pure: reads only its arguments (models, and for VSD the chunk's test depth images, are loaded
    through ``data``) and returns new arrays, so the same call runs in this process, in a
    ``--workers`` process (split by :func:`split_pairs_by_image`) or in a scale-out task. The result of
    a run is the same however its pairs are split into chunks, to the bit: every error of a pair
    depends on that pair only.

    Args:
        needed: error name -> (P,) bool, the pairs whose error is wanted (others stay NaN).
        pair_row: (P,) result row of each pair. pair_gt: (P,) GT index (``data.gt_*``) of each pair.
            For VSD, keep every pair of an image in one chunk (its depth map and GT renders are
            loaded/rendered once per chunk).
        res: the results; data: the dataset side (:func:`load_eval_data`).
        timing: if given, gets ``{name}_s`` (seconds) per error and, for VSD, ``vsd_s_per_pair``
            and ``vsd_renders``.
        progress: called with the number of (pair, error) computations done.
        threads: VSD ray-casting threads (1 in worker processes).

    Returns:
        name -> raw errors over the P pairs: vsd (P, 10) unitless, mssd/add/adi/ad (P,) mm, mspd (P,)
        px, rete (P, 2) [deg, mm]; NaN where not needed.
    """
    out: dict[str, np.ndarray] = {}
    for name, mask in needed.items():
        t0 = _time.perf_counter()
        idx = np.flatnonzero(mask)
        full = _empty_raw(name, len(pair_row))
        full[idx] = compute_errors(name, pair_row[idx], pair_gt[idx], res, data, timing, progress, threads)
        out[name] = full
        if timing is not None:
            timing[f"{name}_s"] = timing.get(f"{name}_s", 0.0) + _time.perf_counter() - t0
    return out


def split_pairs_by_image(pair_gt: np.ndarray, data: EvalData, n_chunks: int) -> list[np.ndarray]:
    """Pair indices (into ``pair_gt``) split into at most ``n_chunks`` chunks of whole target images,
    each chunk in pair order, chunks of about equal pair counts (consecutive images)."""
    if len(pair_gt) == 0:
        return []
    img = data.gt_image[pair_gt]
    order = np.argsort(img, kind="stable")
    uimg, starts = np.unique(img[order], return_index=True)
    n_chunks = max(1, min(int(n_chunks), len(uimg)))
    # Cut at image boundaries nearest to equal shares of the pairs.
    cuts = np.searchsorted(starts, np.linspace(0, len(order), n_chunks + 1)[1:-1], side="left")
    bounds = unique_ints(np.r_[0, starts[np.clip(cuts, 0, len(starts) - 1)], len(order)])
    return [np.sort(order[a:b]) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


#: ``auto_workers``' cost model, single-core seconds: per (pair, model point, symmetry) of each
#: point-wise error (ADD-S: per point and pair, a nearest-neighbour query), per VSD pair at 640x480
#: (scaled by the image area). Orders of magnitude of this evaluator's kernels (the measured phases:
#: benchmarks/eval_speed.py, RESULTS.md).
POINT_SECONDS = {"mssd": 3e-9, "mspd": 1e-8, "add": 3e-9, "ad": 3e-9, "adi": 3e-7}
VSD_PAIR_SECONDS = 1e-2
#: Symmetries beyond which MSSD/MSPD prune the min over symmetries: about this many are evaluated.
PRUNED_SYMMETRIES = 16
#: The run is split over the cores from this many estimated seconds of error work on: starting the
#: processes (fork, pool, results back) costs a fraction of a second, and the split must save several
#: times that.
AUTO_MIN_SECONDS = 1.0


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def work_seconds(needed: dict[str, np.ndarray], pair_row: np.ndarray, res: Results, data: EvalData) -> float:
    """Estimated single-core seconds of the error work of ``needed`` (error -> (P,) bool over the
    pairs), by the cost model :data:`POINT_SECONDS` / :data:`VSD_PAIR_SECONDS` (loads the models)."""
    total = 0.0
    objs = res.obj_id[pair_row]
    for name, mask in needed.items():
        if name == "vsd":
            total += VSD_PAIR_SECONDS * int(np.count_nonzero(mask)) * data.width * data.height / (640 * 480)
        elif name in POINT_SECONDS:
            o, n = np.unique(objs[mask], return_counts=True)
            for obj, count in zip(o.tolist(), n.tolist()):
                m = data.model(int(obj))
                sym = len(m.sym_R) if name in ("mssd", "mspd") else 1
                total += POINT_SECONDS[name] * count * len(m.pts) * min(sym, PRUNED_SYMMETRIES)
    return total


def auto_workers(seconds: float) -> int:
    """The default number of error processes: :func:`available_cores` when the estimated error work
    (:func:`work_seconds`) reaches :data:`AUTO_MIN_SECONDS` and processes can be forked, else 1."""
    cores = available_cores()
    if cores < 2 or seconds < AUTO_MIN_SECONDS:
        return 1  # (multiprocessing not even imported)
    import multiprocessing as mp

    return cores if "fork" in mp.get_all_start_methods() else 1


def _all_errors(needed: dict[str, np.ndarray], pair_row, pair_gt, res: Results, data: EvalData,
                workers: int | None, timing: dict, progress) -> dict[str, np.ndarray]:
    """:func:`image_chunk_errors` over all pairs, in this process or split by image over ``workers``."""
    if workers is None:
        est = work_seconds(needed, pair_row, res, data)
        timing["work_estimate_s"] = est
        workers = auto_workers(est)
    timing["workers"] = int(workers)
    if workers <= 1 or len(pair_row) < 2:
        return image_chunk_errors(needed, pair_row, pair_gt, res, data, timing, progress)
    return _errors_in_pool(needed, pair_row, pair_gt, res, data, workers, timing, progress)


# --------------------------------------------------------------------------------------------------
# Parallel error computation (processes, split by image)

_CTX: dict = {}


def _worker(k: int):
    sel = _CTX["chunks"][k]
    timing: dict = {}
    needed = {n: m[sel] for n, m in _CTX["needed"].items()}
    out = image_chunk_errors(needed, _CTX["pair_row"][sel], _CTX["pair_gt"][sel], _CTX["res"], _CTX["data"], timing)
    return k, (out, timing)


def _errors_in_pool(needed, pair_row, pair_gt, res, data: EvalData, workers: int, timing: dict, progress):
    import multiprocessing as mp

    if "vsd" in needed:
        check_depth_available(data)
        from nerfpose.render import open3d_raycasting

        open3d_raycasting()  # load the library once, before forking (no thread pool is started)
    for o in unique_ints(res.obj_id[pair_row]):  # load models once, before forking
        data.model(int(o))
    # Several chunks per process, largest first, handed out as processes free up.
    chunks = split_pairs_by_image(pair_gt, data, workers * 4)
    chunks.sort(key=len, reverse=True)
    _CTX.update(needed=needed, pair_row=pair_row, pair_gt=pair_gt, res=res, data=data, chunks=chunks)
    out = {n: _empty_raw(n, len(pair_row)) for n in needed}
    durations = []
    renders = 0
    try:
        ctx = mp.get_context("fork")
        with ctx.Pool(min(workers, len(chunks))) as pool:
            for k, (vals, tim) in pool.imap_unordered(_worker, range(len(chunks))):
                sel = chunks[k]
                for n in needed:
                    out[n][sel] = vals[n]
                    timing[f"{n}_s"] = timing.get(f"{n}_s", 0.0) + tim.get(f"{n}_s", 0.0)
                durations.extend(tim.get("vsd_s_per_pair", []))
                renders += tim.get("vsd_renders", 0)
                if progress:
                    progress(int(sum(np.count_nonzero(m[sel]) for m in needed.values())))
    finally:
        _CTX.clear()
    if "vsd" in needed:
        timing["vsd_s_per_pair"] = durations
        timing["vsd_renders"] = renders
    return out
