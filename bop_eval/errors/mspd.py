"""MSPD, the Maximum Symmetry-aware Projection Distance (BOP19; spec section 5.2)."""

from __future__ import annotations

import numpy as np

from nerfpose.bop_eval.errors._common import (
    DENSE_MAX_SYM,
    U64,
    as_poses,
    chunks,
    filtered_max,
    min_sym_max_pts,
    probe_points,
)
from nerfpose.errors import check_shape

_SAFE_MAGNITUDE = 1e100


def mspd(R_e: np.ndarray, t_e: np.ndarray, R_g: np.ndarray, t_g: np.ndarray, K: np.ndarray,
         pts: np.ndarray, sym_R: np.ndarray | None = None, sym_t: np.ndarray | None = None) -> np.ndarray:
    """MSPD of pose pairs: ``min_S max_p ||proj(R_e p + t_e) - proj(R_g R_s p + R_g t_s + t_g)||``.

    ``proj(x) = (K x)[:2] / (K x)[2]``, with no check for points behind the camera (as the toolkit).
    No shortcut: far-away estimates get their real, large value; NaN poses give NaN.

    Evaluated in float64: per (pair, symmetry) ``M = K R_g R_s``, ``c = K (R_g t_s + t_g)`` (and ``K
    R_e``, ``K t_e``), then per point ``x_i = M_i0 p_x + M_i1 p_y + M_i2 p_z + c_i`` and ``u = x_0 /
    x_2``, ``v = x_1 / x_2`` by element-wise operations in a fixed order; the value equals the dense
    evaluation of that formula to the bit. With up to ``DENSE_MAX_SYM`` symmetries the max over points
    is found by a matrix-product approximation with a rigorous error bound, and only the points that
    can be the max are evaluated exactly (:func:`nerfpose.bop_eval.errors._common.filtered_max`); with
    more, the min over symmetries is pruned exactly
    (:func:`nerfpose.bop_eval.errors._common.min_sym_max_pts`). Pairs where a point could reach the
    camera plane (a division by ~0) or any input is not finite are evaluated densely.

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

    Me = K @ R_e
    ce = (K @ t_e[:, :, None])[..., 0]
    if S <= DENSE_MAX_SYM:
        Rgs = np.einsum("pij,sjk->psik", R_g, sym_R)
        tgs = np.einsum("pij,sj->psi", R_g, sym_t) + t_g[:, None]
        Mg = (K[:, None] @ Rgs).reshape(-1, 3, 3)
        cg = (K[:, None] @ tgs[..., None])[..., 0].reshape(-1, 3)
        sq = _filtered_sq(Me, ce, Mg, cg, S, pts)
        out[:] = np.sqrt(sq.reshape(P, S).min(axis=1))
        return out.reshape(lead)
    # Estimate side, every point once per pair: (P, N).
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


def _filtered_sq(Me: np.ndarray, ce: np.ndarray, Mg: np.ndarray, cg: np.ndarray, S: int, pts: np.ndarray
                 ) -> np.ndarray:
    """``max_p |proj_e(p) - proj_g(p)|^2`` per (pair, symmetry) row ``r = k S + s``, to the bit of the
    element-wise formula (``project``, then ``du^2 + dv^2``), via
    :func:`nerfpose.bop_eval.errors._common.filtered_max`.

    ``Me, ce``: (P, 3, 3), (P, 3) = ``K R_e``, ``K t_e``; ``Mg, cg``: (P S, 3, 3), (P S, 3) the GT side
    per symmetry. The approximation computes the homogeneous coordinates ``w = M p + c`` by one matrix
    product (other rounding: both forms are within ``10 u s_i`` of the real ``w_i``, ``s_i = sum_k
    |M_ik| max|p_k| + |c_i|``), the rest as the exact form. A row is ``safe`` when every input is
    finite and both sides keep every point in front of the camera plane by a margin (``w_2 >= Z > 0``
    with ``Z = c_2 - sum_k |M_2k| max|p_k| - 32 u s_2``); the bound propagates the coordinates'
    difference through the quotients (``|u| <= s_0 / Z``), the differences and the squares, with
    every rounding counted, and ``eps`` is twice it.
    """
    P = len(Me)
    R = P * S
    N = len(pts)
    X, Y, Z = (np.ascontiguousarray(pts[:, i]) for i in range(3))
    P4 = np.stack([X, Y, Z, np.ones_like(X)])  # (4, N)
    rho = np.abs(pts).max(axis=0)
    u = U64
    k_of = np.repeat(np.arange(P), S)
    Me_r, ce_r = Me[k_of], ce[k_of]
    with np.errstate(all="ignore"):
        def side(M, c):
            s = np.abs(M) @ rho + np.abs(c)                                        # (R, 3)
            z = c[:, 2] - np.abs(M[:, 2]) @ rho - 32.0 * u * s[:, 2]
            q = s[:, :2] * (1.0 + 8.0 * u) / z[:, None]                            # |u|, |v| bounds
            d = 16.0 * u * s
            dq = (d[:, :2] + q * d[:, 2:3]) / z[:, None] + 2.0 * u * q             # quotient differences
            return z, q, dq

        ze, qe, dqe = side(Me_r, ce_r)
        zg, qg, dqg = side(Mg, cg)
        D = (qe + qg) * (1.0 + 2.0 * u)
        dD = dqe + dqg + 2.0 * u * D
        eps = 2.0 * ((2.0 * D * dD + dD * dD).sum(axis=1) + 4.0 * u * (D * D).sum(axis=1))
        Ae = np.concatenate([Me, ce[:, :, None]], axis=2)                          # (P, 3, 4)
        Ag = np.concatenate([Mg, cg[:, :, None]], axis=2)                          # (R, 3, 4)
    fin = (np.isfinite(Ae).reshape(P, -1).all(axis=1)[k_of] & np.isfinite(Ag).reshape(R, -1).all(axis=1)
           & (np.abs(Ae).reshape(P, -1).max(axis=1)[k_of] < _SAFE_MAGNITUDE)
           & (np.abs(Ag).reshape(R, -1).max(axis=1) < _SAFE_MAGNITUDE))
    safe = fin & (ze > 0) & (zg > 0) & np.isfinite(eps)

    def approx_block(rows):
        C = len(rows)
        we = (Ae[k_of[rows]].reshape(-1, 4) @ P4).reshape(C, 3, N)
        wg = (Ag[rows].reshape(-1, 4) @ P4).reshape(C, 3, N)
        for w in (we, wg):
            np.divide(w[:, 0], w[:, 2], out=w[:, 0])
            np.divide(w[:, 1], w[:, 2], out=w[:, 1])
        du = np.subtract(we[:, 0], wg[:, 0], out=we[:, 0])
        dv = np.subtract(we[:, 1], wg[:, 1], out=we[:, 1])
        du *= du
        dv *= dv
        du += dv
        return du

    def exact_at(r, p):
        k = k_of[r]
        x, y, z = X[p], Y[p], Z[p]
        ue, ve = _project_pairs(Me[k], ce[k], x, y, z)
        ug, vg = _project_pairs(Mg[r], cg[r], x, y, z)
        ue -= ug
        ve -= vg
        ue *= ue
        ve *= ve
        ue += ve
        return ue

    # Six (C, N) arrays per block: a smaller block than MSSD's one array, to stay in cache.
    # Both sides equal to the bit (an estimate equal to its GT's symmetric pose): du = dv = 0 at every point.
    same = (Ae[k_of] == Ag).reshape(R, -1).all(axis=1)
    return filtered_max(R, N, approx_block, exact_at, eps, safe, budget=65_536, constant=same)


def _project_pairs(M, c, x, y, z):
    """(M,) rows of (3, 3), (3,) and points (M,) -> u, v (M,): the element-wise ``project`` of :func:`mspd`,
    one point per row."""
    w = [None, None, None]
    for i in range(3):
        a = M[:, i, 0] * x
        a += M[:, i, 1] * y
        a += M[:, i, 2] * z
        a += c[:, i]
        w[i] = a
    w[0] /= w[2]
    w[1] /= w[2]
    return w[0], w[1]
