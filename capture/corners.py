"""Board-guided chessboard corners: local homographies, recovery of missed corners, model-fit sub-pixel.

OpenCV's ChArUco detector interpolates a corner only between detected markers and refines it with
``cornerSubPix`` in a square window; on small, foreshortened squares (markers of 10-20 px) that window
either reaches the markers (bias) or holds a few pixels (noise). Here every corner of the board is
predicted from the board points already found (a homography fitted to the nearby ones, so lens
distortion only has to be locally smooth), and its position is fitted with an edge model over the
image of a fixed board-frame neighbourhood (``half`` x the square on each side, inside the two white
and two black squares, clear of the markers): the window follows the square's size and
foreshortening in pixels, whatever the resolution.

Corner model (pixels ``p`` near the corner ``c``, image intensity)::

    I(p) = a + b * tanh(u1 / s) * tanh(u2 / s),   u_k = (p - c) x e_k   (signed distance to edge k)

with ``e_k = (cos t_k, sin t_k)`` the image directions of the board's two edge lines, ``s`` the edge
blur (px), ``a`` the mean level and ``b`` the half contrast; fitted by Levenberg-Marquardt, batched over
the corners of a frame.

Conventions: pixel coordinates are OpenCV's (the centre of pixel (i, j) at (i, j)); board points in mm.
"""

from __future__ import annotations

import cv2
import numpy as np

from .board import BoardSpec, board_image


def quadrant_sign(spec: BoardSpec, corners_mm: np.ndarray) -> np.ndarray:
    """+1 where the square on the board's (+x, +y) side of a chessboard corner is white, -1 where black.

    Args:
        corners_mm: (N, 3) or (N, 2) corner positions in the board frame, mm.
    Returns:
        (N,) float.
    """
    ppm = 4.0
    img = board_image(spec, ppm)
    # a tenth of the square in: between the corner and the marker that a white square holds
    q = np.asarray(corners_mm, dtype=np.float64)[:, :2] + 0.1 * spec.square_mm
    u = np.clip((q[:, 0] * ppm).astype(int), 0, img.shape[1] - 1)
    v = np.clip((q[:, 1] * ppm).astype(int), 0, img.shape[0] - 1)
    return np.where(img[v, u] > 127, 1.0, -1.0)


def local_homographies(targets_mm: np.ndarray, src_mm: np.ndarray, src_px: np.ndarray,
                       radius_mm: float, min_points: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Board-plane -> image homography near each target point, from the board points found nearby.

    Each target gets the homography (DLT, normalised) of the source points within ``radius_mm`` of
    it (at least ``min_points`` of them, spanning two directions); the nearest ``2 x min_points`` are
    used when the radius holds fewer. Locally fitted, it follows lens distortion that a single
    homography would not.

    Args:
        targets_mm: (N, 2) board points (mm) to predict; src_mm: (M, 2) board points found (mm);
        src_px: (M, 2) their image positions (px).

    Returns:
        H (N, 3, 3) (NaN where too few points), and the points used per target (N,).
    """
    targets_mm = np.asarray(targets_mm, dtype=np.float64).reshape(-1, 2)
    src_mm = np.asarray(src_mm, dtype=np.float64).reshape(-1, 2)
    src_px = np.asarray(src_px, dtype=np.float64).reshape(-1, 2)
    N = len(targets_mm)
    H = np.full((N, 3, 3), np.nan)
    used = np.zeros(N, int)
    if len(src_mm) < max(min_points, 4):
        return H, used
    d = np.linalg.norm(targets_mm[:, None] - src_mm[None], axis=-1)
    order = np.argsort(d, axis=1)
    for i in range(N):
        sel = np.flatnonzero(d[i] <= radius_mm)
        if len(sel) < min_points:
            sel = order[i, : 2 * min_points]
            if d[i, sel[-1]] > 2.5 * radius_mm:
                continue
        o = src_mm[sel]
        c = o - o.mean(0)
        sv = np.linalg.svd(c, compute_uv=False)
        if sv[-1] < 0.15 * sv[0]:  # nearly collinear: the homography is not determined
            continue
        h, _ = cv2.findHomography(o, src_px[sel], 0)
        if h is None or not np.all(np.isfinite(h)):
            continue
        H[i] = h
        used[i] = len(sel)
    return H, used


def apply_homography(H: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Image points (N, 2) and local Jacobians (N, 2, 2) (px per board mm) of board points xy (N, 2)
    under per-point homographies H (N, 3, 3)."""
    x = np.concatenate([xy, np.ones((len(xy), 1))], 1)
    p = np.einsum("nij,nj->ni", H, x)
    w = p[:, 2:3]
    uv = p[:, :2] / w
    J = (H[:, :2, :2] - uv[:, :, None] * H[:, 2:3, :2]) / w[:, :, None]
    return uv, J


def fit_corners(gray: np.ndarray, init_px: np.ndarray, jac: np.ndarray, square_mm: float, half: float = 0.22,
                iters: int = 20, max_window: int = 48) -> dict:
    """Sub-pixel chessboard corners by fitting the edge model (module docstring), batched.

    Args:
        gray: (H, W) uint8 or float image.
        init_px: (N, 2) initial corner positions (px), within about a pixel.
        jac: (N, 2, 2) image offset (px) per board mm at each corner: columns = d(u, v)/d x_board,
            d(u, v)/d y_board (from the local homography or the pose).
        square_mm: the chessboard square (mm); the window is the image of the board square
            ``[-half, half]^2 x square_mm`` around the corner (``half`` < the marker's offset in its
            square, 0.25 for markers of half the square).
        max_window: the window's pixel box is at most this many px on a side (large squares).

    Returns:
        dict of (N,) arrays: ``px`` (N, 2) fitted corners, ``contrast`` b, ``blur`` s (px), ``rms``
        (fit RMS over |b|: dimensionless), ``n_px`` pixels in the window, ``ok`` (bool: converged with a
        finite, plausible fit), ``angle_deg`` (the fitted edge directions' disagreement with ``jac``).
    """
    g = np.asarray(gray, dtype=np.float64)
    Himg, Wimg = g.shape[:2]
    init_px = np.asarray(init_px, dtype=np.float64).reshape(-1, 2)
    jac = np.asarray(jac, dtype=np.float64).reshape(-1, 2, 2)
    N = len(init_px)
    out = {"px": init_px.copy(), "contrast": np.zeros(N), "blur": np.zeros(N), "rms": np.full(N, np.inf),
           "n_px": np.zeros(N, int), "ok": np.zeros(N, bool), "angle_deg": np.full(N, np.inf)}
    if N == 0:
        return out
    r = half * square_mm
    ext = np.abs(jac).sum(2) * r  # (N, 2) half-extent of the window's box in px
    Ri = np.clip(np.ceil(ext.max(1)) + 1, 2, max_window // 2).astype(int)
    bucket = -(-Ri // 3)  # corners with windows of similar size are fitted together (padding costs)
    if len(np.unique(bucket)) > 1:
        for b_ in np.unique(bucket):
            k = np.flatnonzero(bucket == b_)
            sub = fit_corners(gray, init_px[k], jac[k], square_mm, half, iters, max_window)
            for key in out:
                out[key][k] = sub[key]
        return out
    R = int(Ri.max())
    offs = np.arange(-R, R + 1)
    oy, ox = np.meshgrid(offs, offs, indexing="ij")
    base = np.round(init_px).astype(int)
    X = base[:, None, 0] + ox.ravel()[None]  # (N, P) pixel centres
    Y = base[:, None, 1] + oy.ravel()[None]
    inside = (X >= 0) & (X < Wimg) & (Y >= 0) & (Y < Himg)
    vals = g[np.clip(Y, 0, Himg - 1), np.clip(X, 0, Wimg - 1)]  # (N, P) grey levels
    try:
        Jinv = np.linalg.inv(jac)
    except np.linalg.LinAlgError:
        return out
    d0 = np.stack([X - init_px[:, None, 0], Y - init_px[:, None, 1]], -1)
    b_mm = d0 @ Jinv.transpose(0, 2, 1)
    w = inside & np.all(np.abs(b_mm) <= r, axis=-1)
    w = w.astype(np.float64)
    npx = w.sum(1)
    e1 = jac[:, :, 0] / np.linalg.norm(jac[:, :, 0], axis=1, keepdims=True)
    e2 = jac[:, :, 1] / np.linalg.norm(jac[:, :, 1], axis=1, keepdims=True)
    t1 = np.arctan2(e1[:, 1], e1[:, 0])
    t2 = np.arctan2(e2[:, 1], e2[:, 0])

    def terms(x):
        cx, cy, a1, a2, a, b, s = x.T
        dx = X - cx[:, None]
        dy = Y - cy[:, None]
        s1, c1, s2, c2 = np.sin(a1)[:, None], np.cos(a1)[:, None], np.sin(a2)[:, None], np.cos(a2)[:, None]
        u1 = dx * s1 - dy * c1
        u2 = dx * s2 - dy * c2
        sc = s[:, None]
        T1, T2 = np.tanh(u1 / sc), np.tanh(u2 / sc)
        f = a[:, None] + b[:, None] * T1 * T2
        return f, (dx, dy, s1, c1, s2, c2, u1, u2, sc, T1, T2)

    def residual(x):
        f, aux = terms(x)
        return (f - vals) * w, aux

    # initial level and contrast by linear least squares on the model's shape
    x = np.stack([init_px[:, 0], init_px[:, 1], t1, t2, np.zeros(N), np.ones(N),
                  np.clip(0.12 * np.abs(jac).sum(2).min(1) * square_mm / 10.0, 0.4, 2.0)], 1)
    _, aux = terms(x)
    shape = aux[9] * aux[10]
    sw = np.maximum(npx, 1)
    m_s = (shape * w).sum(1) / sw
    m_i = (vals * w).sum(1) / sw
    var_s = ((shape - m_s[:, None]) ** 2 * w).sum(1)
    b0 = ((shape - m_s[:, None]) * (vals - m_i[:, None]) * w).sum(1) / np.maximum(var_s, 1e-9)
    x[:, 5] = b0
    x[:, 4] = m_i - b0 * m_s
    r0, aux = residual(x)
    cost = (r0 ** 2).sum(1)
    lam = np.full(N, 1e-2)
    for _ in range(iters):
        dx, dy, s1, c1, s2, c2, u1, u2, sc, T1, T2 = aux
        b = x[:, 5:6]
        dT1 = (1 - T1 ** 2) / sc
        dT2 = (1 - T2 ** 2) / sc
        J = np.empty(X.shape + (7,))
        J[..., 0] = b * (dT1 * (-s1) * T2 + T1 * dT2 * (-s2))
        J[..., 1] = b * (dT1 * c1 * T2 + T1 * dT2 * c2)
        J[..., 2] = b * dT1 * (dx * c1 + dy * s1) * T2
        J[..., 3] = b * T1 * dT2 * (dx * c2 + dy * s2)
        J[..., 4] = 1.0
        J[..., 5] = T1 * T2
        J[..., 6] = -b * (dT1 * u1 * T2 + T1 * dT2 * u2) / sc
        J *= w[..., None]
        Jt = J.transpose(0, 2, 1)
        A = Jt @ J  # (N, 7, 7) batched normal equations (matmul: far faster than einsum here)
        gvec = (Jt @ r0[..., None])[..., 0]
        D = np.diagonal(A, axis1=1, axis2=2) + 1e-12
        step = np.linalg.solve(A + lam[:, None, None] * D[:, :, None] * np.eye(7)[None], -gvec[..., None])[..., 0]
        step[:, :2] = np.clip(step[:, :2], -1.0, 1.0)
        xn = x + step
        xn[:, 6] = np.clip(xn[:, 6], 0.15, 8.0)
        rn, _ = residual(xn)
        cn = (rn ** 2).sum(1)
        better = np.isfinite(cn) & (cn < cost)
        x = np.where(better[:, None], xn, x)
        r0 = np.where(better[:, None], rn, r0)
        cost = np.where(better, cn, cost)
        _, aux = terms(x)
        lam = np.where(better, lam * 0.3, lam * 10.0)
        # done when every corner has settled (a step under 1e-4 px) or stalled (damping beyond use)
        if np.all((better & (np.abs(step[:, :2]).max(1) < 1e-4)) | (~better & (lam > 1e3))):
            break
    b = x[:, 5]
    rms = np.sqrt(cost / np.maximum(npx - 7, 1)) / np.maximum(np.abs(b), 1e-9)
    ang = np.degrees(np.maximum(np.abs(np.angle(np.exp(1j * (x[:, 2] - t1)))),
                                np.abs(np.angle(np.exp(1j * (x[:, 3] - t2))))))
    ok = (np.all(np.isfinite(x), axis=1) & (npx >= 12) & (np.linalg.norm(x[:, :2] - init_px, axis=1) < 2.0))
    out.update(px=x[:, :2].copy(), contrast=b, blur=x[:, 6].copy(), rms=rms, n_px=npx.astype(int), ok=ok,
               angle_deg=ang)
    return out


def expected_contrast_sign(spec_sign: np.ndarray, jac: np.ndarray) -> np.ndarray:
    """The sign (N,) the fitted contrast ``b`` must have for a corner whose (+x, +y) square has colour
    ``spec_sign`` (:func:`quadrant_sign`) under the local Jacobians ``jac`` (N, 2, 2) (the model's
    ``tanh(u1) tanh(u2)`` at a point of that square, times its colour)."""
    jac = np.asarray(jac, dtype=np.float64).reshape(-1, 2, 2)
    e1 = jac[:, :, 0]
    e2 = jac[:, :, 1]
    d = e1 + e2  # image offset towards the (+x, +y) square
    u1 = d[:, 0] * e1[:, 1] - d[:, 1] * e1[:, 0]
    u2 = d[:, 0] * e2[:, 1] - d[:, 1] * e2[:, 0]
    return np.sign(spec_sign) * np.sign(u1 * u2)
