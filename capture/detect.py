"""Per-frame board detection, board pose (PnP + refinement), reprojection RMS and a blur measure.

Pure functions over images and arrays; frames are processed in parallel by :func:`detect_frames`
(threads: OpenCV releases the GIL while it detects).

Conventions: pixel coordinates are OpenCV's (centre of the top-left pixel at (0, 0)); board points are
in the board frame in mm (see :mod:`nerfpose.capture.board`); a pose is ``cam_from_board`` (4, 4), mm.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from .board import BoardSpec, charuco_corners_mm, make_cv_board, marker_corners_mm

log = logging.getLogger(__name__)

REFINEMENTS = {"none": 0, "subpix": 1, "contour": 2, "apriltag": 3}


@dataclass(frozen=True)
class DetectorConfig:
    """Detection and pose settings.

    Attributes:
        min_corners: fewest ChArUco corners for a ChArUco pose; below it marker corners are used.
        min_markers: fewest markers for the marker-corner fallback (4 points each).
        marker_refinement: OpenCV marker corner refinement (none | subpix | contour | apriltag).
            ``contour`` (line fits on the marker contour) is the default: it holds under lens
            distortion, and on synthetic renders all methods place the ChArUco corners equally well.
        outlier_px: residual (px) above which a point is removed and the pose refitted (also at least
            4x the median residual).
        min_spread_mm: the detected board points must span at least this much in their second
            principal direction (rejects nearly collinear corner sets).
        refine_markers: board-guided recovery of missed markers (OpenCV's
            ``CharucoParameters.tryRefineMarkers`` / ``ArucoDetector.refineDetectedMarkers``: markers
            the board predicts from the found ones are looked for again, with looser thresholds).
        corner_fit: refit every ChArUco corner by the edge model of :mod:`nerfpose.capture.corners`
            (window = a fixed board-frame neighbourhood, so it follows the square's size in pixels)
            instead of keeping OpenCV's ``cornerSubPix`` position.
        recover_corners: also fit the board's corners that OpenCV did not report (predicted by local
            homographies from the points found) and keep those whose fit is a clean corner of the
            expected colours, contrast and directions.
        corner_half: the corner-fit window, as a fraction of the square on each side of the corner.
        upscale_below_px: when the markers found are smaller than this (median shortest side, px) or
            fewer than 4, OpenCV's detection runs again on the image upscaled 2x (bicubic) and the
            result with more markers (then more corners) is kept (0: never).
        fit_below_px: a corner OpenCV found takes the fit's position only where its clean neighbourhood
            (the marker-free quarter square, along the most foreshortened direction, in px) is under
            this: there OpenCV's ``cornerSubPix`` window (+-5 px, ``cornerRefinementWinSize``) with 3 px
            of edge blur no longer fits inside it. Above it both place the corner equally well on
            renders, and OpenCV's is kept (``inf``: always the fit).
    """

    min_corners: int = 6
    min_markers: int = 2
    marker_refinement: str = "contour"
    outlier_px: float = 1.0
    min_spread_mm: float = 20.0
    refine_markers: bool = True
    corner_fit: bool = True
    recover_corners: bool = True
    corner_half: float = 0.22
    fit_below_px: float = 8.0
    upscale_below_px: float = 20.0


@dataclass
class FrameDetection:
    """What one frame gave. Arrays: ``charuco_ids`` (N,), ``charuco_px`` (N, 2), ``marker_ids`` (M,),
    ``marker_px`` (M, 4, 2) in pixels of the (distorted) input image; ``charuco_sym`` (N,) the
    point-symmetry defect of each ChArUco corner (see :func:`corner_symmetry`; high = partly hidden,
    shadowed or otherwise damaged corner). ``n_recovered``: ChArUco corners OpenCV did not report that
    the board-guided fit added (:mod:`nerfpose.capture.corners`); ``upscaled``: the markers came from the
    detection at twice the resolution (small markers, see ``DetectorConfig.upscale_below_px``).

    Pose fields (filled by :func:`estimate_pose`): ``cam_from_board`` (4, 4) mm or None, ``method``
    (``charuco`` | ``markers`` | None), ``rms_px`` (reprojection RMS of the points used), ``n_points``,
    ``n_outliers`` (points dropped by the PnP residual test), ``n_asymmetric`` (ChArUco corners left out
    by the symmetry test), ``rot_std_deg`` / ``trans_std_mm`` (RMS pose error predicted from the PnP
    Jacobian and the image noise ``noise_px``: the frame's own residual, pooled
    with the capture's by :func:`predict_pose_errors`), ``cov_unit`` (6, 6) the pose covariance per unit
    image noise (rvec rad, tvec mm), ``res_ssr`` / ``res_dof`` the residual sum of squares (px^2) and
    its degrees of freedom, ``reason`` (why there is no pose).
    """

    index: int
    name: str
    width: int
    height: int
    charuco_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    charuco_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    charuco_sym: np.ndarray = field(default_factory=lambda: np.zeros(0))
    marker_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    marker_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 2)))
    blur: float = 0.0
    n_recovered: int = 0
    upscaled: bool = False
    cam_from_board: np.ndarray | None = None
    method: str | None = None
    rms_px: float | None = None
    n_points: int = 0
    n_outliers: int = 0
    n_asymmetric: int = 0
    rot_std_deg: float | None = None
    trans_std_mm: float | None = None
    reason: str | None = None
    cov_unit: np.ndarray | None = None
    res_ssr: float | None = None
    res_dof: int | None = None
    noise_px: float | None = None

    @property
    def n_corners(self) -> int:
        return int(len(self.charuco_ids))

    @property
    def n_markers(self) -> int:
        return int(len(self.marker_ids))


class BoardDetector:
    """Detects one board in grey or colour images. Thread-safe (one OpenCV detector per thread)."""

    def __init__(self, spec: BoardSpec, config: DetectorConfig = DetectorConfig()) -> None:
        if config.marker_refinement not in REFINEMENTS:
            raise ValueError(f"marker_refinement must be one of {sorted(REFINEMENTS)}")
        self.spec = spec
        self.config = config
        self._local = threading.local()
        self._cv2 = cv2
        self.marker_ids_board, self.marker_obj = marker_corners_mm(spec)
        self._marker_index = {int(i): k for k, i in enumerate(self.marker_ids_board)}
        self.corner_obj = charuco_corners_mm(spec) if spec.type == "charuco" else np.zeros((0, 3))
        if spec.type == "charuco":
            from .corners import quadrant_sign

            self._quadrant = quadrant_sign(spec, self.corner_obj)

    def _detector(self):
        det = getattr(self._local, "det", None)
        if det is None:
            cv2 = self._cv2
            dp = cv2.aruco.DetectorParameters()
            dp.cornerRefinementMethod = REFINEMENTS[self.config.marker_refinement]
            board = make_cv_board(self.spec)
            if self.spec.type == "charuco":
                cp = cv2.aruco.CharucoParameters()
                cp.tryRefineMarkers = bool(self.config.refine_markers)
                det = cv2.aruco.CharucoDetector(board, cp, dp)
            else:
                det = cv2.aruco.ArucoDetector(board.getDictionary(), dp, cv2.aruco.RefineParameters())
            self._local.det = det
            self._local.board = board
        return det

    def detect(self, image: np.ndarray, index: int = 0, name: str = "") -> FrameDetection:
        """Find markers and ChArUco corners in ``image`` (H, W[, 3]) uint8 (BGR or grey); no pose yet."""
        cv2 = self._cv2
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        h, w = gray.shape[:2]
        det = FrameDetection(index=index, name=name, width=w, height=h)
        ids_c, px_c, ids_m, px_m = self._detect_cv(gray, 1)
        side = _median_side(px_m)
        if self.config.upscale_below_px > 0 and (len(ids_m) < 4 or side < self.config.upscale_below_px):
            # markers this small are near the limit of OpenCV's contour finding and bit sampling (a
            # change of grey rounding flips them): look again at twice the resolution, keep the better
            up = self._detect_cv(gray, 2)
            if (len(up[2]), len(up[0])) > (len(ids_m), len(ids_c)):
                ids_c, px_c, ids_m, px_m = up
                det.upscaled = True
        det.charuco_ids, det.charuco_px, det.marker_ids, det.marker_px = ids_c, px_c, ids_m, px_m
        if self.spec.type == "charuco" and self.config.corner_fit and (det.n_markers or det.n_corners):
            self._fit_corners(gray, det)
        if det.n_corners:
            det.charuco_sym = corner_symmetry(gray, det.charuco_px)
        det.blur = blur_measure(gray, _points_of(det))
        return det

    def _detect_cv(self, gray: np.ndarray, scale: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """OpenCV's detection on ``gray`` resized by ``scale`` (bicubic), in the input's pixels:
        (ChArUco ids (N,), corners (N, 2), marker ids (M,), marker corners (M, 4, 2)), board markers only."""
        cv2 = self._cv2
        g = gray if scale == 1 else cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
        ids_c, px_c = np.zeros(0, int), np.zeros((0, 2))
        if self.spec.type == "charuco":
            cc, ci, mc, mi = self._detector().detectBoard(g)
            if ci is not None and len(ci):
                ids_c = np.asarray(ci).ravel().astype(int)
                px_c = (np.asarray(cc, dtype=np.float64).reshape(-1, 2) + 0.5) / scale - 0.5
        else:
            ad = self._detector()
            mc, mi, rej = ad.detectMarkers(g)
            if self.config.refine_markers and mi is not None and len(mi):
                mc, mi, rej, _ = ad.refineDetectedMarkers(g, self._local.board, mc, mi, rej)
        ids_m, px_m = np.zeros(0, int), np.zeros((0, 4, 2))
        if mi is not None and len(mi):
            ids = np.asarray(mi).ravel().astype(int)
            keep = np.array([int(i) in self._marker_index for i in ids], bool)
            ids_m = ids[keep]
            px_m = (np.asarray(mc, dtype=np.float64).reshape(-1, 4, 2)[keep] + 0.5) / scale - 0.5
        return ids_c, px_c, ids_m, px_m

    def _fit_corners(self, gray: np.ndarray, det: FrameDetection) -> None:
        """Refit the found ChArUco corners (and, with ``recover_corners``, add the missed ones) in place.

        Each board corner is predicted by a local homography of the board points found within 1.6
        squares (ChArUco corners and marker corners), fitted with the corner model, and kept when the
        fit is a clean corner: converged near the prediction, the colours of the board around it, a
        contrast at least a third of the frame's median, edge directions within 12 deg of the
        prediction, a model RMS below 0.25 of the contrast. OpenCV's corners failing that keep their
        ``cornerSubPix`` position; recovered ones failing it are not added.
        """
        from .corners import apply_homography, expected_contrast_sign, fit_corners, local_homographies

        cfg = self.config
        S = float(self.spec.square_mm)
        src_mm = [self.corner_obj[det.charuco_ids, :2]]
        src_px = [det.charuco_px]
        if det.n_markers:
            k = np.array([self._marker_index[int(i)] for i in det.marker_ids])
            src_mm.append(self.marker_obj[k].reshape(-1, 3)[:, :2])
            src_px.append(det.marker_px.reshape(-1, 2))
        src_mm = np.concatenate(src_mm)
        src_px = np.concatenate(src_px)
        n_all = len(self.corner_obj)
        found = np.zeros(n_all, bool)
        found[det.charuco_ids] = True
        cand = np.arange(n_all) if cfg.recover_corners else det.charuco_ids
        H, _ = local_homographies(self.corner_obj[cand, :2], src_mm, src_px, 1.6 * S)
        valid = np.all(np.isfinite(H.reshape(len(cand), -1)), axis=1)
        cand, H = cand[valid], H[valid]
        if len(cand) == 0:
            return
        pred, J = apply_homography(H, self.corner_obj[cand, :2])
        init = pred.copy()
        pos = {int(i): k for k, i in enumerate(det.charuco_ids)}
        is_found = found[cand]
        for j in np.flatnonzero(is_found):
            init[j] = det.charuco_px[pos[int(cand[j])]]
        h, w = gray.shape[:2]
        inside = (init[:, 0] >= 2) & (init[:, 1] >= 2) & (init[:, 0] <= w - 3) & (init[:, 1] <= h - 3)
        cand, H, J, init, pred, is_found = cand[inside], H[inside], J[inside], init[inside], pred[inside], is_found[inside]
        if len(cand) == 0:
            return
        fit = fit_corners(gray, init, J, S, cfg.corner_half)
        area = np.abs(np.linalg.det(J)) * (2 * cfg.corner_half * S) ** 2
        sign = expected_contrast_sign(self._quadrant[cand], J)
        moved = np.linalg.norm(fit["px"] - init, axis=1)
        good = (fit["ok"] & (np.sign(fit["contrast"]) == sign) & (fit["n_px"] >= 0.7 * area)
                & (fit["rms"] < 0.25) & (fit["angle_deg"] < 12.0) & (fit["blur"] < 0.25 * np.sqrt(area)))
        ref = np.abs(fit["contrast"][good & is_found])
        ref = float(np.median(ref)) if len(ref) else float(np.median(np.abs(fit["contrast"][good]))) if good.any() else 0.0
        good &= np.abs(fit["contrast"]) >= ref / 3.0
        # the fit must land within a pixel (or a tenth of the square) of where it started (OpenCV's
        # corner, or the prediction): farther, it has latched onto another edge
        sq_px = np.sqrt(np.abs(np.linalg.det(J))) * S
        good &= moved < np.maximum(1.0, 0.1 * sq_px)
        clean_px = np.linalg.svd(J, compute_uv=False)[:, -1] * 0.5 * (S - self.spec.marker_mm)
        good &= ~is_found | (clean_px < cfg.fit_below_px)
        px = det.charuco_px.copy()
        for j in np.flatnonzero(good & is_found):
            px[pos[int(cand[j])]] = fit["px"][j]
        new = np.flatnonzero(good & ~is_found)
        ids = np.concatenate([det.charuco_ids, cand[new]]).astype(int)
        px = np.concatenate([px, fit["px"][new]])
        order = np.argsort(ids, kind="stable")
        det.charuco_ids, det.charuco_px = ids[order], px[order]
        det.n_recovered = len(new)


def corner_symmetry(gray: np.ndarray, corners_px: np.ndarray, rel_radius: float = 0.12,
                    max_radius: int = 8) -> np.ndarray:
    """Point-symmetry defect of chessboard corners: RMS(I(c + d) - I(c - d)) / std(I) over a small window.

    A clean chessboard corner is point-symmetric about its centre under any affine view, so the defect
    stays at the noise level; a corner partly hidden by the object, crossed by a shadow edge or spoiled
    by a reflection is not, and its sub-pixel position is biased. The window half-size is
    ``rel_radius`` x the distance to the nearest other corner (px), clipped to 2..``max_radius``, so
    that it never reaches the markers inside the white squares.

    Args:
        gray: (H, W) uint8 or float image; corners_px: (N, 2) sub-pixel corners (OpenCV pixel centres).

    Returns:
        (N,) float defects (dimensionless, about 0.03-0.1 on a clean sharp corner; compare within a capture).
    """
    pts = np.asarray(corners_px, dtype=np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return np.zeros(0)
    g = gray if gray.dtype in (np.uint8, np.float32) else gray.astype(np.float32)
    if len(pts) > 1:
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
        np.fill_diagonal(d, np.inf)
        nn = d.min(1)
    else:
        nn = np.full(1, 8.0 / rel_radius)
    rad = np.clip((rel_radius * nn).astype(int), 2, max_radius)
    out = np.empty(len(pts))
    for r in np.unique(rad):
        k = np.flatnonzero(rad == r)
        n = 2 * int(r) + 1
        P = np.stack([cv2.getRectSubPix(g, (n, n), (float(pts[j, 0]), float(pts[j, 1])), patchType=cv2.CV_32F)
                      for j in k]).reshape(len(k), n, n)
        asym = np.sqrt(np.mean((P - P[:, ::-1, ::-1]) ** 2, axis=(1, 2)))
        out[k] = asym / (P.reshape(len(k), -1).std(1) + 1e-3)
    return out


def symmetry_inliers(syms: list[np.ndarray], z: float = 3.0) -> tuple[list[np.ndarray], float]:
    """Masks of the corners whose symmetry defect is not an outlier of the capture.

    Args:
        syms: per frame (N_i,) symmetry defects.
        z: robust z-score limit: defect <= median + z x 1.4826 x MAD (over all corners).

    Returns:
        per frame (N_i,) bool masks, and the threshold used (inf when there is nothing to judge).
    """
    allv = np.concatenate([s for s in syms if len(s)]) if any(len(s) for s in syms) else np.zeros(0)
    if len(allv) < 20 or not np.isfinite(z):
        return [np.ones(len(s), bool) for s in syms], float("inf")
    med = float(np.median(allv))
    mad = 1.4826 * float(np.median(np.abs(allv - med)))
    thr = med + z * max(mad, 0.1 * med)
    return [s <= thr for s in syms], thr


def _median_side(marker_px: np.ndarray) -> float:
    """Median over markers (M, 4, 2) of their shortest side (px); 0 when there is none."""
    if len(marker_px) == 0:
        return 0.0
    sides = np.linalg.norm(marker_px - np.roll(marker_px, 1, axis=1), axis=2)
    return float(np.median(sides.min(1)))


def _points_of(det: FrameDetection) -> np.ndarray:
    return np.concatenate([det.charuco_px.reshape(-1, 2), det.marker_px.reshape(-1, 2)])


def blur_measure(gray: np.ndarray, points_px: np.ndarray | None = None) -> float:
    """Variance of the Laplacian (grey levels²) over the bounding box of ``points_px`` (N, 2) or the image.

    Higher is sharper; compare frames of one capture (it depends on the scene), not absolute values.
    """
    h, w = gray.shape[:2]
    if points_px is not None and len(points_px):
        x0, y0 = np.floor(points_px.min(0)).astype(int)
        x1, y1 = np.ceil(points_px.max(0)).astype(int) + 1
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
        if x1 - x0 >= 8 and y1 - y0 >= 8:
            gray = gray[y0:y1, x0:x1]
    return float(cv2.Laplacian(gray, cv2.CV_32F, ksize=3).var())


def board_points(det: FrameDetection, detector: BoardDetector, use: str) -> tuple[np.ndarray, np.ndarray]:
    """Matched (board points (N, 3) mm, image points (N, 2) px) of ``use`` = ``charuco`` | ``markers``."""
    if use == "charuco":
        return detector.corner_obj[det.charuco_ids], det.charuco_px.copy()
    if det.n_markers == 0:
        return np.zeros((0, 3)), np.zeros((0, 2))
    k = np.array([detector._marker_index[int(i)] for i in det.marker_ids])
    return detector.marker_obj[k].reshape(-1, 3), det.marker_px.reshape(-1, 2).copy()


def _spread_mm(obj: np.ndarray) -> float:
    if len(obj) < 3:
        return 0.0
    c = obj[:, :2] - obj[:, :2].mean(0)
    s = np.linalg.svd(c, compute_uv=False)
    return float(s[-1] / np.sqrt(len(obj)) * 2.0)  # about the half-width in the weaker direction x 2


def solve_board_pnp(obj: np.ndarray, img: np.ndarray, K: np.ndarray, dist: np.ndarray | None,
                    outlier_px: float = 1.0) -> dict | None:
    """Board pose from planar points: IPPE (both solutions), the better refined with Levenberg-Marquardt.

    Args:
        obj: (N, 3) board points (z = 0), mm; img: (N, 2) pixels; K (3, 3); dist: OpenCV distortion or None.
        outlier_px: points whose residual exceeds max(outlier_px, 4 x median) are dropped once and the
            pose refitted.

    Returns:
        dict ``cam_from_board`` (4, 4), ``rms_px``, ``residuals`` (N,) px (NaN for removed points),
        ``inliers`` (N,) bool, ``rot_std_deg``, ``trans_std_mm``; or None when no pose puts the board in
        front of the camera.
    """
    obj = np.ascontiguousarray(obj, dtype=np.float64).reshape(-1, 3)
    img = np.ascontiguousarray(img, dtype=np.float64).reshape(-1, 2)
    dist = np.zeros(5) if dist is None else np.asarray(dist, dtype=np.float64).ravel()
    K = np.asarray(K, dtype=np.float64)
    inl = np.ones(len(obj), bool)

    def fit(mask):
        o, i = obj[mask], img[mask]
        try:
            n, rvecs, tvecs, _ = cv2.solvePnPGeneric(o, i, K, dist, flags=cv2.SOLVEPNP_IPPE)
        except cv2.error:
            return None
        best = None
        for rv, tv in zip(rvecs[:n], tvecs[:n]):
            rv, tv = cv2.solvePnPRefineLM(o, i, K, dist, rv.copy(), tv.copy(),
                                          (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-10))
            R = cv2.Rodrigues(rv)[0]
            t = tv.ravel()
            if t[2] <= 0:
                continue
            proj = cv2.projectPoints(obj, rv, tv, K, dist)[0].reshape(-1, 2)
            res = np.linalg.norm(proj - img, axis=1)
            rms = float(np.sqrt(np.mean(res[mask] ** 2)))
            if best is None or rms < best[0]:
                best = (rms, R, t, rv, tv, res)
        return best

    best = fit(inl)
    if best is None:
        return None
    res = best[5]
    thr = max(outlier_px, 4.0 * float(np.median(res)))
    if len(obj) >= 8 and np.any(res > thr) and np.sum(res <= thr) >= max(6, len(obj) // 2):
        inl = res <= thr
        b2 = fit(inl)
        if b2 is not None:
            best = b2
    rms, R, t, rv, tv, res = best
    # pose covariance per unit image noise: (J^T J)^-1 of the projection's Jacobian in (rvec, tvec)
    _, J = cv2.projectPoints(obj[inl], rv, tv, K, dist)
    J = J[:, :6]
    try:
        cov_unit = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov_unit = np.full((6, 6), np.inf)
    ssr = float(np.sum(res[inl] ** 2))
    dof = int(2 * inl.sum() - 6)
    sigma = np.sqrt(ssr / dof) if dof > 0 else float("inf")
    rot_std, trans_std = pose_std(cov_unit, max(sigma, 0.02))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    res = np.where(inl, res, np.nan)
    return {"cam_from_board": T, "rms_px": rms, "residuals": res, "inliers": inl,
            "rot_std_deg": rot_std, "trans_std_mm": trans_std, "cov_unit": cov_unit, "ssr": ssr, "dof": dof}


def pose_std(cov_unit: np.ndarray, sigma_px: float) -> tuple[float, float]:
    """RMS rotation (deg) and translation (mm) error of a pose whose covariance per unit image noise is
    ``cov_unit`` (6, 6) (rvec rad, tvec mm) at ``sigma_px`` image noise per coordinate: the square roots
    of the traces of the rotation and translation blocks (the expected size of the 3D error, not one
    axis of it)."""
    if not np.all(np.isfinite(cov_unit)) or not np.isfinite(sigma_px):
        return float("inf"), float("inf")
    cov = cov_unit * sigma_px**2
    rot = float(np.degrees(np.sqrt(max(np.trace(cov[:3, :3]), 0.0))))
    tr = float(np.sqrt(max(np.trace(cov[3:, 3:]), 0.0)))
    return rot, tr


def predict_pose_errors(dets: list[FrameDetection], prior_dof: float = 10.0,
                        min_sigma_px: float = 0.02) -> list[FrameDetection]:
    """Each pose's uncertainty from its geometry and an image-noise level that pools the capture.

    A frame's own residual estimates the image noise from only ``2N - 6`` degrees of freedom (6 for 6
    corners), too few to trust alone; the capture's noise (the median over its frames of the same
    method, ChArUco or marker corners) is added as a prior worth ``prior_dof`` degrees of freedom:
    ``sigma^2 = (dof s_frame^2 + prior_dof s_capture^2) / (dof + prior_dof)``. A frame whose corners
    are worse than the capture's (a spoilt corner the outlier test kept) keeps its larger figure.

    Returns copies of ``dets`` with ``noise_px``, ``rot_std_deg`` and ``trans_std_mm`` (RMS error, see
    :func:`pose_std`) set where there is a pose.
    """
    out = []
    pooled = {}
    for m in ("charuco", "markers"):
        v = [d.res_ssr / d.res_dof for d in dets if d.method == m and d.res_dof and d.res_dof > 0]
        pooled[m] = float(np.sqrt(np.median(v))) if v else None
    for d in dets:
        if d.cam_from_board is None or d.cov_unit is None:
            out.append(d)
            continue
        s0 = pooled.get(d.method)
        dof = max(d.res_dof or 0, 0)
        s2_frame = d.res_ssr / dof if dof > 0 else 0.0
        if s0 is None:
            s2 = s2_frame
        else:
            s2 = (dof * s2_frame + prior_dof * s0**2) / (dof + prior_dof)
        sigma = max(float(np.sqrt(s2)), min_sigma_px)
        rot, tr = pose_std(d.cov_unit, sigma)
        out.append(replace(d, noise_px=sigma, rot_std_deg=rot, trans_std_mm=tr))
    return out


def estimate_pose(det: FrameDetection, detector: BoardDetector, K: np.ndarray, dist: np.ndarray | None,
                  sym_max: float | None = None) -> FrameDetection:
    """A copy of ``det`` with the board pose filled in (or ``reason`` set): ChArUco corners when there
    are enough of them, else the marker corners.

    Args:
        sym_max: ChArUco corners whose symmetry defect exceeds this are left out of the pose (when at
            least ``min_corners`` good ones remain); the capture-wide limit comes from
            :func:`symmetry_inliers`. None: every corner is used.
    """
    cfg = detector.config
    out = replace(det, cam_from_board=None, method=None, rms_px=None, n_points=0, n_outliers=0, n_asymmetric=0,
                  rot_std_deg=None, trans_std_mm=None, reason=None, cov_unit=None, res_ssr=None, res_dof=None,
                  noise_px=None)
    candidates = []
    if det.n_corners >= cfg.min_corners:
        candidates.append("charuco")
    if det.n_markers >= cfg.min_markers:
        candidates.append("markers")
    if not candidates:
        if det.n_corners == 0 and det.n_markers == 0:
            out.reason = "no_board"
        else:
            out.reason = "too_few_corners"
        return out
    for use in candidates:
        obj, img = board_points(det, detector, use)
        n_asym = 0
        if use == "charuco" and sym_max is not None and len(det.charuco_sym) == len(obj):
            good = det.charuco_sym <= sym_max
            if good.sum() >= cfg.min_corners and not good.all() and _spread_mm(obj[good]) >= cfg.min_spread_mm:
                obj, img, n_asym = obj[good], img[good], int((~good).sum())
        if _spread_mm(obj) < cfg.min_spread_mm:
            out.reason = "degenerate_corners"
            continue
        sol = solve_board_pnp(obj, img, K, dist, cfg.outlier_px)
        if sol is None:
            out.reason = "pnp_failed"
            continue
        out.cam_from_board = sol["cam_from_board"]
        out.method = use
        out.rms_px = sol["rms_px"]
        out.n_points = int(sol["inliers"].sum())
        out.n_outliers = int((~sol["inliers"]).sum())
        out.n_asymmetric = n_asym
        out.rot_std_deg = sol["rot_std_deg"]
        out.trans_std_mm = sol["trans_std_mm"]
        out.cov_unit = sol["cov_unit"]
        out.res_ssr = sol["ssr"]
        out.res_dof = sol["dof"]
        out.noise_px = float(np.sqrt(sol["ssr"] / sol["dof"])) if sol["dof"] > 0 else None
        out.reason = None
        return out
    return out


def detect_frames(frames: Iterable[tuple[int, str, Callable[[], np.ndarray | None]]], detector: BoardDetector,
                  workers: int = 2, progress: Callable[[int], None] | None = None) -> list[FrameDetection]:
    """Detect the board in many frames in parallel (threads; reading included).

    Args:
        frames: (index, name, load) triples; ``load()`` returns the image (H, W[, 3]) uint8 BGR/grey or
            None when the frame cannot be read (it is then marked ``reason = "unreadable"``).
        workers: threads (OpenCV releases the GIL, so 2 threads use 2 cores).
        progress: called with 1 per finished frame (e.g. a tqdm ``update``).

    Returns:
        FrameDetection per frame, in input order (no poses yet: see :func:`estimate_pose`).
    """

    def one(item):
        index, name, load = item
        try:
            im = load()
        except Exception as e:  # a decoder error on one frame must not stop the capture
            log.warning("frame %s: %s", name, e)
            im = None
        if im is None or im.size == 0:
            return FrameDetection(index=index, name=name, width=0, height=0, reason="unreadable")
        return detector.detect(im, index, name)

    out: list[FrameDetection] = []
    if workers <= 1:
        for item in frames:
            out.append(one(item))
            if progress:
                progress(1)
        return out
    with ThreadPoolExecutor(max_workers=workers) as ex:
        pending = []
        for item in frames:
            pending.append(ex.submit(one, item))
            # bound the queue so that a long video does not hold every frame in memory
            while len(pending) - len(out) > 4 * workers:
                out.append(pending[len(out)].result())
                if progress:
                    progress(1)
        for f in pending[len(out):]:
            out.append(f.result())
            if progress:
                progress(1)
    return out
