"""Near symmetries of an object model: half-turns that map its surface almost onto itself.

Why: a shape like a banana is, to within about 1 % of its diameter, the same after a half-turn about
the axis that crosses its length (the ends swap and the top becomes the bottom). Seen only from above
(an up capture) that does not matter: the crescent's opening fixes which end is which. With views from
above *and* below (up + down onboarding captures) the same silhouette comes with two NOCS targets, one
the other turned; only small texture cues (the stem) tell them apart, and a plain L1/L2 regression
then predicts the middle of the two -- a NOCS map squashed along the turned axes, which PnP reads as a
smaller object nearer the camera. :func:`nocs_symmetry_affines` gives the training loss
(:func:`nerfpose.regress.functional.regression_loss`, ``nocs_alt``) the turned targets so that it can
commit to one of them instead (see ``TrainConfig.near_symmetry``).

Candidates: the half-turns about the three principal axes of the surface (area-sampled points, about
their centroid), each refined by a few point-to-point ICP steps that keep it a turn of more than 90
degrees; kept when the mean of the two one-sided mean surface distances is at most ``max_residual``
of the diameter. Exact symmetries (a box's) are found too, which is harmless: the loss then treats them
as a symmetry-aware loss would.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nerfpose.capture.colmap import umeyama
from nerfpose.errors import InputError
from nerfpose.geometry import make_T, rotation_angle_deg, transform_points


@dataclass(frozen=True)
class NearSymmetry:
    """``T`` (4, 4) ``obj_from_obj`` in the model's frame (mm); ``residual``: mean surface distance
    between the model and its turned copy, as a fraction of the diameter; ``axis``: the principal axis
    index (0 = largest spread) it started from."""

    T: np.ndarray
    residual: float
    axis: int


def _surface_samples(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int) -> np.ndarray:
    import trimesh

    m = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
    pts, _ = trimesh.sample.sample_surface(m, n, seed=seed)
    return np.asarray(pts, np.float64)


def near_symmetries(vertices: np.ndarray, faces: np.ndarray, max_residual: float = 0.02, n_samples: int = 4000,
                    icp_iters: int = 10, seed: int = 0) -> list[NearSymmetry]:
    """Half-turns (see module docstring) with a residual <= ``max_residual`` (fraction of the diameter),
    best first. ``vertices`` (V, 3) mm, ``faces`` (F, 3). Deterministic for a given ``seed``."""
    from scipy.spatial import cKDTree

    if len(faces) == 0 or len(vertices) < 4:
        return []
    P = _surface_samples(vertices, faces, n_samples, seed)
    diam = float(np.linalg.norm(P.max(0) - P.min(0)))
    if diam <= 0:
        return []
    kd = cKDTree(P)
    c = P.mean(0)
    _, vecs = np.linalg.eigh(np.cov((P - c).T))
    vecs = vecs[:, ::-1]  # largest spread first

    def residual(T: np.ndarray) -> float:
        Q = transform_points(T, P)
        return 0.5 * float(kd.query(Q)[0].mean() + cKDTree(Q).query(P)[0].mean()) / diam

    out: list[NearSymmetry] = []
    for k in range(3):
        a = vecs[:, k]
        R = 2.0 * np.outer(a, a) - np.eye(3)  # half-turn about a
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, c - R @ c
        for _ in range(icp_iters):
            _, j = kd.query(transform_points(T, P))
            T2 = make_T(*umeyama(P, P[j], with_scale=False)[1:])
            if rotation_angle_deg(T2[:3, :3], np.eye(3)) <= 90.0:
                break
            T = T2
        r = residual(T)
        if r <= max_residual:
            out.append(NearSymmetry(T=T, residual=r, axis=k))
    return sorted(out, key=lambda s: s.residual)


def nocs_symmetry_affines(syms: list[NearSymmetry], offset_mm, scale_mm) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each symmetry as an affine of NOCS coordinates, ``nocs' = nocs @ M.T + b`` (M (3, 3), b (3,)),
    under the mapping ``xyz_mm = offset_mm + nocs * scale_mm``."""
    o = np.asarray(offset_mm, np.float64).reshape(3)
    s = np.asarray(scale_mm, np.float64).reshape(3)
    res = []
    for sym in syms:
        R, t = sym.T[:3, :3], sym.T[:3, 3]
        M = (R * s[None, :]) / s[:, None]  # diag(1/s) R diag(s)
        b = (R @ o + t - o) / s
        res.append((M, b))
    return res


def view_directions(cam_from_obj: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """(N, 3) unit directions from the object's ``centre`` (mm, object frame) to each camera of
    ``cam_from_obj`` (N, 4, 4); rows with non-finite poses are dropped."""
    T = np.asarray(cam_from_obj, np.float64).reshape(-1, 4, 4)
    T = T[np.all(np.isfinite(T.reshape(len(T), -1)), axis=1)]
    if len(T) == 0:
        return np.zeros((0, 3))
    eye = -np.einsum("nji,nj->ni", T[:, :3, :3], T[:, :3, 3])  # camera centres in the object frame
    d = eye - np.asarray(centre, np.float64)
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)


def two_sided(dirs: np.ndarray, scenes: np.ndarray, min_deg: float = 90.0) -> bool:
    """Whether views ``dirs`` (N, 3) of scenes ``scenes`` (N,) come from captures that see the object
    from opposite sides: two scenes whose mean view directions are more than ``min_deg`` apart (an up
    and a down capture: the object rests on another face; one capture, or the same one twice, never)."""
    scenes = np.asarray(scenes).reshape(-1)
    if len(dirs) < 2 or len(scenes) != len(dirs):
        return False
    means = []
    for s in np.unique(scenes):
        u = dirs[scenes == s].mean(0)
        n = np.linalg.norm(u)
        if n > 1e-6:
            means.append(u / n)
    if len(means) < 2:
        return False
    M = np.array(means)
    return bool((M @ M.T).min() < np.cos(np.radians(min_deg)))


def mixing_share(sym: NearSymmetry, dirs: np.ndarray, max_deg: float = 20.0) -> float:
    """Share of the views whose direction, turned by ``sym``, lies within ``max_deg`` of another view's:
    how many training views have a look-alike with the other target."""
    if len(dirs) == 0:
        return 0.0
    turned = dirs @ sym.T[:3, :3].T
    cos = turned @ dirs.T
    return float((cos.max(1) >= np.cos(np.radians(max_deg))).mean())


def training_symmetries(mode: str, vertices: np.ndarray, faces: np.ndarray, cam_from_obj: np.ndarray,
                        scenes: np.ndarray | None = None, max_residual: float = 0.02,
                        min_share: float = 0.1) -> tuple[list[NearSymmetry], dict]:
    """The near symmetries the regressor's loss should allow, and a report dict.

    ``mode``: ``"off"`` (none), ``"on"`` (every near symmetry of the model), ``"auto"`` (only when the
    training views ``cam_from_obj`` (N, 4, 4) of scenes ``scenes`` (N,; default all one scene) come
    from captures on opposite sides, :func:`two_sided`, and then those that turn at least
    ``min_share`` of the views onto others, :func:`mixing_share`). ``auto`` leaves a single capture's
    training as it was: a capture of the object resting on one face has no view of the turned
    look-alike.
    """
    if mode not in ("auto", "on", "off"):
        raise InputError(f"unknown near-symmetry mode {mode!r} (known: auto, on, off)", field="--near-symmetry")
    info: dict = {"mode": mode, "max_residual": max_residual}
    if mode == "off":
        return [], info
    V = np.asarray(vertices, np.float64)
    T = np.asarray(cam_from_obj, np.float64).reshape(-1, 4, 4)
    ok = np.all(np.isfinite(T.reshape(len(T), -1)), axis=1)
    sc = np.zeros(len(T), int) if scenes is None else np.asarray(scenes).reshape(-1)
    dirs = view_directions(T[ok], 0.5 * (V.min(0) + V.max(0)))
    info["two_sided_views"] = two_sided(dirs, sc[ok])
    if mode == "auto" and not info["two_sided_views"]:
        return [], info
    syms = near_symmetries(V, faces, max_residual)
    keep = []
    info["candidates"] = []
    for s in syms:
        share = mixing_share(s, dirs)
        ok = mode == "on" or share >= min_share
        info["candidates"].append({"axis": s.axis, "residual": round(s.residual, 5), "view_share": round(share, 3),
                                   "used": bool(ok)})
        if ok:
            keep.append(s)
    return keep, info


def colour_score(rgb_crop: np.ndarray, rendered: np.ndarray, mask: np.ndarray) -> float:
    """Normalised cross-correlation (in [-1, 1]) of an image crop and a colour render, (S, S, 3) each,
    over the pixels of ``mask`` (S, S) bool; each channel's mean removed, the three channels pooled
    (a gain on the light changes nothing). -1 with fewer than 16 pixels."""
    m = np.asarray(mask, bool)
    if m.sum() < 16:
        return -1.0
    a = np.asarray(rgb_crop, np.float64)[m]
    b = np.asarray(rendered, np.float64)[m]
    a -= a.mean(0)
    b -= b.mean(0)
    den = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / den) if den > 1e-9 else -1.0


def chroma_features(rgb: np.ndarray, luminance_weight: float = 0.3) -> np.ndarray:
    """(H, W, 3) float features of an RGB image (0-255) for :func:`colour_score`: the chromaticities
    r = R / (R + G + B + 30), g = G / (...) (the light's strength cancels, dark pixels are damped) and
    the luminance / 255 times ``luminance_weight``."""
    x = np.asarray(rgb, np.float64)[..., :3]
    s = x.sum(-1, keepdims=True)
    return np.concatenate([x[..., :2] / (s + 30.0), luminance_weight * s / (3 * 255.0)], -1)


class SymmetryChooser:
    """Picks, among a pose and its near-symmetric look-alikes, the one whose rendered colours agree best
    with the image (the loss let the network commit to either look-alike; the texture tells them apart).

    Args:
        vertices: (V, 3) mm, faces: (F, 3), colours: (V, 3) 0-255 vertex colours of the model (NOCS frame).
        syms: (K, 4, 4) near symmetries ``obj_from_obj`` (:func:`near_symmetries`).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, colours: np.ndarray, syms, n_threads: int = 1,
                 blur_px: float = 1.5):
        from nerfpose.render import MeshRenderer

        self.blur_px = blur_px
        self.faces = np.asarray(faces, np.int64)
        self.colours = np.asarray(colours, np.float64)[:, :3]
        self.syms = [np.asarray(S, np.float64) for S in syms]
        self.renderer = MeshRenderer(np.asarray(vertices, np.float64), self.faces, n_threads=n_threads)

    def render(self, K: np.ndarray, cam_from_obj: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
        """(colour (size, size, 3) float, mask (size, size) bool) of the model at a pose."""
        out = self.renderer.render(K, cam_from_obj, size, size, roi=None, outputs=("tri_id", "bary"))
        col = np.zeros((size, size, 3))
        hit = out.mask
        if hit.any():
            col[hit] = out.interpolate(self.faces, self.colours)
        return col, hit

    def choose(self, cam_from_obj: np.ndarray, rgb_crop: np.ndarray, K_crop: np.ndarray,
               mask: np.ndarray | None = None) -> tuple[int, np.ndarray, list[float]]:
        """(index: 0 = the pose itself, k = its k-th look-alike ``cam_from_obj @ syms[k - 1]``; that pose;
        the scores) for an image crop ``rgb_crop`` (S, S, 3) with intrinsics ``K_crop``. Each candidate is
        scored (:func:`colour_score`) where its render and ``mask`` (S, S) bool, when given, overlap."""
        import cv2

        S = rgb_crop.shape[0]
        sig = self.blur_px * S / 64.0

        def feat(x):
            f = chroma_features(x).astype(np.float32)
            return cv2.GaussianBlur(f, (0, 0), sig) if sig > 0 else f

        img = feat(rgb_crop)
        cands = [np.asarray(cam_from_obj, np.float64)] + [cam_from_obj @ T for T in self.syms]
        scores = []
        for T in cands:
            col, hit = self.render(K_crop, T, S)
            scores.append(colour_score(img, feat(col), hit if mask is None else hit & mask))
        k = int(np.argmax(scores))
        return k, cands[k], scores
