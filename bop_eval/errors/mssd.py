"""MSSD, the Maximum Symmetry-aware Surface Distance (BOP19; spec section 5.1)."""

from __future__ import annotations

import numpy as np

from nerfpose.bop_eval.errors._common import (
    DENSE_MAX_SYM,
    U64,
    as_poses,
    filtered_max,
    min_sym_max_pts,
    probe_points,
)
from nerfpose.errors import check_shape

#: Inputs (mm, rotation entries) below this magnitude cannot overflow float64 in the squared distances.
_SAFE_MAGNITUDE = 1e100


def mssd(R_e: np.ndarray, t_e: np.ndarray, R_g: np.ndarray, t_g: np.ndarray, pts: np.ndarray,
         sym_R: np.ndarray | None = None, sym_t: np.ndarray | None = None,
         diameter: float | None = None) -> np.ndarray:
    """MSSD of pose pairs: ``min_S max_p ||(R_e p + t_e) - (R_g R_s p + R_g t_s + t_g)||``.

    Evaluated as ``sqrt(min_S max_p |A_s p + b_s|^2)`` with ``A_s = R_e - R_g R_s`` and ``b_s = t_e -
    (R_g t_s + t_g)`` per (pair, symmetry), float64, each point's squared distance by element-wise
    operations in a fixed order; the value equals the dense evaluation of that formula to the bit.
    With up to ``DENSE_MAX_SYM`` symmetries the max over points is found by a matrix-product
    approximation with a rigorous error bound, and only the points that can be the max are evaluated
    exactly (:func:`nerfpose.bop_eval.errors._common.filtered_max`). With more, the min over
    symmetries is pruned exactly (:func:`nerfpose.bop_eval.errors._common.min_sym_max_pts`: symmetries
    whose lower bound from a few extreme points cannot undercut the best full max are skipped).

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
    big = max(np.abs(pts).max(initial=0.0), 1.0)
    safe = (np.isfinite(A).all(axis=(1, 2, 3)) & np.isfinite(b).all(axis=(1, 2))
            & (np.abs(A).max(axis=(1, 2, 3)) < _SAFE_MAGNITUDE) & (np.abs(b).max(axis=(1, 2)) < _SAFE_MAGNITUDE)
            & (big < _SAFE_MAGNITUDE))
    if S <= DENSE_MAX_SYM:
        sq = _filtered_sq(A.reshape(-1, 3, 3), b.reshape(-1, 3), pts, np.repeat(safe, S))
        out[idx] = np.sqrt(sq.reshape(len(idx), S).min(axis=1))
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

    sq = min_sym_max_pts(len(idx), S, len(pts), sq_block, probe_points(pts), safe)
    out[idx] = np.sqrt(sq)
    return out.reshape(lead)


def _filtered_sq(A: np.ndarray, b: np.ndarray, pts: np.ndarray, safe: np.ndarray) -> np.ndarray:
    """``max_p |A_r p + b_r|^2`` for rows ``r`` (A (R, 3, 3), b (R, 3)), to the bit of the element-wise
    formula (``d_i = A_i0 x + A_i1 y + A_i2 z + b_i`` left to right, then ``d_0^2 + d_1^2 + d_2^2``), via
    :func:`nerfpose.bop_eval.errors._common.filtered_max`.

    The approximation is the same square expanded as a quadratic form of the point, one matrix
    product per block: ``p^T (A^T A) p + 2 (A^T b) . p + b . b`` with the features ``x^2, y^2, z^2,
    2xy, 2xz, 2yz, 2x, 2y, 2z, 1``. With ``s_i = sum_k |A_ik| max|p_k| + |b_i|`` and ``scale = (sum_i
    s_i)^2`` (which bounds the sum of the absolute values of every term of both forms), the rounding
    of either form is below ``16 u scale`` (u = 2**-53: at most 14 roundings in a chain); ``eps`` is
    taken 4 times larger than the sum of the two.
    """
    R = len(A)
    X, Y, Z = (np.ascontiguousarray(pts[:, i]) for i in range(3))
    rho = np.abs(pts).max(axis=0)
    with np.errstate(all="ignore"):
        s = np.abs(A) @ rho + np.abs(b)
        scale = s.sum(axis=1) ** 2
        M = np.einsum("rki,rkj->rij", A, A)
        q = np.einsum("rki,rk->ri", A, b)
        C = np.stack([M[:, 0, 0], M[:, 1, 1], M[:, 2, 2], M[:, 0, 1], M[:, 0, 2], M[:, 1, 2],
                      q[:, 0], q[:, 1], q[:, 2], np.einsum("ri,ri->r", b, b)], axis=1)
    F = np.stack([X * X, Y * Y, Z * Z, 2 * X * Y, 2 * X * Z, 2 * Y * Z, 2 * X, 2 * Y, 2 * Z, np.ones_like(X)])
    eps = 128.0 * U64 * scale
    safe = safe & np.isfinite(C).all(axis=1) & np.isfinite(eps) & (scale < 1e300)

    def approx_block(rows):
        return C[rows] @ F

    def exact_at(r, p):
        x, y, z = X[p], Y[p], Z[p]
        acc = None
        for i in range(3):
            d = A[r, i, 0] * x
            d += A[r, i, 1] * y
            d += A[r, i, 2] * z
            d += b[r, i]
            d *= d
            acc = d if acc is None else (acc + d)
        return acc

    # A = 0 (an estimate equal to its GT's symmetric pose to the bit): every point gives d_i = b_i exactly.
    return filtered_max(R, len(pts), approx_block, exact_at, eps, safe, constant=~A.reshape(R, -1).any(axis=1))
