"""The board as a camera sees it: its predicted reflectance from the pose, and the frame's photometry.

:func:`predict_board` warps the printed sheet into the frame (anti-aliased); :func:`fit_photometry`
fits, robustly, a per-channel gain and offset that vary smoothly over the image, so that
``frame ~ A * reflectance + C`` on the lit board; :func:`reflectance_envelope` is the prediction's
tolerance to a sub-pixel pose error.

Conventions: board frame (OpenCV's, mm; z into the table); ``cam_from_board`` (4, 4) mm; OpenCV
pinhole ``K`` (3, 3); images (H, W, 3) uint8 RGB.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from nerfpose.capture.board import BoardSpec, board_image


def board_outline_mm(spec: BoardSpec) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) board-frame extent (mm) of the printed sheet: the pattern plus its margin."""
    w, h = spec.size_mm
    m = float(spec.margin_mm)
    return (-m, -m, w + m, h + m)


def predict_board(spec: BoardSpec, K: np.ndarray, cam_from_board: np.ndarray, width: int, height: int,
                  px_per_mm: float = 4.0, supersample: int = 3, _tex: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The board as the camera sees it: reflectance (H, W) float32 in [0, 1] (0 = print, 1 = paper)
    and the coverage (H, W) float32 in [0, 1] (fraction of the pixel on the sheet).

    The sheet (pattern + white margin) is warped by the plane homography at ``supersample`` samples
    per pixel side and area-averaged, so the prediction is anti-aliased like a camera image.
    """
    tex = board_image(spec, px_per_mm, margin=True) if _tex is None else _tex
    m = float(spec.margin_mm)
    s = int(supersample)
    # texel (u, v) centre at ((u + 0.5) / ppm - m) mm; supersampled pixel (a, b) at ((a + 0.5) / s - 0.5) px
    S_tex = np.array([[1.0 / px_per_mm, 0.0, 0.5 / px_per_mm - m], [0.0, 1.0 / px_per_mm, 0.5 / px_per_mm - m],
                      [0.0, 0.0, 1.0]])
    R, t = cam_from_board[:3, :3], cam_from_board[:3, 3]
    H_img = np.asarray(K, np.float64) @ np.column_stack([R[:, 0], R[:, 1], t]) @ S_tex
    S_ss = np.array([[s, 0.0, 0.5 * s - 0.5], [0.0, s, 0.5 * s - 0.5], [0.0, 0.0, 1.0]])
    Hs = S_ss @ H_img
    big = cv2.warpPerspective(tex.astype(np.float32) / 255.0, Hs, (width * s, height * s), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    cov = cv2.warpPerspective(np.ones(tex.shape, np.float32), Hs, (width * s, height * s),
                              flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    refl = cv2.resize(big, (width, height), interpolation=cv2.INTER_AREA)
    cov = cv2.resize(cov, (width, height), interpolation=cv2.INTER_AREA)
    with np.errstate(invalid="ignore", divide="ignore"):
        refl = np.where(cov > 1e-3, refl / np.maximum(cov, 1e-3), 0.0).astype(np.float32)
    return np.clip(refl, 0, 1), np.clip(cov, 0, 1)

def _basis(width: int, height: int, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
    u = 2.0 * xs / max(width - 1, 1) - 1.0
    v = 2.0 * ys / max(height - 1, 1) - 1.0
    return np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=-1)


@dataclass
class Photometry:
    """Per-channel model of the board in one frame: ``obs_c(x) = A_c(x) * reflectance(x) + C_c(x)``
    with A, C quadratic in the image coordinates.

    Attributes:
        coef: (3, 12) per channel [A coefficients (6), C coefficients (6)].
        sigma: (3,) robust noise estimate (grey levels) of the fit residuals.
    """

    coef: np.ndarray
    sigma: np.ndarray

    def maps(self, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """A, C as (H, W, 3) float32 maps."""
        ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
        B = _basis(width, height, ys.ravel(), xs.ravel())
        n = B.shape[1]
        A = (B @ self.coef[:, :n].T).reshape(height, width, 3)
        C = (B @ self.coef[:, n:].T).reshape(height, width, 3)
        return A.astype(np.float32), C.astype(np.float32)


def fit_photometry(rgb: np.ndarray, refl: np.ndarray, usable: np.ndarray, max_samples: int = 30000,
                   iters: int = 6, seed: int = 0, saturation: float | None = 254.0) -> Photometry | None:
    """Robust fit of :class:`Photometry` on the ``usable`` (H, W) bool pixels (the sheet, away from
    pattern edges). Returns None when too few pixels (or no contrast) remain.

    Pixels with a channel at or above ``saturation`` (grey levels; None: all used) are left out while
    enough of both print tones remain: where the paper clips, the model's white would be held at the
    clip level and the offsets bent to fit it. The first inliers are those close to a uniform print
    (each tone's median colour), so that the object and its shadow do not bend the first fit; the
    inlier set is shared by the three channels and refuses samples off in hue.
    """
    H, W = usable.shape
    if saturation is not None:
        unsat = usable & np.all(rgb < saturation, axis=-1)
        if (unsat & (refl >= 0.5)).sum() >= 200 and (unsat & (refl < 0.5)).sum() >= 200:
            usable = unsat
    ys, xs = np.nonzero(usable)
    if len(ys) < 200:
        return None
    rng = np.random.default_rng(seed)
    if len(ys) > max_samples:
        sel = rng.choice(len(ys), max_samples, replace=False)
        ys, xs = ys[sel], xs[sel]
    b = refl[ys, xs].astype(np.float64)
    if b.max() - b.min() < 0.5:
        return None
    B = _basis(W, H, ys.astype(np.float64), xs.astype(np.float64))
    X = np.concatenate([B * b[:, None], B], axis=1)
    Y = rgb[ys, xs].astype(np.float64)  # (N, 3)
    dark = b < 0.5
    w = np.ones(len(Y), bool)
    if dark.sum() >= 50 and (~dark).sum() >= 50:
        c0, w0 = np.median(Y[dark], axis=0), np.median(Y[~dark], axis=0)
        r0 = Y - (c0 + (w0 - c0) * b[:, None])
        s0 = 1.4826 * np.median(np.abs(r0 - np.median(r0, axis=0)), axis=0) + 0.5
        w0_in = np.all(np.abs(r0) < 3.0 * s0, axis=1)
        if w0_in[dark].sum() >= 20 and w0_in[~dark].sum() >= 20:
            w = w0_in
    for _ in range(iters):
        sol, *_ = np.linalg.lstsq(X[w], Y[w], rcond=None)  # (12, 3)
        r = Y - X @ sol
        q = r - r.mean(axis=1, keepdims=True)
        med_r, med_q = np.median(r[w], axis=0), np.median(q[w], axis=0)
        s = 1.4826 * np.median(np.abs(r[w] - med_r), axis=0) + 0.5
        s_q = 1.4826 * np.median(np.abs(q[w] - med_q), axis=0) + 0.5
        w_new = np.all(np.abs(r) < 3.0 * s, axis=1) & np.all(np.abs(q - med_q) < 3.0 * s_q, axis=1)
        if w_new.sum() < 50:
            break
        if np.array_equal(w_new, w):
            break
        w = w_new
    return Photometry(sol.T.copy(), s)


def reflectance_envelope(refl: np.ndarray, shift_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The least and the greatest (H, W) of the predicted reflectance ``refl`` (H, W) over shifts of
    up to ``shift_px`` (<= 0.5) pixels along either image axis (linear interpolation between a pixel
    and its four neighbours): the prediction's tolerance to a pose error of that size (a whole
    pixel would accept any grey next to every print edge)."""
    r = np.pad(refl, 1, mode="edge")
    c = r[1:-1, 1:-1]
    a = float(np.clip(shift_px, 0.0, 0.5))
    lo, hi = c.copy(), c.copy()
    for nb in (r[:-2, 1:-1], r[2:, 1:-1], r[1:-1, :-2], r[1:-1, 2:]):
        v = (1.0 - a) * c + a * nb
        np.minimum(lo, v, out=lo)
        np.maximum(hi, v, out=hi)
    return lo, hi
