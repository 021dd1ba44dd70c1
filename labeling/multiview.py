"""Multi-view refinement of per-frame masks with known cameras (no board needed).

The masks (e.g. from GrabCut) are carved into a tolerant visual hull (one view may disagree), the
hull is rendered back into every view, and GrabCut refines each outline seeded by that projection.
This is what makes masks of one object agree across views; it needs only calibrated cameras.
"""

from __future__ import annotations

import numpy as np

from nerfpose.errors import InputError
from nerfpose.labeling.grabcut import grabcut_refine
from nerfpose.labeling.hull import HullProjector, visual_hull
from nerfpose.metrics import mask_iou


def multiview_refine(images, im_ids: list[int], K: np.ndarray, cam_from_world: np.ndarray,
                     masks: dict[int, np.ndarray], tolerance: float | None = None, n_voxels: int = 1_000_000,
                     bounds: tuple[np.ndarray, np.ndarray] | None = None, refine: bool = True, progress=None):
    """Refined masks {im_id: (H, W) bool} and each view's consistency (IoU of its own mask with the hull).

    Args:
        images: function im_id -> (H, W, 3) uint8 RGB.
        K: (V, 3, 3); cam_from_world: (V, 4, 4) in the order of ``im_ids``.
        masks: {im_id: (H, W) bool} first masks.
        tolerance: fraction of views that may disagree (default: one view when there are 6 or more).
        bounds: world box (lo, hi) of the object (default: from the cameras' rays through the masks).
        refine: GrabCut on the projected hull's outline (else the projection itself).
    """
    wrap = progress or (lambda it, **kw: it)
    M = np.stack([masks[i] for i in im_ids])
    H, W = M.shape[1:]
    lo, hi = bounds if bounds is not None else frustum_box(K, cam_from_world, M)
    tol = (1.0 / len(im_ids) + 1e-6 if len(im_ids) >= 6 else 0.0) if tolerance is None else tolerance
    hull = visual_hull(M, K, cam_from_world, lo, hi, n_voxels=n_voxels, tolerance=tol)
    proj = HullProjector(hull)
    out, cons = {}, {}
    for k, i in enumerate(wrap(im_ids, desc="multi-view refinement")):
        P = proj.mask(K[k], cam_from_world[k], W, H)
        cons[i] = mask_iou(P, masks[i])
        out[i] = grabcut_refine(images(i), P, band_px=max(3.0, 0.006 * max(W, H))) if refine else P
    return out, cons


def frustum_box(K: np.ndarray, cam_from_world: np.ndarray, masks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A world box (lo, hi) (3,) around the point where the rays through the masks' centroids meet
    (least squares), with a half-size of 0.75 x the median camera distance to it."""
    T = cam_from_world
    C = np.stack([-t[:3, :3].T @ t[:3, 3] for t in T])
    rays = []
    for k in range(len(T)):
        ys, xs = np.nonzero(masks[k])
        if len(xs) == 0:
            continue
        d = np.linalg.inv(K[k]) @ np.array([xs.mean(), ys.mean(), 1.0])
        rays.append((C[k], T[k][:3, :3].T @ (d / np.linalg.norm(d))))
    if len(rays) < 2:
        raise InputError("need at least two non-empty masks for the multi-view refinement")
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for c, d in rays:
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c
    centre = np.linalg.solve(A, b)
    r = 0.75 * float(np.median(np.linalg.norm(C - centre, axis=1)))
    return centre - r, centre + r
