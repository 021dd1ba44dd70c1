"""Which frames to keep: drop reasons, near-duplicate poses, even coverage of the view sphere.

Every frame gets either ``None`` (kept) or one reason string:

=====================  ==========================================================================
``unreadable``         the image could not be decoded
``no_board``           no marker of the board's dictionary was found
``too_few_corners``    markers seen, but fewer ChArUco corners / markers than a pose needs
``degenerate_corners`` the points found lie nearly on a line
``pnp_failed``         no pose puts the board in front of the camera
``high_rms``           the pose's reprojection RMS exceeds ``max_rms_px``
``blur``               the Laplacian variance is below ``blur_rel`` x the capture's median
``pose_uncertain``     the pose's predicted error (``n_sigma`` x its predicted RMS error) exceeds
                       ``max_rot_err_deg`` or ``max_trans_err_mm``
``duplicate``          within ``dup_deg`` and ``dup_mm`` of an earlier kept frame
``not_selected``       more frames than ``max_frames``: left out by the view-sphere coverage
=====================  ==========================================================================
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nerfpose.geometry import invert_T, rotation_angle_deg

from .detect import FrameDetection


@dataclass(frozen=True)
class SelectConfig:
    """Frame selection thresholds (see the module docstring).

    The keep rule rests on each pose's predicted accuracy (:func:`nerfpose.capture.detect.predict_pose_errors`:
    the PnP covariance at the capture's image noise): a frame is kept when ``n_sigma`` x its predicted
    RMS rotation / translation error is within ``max_rot_err_deg`` / ``max_trans_err_mm``, however
    many corners gave it. The bounds are what the later stages need of a pose (0.5 deg is the
    worst-kept-frame goal of the capture benchmark).
    """

    max_rms_px: float = 1.0
    blur_rel: float = 0.35
    max_rot_err_deg: float = 0.5
    max_trans_err_mm: float = 3.0
    n_sigma: float = 3.0
    dup_deg: float = 1.0
    dup_mm: float = 5.0
    max_frames: int | None = None


def camera_centres(cam_from_board: np.ndarray) -> np.ndarray:
    """Camera centres (N, 3) in the board frame (mm) of poses (N, 4, 4)."""
    return invert_T(cam_from_board)[..., :3, 3]


def quality_reasons(dets: list[FrameDetection], cfg: SelectConfig) -> list[str | None]:
    """Per-frame reason from detection, RMS, blur and pose uncertainty (None: still in)."""
    reasons: list[str | None] = [d.reason if d.cam_from_board is None else None for d in dets]
    for i, d in enumerate(dets):
        if reasons[i] is None and d.cam_from_board is None:
            reasons[i] = "no_board"
    blurs = np.array([d.blur for d, r in zip(dets, reasons) if r is None])
    med_blur = float(np.median(blurs)) if len(blurs) else 0.0
    for i, d in enumerate(dets):
        if reasons[i] is not None:
            continue
        if d.rms_px is not None and d.rms_px > cfg.max_rms_px:
            reasons[i] = "high_rms"
        elif med_blur > 0 and d.blur < cfg.blur_rel * med_blur:
            reasons[i] = "blur"
        elif not pose_within_bounds(d, cfg):
            reasons[i] = "pose_uncertain"
    return reasons


def predicted_errors(d: FrameDetection, cfg: SelectConfig) -> tuple[float | None, float | None]:
    """(rotation deg, translation mm) error bound predicted for a pose: ``n_sigma`` x its RMS error."""
    rot = None if d.rot_std_deg is None else cfg.n_sigma * d.rot_std_deg
    tr = None if d.trans_std_mm is None else cfg.n_sigma * d.trans_std_mm
    return rot, tr


def pose_within_bounds(d: FrameDetection, cfg: SelectConfig) -> bool:
    rot, tr = predicted_errors(d, cfg)
    return (rot is None or rot <= cfg.max_rot_err_deg) and (tr is None or tr <= cfg.max_trans_err_mm)


def why_dropped(d: FrameDetection, reason: str | None, cfg: SelectConfig, med_blur: float | None = None) -> str | None:
    """One sentence for the report: why this frame was dropped (None when kept)."""
    if reason is None:
        return None
    seen = f"{d.n_markers} markers, {d.n_corners} ChArUco corners ({d.n_recovered} recovered by the board fit)"
    rot, tr = predicted_errors(d, cfg)
    if reason == "pose_uncertain":
        how = "ChArUco corners" if d.method == "charuco" else "marker corners"
        return (f"predicted error {rot:.3f} deg / {tr:.2f} mm ({cfg.n_sigma:g} sigma, image noise "
                f"{d.noise_px:.3f} px, {d.n_points} {how}) exceeds the bound {cfg.max_rot_err_deg:g} deg / "
                f"{cfg.max_trans_err_mm:g} mm; {seen}")
    if reason == "high_rms":
        return f"reprojection RMS {d.rms_px:.3f} px > {cfg.max_rms_px:g} px: the points do not fit one board pose; {seen}"
    if reason == "blur":
        ref = "" if med_blur is None else f" < {cfg.blur_rel:g} x the capture's median {med_blur:.1f}"
        return f"blurred: Laplacian variance {d.blur:.1f}{ref}"
    if reason == "duplicate":
        return f"within {cfg.dup_deg:g} deg and {cfg.dup_mm:g} mm of an earlier kept frame"
    if reason == "not_selected":
        return "more frames than --max-frames: left out by the view-sphere coverage"
    if reason == "unreadable":
        return "the image could not be decoded"
    if reason == "no_board":
        return "no marker of the board's dictionary was found"
    if reason == "too_few_corners":
        return f"too few points for a pose: {seen}"
    if reason == "degenerate_corners":
        return f"the points found lie nearly on a line: {seen}"
    if reason == "pnp_failed":
        return f"no pose puts the board in front of the camera: {seen}"
    return f"{reason}: {seen}"


def drop_duplicates(cam_from_board: np.ndarray, dup_deg: float, dup_mm: float) -> np.ndarray:
    """Greedy in order: keep a pose unless an earlier kept one is within ``dup_deg`` and ``dup_mm``.

    Args:
        cam_from_board: (N, 4, 4) poses, mm.

    Returns:
        (N,) bool, True = kept.
    """
    n = len(cam_from_board)
    keep = np.zeros(n, bool)
    if n == 0:
        return keep
    R = cam_from_board[:, :3, :3]
    c = camera_centres(cam_from_board)
    kept_idx: list[int] = []
    for i in range(n):
        if kept_idx:
            k = np.array(kept_idx)
            ang = rotation_angle_deg(R[k], R[i][None])
            dd = np.linalg.norm(c[k] - c[i], axis=1)
            if np.any((ang < dup_deg) & (dd < dup_mm)):
                continue
        keep[i] = True
        kept_idx.append(i)
    return keep


def cover_view_sphere(directions: np.ndarray, n: int, first: int = 0) -> np.ndarray:
    """Farthest-point sampling of ``n`` of the unit view directions (N, 3): indices (n,) in pick order.

    The first pick is ``first``; each next one is the direction farthest (in angle) from those picked.
    """
    directions = np.asarray(directions, dtype=np.float64)
    N = len(directions)
    if n >= N:
        return np.arange(N)
    picked = [first]
    dmin = np.arccos(np.clip(directions @ directions[first], -1, 1))
    for _ in range(n - 1):
        j = int(np.argmax(dmin))
        picked.append(j)
        dmin = np.minimum(dmin, np.arccos(np.clip(directions @ directions[j], -1, 1)))
    return np.array(picked)


def select_frames(dets: list[FrameDetection], centre_mm: np.ndarray, cfg: SelectConfig = SelectConfig()) -> list[str | None]:
    """Reason per frame (None = kept) after quality checks, near-duplicates and view-sphere coverage.

    Args:
        dets: detections with poses (:func:`nerfpose.capture.detect.estimate_pose`).
        centre_mm: (3,) the point the view directions are measured from (the board centre), mm.
    """
    reasons = quality_reasons(dets, cfg)
    cand = [i for i, r in enumerate(reasons) if r is None]
    if not cand:
        return reasons
    T = np.stack([dets[i].cam_from_board for i in cand])
    keep = drop_duplicates(T, cfg.dup_deg, cfg.dup_mm)
    for i, k in zip(cand, keep):
        if not k:
            reasons[i] = "duplicate"
    cand = [i for i, k in zip(cand, keep) if k]
    if cfg.max_frames is not None and len(cand) > cfg.max_frames:
        c = camera_centres(np.stack([dets[i].cam_from_board for i in cand])) - np.asarray(centre_mm)
        dirs = c / np.linalg.norm(c, axis=1, keepdims=True)
        unc = np.array([dets[i].rot_std_deg or 0.0 for i in cand])
        picked = set(cover_view_sphere(dirs, cfg.max_frames, first=int(np.argmin(unc))).tolist())
        for j, i in enumerate(cand):
            if j not in picked:
                reasons[i] = "not_selected"
    return reasons
