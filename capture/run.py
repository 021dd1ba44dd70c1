"""The capture stage as one function: frames + board (+ camera) -> BOP scene with metric camera poses.

:func:`run_capture` reads the frames, detects the board in parallel, takes or calibrates the
intrinsics, estimates and selects board poses, optionally runs / imports COLMAP and aligns it to the
board by a similarity, and writes the scene (see :mod:`nerfpose.capture.scene`) with
``capture_report.json``. The CLI (:mod:`nerfpose.capture.cli`) only maps arguments onto
:class:`CaptureConfig`.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from nerfpose.atomic import atomic_dir, write_json
from nerfpose.datasets.bop_io import CaptureCamera, load_capture_camera, save_capture_camera, save_png
from nerfpose.errors import InputError

from .board import BoardSpec, dictionary_names, load_board
from .calibrate import calibrate
from .colmap import (
    align_to_board,
    apply_similarity,
    import_model,
    pose_difference,
    run_sfm,
    write_transforms_json,
)
from .detect import (
    BoardDetector,
    DetectorConfig,
    FrameDetection,
    detect_frames,
    estimate_pose,
    predict_pose_errors,
    symmetry_inliers,
)
from .scene import Undistorter, preview_image, rgb_name, write_rgb, write_scene_camera
from .select import SelectConfig, predicted_errors, select_frames, why_dropped
from .source import FrameSource

log = logging.getLogger(__name__)

POSE_MODES = ("board", "colmap", "board+colmap")
NO_BOARD_POSE = ("no_board", "too_few_corners", "degenerate_corners", "pnp_failed", "high_rms", "pose_uncertain")


@dataclass
class CaptureConfig:
    """Settings of ``nerfpose capture`` (one field per option)."""

    input: Path
    out: Path
    board: Path | None = None
    camera: Path | None = None
    calibrate: bool = False
    poses: str = "board"
    every: int = 1
    max_frames: int | None = None
    matching: str = "sequential"
    colmap_model: Path | None = None
    workers: int = 2
    legacy_pattern: bool | None = None
    colmap_max_residual_mm: float = 5.0
    colmap_max_rot_deg: float = 0.5
    sym_z: float = 3.0
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    select: SelectConfig = field(default_factory=SelectConfig)


def _r(x, nd=4):
    return None if x is None else round(float(x), nd)


def diagnose_board(src: FrameSource, dets: list[FrameDetection], spec: BoardSpec, cfg: DetectorConfig,
                   board_file: str | None) -> str | None:
    """A hint when the board was never found: the other ``legacy_pattern`` setting, another dictionary,
    or marker ids that this board does not have. None when nothing better is found."""
    from .board import get_dictionary

    with_markers = [d.index for d in dets if d.n_markers > 0][:8]
    where = board_file or "board.yaml"
    if spec.type == "charuco" and with_markers:
        other = replace(spec, legacy_pattern=not spec.legacy_pattern)
        det2 = BoardDetector(other, cfg)
        n_c = n_f = 0
        for _i, im in src.read(with_markers):
            if im is None:
                continue
            d = det2.detect(im)
            n_c += d.n_corners
            n_f += d.n_corners >= cfg.min_corners
        if n_f:
            return (f"0 ChArUco corners found with legacy_pattern: {str(spec.legacy_pattern).lower()}, but "
                    f"{n_c} corners in {n_f} of {len(with_markers)} test frames with legacy_pattern: "
                    f"{str(other.legacy_pattern).lower()}: set it in {where} (or pass --legacy-pattern "
                    f"{str(other.legacy_pattern).lower()})")
    if with_markers:
        return None
    # no marker at all: maybe markers of the board's dictionary with foreign ids, or another dictionary
    readable = [d.index for d in dets if d.reason != "unreadable"][:4]
    ims = [im for _i, im in src.read(readable) if im is not None]
    if not ims:
        return None
    grays = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) if im.ndim == 3 else im for im in ims]
    best = (0, None)
    own = 0
    # the largest dictionary of each family finds the markers of its smaller ones too
    names = [n for n in dictionary_names() if n.endswith("_1000") or "APRILTAG" in n or n in ("DICT_ARUCO_ORIGINAL", "DICT_ARUCO_MIP_36H12")]
    for name in [spec.dictionary] + [n for n in names if n != spec.dictionary]:
        ad = cv2.aruco.ArucoDetector(get_dictionary(name), cv2.aruco.DetectorParameters())
        n = 0
        for g in grays:
            _c, ids, _ = ad.detectMarkers(g)
            n += 0 if ids is None else len(ids)
        if name == spec.dictionary:
            own = n
        elif n > best[0]:
            best = (n, name)
    if own >= 4:
        return (f"{own} markers of {spec.dictionary} were seen, but none has an id of this board: check "
                f"squares_x/squares_y and type in {where}")
    if best[0] >= 4 * len(grays):
        fam = best[1][: -len("_1000")] + "_*" if best[1].endswith("_1000") else best[1]
        return f"no {spec.dictionary} marker found, but {best[0]} markers of {fam}: check 'dictionary' in {where}"
    return None


def _frame_entry(d: FrameDetection, reason: str | None, extra: dict, sel: SelectConfig,
                 med_blur: float | None = None) -> dict:
    rot_err, tr_err = predicted_errors(d, sel)
    e = {"index": d.index, "name": d.name, "kept": reason is None, "reason": reason,
         "why": why_dropped(d, reason, sel, med_blur),
         "n_markers": d.n_markers, "n_corners": d.n_corners, "n_recovered": d.n_recovered,
         "corners": [[int(i), round(float(u), 3), round(float(v), 3)] for i, (u, v) in zip(d.charuco_ids, d.charuco_px)],
         "board_method": d.method, "rms_px": _r(d.rms_px), "n_points": d.n_points, "n_outliers": d.n_outliers,
         "n_asymmetric": d.n_asymmetric, "noise_px": _r(d.noise_px),
         "rot_std_deg": _r(d.rot_std_deg), "trans_std_mm": _r(d.trans_std_mm),
         "predicted_rot_err_deg": _r(rot_err), "predicted_trans_err_mm": _r(tr_err), "blur": _r(d.blur, 1)}
    e.update(extra)
    return e


def _fail_message(dets: list[FrameDetection], reasons: list[str | None], hint: str | None, report: Path) -> InputError:
    counts = Counter(r for r in reasons if r is not None)
    lines = [f"{d.name}: {r}" + (f" ({d.n_markers} markers, {d.n_corners} corners)" if r not in ("unreadable",) else "")
             for d, r in zip(dets, reasons)]
    shown = "; ".join(lines[:30]) + (f"; ... {len(lines) - 30} more" if len(lines) > 30 else "")
    msg = (f"no usable board pose in any of {len(dets)} frames ({', '.join(f'{k}: {v}' for k, v in counts.items())}); "
           f"total ChArUco corners found: {sum(d.n_corners for d in dets)}. Per frame: {shown}. Report: {report}")
    return InputError(msg, hint=hint)


def run_capture(cfg: CaptureConfig, progress: Callable[[str, int], Callable[[int], None] | None] | None = None) -> dict:
    """Run the capture stage; returns the report (also written to ``OUT/capture_report.json``).

    Args:
        progress: optional factory ``progress(description, total) -> update(n)`` (the CLI's tqdm).

    Raises:
        InputError: bad input, no readable frame, or no usable pose in any frame (the report is then
            still written to ``OUT/capture_report.json``, alone, with the per-frame reasons).
    """
    if cfg.poses not in POSE_MODES:
        raise InputError(f"--poses must be one of {', '.join(POSE_MODES)}, got {cfg.poses!r}", field="poses")
    if cfg.workers < 1:
        raise InputError("--workers must be >= 1", field="workers")
    spec = load_board(cfg.board) if cfg.board is not None else None
    if spec is not None and cfg.legacy_pattern is not None:
        spec = replace(spec, legacy_pattern=bool(cfg.legacy_pattern))
    if spec is None and cfg.poses != "colmap":
        raise InputError(f"--poses {cfg.poses} needs --board board.yaml")
    if cfg.camera is not None and cfg.calibrate:
        raise InputError("give either --camera or --calibrate, not both")
    if cfg.colmap_model is not None and cfg.poses == "board":
        raise InputError("--colmap-model needs --poses colmap or board+colmap")
    cam = load_capture_camera(cfg.camera) if cfg.camera is not None else None
    do_calib = cfg.calibrate or cam is None
    if do_calib and spec is None:
        raise InputError("without --camera the intrinsics are calibrated from the board: give --board",
                         hint="or pass --camera camera.json")
    src = FrameSource(cfg.input, cfg.every)

    # 1. detection, parallel over frames
    detector = BoardDetector(spec, cfg.detector) if spec is not None else None
    n_total = len(src.files) if src.kind == "images" else None
    upd = progress("detect", -(-n_total // cfg.every) if n_total else 0) if progress else None
    if detector is not None:
        dets = detect_frames(src.items(), detector, cfg.workers, upd)
    else:
        dets = _read_only(src, cfg.workers, upd)
    readable = [d for d in dets if d.reason != "unreadable"]
    if not readable:
        raise InputError(f"none of the {len(dets)} frames could be read: " + ", ".join(d.name for d in dets[:20]),
                         file=cfg.input)
    w, h = Counter((d.width, d.height) for d in readable).most_common(1)[0][0]
    size_bad = {d.index for d in readable if (d.width, d.height) != (w, h)}
    if cam is not None and (cam.width, cam.height) != (w, h):
        raise InputError(f"camera is {cam.width}x{cam.height} but the frames are {w}x{h}", file=cfg.camera,
                         field="width")

    hint = None
    n_found = sum(d.n_corners for d in dets) if spec is not None and spec.type == "charuco" else \
        sum(d.n_markers for d in dets)
    if spec is not None and n_found == 0:
        hint = diagnose_board(src, dets, spec, cfg.detector, None if cfg.board is None else str(cfg.board))

    # 2. intrinsics
    calib = None
    if do_calib:
        try:
            calib = calibrate([d for d in readable if d.index not in size_bad], detector, (w, h))
        except InputError as e:
            if hint:
                e = InputError(e.message, file=e.file, field=e.field, hint=hint)
            _write_failure(cfg, dets, [d.reason or ("size_mismatch" if d.index in size_bad else "no_board")
                                       for d in dets], hint, spec, str(e))
            raise e from None
        K, dist = calib.K, calib.dist
    else:
        K, dist = cam.K, cam.dist

    # 3. board poses and selection
    if detector is not None:
        # corners spoilt by the object or its shadow (symmetry outliers of this capture) stay out of the PnP
        sym_max = symmetry_inliers([d.charuco_sym for d in dets], cfg.sym_z)[1]
        dets = [d if d.reason == "unreadable" or d.index in size_bad else
                estimate_pose(d, detector, K, dist, sym_max if np.isfinite(sym_max) else None) for d in dets]
        dets = predict_pose_errors(dets)
        sel_cfg = replace(cfg.select, max_frames=cfg.max_frames if cfg.poses == "board" else None)
        reasons = select_frames(dets, spec.centre_mm, sel_cfg)
    else:
        reasons = [d.reason for d in dets]
    reasons = ["size_mismatch" if d.index in size_bad else r for d, r in zip(dets, reasons)]
    board_kept = [i for i, r in enumerate(reasons) if r is None]

    if cfg.poses == "board":
        if not board_kept:
            rep = _write_failure(cfg, dets, reasons, hint, spec, "no usable board pose")
            raise _fail_message(dets, reasons, hint, rep)
        candidates = board_kept
    else:
        # frames for COLMAP: the kept board frames plus those without a (usable) board pose
        pool = [i for i, r in enumerate(reasons) if r in NO_BOARD_POSE and dets[i].reason != "unreadable"]
        if cfg.poses == "board+colmap":
            if cfg.max_frames is not None and len(board_kept) > cfg.max_frames:
                sub = select_frames([dets[i] for i in board_kept], spec.centre_mm,
                                    replace(cfg.select, max_frames=cfg.max_frames))
                for i, r in zip(board_kept, sub):
                    if r is not None:
                        reasons[i] = r
                board_kept = [i for i in board_kept if reasons[i] is None]
            budget = None if cfg.max_frames is None else max(cfg.max_frames - len(board_kept), 0)
            extra = _even(pool, budget)
            candidates = sorted(board_kept + extra)
        else:
            candidates = _even(sorted(set(board_kept) | set(pool)), cfg.max_frames)
        for i in range(len(dets)):
            if i not in set(candidates) and reasons[i] is None:
                reasons[i] = "not_selected"
        if len(candidates) < 2:
            rep = _write_failure(cfg, dets, reasons, hint, spec, "fewer than 2 frames for COLMAP")
            raise InputError(f"fewer than 2 usable frames for COLMAP ({len(candidates)}); report: {rep}", hint=hint)

    # 4. write the scene (atomic: the folder appears only when complete)
    undist = Undistorter(K, dist, w, h)
    report: dict = {}
    with atomic_dir(cfg.out) as tmp:
        idx_of = {dets[i].index: i for i in candidates}
        upd = progress("write", len(candidates)) if progress else None
        for index, im in src.read(sorted(idx_of)):
            i = idx_of[index]
            if im is None:
                reasons[i] = "unreadable"
                continue
            write_rgb(tmp, index, undist(im))
            if upd:
                upd(1)
        written = [i for i in candidates if reasons[i] is None or cfg.poses != "board"]
        written = [i for i in written if reasons[i] != "unreadable"]
        board_poses = {dets[i].index: dets[i].cam_from_board for i in written
                       if reasons[i] is None and dets[i].cam_from_board is not None}
        final: dict[int, np.ndarray] = {}
        method_of: dict[int, str] = {}
        colmap_info: dict | None = None
        cross: dict[int, dict] = {}
        metric = True
        if cfg.poses == "board":
            final = dict(board_poses)
            method_of = {k: "board" for k in final}
        else:
            names = [rgb_name(dets[i].index) for i in written]
            if cfg.colmap_model is not None:
                sfm = import_model(cfg.colmap_model)
                by_input = {dets[i].name: rgb_name(dets[i].index) for i in written}
                sfm.cam_from_world = {by_input.get(n, n): T for n, T in sfm.cam_from_world.items()}
            else:
                sfm = run_sfm(tmp / "rgb", names, K, tmp / "colmap", matching=cfg.matching,
                              num_threads=cfg.workers)
                db = tmp / "colmap" / "database.db"
                if db.exists():
                    db.unlink()
            reg = {int(n[:6]): T for n, T in sfm.cam_from_world.items() if n in set(names)}
            sim = align_to_board({rgb_name(k): v for k, v in reg.items()},
                                 {rgb_name(k): v for k, v in board_poses.items()})
            colmap_info = {"source": "import" if cfg.colmap_model is not None else "pycolmap",
                           "model": str(cfg.colmap_model) if cfg.colmap_model else "colmap/sparse/0",
                           "matching": None if cfg.colmap_model else cfg.matching,
                           "registered": len(reg), "submitted": len(names), "points3D": sfm.n_points}
            if sim is not None:
                aligned = {k: apply_similarity(T, sim["scale"], sim["R"], sim["t"]) for k, T in reg.items()}
                res = list(sim["residual_mm"].values())
                colmap_info["alignment"] = {"scale_mm_per_unit": sim["scale"], "frames": len(sim["names"]),
                                            "centre_residual_median_mm": float(np.median(res)),
                                            "centre_residual_max_mm": float(np.max(res))}
                for k, Tb in board_poses.items():
                    if k in aligned:
                        a, dmm = pose_difference(Tb, aligned[k])
                        cross[k] = {"rot_deg": round(a, 4), "centre_mm": round(dmm, 3)}
                if cross:
                    colmap_info["cross_check"] = {
                        "median_rot_deg": float(np.median([c["rot_deg"] for c in cross.values()])),
                        "median_centre_mm": float(np.median([c["centre_mm"] for c in cross.values()]))}
                if cfg.poses == "board+colmap":
                    # aligned COLMAP poses (bundle-adjusted over all frames) refine the board poses where
                    # the two agree; where they disagree the board pose is kept and the frame flagged
                    trust = colmap_info["alignment"]["centre_residual_median_mm"] <= cfg.colmap_max_residual_mm
                    final, method_of = {}, {}
                    for k in sorted(set(board_poses) | set(aligned)):
                        c = cross.get(k)
                        agree = c is not None and c["rot_deg"] <= cfg.colmap_max_rot_deg and \
                            c["centre_mm"] <= cfg.colmap_max_residual_mm
                        if k in aligned and trust and (k not in board_poses or agree):
                            final[k], method_of[k] = aligned[k], "colmap"
                        else:
                            final[k], method_of[k] = board_poses[k], "board"
                            if c is not None:
                                c["disagrees"] = not agree
                    colmap_info["refined_by_colmap"] = bool(trust)
                else:
                    final = aligned
                    method_of = {k: "colmap" for k in final}
            else:
                if cfg.poses == "board+colmap" and board_poses:
                    final = dict(board_poses)
                    method_of = {k: "board" for k in final}
                    colmap_info["alignment"] = None
                    colmap_info["note"] = "COLMAP could not be aligned to the board (fewer than 3 common frames)"
                else:
                    final = dict(reg)
                    method_of = {k: "colmap" for k in final}
                    metric = False
            for i in written:
                k = dets[i].index
                if k not in final:
                    reasons[i] = ("colmap_unregistered" if k not in reg else "colmap_not_aligned")
                    (tmp / "rgb" / rgb_name(k)).unlink(missing_ok=True)
                elif reasons[i] is not None:
                    reasons[i] = None
            if not final:
                rep = _write_failure(cfg, dets, reasons, hint, spec, "COLMAP registered no frame")
                raise InputError(f"COLMAP registered none of the {len(names)} frames; report: {rep}", hint=hint)
        write_scene_camera(tmp, K, final)
        write_transforms_json(tmp / "transforms.json", K, w, h,
                              [(f"rgb/{rgb_name(k)}", final[k]) for k in sorted(final)],
                              unit="mm" if metric else "colmap (arbitrary scale)")
        save_png(tmp / "preview.png", preview_image(spec if metric else None, final))
        if calib is not None:
            save_capture_camera(tmp / "camera_calibrated.json",
                                CaptureCamera(K=calib.K, dist=calib.dist, width=w, height=h, rms_px=calib.rms_px),
                                extra={"per_frame_rms_px": {str(k): round(v, 4) for k, v in calib.per_frame_rms.items()},
                                       "rejected_frames_rms_px": {str(k): round(v, 4) for k, v in calib.rejected.items()},
                                       "std_fx_fy_cx_cy": [float(x) for x in calib.std_K],
                                       **_calib_details(calib)})
        report = _report(cfg, src, spec, dets, reasons, hint, K, dist, calib, method_of, colmap_info, cross, metric,
                         (w, h), status="ok")
        write_json(tmp / "capture_report.json", report)
    return report


def _calib_details(calib) -> dict:
    """How the self-calibration cleaned its corners and which distortion model it kept."""
    return {"dist_model": calib.dist_model,
            "bic": None if calib.bic is None else {k: round(v, 2) for k, v in calib.bic.items()},
            "corners_used": calib.n_points, "corners_rejected_residual": calib.n_points_rejected,
            "corners_rejected_asymmetric": calib.n_points_asymmetric}


def _even(idx: list[int], n: int | None) -> list[int]:
    if n is None or len(idx) <= n:
        return list(idx)
    if n <= 0:
        return []
    sel = np.unique(np.round(np.linspace(0, len(idx) - 1, n)).astype(int))
    return [idx[i] for i in sel]


def _read_only(src: FrameSource, workers: int, upd) -> list[FrameDetection]:
    from concurrent.futures import ThreadPoolExecutor

    def one(item):
        index, name, load = item
        try:
            im = load()
        except Exception as e:  # a decoder error on one frame must not stop the capture
            log.warning("frame %s: %s", name, e)
            im = None
        if im is None:
            return FrameDetection(index=index, name=name, width=0, height=0, reason="unreadable")
        out = FrameDetection(index=index, name=name, width=im.shape[1], height=im.shape[0], reason="no_board")
        if upd:
            upd(1)
        return out

    with ThreadPoolExecutor(max_workers=workers) as ex:
        return list(ex.map(one, src.items()))


def _report(cfg, src, spec, dets, reasons, hint, K, dist, calib, method_of, colmap_info, cross, metric, size,
            status) -> dict:
    frames = []
    blurs = [d.blur for d in dets if d.cam_from_board is not None]
    med_blur = float(np.median(blurs)) if blurs else None
    for d, r in zip(dets, reasons):
        extra = {"im_id": d.index if d.index in method_of else None, "pose_method": method_of.get(d.index)}
        if calib is not None:
            extra["calib_rms_px"] = _r(calib.per_frame_rms.get(d.index, calib.rejected.get(d.index)))
        if d.index in cross:
            extra["colmap_check"] = cross[d.index]
        frames.append(_frame_entry(d, r, extra, cfg.select, med_blur))
    kept = [f for f in frames if f["kept"]]
    rms = [f["rms_px"] for f in kept if f["rms_px"] is not None and f["pose_method"] == "board"]
    return {
        "status": status,
        "input": str(cfg.input), "input_kind": src.kind, "every": cfg.every,
        "board_file": None if cfg.board is None else str(cfg.board),
        "board": None if spec is None else spec.to_dict(),
        "image_size": list(size),
        "intrinsics": None if K is None else {
            "source": "calibrated" if calib is not None else str(cfg.camera),
            "cam_K": np.asarray(K).ravel().tolist(), "dist": np.asarray(dist).ravel().tolist(),
            "rms_px": None if calib is None else calib.rms_px,
            "frames_used": None if calib is None else len(calib.per_frame_rms),
            "std_fx_fy_cx_cy": None if calib is None else [float(x) for x in calib.std_K],
            **({} if calib is None else _calib_details(calib))},
        "poses": cfg.poses,
        "method": cfg.poses if method_of else None,
        "metric": bool(metric),
        "world": "board frame (mm)" if metric else "COLMAP frame, arbitrary scale (no usable board): poses are up to scale",
        "colmap": colmap_info,
        "keep_rule": {"max_rot_err_deg": cfg.select.max_rot_err_deg, "max_trans_err_mm": cfg.select.max_trans_err_mm,
                      "n_sigma": cfg.select.n_sigma, "max_rms_px": cfg.select.max_rms_px,
                      "rule": "kept when n_sigma x the pose's predicted RMS error (PnP covariance at the pooled "
                              "image noise) is within both bounds"},
        "summary": {"frames": len(dets), "kept": len(kept),
                    "dropped": dict(Counter(f["reason"] for f in frames if not f["kept"])),
                    "corners_found": int(sum(d.n_corners for d in dets)),
                    "markers_found": int(sum(d.n_markers for d in dets)),
                    "median_board_rms_px": float(np.median(rms)) if rms else None,
                    "pose_methods": dict(Counter(method_of.values()))},
        "hint": hint,
        "frames": frames,
    }


def _write_failure(cfg, dets, reasons, hint, spec, why) -> Path:
    """Write only ``OUT/capture_report.json`` (status failed) and return its path."""
    src_kind = "video" if Path(cfg.input).is_file() else "images"

    class _S:  # the little of FrameSource that _report needs
        kind = src_kind

    rep = _report(cfg, _S, spec, dets, reasons, hint, None, None, None, {}, None, {}, True, (0, 0), status="failed")
    rep["error"] = why
    out = Path(cfg.out)
    with atomic_dir(out) as tmp:
        write_json(tmp / "capture_report.json", rep)
    return out / "capture_report.json"


