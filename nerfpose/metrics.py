"""Accuracy measures shared by the demo, the benchmarks and the tests: mask IoU, pose errors, box errors.

One definition of each, so that a figure in ``benchmarks/RESULTS.md``, a demo report and a test's
threshold measure the same thing. Pure numpy (scipy for ADD-S); masks are bool (H, W), poses 4x4
``b_from_a`` or (R (3, 3), t (3,)) in mm, angles in degrees, boxes BOP ``(x, y, w, h)`` px.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from nerfpose.datasets.bop_io import mask_bbox
from nerfpose.geometry import rotation_angle_deg


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two masks (H, W), nonzero = inside; 1.0 when both are empty (nothing to miss)."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    u = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / u) if u else 1.0


def box_edge_errors(mask: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Signed error (4,) px of the BOP box edges (left ``x``, top ``y``, right ``x + w``, bottom ``y + h``,
    :func:`nerfpose.datasets.bop_io.mask_bbox`) of ``mask`` against those of ``gt`` (both bool (H, W));
    + = the mask reaches right of / below the GT edge. Edges, not box IoU: a label's error is usually
    one side (a shadow, a cut tip), and an IoU hides which."""
    (x, y, w, h), (gx, gy, gw, gh) = mask_bbox(mask), mask_bbox(gt)
    return np.array([x - gx, y - gy, x + w - gx - gw, y + h - gy - gh], float)


@dataclass(frozen=True)
class CameraPoseErrors:
    """Per-frame errors of estimated camera poses against GT, frames in the estimate's order."""

    ids: list[int]
    rot_deg: np.ndarray
    """(N,) rotation error, deg: angle of ``R_est R_gt^T``."""
    t_mm: np.ndarray
    """(N,) ``|t_est - t_gt|`` of ``cam_from_world``, mm (the world origin as the camera sees it)."""
    centre_mm: np.ndarray
    """(N,) distance between the camera centres in the world frame, mm."""


def camera_pose_errors(est: Mapping[int, np.ndarray], gt: Mapping[int, np.ndarray]) -> CameraPoseErrors:
    """Errors of ``est`` (image id -> 4x4 ``cam_from_world``, mm) against ``gt`` on the ids both hold.

    Raw errors, no alignment: both must share the world frame (the board's, for a board capture)."""
    ids = [i for i in est if i in gt]
    E = [np.asarray(est[i], float) for i in ids]
    G = [np.asarray(gt[i], float) for i in ids]
    rot = np.array([rotation_angle_deg(e[:3, :3], g[:3, :3]) for e, g in zip(E, G)])
    tr = np.array([np.linalg.norm(e[:3, 3] - g[:3, 3]) for e, g in zip(E, G)])
    centre = np.array([np.linalg.norm(-e[:3, :3].T @ e[:3, 3] + g[:3, :3].T @ g[:3, 3]) for e, g in zip(E, G)])
    return CameraPoseErrors(ids=ids, rot_deg=rot, t_mm=tr, centre_mm=centre)


def add_error(R_est, t_est, R_gt, t_gt, pts) -> float:
    """ADD (mm): mean distance of model points ``pts`` (N, 3) mm under the two object poses
    (R (3, 3), t (3,) mm, ``cam_from_obj``)."""
    pe = pts @ np.asarray(R_est).T + np.asarray(t_est).reshape(3)
    pg = pts @ np.asarray(R_gt).T + np.asarray(t_gt).reshape(3)
    return float(np.linalg.norm(pe - pg, axis=1).mean())


def adi_error(R_est, t_est, R_gt, t_gt, pts) -> float:
    """ADD-S / ADI (mm): mean distance of each GT-posed point to the closest estimate-posed point
    (symmetric objects, whose symmetric poses ADD would count as errors)."""
    from scipy.spatial import cKDTree

    pe = pts @ np.asarray(R_est).T + np.asarray(t_est).reshape(3)
    pg = pts @ np.asarray(R_gt).T + np.asarray(t_gt).reshape(3)
    d, _ = cKDTree(pe).query(pg, k=1)
    return float(d.mean())
