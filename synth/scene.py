"""The scene renderer of the synthetic capture generator (CPU, numpy + open3d ray casting + OpenCV).

The scene, in the world = board frame (OpenCV's board frame, mm; z points into the table):

* the plane z = 0: the printed board (OpenCV's own board image with a white paper margin) lying on a
  finite wooden table (``TABLE_MM`` around the board centre); beyond the table a dim background at no
  depth. Textures are sampled analytically per pixel (ray-plane intersection) with trilinear mip-mapping
  chosen by each pixel's footprint, so the board is area-filtered at any distance and angle;
* foreground meshes (the object, occluders), ray cast (open3d, :class:`RayCaster`) at pixel centres inside
  their projected boxes; pixels where the hit mesh changes (silhouette edges) or whose colour differs
  from a 4-neighbour's by more than ``AA_CONTRAST`` (texture edges, shadow edges) are re-rendered with
  ``AA_SAMPLES`` x ``AA_SAMPLES`` stratified samples and box-filtered, as a camera integrates light over
  its pixel area (pixel-centre sampling of sharp procedural textures aliases, far from a supersampled
  render, in a way no smooth reconstruction could match);
* Lambertian shading by one point light plus ambient light, hard shadows of the foreground on the plane.

Pixel convention: OpenCV's (the centre of pixel (i, j) is at image coordinates (i, j)). Board texel
``u`` of ``board_image`` covers ``[u, u + 1) / px_per_mm`` mm, i.e. its centre is at
``(u + 0.5) / px_per_mm`` mm; the sampling below uses exactly that mapping.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from nerfpose.capture.board import BoardSpec, board_image

TABLE_MM = (900.0, 700.0)  # table size (x, y) around the board centre
AA_SAMPLES = 4  # samples per pixel side at anti-aliased pixels
AA_CONTRAST = 4.0 / 255  # display-value difference to a 4-neighbour that marks a pixel for anti-aliasing
BOARD_PX_PER_MM = 10.0
TABLE_PX_PER_MM = 2.0
INK, PAPER = 0.035, 0.80  # linear albedo of the black print and the white paper
PAPER_TINT = np.array([1.0, 0.985, 0.96], np.float32)


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    return np.power(np.clip(c, 0, 1), 2.2, dtype=np.float32)


_GAMMA_LUT = np.power(np.linspace(0, 1, 4096, dtype=np.float64), 1 / 2.2).astype(np.float32)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> sRGB-ish gamma 2.2 in [0, 1] (a 4096-entry table)."""
    idx = np.clip(c * 4095.0 + 0.5, 0, 4095).astype(np.int32)
    return _GAMMA_LUT[idx]


class MipTexture:
    """A texture with an area-filtered pyramid, sampled with trilinear mip-mapping.

    Args:
        image: (H, W) or (H, W, C) texture whose texel (u, v) covers plane coordinates
            ``[(u - origin_px[0]), (u + 1 - origin_px[0])) / px_per_mm`` mm (likewise v).
        px_per_mm: texels per mm at level 0.
        origin_px: texel coordinates of the plane point (0, 0) mm (a texel *edge*).
        levels: pyramid levels (the image is padded with ``pad_value`` to a multiple of 2^(levels-1)).
    """

    def __init__(self, image: np.ndarray, px_per_mm: float, origin_px: tuple[float, float], levels: int,
                 pad_value: float | tuple = 1.0):
        img = np.asarray(image, np.float32)
        m = 2 ** (levels - 1)
        H, W = img.shape[:2]
        ph, pw = (-H) % m, (-W) % m
        if ph or pw:
            pad = ((0, ph), (0, pw)) + (((0, 0),) if img.ndim == 3 else ())
            img = np.pad(img, pad, mode="edge") if pad_value is None else np.pad(img, pad, constant_values=0)
            if pad_value is not None:
                img[H:, :] = pad_value
                img[:, W:] = pad_value
        self.levels = [img]
        for _ in range(levels - 1):
            a = self.levels[-1]
            self.levels.append(cv2.resize(a, (a.shape[1] // 2, a.shape[0] // 2), interpolation=cv2.INTER_AREA))
        self.px_per_mm = float(px_per_mm)
        self.origin = np.asarray(origin_px, np.float64)
        self.valid_mm = (-self.origin / self.px_per_mm, (np.array([W, H]) - self.origin) / self.px_per_mm)

    def sample(self, X: np.ndarray, Y: np.ndarray, footprint_mm: np.ndarray,
               where: np.ndarray | None = None) -> np.ndarray:
        """Colour at plane points (X, Y) mm with pixel footprints (mm), all (H, W) -> (H, W[, C]) float32.

        Trilinear: bilinear within the two pyramid levels around log2(footprint in texels), blended.
        Only pixels in ``where`` (H, W) bool are sampled (others are 0); points off the texture get
        its edge value.
        """
        X = np.asarray(X, np.float32)
        Y = np.asarray(Y, np.float32)
        chans = self.levels[0].shape[2:]
        out = np.zeros(X.shape + chans, np.float32)
        where = np.ones(X.shape, bool) if where is None else where
        if not where.any():
            return out
        lev = np.clip(np.log2(np.maximum(np.asarray(footprint_mm, np.float32) * self.px_per_mm, 1e-6)), 0,
                      len(self.levels) - 1)
        lev = np.where(where, lev, np.float32(-10.0))  # weight 0 at every level
        lv = lev[where]
        lo, hi = int(np.floor(lv.min())), int(np.ceil(lv.max()))
        for lvl in range(lo, hi + 1):
            w = np.maximum(1.0 - np.abs(lev - lvl), 0.0)
            rows = np.nonzero(w.any(axis=1))[0]
            cols = np.nonzero(w.any(axis=0))[0]
            if len(rows) == 0:
                continue
            box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
            inv = np.float32(0.5 ** lvl)
            mx = (X[box] * np.float32(self.px_per_mm) + np.float32(self.origin[0])) * inv - np.float32(0.5)
            my = (Y[box] * np.float32(self.px_per_mm) + np.float32(self.origin[1])) * inv - np.float32(0.5)
            vals = _remap_image(self.levels[lvl], mx, my)
            out[box] += (w[box][..., None] if chans else w[box]) * vals
        return out


def _remap_image(img: np.ndarray, mx: np.ndarray, my: np.ndarray) -> np.ndarray:
    """cv2.remap in strips (map widths must stay under SHRT_MAX)."""
    if mx.shape[1] < 32000:
        return cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    parts = [cv2.remap(img, mx[:, s:s + 32000], my[:, s:s + 32000], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
             for s in range(0, mx.shape[1], 32000)]
    return np.concatenate(parts, axis=1)


@lru_cache(maxsize=4)
def board_texture(spec: BoardSpec) -> tuple[MipTexture, tuple[float, float, float, float]]:
    """The board's mip texture (reflectance 0 = ink .. 1 = paper) and the paper's extent (x0, y0, x1, y1) mm."""
    img = board_image(spec, BOARD_PX_PER_MM).astype(np.float32) / 255.0
    margin_mm = max(float(spec.margin_mm), 8.0)
    m = int(round(margin_mm * BOARD_PX_PER_MM))
    img = np.pad(img, m, constant_values=1.0)
    tex = MipTexture(img, BOARD_PX_PER_MM, (m, m), levels=7, pad_value=1.0)
    w, h = spec.size_mm
    return tex, (-m / BOARD_PX_PER_MM, -m / BOARD_PX_PER_MM, w + m / BOARD_PX_PER_MM, h + m / BOARD_PX_PER_MM)


@lru_cache(maxsize=2)
def table_texture(seed: int = 7) -> MipTexture:
    """A procedural wood-like table texture (linear RGB), TABLE_MM at TABLE_PX_PER_MM."""
    rng = np.random.default_rng(seed)
    W, H = int(TABLE_MM[0] * TABLE_PX_PER_MM), int(TABLE_MM[1] * TABLE_PX_PER_MM)

    def noise(scale: int, blur: float) -> np.ndarray:
        a = rng.normal(size=(H // scale + 2, W // scale + 2)).astype(np.float32)
        a = cv2.GaussianBlur(a, (0, 0), blur)
        a = cv2.resize(a, (W, H), interpolation=cv2.INTER_CUBIC)
        return a / (a.std() + 1e-6)

    yy = np.arange(H, dtype=np.float32)[:, None] / TABLE_PX_PER_MM
    warp = 14.0 * noise(40, 2.0) + 3.0 * noise(8, 1.5)
    grain = np.sin(2 * np.pi * (yy + warp) / 9.0)
    fine = noise(2, 1.0)
    planks = (np.floor((yy + 0.0 * warp) / 140.0) % 3).astype(np.float32)
    tone = 0.55 + 0.12 * grain + 0.05 * fine + 0.06 * (planks - 1) + 0.05 * noise(60, 3.0)
    gaps = (np.abs(((yy + 70.0) % 140.0) - 70.0) > 69.2).astype(np.float32)
    tone = tone * (1 - 0.6 * gaps)
    base = np.array([0.62, 0.38, 0.20], np.float32)  # sRGB of a mid-brown wood
    srgb = np.clip(tone[..., None] * base / 0.55, 0, 1)
    lin = srgb_to_linear(srgb)
    return MipTexture(lin, TABLE_PX_PER_MM, (W / 2.0, H / 2.0), levels=6, pad_value=None)


@dataclass
class Light:
    """A point light (world position, mm), its intensity at the scene centre, ambient level and tint."""

    position: np.ndarray
    intensity: float = 1.0
    ambient: float = 0.3
    tint: np.ndarray | None = None


class RayCaster:
    """open3d ray casting against one mesh in its own frame (arbitrary rays; used for colour and shadows).

    The ground truth is rendered with :class:`nerfpose.render.MeshRenderer`; this caster only serves the
    colour image (sub-pixel samples) and shadow rays.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, n_threads: int = 0):
        import open3d as o3d

        v = np.asarray(vertices, np.float64)
        self.centre = 0.5 * (v.min(0) + v.max(0))
        self.corners = np.array([[x, y, z] for x in (v.min(0)[0], v.max(0)[0]) for y in (v.min(0)[1], v.max(0)[1])
                                 for z in (v.min(0)[2], v.max(0)[2])])
        self.radius = 0.5 * float(np.linalg.norm(v.max(0) - v.min(0)))
        self.n_threads = n_threads
        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene(nthreads=n_threads)
        self._scene.add_triangles(o3d.core.Tensor((v - self.centre).astype(np.float32)),
                                  o3d.core.Tensor(np.asarray(faces, np.uint32)))

    def _rays(self, origins: np.ndarray, dirs: np.ndarray):
        rays = np.empty((len(dirs), 6), np.float32)
        rays[:, :3] = origins - self.centre
        rays[:, 3:] = dirs
        return self._o3d.core.Tensor(rays)

    def cast(self, origins: np.ndarray, dirs: np.ndarray):
        """Rays (N, 3) + (N, 3) in the mesh frame -> t (N,) (inf = miss), triangle ids (N,), bary (N, 2)."""
        ans = self._scene.cast_rays(self._rays(origins, dirs), nthreads=self.n_threads)
        return (ans["t_hit"].numpy(), ans["primitive_ids"].numpy().astype(np.int64), ans["primitive_uvs"].numpy())

    def occluded(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """(N,) bool: the ray (mesh frame) hits the mesh at t > 0."""
        return self._scene.test_occlusions(self._rays(origins, dirs), nthreads=self.n_threads).numpy()


@dataclass
class Foreground:
    """A mesh placed in the scene: its caster, ``world_from_obj`` (4, 4) and its :class:`SynthObject`."""

    caster: RayCaster
    world_from_obj: np.ndarray
    obj: object


def plane_hits(K: np.ndarray, cam_from_world: np.ndarray, width: int, height: int):
    """Ray / plane (z = 0) intersection for every pixel.

    Returns:
        X, Y: (H, W) float64 plane coordinates (mm), Z: (H, W) float64 camera depth (mm; 0 where the ray
        misses the plane), footprint: (H, W) float32 sqrt of the pixel's area on the plane (mm).
    """
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    C = -R.T @ t
    dx = (np.arange(width) - K[0, 2]) / K[0, 0]
    dy = (np.arange(height) - K[1, 2]) / K[1, 1]
    # world direction of the camera ray (dx, dy, 1): R^T d, split per axis to stay vectorised
    dwx = R[0, 0] * dx[None, :] + R[1, 0] * dy[:, None] + R[2, 0]
    dwy = R[0, 1] * dx[None, :] + R[1, 1] * dy[:, None] + R[2, 1]
    dwz = R[0, 2] * dx[None, :] + R[1, 2] * dy[:, None] + R[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        tz = -C[2] / dwz
    hit = np.isfinite(tz) & (tz > 0)
    Z = np.where(hit, tz, 0.0)
    X = C[0] + Z * dwx
    Y = C[1] + Z * dwy
    X[~hit] = 1e6
    Y[~hit] = 1e6
    # footprint: |dP/du x dP/dv| on the plane = Z^2 / (f_x f_y |n . d_unit| ...): analytic via the
    # plane's homography: area factor = Z^3 / (fx fy |C_z|) for unit-z camera rays
    with np.errstate(divide="ignore", invalid="ignore"):
        area = Z ** 3 / (K[0, 0] * K[1, 1] * abs(C[2]) + 1e-12)
    foot = np.sqrt(np.maximum(area, 0)).astype(np.float32)
    return X, Y, Z, foot, hit


def shade(albedo: np.ndarray, P: np.ndarray, n: np.ndarray, light: Light, shadow: np.ndarray | None = None):
    """Lambertian shading: albedo (N, 3) linear, points P (N, 3) and unit normals n (N, 3) in the world."""
    L = light.position[None, :] - P
    d2 = np.einsum("ij,ij->i", L, L)
    Lu = L / np.sqrt(d2)[:, None]
    cos = np.einsum("ij,ij->i", Lu, n)
    ref2 = float(np.dot(light.position, light.position)) if light.position is not None else 1.0
    diff = np.clip(cos, 0, None) * light.intensity * (ref2 / d2)
    if shadow is not None:
        diff = diff * (1.0 - shadow)
    lum = (light.ambient + diff).astype(np.float32)
    out = albedo * lum[:, None]
    if light.tint is not None:
        out = out * light.tint[None, :]
    return out


def render_colour(K: np.ndarray, cam_from_world: np.ndarray, width: int, height: int, board: BoardSpec,
                  fgs: list[Foreground], light: Light, shadows: bool = True, plane=None) -> np.ndarray:
    """Linear RGB (H, W, 3) float32 of the scene (see the module docstring).

    ``plane``: the result of :func:`plane_hits` for these arguments, if already computed.
    """
    tex, (bx0, by0, bx1, by1) = board_texture(board)
    table = table_texture()
    centre = board.centre_mm
    X, Y, Z, foot, hit = plane if plane is not None else plane_hits(K, cam_from_world, width, height)
    Xf, Yf = X.astype(np.float32), Y.astype(np.float32)
    on_board = hit & (Xf >= bx0) & (Xf < bx1) & (Yf >= by0) & (Yf < by1)
    on_table = hit & ~on_board & (np.abs(Xf - centre[0]) < TABLE_MM[0] / 2) & (np.abs(Yf - centre[1]) < TABLE_MM[1] / 2)
    lit = on_board | on_table
    refl = tex.sample(Xf, Yf, foot, on_board)
    board_col = (INK + (PAPER - INK) * refl)[..., None] * PAPER_TINT
    table_col = table.sample(Xf - np.float32(centre[0]), Yf - np.float32(centre[1]), foot, on_table)
    vy = (np.arange(height, dtype=np.float32) / max(height - 1, 1))[:, None, None]
    bg = np.broadcast_to(np.array([0.10, 0.11, 0.13], np.float32) + (1 - vy) * np.array([0.05, 0.05, 0.06], np.float32),
                         (height, width, 3))
    col = np.where(on_board[..., None], board_col, np.where(on_table[..., None], table_col, bg))
    # Lambertian plane (normal -z): cos = -Lz / |L - P|, inverse-square fall-off normalised at the origin
    Lx, Ly, Lz = (float(c) for c in light.position)
    dx, dy = np.float32(Lx) - Xf, np.float32(Ly) - Yf
    d2 = dx * dx + dy * dy + np.float32(Lz * Lz)
    ref2 = np.float32(Lx * Lx + Ly * Ly + Lz * Lz)
    diff = (np.float32(-Lz) / np.sqrt(d2)) * np.float32(light.intensity) * (ref2 / d2)
    diff = np.maximum(diff, 0)
    if shadows and fgs:
        cand = np.zeros_like(lit)
        for fg in fgs:  # the plane region each mesh can shade: its box corners cast from the light onto z = 0
            box = _shadow_box(fg, light.position)
            if box is not None:
                cand |= (Xf >= box[0]) & (Xf <= box[2]) & (Yf >= box[1]) & (Yf <= box[3])
        ys, xs = np.nonzero(lit & cand)
        P = np.stack([X[ys, xs], Y[ys, xs], np.zeros(len(ys))], -1)
        sh = _shadow(P, light, fgs)
        diff[ys, xs] *= 1.0 - sh
    lum = np.where(lit, np.float32(light.ambient) + diff, np.float32(1.0))
    img = col * lum[..., None]
    if light.tint is not None:
        img *= light.tint
    img = np.ascontiguousarray(img, dtype=np.float32)
    if fgs:
        _composite_foreground(img, K, cam_from_world, width, height, fgs, light, shadows)
    return img


def _shadow_box(fg: Foreground, light_pos: np.ndarray) -> tuple[float, float, float, float] | None:
    """Plane (z = 0) box (x0, y0, x1, y1) mm that contains the shadow of ``fg`` (None: it casts none).

    Each corner of the mesh's bounding box is pushed out from its centre by a margin before the central
    projection from the light, so the box is conservative.
    """
    R, t = fg.world_from_obj[:3, :3], fg.world_from_obj[:3, 3]
    c = fg.caster.corners
    mid = c.mean(0)
    pts = (mid + 1.05 * (c - mid)) @ R.T + t
    Lz = light_pos[2]
    if Lz >= 0 or np.any(pts[:, 2] <= Lz + 1e-6):
        return None if Lz >= 0 else (-1e9, -1e9, 1e9, 1e9)  # light below the plane / inside the box's height
    s = -Lz / (pts[:, 2] - Lz)  # L + s (p - L) has z = 0
    s = np.maximum(s, 1.0)  # a corner under the plane shades at most where it is
    q = light_pos[None, :2] + s[:, None] * (pts[:, :2] - light_pos[None, :2])
    q = np.concatenate([q, pts[:, :2]])
    return (float(q[:, 0].min()) - 1, float(q[:, 1].min()) - 1, float(q[:, 0].max()) + 1, float(q[:, 1].max()) + 1)


def _shadow(P: np.ndarray, light: Light, fgs: list[Foreground]) -> np.ndarray:
    """(N,) 1 where the segment from world point P (N, 3) towards the light hits a foreground mesh."""
    out = np.zeros(len(P), np.float32)
    d = light.position[None, :] - P
    dn = d / np.linalg.norm(d, axis=1, keepdims=True)
    for fg in fgs:
        R, t = fg.world_from_obj[:3, :3], fg.world_from_obj[:3, 3]
        c_w = R @ fg.caster.centre + t
        w = c_w[None, :] - P
        along = w @ np.zeros(3) if len(w) == 0 else np.einsum("ij,ij->i", w, dn)
        perp2 = np.einsum("ij,ij->i", w, w) - along ** 2
        cand = np.nonzero((along > -fg.caster.radius) & (perp2 < fg.caster.radius ** 2))[0]
        if len(cand) == 0:
            continue
        o = (P[cand] - t) @ R
        dd = dn[cand] @ R
        out[cand] = np.maximum(out[cand], fg.caster.occluded(o + 1e-3 * dd, dd).astype(np.float32))
    return out


def _cast_pixels(K: np.ndarray, cam_from_world: np.ndarray, fgs: list[Foreground], u: np.ndarray, v: np.ndarray,
                 boxes: list | None = None):
    """Nearest foreground hit of the camera rays through image points (u, v) (N,).

    ``boxes``: per foreground, a pixel box (x0, y0, x1, y1) outside which it is not cast (None: none).
    Returns (fg index (N,) -1 = none, depth (N,), triangle (N,), bary (N, 2), xyz_obj (N, 3)).
    """
    n = len(u)
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(n)], -1)
    best = np.full(n, np.inf)
    idx = np.full(n, -1, np.int64)
    tri = np.zeros(n, np.int64)
    bary = np.zeros((n, 2), np.float32)
    xyz = np.zeros((n, 3))
    for k, fg in enumerate(fgs):
        if boxes is not None:
            if boxes[k] is None:
                continue
            x0, y0, x1, y1 = boxes[k]
            sel = np.nonzero((u >= x0 - 1) & (u < x1 + 1) & (v >= y0 - 1) & (v < y1 + 1))[0]
        else:
            sel = np.arange(n)
        if len(sel) == 0:
            continue
        T = cam_from_world @ fg.world_from_obj
        R, t = T[:3, :3], T[:3, 3]
        o = -R.T @ t
        d_obj = d_cam[sel] @ R
        th, pr, uv = fg.caster.cast(np.broadcast_to(o, d_obj.shape), d_obj)
        better = np.isfinite(th) & (th > 0) & (th < best[sel])
        s2 = sel[better]
        best[s2] = th[better]
        idx[s2] = k
        tri[s2] = pr[better]
        bary[s2] = uv[better]
        xyz[s2] = o + th[better, None] * d_obj[better]
    return idx, best, tri, bary, xyz


def _shade_hits(cam_from_world, fgs, light, shadows, idx, tri, bary, xyz) -> np.ndarray:
    """Linear colour (N, 3) of foreground hits (all idx >= 0)."""
    out = np.zeros((len(idx), 3), np.float32)
    C = -cam_from_world[:3, :3].T @ cam_from_world[:3, 3]
    for k, fg in enumerate(fgs):
        sel = np.nonzero(idx == k)[0]
        if len(sel) == 0:
            continue
        obj = fg.obj
        tr, ba, p_obj = tri[sel], bary[sel], xyz[sel]
        alb = srgb_to_linear(obj.albedo(tr, ba, p_obj))
        f = obj.faces[tr]
        uu, vv = ba[:, 0:1], ba[:, 1:2]
        vn = obj.vertex_normals
        n_obj = (1 - uu - vv) * vn[f[:, 0]] + uu * vn[f[:, 1]] + vv * vn[f[:, 2]]
        R, t = fg.world_from_obj[:3, :3], fg.world_from_obj[:3, 3]
        n_w = n_obj @ R.T
        n_w /= np.maximum(np.linalg.norm(n_w, axis=1, keepdims=True), 1e-9)
        P = p_obj @ R.T + t
        flip = np.einsum("ij,ij->i", n_w, C[None, :] - P) < 0  # back faces of open meshes face the camera
        n_w[flip] *= -1
        sh = None
        if shadows:  # shadow rays only where the light faces the surface
            sh = np.zeros(len(P), np.float32)
            facing = np.einsum("ij,ij->i", n_w, light.position[None, :] - P) > 0
            sh[facing] = _shadow(P[facing] + 0.05 * n_w[facing], light, fgs)
        out[sel] = shade(alb, P, n_w, light, sh)
    return out


def _composite_foreground(img: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray, width: int, height: int,
                          fgs: list[Foreground], light: Light, shadows: bool) -> None:
    """Cast the foreground meshes at pixel centres, supersample the pixels at silhouette edges and at
    colour edges (``AA_SAMPLES`` x ``AA_SAMPLES``) and blend them over the plane colour in ``img`` (in place)."""
    from nerfpose.render import projected_box

    boxes = [projected_box(K, cam_from_world @ fg.world_from_obj, fg.caster.corners, width, height, margin=3)
             for fg in fgs]
    some = [b for b in boxes if b is not None]
    if not some:
        return
    x0, y0 = min(b[0] for b in some), min(b[1] for b in some)
    x1, y1 = max(b[2] for b in some), max(b[3] for b in some)
    h, w = y1 - y0, x1 - x0
    vv, uu = np.mgrid[y0:y1, x0:x1]
    u, v = uu.ravel().astype(np.float64), vv.ravel().astype(np.float64)
    idx, _, tri, bary, xyz = _cast_pixels(K, cam_from_world, fgs, u, v, boxes)
    id_img = idx.reshape(h, w)
    plane_col = img[y0:y1, x0:x1].reshape(-1, 3).copy()
    sub = plane_col.copy()
    hit = idx >= 0
    if hit.any():
        sub[hit] = _shade_hits(cam_from_world, fgs, light, shadows, idx[hit], tri[hit], bary[hit], xyz[hit])
    # pixels to anti-alias: the hit (which mesh, or none) differs from a 4-neighbour's (silhouette), or a
    # foreground pixel's display value differs from a 4-neighbour's by more than AA_CONTRAST
    srgb = linear_to_srgb(np.clip(sub.reshape(h, w, 3), 0, 1))
    fg_img = id_img >= 0
    e = np.zeros((h, w), bool)
    for a, b in (((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
                 ((slice(1, None), slice(None)), (slice(None, -1), slice(None)))):
        d = id_img[a] != id_img[b]
        d |= (fg_img[a] | fg_img[b]) & (np.abs(srgb[a] - srgb[b]).max(axis=-1) > AA_CONTRAST)
        e[a] |= d
        e[b] |= d
    ei = np.nonzero(e.ravel())[0]
    if len(ei):
        n = AA_SAMPLES
        g = (np.arange(n) + 0.5) / n - 0.5
        offs = np.stack(np.meshgrid(g, g, indexing="xy"), axis=-1).reshape(-1, 2)
        us = (u[ei, None] + offs[None, :, 0]).ravel()
        vs = (v[ei, None] + offs[None, :, 1]).ravel()
        sidx, _, stri, sbary, sxyz = _cast_pixels(K, cam_from_world, fgs, us, vs, boxes)
        col = np.repeat(plane_col[ei], n * n, axis=0)  # the plane colour where a sub-sample misses every mesh
        shit = sidx >= 0
        if shit.any():
            col[shit] = _shade_hits(cam_from_world, fgs, light, shadows, sidx[shit], stri[shit], sbary[shit], sxyz[shit])
        sub[ei] = col.reshape(-1, n * n, 3).mean(axis=1)
    img[y0:y1, x0:x1] = sub.reshape(h, w, 3)
