"""Fast object-mask renderer for the pose solver (NeRF-enabled PnP+RANSAC scoring).

The paper renders masks from an octree of the NeRF. Here the extracted surface (the field's level set,
``models/obj_XXXXXX.ply``) is ray-cast with :class:`nerfpose.render.MeshRenderer` inside the projected
box of the model only (cheap: the pose solver renders many hypotheses). A level set cannot reproduce the
volumetric silhouette exactly: where a ray grazes the object, the rendered opacity integrates the
density along a chord whose length depends on the local curvature, so the opacity-0.5 contour sits
at different density levels on round walls and on sharp rims, so its masks differ from the
volumetric ones along the contour. With
the field (``from_reconstruction``), the pixels within ``band_px`` of the mesh's contour are
volume-rendered (opacity > 0.5, as the full render thresholds it), the others taken from the mesh:
the volumetric mask at a mesh render's cost (figures: benchmarks/reconstruct_quality.py, RESULTS.md).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from nerfpose.geometry import pixel_rays
from nerfpose.render import MeshRenderer


class MaskRenderer:
    """Silhouettes of the reconstructed model (canonical object frame, mm).

    Args:
        vertices: (V, 3) mm. faces: (F, 3).
        n_threads: open3d ray-casting threads (1 keeps it cheap beside other work).
        field: optional :class:`nerfpose.reconstruct.field.GridField` of the model (NeRF frame) whose
            volumetric opacity decides the pixels along the mesh contour (read once, at the first
            render: later changes to the field are not seen). A signed-distance field (the surface stage's)
            is not read: its mesh is its silhouette.
        obj_from_nerf: (4, 4) mm, required with ``field``. s: the sampling radius (mm) around the NeRF
            origin (OBJ-NeRF's interval), required with ``field``.
        band_px: contour half-width (pixels) rendered from the field.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, n_threads: int = 1, field=None,
                 obj_from_nerf: np.ndarray | None = None, s: float | None = None, band_px: int = 1) -> None:
        self._r = MeshRenderer(vertices, faces, n_threads=n_threads)
        # A signed-distance field's silhouette is its mesh's (the density is a sharp step at sdf = 0,
        # ``beta`` of a tenth of a voxel): no band is needed.
        self.field = None if field is not None and getattr(field, "is_sdf", False) else field
        if field is not None and (obj_from_nerf is None or s is None):
            raise ValueError("a field needs its obj_from_nerf and sampling radius s")
        self.obj_from_nerf = None if obj_from_nerf is None else np.asarray(obj_from_nerf, np.float64)
        self.s = None if s is None else float(s)
        self.band_px = int(band_px)

    @classmethod
    def from_ply(cls, path: str | Path, n_threads: int = 1) -> MaskRenderer:
        """From ``models/obj_XXXXXX.ply`` written by ``nerfpose reconstruct`` (mesh only)."""
        from nerfpose.datasets.bop_io import load_ply

        m = load_ply(path)
        return cls(np.asarray(m.vertices), np.asarray(m.faces), n_threads)

    @classmethod
    def from_reconstruction(cls, root: str | Path, obj_id: int = 1, n_threads: int = 1,
                            band_px: int = 1) -> MaskRenderer:
        """From the dataset root ``nerfpose reconstruct`` wrote: ``models/obj_XXXXXX.ply`` and the field
        ``nerf/obj_XXXXXX.pt`` (the contour band is volume-rendered)."""
        import torch

        from nerfpose.datasets.bop_io import load_ply
        from nerfpose.errors import InputError
        from nerfpose.reconstruct.field import field_from_weights

        root = Path(root)
        ply, pt = root / "models" / f"obj_{obj_id:06d}.ply", root / "nerf" / f"obj_{obj_id:06d}.pt"
        for p in (ply, pt):
            if not p.is_file():
                raise InputError(f"missing {p}", file=p, hint="run `nerfpose reconstruct` first")
        w = torch.load(pt, map_location="cpu", weights_only=True)
        m = load_ply(ply)
        return cls(np.asarray(m.vertices), np.asarray(m.faces), n_threads, field=field_from_weights(w),
                   obj_from_nerf=w["obj_from_nerf"].numpy(), s=float(w["s"]), band_px=band_px)

    def render_mask(self, K: np.ndarray, cam_from_obj: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """(height, width) bool mask of the model at ``cam_from_obj`` (4, 4) mm; ``size = (width, height)``."""
        w, h = int(size[0]), int(size[1])
        out = self._r.render(K, cam_from_obj, w, h, roi="auto", outputs=("depth", "mask"))
        mask = out.full("mask", False)
        if self.field is None or not mask.any():
            return mask
        k = np.ones((2 * self.band_px + 1,) * 2, np.uint8)
        m8 = mask.astype(np.uint8)
        band = (cv2.dilate(m8, k) > 0) & ~(cv2.erode(m8, k, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0)
        vv, uu = np.nonzero(band)
        # opacity > 0.5 <=> optical depth > ln 2, and the optical depth only grows along the ray: rays
        # that hit the mesh are first integrated up to a little behind the hit (not through the
        # interior); only those still under ln 2 there need the rest of the ray. Same decision.
        d_cam = pixel_rays(K, uu.astype(np.float64), vv.astype(np.float64))  # z = 1: distance = Z * |d|
        z = out.full("depth", 0.0)[vv, uu].astype(np.float64)
        t_stop = np.where(z > 0, z * np.linalg.norm(d_cam, axis=-1) + 4 * self.field.voxel_mm, np.inf)
        tau = self._tau(cam_from_obj, d_cam, t_stop)
        again = np.nonzero(np.isfinite(t_stop) & (tau <= np.log(2)))[0]
        if len(again):
            tau[again] = self._tau(cam_from_obj, d_cam[again])
        mask[vv, uu] = tau > np.log(2)
        return mask

    def _grid(self) -> dict:
        if not hasattr(self, "_g"):
            f = self.field
            self._g = {"raw": f.values[:, 0].detach().cpu().numpy().astype(np.float32),
                       "occ": f.occ.cpu().numpy().ravel(), "lo": f.lo.cpu().numpy().astype(np.float64),
                       "hi": f.hi.cpu().numpy().astype(np.float64), "vox": float(f.voxel_mm),
                       "n": np.array(f.shape[::-1], np.int64), "ref": float(f.sigma_ref_mm),
                       "C": 2}
            # Coarse occupancy for the interval test: cells of 2 voxels, dilated by one cell (an
            # interval of 4 samples spans 2 voxels: every sample lies in the dilated cell of its centre).
            import torch.nn.functional as F

            o = F.max_pool3d(f.occ.float()[None, None].cpu(), 2, stride=2, ceil_mode=True)
            o = F.max_pool3d(o, 3, stride=1, padding=1)[0, 0] > 0
            self._g["occ_c"], self._g["cn"] = o.numpy().ravel(), np.array(o.shape[::-1], np.int64)
        return self._g

    def opacity(self, K: np.ndarray, cam_from_obj: np.ndarray, us: np.ndarray, vs: np.ndarray) -> np.ndarray:
        """Volumetric opacity (P,) of the field along the rays through pixels (us, vs) (P,) (OpenCV
        pixel centres), as :func:`nerfpose.reconstruct.render.render_image` renders it: OBJ-NeRF's
        interval, samples every half voxel at the same places, kept where the occupancy grid is set,
        ``1 - exp(-sum sigma step)`` (without the render's transmittance cut-off, which changes the
        opacity by under 1e-3). Plain numpy: for a few hundred rays torch's per-call overhead is most
        of the time."""
        d_cam = pixel_rays(K, np.asarray(us, np.float64), np.asarray(vs, np.float64))
        return 1 - np.exp(-self._tau(cam_from_obj, d_cam))

    def _tau(self, cam_from_obj: np.ndarray, d_cam: np.ndarray, t_stop: np.ndarray | None = None) -> np.ndarray:
        """Optical depth (P,) of the rays with camera-frame directions ``d_cam`` (P, 3), optionally only up
        to distance ``t_stop`` (P,) mm along them."""
        g = self._grid()
        nerf_from_cam = np.linalg.inv(np.asarray(cam_from_obj, np.float64) @ self.obj_from_nerf)
        d = (d_cam / np.linalg.norm(d_cam, axis=-1, keepdims=True)) @ nerf_from_cam[:3, :3].T
        o = nerf_from_cam[:3, 3]
        inv = 1.0 / np.where(np.abs(d) < 1e-12, 1e-12, d)
        t0, t1 = (g["lo"] - o) * inv, (g["hi"] - o) * inv
        centre = float(np.linalg.norm(nerf_from_cam[:3, 3]))
        near = np.maximum(np.maximum(np.minimum(t0, t1).max(-1), 0), centre - self.s)
        far = np.minimum(np.maximum(t0, t1).min(-1), centre + self.s)
        if t_stop is not None:
            far = np.minimum(far, t_stop)
        # float32 from here on, as the torch renderer
        o, d, near, far = o.astype(np.float32), d.astype(np.float32), near.astype(np.float32), far.astype(np.float32)
        lo32 = g["lo"].astype(np.float32)
        vox, n = g["vox"], g["n"]
        step = 0.5 * vox
        # Two levels as the torch renderer: intervals of 4 samples (2 voxels) against a coarse
        # occupancy, then the samples of those that pass against the fine one (the same samples as
        # testing every one against the fine grid).
        r = 4
        step_c = r * step
        kmax = int(np.ceil(max(0.0, float((far - near).max(initial=0.0))) / step_c))
        tau = np.zeros(len(d))
        if kmax == 0:
            return tau
        tc = near[:, None] + (np.arange(kmax, dtype=np.float32) + np.float32(0.5)) * np.float32(step_c)
        ray, kc = np.nonzero(tc - 0.5 * step_c < far[:, None])
        pc = o + tc[ray, kc][:, None] * d[ray]
        cc = g["cn"]
        fc = (pc - lo32) * np.float32(1 / (vox * g["C"])) + np.float32(0.5 / g["C"])
        inside = np.ones(len(fc), bool)
        for a in range(3):
            inside &= (fc[:, a] >= 0) & (fc[:, a] < cc[a])
        ic = np.minimum(fc.clip(0).astype(np.int64), cc - 1)
        sel = inside & g["occ_c"][(ic[:, 2] * cc[1] + ic[:, 1]) * cc[0] + ic[:, 0]]
        ray, kc = ray[sel], kc[sel]
        t = near[ray, None] + ((kc * r)[:, None] + np.arange(r, dtype=np.float32) + np.float32(0.5)) * np.float32(step)
        ray = np.repeat(ray, r)
        t = t.ravel()
        ok = t < far[ray]
        ray, t = ray[ok], t[ok]
        pts = o + t[:, None] * d[ray]
        f = (pts - lo32) * np.float32(1 / vox)
        keep = np.ones(len(f), bool)
        for a in range(3):  # inside the box (column by column: much faster than .all(-1) on (S, 3))
            keep &= (pts[:, a] >= g["lo"][a]) & (pts[:, a] <= g["hi"][a])
        ijk = np.minimum((f + 0.5).astype(np.int64), n - 1)
        keep &= g["occ"][(ijk[:, 2] * n[1] + ijk[:, 1]) * n[0] + ijk[:, 0]]
        ray, f = ray[keep], np.minimum(f[keep].clip(0), n - 1.0001)
        i0 = np.floor(f).astype(np.int64)
        w1 = f - i0
        base = (i0[:, 2] * n[1] + i0[:, 1]) * n[0] + i0[:, 0]
        raw = np.zeros(len(base), np.float32)
        for dz in (0, 1):
            wz = w1[:, 2] if dz else 1 - w1[:, 2]
            for dy in (0, 1):
                wy = wz * (w1[:, 1] if dy else 1 - w1[:, 1])
                row = base + (dz * n[1] + dy) * n[0]
                raw += wy * ((1 - w1[:, 0]) * g["raw"][row] + w1[:, 0] * g["raw"][row + 1])
        sigma = np.logaddexp(np.float32(0), raw) * np.float32(step / g["ref"])
        return np.bincount(ray, weights=sigma, minlength=len(d))
