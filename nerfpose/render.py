"""CPU depth / mask / NOCS renderer of a triangle mesh at a pose (open3d ray casting).

Camera convention: OpenCV pinhole ``K``; the centre of pixel (col i, row j) is at image
coordinates (i, j) (``pixel_offset=0``). ``pixel_offset=0.5`` samples the rays through (i + 0.5,
j + 0.5) instead, which is what OpenGL rasterisers (and so the BOP toolkit's VSD renderer) do.

The mesh's bounding-volume hierarchy is built once, in the object frame; each render moves the rays
into the object frame, so one :class:`MeshRenderer` serves every pose. Rays are cast only inside a
region of interest when one is given (or, with ``roi="auto"``, inside the projected bounding box of
the mesh), which is what makes per-estimate VSD and mask scoring cheap.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nerfpose.errors import check_shape


@dataclass
class RenderOutput:
    """Result of a render over the pixel box ``[x0, x1) x [y0, y1)`` of a ``width x height`` image.

    Arrays have the box's shape (h, w) = (y1 - y0, x1 - x0), or the full image when no box was used.

    Attributes:
        depth: (h, w) float32 Z depth in mm, 0 where no surface.
        mask: (h, w) bool silhouette.
        tri_id: (h, w) int64 triangle index, -1 where no surface (when requested).
        bary: (h, w, 2) float32 barycentric (u, v) of the hit in its triangle (when requested).
        xyz_obj: (h, w, 3) float32 object-frame coordinates of the hit, mm (when requested).
        normal_obj: (h, w, 3) float32 object-frame unit normal of the hit triangle (when requested).
    """

    x0: int
    y0: int
    x1: int
    y1: int
    width: int
    height: int
    depth: np.ndarray
    mask: np.ndarray
    tri_id: np.ndarray | None = None
    bary: np.ndarray | None = None
    xyz_obj: np.ndarray | None = None
    normal_obj: np.ndarray | None = None

    def full(self, name: str = "depth", fill: float = 0) -> np.ndarray:
        """One output pasted into a full (height, width[, C]) image (``fill`` outside the box)."""
        a = getattr(self, name)
        out = np.full((self.height, self.width) + a.shape[2:], fill, dtype=a.dtype)
        out[self.y0:self.y1, self.x0:self.x1] = a
        return out

    def interpolate(self, faces: np.ndarray, vertex_values: np.ndarray) -> np.ndarray:
        """Per-vertex values (V, C) (colours, UVs) interpolated at the hit pixels -> (M, C) float64.

        M = ``mask.sum()``, rows in ``mask``'s row-major order (so ``img[out.mask] = out.interpolate(...)``);
        needs a render with ``outputs`` containing "tri_id" and "bary". ``faces`` (F, 3) are the renderer's.
        """
        if self.tri_id is None or self.bary is None:
            raise ValueError("interpolate needs a render with outputs=('tri_id', 'bary')")
        hit = self.mask
        tri = np.asarray(faces)[self.tri_id[hit]]  # (M, 3)
        b = self.bary[hit].astype(np.float64)
        wts = np.stack([1.0 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], 1)[:, :, None]  # (M, 3, 1)
        return (np.asarray(vertex_values, np.float64)[tri] * wts).sum(1)


def open3d_raycasting():
    """open3d's compiled ``core`` and ``t.geometry`` modules, without ``import open3d``.

    ``open3d/__init__`` imports ``open3d.visualization``, which pulls in plotly and dash (about as
    long again as the library itself); ray casting needs only the compiled extension
    ``open3d[.cpu].pybind``, so it is loaded alone, under its own name. A later ``import open3d``
    (ICP in ``bop_eval.align``) finds it loaded and uses the same module. Falls back to ``import
    open3d`` when open3d is already imported or the extension is not where it is looked for.

    Returns:
        ``(core, t_geometry)``: ``core.Tensor``, ``t_geometry.RaycastingScene``.
    """
    full = sys.modules.get("open3d")
    if full is not None and hasattr(full, "t"):
        return full.core, full.t.geometry
    for name in ("open3d.pybind", "open3d.cpu.pybind"):
        mod = sys.modules.get(name)
        if mod is not None:
            return mod.core, mod.t.geometry
    spec = importlib.util.find_spec("open3d")  # locates the package without running its __init__
    roots = list(spec.submodule_search_locations or []) if spec is not None else []
    for root in roots:
        for sub, name in (("", "open3d.pybind"), ("cpu", "open3d.cpu.pybind")):
            for suffix in importlib.machinery.EXTENSION_SUFFIXES:
                path = Path(root, sub, "pybind" + suffix)
                if not path.is_file():
                    continue
                ext = importlib.util.spec_from_file_location(name, path)
                mod = importlib.util.module_from_spec(ext)
                sys.modules[name] = mod
                try:
                    ext.loader.exec_module(mod)
                except BaseException:
                    del sys.modules[name]
                    raise
                return mod.core, mod.t.geometry
    import open3d as o3d

    return o3d.core, o3d.t.geometry


def projected_box(K: np.ndarray, cam_from_obj: np.ndarray, pts_obj: np.ndarray, width: int, height: int,
                  margin: int = 2) -> tuple[int, int, int, int] | None:
    """Pixel box (x0, y0, x1, y1), clipped to the image, that contains the projection of ``pts_obj``.

    Args:
        K: (3, 3). cam_from_obj: (4, 4), mm. pts_obj: (N, 3) mm, e.g. the 8 corners of the model's box.
    Returns:
        None when the points project outside the image; the whole image when some point is at or
        behind the camera plane (z <= 1e-6 mm), where the projection is unbounded.
    """
    p = pts_obj @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3]
    if np.any(p[:, 2] <= 1e-6):
        return (0, 0, width, height)
    uv = (p @ K.T)[:, :2] / (p @ K.T)[:, 2:3]
    x0 = int(np.floor(uv[:, 0].min())) - margin
    y0 = int(np.floor(uv[:, 1].min())) - margin
    x1 = int(np.ceil(uv[:, 0].max())) + margin + 1
    y1 = int(np.ceil(uv[:, 1].max())) + margin + 1
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, width), min(y1, height)
    if x0 >= x1 or y0 >= y1:
        return None
    return (x0, y0, x1, y1)


def box_corners(vertices: np.ndarray) -> np.ndarray:
    """The 8 corners (8, 3) of the axis-aligned bounding box of ``vertices`` (N, 3)."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


class MeshRenderer:
    """Ray-casting renderer of one triangle mesh (object frame, mm).

    Args:
        vertices: (V, 3) float, mm.
        faces: (F, 3) int vertex indices.
        n_threads: threads for open3d's ray casting (0 = all cores).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, n_threads: int = 0) -> None:
        o3d_core, o3d_tgeom = open3d_raycasting()

        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        check_shape("vertices", vertices, (None, 3))
        check_shape("faces", faces, (None, 3))
        self.vertices = vertices
        self.faces = faces
        self.n_threads = n_threads
        # Centre the mesh for float32 precision inside open3d; hits are shifted back.
        self._centre = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0)) if len(vertices) else np.zeros(3)
        self._scene = o3d_tgeom.RaycastingScene(nthreads=n_threads)
        self._scene.add_triangles(
            o3d_core.Tensor((vertices - self._centre).astype(np.float32)),
            o3d_core.Tensor(faces.astype(np.uint32)),
        )
        self.corners = box_corners(vertices) if len(vertices) else np.zeros((8, 3))
        self._tensor = o3d_core.Tensor

    @classmethod
    def from_trimesh(cls, mesh, n_threads: int = 0) -> MeshRenderer:
        """Build from a ``trimesh.Trimesh`` (mm)."""
        return cls(np.asarray(mesh.vertices), np.asarray(mesh.faces), n_threads=n_threads)

    def render(
        self,
        K: np.ndarray,
        cam_from_obj: np.ndarray,
        width: int,
        height: int,
        roi: tuple[int, int, int, int] | str | None = "auto",
        outputs: tuple[str, ...] = ("depth", "mask"),
        pixel_offset: float = 0.0,
    ) -> RenderOutput:
        """Render the mesh at ``cam_from_obj``.

        Args:
            K: (3, 3) intrinsics. cam_from_obj: (4, 4) mm.
            width, height: image size in px.
            roi: pixel box (x0, y0, x1, y1) to render, ``"auto"`` for the projected bounding box of
                the mesh, or None for the whole image.
            outputs: any of ``depth, mask, tri_id, bary, xyz_obj, normal_obj`` (depth/mask always).
            pixel_offset: 0 (OpenCV pixel centres) or 0.5 (OpenGL-style sampling at i + 0.5).
        """
        K = np.asarray(K, dtype=np.float64)
        T = np.asarray(cam_from_obj, dtype=np.float64)
        check_shape("K", K, (3, 3))
        check_shape("cam_from_obj", T, (4, 4))
        if roi == "auto":
            box = projected_box(K, T, self.corners, width, height)
        elif roi is None:
            box = (0, 0, width, height)
        else:
            x0, y0, x1, y1 = (int(v) for v in roi)
            box = (max(x0, 0), max(y0, 0), min(x1, width), min(y1, height))
            if box[0] >= box[2] or box[1] >= box[3]:
                box = None
        if box is None:
            box = (0, 0, 0, 0)
        x0, y0, x1, y1 = box
        h, w = y1 - y0, x1 - x0
        out = RenderOutput(x0, y0, x1, y1, width, height,
                           depth=np.zeros((h, w), np.float32), mask=np.zeros((h, w), bool))
        want = set(outputs)
        if "tri_id" in want:
            out.tri_id = np.full((h, w), -1, np.int64)
        if "bary" in want:
            out.bary = np.zeros((h, w, 2), np.float32)
        if "xyz_obj" in want:
            out.xyz_obj = np.zeros((h, w, 3), np.float32)
        if "normal_obj" in want:
            out.normal_obj = np.zeros((h, w, 3), np.float32)
        if h == 0 or w == 0 or len(self.faces) == 0:
            return out

        # Rays in the camera frame with z = 1, so the hit distance along the ray is the depth Z.
        us = np.arange(x0, x1, dtype=np.float64) + pixel_offset
        vs = np.arange(y0, y1, dtype=np.float64) + pixel_offset
        Kinv = np.linalg.inv(K)
        dx = (us - K[0, 2]) / K[0, 0]
        dy = (vs - K[1, 2]) / K[1, 1]
        # General K (skew) handled by Kinv; the common case is exact with the two lines above.
        if abs(K[0, 1]) > 0:
            uu, vv = np.meshgrid(us, vs)
            d_cam = np.stack([uu, vv, np.ones_like(uu)], -1) @ Kinv.T
            d_cam = d_cam / d_cam[..., 2:3]
        else:
            d_cam = np.empty((h, w, 3))
            d_cam[..., 0] = dx[None, :]
            d_cam[..., 1] = dy[:, None]
            d_cam[..., 2] = 1.0
        R, t = T[:3, :3], T[:3, 3]
        # Object frame: origin o = -R^T t (camera centre), directions R^T d.
        origin = -R.T @ t - self._centre
        d_obj = d_cam.reshape(-1, 3) @ R  # (R^T d)^T = d^T R
        rays = np.empty((h * w, 6), np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = d_obj
        ans = self._scene.cast_rays(self._tensor(rays), nthreads=self.n_threads)
        t_hit = ans["t_hit"].numpy().reshape(h, w)
        hit = np.isfinite(t_hit) & (t_hit > 0)
        out.mask = hit
        out.depth = np.where(hit, t_hit, 0.0).astype(np.float32)
        if "tri_id" in want or "bary" in want or "xyz_obj" in want or "normal_obj" in want:
            prim = ans["primitive_ids"].numpy().reshape(h, w).astype(np.int64)
            if out.tri_id is not None:
                out.tri_id = np.where(hit, prim, -1)
            if out.bary is not None:
                out.bary = np.where(hit[..., None], ans["primitive_uvs"].numpy().reshape(h, w, 2), 0).astype(np.float32)
            if out.xyz_obj is not None:
                p = origin + self._centre + t_hit[..., None] * d_obj.reshape(h, w, 3)
                out.xyz_obj = np.where(hit[..., None], p, 0).astype(np.float32)
            if out.normal_obj is not None:
                n = ans["primitive_normals"].numpy().reshape(h, w, 3)
                out.normal_obj = np.where(hit[..., None], n, 0).astype(np.float32)
        return out

    def render_depth(self, K, cam_from_obj, width, height, pixel_offset: float = 0.0) -> np.ndarray:
        """Full-image depth (height, width) float32 mm (0 = background)."""
        return self.render(K, cam_from_obj, width, height, roi="auto", pixel_offset=pixel_offset).full("depth")

    def render_mask(self, K, cam_from_obj, width, height) -> np.ndarray:
        """Full-image silhouette (height, width) bool."""
        return self.render(K, cam_from_obj, width, height, roi="auto").full("mask", False)
