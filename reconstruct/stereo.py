"""Free space from multi-view stereo: the part of the visual hull that some views see through.

Inside a silhouette the masks say only that a ray meets the object somewhere. Where the object has
texture, stereo says where: a pixel's depth is the one at which its neighbourhood looks the same in
the nearby views (plane-sweep stereo with colour normalised cross-correlation, Collins 1996; the
hypotheses are limited to the span of the visual hull along each ray). Everything on that ray in front
of the surface is empty, whatever colour it would have: this carves a cavity seen only by steep views
over a floor of one colour, which per-voxel colour agreement (:mod:`nerfpose.reconstruct.carve`)
cannot, as its voxel centres land on nearby points of the same colour.

Four rules keep it safe (why: reconstruct/design.md):

* A depth counts only where the match is good (``min_ncc``, the best two of the neighbours, so a
  neighbour that sees something else in front does not veto it) and unique (``min_gap`` above the best
  match elsewhere on the ray), the reference patch has texture (``min_texture``), its window lies in
  the mask, and another view's depth map agrees with it in 3D (``agree_mm``): a repeated pattern, a
  smooth colour ramp or a textureless wall gives no depth rather than a wrong one.
* The kept depths are fused across the views (:func:`fuse_depths`): a pixel's depth becomes the median
  of the other views' points on the same surface, and one that lies behind a surface more views see is
  dropped, so a single view's error behind the surface neither carves nor bounds a ray.
* A voxel is carved only when at least ``min_free`` views see through it to a surface behind, and more
  views see it empty than see it as the surface (a wrong depth in one view does not carve).
* ``margin_vox`` voxels in front of every surface stay: a voxel whose centre lies within a voxel of
  the surface may hold it.

Frames: world (mm), voxel centres ``lo + index * voxel`` as :func:`nerfpose.reconstruct.field.visual_hull`
returns them (grids (nz, ny, nx)); depths are camera z in mm; pixels with centres at integers (OpenCV).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import torch
import torch.nn.functional as F

log = logging.getLogger(__name__)


@dataclass
class StereoStats:
    """What :func:`stereo_carve` did: voxels before / after, depth pixels found and kept (confirmed by
    another view), views used; per view, the pixels found and kept; ``depth``: the kept depth maps
    (N, H, W) camera z mm, nan where no depth counts (the fit's free-space term reads them)."""

    before: int
    after: int
    depth_px: int
    kept_px: int
    views: int
    found_per_view: list[int] = field(default_factory=list)
    kept_per_view: list[int] = field(default_factory=list)
    depth: np.ndarray | None = field(default=None, repr=False, compare=False)


def hull_depth_bounds(solid: np.ndarray, lo: np.ndarray, vox: np.ndarray, K: np.ndarray,
                      cam_from_world: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Camera z of the voxel set's front and back at each pixel (inf / -inf where no voxel projects).

    Args:
        solid: (nz, ny, nx) bool. lo: (3,) world mm of voxel (0, 0, 0). vox: (3,) voxel size, mm.
        K: (3, 3). cam_from_world: (4, 4) mm. size: (width, height) of the image.
    Returns:
        (front, back): (H, W) float64 mm, each voxel splatted as a disc of its projected size.
    """
    W, H = size
    zyx = np.argwhere(solid)
    p = torch.as_tensor((lo + zyx[:, ::-1] * vox) @ cam_from_world[:3, :3].T + cam_from_world[:3, 3])
    z = p[:, 2]
    keep = z > 1e-6
    p, z = p[keep], z[keep]
    uv = (p @ torch.as_tensor(K).T)[:, :2] / z[:, None]
    v_max = float(np.max(vox))
    rad = max(1, int(math.ceil(0.75 * float(K[0, 0]) * v_max / float(z.min())))) if len(z) else 1
    front = torch.full((H * W,), math.inf, dtype=torch.float64)
    back = torch.full((H * W,), -math.inf, dtype=torch.float64)
    u0, v0 = uv[:, 0].round().long(), uv[:, 1].round().long()
    for du in range(-rad, rad + 1):
        for dv in range(-rad, rad + 1):
            if du * du + dv * dv > rad * rad + 1:
                continue
            u, v = u0 + du, v0 + dv
            ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
            idx = v[ok] * W + u[ok]
            front.scatter_reduce_(0, idx, z[ok] - 0.5 * v_max, "amin")
            back.scatter_reduce_(0, idx, z[ok] + 0.5 * v_max, "amax")
    return front.view(H, W).numpy(), back.view(H, W).numpy()


def view_neighbours(cam_from_world: np.ndarray, centre: np.ndarray, k: int = 4, min_deg: float = 5.0,
                    max_deg: float = 35.0) -> list[list[int]]:
    """For each view, the ``k`` views whose direction to ``centre`` is closest, ``min_deg``-``max_deg`` away.

    Args:
        cam_from_world: (N, 4, 4) mm. centre: (3,) world mm (the object's centre).
    Returns:
        N lists of view indices (possibly fewer than ``k``: none in the angle band).
    """
    R, t = cam_from_world[:, :3, :3], cam_from_world[:, :3, 3]
    C = -np.einsum("nji,nj->ni", R, t)  # camera centres, world
    d = C - np.asarray(centre, np.float64)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip(d @ d.T, -1.0, 1.0)))
    ang[(ang < min_deg) | (ang > max_deg)] = np.inf
    order = np.argsort(ang, axis=1)[:, :k]
    return [[int(j) for j in row if np.isfinite(ang[i, j])] for i, row in enumerate(order)]


def _box(x: torch.Tensor, win: int) -> torch.Tensor:
    """Mean over a ``win`` x ``win`` window (clipped at the border) of (B, C, h, w), by running sums."""
    r = win // 2
    for dim in (3, 2):
        n = x.shape[dim]
        pad = [0, 0, 0, 0]
        pad[(3 - dim) * 2:(3 - dim) * 2 + 2] = [r + 1, r]
        c = F.pad(x, pad).cumsum(dim)
        total = c.narrow(dim, win, n) - c.narrow(dim, 0, n)
        i = torch.arange(n)
        count = ((i + r).clamp(max=n - 1) - (i - r).clamp(min=0) + 1).to(x.dtype)
        x = total / (count if dim == 3 else count[:, None])
    return x


def matching_images(rgb: np.ndarray, blur_px: float = 1.0) -> np.ndarray:
    """(N, H, W, 3) uint8 views -> float32 in [0, 1], Gaussian-blurred with sigma ``blur_px`` (0: not):
    the images :func:`sweep_depth` matches (pixel noise averaged out before the correlation)."""
    img = rgb.astype(np.float32) / 255.0
    if blur_px > 0:
        img = np.stack([cv2.GaussianBlur(x, (0, 0), blur_px) for x in img])
    return img


def sweep_depth(i: int, neighbours: list[int], img: np.ndarray, mask: np.ndarray, K: np.ndarray,
                cam_from_world: np.ndarray, front: np.ndarray, back: np.ndarray, step_mm: float = 1.0,
                win: int = 5, max_steps: int = 200, unique_mm: float = 4.0, second_out: dict | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Plane-sweep depth of view ``i``'s masked pixels between the hull's ``front`` and ``back``.

    Hypothesis k of a pixel lies at z = front + k * ``step_mm`` (so a window's hypotheses form a surface
    parallel to the hull's front). Its score is the colour NCC over a ``win`` x ``win`` window against
    each neighbour's image warped there, averaged over the best two neighbours (one that sees an
    occluder instead may disagree).

    Args:
        i: reference view. neighbours: its neighbour views. img: (N, H, W, 3) float32 in [0, 1].
        mask: (H, W) bool of view i. K: (N, 3, 3). cam_from_world: (N, 4, 4) mm.
        front, back: (H, W) hull bounds of view i (:func:`hull_depth_bounds`).
    Returns:
        (depth mm, score in [-1, 1], gap = score minus the best score farther than ``unique_mm`` from
        the depth, texture = the window's colour variance), each (H, W); depth is nan
        off the hull and where the window leaves the mask. With ``second_out`` (a dict), its "depth" and
        "score" are set to that other peak's (H, W) (nan / -1 where none): an ambiguous pixel's second
        hypothesis, which :func:`supported_peaks` may take when the other views' points support it.
    """
    H, W = mask.shape
    depth = np.full((H, W), np.nan)
    score = np.full((H, W), -1.0)
    gap = np.zeros((H, W))
    texture = np.zeros((H, W))
    if second_out is not None:
        second_out.update(depth=np.full((H, W), np.nan), score=np.full((H, W), -1.0))
    # only pixels whose whole window lies in the mask: a window across the outline matches the
    # background behind it as well as the object
    inner = -F.max_pool2d(-torch.as_tensor(mask, dtype=torch.float32)[None, None], win, 1, win // 2)[0, 0]
    m = (inner.numpy() > 0.5) & np.isfinite(front)
    if not m.any() or not neighbours:
        return depth, score, gap, texture
    vs, us = np.nonzero(m)
    v0, v1 = max(0, vs.min() - win), min(H, vs.max() + win + 1)
    u0, u1 = max(0, us.min() - win), min(W, us.max() + win + 1)
    sub = m[v0:v1, u0:u1]
    fr, bk = front[v0:v1, u0:u1].copy(), back[v0:v1, u0:u1].copy()
    off = ~np.isfinite(fr)  # window pixels off the hull: the crop's span, so every window is defined
    fr[off], bk[off] = fr[~off].min(), bk[~off].max()
    n = int(min(max_steps, math.ceil(float((bk - fr)[sub].max()) / step_mm) + 1))
    z = torch.as_tensor(fr, dtype=torch.float32)[None] + torch.arange(n, dtype=torch.float32)[:, None, None] * step_mm
    valid = z <= torch.as_tensor(bk, dtype=torch.float32)[None] + 1e-3  # (n, h, w)
    uu, vv = np.meshgrid(np.arange(u0, u1, dtype=np.float64), np.arange(v0, v1, dtype=np.float64))
    ray = np.stack([uu, vv, np.ones_like(uu)], -1) @ np.linalg.inv(K[i]).T  # (h, w, 3), z = 1
    f32 = lambda a: torch.as_tensor(np.asarray(a, np.float32))  # noqa: E731
    # a hypothesis' point seen from view j: z * (P_j @ world_from_cam_i) @ ray + P_j's translation,
    # one (h, w, 3) product per neighbour instead of a world point per hypothesis
    world_from_cam = np.linalg.inv(cam_from_world[i])
    ref = torch.as_tensor(img[i, v0:v1, u0:u1]).permute(2, 0, 1)[None]
    m_ref = _box(ref, win)
    var_ref = (_box(ref * ref, win) - m_ref * m_ref).sum(1)  # (1, h, w)
    per = []
    for j in neighbours:
        j_from_i = cam_from_world[j] @ world_from_cam
        a = f32(ray @ (K[j] @ j_from_i[:3, :3]).T)  # (h, w, 3)
        b = f32(K[j] @ j_from_i[:3, 3])  # (3,)
        uvw = z[..., None] * a[None] + b
        zj = uvw[..., 2].clamp_min(1e-6)
        grid = torch.stack([(uvw[..., 0] / zj + 0.5) / W * 2 - 1, (uvw[..., 1] / zj + 0.5) / H * 2 - 1], -1)
        src = torch.as_tensor(img[j]).permute(2, 0, 1)[None].expand(n, -1, -1, -1)
        warped = F.grid_sample(src, grid.float(), mode="bilinear", padding_mode="border", align_corners=False)
        m_w = _box(warped, win)
        var_w = _box((warped * warped).sum(1, keepdim=True), win)[:, 0] - (m_w * m_w).sum(1)
        cov = _box((warped * ref).sum(1, keepdim=True), win)[:, 0] - (m_w * m_ref).sum(1)
        ncc = cov / torch.sqrt(var_ref * var_w + 1e-10)
        per.append(torch.where(valid, ncc, torch.tensor(-1.0)))
    s = torch.stack(per)
    s = s.topk(min(2, len(per)), dim=0).values.mean(0)
    best, k_best = s.max(0)
    # the peak's distinctness: the best other peak (a local maximum along the ray) farther than
    # ``unique_mm`` from it. A repeated pattern has a second peak, a smooth colour ramp a plateau (every
    # hypothesis a local maximum): such a pixel's depth says nothing.
    low = torch.full_like(s[:1], -1.0)
    peak = (s >= torch.cat([low, s[:-1]])) & (s >= torch.cat([s[1:], low]))
    far = (torch.arange(n)[:, None, None] - k_best[None]).abs() * step_mm > unique_mm
    second, k_second = torch.where(peak & far, s, torch.tensor(-1.0)).max(0)
    d = fr + k_best.numpy().astype(np.float64) * step_mm
    if second_out is not None:
        d2, s2 = second_out["depth"], second_out["score"]
        exists = sub & (second.numpy() > -1.0)  # -1: no other peak far enough along the ray
        d2[v0:v1, u0:u1][exists] = (fr + k_second.numpy().astype(np.float64) * step_mm)[exists]
        s2[v0:v1, u0:u1][exists] = second.numpy()[exists]
    depth[v0:v1, u0:u1][sub] = d[sub]
    score[v0:v1, u0:u1][sub] = best.numpy()[sub]
    gap[v0:v1, u0:u1][sub] = (best - second).numpy()[sub]
    texture[v0:v1, u0:u1] = var_ref[0].numpy()
    return depth, score, gap, texture


def agreeing_depths(depth: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray, neighbours: list[list[int]],
                    agree_mm: float = 2.0) -> np.ndarray:
    """Depths that at least one neighbour's depth map confirms: the 3D point, seen from the neighbour,
    lies within ``agree_mm`` of the depth that neighbour found at its pixel. (N, H, W) mm, nan elsewhere."""
    N, H, W = depth.shape
    out = np.full_like(depth, np.nan)
    for i in range(N):
        vs, us = np.nonzero(np.isfinite(depth[i]))
        z = depth[i, vs, us]
        world_from_cam = np.linalg.inv(cam_from_world[i])
        X = (np.stack([us, vs, np.ones_like(us)], -1) @ np.linalg.inv(K[i]).T * z[:, None]) \
            @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]
        ok_any = np.zeros(len(z), bool)
        for j in neighbours[i]:
            p = X @ cam_from_world[j, :3, :3].T + cam_from_world[j, :3, 3]
            uvw = p @ K[j].T
            u = np.round(uvw[:, 0] / uvw[:, 2]).astype(np.int64)
            v = np.round(uvw[:, 1] / uvw[:, 2]).astype(np.int64)
            inside = (u >= 0) & (u < W) & (v >= 0) & (v < H) & (p[:, 2] > 0)
            dj = np.full(len(z), np.nan)
            dj[inside] = depth[j, v[inside], u[inside]]
            with np.errstate(invalid="ignore"):
                ok_any |= np.abs(dj - p[:, 2]) < agree_mm
        out[i, vs[ok_any], us[ok_any]] = z[ok_any]
    return out


class _Points:
    """The depth maps' points in world mm, by view, and the views near each view (direction to ``centre``
    within ``max_deg``): what :func:`fuse_depths` and :func:`supported_peaks` project into a view."""

    def __init__(self, depth: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray, max_deg: float,
                 centre: np.ndarray | None):
        N = len(depth)
        pts, owner = [], []
        for j in range(N):
            vs, us = np.nonzero(np.isfinite(depth[j]))
            z = depth[j, vs, us]
            Xc = np.stack([us, vs, np.ones_like(us)], -1) @ np.linalg.inv(K[j]).T * z[:, None]
            wfc = np.linalg.inv(cam_from_world[j])
            pts.append(Xc @ wfc[:3, :3].T + wfc[:3, 3])
            owner.append(np.full(len(z), j, np.int64))
        self.X = torch.as_tensor(np.concatenate(pts))  # (M, 3) world mm, float64
        self.own = torch.as_tensor(np.concatenate(owner))
        self.near = np.ones((N, N), bool)
        if centre is not None and max_deg < 180.0:
            C = -np.einsum("nji,nj->ni", cam_from_world[:, :3, :3], cam_from_world[:, :3, 3])
            d = C - np.asarray(centre, np.float64)
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            self.near = np.degrees(np.arccos(np.clip(d @ d.T, -1.0, 1.0))) <= max_deg
        self.K, self.T = K, cam_from_world

    def nearest(self, i: int, pixels: torch.Tensor, size: tuple[int, int]) -> torch.Tensor | None:
        """(views, P) float64: per other near view, the camera-i z (mm) of its nearest point projecting
        onto each of view i's ``pixels`` ((P,) flat indices v * W + u), +inf where none; None: no point."""
        W, H = size
        others = torch.as_tensor(self.near[i])[self.own] & (self.own != i)
        if not others.any() or len(pixels) == 0:
            return None
        T, K = self.T[i], self.K[i]
        p = self.X[others] @ torch.as_tensor(T[:3, :3]).T + torch.as_tensor(T[:3, 3])
        uvw = p @ torch.as_tensor(K).T
        z = p[:, 2]
        ok = z > 1e-6
        u = torch.round(uvw[:, 0] / z.clamp_min(1e-6))
        v = torch.round(uvw[:, 1] / z.clamp_min(1e-6))
        ok &= (u >= 0) & (u < W) & (v >= 0) & (v < H)
        pos = torch.full((H * W,), -1, dtype=torch.long)
        pos[pixels] = torch.arange(len(pixels))
        q = pos[(v[ok] * W + u[ok]).long()]
        keep = q >= 0
        if not keep.any():
            return None
        _, slot = torch.unique(self.own[others][ok][keep], return_inverse=True)
        zmin = torch.full((int(slot.max()) + 1, len(pixels)), math.inf, dtype=torch.float64)
        zmin.view(-1).scatter_reduce_(0, slot * len(pixels) + q[keep], z[ok][keep], "amin")
        return zmin


def _fuse_at(z: torch.Tensor, zmin: torch.Tensor, band_mm: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Depths ``z`` (P,) against the other views' nearest points ``zmin`` (views, P): the median of ``z``
    and the points within ``band_mm`` of it, the views within the band and the views further in front."""
    band = (zmin - z[None]).abs() <= band_mm
    n_front = (zmin < z[None] - band_mm).sum(0)
    obs = torch.cat([z[None], torch.where(band, zmin, torch.tensor(math.nan, dtype=zmin.dtype))])
    return torch.nanmedian(obs, 0).values, band.sum(0), n_front


def fuse_depths(depth: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray, band_mm: float = 3.0,
                max_deg: float = 60.0, centre: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Each view's depths fused with the other views' (depth-map fusion, Merrell et al. 2007): the
    other views' points are projected into the view (the nearest per pixel and view); those within
    ``band_mm`` of the pixel's depth are observations of the same surface, and the fused depth is the
    median of them and the pixel's own. Points more than ``band_mm`` in front say the depth lies behind
    a surface another view sees (a free-space violation); where more views say so than agree, the
    depth is dropped.

    Why: a single view's depth is noisy (a millimetre or two at these baselines), and a depth found
    behind the surface carves into it once a ray is bounded by it; the median of several views' is
    tighter and an outlier in one view does not move it.

    Args:
        depth: (N, H, W) camera z mm, nan where none (e.g. :func:`agreeing_depths`).
        K: (N, 3, 3). cam_from_world: (N, 4, 4) mm.
        max_deg, centre: only views whose direction to ``centre`` (world mm) is within ``max_deg`` of
            this view's are compared (None: all views).
    Returns:
        (fused (N, H, W) mm, nan where none or dropped; views (N, H, W) int, the observations fused).
    """
    N, H, W = depth.shape
    pts = _Points(depth, K, cam_from_world, max_deg, centre)
    out = depth.copy()
    count = np.isfinite(depth).astype(np.int32)
    for i in range(N):
        di = torch.as_tensor(depth[i]).reshape(-1)
        has = torch.isfinite(di)
        zmin = pts.nearest(i, torch.nonzero(has)[:, 0], (W, H))
        if zmin is None:
            continue
        fused, n_band, n_front = _fuse_at(di[has], zmin, band_mm)
        fused[n_front > n_band] = math.nan
        res = torch.full_like(di, math.nan)
        res[has] = fused
        out[i] = res.view(H, W).numpy()
        cnt = torch.zeros(H * W, dtype=torch.int32)
        cnt[has] = (n_band + 1).to(torch.int32)
        count[i] = cnt.view(H, W).numpy() * np.isfinite(out[i])
    return out, count


def supported_peaks(fused: np.ndarray, candidates: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray,
                    band_mm: float = 3.0, min_views: int = 2, max_deg: float = 60.0,
                    centre: np.ndarray | None = None) -> np.ndarray:
    """Depths for the pixels that have none, from their own photo-consistent hypotheses that the other
    views' fused points support: of a pixel's ``candidates`` (good matches that failed the uniqueness
    rule: a window across an occluding edge matches both the edge and the surface behind it), the nearest
    one that at least ``min_views`` other views put a point on (within ``band_mm``), with fewer views
    seeing a surface further in front; it takes the fused value (the median, as :func:`fuse_depths`).

    Why: low in a cavity a pixel's window straddles the rim, whose texture gives a second peak, so the
    uniqueness rule leaves the floor without depths; the views that see that floor unoccluded decide
    between the pixel's two hypotheses. A hypothesis only counts where the pixel's own window matches at
    it, so another view's point behind a surface the pixel sees (no match there) adds nothing.

    Args:
        fused: (N, H, W) camera z mm, nan where none (:func:`fuse_depths`). candidates: (N, C, H, W)
            camera z mm of each pixel's hypotheses, nan where none. K, cam_from_world: as there.
    Returns:
        (N, H, W): ``fused`` with the supported hypotheses added.
    """
    N, H, W = fused.shape
    pts = _Points(fused, K, cam_from_world, max_deg, centre)
    out = fused.copy()
    for i in range(N):
        cand = torch.as_tensor(candidates[i]).reshape(candidates.shape[1], -1)  # (C, HW)
        want = torch.isfinite(cand).any(0) & ~torch.isfinite(torch.as_tensor(fused[i]).reshape(-1))
        pix = torch.nonzero(want)[:, 0]
        zmin = pts.nearest(i, pix, (W, H))
        if zmin is None:
            continue
        best = torch.full((len(pix),), math.inf, dtype=torch.float64)
        value = torch.full((len(pix),), math.nan, dtype=torch.float64)
        for c in range(cand.shape[0]):
            z = cand[c, pix]
            fz, n_band, n_front = _fuse_at(torch.nan_to_num(z, nan=-1e9), zmin, band_mm)
            ok = torch.isfinite(z) & (n_band >= min_views) & (n_front < n_band) & (z < best)
            best = torch.where(ok, z, best)
            value = torch.where(ok, fz, value)
        res = torch.as_tensor(out[i]).reshape(-1).clone()
        res[pix] = torch.where(torch.isfinite(value), value, res[pix])
        out[i] = res.view(H, W).numpy()
    return out


def stereo_carve(solid: np.ndarray, lo: np.ndarray, hi: np.ndarray, rgb: np.ndarray, masks: np.ndarray,
                 K: np.ndarray, cam_from_world: np.ndarray, centre: np.ndarray, k: int = 4,
                 step_mm: float = 1.0, win: int = 7, blur_px: float = 1.0, min_ncc: float = 0.7,
                 min_gap: float = 0.1, min_texture: float = 0.001,
                 agree_mm: float = 2.0, fuse_mm: float | None = 3.0, fuse_deg: float = 60.0,
                 rescue_views: int | None = 2, min_free: int = 2, margin_vox: float = 1.0,
                 board_z_mm: float | None = None) -> tuple[np.ndarray, StereoStats]:
    """Carve the voxels of ``solid`` that stereo depth shows to be empty (see the module docstring).

    Args:
        solid: (nz, ny, nx) bool, the visual hull. lo, hi: (3,) world mm of the first / last voxel centre.
        rgb: (N, H, W, 3) uint8 views. masks: (N, H, W) bool. K: (N, 3, 3). cam_from_world: (N, 4, 4) mm.
        centre: (3,) world mm, the object's centre (neighbours are chosen by direction to it).
        k, step_mm, win: neighbours per view, depth step, NCC window (px).
        blur_px: Gaussian blur (sigma, px) of the images before matching (0: none). A renderer's sample
            noise or a sensor's lowers every window's NCC (most depths then fail ``min_ncc`` and
            ``min_gap``); blurred, the texture coarser than a pixel still matches.
        min_ncc, min_gap, min_texture, agree_mm: when a depth counts. min_free, margin_vox: when a voxel is carved.
        fuse_mm, fuse_deg: the kept depths fused with the other views' within ``fuse_deg`` (band ``fuse_mm``,
            :func:`fuse_depths`; None: the kept depths as they are).
        rescue_views: with ``fuse_mm``, a pixel without a depth takes its best or second hypothesis
            (score above ``min_ncc``, textured) where this many other views' fused points support it
            (:func:`supported_peaks`; None: not).
        board_z_mm: world z of the board plane (the object at smaller z): the hull's cone beyond it is
            never seen, so it does not widen the depth search (None: the whole hull).
    Returns:
        (carved solid (nz, ny, nx) bool, :class:`StereoStats`).
    """
    nz, ny, nx = solid.shape
    lo = np.asarray(lo, np.float64)
    vox = (np.asarray(hi, np.float64) - lo) / (np.array([nx, ny, nz]) - 1)
    img = matching_images(rgb, blur_px)
    N, H, W = masks.shape
    nbs = view_neighbours(cam_from_world, centre, k)
    seen = solid.copy()
    if board_z_mm is not None:
        z_of_layer = lo[2] + np.arange(nz) * vox[2]
        seen[z_of_layer > board_z_mm + vox[2]] = False
    depth = np.full((N, H, W), np.nan)
    rescue = fuse_mm is not None and rescue_views is not None
    cand = np.full((N, 2, H, W), np.nan, np.float32) if rescue else None
    found = []
    for i in range(N):
        front, back = hull_depth_bounds(seen, lo, vox, K[i], cam_from_world[i], (W, H))
        second: dict = {}
        d, s, gap, tex = sweep_depth(i, nbs[i], img, masks[i], K, cam_from_world, front, back, step_mm, win,
                                     second_out=second if rescue else None)
        good = (s > min_ncc) & (gap > min_gap) & (tex > min_texture)
        depth[i][good] = d[good]
        found.append(int(good.sum()))
        if rescue:
            ambiguous = ~good & (tex > min_texture)
            cand[i, 0][ambiguous & (s > min_ncc)] = d[ambiguous & (s > min_ncc)]
            two = ambiguous & (second["score"] > min_ncc)
            cand[i, 1][two] = second["depth"][two]
    depth = agreeing_depths(depth, K, cam_from_world, nbs, agree_mm)
    if fuse_mm is not None:
        depth, _ = fuse_depths(depth, K, cam_from_world, fuse_mm, fuse_deg, centre)
    if rescue:
        depth = supported_peaks(depth, cand, K, cam_from_world, fuse_mm, rescue_views, fuse_deg, centre)
    confirmed = depth
    kept = [int(k) for k in np.isfinite(depth).sum((1, 2))]
    # A voxel is compared with the nearest surface around its pixel (3 x 3): its centre projects up to
    # half a pixel off that pixel's ray, and near a silhouette or a step the next ray may meet a surface
    # far behind.
    known = np.isfinite(depth)
    depth = np.where(known, depth, np.inf)
    depth = -F.max_pool2d(torch.as_tensor(-depth)[:, None], 3, 1, 1)[:, 0].numpy()
    depth[~known] = np.nan
    zyx = np.argwhere(solid)
    P = lo + zyx[:, ::-1] * vox
    margin = margin_vox * float(vox.max())
    free = np.zeros(len(P), np.int32)
    surface = np.zeros(len(P), np.int32)
    for i in range(N):
        p = P @ cam_from_world[i, :3, :3].T + cam_from_world[i, :3, 3]
        uvw = p @ K[i].T
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.round(uvw[:, 0] / uvw[:, 2])
            v = np.round(uvw[:, 1] / uvw[:, 2])
        inside = (p[:, 2] > 0) & (u >= 0) & (u < W) & (v >= 0) & (v < H)
        d = np.full(len(P), np.nan)
        d[inside] = depth[i, v[inside].astype(np.int64), u[inside].astype(np.int64)]
        with np.errstate(invalid="ignore"):
            free += p[:, 2] < d - margin
            surface += np.abs(p[:, 2] - d) <= margin
    carve = (free >= min_free) & (free >= surface)
    out = solid.copy()
    out[tuple(zyx[carve].T)] = False
    stats = StereoStats(int(solid.sum()), int(out.sum()), sum(found), sum(kept), N, found, kept, confirmed)
    log.debug("stereo carving: %d -> %d voxels (%d depth pixels, %d agreeing, %d views)",
              stats.before, stats.after, stats.depth_px, stats.kept_px, N)
    return out, stats


def free_bound(depth_pad: torch.Tensor, frame: torch.Tensor, u: torch.Tensor, v: torch.Tensor,
               offset: torch.Tensor | None, radius_px: float) -> torch.Tensor:
    """The depth (camera z, mm) in front of which a ray is free: the nearest confirmed depth among the
    pixel centres closer than ``radius_px`` (in x and in y) to the ray's point on the image.

    A ray through a pixel's centre (``offset`` 0) with ``radius_px`` 1 is bounded by that pixel's own
    depth; a ray at a sub-pixel offset by the nearest of the four centres around it (its bilinear
    stencil), so a depth step between two pixels bounds the ray by the nearer side. 1.5 at the centre is
    the whole 3 x 3 neighbourhood (on a wall seen obliquely that lies a few millimetres in front of the
    wall: the space there stays unconstrained).

    Args:
        depth_pad: (N, H + 2, W + 2) confirmed depths with a one-pixel border, +inf where none.
        frame, u, v: (R,) long, a ray's view and pixel. offset: (R, 2) px of the ray's point from the
            pixel centre (None: 0). radius_px: see above.
    Returns:
        (R,) float, +inf where no depth bounds the ray.
    """
    best = torch.full(frame.shape, math.inf, dtype=depth_pad.dtype, device=depth_pad.device)
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            d = depth_pad[frame, v + 1 + dv, u + 1 + du]
            if offset is None:
                near = max(abs(du), abs(dv)) < radius_px
                if not near:
                    continue
            else:
                near = ((du - offset[:, 0]).abs() < radius_px) & ((dv - offset[:, 1]).abs() < radius_px)
                d = torch.where(near, d, torch.tensor(math.inf, dtype=d.dtype, device=d.device))
            best = torch.minimum(best, d)
    return best
