"""MSSD, the Maximum Symmetry-aware Surface Distance (BOP19; spec section 5.1)."""

from __future__ import annotations

import numpy as np

from nerfpose.bop_eval.errors._common import DENSE_MAX_SYM, as_poses, chunks, min_sym_max_pts, probe_points
from nerfpose.errors import check_shape

#: Inputs (mm, rotation entries) below this magnitude cannot overflow float64 in the squared distances.
_SAFE_MAGNITUDE = 1e100


def mssd(R_e: np.ndarray, t_e: np.ndarray, R_g: np.ndarray, t_g: np.ndarray, pts: np.ndarray,
         sym_R: np.ndarray | None = None, sym_t: np.ndarray | None = None,
         diameter: float | None = None) -> np.ndarray:
    """MSSD of pose pairs: ``min_S max_p ||(R_e p + t_e) - (R_g R_s p + R_g t_s + t_g)||``.

    Evaluated as ``sqrt(min_S max_p |A_s p + b_s|^2)`` with ``A_s = R_e - R_g R_s`` and ``b_s = t_e -
    (R_g t_s + t_g)`` per (pair, symmetry), float64. With up to ``DENSE_MAX_SYM`` symmetries every
    (symmetry, point) is evaluated (batched matmul). With more, each point's squared distance is
    computed by element-wise operations in a fixed order and the min over symmetries is pruned
    exactly (:func:`nerfpose.bop_eval.errors._common.min_sym_max_pts`: symmetries whose lower bound
    from a few extreme points cannot undercut the best full max are skipped), so the value equals
    the dense evaluation of that formula to the bit.

    Args:
        R_e, R_g: (..., 3, 3) estimated / GT rotations ``cam_from_obj``.
        t_e, t_g: (..., 3) translations, mm.
        pts: (N, 3) model points, mm. The max over points of this convex distance is attained on
            the convex hull, so passing only hull vertices gives the same value.
        sym_R, sym_t: (S, 3, 3), (S, 3) mm symmetry transformations (identity included); None = identity.
        diameter: if given, pairs with ``||t_e - t_g|| >= diameter`` (or NaN) get ``+inf`` without
            computing (the BOP toolkit's shortcut, on the raw translations).

    Returns:
        (...,) MSSD in mm (NaN where a pose has NaN and the shortcut does not apply).
    """
    R_e, t_e, lead = as_poses(R_e, t_e, "e")
    R_g, t_g, _ = as_poses(R_g, t_g, "g")
    pts = np.asarray(pts, dtype=np.float64)
    check_shape("pts", pts, (None, 3))
    if sym_R is None:
        sym_R, sym_t = np.eye(3)[None], np.zeros((1, 3))
    out = np.full(len(R_e), np.inf)
    todo = np.ones(len(R_e), bool)
    if diameter is not None:
        todo = np.linalg.norm(t_e - t_g, axis=-1) < diameter  # NaN -> False -> inf
    idx = np.flatnonzero(todo)
    if len(idx) == 0:
        return out.reshape(lead)
    # A = R_e - R_g R_s, b = t_e - (R_g t_s + t_g):  e(p) = ||A p + b||; (P, S, 3, 3), (P, S, 3).
    A = R_e[idx, None] - np.einsum("pij,sjk->psik", R_g[idx], sym_R)
    b = t_e[idx, None] - (np.einsum("pij,sj->psi", R_g[idx], sym_t) + t_g[idx, None])
    S = len(sym_R)
    if S <= DENSE_MAX_SYM:
        ptsT = pts.T
        for sl in chunks(len(idx), S * len(pts) * 3):
            d = A[sl] @ ptsT + b[sl, :, :, None]                                   # (P, S, 3, N)
            out[idx[sl]] = np.sqrt(np.einsum("psin,psin->psn", d, d).max(axis=-1).min(axis=-1))
        return out.reshape(lead)
    X, Y, Z = (np.ascontiguousarray(pts[:, i]) for i in range(3))
    A2 = A.reshape(-1, 3, 3)
    b2 = b.reshape(-1, 3)

    def sq_block(k, s, p):
        r = k * S + s
        x, y, z = X[p], Y[p], Z[p]
        acc = None
        for i in range(3):
            d = A2[r, i, 0, None] * x
            d += A2[r, i, 1, None] * y
            d += A2[r, i, 2, None] * z
            d += b2[r, i, None]
            d *= d
            acc = d if acc is None else (acc + d)
        return acc

    big = max(np.abs(pts).max(initial=0.0), 1.0)
    safe = (np.isfinite(A).all(axis=(1, 2, 3)) & np.isfinite(b).all(axis=(1, 2))
            & (np.abs(A).max(axis=(1, 2, 3)) < _SAFE_MAGNITUDE) & (np.abs(b).max(axis=(1, 2)) < _SAFE_MAGNITUDE)
            & (big < _SAFE_MAGNITUDE))
    sq = min_sym_max_pts(len(idx), S, len(pts), sq_block, probe_points(pts), safe)
    out[idx] = np.sqrt(sq)
    return out.reshape(lead)
