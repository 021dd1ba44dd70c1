"""Objects of the synthetic capture generator: procedural textured meshes and mesh files.

Every object is a :class:`SynthObject` in its BOP model frame: millimetres, origin at the centre of
the axis-aligned bounding box, vertices rounded to float32 (what a binary PLY stores, so a model read
back from ``models/obj_000001.ply`` renders bit-identically). Its surface colour is given twice:

* ``albedo(tri_id, bary, xyz_obj)``: sRGB colour in [0, 1] of any surface point (what the renderer
  shades: a procedural 3D texture, a UV texture or interpolated vertex colours);
* ``vertex_colors``: the same colour at the vertices (what ``models/obj_000001.ply`` stores).

Procedural objects (``KNOWN_OBJECTS``), all standing with their model +z axis up:

=========  ============================================================================  ==============
name       shape and texture                                                             symmetries
=========  ============================================================================  ==============
blob       a lumpy potato with a flat base, colourful patches, stripes and dots           none
box        a 70 x 50 x 90 mm box; texture a function of (|x|, |y|, |z|) per face pair     3 discrete flips
cylinder   a 35 mm radius, 100 mm tall can; texture a function of (height, radius) only   continuous (z)
dark       a low dark "mouse" shape with faint low-contrast texture                      none
thin       a mug with a thin handle (tube radius 4.5 mm)                                 none
cup        an open mug (r 40 mm, 90 mm tall, 3 mm wall): a textured cavity and a handle    none
bowl       an open bowl (120 mm across, 35 mm tall, 3-5 mm wall), textured inside         none
=========  ============================================================================  ==============

``cup`` and ``bowl`` are concave: their cavities lie inside every silhouette seen from above, so
no mask can carve them (the reconstruction benchmark's concave set). The textures of ``box`` and ``cylinder`` respect the declared symmetries exactly, so the ground-truth
symmetries of ``models_info.json`` are true symmetries of the appearance too.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from nerfpose.errors import InputError

log = logging.getLogger(__name__)

KNOWN_OBJECTS = ("blob", "box", "cylinder", "dark", "thin", "cup", "bowl")
MESH_UNITS = {"mm": 1.0, "m": 1000.0, "cm": 10.0}
UP_AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}

AlbedoFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass
class SynthObject:
    """A textured object in its BOP model frame (mm, origin at the bounding-box centre).

    Attributes:
        name: object name (``blob``...) or the mesh file's stem.
        vertices: (V, 3) float64 mm (values representable in float32).
        faces: (F, 3) int64.
        vertex_normals: (V, 3) unit normals used for smooth shading.
        vertex_colors: (V, 3) uint8 sRGB (what the PLY stores).
        albedo: ``f(tri_id (N,), bary (N, 2), xyz_obj (N, 3)) -> (N, 3)`` float32 sRGB in [0, 1].
        up_obj: (3,) model-frame direction pointing up when the object rests on the board.
        symmetries_discrete: (S, 4, 4) ``obj_from_obj`` transforms (identity not listed).
        symmetries_continuous: list of (axis (3,), offset (3,) mm).
        source: where it came from (``procedural`` or the mesh path).
        material: its surface for the pbr renderer (``nerfpose.synth.pbr.MATERIALS``: matte, plastic, satin,
            glaze, metal, chrome); the basic renderer shades every object Lambertian.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    vertex_normals: np.ndarray
    vertex_colors: np.ndarray
    albedo: AlbedoFn
    up_obj: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    symmetries_discrete: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    symmetries_continuous: list = field(default_factory=list)
    source: str = "procedural"
    material: str = "plastic"

    @property
    def min_xyz(self) -> np.ndarray:
        return self.vertices.min(axis=0)

    @property
    def size_xyz(self) -> np.ndarray:
        return self.vertices.max(axis=0) - self.vertices.min(axis=0)

    def trimesh(self):
        """A ``trimesh.Trimesh`` with vertex colours (for writing the PLY)."""
        import trimesh

        rgba = np.concatenate([self.vertex_colors, np.full((len(self.vertices), 1), 255, np.uint8)], axis=1)
        return trimesh.Trimesh(self.vertices, self.faces, vertex_colors=rgba, process=False)


# --------------------------------------------------------------------------------------------------
# Geometry helpers


def mesh_diameter(vertices: np.ndarray) -> float:
    """Largest distance (mm) between two vertices (over the convex hull's vertices, chunked)."""
    from scipy.spatial import ConvexHull, QhullError

    v = np.asarray(vertices, dtype=np.float64)
    try:
        pts = v[ConvexHull(v).vertices]
    except (QhullError, ValueError):  # flat or degenerate: use all points
        pts = v
    # Lower bound from extreme points along many directions, then prune: a point can belong to a
    # pair longer than the bound only if its distance to the centre plus the radius exceeds it.
    dirs = np.random.default_rng(0).normal(size=(256, 3))
    proj = pts @ dirs.T
    cand = np.unique(np.concatenate([proj.argmax(0), proj.argmin(0)]))
    c = pts[cand]
    lower = float(np.sqrt(((c[:, None] - c[None]) ** 2).sum(-1).max()))
    centre = 0.5 * (pts.min(0) + pts.max(0))
    rad = np.linalg.norm(pts - centre, axis=1)
    keep = pts[rad + rad.max() >= lower - 1e-9]
    best = lower ** 2
    for i in range(0, len(keep), 512):
        d = ((keep[i:i + 512, None, :] - keep[None, :, :]) ** 2).sum(-1)
        best = max(best, float(d.max()))
    return float(np.sqrt(best))


def _finish(vertices: np.ndarray) -> np.ndarray:
    """Centre vertices on their bounding box and round them to float32 precision."""
    v = np.asarray(vertices, dtype=np.float64)
    v = v - 0.5 * (v.min(axis=0) + v.max(axis=0))
    return v.astype(np.float32).astype(np.float64)


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (V, 3)."""
    fn = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    n = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(norm > 0, norm, 1.0)


def _grid_faces(nu: int, nv: int, offset: int = 0, wrap_u: bool = False) -> np.ndarray:
    """Two triangles per cell of an (nv+1) x (nu+1) vertex grid (row-major, u fastest)."""
    cols = nu if wrap_u else nu + 1
    i, j = np.meshgrid(np.arange(nu), np.arange(nv))
    a = j * cols + i
    b = j * cols + (i + 1) % cols if wrap_u else a + 1
    c = a + cols
    d = b + cols
    f = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return f + offset


def _srgb_palette(hexes: list[str]) -> np.ndarray:
    return np.array([[int(h[i:i + 2], 16) / 255.0 for i in (0, 2, 4)] for h in hexes], dtype=np.float32)


class _Waves:
    """A fixed random sum of 3D sinusoids: ``f(xyz) = sum_k a_k sin(w_k . xyz + phi_k)`` (smooth noise)."""

    def __init__(self, rng: np.random.Generator, n: int, wavelength_mm: tuple[float, float], dims: int = 3):
        d = rng.normal(size=(n, dims))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        lam = np.exp(rng.uniform(np.log(wavelength_mm[0]), np.log(wavelength_mm[1]), n))
        self.w = (d * (2 * np.pi / lam)[:, None]).astype(np.float32)
        self.phi = rng.uniform(0, 2 * np.pi, n).astype(np.float32)
        self.a = (lam / lam.max()).astype(np.float32)
        self.a /= np.sqrt((self.a ** 2).sum() / 2)

    def features(self, x: np.ndarray) -> np.ndarray:
        """(N, n) the individual sinusoids at points x (N, 3)."""
        return np.sin(np.asarray(x, np.float32) @ self.w.T + self.phi)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.features(x) @ self.a


def _vertex_albedo(obj_colors: np.ndarray, faces: np.ndarray) -> AlbedoFn:
    """Albedo by barycentric interpolation of vertex colours (uint8 (V, 3))."""
    col = obj_colors.astype(np.float32) / 255.0

    def albedo(tri_id, bary, xyz):
        f = faces[tri_id]
        u, v = bary[:, 0:1], bary[:, 1:2]
        return (1 - u - v) * col[f[:, 0]] + u * col[f[:, 1]] + v * col[f[:, 2]]

    return albedo


def _procedural(name, vertices, faces, normals, colour_fn, **kw) -> SynthObject:
    cols = np.clip(np.round(colour_fn(vertices) * 255), 0, 255).astype(np.uint8)
    return SynthObject(name=name, vertices=vertices, faces=faces.astype(np.int64), vertex_normals=normals,
                       vertex_colors=cols, albedo=lambda tri_id, bary, xyz: colour_fn(xyz), **kw)


# --------------------------------------------------------------------------------------------------
# Procedural objects


def _lumpy(rng: np.random.Generator, radii: tuple[float, float, float], lump: float, flat: float,
           subdiv: int) -> tuple[np.ndarray, np.ndarray]:
    """An icosphere scaled to ``radii`` (mm), radially displaced by smooth noise, base cut flat."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdiv)
    d = np.asarray(s.vertices, dtype=np.float64)
    waves = _Waves(rng, 6, (1.2, 3.0))
    r = 1.0 + lump * waves(d).astype(np.float64) / 3.0
    # an asymmetric bump
    bump_dir = np.array([0.6, -0.3, 0.5]) / np.linalg.norm([0.6, -0.3, 0.5])
    r += 0.18 * np.exp(-((d - bump_dir) ** 2).sum(1) / 0.15)
    v = d * r[:, None] * np.asarray(radii)
    zcut = v[:, 2].min() * flat
    v[:, 2] = np.maximum(v[:, 2], zcut)
    return v, np.asarray(s.faces)


def make_blob(subdiv: int = 5) -> SynthObject:
    rng = np.random.default_rng(101)
    v, f = _lumpy(rng, (46.0, 36.0, 32.0), lump=0.22, flat=0.78, subdiv=subdiv)
    v = _finish(v)
    palette = _srgb_palette(["d7263d", "f46036", "2e294e", "1b998b", "c5d86d", "f9c80e", "3a86ff"])
    # one shared basis of smooth sinusoids; each palette region scores a random mix of it
    basis = _Waves(rng, 12, (25.0, 70.0))
    mix = rng.normal(size=(12, len(palette))).astype(np.float32) * basis.a[:, None]
    fine = _Waves(rng, 5, (5.0, 12.0))

    def colour(xyz):
        xyz = np.asarray(xyz, np.float32)
        k = np.argmax(basis.features(xyz) @ mix, -1)
        c = palette[k]
        f = fine.features(xyz)
        s = 0.6 * f[:, 0] + 0.8 * f[:, 1]
        c = c * (0.75 + 0.25 * (s > 0.3)[:, None])
        dd = f[:, 2] + f[:, 3] + 0.7 * f[:, 4]
        c = np.where((dd > 1.5)[:, None], np.float32([0.95, 0.95, 0.92]), c)
        c = np.where((dd < -1.8)[:, None], np.float32([0.05, 0.05, 0.06]), c)
        return c.astype(np.float32)

    return _procedural("blob", v, f, _vertex_normals(v, f), colour, material="plastic")


def make_dark(subdiv: int = 5) -> SynthObject:
    rng = np.random.default_rng(202)
    v, f = _lumpy(rng, (55.0, 33.0, 24.0), lump=0.08, flat=0.6, subdiv=subdiv)
    v[:, 2] += 0.12 * (v[:, 0] + 55.0) * (v[:, 2] - v[:, 2].min()) / 24.0 * 0.5  # taller at +x (a mouse)
    v = _finish(v)
    low = _Waves(rng, 4, (40.0, 90.0))
    grain = _Waves(rng, 3, (3.0, 6.0))

    def colour(xyz):
        xyz = np.asarray(xyz, np.float32)
        g = 0.095 + 0.018 * low(xyz) + 0.006 * grain(xyz)
        return np.stack([g, g * 0.98, g * 1.06], -1).astype(np.float32)

    return _procedural("dark", v, f, _vertex_normals(v, f), colour, material="satin")


def _box_mesh(size: tuple[float, float, float], n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A box centred at 0 with ``n x n`` grid faces (separate vertices per face, exact face normals)."""
    sx, sy, sz = (s / 2 for s in size)
    verts, faces, normals = [], [], []
    t = np.linspace(-1.0, 1.0, n + 1)
    a, b = np.meshgrid(t, t)
    a, b = a.ravel(), b.ravel()
    for axis in range(3):
        for sign in (1.0, -1.0):
            u_ax, v_ax = [(1, 2), (2, 0), (0, 1)][axis]
            p = np.zeros((len(a), 3))
            p[:, axis] = sign * (sx, sy, sz)[axis]
            p[:, u_ax] = a * (sx, sy, sz)[u_ax]
            p[:, v_ax] = b * (sx, sy, sz)[v_ax]
            f = _grid_faces(n, n, offset=sum(len(x) for x in verts))
            if sign < 0:
                f = f[:, ::-1]
            nn = np.zeros((len(a), 3))
            nn[:, axis] = sign
            verts.append(p)
            faces.append(f)
            normals.append(nn)
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(normals)


def make_box(n: int = 24) -> SynthObject:
    size = (70.0, 50.0, 90.0)
    v, f, nrm = _box_mesh(size, n)
    v = _finish(v)
    h = np.asarray(size, np.float32) / 2
    cols = _srgb_palette(["c0392b", "f1c40f", "2471a3", "f4f6f7", "1e8449", "17202a"])

    def colour(xyz):
        a = np.abs(np.asarray(xyz, np.float32)) / h  # in [0, 1]; symmetric under every sign flip
        face = np.argmax(a, -1)  # 0: +-x faces, 1: +-y, 2: +-z
        out = np.empty(a.shape, np.float32)
        # +-x faces (y, z): concentric rectangles
        ring = np.floor(np.maximum(a[:, 1], a[:, 2]) * 6.0).astype(int) % 2
        cx = np.where(ring[:, None] == 1, cols[0], cols[3])
        cx = np.where(((a[:, 1] < 0.25) & (a[:, 2] > 0.45) & (a[:, 2] < 0.7))[:, None], cols[5], cx)
        # +-y faces (x, z): diagonal stripes in |x| + |z|
        st = np.floor((a[:, 0] * h[0] + a[:, 2] * h[2]) / 7.0).astype(int) % 3
        cy = cols[[2, 3, 1]][st]
        # +-z faces (x, y): dot grid
        gx = (a[:, 0] * h[0]) % 10.0 - 5.0
        gy = (a[:, 1] * h[1]) % 10.0 - 5.0
        cz = np.where(((gx ** 2 + gy ** 2) < 9.0)[:, None], cols[5], cols[4])
        for k, c in enumerate((cx, cy, cz)):
            out[face == k] = c[face == k]
        return out

    syms = np.stack([np.diag([1.0, -1.0, -1.0, 1.0]), np.diag([-1.0, 1.0, -1.0, 1.0]), np.diag([-1.0, -1.0, 1.0, 1.0])])
    return _procedural("box", v, f, nrm, colour, symmetries_discrete=syms, material="matte")


def _cylinder_mesh(radius: float, z0: float, z1: float, n_theta: int, n_z: int, n_r: int,
                   caps: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    th = np.linspace(0, 2 * np.pi, n_theta, endpoint=False)
    zs = np.linspace(z0, z1, n_z + 1)
    T, Z = np.meshgrid(th, zs)
    side = np.stack([radius * np.cos(T), radius * np.sin(T), Z], -1).reshape(-1, 3)
    side_n = np.stack([np.cos(T), np.sin(T), np.zeros_like(T)], -1).reshape(-1, 3)
    verts, faces, normals = [side], [_grid_faces(n_theta, n_z, wrap_u=True)], [side_n]
    if caps:
        for z, sign in ((z1, 1.0), (z0, -1.0)):
            off = sum(len(x) for x in verts)
            rs = np.linspace(radius, 0, n_r + 1)[:-1]
            R, T2 = np.meshgrid(rs, th)
            R, T2 = R.T, T2.T  # rows = rings from the rim inwards
            ring = np.stack([R * np.cos(T2), R * np.sin(T2), np.full_like(R, z)], -1).reshape(-1, 3)
            pts = np.concatenate([ring, [[0.0, 0.0, z]]])
            f = _grid_faces(n_theta, n_r - 1, offset=off, wrap_u=True)
            centre = off + len(ring)
            last = off + (n_r - 1) * n_theta + np.arange(n_theta)
            fan = np.stack([last, np.roll(last, -1), np.full(n_theta, centre)], -1)
            f = np.concatenate([f, fan])
            if sign > 0:  # outward normal +z: grid rows go inwards, so flip the winding
                f = f[:, ::-1]
            verts.append(pts)
            faces.append(f)
            normals.append(np.tile([0.0, 0.0, sign], (len(pts), 1)))
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(normals)


def make_cylinder() -> SynthObject:
    radius, height = 35.0, 100.0
    v, f, nrm = _cylinder_mesh(radius, -height / 2, height / 2, 128, 50, 12)
    v = _finish(v)
    cols = _srgb_palette(["e63946", "f1faee", "a8dadc", "457b9d", "1d3557", "ffb703", "2a9d8f"])
    # Bands along the height (not mirror-symmetric in z, so there is no flip symmetry).
    edges = np.array([-50, -42, -38, -25, -20, -17, -5, 8, 12, 14, 26, 34, 37, 45, 50.1], np.float32)
    band_cols = cols[[4, 5, 4, 1, 0, 1, 3, 5, 3, 2, 6, 1, 0, 1]]
    cap_edges = np.array([0, 6, 11, 18, 24, 29, 35.1], np.float32)
    cap_cols = cols[[0, 1, 6, 1, 3, 4]]

    def colour(xyz):
        xyz = np.asarray(xyz, np.float32)
        r = np.sqrt(xyz[:, 0] ** 2 + xyz[:, 1] ** 2)
        z = xyz[:, 2]
        side = band_cols[np.clip(np.searchsorted(edges, z, side="right") - 1, 0, len(band_cols) - 1)]
        cap = cap_cols[np.clip(np.searchsorted(cap_edges, r, side="right") - 1, 0, len(cap_cols) - 1)]
        bottom = np.float32([0.55, 0.55, 0.57])
        on_cap = (np.abs(z) > height / 2 - 1e-3) & (r < radius - 1e-3)
        out = np.where(on_cap[:, None], np.where((z > 0)[:, None], cap, bottom), side)
        return out.astype(np.float32)

    return _procedural("cylinder", v, f, nrm, colour,
                       symmetries_continuous=[(np.array([0.0, 0.0, 1.0]), np.zeros(3))], material="metal")


def make_thin() -> SynthObject:
    """A mug: a closed cylinder (r 38 mm, 92 mm tall) with a thin torus-segment handle."""
    radius, height = 38.0, 92.0
    bv, bf, bn = _cylinder_mesh(radius, -height / 2, height / 2, 128, 46, 10)
    # Handle: torus segment in the xz plane, centred at the body's surface on +x.
    R_major, r_tube, n_arc, n_tube = 27.0, 4.5, 64, 24
    a = np.linspace(-0.62 * np.pi, 0.62 * np.pi, n_arc + 1)
    p = np.linspace(0, 2 * np.pi, n_tube, endpoint=False)
    A, P = np.meshgrid(p, a)  # rows along the arc
    centre = np.stack([radius - 8.0 + R_major * np.cos(P), np.zeros_like(P), 5.0 + R_major * np.sin(P)], -1)
    radial = np.stack([np.cos(P), np.zeros_like(P), np.sin(P)], -1)
    normal = np.cos(A)[..., None] * radial + np.sin(A)[..., None] * np.array([0.0, 1.0, 0.0])
    hv = (centre + r_tube * normal).reshape(-1, 3)
    hf = _grid_faces(n_tube, n_arc, offset=len(bv), wrap_u=True)[:, ::-1]
    raw = np.concatenate([bv, hv])
    v = _finish(raw)
    shift = (raw - v).mean(axis=0).astype(np.float32)  # model frame = raw frame - shift
    f = np.concatenate([bf, hf])
    nrm = np.concatenate([bn, normal.reshape(-1, 3)])
    cols = _srgb_palette(["fefae0", "283618", "bc6c25", "dda15e", "606c38", "9b2226"])
    logo = _Waves(np.random.default_rng(303), 4, (12.0, 30.0))

    def colour(xyz):
        xyz = np.asarray(xyz, np.float32) + shift  # body frame: axis x = y = 0, centre z = 0
        r = np.sqrt(xyz[:, 0] ** 2 + xyz[:, 1] ** 2)
        ang = np.arctan2(xyz[:, 1], xyz[:, 0])
        out = np.tile(cols[0], (len(xyz), 1))
        z = xyz[:, 2]
        band = (z > 22) & (z < 30)
        out[band] = cols[5]
        logo_zone = (np.abs(ang - 2.6) < 0.9) & (z > -25) & (z < 15)
        lz = logo(xyz) > 0.2
        out[logo_zone & lz] = cols[1]
        out[logo_zone & ~lz] = cols[3]
        stripes = (np.abs(ang + 1.2) < 0.7) & ((np.floor((z + 50) / 6) % 2) == 0)
        out[stripes] = cols[4]
        out[r > radius + 0.05] = cols[2]  # the handle
        top = z > height / 2 - 1e-3
        out[top & (r < radius - 3)] = cols[1]
        return out.astype(np.float32)

    return _procedural("thin", v, f, nrm, colour, material="glaze")


def _lathe(profile: list[tuple[float, float]], n_theta: int, seg: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A closed surface of revolution about z from a profile polyline of (r, z) mm points that starts
    and ends on the axis (r = 0), traversed so that the solid lies on its left when r points right and
    z up (outward normals). Each straight segment is split into pieces of about ``seg`` mm and gets its
    own ring strip (flat normals along it; the rings at shared corners are repeated). The rings on the
    axis are fans to one vertex. Returns (vertices (V, 3), faces (F, 3), normals (V, 3))."""
    th = np.linspace(0, 2 * np.pi, n_theta, endpoint=False)
    ct, st = np.cos(th), np.sin(th)
    verts, faces, normals = [], [], []
    n_v = 0
    for (r0, z0), (r1, z1) in zip(profile[:-1], profile[1:]):
        k = max(1, int(np.ceil(np.hypot(r1 - r0, z1 - z0) / seg)))
        s = np.linspace(0, 1, k + 1)
        rs, zs = r0 + (r1 - r0) * s, z0 + (z1 - z0) * s
        d = np.array([r1 - r0, z1 - z0]) / np.hypot(r1 - r0, z1 - z0)
        nr, nz = d[1], -d[0]  # the profile's right-hand normal: outward
        keep = rs > 1e-9
        ring = np.stack([rs[keep, None] * ct, rs[keep, None] * st, np.repeat(zs[keep, None], n_theta, 1)], -1)
        v = ring.reshape(-1, 3)
        nrm = np.stack([nr * ct, nr * st, np.full(n_theta, nz)], -1)
        nrm = np.tile(nrm, (int(keep.sum()), 1))
        f = _grid_faces(n_theta, int(keep.sum()) - 1, offset=n_v, wrap_u=True) if keep.sum() > 1 else np.zeros((0, 3), int)
        f = f[:, ::-1] if f.size else f
        pole = []
        for end, on_axis in ((0, not keep[0]), (-1, not keep[-1])):
            if not on_axis:
                continue
            c = n_v + len(v) + len(pole)
            pole.append([0.0, 0.0, zs[end]])
            row = n_v + (np.arange(n_theta) if end == 0 else (int(keep.sum()) - 1) * n_theta + np.arange(n_theta))
            fan = np.stack([row, np.roll(row, -1), np.full(n_theta, c)], -1)
            f = np.concatenate([f, fan if end == 0 else fan[:, ::-1]])
        if pole:
            v = np.concatenate([v, np.asarray(pole)])
            nrm = np.concatenate([nrm, np.tile([0.0, 0.0, nz], (len(pole), 1))])
        verts.append(v)
        faces.append(f)
        normals.append(nrm)
        n_v += len(v)
    v, f = np.concatenate(verts), np.concatenate(faces)
    a, b, c = (v[f[:, i]] for i in range(3))
    if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() < 0:  # outward winding
        f = f[:, ::-1]
    return v, f, np.concatenate(normals)


def make_cup() -> SynthObject:
    """An open mug: outer radius 40 mm, 90 mm tall, 3 mm wall, 6 mm floor, a handle on +x (tube radius
    5 mm) whose hole is seen through from the side. Outside: bands and waves; inside: diagonal stripes
    and a dotted floor (a cavity with texture, which photometric consistency can place)."""
    ro, ri, h, floor = 40.0, 37.0, 90.0, 6.0
    prof = [(0.0, -h / 2), (ro, -h / 2), (ro, h / 2), (ri, h / 2), (ri, -h / 2 + floor), (0.0, -h / 2 + floor)]
    bv, bf, bn = _lathe(prof, 128)
    # Handle: a torus segment in the xz plane whose open ends lie in the wall (centre line at r 38.5).
    R_major, r_tube, n_arc, n_tube, a_end = 22.0, 5.0, 64, 24, 0.55 * np.pi
    cx = 0.5 * (ro + ri) - R_major * np.cos(a_end)
    a = np.linspace(-a_end, a_end, n_arc + 1)
    p = np.linspace(0, 2 * np.pi, n_tube, endpoint=False)
    A, P = np.meshgrid(p, a)
    centre = np.stack([cx + R_major * np.cos(P), np.zeros_like(P), 2.0 + R_major * np.sin(P)], -1)
    radial = np.stack([np.cos(P), np.zeros_like(P), np.sin(P)], -1)
    normal = np.cos(A)[..., None] * radial + np.sin(A)[..., None] * np.array([0.0, 1.0, 0.0])
    hv = (centre + r_tube * normal).reshape(-1, 3)
    hf = _grid_faces(n_tube, n_arc, offset=len(bv), wrap_u=True)
    raw = np.concatenate([bv, hv])
    v = _finish(raw)
    shift = (raw - v).mean(axis=0).astype(np.float32)
    f = np.concatenate([bf, hf])
    nrm = np.concatenate([bn, normal.reshape(-1, 3)])
    cols = _srgb_palette(["f4f1de", "3d405b", "e07a5f", "81b29a", "f2cc8f", "264653"])
    waves = _Waves(np.random.default_rng(404), 5, (10.0, 28.0))

    def colour(xyz):
        xyz = np.asarray(xyz, np.float32) + shift  # body frame: axis x = y = 0, body centre z = 0
        r = np.sqrt(xyz[:, 0] ** 2 + xyz[:, 1] ** 2)
        ang = np.arctan2(xyz[:, 1], xyz[:, 0])
        z = xyz[:, 2]
        out = np.tile(cols[0], (len(xyz), 1))
        w = waves(xyz)
        out[w > 0.5] = cols[3]
        out[w < -0.7] = cols[1]
        out[(z > 28) & (z < 34)] = cols[2]
        inside = (r < ri + 0.5) & (z > -h / 2 + floor - 0.5)
        st = (np.floor((ang * ri + z) / 7.0) % 3).astype(int)
        out[inside] = cols[[0, 4, 5]][st[inside]]
        on_floor = inside & (z < -h / 2 + floor + 0.5)
        dots = ((xyz[:, 0] % 9.0 - 4.5) ** 2 + (xyz[:, 1] % 9.0 - 4.5) ** 2) < 6.0
        out[on_floor] = np.where(dots[on_floor, None], cols[2], cols[4])
        out[(z > h / 2 - 0.5) & (r > ri - 0.5) & (r < ro + 0.5)] = cols[1]  # the rim
        out[r > ro + 0.05] = np.where((np.abs(z[r > ro + 0.05] - 2.0) < 4.0)[:, None], cols[5], cols[2])  # handle
        return out.astype(np.float32)

    return _procedural("cup", v, f, nrm, colour)


def make_bowl() -> SynthObject:
    """An open bowl: a spherical shell (outer radius 65 mm, inner 62 mm) cut at a rim 120 mm across,
    35 mm tall, on a flat foot; textured inside and out."""
    Ro, Ri, c = 65.0, 62.0, 0.0
    z_rim = c - 25.0
    r_rim_o, r_rim_i = float(np.sqrt(Ro ** 2 - 25.0 ** 2)), float(np.sqrt(Ri ** 2 - 25.0 ** 2))
    z_foot = c - float(np.sqrt(Ro ** 2 - 28.0 ** 2))
    z_floor = z_foot + 5.0
    r_floor = float(np.sqrt(Ri ** 2 - (z_floor - c) ** 2))
    prof = [(0.0, z_foot), (28.0, z_foot)]  # from the foot's centre outwards, up, over the rim, in
    for r in np.linspace(28.0, r_rim_o, 12)[1:]:
        prof.append((float(r), float(c - np.sqrt(Ro ** 2 - r ** 2))))
    prof.append((r_rim_i, z_rim))
    for r in np.linspace(r_rim_i, r_floor, 12)[1:]:
        prof.append((float(r), float(c - np.sqrt(Ri ** 2 - r ** 2))))
    prof.append((0.0, z_floor))
    v, f, nrm = _lathe(prof, 160)
    raw = v
    v = _finish(raw)
    shift = (raw - v).mean(axis=0).astype(np.float32)
    cols = _srgb_palette(["fefae0", "bc4749", "386641", "6a994e", "f2e8cf", "1d3557"])
    waves = _Waves(np.random.default_rng(505), 6, (8.0, 30.0))

    def colour(xyz):
        xyz = np.asarray(xyz, np.float32) + shift
        d = np.sqrt(xyz[:, 0] ** 2 + xyz[:, 1] ** 2 + (xyz[:, 2] + c) ** 2)
        w = waves(xyz)
        inside = d < 0.5 * (Ro + Ri)
        out = np.where(inside[:, None], np.where((w > 0.2)[:, None], cols[1], cols[4]),
                       np.where((w > 0.0)[:, None], cols[2], cols[0])).astype(np.float32)
        ang = np.arctan2(xyz[:, 1], xyz[:, 0])
        ring = inside & ((np.floor(ang / (np.pi / 9)) % 2) == 0) & (np.abs(w) < 0.3)
        out[ring] = cols[5]
        return out

    return _procedural("bowl", v, f, nrm, colour)


_MAKERS = {"blob": make_blob, "box": make_box, "cylinder": make_cylinder, "dark": make_dark, "thin": make_thin,
           "cup": make_cup, "bowl": make_bowl}


@lru_cache(maxsize=8)
def procedural_object(name: str) -> SynthObject:
    """One of ``KNOWN_OBJECTS`` (cached: objects are fixed, independent of the capture's seed)."""
    if name not in _MAKERS:
        raise InputError(f"unknown object {name!r}; known: {', '.join(KNOWN_OBJECTS)} "
                         "(or a path to an .obj/.ply mesh file)", field="object")
    return _MAKERS[name]()


# --------------------------------------------------------------------------------------------------
# Mesh files


def _texture_image(visual, path: Path, max_size: int = 1024) -> np.ndarray | None:
    """The material's texture as (H, W, 3) float32 sRGB in [0, 1], downsampled to ``max_size``."""
    mat = getattr(visual, "material", None)
    img = getattr(mat, "image", None)
    if img is None:
        img = getattr(mat, "baseColorTexture", None)
    if img is None:
        return None
    a = np.asarray(img.convert("RGB"), dtype=np.uint8)
    s = max(a.shape[:2])
    if s > max_size:
        f = max_size / s
        a = cv2.resize(a, (max(1, round(a.shape[1] * f)), max(1, round(a.shape[0] * f))), interpolation=cv2.INTER_AREA)
    return a.astype(np.float32) / 255.0


def _uv_albedo(tex: np.ndarray, uv: np.ndarray, faces: np.ndarray) -> AlbedoFn:
    h, w = tex.shape[:2]
    uv = np.asarray(uv, np.float64)

    def sample(uvs: np.ndarray) -> np.ndarray:
        mx = (uvs[:, 0] * w - 0.5).astype(np.float32).reshape(-1, 1)
        my = ((1.0 - uvs[:, 1]) * h - 0.5).astype(np.float32).reshape(-1, 1)
        if len(mx) == 0:
            return np.zeros((0, 3), np.float32)
        out = np.empty((len(mx), 3), np.float32)
        for s in range(0, len(mx), 30000):  # cv2.remap maps are limited to SHRT_MAX rows
            out[s:s + 30000] = cv2.remap(tex, mx[s:s + 30000], my[s:s + 30000], cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_WRAP).reshape(-1, 3)
        return out

    def albedo(tri_id, bary, xyz):
        f = faces[tri_id]
        u, v = bary[:, 0:1].astype(np.float64), bary[:, 1:2].astype(np.float64)
        return sample((1 - u - v) * uv[f[:, 0]] + u * uv[f[:, 1]] + v * uv[f[:, 2]])

    albedo.sample = sample  # type: ignore[attr-defined]
    return albedo


def load_mesh_object(path: str | Path, units: str = "mm", up: str = "+z") -> SynthObject:
    """A mesh file (OBJ with a UV texture, or PLY/OBJ/GLB with vertex colours) as a :class:`SynthObject`.

    Args:
        path: the mesh file.
        units: the file's length unit, ``mm``, ``cm`` or ``m`` (converted to mm).
        up: the file's axis that points up when the object rests on the table (``+z`` ...).

    The model frame is the file's frame scaled to mm and shifted to the bounding-box centre.
    """
    import trimesh

    path = Path(path)
    if units not in MESH_UNITS:
        raise InputError(f"unknown mesh units {units!r}; known: {', '.join(MESH_UNITS)}", field="mesh_units")
    if up not in UP_AXES:
        raise InputError(f"unknown up axis {up!r}; known: {', '.join(UP_AXES)}", field="mesh_up")
    if not path.is_file():
        raise InputError("mesh file not found", file=path)
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as e:  # trimesh raises many types on bad files
        raise InputError(f"cannot read mesh: {e}", file=path) from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        raise InputError("file holds no triangle mesh", file=path)
    v0 = np.asarray(mesh.vertices, dtype=np.float64) * MESH_UNITS[units]
    faces = np.asarray(mesh.faces, dtype=np.int64)
    v = _finish(v0)
    visual = mesh.visual
    kind = getattr(visual, "kind", None)
    if kind == "texture" and getattr(visual, "uv", None) is not None:
        tex = _texture_image(visual, path)
        if tex is None:
            raise InputError("mesh has UV coordinates but its texture image could not be loaded", file=path)
        albedo = _uv_albedo(tex, np.asarray(visual.uv), faces)
        vcol = np.clip(np.round(albedo.sample(np.asarray(visual.uv, np.float64)) * 255), 0, 255).astype(np.uint8)
    elif kind == "vertex":
        vcol = np.asarray(visual.vertex_colors)[:, :3].astype(np.uint8)
        albedo = _vertex_albedo(vcol, faces)
    elif kind == "face":
        raise InputError("mesh has face colours only; give it a UV texture or vertex colours", file=path)
    else:
        raise InputError("mesh has no texture and no vertex colours (needed to render it)", file=path)
    if float(np.max(v.max(0) - v.min(0))) < 1.0:
        raise InputError(f"mesh is smaller than 1 mm with --mesh-units {units} (wrong units?)", file=path)
    return SynthObject(name=path.stem, vertices=v, faces=faces, vertex_normals=_vertex_normals(v, faces),
                       vertex_colors=vcol, albedo=albedo, up_obj=np.asarray(UP_AXES[up], np.float64),
                       source=str(path))


def get_object(name_or_path: str, units: str = "mm", up: str = "+z") -> SynthObject:
    """A procedural object by name, or a mesh file by path (anything with a suffix or a separator)."""
    s = str(name_or_path)
    if s in _MAKERS:
        return procedural_object(s)
    p = Path(s)
    if p.suffix or "/" in s or p.exists():
        if p.is_dir():
            meshes = sorted(list(p.glob("*.obj")) + list(p.glob("*.ply")))
            if not meshes:
                raise InputError("folder holds no .obj or .ply mesh", file=p)
            p = meshes[0]
        return load_mesh_object(p, units=units, up=up)
    return procedural_object(s)  # raises the "unknown object" error
