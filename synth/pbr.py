"""Physically based renderer of the synthetic capture generator (Mitsuba 3 path tracing on the CPU).

``SynthConfig(renderer="pbr")`` renders the colour images of the same scene description as the basic
renderer (:mod:`nerfpose.synth.scene`): the object (or mesh file) standing on the printed board,
the wooden table, the capture's trajectory, the test views' occluders, the per-frame light of
:func:`nerfpose.synth.generate.make_light`, with light transport by Monte Carlo path tracing:

* lights: a square area light (``LIGHT_SIZE_MM``) at the frame's light position facing the object (soft
  shadows), and an environment (a procedural sky seen through the room's open top; ``Light.ambient``
  scales it, ``Light.tint`` tints both);
* a room: the board (paper, rough plastic), the table (varnished wood) around it, a tiled floor around
  the table, all in the plane z = 0 (no overlaps: each has a hole where the next one lies), and four
  plastered walls ``ROOM_HALF_MM`` from the board centre, ``WALL_HEIGHT_MM`` high; inter-reflection
  between all of them (``MAX_DEPTH`` path vertices);
* materials per object (:attr:`SynthObject.material`, see ``MATERIALS``): matte, rough plastic, glossy
  glaze, satin, tinted metal, chrome; the object's colour function is baked into a per-triangle texture
  atlas (:func:`bake_atlas`), so any object or mesh file renders with its own colours;
* ``spp`` samples per pixel, box-filtered over the pixel's area (as a sensor integrates its pixel);
  motion blur by averaging sub-frames along the camera path (the ground truth is the middle pose).

Sensor noise, exposure gain, lens distortion and JPEG are applied by :mod:`nerfpose.synth.generate` to
the linear image this module returns, as for the basic renderer. The ground truth (depth, masks, NOCS)
is rendered by :class:`nerfpose.render.MeshRenderer` as for the basic renderer; the background depth
(:meth:`PbrScene.background_depth`: the plane z = 0 and the walls) is the room's, analytically.

Camera: OpenCV pinhole K (zero skew; fx != fy allowed). Mitsuba's film pixel (i, j) covers
[i, i + 1) x [j, j + 1) with its centre at i + 0.5, OpenCV's pixel (i, j) is centred at (i, j): the
principal point is passed to Mitsuba as cx + 0.5, cy + 0.5 in film coordinates; Mitsuba's camera frame
is OpenCV's rotated 180 degrees about z, and fx != fy is a scale of the camera frame's y axis in the
sensor's to_world. Tests check it against the mesh renderer to the pixel (shape-index and depth passes
at pixel centres).

Variants: ``llvm_ad_rgb`` (vectorised, JIT-compiled, needs libLLVM) when it works here, else
``scalar_rgb``. Mitsuba 3.9's llvm variant aborts the process on LLVM 15, so whether it works is probed
once per process in a subprocess (:func:`pick_variant`). Deterministic for a seed and a variant with one
thread (the default): the film's sample accumulation is then in a fixed order.
"""

from __future__ import annotations

import atexit
import gc
import logging
import os
import subprocess
import sys
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from nerfpose.capture.board import BoardSpec
from nerfpose.errors import InputError
from nerfpose.geometry import invert_T

log = logging.getLogger(__name__)

VARIANTS = ("auto", "llvm_ad_rgb", "scalar_rgb")
ROOM_HALF_MM = 1500.0
WALL_HEIGHT_MM = 1600.0
LIGHT_SIZE_MM = 300.0
FIREFLY_CHUNKS = 4  # median of means over this many chunks of the samples (PbrScene.render)
NEAR_CLIP_MM = 1.0  # Mitsuba starts camera rays on the near plane Z = NEAR_CLIP_MM
MAX_DEPTH = 4  # path vertices: direct light and two bounces of inter-reflection
LIGHT_RADIANCE = 26.0  # area light radiance per unit Light.intensity (paper near 0.8 linear in full light)
SKY_RADIANCE = 0.55  # environment radiance per unit Light.ambient
ATLAS_TEXELS_PER_MM = 4.0
ATLAS_MAX_TEXELS = 6_000_000

# Material name -> Mitsuba BSDF (``tex``: the object's colour texture).
MATERIALS = ("matte", "plastic", "satin", "glaze", "metal", "chrome")


def _bsdf(material: str, tex: dict) -> dict:
    if material == "matte":
        b = {"type": "diffuse", "reflectance": tex}
    elif material == "plastic":
        b = {"type": "roughplastic", "alpha": 0.25, "diffuse_reflectance": tex}
    elif material == "satin":
        b = {"type": "roughplastic", "alpha": 0.12, "diffuse_reflectance": tex}
    elif material == "glaze":  # glazed ceramic: a smooth clear coat over the colour
        b = {"type": "roughplastic", "alpha": 0.05, "diffuse_reflectance": tex}
    elif material == "metal":  # printed tin: the print's colour tints the metal's reflection
        b = {"type": "roughconductor", "material": "Al", "alpha": 0.1, "specular_reflectance": tex}
    elif material == "chrome":
        b = {"type": "roughconductor", "material": "Cr", "alpha": 0.02}
    else:
        raise InputError(f"unknown material {material!r}; known: {', '.join(MATERIALS)}", field="material")
    return {"type": "twosided", "bsdf": b}


# --------------------------------------------------------------------------------------------------
# Variant


_PROBE = r"""
import mitsuba as mi, drjit as dr
mi.set_variant('llvm_ad_rgb'); dr.set_thread_count(1)
s = mi.load_dict({'type': 'scene', 'integrator': {'type': 'path'}, 'sensor': {'type': 'perspective', 'film': {'type': 'hdrfilm', 'width': 8,
    'height': 8}}, 'sh': {'type': 'sphere', 'center': [0, 0, 3]}, 'em': {'type': 'constant'}})
import numpy as np; print('ok', float(np.asarray(mi.render(s, spp=2)).mean()))
"""


@lru_cache(maxsize=1)
def _llvm_probe() -> str | None:
    """None when the llvm variant renders in a child process here, else the reason it does not."""
    try:
        p = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, errors="replace", timeout=120,
                           env={**os.environ, "OMP_NUM_THREADS": "1"})
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"probe failed: {e}"
    if p.returncode == 0 and "ok" in p.stdout:
        return None
    tail = (p.stderr.strip().splitlines() or [f"exit status {p.returncode}"])[-1]
    return f"exit status {p.returncode}: {tail[:200]}"


def mitsuba_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mitsuba")
    except PackageNotFoundError:  # pragma: no cover
        return "unknown"


def pick_variant(requested: str = "auto") -> str:
    """The Mitsuba variant to use: ``requested``, or for ``auto`` llvm_ad_rgb when it works, else scalar_rgb.

    Raises InputError when mitsuba is not installed or the requested variant is not available.
    """
    try:
        import mitsuba as mi
    except ImportError:
        raise InputError("the pbr renderer needs Mitsuba 3: pip install 'nerfpose[pbr]'",
                         field="renderer") from None
    if requested not in VARIANTS:
        raise InputError(f"unknown Mitsuba variant {requested!r}; known: {', '.join(VARIANTS)}", field="pbr_variant")
    have = mi.variants()
    if requested != "auto":
        if requested not in have:
            raise InputError(f"Mitsuba {mitsuba_version()} lacks variant {requested}; it has {', '.join(have)}",
                             field="pbr_variant")
        return requested
    if "llvm_ad_rgb" in have:
        why = _llvm_probe()
        if why is None:
            return "llvm_ad_rgb"
        log.warning("Mitsuba %s: the llvm_ad_rgb variant does not run here (%s); using scalar_rgb "
                    "(about 2x slower). nerfpose[pbr] pins a version whose llvm variant works with LLVM 15.",
                    mitsuba_version(), why)
    return "scalar_rgb"


def _mitsuba(variant: str, threads: int):
    import drjit as dr
    import mitsuba as mi

    if mi.variant() != variant:
        mi.set_variant(variant)
    dr.set_thread_count(threads)
    mi.set_log_level(mi.LogLevel.Warn)
    dr.set_log_level(dr.LogLevel.Error)  # not the JIT's "variable leaks" report at exit (Mitsuba's own tables)
    if not getattr(_release, "registered", False):
        atexit.register(_release)
        _release.registered = True
    return mi


# --------------------------------------------------------------------------------------------------
# Textures


def _srgb_curve(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0, 1)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)


_SRGB_LUT = np.round(_srgb_curve(np.arange(65536) / 65535.0) * 255).astype(np.uint8)


def _srgb8(linear: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> uint8 sRGB (the standard curve, which Mitsuba's sRGB bitmaps decode; a table
    at 1/65535 steps)."""
    return _SRGB_LUT[np.round(np.clip(linear, 0, 1) * 65535).astype(np.int32)]


@lru_cache(maxsize=4)
def board_albedo(spec: BoardSpec) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """(H, W, 3) uint8 sRGB albedo of the board's paper (the basic renderer's ink and paper, its texels)
    and the paper's extent (x0, y0, x1, y1) mm."""
    from nerfpose.synth.scene import BOARD_PX_PER_MM, INK, PAPER, PAPER_TINT, board_texture

    tex, ext = board_texture(spec)
    hpx = int(round((ext[3] - ext[1]) * BOARD_PX_PER_MM))
    wpx = int(round((ext[2] - ext[0]) * BOARD_PX_PER_MM))
    refl = np.round(tex.levels[0][:hpx, :wpx] * 255).astype(np.uint8)
    lut = _srgb8((INK + (PAPER - INK) * np.arange(256)[:, None] / 255.0) * PAPER_TINT)  # (256, 3)
    return lut[refl], ext


@lru_cache(maxsize=2)
def table_albedo() -> tuple[np.ndarray, tuple[float, float]]:
    """(H, W, 3) uint8 sRGB of the basic renderer's wood table texture, and its size (x, y) mm."""
    from nerfpose.synth.scene import TABLE_MM, table_texture

    t = table_texture()
    tH, tW = int(round(TABLE_MM[1] * t.px_per_mm)), int(round(TABLE_MM[0] * t.px_per_mm))
    return _srgb8(t.levels[0][:tH, :tW]), TABLE_MM


@dataclass
class Atlas:
    """A per-triangle texture atlas: an sRGB image and, per face corner, its texture coordinates.

    Attributes:
        image: (Ha, Wa, 3) uint8 sRGB.
        uv: (F, 3, 2) float32 texture coordinates of each face's corners (Mitsuba: u right, v down, in [0, 1]).
    """

    image: np.ndarray
    uv: np.ndarray


def bake_atlas(vertices: np.ndarray, faces: np.ndarray, albedo, texels_per_mm: float = ATLAS_TEXELS_PER_MM,
               max_texels: int = ATLAS_MAX_TEXELS) -> Atlas:
    """Bake an object's colour function into a texture atlas (one cell per triangle, its own shape).

    Each triangle is laid flat in its own cell at ``texels_per_mm`` (lowered until the atlas fits in
    ``max_texels``), with a one-texel border where the triangle's plane is extended, so bilinear
    look-ups never mix two triangles. Texel colours are ``albedo(tri, bary, xyz)`` at texel centres
    (barycentrics extended beyond the triangle in the border), i.e. the same function the basic renderer
    shades.

    Args:
        vertices: (V, 3) mm. faces: (F, 3). albedo: ``f(tri (N,), bary (N, 2), xyz (N, 3)) -> (N, 3)`` sRGB.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    A, B, C = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    e1 = B - A
    a = np.linalg.norm(e1, axis=1)
    ex = e1 / np.maximum(a, 1e-12)[:, None]
    w = C - A
    cx = np.einsum("ij,ij->i", w, ex)
    cy = np.linalg.norm(w - cx[:, None] * ex, axis=1)
    # 2D corners (0, 0), (a, 0), (cx, cy); bounding box [xmin, xmax] x [0, cy]
    xmin = np.minimum(0.0, cx)
    xmax = np.maximum(a, cx)
    dens = float(texels_per_mm)
    while True:
        cw = np.ceil((xmax - xmin) * dens).astype(np.int64) + 3
        ch = np.ceil(cy * dens).astype(np.int64) + 3
        if int((cw * ch).sum()) <= max_texels or dens < 0.05:
            break
        dens *= 0.8
    Wa = int(min(8192, max(64, np.ceil(1.15 * np.sqrt((cw * ch).sum())))))
    cw = np.minimum(cw, Wa)
    # shelf packing, tallest cells first
    order = np.argsort(-ch, kind="stable")
    ox = np.zeros(len(f), np.int64)
    oy = np.zeros(len(f), np.int64)
    x = y = shelf = 0
    for k in order:
        if x + cw[k] > Wa:
            y += shelf
            x = shelf = 0
        ox[k], oy[k] = x, y
        x += cw[k]
        shelf = max(shelf, ch[k])
    Ha = int(y + shelf)
    # texel centres of every cell -> the triangle's 2D coordinates -> barycentrics
    tri = np.repeat(np.arange(len(f)), cw * ch)
    start = np.concatenate([[0], np.cumsum(cw * ch)[:-1]])
    local = np.arange(len(tri)) - start[tri]
    lx, ly = local % cw[tri], local // cw[tri]
    px = (lx + 0.5 - 1.5) / dens + xmin[tri]  # cell texel 1.5 = the 2D point (xmin, 0)
    py = (ly + 0.5 - 1.5) / dens
    with np.errstate(divide="ignore", invalid="ignore"):
        gam = np.where(cy[tri] > 0, py / cy[tri], 1.0 / 3.0)
        bet = np.where(a[tri] > 0, (px - gam * cx[tri]) / a[tri], 1.0 / 3.0)
    bary = np.stack([bet, gam], -1).astype(np.float32)
    xyz = A[tri] + bet[:, None] * e1[tri] + gam[:, None] * w[tri]
    img = np.zeros((Ha, Wa, 3), np.uint8)
    for s in range(0, len(tri), 1 << 20):
        sl = slice(s, s + (1 << 20))
        col = np.asarray(albedo(tri[sl], bary[sl], xyz[sl]), np.float32)
        img[oy[tri[sl]] + ly[sl], ox[tri[sl]] + lx[sl]] = np.clip(np.round(col * 255), 0, 255).astype(np.uint8)
    corners2d = np.stack([np.zeros((len(f), 2)), np.stack([a, np.zeros_like(a)], -1), np.stack([cx, cy], -1)], 1)
    tx = ox[:, None] + 1.5 + (corners2d[..., 0] - xmin[:, None]) * dens
    ty = oy[:, None] + 1.5 + corners2d[..., 1] * dens
    uv = np.stack([tx / Wa, ty / Ha], -1).astype(np.float32)
    return Atlas(image=img, uv=uv)


def _noise(rng: np.random.Generator, H: int, W: int, scale: int, blur: float) -> np.ndarray:
    a = rng.normal(size=(H // scale + 2, W // scale + 2)).astype(np.float32)
    a = cv2.GaussianBlur(a, (0, 0), blur)
    a = cv2.resize(a, (W, H), interpolation=cv2.INTER_CUBIC)
    return a / (a.std() + 1e-6)


@lru_cache(maxsize=2)
def floor_texture(px_per_mm: float = 0.5) -> np.ndarray:
    """(H, W, 3) uint8 sRGB: grey stone tiles of 300 mm with grout, over the room's floor."""
    rng = np.random.default_rng(17)
    n = int(2 * ROOM_HALF_MM * px_per_mm)
    yy, xx = np.mgrid[0:n, 0:n] / px_per_mm
    tile = (np.floor(xx / 300) + 7 * np.floor(yy / 300)) % 5
    tone = 0.36 + 0.03 * (tile - 2) + 0.025 * _noise(rng, n, n, 6, 2.0) + 0.012 * _noise(rng, n, n, 1, 0.7)
    grout = (np.minimum(xx % 300, yy % 300) < 6).astype(np.float32)
    tone = tone * (1 - 0.45 * grout)
    lin = np.clip(tone[..., None] * np.array([1.0, 0.98, 0.94]), 0, 1)
    return _srgb8(lin)


@lru_cache(maxsize=2)
def wall_texture(px_per_mm: float = 0.25) -> np.ndarray:
    """(H, W, 3) uint8 sRGB: plastered wall, light warm grey with a darker skirting board."""
    rng = np.random.default_rng(23)
    W, H = int(2 * ROOM_HALF_MM * px_per_mm), int(WALL_HEIGHT_MM * px_per_mm)
    tone = 0.62 + 0.02 * _noise(rng, H, W, 20, 3.0) + 0.015 * _noise(rng, H, W, 2, 1.0)
    lin = np.clip(tone[..., None] * np.array([1.0, 0.96, 0.9]), 0, 1)
    z_from_top = np.arange(H)[:, None] / px_per_mm  # row 0 = top of the wall
    skirt = z_from_top > WALL_HEIGHT_MM - 80
    lin = np.where(skirt[..., None], np.array([0.08, 0.07, 0.06]) * (1 + 0.05 * _noise(rng, H, W, 4, 1.0))[..., None],
                   lin)
    return _srgb8(lin)


@lru_cache(maxsize=2)
def sky_image(width: int = 256) -> np.ndarray:
    """(H, W, 3) float32 linear equirectangular environment (Mitsuba's: +y up), a bluish sky with a bright
    sun-lit cloud patch; below the horizon a dim ground."""
    H = width // 2
    th = (np.arange(H) + 0.5) / H * np.pi  # polar angle from +y
    ph = (np.arange(width) + 0.5) / width * 2 * np.pi
    T, P = np.meshgrid(th, ph, indexing="ij")
    up = np.cos(T)
    sky = np.array([0.75, 0.85, 1.05]) * (0.6 + 0.4 * np.clip(up, 0, 1))[..., None]
    d = np.stack([np.sin(T) * np.cos(P), np.cos(T), np.sin(T) * np.sin(P)], -1)
    sun = np.array([np.cos(0.9) * np.cos(2.0), np.sin(0.9), np.cos(0.9) * np.sin(2.0)])
    glow = np.exp((d @ sun - 1) / 0.02)[..., None] * np.array([4.0, 3.8, 3.4])
    img = np.where((up > 0)[..., None], sky + glow, np.array([0.12, 0.11, 0.10]))
    return img.astype(np.float32)


# --------------------------------------------------------------------------------------------------
# The scene


def _quad(p: np.ndarray, toward: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two triangles of the quad p (4, 3) (corners in order), wound so their normal points along ``toward``."""
    f = np.array([[0, 1, 2], [0, 2, 3]])
    n = np.cross(p[1] - p[0], p[2] - p[0])
    if np.dot(n, toward) < 0:
        f = f[:, ::-1]
    return p, f


def _rect_ring(outer: tuple, inner: tuple | None) -> list[np.ndarray]:
    """Quads (each (4, 2) x, y) covering the rectangle ``outer`` (x0, y0, x1, y1) minus ``inner``."""
    X0, Y0, X1, Y1 = outer
    if inner is None:
        return [np.array([[X0, Y0], [X1, Y0], [X1, Y1], [X0, Y1]])]
    x0, y0, x1, y1 = inner
    return [np.array([[X0, Y0], [X1, Y0], [X1, y0], [X0, y0]]),  # above the hole (smaller y)
            np.array([[X0, y1], [X1, y1], [X1, Y1], [X0, Y1]]),
            np.array([[X0, y0], [x0, y0], [x0, y1], [X0, y1]]),
            np.array([[x1, y0], [X1, y0], [X1, y1], [x1, y1]])]


def _plane_mesh(quads_xy: list[np.ndarray], uv_of):
    """(V, F, UV) of quads in the plane z = 0, facing up (-z), with texture coordinates ``uv_of(xy)``."""
    V, F = [], []
    for q in quads_xy:
        p, f = _quad(np.column_stack([q, np.zeros(4)]), np.array([0.0, 0.0, -1.0]))
        F.append(f + 4 * len(V))
        V.append(p)
    V = np.concatenate(V)
    return V, np.concatenate(F), uv_of(V[:, :2])


def _put(params, key: str, a: np.ndarray) -> None:
    """Set a mesh buffer (flattened) in the parameters' own array type (variant-independent)."""
    a = np.ascontiguousarray(a, np.uint32 if a.dtype == np.uint32 else np.float32).ravel()
    params[key] = type(params[key])(a)


def _mesh(mi, name: str, V: np.ndarray, F: np.ndarray, N: np.ndarray | None, UV: np.ndarray | None, bsdf: dict):
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    m = mi.Mesh(name, len(V), len(F), props=props, has_vertex_normals=N is not None,
                has_vertex_texcoords=UV is not None)
    p = mi.traverse(m)
    _put(p, "vertex_positions", V)
    _put(p, "faces", np.asarray(F, np.uint32))
    if N is not None:
        _put(p, "vertex_normals", N)
    if UV is not None:
        _put(p, "vertex_texcoords", UV)
    p.update()
    return m


_TEXTURES: dict = {}  # (variant, id(image)) -> (image, Mitsuba texture): images come from caches
_ATLASES: dict = {}  # id(object) -> (object, Atlas)


def _release() -> None:
    """Free the cached Mitsuba textures and quieten the JIT before it shuts down (else it reports the
    variables still alive at exit as leaks). Registered after drjit's own exit handler, so it runs first."""
    _TEXTURES.clear()
    gc.collect()
    if "drjit" in sys.modules:
        sys.modules["drjit"].set_log_level(sys.modules["drjit"].LogLevel.Error)


def _bitmap_tex(mi, img: np.ndarray):
    """A Mitsuba sRGB bitmap texture of ``img`` (H, W, 3) uint8, made once per image and variant."""
    key = (mi.variant(), id(img))
    if key not in _TEXTURES or _TEXTURES[key][0] is not img:
        _TEXTURES[key] = (img, mi.load_dict({"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(img)),
                                             "raw": False, "filter_type": "bilinear", "wrap_mode": "clamp"}))
    return _TEXTURES[key][1]


def object_atlas(obj) -> Atlas:
    """:func:`bake_atlas` of a :class:`SynthObject`, baked once per object."""
    if id(obj) not in _ATLASES or _ATLASES[id(obj)][0] is not obj:
        _ATLASES[id(obj)] = (obj, bake_atlas(obj.vertices, obj.faces, obj.albedo))
    return _ATLASES[id(obj)][1]


class PbrScene:
    """The Mitsuba scene of one capture: room, board, table, object, light, occluder slots.

    Args:
        obj: the :class:`SynthObject`; board_from_obj: (4, 4) mm (world = board frame).
        board: the board. K: (3, 3) of the rendered canvas; width, height: canvas size (px).
        occluders: [(SynthObject, material)] of the occluder library; ``occluder_slots`` slots per shape
            (placed per view, hidden under the floor when unused).
        spp: samples per pixel. variant: a Mitsuba variant (see :func:`pick_variant`). threads: render threads.
    """

    def __init__(self, obj, board_from_obj: np.ndarray, board: BoardSpec, K: np.ndarray, width: int, height: int,
                 occluders: list = (), occluder_slots: int = 0, spp: int = 16, variant: str = "auto",
                 threads: int = 1):
        K = np.asarray(K, np.float64)
        if abs(K[0, 1]) > 1e-12:
            raise InputError("the pbr renderer needs a camera without skew (K[0, 1] = 0)", field="cam_K")
        self.variant = pick_variant(variant)
        self.threads = int(threads)
        mi = _mitsuba(self.variant, self.threads)
        self.mi = mi
        self.version = mitsuba_version()
        self.K, self.W, self.H, self.spp = K, int(width), int(height), int(spp)
        self.centre = np.asarray(board.centre_mm, np.float64)
        c = self.centre
        box_mid = 0.5 * (obj.vertices.min(0) + obj.vertices.max(0))
        self.centre_target = board_from_obj[:3, :3] @ box_mid + board_from_obj[:3, 3]
        self._geom: dict = {}  # mesh name -> (world vertices, world normals or None), None = hidden
        self._light_world = np.eye(4)
        self._hidden_pos: dict = {}
        self._shown: dict = {}
        # board: its paper (margin included) as one textured rectangle
        board_rgb, (bx0, by0, bx1, by1) = board_albedo(board)
        shapes = {}
        board_bsdf = {"type": "roughplastic", "alpha": 0.3, "diffuse_reflectance": _bitmap_tex(mi, board_rgb)}
        paper = (bx0, by0, bx1, by1)
        V, F, UV = _plane_mesh(_rect_ring(paper, None), lambda xy: np.column_stack([(xy[:, 0] - bx0) / (bx1 - bx0),
                                                                                   (xy[:, 1] - by0) / (by1 - by0)]))
        shapes["board"] = self._add("board", V, F, None, UV, board_bsdf)
        table_rgb, (tw, th) = table_albedo()
        tabl = (c[0] - tw / 2, c[1] - th / 2, c[0] + tw / 2, c[1] + th / 2)
        table_bsdf = {"type": "roughplastic", "alpha": 0.15, "diffuse_reflectance": _bitmap_tex(mi, table_rgb)}
        V, F, UV = _plane_mesh(_rect_ring(tabl, paper),
                               lambda xy: np.column_stack([(xy[:, 0] - tabl[0]) / tw, (xy[:, 1] - tabl[1]) / th]))
        shapes["table"] = self._add("table", V, F, None, UV, table_bsdf)
        R = ROOM_HALF_MM
        room = (c[0] - R, c[1] - R, c[0] + R, c[1] + R)
        floor_bsdf = {"type": "roughplastic", "alpha": 0.35, "diffuse_reflectance": _bitmap_tex(mi, floor_texture())}
        V, F, UV = _plane_mesh(_rect_ring(room, tabl), lambda xy: np.column_stack([(xy[:, 0] - room[0]) / (2 * R),
                                                                                  (xy[:, 1] - room[1]) / (2 * R)]))
        shapes["floor"] = self._add("floor", V, F, None, UV, floor_bsdf)
        # walls: their texture's u along the wall, v from the top (z = -WALL_HEIGHT_MM) down to the floor
        V, F, UV = [], [], []
        Hw = WALL_HEIGHT_MM
        for k, (a, b) in enumerate((((room[0], room[1]), (room[2], room[1])), ((room[2], room[1]), (room[2], room[3])),
                                    ((room[2], room[3]), (room[0], room[3])), ((room[0], room[3]), (room[0], room[1])))):
            p = np.array([[a[0], a[1], -Hw], [b[0], b[1], -Hw], [b[0], b[1], 0.0], [a[0], a[1], 0.0]])
            inward = np.array([c[0], c[1], -Hw / 2]) - p.mean(0)
            p, f = _quad(p, inward)
            F.append(f + 4 * k)
            V.append(p)
            UV.append(np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float64))
        shapes["walls"] = self._add("walls", np.concatenate(V), np.concatenate(F), None, np.concatenate(UV),
                                    {"type": "diffuse", "reflectance": _bitmap_tex(mi, wall_texture())})
        # the object, in the world, with its atlas
        shapes["object"] = self._object_mesh("object", obj, board_from_obj)
        # occluder slots (hidden under the floor until placed)
        self.occ_lib = list(occluders)
        self.occ_slots = int(occluder_slots) if self.occ_lib else 0
        self._occ_local = []
        for li, (o, mat) in enumerate(self.occ_lib):
            atlas = object_atlas(o)
            Vl = o.vertices[o.faces].reshape(-1, 3)
            Nl = o.vertex_normals[o.faces].reshape(-1, 3)
            Fl = np.arange(3 * len(o.faces)).reshape(-1, 3)
            self._occ_local.append((Vl, Nl))
            bsdf = _bsdf(mat, _bitmap_tex(mi, atlas.image))
            for s in range(self.occ_slots):
                self._hidden_pos[f"occ{li}_{s}"] = self._hidden(Vl).astype(np.float32).ravel()
                shapes[f"occ{li}_{s}"] = self._add(f"occ{li}_{s}", self._hidden(Vl), Fl, Nl, atlas.uv.reshape(-1, 2),
                                                   bsdf, hidden=True)
        self.light_size = LIGHT_SIZE_MM
        scene = {"type": "scene",
                 "integrator": {"type": "path", "max_depth": MAX_DEPTH, "rr_depth": MAX_DEPTH},
                 "sensor": self._sensor_dict(np.eye(4), "multijitter", self.spp),
                 "light": {"type": "rectangle", "to_world": mi.ScalarTransform4f.translate([0, 0, -900.0]),
                           "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}},
                 "sky": {"type": "envmap", "bitmap": mi.Bitmap(sky_image()), "scale": 1.0,
                         "to_world": mi.ScalarTransform4f(np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0],
                                                                    [0, 0, 0, 1]]).tolist())}}
        scene.update(shapes)
        self.scene = mi.load_dict(scene)
        self.params = mi.traverse(self.scene)
        self._shape_names = [s.id() for s in self.scene.shapes()]

    # ----------------------------------------------------------------------------------------------

    def _object_mesh(self, name, obj, world_from_obj):
        mi = self.mi
        atlas = object_atlas(obj)
        R, t = world_from_obj[:3, :3], world_from_obj[:3, 3]
        V = obj.vertices[obj.faces].reshape(-1, 3) @ R.T + t
        N = obj.vertex_normals[obj.faces].reshape(-1, 3) @ R.T
        F = np.arange(len(V)).reshape(-1, 3)
        return self._add(name, V, F, N, atlas.uv.reshape(-1, 2),
                         _bsdf(getattr(obj, "material", "plastic"), _bitmap_tex(mi, atlas.image)))

    def _add(self, name, V, F, N, UV, bsdf, hidden: bool = False):
        """A Mitsuba mesh; its world geometry (V, N) is kept for :meth:`_set_camera` (None: hidden)."""
        self._geom[name] = None if hidden else (np.asarray(V, np.float64), None if N is None else np.asarray(N, np.float64))
        return _mesh(self.mi, name, V, F, N, UV, bsdf)

    @staticmethod
    def _hidden(V: np.ndarray) -> np.ndarray:
        """Vertices of an unused occluder: shrunk under the floor, where no camera ray can reach."""
        return 1e-3 * (V - V.mean(0)) + np.array([0.0, 0.0, 5000.0])

    def _sensor_dict(self, world_from_cam: np.ndarray, sampler: str, spp: int, jitter: bool = True) -> dict:
        mi = self.mi
        K, W, H = self.K, self.W, self.H
        fov = float(np.degrees(2 * np.arctan(W / (2 * K[0, 0]))))
        s = {"type": sampler, "sample_count": int(spp)}
        if sampler == "stratified":
            s["jitter"] = bool(jitter)
        return {"type": "perspective", "fov": fov, "fov_axis": "x",
                # Mitsuba's offset is of the film centre from the principal point, in film sizes
                "principal_point_offset_x": float((W / 2 - (K[0, 2] + 0.5)) / W),
                "principal_point_offset_y": float((H / 2 - (K[1, 2] + 0.5)) / H),
                "near_clip": NEAR_CLIP_MM, "far_clip": 1e5,
                "to_world": mi.ScalarTransform4f((world_from_cam @ np.diag([-1.0, -1.0, 1.0, 1.0])).tolist()),
                "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"},
                         "pixel_format": "rgb", "component_format": "float32"},
                "sampler": s}

    def _set_view(self, light, occ: list[tuple[int, np.ndarray]]) -> None:
        """The frame's light and occluders (placed in :meth:`_set_camera`)."""
        p = self.params
        # the area light: at the light's position, facing the object (look_at's +z = the rectangle's normal)
        pos = np.asarray(light.position, np.float64)
        z = self.centre_target - pos
        z /= np.linalg.norm(z)
        up = np.array([0.0, 0.0, -1.0]) if np.linalg.norm(z[:2]) > 1e-3 else np.array([1.0, 0.0, 0.0])
        x = np.cross(up, z)
        x /= np.linalg.norm(x)
        L = np.eye(4)
        L[:3, 0], L[:3, 1], L[:3, 2], L[:3, 3] = x * self.light_size / 2, np.cross(z, x) * self.light_size / 2, z, pos
        self._light_world = L
        tint = np.ones(3) if light.tint is None else np.asarray(light.tint, np.float64)
        p["light.emitter.radiance.value"] = (LIGHT_RADIANCE * float(light.intensity) * tint).tolist()
        p["sky.scale"] = SKY_RADIANCE * float(light.ambient) * float(tint.mean())
        used = {}
        for li in range(len(self.occ_lib)):
            for k in range(self.occ_slots):
                self._geom[f"occ{li}_{k}"] = None
        for li, world_from_occ in occ:
            k = used.get(li, 0)
            if k >= self.occ_slots:
                raise ValueError(f"more than {self.occ_slots} occluders of shape {li} in one view")
            used[li] = k + 1
            Vl, Nl = self._occ_local[li]
            R, t = world_from_occ[:3, :3], world_from_occ[:3, 3]
            self._geom[f"occ{li}_{k}"] = (Vl @ R.T + t, Nl @ R.T)

    def render(self, world_from_cams: np.ndarray, light, occ: list[tuple[int, np.ndarray]], seed: int) -> np.ndarray:
        """Linear RGB (H, W, 3) float32 radiance of the view, averaged over the sub-frame poses.

        The ``spp`` samples are split into ``FIREFLY_CHUNKS`` chunks (when ``spp`` >= 4 per chunk), each
        covering every sub-frame pose; per pixel the two chunks of median brightness are averaged
        (median of means): the rare paths that reach the small light through a glossy or metal surface
        (caustics, "fireflies") would otherwise leave isolated bright specks at these sample counts.

        Args:
            world_from_cams: (n, 4, 4) camera poses over the exposure (n = 1: no motion blur).
            light: the frame's :class:`Light`. occ: [(library index, world_from_occ (4, 4))].
            seed: the sampler's seed (the image is a function of it).
        """
        mi = self.mi
        self._set_view(light, occ)
        poses = np.asarray(world_from_cams, np.float64).reshape(-1, 4, 4)
        n_sub = len(poses)
        chunks = FIREFLY_CHUNKS if self.spp >= 4 * FIREFLY_CHUNKS else 1
        n_renders = max(n_sub, chunks)
        spp_each = max(1, self.spp // n_renders)
        acc = np.zeros((chunks, self.H, self.W, 3), np.float64)
        cnt = np.zeros(chunks)
        for k in range(n_renders):
            if k == 0 or n_sub > 1:  # one pose: the scene is placed once for all chunks
                self._set_camera(poses[k % n_sub])
            img = mi.render(self.scene, spp=spp_each, seed=int(seed) * 64 + k)
            acc[k % chunks] += np.asarray(img, np.float64)[..., :3]
            cnt[k % chunks] += 1
        means = acc / cnt[:, None, None, None]
        if chunks == 1:
            return means[0].astype(np.float32)
        order = np.argsort(means.sum(-1), axis=0, kind="stable")  # (chunks, H, W) by brightness
        mid = order[chunks // 2 - 1: chunks // 2 + 1]
        picked = np.take_along_axis(means, mid[..., None], axis=0)
        return picked.mean(0).astype(np.float32)

    def _set_camera(self, world_from_cam: np.ndarray) -> None:
        """Place the sensor at ``world_from_cam`` and the scene's geometry for it.

        Mitsuba's pixels are square (of size 1 / fx) and its sensor frame must be rigid, so fy != fx is
        rendered as the scene stretched along the camera's y axis by fy / fx about the camera centre
        (``M``): a pixel's ray then meets the stretched image of the very point the OpenCV camera sees
        there, and shading changes by the stretch's few parts per thousand.
        """
        mi, p = self.mi, self.params
        S = np.diag([1.0, self.K[1, 1] / self.K[0, 0], 1.0, 1.0])
        M = world_from_cam @ S @ invert_T(world_from_cam)
        Minv_T = np.linalg.inv(M[:3, :3]).T
        for name, g in self._geom.items():
            if g is None:
                continue
            V, N = g
            _put(p, f"{name}.vertex_positions", V @ M[:3, :3].T + M[:3, 3])
            if N is not None:
                n = N @ Minv_T.T
                n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
                _put(p, f"{name}.vertex_normals", n)
        for name, g in self._geom.items():
            if g is None and self._shown.get(name, True):
                _put(p, f"{name}.vertex_positions", self._hidden_pos[name])
        self._shown = {name: g is not None for name, g in self._geom.items()}
        p["light.to_world"] = mi.ScalarTransform4f((M @ self._light_world).tolist())
        p["sensor.to_world"] = mi.ScalarTransform4f((world_from_cam @ np.diag([-1.0, -1.0, 1.0, 1.0])).tolist())
        p.update()

    def aov(self, world_from_cam: np.ndarray, light, occ, aovs: str = "s:shape_index,d:depth") -> np.ndarray:
        """Mitsuba's AOV pass at pixel centres (one non-jittered sample per pixel): (H, W, C) float32."""
        mi = self.mi
        self._set_view(light, occ)
        self._set_camera(world_from_cam)
        sensor = mi.load_dict(self._sensor_dict(world_from_cam, "stratified", 1, jitter=False))
        integ = mi.load_dict({"type": "aov", "aovs": aovs})
        return np.asarray(mi.render(self.scene, sensor=sensor, integrator=integ, spp=1, seed=0), np.float32)

    def shape_index_of(self, name: str) -> int:
        """The value Mitsuba's shape_index AOV gives the shape ``name`` (``object``, ``board``, ...): the
        shape's registry id in the JIT variants, its 1-based position in the scene in the scalar ones."""
        k = self._shape_names.index(name)
        if self.variant.startswith("scalar"):
            return k + 1
        import drjit as dr

        return int(np.asarray(dr.reinterpret_array_v(self.mi.UInt32, self.mi.ShapePtr(self.scene.shapes()[k])))[0])


def exposure_poses(K: np.ndarray, cam_from_worlds: np.ndarray, i: int, points_w: np.ndarray, length_px: float,
                   n_sub: int = 8) -> np.ndarray:
    """(n_sub, 4, 4) ``world_from_cam`` over the exposure of frame ``i`` of a path (motion blur).

    The camera moves along the path through frame i (towards frames i - 1 and i + 1, rotation slerped,
    centre interpolated) so far that the fastest of ``points_w`` (N, 3) (e.g. the board's corners) sweeps
    ``length_px`` pixels; frame i's pose is the middle of the exposure (the ground truth's pose).
    """
    from scipy.spatial.transform import Rotation

    P = np.asarray(cam_from_worlds, np.float64)
    n = len(P)
    j, k = min(i + 1, n - 1), max(i - 1, 0)
    pts = np.asarray(points_w, np.float64).reshape(-1, 3)

    def proj(T):
        q = pts @ T[:3, :3].T + T[:3, 3]
        return (q @ K.T)[:, :2] / q[:, 2:3]

    # tau in [-1, 1] runs from frame i - 1 through i (tau = 0) to i + 1 (at the path's ends the one
    # neighbour's motion is extrapolated); the fastest point sweeps ``sweep`` px over it
    sweep = float(np.linalg.norm(proj(P[j]) - proj(P[k]), axis=1).max()) * (1.0 if j - k == 2 else 2.0)
    half = min(1.0, length_px / sweep) if sweep > 1e-9 else 0.0
    taus = ((np.arange(n_sub) + 0.5) / n_sub * 2 - 1) * half
    Wi = invert_T(P[i])
    ri = Rotation.from_matrix(Wi[:3, :3])

    def step(other: int):  # rotation vector and centre motion from frame i to frame ``other``
        Wo = invert_T(P[other])
        return (ri.inv() * Rotation.from_matrix(Wo[:3, :3])).as_rotvec(), Wo[:3, 3] - Wi[:3, 3]

    fwd = step(j) if j != i else tuple(-x for x in step(k))
    back = step(k) if k != i else tuple(-x for x in step(j))
    out = np.tile(np.eye(4), (n_sub, 1, 1))
    for a, tau in enumerate(taus):
        rv, dc = fwd if tau >= 0 else back
        out[a, :3, :3] = (ri * Rotation.from_rotvec(abs(tau) * rv)).as_matrix()
        out[a, :3, 3] = Wi[:3, 3] + abs(tau) * dc
    return out


def background_depth(K: np.ndarray, cam_from_world: np.ndarray, width: int, height: int,
                     centre_xy: np.ndarray) -> np.ndarray:
    """(H, W) float64 Z depth (mm) of the room at OpenCV pixel centres: the plane z = 0 (board, table,
    floor) and the four walls, 0 where the ray leaves through the open top."""
    from nerfpose.synth.scene import plane_hits

    _, _, Z, _, hit = plane_hits(K, cam_from_world, width, height)
    depth = np.where(hit, Z, np.inf)
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    C = -R.T @ t
    dx = (np.arange(width) - K[0, 2]) / K[0, 0]
    dy = (np.arange(height) - K[1, 2]) / K[1, 1]
    d = [R[0, j] * dx[None, :] + R[1, j] * dy[:, None] + R[2, j] for j in range(3)]  # world dir of (dx, dy, 1)
    c = np.asarray(centre_xy, np.float64)
    for axis in (0, 1):
        for side in (-1.0, 1.0):
            wall = c[axis] + side * ROOM_HALF_MM
            with np.errstate(divide="ignore", invalid="ignore"):
                z = (wall - C[axis]) / d[axis]
            other = 1 - axis
            q = C[other] + z * d[other]
            h = C[2] + z * d[2]
            ok = np.isfinite(z) & (z > 0) & (np.abs(q - c[other]) <= ROOM_HALF_MM) & (h >= -WALL_HEIGHT_MM) & (h <= 0)
            depth = np.where(ok, np.minimum(depth, z), depth)
    return np.where(np.isfinite(depth), depth, 0.0)
