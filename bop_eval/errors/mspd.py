"""MSPD, the Maximum Symmetry-aware Projection Distance (BOP19; spec section 5.2)."""

from __future__ import annotations

import numpy as np

from nerfpose.bop_eval.errors._common import DENSE_MAX_SYM, as_poses, chunks, min_sym_max_pts, probe_points
from nerfpose.errors import check_shape

_SAFE_MAGNITUDE = 1e100


def mspd(R_e: np.ndarray, t_e: np.ndarray, R_g: np.ndarray, t_g: np.ndarray, K: np.ndarray,
         pts: np.ndarray, sym_R: np.ndarray | None = None, sym_t: np.ndarray | None = None) -> np.ndarray:
    """MSPD of pose pairs: ``min_S max_p ||proj(R_e p + t_e) - proj(R_g R_s p + R_g t_s + t_g)||``.

    ``proj(x) = (K x)[:2] / (K x)[2]``, with no check for points behind the camera (as the toolkit).
    No shortcut: far-away estimates get their real, large value; NaN poses give NaN.

    Evaluated in float64. With up to ``DENSE_MAX_SYM`` symmetries every (symmetry, point) is evaluated
    (batched matmul). With more: per (pair, symmetry) ``M = K R_g R_s``, ``c = K (R_g t_s + t_g)`` (and
    ``K R_e``, ``K t_e``), then per point ``x_i = M_i0 p_x + M_i1 p_y + M_i2 p_z + c_i`` and ``u = x_0 /
    x_2``, ``v = x_1 / x_2`` by element-wise operations in a fixed order, and the min over symmetries
    pruned exactly (:func:`nerfpose.bop_eval.errors._common.min_sym_max_pts`), so the value equals the
    dense evaluation of that formula to the bit. Pairs where a GT-side point could reach the camera
    plane (a division by ~0) or any input is not finite are evaluated densely.

    Args:
        R_e, R_g: (..., 3, 3) rotations ``cam_from_obj``. t_e, t_g: (..., 3) mm.
        K: (3, 3) or (..., 3, 3) intrinsics (per pair).
        pts: (N, 3) model points, mm.
        sym_R, sym_t: (S, 3, 3), (S, 3) mm symmetries (identity included); None = identity.

    Returns:
        (...,) MSPD in pixels (of the image K belongs to; BOP scoring rescales by 640 / width).
    """
    R_e, t_e, lead = as_poses(R_e, t_e, "e")
    R_g, t_g, _ = as_poses(R_g, t_g, "g")
    pts = np.asarray(pts, dtype=np.float64)
    check_shape("pts", pts, (None, 3))
    K = np.asarray(K, dtype=np.float64)
    check_shape("K", K, (..., 3, 3))
    K = np.broadcast_to(K, lead + (3, 3)).reshape(-1, 3, 3)
    if sym_R is None:
        sym_R, sym_t = np.eye(3)[None], np.zeros((1, 3))
    sym_R = np.asarray(sym_R, dtype=np.float64)
    sym_t = np.asarray(sym_t, dtype=np.float64)
    S, N, P = len(sym_R), len(pts), len(R_e)
    out = np.empty(P)
    if P == 0:
        return out.reshape(lead)
    if S <= DENSE_MAX_SYM:
        ptsT = pts.T
        for sl in chunks(P, (S + 1) * N * 3):
            Kc = K[sl]
            xe = (Kc @ R_e[sl]) @ ptsT + (Kc @ t_e[sl, :, None])                 # (P, 3, N)
            ue_ = xe[:, :2] / xe[:, 2:3]
            Rgs = np.einsum("pij,sjk->psik", R_g[sl], sym_R)                       # (P, S, 3, 3)
            tgs = np.einsum("pij,sj->psi", R_g[sl], sym_t) + t_g[sl, None]         # (P, S, 3)
            xg = (Kc[:, None] @ Rgs) @ ptsT + (Kc[:, None] @ tgs[..., None])       # (P, S, 3, N)
            d = ue_[:, None] - xg[:, :, :2] / xg[:, :, 2:3]                        # (P, S, 2, N)
            out[sl] = np.sqrt(np.einsum("psin,psin->psn", d, d).max(axis=-1).min(axis=-1))
        return out.reshape(lead)
    X, Y, Z = (np.ascontiguousarray(pts[:, i]) for i in range(3))

    def project(M, c, x, y, z):
        """(C, 3, 3), (C, 3), points (Q,) -> u, v (C, Q), element-wise."""
        w = [None, None, None]
        for i in range(3):
            a = M[:, i, 0, None] * x
            a += M[:, i, 1, None] * y
            a += M[:, i, 2, None] * z
            a += c[:, i, None]
            w[i] = a
        w[0] /= w[2]
        w[1] /= w[2]
        return w[0], w[1]

    # Estimate side, every point once per pair: (P, N).
    Me = K @ R_e
    ce = (K @ t_e[:, :, None])[..., 0]
    ue = np.empty((P, N))
    ve = np.empty((P, N))
    for sl in chunks(P, N * 3):
        ue[sl], ve[sl] = project(Me[sl], ce[sl], X, Y, Z)
    # GT side per (pair, symmetry): (P, S, 3, 3), (P, S, 3).
    Rgs = np.einsum("pij,sjk->psik", R_g, sym_R)
    tgs = np.einsum("pij,sj->psi", R_g, sym_t) + t_g[:, None]
    Mg = (K[:, None] @ Rgs).reshape(-1, 3, 3)
    cg = (K[:, None] @ tgs[..., None])[..., 0].reshape(-1, 3)

    def sq_block(k, s, p):
        u, v = project(Mg[k * S + s], cg[k * S + s], X[p], Y[p], Z[p])
        if isinstance(p, slice):
            du, dv = ue[k], ve[k]
        else:
            du, dv = ue[k[:, None], p[None, :]], ve[k[:, None], p[None, :]]
        du -= u
        dv -= v
        du *= du
        dv *= dv
        du += dv
        return du

    # Safe pairs: finite inputs of bounded size, every estimate-side value finite, and every GT-side
    # point in front of the camera plane by a margin (z = (K row 3) (R_g (R_s p + t_s) + t_g), with
    # |R_s p + t_s| <= max|p| + max|t_s|), so that no element can be NaN.
    rho = float(np.sqrt((pts ** 2).sum(axis=1)).max() + np.sqrt((sym_t ** 2).sum(axis=1)).max())
    k3 = K[:, 2]
    zc = np.einsum("pj,pj->p", k3, t_g)
    zr = np.sqrt((np.einsum("pj,pji->pi", k3, R_g) ** 2).sum(axis=1)) * rho
    safe = (np.isfinite(ue).all(axis=1) & np.isfinite(ve).all(axis=1)
            & np.isfinite(Mg).reshape(P, -1).all(axis=1) & np.isfinite(cg).reshape(P, -1).all(axis=1)
            & (np.abs(Mg).reshape(P, -1).max(axis=1) < _SAFE_MAGNITUDE)
            & (np.abs(cg).reshape(P, -1).max(axis=1) < _SAFE_MAGNITUDE)
            & (zc - zr > 1e-6 * (1.0 + np.abs(zc) + zr)))
    sq = min_sym_max_pts(P, S, N, sq_block, probe_points(pts), safe)
    out[:] = np.sqrt(sq)
    return out.reshape(lead)
