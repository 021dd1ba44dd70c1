"""Novel training views rendered from the reconstructed object's coloured mesh, NOCS for free.

The paper's "Limitations" notes that its regressor would gain from more, more varied training
views; a few hundred real frames are what a capture gives. Here, views are drawn from the capture's
own view distribution: a random training pose (``cam_from_obj``), its camera rotated about the
object's centre by a random rotation of at most ``max_view_deg``, rolled about the optical axis by at
most ``roll_deg`` and moved along the viewing ray by a factor in ``1 +- dist_jitter``. Each view is
rendered straight into a context crop (:mod:`nerfpose.regress.data`) with a crop-scaled ``K``, so a
96x96 view costs one ray cast of 9,216 rays. Colours come from the mesh's vertex colours (or its UV
texture), with random Lambertian shading; the NOCS target is the hit's object coordinate under the
dataset's :class:`~nerfpose.regress.functional.NocsMapping`.
"""

from __future__ import annotations

import logging

import numpy as np
import torch

from nerfpose.geometry import axis_angle_to_R
from nerfpose.regress.data import CropSpec, SampleBank, _random_backgrounds, context_affine
from nerfpose.regress.functional import NocsMapping, crop_K

log = logging.getLogger(__name__)


def mesh_colour_source(mesh):
    """(kind, data) for colouring hits of a trimesh mesh: ("vertex", (V, 3) float 0-255),
    ("uv", (uv (V, 2), image (H, W, 3) uint8)), or ("none", None)."""
    vis = getattr(mesh, "visual", None)
    if vis is None:
        return "none", None
    kind = getattr(vis, "kind", None)
    if kind == "texture" and getattr(vis, "uv", None) is not None:
        img = getattr(getattr(vis, "material", None), "image", None)
        if img is None:
            img = getattr(getattr(vis, "material", None), "baseColorTexture", None)
        if img is not None:
            return "uv", (np.asarray(vis.uv, np.float64), np.asarray(img.convert("RGB")))
    if kind in ("vertex", "face"):
        vc = np.asarray(vis.vertex_colors)[:, :3].astype(np.float32)
        return "vertex", vc
    return "none", None


class NovelViewRenderer:
    """Renders context-crop training samples of one mesh at poses near the training poses.

    Args:
        mesh: trimesh mesh in mm, in the NOCS maps' object frame.
        mapping: the NOCS mapping.
        train_cam_from_obj: (N, 4, 4) poses of the training views (mm).
        train_K: (N, 3, 3) their intrinsics. width, height: the training image size.
        spec: crop geometry.
    """

    def __init__(self, mesh, mapping: NocsMapping, train_cam_from_obj: np.ndarray, train_K: np.ndarray,
                 spec: CropSpec, max_view_deg: float = 20.0, roll_deg: float = 20.0, dist_jitter: float = 0.15,
                 n_threads: int = 1) -> None:
        from nerfpose.render import MeshRenderer

        ok = np.all(np.isfinite(train_cam_from_obj.reshape(len(train_cam_from_obj), -1)), axis=1)
        ok &= np.all(np.isfinite(train_K.reshape(len(train_K), -1)), axis=1)
        if not ok.any():
            raise ValueError("novel views need the training poses (scene_gt.json) and cam_K")
        self.poses = np.asarray(train_cam_from_obj, float)[ok]
        self.Ks = np.asarray(train_K, float)[ok]
        self.mesh = mesh
        self.mapping = mapping
        self.spec = spec
        self.max_view_deg, self.roll_deg, self.dist_jitter = max_view_deg, roll_deg, dist_jitter
        self.renderer = MeshRenderer(np.asarray(mesh.vertices), np.asarray(mesh.faces), n_threads=n_threads)
        self.faces = np.asarray(mesh.faces, np.int64)
        self.vertices = np.asarray(mesh.vertices, np.float64)
        self.centre = 0.5 * (self.vertices.min(0) + self.vertices.max(0))
        self.colour_kind, self.colour_data = mesh_colour_source(mesh)
        if self.colour_kind == "none":
            log.warning("mesh has no colours: novel views are grey")
        # Subsample of vertices for projected boxes.
        step = max(1, len(self.vertices) // 2000)
        self._box_pts = self.vertices[::step]

    def sample_pose(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """A random (cam_from_obj (4, 4), K (3, 3)) near a random training view."""
        i = int(rng.integers(len(self.poses)))
        T = self.poses[i].copy()
        K = self.Ks[i]
        obj_from_cam = np.linalg.inv(T)
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        ang = np.radians(self.max_view_deg) * np.sqrt(rng.uniform())  # uniform over the spherical cap area
        Q = axis_angle_to_R(axis, ang)
        M = np.eye(4)
        M[:3, :3] = Q
        M[:3, 3] = self.centre - Q @ self.centre
        cam_from_obj = np.linalg.inv(M @ obj_from_cam)
        roll = np.radians(rng.uniform(-self.roll_deg, self.roll_deg))
        Rz = np.eye(4)
        Rz[:3, :3] = axis_angle_to_R(np.array([0.0, 0.0, 1.0]), roll)
        cam_from_obj = Rz @ cam_from_obj
        pc = cam_from_obj[:3, :3] @ self.centre + cam_from_obj[:3, 3]
        s = 1 + rng.uniform(-self.dist_jitter, self.dist_jitter)
        cam_from_obj[:3, 3] += (s - 1) * pc
        return cam_from_obj, K

    def _colours(self, out) -> np.ndarray:
        hit = out.mask
        h, w = hit.shape
        col = np.full((h, w, 3), 160.0, np.float32)
        if self.colour_kind == "none" or not hit.any():
            return col
        if self.colour_kind == "vertex":
            col[hit] = out.interpolate(self.faces, self.colour_data)
        else:
            uv, img = self.colour_data
            uvh = out.interpolate(self.faces, uv)
            H, W = img.shape[:2]
            px = np.clip((uvh[:, 0] % 1.0) * (W - 1), 0, W - 1).astype(np.int64)
            py = np.clip((1 - uvh[:, 1] % 1.0) * (H - 1), 0, H - 1).astype(np.int64)
            col[hit] = img[py, px]
        return col

    def render_one(self, cam_from_obj: np.ndarray, K: np.ndarray, rng: np.random.Generator):
        """(rgb (C, C, 3) float32 on black, mask (C, C) bool, nocs (C, C, 3) float32, crop square
        (cx, cy, side)) or None if empty."""
        spec = self.spec
        C = spec.ctx_size
        p = self._box_pts @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3]
        if np.any(p[:, 2] <= 1.0):
            return None
        uv = (p @ K.T)[:, :2] / (p @ K.T)[:, 2:3]
        x0, y0 = np.floor(uv.min(0))
        x1, y1 = np.ceil(uv.max(0))
        box = (x0, y0, x1 - x0, y1 - y0)  # BOP's convention (calc_2d_bbox)
        A, sq = context_affine(box, spec)
        Kc = crop_K(K, A)
        out = self.renderer.render(Kc, cam_from_obj, C, C, roi=None,
                                   outputs=("tri_id", "bary", "xyz_obj", "normal_obj"))
        if out.mask.sum() < 16:
            return None
        col = self._colours(out)
        # Lambertian shading with a random light, in the camera frame.
        n_cam = out.normal_obj @ cam_from_obj[:3, :3].T
        n_cam *= np.where((n_cam[..., 2:3] > 0), -1.0, 1.0)  # face the camera (z forward)
        light = rng.normal(size=3)
        light[2] = -abs(light[2]) - 0.5
        light /= np.linalg.norm(light)
        ka = rng.uniform(0.55, 0.9)
        shade = ka + (1 - ka) * 1.6 * np.clip(n_cam @ light, 0, 1)
        rgb = np.clip(col * shade[..., None], 0, 255) * out.mask[..., None]
        nocs = self.mapping.to_nocs(out.xyz_obj).astype(np.float32) * out.mask[..., None]
        return rgb.astype(np.float32), out.mask, nocs, sq

    def render_bank(self, n: int, rng: np.random.Generator, g: torch.Generator,
                    bg_rgb: torch.Tensor | None = None) -> SampleBank:
        """``n`` rendered samples on random backgrounds (real background patches ``bg_rgb`` among them)."""
        C = self.spec.ctx_size
        rgbs, masks, nocss, poses, Ks, sqs = [], [], [], [], [], []
        tries = 0
        while len(rgbs) < n and tries < 4 * n + 10:
            tries += 1
            T, K = self.sample_pose(rng)
            r = self.render_one(T, K, rng)
            if r is None:
                continue
            rgbs.append(r[0])
            masks.append(r[1])
            nocss.append(r[2])
            sqs.append(r[3])
            poses.append(T)
            Ks.append(K)
        if not rgbs:
            return SampleBank.empty(C)
        rgb = torch.from_numpy(np.stack(rgbs)).permute(0, 3, 1, 2)
        mask = torch.from_numpy(np.stack(masks).astype(np.uint8))[:, None]
        bg = _random_backgrounds(len(rgbs), C, g, bg_rgb)
        mf = mask.float()
        rgb = (rgb * mf + bg * (1 - mf)).round().clamp(0, 255).to(torch.uint8)
        nocs = torch.from_numpy(np.stack(nocss).astype(np.float16)).permute(0, 3, 1, 2).contiguous()
        return SampleBank(rgb.contiguous(), mask.contiguous(), nocs, mask.clone(), np.stack(poses), np.stack(Ks),
                          [(-1, -1, -1)] * len(rgbs), np.array(sqs, np.float64))
