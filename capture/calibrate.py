"""Camera self-calibration from the ChArUco corners of a capture (``cv2.calibrateCamera``, made robust).

OpenCV 5 has no ``calibrateCameraCharuco``: the matched ChArUco board points (mm) and image points
(px) of many frames go to ``cv2.calibrateCamera`` directly. An object standing on the board hides
parts of squares and casts shadows over corners; such corners are still found, but up to several
pixels off, and a few of them bias the principal point by pixels. So the corners are cleaned in
three steps before the intrinsics are trusted:

1. **Corner quality**: corners whose point-symmetry defect (:func:`nerfpose.capture.detect.corner_symmetry`)
   is an outlier of the capture (robust z-score > ``sym_z``) are not used.
2. **Robust refit**: calibrate, then keep only the corners whose residual is within ``resid_k`` robust
   sigmas (sigma from the median residual), drop whole frames far worse than the others, and repeat
   until the inlier set no longer changes.
3. **Distortion model selection**: on the final inliers, ``[k1 k2 p1 p2 k3]``, ``[k1 k2 p1 p2]`` and
   no distortion are compared by BIC, so that a capture with no evidence of k3 (or of any distortion)
   does not spend its information on it (k3 trades off against the focal length and the principal point).

Steps 1 and 3 judge a corner or a model against the rest of the capture, which needs redundancy: with
fewer than ``robust_min_frames`` usable frames every corner is used and the full 5-coefficient model
is fitted, exactly as OpenCV's own calibration does (four views of a board leave the focal length
uncertain by several percent, so there is nothing to choose between).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from nerfpose.errors import InputError

from .detect import BoardDetector, FrameDetection, _spread_mm, board_points, symmetry_inliers

log = logging.getLogger(__name__)

# (name, cv2 flag names, number of free distortion coefficients); most general first
DIST_MODELS = (
    ("k1k2p1p2k3", (), 5),
    ("k1k2p1p2", ("CALIB_FIX_K3",), 4),
    ("none", ("CALIB_FIX_K1", "CALIB_FIX_K2", "CALIB_FIX_K3", "CALIB_ZERO_TANGENT_DIST"), 0),
)


@dataclass
class Calibration:
    """Result of :func:`calibrate`.

    Attributes:
        K: (3, 3) intrinsics (OpenCV pixel centres); dist: (5,) ``[k1, k2, p1, p2, k3]``.
        rms_px: overall reprojection RMS (px) of the corners used.
        per_frame_rms: {frame index: RMS px} for the frames used.
        rejected: {frame index: RMS px over all its corners} of frames dropped (outlier frames, or too
            few good corners left).
        std_K: 1-sigma of (fx, fy, cx, cy) from OpenCV's estimate.
        n_points: corners used; n_points_rejected: corners dropped by the residual test;
        n_points_asymmetric: corners dropped by the symmetry test.
        dist_model: the distortion model kept (see ``DIST_MODELS``); bic: {model: BIC} of the candidates.
    """

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    rms_px: float
    per_frame_rms: dict[int, float]
    rejected: dict[int, float]
    std_K: np.ndarray
    n_points: int = 0
    n_points_rejected: int = 0
    n_points_asymmetric: int = 0
    dist_model: str = "k1k2p1p2k3"
    bic: dict[str, float] | None = None


def _spread_pick(idx: list[int], n: int) -> list[int]:
    if len(idx) <= n:
        return idx
    sel = np.round(np.linspace(0, len(idx) - 1, n)).astype(int)
    return [idx[i] for i in sel]


def _flags(names: tuple[str, ...]) -> int:
    f = 0
    for n in names:
        f |= getattr(cv2, n)
    return f


def calibrate(dets: list[FrameDetection], detector: BoardDetector, image_size: tuple[int, int],
              min_corners: int = 8, max_frames: int = 150, flags: int | None = None, reject_factor: float = 3.0,
              sym_z: float = 3.0, resid_k: float = 5.0, min_spread_mm: float = 20.0,
              robust_min_frames: int = 10, max_rounds: int = 8) -> Calibration:
    """Intrinsics from the ChArUco corners of the frames in ``dets`` (see the module docstring).

    Args:
        dets: detections (no pose needed); frames with at least ``min_corners`` good ChArUco corners
            spanning ``min_spread_mm`` are used, up to ``max_frames`` of them spread evenly over the capture.
        image_size: (width, height) px.
        flags: ``cv2.calibrateCamera`` flags; None: the distortion model is chosen by BIC.
        reject_factor: frames with RMS above max(0.5 px, reject_factor x median) are dropped.
        sym_z: robust z-score limit of the corner symmetry test (inf: off).
        robust_min_frames: below this many usable frames, no symmetry test and no model selection.
        resid_k: corners with residuals above max(resid_k x sigma, 0.05 px) are dropped, where sigma is
            the robust per-axis residual sigma (median residual / 1.1774).

    Raises:
        InputError: fewer than 4 usable frames.
    """
    if detector.spec.type != "charuco":
        raise InputError("--calibrate needs a ChArUco board (type: charuco)", field="type")
    w, h = image_size
    usable = [i for i, d in enumerate(dets) if d.n_corners >= min_corners and d.width == w and d.height == h]
    if len(usable) < 4:
        raise InputError(f"calibration needs at least 4 frames with >= {min_corners} ChArUco corners, "
                         f"found {len(usable)}", hint="pass --camera camera.json instead, or film the board "
                         "from more angles")
    pts = {i: board_points(dets[i], detector, "charuco") for i in usable}
    syms = [dets[i].charuco_sym if len(dets[i].charuco_sym) == dets[i].n_corners else np.zeros(dets[i].n_corners)
            for i in usable]
    small = len(usable) < robust_min_frames
    sym_ok, sym_thr = symmetry_inliers(syms, np.inf if small else sym_z)
    sym_ok = dict(zip(usable, sym_ok))

    def enough(i, mask):
        return mask.sum() >= min_corners and _spread_mm(pts[i][0][mask]) >= min_spread_mm

    good = [i for i in usable if enough(i, sym_ok[i])]
    if len(good) < 4:  # too little left to be choosy: use every corner
        log.info("symmetry test left %d frames: not applied", len(good))
        sym_ok = {i: np.ones(len(pts[i][0]), bool) for i in usable}
        good = [i for i in usable if enough(i, sym_ok[i])]
        if len(good) < 4:
            raise InputError(f"calibration needs at least 4 frames with >= {min_corners} well spread ChArUco "
                             f"corners, found {len(good)}", hint="pass --camera camera.json instead, or film "
                             "the board from more angles")
    n_asym = int(sum((~sym_ok[i]).sum() for i in good))
    log.debug("symmetry threshold %.4f: %d corners of %d frames left out", sym_thr, n_asym, len(good))
    pick = _spread_pick(good, max_frames)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)

    def fit(frames, keep, fl):
        obj = [pts[i][0][keep[i]].astype(np.float32) for i in frames]
        img = [pts[i][1][keep[i]].astype(np.float32) for i in frames]
        try:
            rms, K, dist, rvecs, tvecs, std_in, _std_ex, _pv = cv2.calibrateCameraExtended(
                obj, img, (w, h), None, None, flags=fl, criteria=crit)
        except cv2.error as e:
            raise InputError(f"calibration failed on {len(frames)} frames: {str(e).strip().splitlines()[-1]}",
                             hint="pass --camera camera.json instead, or film the board from more angles") from None
        res = {}
        for i, rv, tv in zip(frames, rvecs, tvecs):
            proj = cv2.projectPoints(pts[i][0], rv, tv, K, dist)[0].reshape(-1, 2)
            res[i] = np.linalg.norm(proj - pts[i][1], axis=1)
        return float(rms), np.asarray(K, np.float64), np.asarray(dist, np.float64).ravel(), \
            np.asarray(std_in, np.float64).ravel()[:4], res

    def robust(frames, keep, fl):
        """Refit until the inlier corners stop changing; frames may be dropped (returned in ``dropped``)."""
        frames = list(frames)
        keep = dict(keep)
        dropped: dict[int, float] = {}
        out = fit(frames, keep, fl)
        for _round in range(max_rounds):
            res = out[4]
            kept_r = np.concatenate([res[i][keep[i]] for i in frames])
            thr = max(resid_k * float(np.median(kept_r)) / 1.1774, 0.05)
            new_keep = {i: sym_ok[i] & (res[i] <= thr) for i in frames}
            # a frame is judged on its inlier corners (one bad corner must not cost the whole frame)
            frame_rms = {i: float(np.sqrt(np.mean(res[i][m] ** 2))) if m.any() else np.inf
                         for i, m in new_keep.items()}
            fthr = max(0.5, reject_factor * float(np.median(list(frame_rms.values()))))
            nxt, new_drop = [], {}
            for i in frames:
                if frame_rms[i] > fthr or not enough(i, new_keep[i]):
                    new_drop[i] = float(np.sqrt(np.mean(res[i][sym_ok[i]] ** 2)))
                else:
                    nxt.append(i)
            if len(nxt) < 4:  # never go below 4 frames: keep the last fit
                break
            if nxt == frames and all((new_keep[i] == keep[i]).all() for i in frames):
                break  # converged: the inliers of this fit are those it was fitted on
            frames, keep = nxt, new_keep
            dropped.update(new_drop)
            out = fit(frames, keep, fl)
        return frames, keep, dropped, out

    keep0 = {i: sym_ok[i].copy() for i in pick}
    if flags is not None or small:
        frames, keep, dropped, (rms, K, dist, std_K, res) = robust(pick, keep0, flags or 0)
        model, bic = ("custom" if flags else DIST_MODELS[0][0]), None
    else:
        # inliers under the most general model, then the model by BIC on those very corners
        frames, keep, dropped, best = robust(pick, keep0, 0)
        n_obs = 2 * int(sum(keep[i].sum() for i in frames))
        bic = {}
        fits = {}
        for name, fl_names, n_dist in DIST_MODELS:
            out = best if name == DIST_MODELS[0][0] else fit(frames, keep, _flags(fl_names))
            bic[name] = float(n_obs * np.log(max(out[0], 1e-9) ** 2) + (4 + n_dist) * np.log(n_obs))
            fits[name] = (fl_names, out)
        model = min(bic, key=bic.get)
        if model != DIST_MODELS[0][0]:
            frames2, keep2, dropped2, out = robust(frames, keep, _flags(fits[model][0]))
            frames, keep = frames2, keep2
            dropped.update(dropped2)
            best = out
        rms, K, dist, std_K, res = best
    per_frame = {dets[i].index: float(np.sqrt(np.mean(res[i][keep[i]] ** 2))) for i in frames}
    rejected = {dets[i].index: v for i, v in dropped.items() if i not in set(frames)}
    n_used = int(sum(keep[i].sum() for i in frames))
    n_res_rej = int(sum((sym_ok[i] & ~keep[i]).sum() for i in frames))
    log.info("calibrated on %d frames, %d corners (%d asymmetric, %d residual outliers dropped), model %s: "
             "rms %.3f px, fx %.2f fy %.2f cx %.2f cy %.2f", len(frames), n_used, n_asym, n_res_rej, model, rms,
             K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    return Calibration(K=K, dist=dist, width=w, height=h, rms_px=float(rms), per_frame_rms=per_frame,
                       rejected=rejected, std_K=std_K, n_points=n_used, n_points_rejected=n_res_rej,
                       n_points_asymmetric=n_asym, dist_model=model, bic=bic)
