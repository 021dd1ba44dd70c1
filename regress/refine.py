"""CAD-free pose refinement after NeRF-PnP: the pose polished against the reconstructed model itself.

The solver's pose is chosen among minimal-sample hypotheses and refined on its inliers only; the
network's mask, which the NeRF-enabled RANSAC uses merely to *score* hypotheses, never moves it. Here a
few Levenberg-Marquardt steps minimise, over the 6 pose parameters, two robust terms that compare the
rendered model with the network's outputs in the output crop (coordinates as in
:mod:`nerfpose.regress.solver`: output-crop px, ``K_crop``, cam_from_obj in mm):

- NOCS agreement: every foreground pixel ``u`` (mask probability > ``mask_threshold``) with its
  predicted object point ``X_u = mapping.to_mm(nocs[u])`` should reproject onto itself:
  ``r = pi(K (R X_u + t)) - u`` (px), weighted by the mask probability, Cauchy scale ``sigma_px``.
- Silhouette / contour agreement: the contour of the model rendered at the pose (its pixels, at
  ``upscale`` x the output resolution, and their object points from the render) should lie on the
  contour of the predicted mask: ``r = (D(pi(K (R X_c + t))) + 0.5) / upscale`` (px), ``D`` the signed
  distance to the predicted mask's 0.5 level set (negative inside; the contour pixels are inner boundary
  pixels, which sit at D = -0.5 when the outlines agree), Cauchy scale ``sigma_contour_px``. The
  predicted mask is the *visible* one and the render the whole object, so rendered contour points
  outside the predicted mask (occluded parts) are down-weighted by the robust loss; points inside it
  (the silhouette too small there) are not occlusion and keep the full weight up to ``2 sigma``.

The energy is ``mean_p rho_p + contour_weight * mean_c rho_c``; each iteration renders the model's
contour once (:class:`ContourRenderer`: a silhouette at the output resolution, then only the pixels
along its outline at ``upscale`` x, with the object points of the hits; about a third of the rays of a
full fine render, the same contour unless the model has parts thinner than an output pixel), linearises
both terms (the contour points are held
fixed on the model during a step, as in region-based trackers) and takes a damped Gauss-Newton step
on a rotation about the object's centre and a translation; a step that raises the energy is undone and
the damping raised. The pose with the lowest energy is returned.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from nerfpose.geometry import rotvec_to_R
from nerfpose.regress.functional import NocsMapping
from nerfpose.regress.solver import MeshMaskRenderer


@dataclass(frozen=True)
class RefineConfig:
    """Settings of :func:`refine_pose`.

    Attributes:
        iterations: Levenberg-Marquardt iterations (one render each).
        upscale: contour resolution, times the output crop's.
        contour_weight: weight of the contour term against the NOCS term (0 = NOCS only).
        nocs_weight: weight of the NOCS term (0 = contour only).
        sigma_px: Cauchy scale of the reprojection residuals, output px.
        sigma_contour_px: Cauchy scale of the contour residuals, output px.
        mask_threshold: mask probability above which a pixel is on the object.
        max_points, max_contour: correspondences / contour points kept (fixed random subset above).
        damping: initial LM damping (relative to the diagonal).
        seed: RNG seed of the subsets.
    """

    iterations: int = 4
    upscale: int = 4
    contour_weight: float = 1.0
    nocs_weight: float = 1.0
    sigma_px: float = 1.0
    sigma_contour_px: float = 1.0
    mask_threshold: float = 0.5
    max_points: int = 1000
    max_contour: int = 500
    damping: float = 1e-3
    seed: int = 0


@dataclass
class RefineResult:
    """Refined ``R`` (3, 3), ``t`` (3,) mm; ``energy0`` / ``energy`` before / after; ``iterations``: the
    steps taken (energy lowered); ``info``: silhouette IoU against the predicted mask before / after."""

    R: np.ndarray
    t: np.ndarray
    energy0: float
    energy: float
    iterations: int
    info: dict = field(default_factory=dict)


def upscaled_K(K: np.ndarray, s: int) -> np.ndarray:
    """Intrinsics of a grid ``s`` x finer than ``K``'s, pixel centres at integers on both:
    ``u_s = s u + (s - 1) / 2`` (what ``cv2.resize`` with INTER_LINEAR assumes)."""
    A = np.array([[s, 0.0, (s - 1) / 2], [0.0, s, (s - 1) / 2], [0.0, 0.0, 1.0]])
    return A @ np.asarray(K, np.float64)


def signed_distance(mask: np.ndarray) -> np.ndarray:
    """(H, W) bool -> float32 signed distance (px) to the mask's boundary: > 0 outside, < 0 inside,
    +-0.5 at the pixels either side of it (Euclidean, cv2.distanceTransform)."""
    m = mask.astype(np.uint8)
    if not m.any():
        return np.full(mask.shape, 1e3, np.float32)
    out = cv2.distanceTransform(1 - m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    inn = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return np.where(m > 0, 0.5 - inn, out - 0.5).astype(np.float32)


def _bilinear(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Sample (H, W[, C]) at (N, 2) float px (clamped to the image)."""
    H, W = img.shape[:2]
    x = np.clip(uv[:, 0], 0, W - 1.001)
    y = np.clip(uv[:, 1], 0, H - 1.001)
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    ax, ay = x - x0, y - y0
    if img.ndim == 3:
        ax, ay = ax[:, None], ay[:, None]
    return ((1 - ay) * ((1 - ax) * img[y0, x0] + ax * img[y0, x0 + 1])
            + ay * ((1 - ax) * img[y0 + 1, x0] + ax * img[y0 + 1, x0 + 1]))


def _proj_jac(K: np.ndarray, P: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera points P (N, 3) -> (uv (N, 2), d uv / d xi (N, 2, 6), z (N,)) for the update
    ``P' = exp([w]x) (P - c) + c + v``, xi = (v, w): a translation and a rotation about ``c`` (3,)."""
    z = P[:, 2]
    zi = 1.0 / np.where(np.abs(z) < 1e-9, 1e-9, z)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    uv = np.stack([fx * P[:, 0] * zi + cx, fy * P[:, 1] * zi + cy], 1)
    dpi = np.zeros((len(P), 2, 3))
    dpi[:, 0, 0] = fx * zi
    dpi[:, 0, 2] = -fx * P[:, 0] * zi * zi
    dpi[:, 1, 1] = fy * zi
    dpi[:, 1, 2] = -fy * P[:, 1] * zi * zi
    q = P - c
    dP = np.zeros((len(P), 3, 6))
    dP[:, 0, 0] = dP[:, 1, 1] = dP[:, 2, 2] = 1.0
    # d/dw of exp([w]x) q at w = 0 is -[q]x
    dP[:, 0, 4], dP[:, 0, 5] = q[:, 2], -q[:, 1]
    dP[:, 1, 3], dP[:, 1, 5] = -q[:, 2], q[:, 0]
    dP[:, 2, 3], dP[:, 2, 4] = q[:, 1], -q[:, 0]
    return uv, np.matmul(dpi, dP), z


def _cauchy(r: np.ndarray, sigma: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rho (N,), IRLS weight (N,)) of residuals r (N,) for a Cauchy loss of scale sigma."""
    q = (r / sigma) ** 2
    return 0.5 * sigma ** 2 * np.log1p(q), 1.0 / (1.0 + q)


class ContourRenderer(MeshMaskRenderer):
    """Contour pixels of a triangle mesh (mm) and their object points, by two-level ray casting (open3d).

    Args:
        vertices: (V, 3) mm. faces: (F, 3). n_threads: open3d threads (1 keeps it cheap beside other work).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, n_threads: int = 1) -> None:
        super().__init__(vertices, faces, n_threads)  # the solver's scene: centred mesh, open3d ray casting

    def _cast(self, K: np.ndarray, T: np.ndarray, us: np.ndarray, vs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (us, vs) (N,) -> (hit (N,) bool, object points (N, 3) mm, 0 where no hit)."""
        d_cam = np.stack([(us - K[0, 2]) / K[0, 0], (vs - K[1, 2]) / K[1, 1], np.ones(len(us))], 1)
        R, t = T[:3, :3], T[:3, 3]
        origin = -R.T @ t - self.centre
        d_obj = d_cam @ R
        rays = np.empty((len(us), 6), np.float32)
        rays[:, :3], rays[:, 3:] = origin, d_obj
        th = self.scene.cast_rays(self._o3d.core.Tensor(rays), nthreads=self.n_threads)["t_hit"].numpy()
        hit = np.isfinite(th) & (th > 0)
        xyz = np.where(hit[:, None], origin + self.centre + np.where(hit, th, 0)[:, None] * d_obj, 0.0)
        return hit, xyz

    def _occluded(self, K: np.ndarray, T: np.ndarray, us: np.ndarray, vs: np.ndarray) -> np.ndarray:
        """Pixels (us, vs) (N,) -> hit (N,) bool (any-hit rays: cheaper than the closest hit)."""
        d_cam = np.stack([(us - K[0, 2]) / K[0, 0], (vs - K[1, 2]) / K[1, 1], np.ones(len(us))], 1)
        R, t = T[:3, :3], T[:3, 3]
        rays = np.empty((len(us), 6), np.float32)
        rays[:, :3], rays[:, 3:] = -R.T @ t - self.centre, d_cam @ R
        return self.scene.test_occlusions(self._o3d.core.Tensor(rays), tnear=1e-3, nthreads=self.n_threads).numpy()

    def contour(self, K: np.ndarray, cam_from_obj: np.ndarray, n: int, s: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Contour of the silhouette on the (n s) x (n s) grid of ``upscaled_K(K, s)``.

        Returns (pixels (M, 2) fine-grid (u, v), object points (M, 3) mm, fine mask (n s, n s) bool)."""
        T = np.asarray(cam_from_obj, np.float64)
        vs, us = np.mgrid[0:n, 0:n].reshape(2, -1).astype(np.float64)
        coarse = self._occluded(K, T, us, vs).reshape(n, n)
        fine = np.repeat(np.repeat(coarse, s, 0), s, 1)
        k = np.ones((3, 3), np.uint8)
        c8 = coarse.astype(np.uint8)
        band = (cv2.dilate(c8, k) > 0) & ~(cv2.erode(c8, k, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0)
        bv, bu = np.nonzero(band)
        if not len(bu):
            return np.zeros((0, 2)), np.zeros((0, 3)), fine
        sub = np.arange(s)  # the s x s fine pixels of each band pixel
        fu = np.broadcast_to(bu[:, None, None] * s + sub[None, None, :], (len(bu), s, s)).ravel()
        fv = np.broadcast_to(bv[:, None, None] * s + sub[None, :, None], (len(bv), s, s)).ravel()
        hf, xf = self._cast(upscaled_K(K, s), T, fu.astype(np.float64), fv.astype(np.float64))
        fine[fv, fu] = hf
        xyz = np.zeros(fine.shape + (3,))
        xyz[fv, fu] = xf
        er = cv2.erode(fine.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        cv_, cu = np.nonzero(fine & (er == 0))
        return np.stack([cu, cv_], 1).astype(np.float64), xyz[cv_, cu], fine


class _Problem:
    def __init__(self, mask_prob, nocs, K, mapping: NocsMapping, renderer, centre, cfg: RefineConfig):
        self.cfg = cfg
        n = int(mask_prob.shape[0])
        self.n, self.s = n, int(cfg.upscale)
        self.K = np.asarray(K, np.float64)
        self.Ks = upscaled_K(self.K, self.s)
        self.renderer = renderer
        self.centre = np.asarray(centre, np.float64)
        rng = np.random.default_rng(cfg.seed)
        fg = mask_prob > cfg.mask_threshold
        vs, us = np.nonzero(fg)
        if len(us) > cfg.max_points:
            keep = np.sort(rng.choice(len(us), cfg.max_points, replace=False))
            vs, us = vs[keep], us[keep]
        self.uv = np.stack([us, vs], 1).astype(np.float64)
        self.xyz = mapping.to_mm(np.asarray(nocs, np.float64)[vs, us])
        self.w = np.asarray(mask_prob, np.float64)[vs, us]
        N = n * self.s
        big = cv2.resize(np.asarray(mask_prob, np.float32), (N, N), interpolation=cv2.INTER_LINEAR)
        self.pred_big = big > cfg.mask_threshold
        self.D = signed_distance(self.pred_big)
        gy, gx = np.gradient(self.D)
        self.gD = np.stack([gx, gy], -1).astype(np.float32)
        self.rng = rng

    def contour(self, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Object points (M, 3) of the rendered silhouette's contour pixels at pose T, and the fine mask."""
        _, X, m = self.renderer.contour(self.K, T, self.n, self.s)
        if len(X) > self.cfg.max_contour:
            X = X[np.sort(self.rng.choice(len(X), self.cfg.max_contour, replace=False))]
        return X, m

    def linearise(self, R, t, Xc):
        """Energy, gradient (6,), Gauss-Newton matrix (6, 6) at (R, t) with contour points Xc."""
        cfg = self.cfg
        c = R @ self.centre + t
        E, g, H = 0.0, np.zeros(6), np.zeros((6, 6))
        if cfg.nocs_weight > 0 and len(self.uv):
            P = self.xyz @ R.T + t
            uv, J, z = _proj_jac(self.K, P, c)
            r = uv - self.uv
            ok = z > 1e-6
            rn = np.where(ok, np.linalg.norm(r, axis=1), 1e3)
            rho, wr = _cauchy(rn, cfg.sigma_px)
            wt = self.w * cfg.nocs_weight / max(self.w.sum(), 1e-9)
            E += float((wt * rho).sum())
            ww = (wt * wr * ok)[:, None, None]
            g += np.einsum("nij,ni->j", ww * J, r)
            H += np.einsum("nij,nik->jk", ww * J, J)
        if cfg.contour_weight > 0 and len(Xc):
            P = Xc @ R.T + t
            uvs, Js, z = _proj_jac(self.Ks, P, c)
            # the contour pixels are the silhouette's inner boundary pixels: their centres lie half a fine
            # pixel inside the outline, where the predicted mask's own inner boundary pixels have D = -0.5
            d = (_bilinear(self.D, uvs) + 0.5) / self.s
            gd = _bilinear(self.gD, uvs)  # d D / d u_s
            # outside the predicted mask (d > 0: maybe occluded) at sigma; inside at 2 sigma
            sig = np.where(d > 0, cfg.sigma_contour_px, 2 * cfg.sigma_contour_px)
            rho, wr = _cauchy(d, sig)
            wt = cfg.contour_weight / len(Xc)
            E += float(wt * rho.sum())
            Jd = np.einsum("ni,nij->nj", gd, Js) / self.s  # (M, 6)
            ww = wt * wr * (z > 1e-6)
            g += (ww * d) @ Jd
            H += (Jd * ww[:, None]).T @ Jd
        return E, g, H


def _apply(R, t, centre, xi):
    dR = rotvec_to_R(xi[3:])
    c = R @ centre + t
    return dR @ R, dR @ (t - c) + c + xi[:3]


def refine_pose(R: np.ndarray, t: np.ndarray, mask_prob: np.ndarray, nocs: np.ndarray, K_crop: np.ndarray,
                mapping: NocsMapping, renderer, cfg: RefineConfig = RefineConfig(),
                centre: np.ndarray | None = None) -> RefineResult:
    """Refine a pose against the network's mask + NOCS of one crop (see the module docstring).

    Args:
        R: (3, 3), t: (3,) mm, the starting cam_from_obj (NeRF-PnP's). mask_prob: (n, n); nocs: (n, n, 3).
        K_crop: (3, 3) intrinsics of the output crop. mapping: NOCS -> mm.
        renderer: :class:`ContourRenderer` of the model (mm, NOCS frame).
        centre: (3,) mm, the rotation centre in the object frame (default: the mapping's box centre).
    Returns:
        :class:`RefineResult`; the starting pose when no step lowered the energy.
    """
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64).reshape(3)
    if centre is None:
        centre = mapping.to_mm(np.full((1, 3), 0.5))[0]
    prob = _Problem(mask_prob, nocs, K_crop, mapping, renderer, centre, cfg)

    def T_of(R_, t_):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R_, t_
        return T

    Xc, m0 = prob.contour(T_of(R, t))
    m_best = m0
    E, g, H = prob.linearise(R, t, Xc)
    E0, best = E, (R, t)
    lam = cfg.damping
    n_acc = 0
    for _ in range(cfg.iterations):
        A = H + lam * np.diag(np.maximum(np.diag(H), 1e-9))
        try:
            xi = -np.linalg.solve(A, g)
        except np.linalg.LinAlgError:
            break
        if not np.all(np.isfinite(xi)):
            break
        R1, t1 = _apply(R, t, prob.centre, xi)
        Xc1, m1 = prob.contour(T_of(R1, t1))
        E1, g1, H1 = prob.linearise(R1, t1, Xc1)
        if E1 < E:
            R, t, E, g, H = R1, t1, E1, g1, H1
            best, m_best = (R, t), m1
            n_acc += 1
            lam = max(lam / 3, 1e-7)
            if np.linalg.norm(xi[3:]) < 1e-5 and np.linalg.norm(xi[:3]) < 1e-3:
                break
        else:
            lam *= 10
            if lam > 1e4:
                break
    R, t = best

    def iou(m):
        u = (m | prob.pred_big).sum()
        return float((m & prob.pred_big).sum() / u) if u else 0.0

    return RefineResult(R, t, float(E0), float(E), n_acc, {"iou0": iou(m0), "iou": iou(m_best), "n_points": len(prob.uv),
                                                        "n_contour": len(Xc)})
