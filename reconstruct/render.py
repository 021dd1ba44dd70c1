"""Volume rendering of the grid field along camera rays, with packed samples (torch).

Sampling follows OBJ-NeRF: along each ray only ``[|t_hat| - s, |t_hat| + s]``, where ``|t_hat|`` is
the distance from the camera to the estimated object centre (the NeRF origin) and ``s`` a radius
larger than the object, intersected with the field's box. Candidates every ``step`` mm (jittered
per ray when a generator is given) are kept only where the occupancy grid is set; a no-grad pass then
drops the samples behind the surface (transmittance below ``t_cut``). The remaining samples of all
rays are packed in one list (about ten per ray) and composited:

    C = sum_i T_i a_i c_i,   M = sum_i T_i a_i,   O = sum_i T_i a_i x_i,   D = sum_i T_i a_i t_i

with ``a_i = 1 - exp(-sigma_i delta_i)`` and ``T_i = exp(-sum_{j<i} sigma_j delta_j)``.

Rays: origins (R, 3) and unit directions (R, 3) in the NeRF frame (mm); ``t`` is the distance along
the ray (mm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from nerfpose.reconstruct.appearance import GAMMA, Shading, finish, shade_samples
from nerfpose.reconstruct.field import GridField


@dataclass
class RayBundle:
    """Composited outputs for R rays.

    Attributes:
        rgb: (R, 3) colour in [0, 1] (not composited on a background).
        opacity: (R,) accumulated opacity (the rendered mask).
        xyz: (R, 3) opacity-weighted NeRF-frame point, mm (divide by ``opacity`` for the surface point).
        dist: (R,) opacity-weighted distance along the ray, mm.
        n_samples: number of packed samples used.
        front: (R,) opacity accumulated in front of ``free_t`` (see :func:`render_rays`), or None.
    """

    rgb: torch.Tensor
    opacity: torch.Tensor
    xyz: torch.Tensor
    dist: torch.Tensor
    n_samples: int
    front: torch.Tensor | None = None


def ray_box(o: torch.Tensor, d: torch.Tensor, lo: torch.Tensor, hi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Entry and exit distances (R,), (R,) of rays (o, d) through the box [lo, hi]; exit < entry: miss."""
    inv = 1.0 / torch.where(d.abs() < 1e-12, torch.full_like(d, 1e-12), d)
    t0 = (lo - o) * inv
    t1 = (hi - o) * inv
    tmin = torch.minimum(t0, t1).amax(-1)
    tmax = torch.maximum(t0, t1).amin(-1)
    return tmin.clamp_min(0), tmax


def _segment_excl_cumsum(x: torch.Tensor, ray: torch.Tensor) -> torch.Tensor:
    """Exclusive cumulative sum (S,) of ``x`` within runs of equal, sorted ``ray`` ids (float64 inside)."""
    x64 = x.double()
    cs = torch.cumsum(x64, 0) - x64
    first = torch.ones_like(ray, dtype=torch.bool)
    first[1:] = ray[1:] != ray[:-1]
    seg = torch.cumsum(first.long(), 0) - 1
    return (cs - cs[first][seg]).to(x.dtype)


def sample_interval(o: torch.Tensor, d: torch.Tensor, field: GridField, centre_dist: torch.Tensor,
                    s: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Near/far (R,) mm: ``[|t_hat| - s, |t_hat| + s]`` intersected with the field's box."""
    tn, tf = ray_box(o, d, field.lo, field.hi)
    return torch.maximum(tn, centre_dist - s), torch.minimum(tf, centre_dist + s)


@torch.no_grad()
def _candidates(o, d, near, far, field: GridField, step: float, generator: torch.Generator | None,
                max_candidates: int = 2_000_000):
    """Occupied candidate samples: (ray id (S,), t (S,)) sorted by ray then t.

    Two levels: intervals of ``r * step`` (about two voxels) are tested against the coarse occupancy
    first; only the intervals that pass are split into ``r`` samples tested against the fine grid.
    The result is the same set as testing every ``near + (k + jitter) * step``.
    """
    R = o.shape[0]
    dev = o.device
    r = max(1, int(round(2 * field.voxel_mm / step)))
    step_c = r * step
    n = torch.ceil(((far - near) / step_c).clamp_min(0)).long()
    kmax = int(n.max()) if R else 0
    if kmax == 0:
        return torch.zeros(0, dtype=torch.long, device=dev), torch.zeros(0, device=dev)
    if generator is not None:
        jit = torch.rand(R, generator=generator, device=dev)
    else:
        jit = torch.full((R,), 0.5, device=dev)
    k = torch.arange(kmax, device=dev, dtype=o.dtype)
    rays, ks = [], []
    chunk = max(1, max_candidates // kmax)
    for a in range(0, R, chunk):
        b = min(R, a + chunk)
        tc = near[a:b, None] + (k[None] + 0.5) * step_c
        keep = (tc - 0.5 * step_c < far[a:b, None]) & field.occupied_coarse(o[a:b, None] + tc[..., None] * d[a:b, None])
        idx = torch.nonzero(keep.view(-1))[:, 0]
        rays.append(idx // kmax + a)
        ks.append(idx % kmax)
    ray, kc = torch.cat(rays), torch.cat(ks)
    j = torch.arange(r, device=dev)
    t = near[ray, None] + ((kc * r)[:, None] + j[None] + jit[ray, None]) * step
    ray = ray[:, None].expand(-1, r)
    valid = (t < far[ray]) & field.occupied(o[ray] + t[..., None] * d[ray])
    return ray[valid], t[valid]


#: Samples of a signed-distance field whose section lies more than this many ``beta`` outside the
#: surface are left out (with those that hold no opacity: a ray leaving the surface): NeuS's
#: transmittance telescopes to ``Phi(f) / Phi(f_start)``, so a ray loses at most
#: ``1 - sigmoid(SDF_KEEP_BETA)`` (0.09 %) of its light before reaching that distance, however grazing;
#: on blob's surface stage two thirds of the samples were left out.
SDF_KEEP_BETA = 7.0


def _packed(o, d, near, far, field: GridField, step: float, generator, t_cut: float):
    """Packed sample (ray ids (S,), distances t (S,)) in front of transmittance ``t_cut``; for a
    signed-distance field, only the samples within ``SDF_KEEP_BETA`` of the surface that hold opacity."""
    ray, t = _candidates(o.detach(), d.detach(), near, far, field, step, generator)
    if (t_cut > 0 or field.is_sdf) and len(t):
        with torch.no_grad():
            pts = o.detach()[ray] + t[:, None] * d.detach()[ray]
            if field.is_sdf:
                sd, gap = field.section_depth_and_gap(pts, d.detach()[ray], step)
                keep = (sd > 0) & (gap < SDF_KEEP_BETA * field.sdf_beta_mm)
            else:
                sd = field.query(pts, rgb=False)[0] * step
                keep = torch.ones_like(sd, dtype=torch.bool)
            if t_cut > 0:
                keep &= _segment_excl_cumsum(sd, ray) < -np.log(t_cut)
            ray, t = ray[keep], t[keep]
    return ray, t


def _scale_grad(x: torch.Tensor, k: float) -> torch.Tensor:
    """``x`` whose gradient is scaled by ``k`` (the value is unchanged)."""
    return x if k == 1.0 else x.detach() + k * (x - x.detach())


def render_rays(field: GridField, o: torch.Tensor, d: torch.Tensor, near: torch.Tensor, far: torch.Tensor,
                step: float, generator: torch.Generator | None = None, t_cut: float = 1e-3,
                rgb: bool = True, rgb_geometry_grad: float = 1.0, shading: Shading | None = None,
                group: int = 1, background: torch.Tensor | None = None,
                free_t: torch.Tensor | None = None) -> RayBundle:
    """Render rays (o (R, 3), unit d (R, 3), near/far (R,)) through ``field``; differentiable in the
    field and in ``o``/``d`` (the sample positions), not in near/far or the sample distances.

    ``rgb_geometry_grad`` scales the gradient the colour output sends to the density (the weights);
    below 1 the geometry is driven more by the masks than by texture. With ``shading`` (per-ray or one
    set, :class:`nerfpose.reconstruct.appearance.Shading`) the colour grid is linear albedo, shaded per
    sample with the field's normals and mapped to sRGB after compositing; without, the colour grid is
    the pixel colour itself.

    ``group`` > 1: the rays are ``R / group`` pixels of ``group`` consecutive sub-pixel rays each; the
    outputs are per pixel, the mean over its rays (in linear light before the display curve, as a
    camera integrates over the pixel's area). ``background`` (R / group, 3) sRGB in [0, 1]: the pixel
    colour is the object's over it, ``C + (1 - M) * B`` in linear light (with shading; else in the
    colour grid's space), so that silhouette pixels, which blend object and surroundings, can be
    matched. ``shading`` is per pixel (or one set). ``free_t`` (R,) mm: per ray, the distance along it in
    front of which the field should be empty (-inf: no constraint); ``front`` is then the opacity of the
    samples there (per pixel with ``group``), differentiable in the density."""
    R = o.shape[0]
    ray, t = _packed(o, d, near, far, field, step, generator, t_cut)
    pts = o[ray] + t[:, None] * d[ray]
    sd = field.section_depth(pts, d[ray], step) if field.is_sdf else None
    sigma, col = field.query(pts, rgb=rgb) if rgb or sd is None else (None, None)
    sd = sigma * step if sd is None else sd
    trans = torch.exp(-_segment_excl_cumsum(sd, ray))
    w = trans * (1 - torch.exp(-sd))
    zeros = torch.zeros(R, dtype=w.dtype, device=w.device)
    opacity = zeros.index_add(0, ray, w)
    dist = zeros.index_add(0, ray, w * t)
    xyz = torch.zeros(R, 3, dtype=w.dtype, device=w.device).index_add(0, ray, w[:, None] * pts)
    front = None if free_t is None else zeros.index_add(0, ray, w * (t < free_t[ray]).to(w.dtype))
    wc = _scale_grad(w, rgb_geometry_grad)
    g = int(group)
    if R % g:
        raise ValueError(f"{R} rays are not a whole number of groups of {g}")
    P = R // g
    pix = ray // g if g > 1 else ray
    if g > 1:
        opacity, dist, xyz = opacity.view(P, g).mean(1), dist.view(P, g).mean(1), xyz.view(P, g, 3).mean(1)
        front = None if front is None else front.view(P, g).mean(1)
    if background is not None:
        opc = (1 - _scale_grad(opacity, rgb_geometry_grad)).clamp_min(0)[:, None]
    if rgb and shading is not None:
        sh = shading.per_ray(P)
        col = shade_samples(col, field.query_normals(pts.detach()), sh, pix)
        c_lin = torch.zeros(P, 3, dtype=w.dtype, device=w.device).index_add(0, pix, wc[:, None] * col) / g
        out_rgb = finish(c_lin, sh, None if background is None else opc * background.clamp(0, 1) ** GAMMA)
    elif rgb:
        out_rgb = torch.zeros(P, 3, dtype=w.dtype, device=w.device).index_add(0, pix, wc[:, None] * col) / g
        if background is not None:
            out_rgb = out_rgb + opc * background
    else:
        out_rgb = torch.zeros(P, 3, dtype=w.dtype, device=w.device)
    return RayBundle(out_rgb, opacity, xyz, dist, int(len(t)), front)


@torch.no_grad()
def ray_samples(field: GridField, o: torch.Tensor, d: torch.Tensor, near: torch.Tensor, far: torch.Tensor,
                step: float, t_cut: float = 1e-3) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """The packed samples of rays, frozen: (ray ids (S,), weights (S,), colour grid values (S, 3),
    unit normals (S, 3)) -- what :func:`nerfpose.reconstruct.appearance.fit_shading` needs."""
    ray, t = _packed(o, d, near, far, field, step, None, t_cut)
    pts = o[ray] + t[:, None] * d[ray]
    sigma, col = field.query(pts)
    sd = field.section_depth(pts, d[ray], step) if field.is_sdf else sigma * step
    w = torch.exp(-_segment_excl_cumsum(sd, ray)) * (1 - torch.exp(-sd))
    return ray, w, col, field.query_normals(pts)


def subpixel_offsets(n_pixels: int, samples: int, generator: torch.Generator | None = None,
                     device: str | torch.device = "cpu") -> torch.Tensor:
    """Offsets (n_pixels * samples, 2) px of ``samples`` = k * k rays per pixel, pixel-major: one ray in
    each cell of a k x k split of the pixel square [-0.5, 0.5)^2, at a random place in it with a
    generator (stratified), else at its centre. ``samples`` = 1: the pixel centre (no jitter)."""
    k = int(round(samples ** 0.5))
    if k * k != samples:
        raise ValueError(f"pixel samples must be a square number, got {samples}")
    if samples == 1:
        return torch.zeros(n_pixels, 2, dtype=torch.float64, device=device)
    j = torch.arange(k, dtype=torch.float64, device=device)
    cell = torch.stack(torch.meshgrid(j, j, indexing="xy"), -1).reshape(1, samples, 2)
    if generator is not None:
        r = torch.rand(n_pixels, samples, 2, generator=generator, device=device, dtype=torch.float64)
    else:
        r = torch.full((n_pixels, samples, 2), 0.5, dtype=torch.float64, device=device)
    return ((cell + r) / k - 0.5).reshape(-1, 2)


def camera_rays(K: np.ndarray, nerf_from_cam: np.ndarray, us: np.ndarray, vs: np.ndarray,
                device: str | torch.device = "cpu") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Rays through pixels (us, vs) (P,) of a camera at ``nerf_from_cam`` (4, 4) mm.

    Returns:
        (origins (P, 3), unit directions (P, 3), z per unit distance (P,)) float32 on ``device``.
    """
    d = np.stack([(us - K[0, 2] - K[0, 1] * (vs - K[1, 2]) / K[1, 1]) / K[0, 0], (vs - K[1, 2]) / K[1, 1],
                  np.ones_like(us, dtype=np.float64)], -1)
    norm = np.linalg.norm(d, axis=-1)
    dn = (d / norm[:, None]) @ nerf_from_cam[:3, :3].T
    o = np.broadcast_to(nerf_from_cam[:3, 3], dn.shape)
    f = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32, device=device)  # noqa: E731
    return f(o), f(dn), f(1.0 / norm)


@torch.no_grad()
def render_image(field: GridField, K: np.ndarray, cam_from_nerf: np.ndarray, width: int, height: int, s: float,
                 step: float | None = None, roi: tuple[int, int, int, int] | None = None,
                 chunk: int = 65536, rgb: bool = True, depth_guide: np.ndarray | None = None,
                 band_mm: float | None = None, shading: Shading | None = None, pixel_samples: int = 1,
                 background: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Render a full image of the field.

    Args:
        K: (3, 3). cam_from_nerf: (4, 4) mm. s: sampling radius around the NeRF origin, mm.
        roi: pixel box (x0, y0, x1, y1) to render (default: the projected box of the field).
        depth_guide: optional (H, W) Z depth (mm, 0 = none) of the extracted surface: only those
            pixels are rendered, sampling ``band_mm`` (default 4 voxels) either side of it.
        shading: one appearance set (see :func:`render_rays`; required when the field was fitted with
            an appearance model, else ``rgb`` is the linear albedo).
        pixel_samples: rays per pixel (square number; at the centres of a k x k split of the pixel,
            averaged in linear light: the camera's pixel-area integration, as in training).
        background: optional (H, W, 3) uint8 the object is composited over (``rgb`` then is the
            whole pixel; see :func:`nerfpose.reconstruct.scene.background_estimate`).
    Returns:
        dict of (H, W[, 3]) float32 arrays: ``rgb`` (not composited), ``mask`` (opacity), ``xyz``
        (surface point, NeRF mm; 0 where opacity is 0), ``depth`` (Z, mm).
    """
    from nerfpose.render import box_corners, projected_box

    step = step or field.sample_step_mm
    out = {"rgb": np.zeros((height, width, 3), np.float32), "mask": np.zeros((height, width), np.float32),
           "xyz": np.zeros((height, width, 3), np.float32), "depth": np.zeros((height, width), np.float32)}
    if roi is None:
        corners = box_corners(np.stack([field.lo.cpu().numpy(), field.hi.cpu().numpy()]).astype(np.float64))
        roi = projected_box(K, cam_from_nerf, corners, width, height)
        if roi is None:
            return out
    x0, y0, x1, y1 = roi
    vv, uu = np.mgrid[y0:y1, x0:x1]
    vv, uu = vv.ravel(), uu.ravel()
    if depth_guide is not None:
        keep = depth_guide[vv, uu] > 0
        vv, uu = vv[keep], uu[keep]
        band = band_mm if band_mm is not None else 4 * field.voxel_mm
    us, vs = uu.astype(np.float64), vv.astype(np.float64)
    nerf_from_cam = np.linalg.inv(cam_from_nerf)
    centre_dist = float(np.linalg.norm(cam_from_nerf[:3, 3]))
    ss = int(pixel_samples)
    offs = subpixel_offsets(1, ss).numpy()
    chunk = max(1, chunk // ss)
    for a in range(0, len(us), chunk):
        su = (us[a:a + chunk, None] + offs[None, :, 0]).ravel()
        sv = (vs[a:a + chunk, None] + offs[None, :, 1]).ravel()
        o, d, zf_sub = camera_rays(K, nerf_from_cam, su, sv, field.lo.device)
        zf = zf_sub.view(-1, ss).mean(1)
        cd = torch.full((len(o),), centre_dist, device=o.device)
        near, far = sample_interval(o, d, field, cd, s)
        sl = (vv[a:a + chunk], uu[a:a + chunk])
        if depth_guide is not None:
            z = torch.as_tensor(depth_guide[sl], dtype=torch.float32, device=o.device).repeat_interleave(ss)
            t_hit = z / zf_sub
            near, far = torch.maximum(near, t_hit - band), torch.minimum(far, t_hit + band)
        bg = None if background is None else \
            torch.as_tensor(background[sl] / 255.0, dtype=torch.float32, device=o.device)
        b = render_rays(field, o, d, near, far, step, rgb=rgb, shading=shading, group=ss, background=bg)
        op = b.opacity.clamp_min(1e-8)
        out["rgb"][sl] = b.rgb.cpu().numpy()
        out["mask"][sl] = b.opacity.cpu().numpy()
        xyz = (b.xyz / op[:, None]).cpu().numpy()
        out["xyz"][sl] = np.where(b.opacity.cpu().numpy()[:, None] > 1e-6, xyz, 0)
        out["depth"][sl] = (b.dist / op * zf).cpu().numpy() * (b.opacity.cpu().numpy() > 1e-6)
    return out


def fit_view_shading(field: GridField, K: np.ndarray, cam_from_nerf: np.ndarray, s: float, rgb: np.ndarray,
                     pixels: np.ndarray, init: Shading, step: float | None = None, iters: int = 150,
                     pixel_samples: int = 1, background: np.ndarray | None = None) -> Shading:
    """Test-time appearance of one view: fit its seven shading numbers to the observed colours of
    ``pixels`` with the field frozen (NeRF-W style).

    Args:
        K: (3, 3). cam_from_nerf: (4, 4) mm. s: sampling radius, mm.
        rgb: (H, W, 3) uint8 image of the view. pixels: (P, 2) int (u, v) to fit on (e.g. half of the
            object mask; evaluate on the other half).
        init: a (1, .) starting set (e.g. the training views' mean).
        pixel_samples, background: as in :func:`render_image`.
    """
    from nerfpose.reconstruct.appearance import fit_shading

    step = step or field.sample_step_mm
    offs = subpixel_offsets(1, pixel_samples).numpy()
    us = (pixels[:, 0, None].astype(np.float64) + offs[None, :, 0]).ravel()
    vs = (pixels[:, 1, None].astype(np.float64) + offs[None, :, 1]).ravel()
    o, d, _ = camera_rays(K, np.linalg.inv(cam_from_nerf), us, vs, field.lo.device)
    cd = torch.full((len(o),), float(np.linalg.norm(cam_from_nerf[:3, 3])), device=o.device)
    near, far = sample_interval(o, d, field, cd, s)
    samples = ray_samples(field, o, d, near, far, step)
    target = torch.as_tensor(rgb[pixels[:, 1], pixels[:, 0]] / 255.0, dtype=torch.float32, device=o.device)
    bg = None if background is None else torch.as_tensor(
        background[pixels[:, 1], pixels[:, 0]] / 255.0, dtype=torch.float32, device=o.device)
    return fit_shading(samples, len(o), target, init, iters=iters, group=pixel_samples, background=bg)
