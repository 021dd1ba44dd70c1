"""OBJ-NeRF training: grid field + reference pose P0 from images, masks and relative camera poses.

Frames (all mm): ``world`` = board; ``cam_i`` the views (``cam_i_from_world`` from scene_camera);
``nerf`` the frame of the field. The reference pose P0 = ``cam0_from_nerf`` (view 0 = the first
image) is optimised jointly with the field; every view's object pose is ``P_i = P_delta_i0 @ P0``
with ``P_delta_i0 = cam_i_from_world @ world_from_cam0``.

Losses (per batch of rays drawn uniformly from the pixels whose rays can meet the field's box):

* masked colour MSE ``mean(M * |C - C_hat|^2)`` (with ``background``, ``C_hat`` is the object over
  the surroundings inpainted from the pixels outside the mask: silhouette pixels blend the two;
  with ``pixel_samples`` > 1, the mean of stratified rays over the pixel's area);
* mask MSE ``w_mask * mean((M - M_hat)^2)`` between the mask and the accumulated opacity;
* centre term ``w_centre * mean_i |pi(K_i, P_i origin) - t2d_i|^2 / f_i^2`` against the 2D box centres.
* with ``appearance="lambert"``: ``w_app_reg * Appearance.reg()`` pulling the per-frame lighting and
  exposure parameters towards their mean (colours are then albedo x per-frame shading, see
  :mod:`nerfpose.reconstruct.appearance`; the normals come from the density with no gradient, so
  shading never moves the geometry).

Initialisation: the object centre ``t_hat`` triangulated from the box centres; a visual hull of the
masks around it gives the tight box and the initial density.

Carving what the masks cannot (``carve_at``, ``hull_od``): inside a silhouette the mask loss is met by
any density that makes the ray opaque, so a cavity, the space above an opening seen from above, a dent,
is the visual hull's until the colours move it; only photometric consistency says where along such a
ray the surface is. Two things stop that by default: the colour loss reaches the density at a tenth of
its weight (``rgb_geometry_grad``), and the hull is seeded opaque, which hides its inside from every
ray (samples behind transmittance ``t_cut`` are skipped, the occupancy grid drops the deep interior),
so a lid could only be eroded voxel layer by layer. With ``hull_od`` the hull is seeded as a fog
(optical depth per first-grid voxel: rays through an opening reach the cavity's walls and floor from
the first step) and from ``carve_at`` the colour loss's full gradient reaches the density: the views
that see through the opening disagree about a lid's colour and agree about the floor's. With
``photo_carve`` the seed is not the masks' hull but its photo-consistent part (:mod:`nerfpose.reconstruct.carve`:
the voxels that the views see and disagree about are peeled before the fit, the masks' outline never),
so the fit starts without the lid whose colours would otherwise settle before the walls' (design:
reconstruct/design.md). By default (``stereo_carve``) the seed is carved by multi-view stereo
(:mod:`nerfpose.reconstruct.stereo`: everything in front of a depth that two views confirm is empty) and
the free-space term (``w_free``) keeps the space in front of those depths empty through the fit. The
masks still carve the outline (their loss is unchanged) and the hull still bounds the box. Coarse-to-fine: at each stage the box is
re-fitted to the occupied voxels and the grid resampled. Resuming from a checkpoint (field, P0,
optimiser moments, RNG state, iteration) gives the same final weights as an uninterrupted run.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from nerfpose.atomic import atomic_open
from nerfpose.errors import InputError
from nerfpose.reconstruct.appearance import Appearance
from nerfpose.reconstruct.field import (
    GridField,
    LazyAdam,
    grid_shape,
    size_estimate,
    softplus_inv,
    triangulate_centres,
    visual_hull,
)
from nerfpose.reconstruct.pose import ReferencePose
from nerfpose.reconstruct.render import render_rays, sample_interval, subpixel_offsets
from nerfpose.reconstruct.scene import SceneData

log = logging.getLogger(__name__)


#: Steps between the surface stage's occupancy updates (a threshold of the distance grid, about a
#: millisecond): the distance's Adam steps (``surface_lr``, 0.044 voxel) move the surface by at most
#: 0.18 voxel in that time, within the band's allowance (``GridField.sdf_band_mm``).
SURFACE_OCC_EVERY = 4


@dataclass
class ReconstructConfig:
    """Training settings (one dataclass; the CLI and YAML hold the same fields)."""

    iters: int = 1000
    """Optimisation steps."""
    rays: int = 4096
    """Rays per batch."""
    lr: float = 0.1
    """Adam learning rate of the grid (decays to ``lr * lr_final_ratio``)."""
    lr_final_ratio: float = 0.1
    lr_pose_t: float = 2e-3
    """Adam learning rate of P0's translation, in units of the object radius."""
    lr_pose_r: float = 2e-4
    """Adam learning rate of P0's rotation (rad); the rotation is a gauge (unobservable)."""
    grid: tuple[int, ...] = (40, 80, 128)
    """Voxels along the box's longest side, per coarse-to-fine stage."""
    density_scale: float = 1.0
    """Density unit: ``sigma = softplus(raw) * density_scale / v0`` (1/mm, ``v0`` the first stage's voxel).
    Larger values let the optimiser reach sharp surfaces in fewer steps: a soft surface spreads each
    pixel's colour over a depth range, which at oblique views blurs the texture across views."""
    sharpen_last: float = 16.0
    """At the start of the last coarse-to-fine stage the density unit is divided by this (the density
    itself is unchanged there): like ``density_scale``, but only once the shape has settled (sharp from
    the start, the visual hull's excess would carve slowly)."""
    colour_upsample: int = 1
    """The colour grid's voxels are this many times smaller than the density grid's (1: one grid of
    4 channels). A texture can be finer than the geometry needs: 2 lets the colour hold detail at
    about half a pixel on the synthetic captures, at 8x the colour memory."""
    stage_at: tuple[float, ...] = (0.0, 0.15, 0.45)
    """Fraction of ``iters`` at which each stage starts."""
    occ_every: int = 32
    """Iterations between occupancy-grid updates."""
    w_mask: float = 1.0
    rgb_geometry_grad: float = 0.1
    """Scale of the colour loss's gradient into the density (1: plain volume rendering) until ``carve_at``."""
    carve_at: float | None = None
    """Fraction of ``iters`` from which the colour loss's gradient reaches the density at full weight
    (None: ``rgb_geometry_grad`` throughout the density stages; the surface stage always has it). With
    ``hull_od`` it carves what the masks cannot (a cavity, the space above an opening: see the module
    docstring); opt-in, as it does not yet reach the concave targets of benchmarks/reconstruct_quality.py
    ``--concave`` (figures in benchmarks/RESULTS.md and the commit messages)."""
    hull_od: float | None = None
    """Initial optical depth per first-grid voxel inside the visual hull (None: 3.05, opaque; e.g. 0.3:
    a fog that rays through an opening see through, for ``carve_at``). With it the meshes (the surface stage's
    seed and the export) fill the space that no view sees empty (``export.fill_unseen_interior``): the
    fog inside a convex object is never made opaque."""
    photo_carve: bool = False
    """Carve the visual hull by photo-consistency before the fit (:func:`nerfpose.reconstruct.carve.photo_carve`):
    the field is seeded with the space the views agree is surface, not the masks' hull (a cavity, the
    space above an opening); the masks' outline is never carved. Opt-in, with ``carve_at=0 hull_od=0.3``,
    for objects with openings: on a convex object it is slower than the default seed and less accurate
    (figures in the commit messages)."""
    stereo_carve: bool = True
    """Carve from the visual hull the space that multi-view stereo sees through before the fit
    (:func:`nerfpose.reconstruct.stereo.stereo_carve`): a textured cavity's inside, also where steep views
    alone see it over a floor of one colour (what ``photo_carve``'s per-voxel colours cannot), and keep it
    empty in the fit (``w_free``). Runs after ``photo_carve`` when both are set. On by default: where
    nothing is seen through (a convex object, a surface without texture) no confirmed depth lies behind
    the hull's surface and the seed is the visual hull (convex and concave figures: benchmarks/RESULTS.md);
    it costs the carving's plane sweep once (``carve_views`` views) and one comparison per ray."""
    w_free: float = 1.0
    """With ``stereo_carve``: weight of the free-space term, the mean over a batch's rays of the squared
    opacity in front of the stereo depth that another view confirmed (less ``free_margin_mm``) on the
    rays of the carving's views (0: off). The seed's carving is voxel-coarse (a voxel of margin kept in
    front of every surface) and the fit's later stages may regrow density there; the term keeps the
    space every confirmed depth sees through empty at the fit's own resolution."""
    free_margin_mm: float = 2.0
    """Distance in front of a confirmed stereo depth that the free-space term leaves alone (the depth's
    step and agreement tolerance)."""
    free_px: float = 1.0
    """How far (px, in x and in y) from a ray's point on the image a depth bounds the ray
    (:func:`nerfpose.reconstruct.stereo.free_bound`): 1, a ray through a pixel's centre is bounded by that
    pixel's depth and a sub-pixel ray by the nearest of the four centres around it (tight on a wall seen
    obliquely; safe with the fused depths of ``fuse_mm``); 1.5, the nearest of the 3 x 3 neighbourhood
    (a few millimetres in front of such a wall: the rule before the depths were fused)."""
    fuse_mm: float | None = 3.0
    """Band (mm) within which the other views' stereo points are fused with a view's depth
    (:func:`nerfpose.reconstruct.stereo.fuse_depths`: the median of them; a depth that more views see
    a surface in front of is dropped), for the carving and the free-space term. None: each view's
    confirmed depths as they are, noisier and sometimes behind the surface (then use ``free_px=1.5``)."""
    carve_views: int = 100
    """Views (evenly spaced; all of them in a capture of up to this many) that ``photo_carve`` and
    ``stereo_carve`` compare, and so the views whose rays the free-space term bounds (their time grows
    with them). The space low in a cavity is seen by few views and few of its pixels get a depth that
    counts: every view's rays add constraints there."""
    carve_ratio: float = 2.5
    """``photo_carve``'s threshold: this many times the colour spread of the mask-decided surface."""
    w_centre: float = 1.0
    appearance: str = "lambert"
    """``lambert``: the colour grid is linear albedo, shaded per frame (ambient + directional light from
    the density's normals, exposure gain; :mod:`nerfpose.reconstruct.appearance`); ``none``: the colour
    grid is the pixel colour (constant lighting, e.g. renders)."""
    lr_app: float = 0.01
    """Adam learning rate of the per-frame appearance parameters."""
    w_app_reg: float = 1e-3
    """Weight of the pull of the per-frame appearance parameters towards their mean."""
    pixel_samples: int = 1
    """Rays per pixel (a square number; stratified over the pixel's area, averaged in linear light, as
    the camera integrates light over each pixel; 1: one ray through the pixel centre). Only worth its
    cost when the colour grid is finer than the pixels: otherwise the box filter blurs what the
    trilinear grid can hold)."""
    background: bool = True
    """Composite the rendered object over the surroundings (inpainted from the pixels outside the
    mask, :func:`nerfpose.reconstruct.scene.background_estimate`) in the colour loss, so that the
    silhouette pixels, which blend object and surroundings, are explained (False: the object alone)."""
    w_tv: float = 0.0
    """Weight of the total-variation prior on the density logits: mean squared difference to the
    +x/+y/+z neighbours over ``tv_voxels`` random occupied voxels per step (0: off). A prior for few
    views (e.g. 16 views of a frame-filling object): it keeps the geometry of unseen directions smooth."""
    w_tv_rgb: float = 0.0
    """The same for the colour logits."""
    tv_voxels: int = 65536
    """Random occupied voxels per step for the total-variation prior."""
    step_ratio: float = 0.5
    """Sample step along rays in voxels."""
    t_cut: float = 1e-3
    """Samples behind transmittance ``t_cut`` are skipped."""
    hull_res: int = 64
    hull_tolerance: float = 0.05
    """Fraction of views allowed to disagree when carving the visual hull."""
    box_margin: float = 0.04
    """Margin of the box around the hull / occupied voxels, fraction of its size (plus 2 voxels)."""
    board_clip_mm: float | None = 1.0
    """The object stands on the board: the box ends this far below the board plane (world z, which
    points into the table). None: no clip (objects not resting on the world plane)."""
    centre_offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Added to the initial object centre (world mm): the centre ablation."""
    surface_at: float | None = 0.7
    """Fraction of ``iters`` at which the density becomes a surface (None: never, the density is the
    model): its calibrated level set (the mesh the export would extract) turns into a
    signed-distance field rendered with NeuS's unbiased section opacities (``GridField(sdf_beta_mm=...)``),
    a ``surface_colour_upsample`` times finer colour grid and the per-frame appearance kept, and the
    remaining steps move that surface and its colours with the colour and mask losses at full colour
    gradient, ``surface_pixel_samples`` rays per pixel, rays from the pixels near the masks (P0 fixed).
    A volume density blends each pixel's colour over a depth range, so the texture is registered across
    views only as well as that blur allows, and its level set (the mesh) sits where the masks put it,
    a few tenths of a millimetre off the true surface in places, and colour baked onto that mesh is
    blurred. The sharp surface lets the colour loss place the geometry (figures:
    benchmarks/reconstruct_quality.py, RESULTS.md). Only the band of the zero set is sampled
    (``GridField.sdf_band_mm``, ``render.SDF_KEEP_BETA``)."""
    surface_beta: tuple[float, float] = (0.33, 0.11)
    """NeuS sharpness ``beta`` (the logistic scale of the opacity, mm) at the start and at the end of the
    surface stage (geometric in between), in voxels of the last grid."""
    surface_colour_upsample: int = 2
    """The surface stage's colour grid voxels are this many times smaller than the density grid's."""
    surface_pixel_samples: int = 4
    """Rays per pixel in the surface stage (and in renders of the surface): a sharp surface with a fine
    texture must be integrated over the pixel's area as the camera does."""
    surface_lr: float = 0.044
    """Adam step of the signed distance in the surface stage, in voxels (decays tenfold over the stage):
    large enough for the surface to travel tenths of a millimetre in the stage's steps."""
    surface_lr_colour: float = 0.3
    """Adam step of the surface stage's colour logits (decays tenfold over the stage)."""
    surface_w_tv_rgb: float = 3e-4
    """Weight of the total-variation prior on the colour logits in the surface stage (``w_tv_rgb`` of the
    density stages is not used there, nor ``w_tv``: the distance is not smoothed). The 2x finer colour
    grid is not pinned down everywhere by pixels coarser than its voxels: the prior fills the gaps."""
    surface_views: int = 36
    """Views (evenly spaced) whose masks calibrate the mesh's surface level (0: fixed alpha 0.25)."""
    seed: int = 0
    warn_outside_frac: float = 0.002
    """Warn about frames with more than this fraction of mask pixels outside the sampled volume."""

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> ReconstructConfig:
        names = {f.name: f for f in cls.__dataclass_fields__.values()}
        unknown = set(d) - set(names)
        if unknown:
            raise InputError(f"unknown reconstruct settings: {sorted(unknown)} (known: {sorted(names)})")
        kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()}
        return cls(**kw)

    def __post_init__(self) -> None:
        k = int(round(self.pixel_samples ** 0.5)) if self.pixel_samples >= 1 else 0
        if k < 1 or k * k != self.pixel_samples:
            raise InputError(f"pixel_samples must be a square number (1, 4, 9, ...), got {self.pixel_samples}",
                             field="pixel_samples")
        if self.surface_at is not None:
            k = int(round(self.surface_pixel_samples ** 0.5))
            if k < 1 or k * k != self.surface_pixel_samples:
                raise InputError(f"surface_pixel_samples must be a square number, got {self.surface_pixel_samples}",
                                 field="surface_pixel_samples")
            last = self.stage_at[len(self.grid) - 1] if len(self.stage_at) >= len(self.grid) else 0.0
            if not last < self.surface_at:
                raise InputError(f"surface_at ({self.surface_at}) must come after the last grid stage ({last})",
                                 field="surface_at", hint="set surface_at later, or to null (no surface stage)")
        if self.appearance not in ("lambert", "none"):
            raise InputError(f"appearance must be 'lambert' or 'none', got {self.appearance!r}", field="appearance")


@dataclass
class StepStats:
    it: int
    loss: float
    psnr: float
    iou: float
    centre_px: float
    samples_per_ray: float
    voxels: int
    extra: dict = field(default_factory=dict)


def _box_pixels(K, cam_from_nerf, lo, hi, width, height, pad=2):
    from nerfpose.render import box_corners, projected_box

    return projected_box(K, cam_from_nerf, box_corners(np.stack([lo, hi])), width, height, margin=pad)


class Reconstructor:
    """The state of one OBJ-NeRF fit (field, P0, optimisers, RNG) and its training step.

    Args:
        scene: training views (see :func:`nerfpose.reconstruct.scene.load_scene`).
        cfg: settings.
        device: torch device (``"cpu"`` or ``"cuda"``).
    """

    def __init__(self, scene: SceneData, cfg: ReconstructConfig, device: str = "cpu") -> None:
        self.scene = scene
        self.cfg = cfg
        self.device = torch.device(device)
        self.it = 0
        self.warnings: list[str] = []
        N = len(scene.im_ids)
        if N < 2:
            raise InputError(f"need at least 2 views, got {N}", file=scene.scene_dir)
        K, T = scene.K, scene.cam_from_world
        # Initial object centre t_hat: the point that projects best onto all 2D box centres.
        centre_w = triangulate_centres(K, T, scene.box_centre) + np.asarray(cfg.centre_offset_mm, np.float64)
        r = size_estimate(scene.mask, K, T, centre_w)
        tol = max(1 if N >= 4 else 0, int(math.floor(cfg.hull_tolerance * N)))
        hull, hlo, hhi = visual_hull(scene.mask, K, T, centre_w - 2.5 * r, centre_w + 2.5 * r, cfg.hull_res, tol)
        if not hull.any():
            raise InputError("the visual hull of the masks is empty: masks and camera poses disagree",
                             file=scene.scene_dir, hint="check scene_camera.json and the masks")
        lo, hi = self._hull_box(hull, hlo, hhi, extra_vox=2)
        hull, hlo, hhi = visual_hull(scene.mask, K, T, lo, hi, cfg.hull_res, tol)
        lo, hi = self._hull_box(hull, hlo, hhi, extra_vox=2)
        self.carve_stats = None
        if cfg.photo_carve:
            from nerfpose.reconstruct.carve import photo_carve

            sel = np.unique(np.linspace(0, N - 1, min(N, cfg.carve_views)).round().astype(int))
            hull, self.carve_stats = photo_carve(hull, hlo, hhi, scene.rgb[sel], scene.mask[sel], K[sel], T[sel],
                                                 ratio=cfg.carve_ratio)
        self.stereo_stats = None
        if cfg.stereo_carve:
            from nerfpose.reconstruct.stereo import stereo_carve

            sel = np.unique(np.linspace(0, N - 1, min(N, cfg.carve_views)).round().astype(int))
            hull, self.stereo_stats = stereo_carve(hull, hlo, hhi, scene.rgb[sel], scene.mask[sel], K[sel], T[sel],
                                                   centre_w, board_z_mm=cfg.board_clip_mm,
                                                   fuse_mm=cfg.fuse_mm)
            self._stereo_views = sel
        if cfg.board_clip_mm is not None:
            # Never observed: the hull's cone under the object, below the board plane.
            hi[2] = min(hi[2], cfg.board_clip_mm)
            if lo[2] >= hi[2]:
                raise InputError("the visual hull lies below the board plane: check the board poses",
                                 file=scene.scene_dir / "scene_camera.json")
        self.radius_mm = float(0.5 * np.linalg.norm(hi - lo))
        # NeRF frame: board axes, origin at t_hat.
        self.world_from_nerf_init = np.eye(4)
        self.world_from_nerf_init[:3, 3] = centre_w
        self.world_from_cam0 = np.linalg.inv(T[0])
        self.pose = ReferencePose(T[0] @ self.world_from_nerf_init, t_scale=self.radius_mm).to(self.device)
        lo_n, hi_n = lo - centre_w, hi - centre_w
        # Sampling radius s: larger than the object (the box's farthest corner from t_hat).
        corners = np.array([[x, y, z] for x in (lo_n[0], hi_n[0]) for y in (lo_n[1], hi_n[1]) for z in (lo_n[2], hi_n[2])])
        self.s = float(np.linalg.norm(corners, axis=1).max() * 1.05)
        lo_g, hi_g, shape = grid_shape(lo_n, hi_n, cfg.grid[0])
        self.field = GridField(lo_g, hi_g, shape, sigma_ref_mm=float((hi_g - lo_g).max() / (cfg.grid[0] - 1)) / cfg.density_scale,
                               colour_upsample=cfg.colour_upsample).to(self.device)
        self._init_from_hull(hull, hlo - centre_w, hhi - centre_w)
        # Per-frame appearance (lights from above: up = -z of the board = of the initial NeRF frame).
        self.appearance = Appearance(N, up=(0.0, 0.0, -1.0)).to(self.device) if cfg.appearance == "lambert" else None
        if self.appearance is not None:
            self.field.update_normals()
        self.stage = 0
        self._check_volume()
        self._build_pool()
        self.gen = torch.Generator(device=self.device)
        self.gen.manual_seed(int(cfg.seed))
        self._make_optimisers()
        self.pose_state: dict[str, torch.Tensor] = {}
        # Per-view constants (float64): world_from_cam, K, box centres.
        self._world_from_cam = torch.as_tensor(np.linalg.inv(T), dtype=torch.float64, device=self.device)
        self._cam_from_world = torch.as_tensor(T, dtype=torch.float64, device=self.device)
        self._K = torch.as_tensor(K, dtype=torch.float64, device=self.device)
        self._Kinv = torch.as_tensor(np.linalg.inv(K), dtype=torch.float64, device=self.device)
        self._t2d = torch.as_tensor(scene.box_centre, dtype=torch.float64, device=self.device)
        self._w0c = torch.as_tensor(self.world_from_cam0, dtype=torch.float64, device=self.device)

    # ------------------------------------------------------------------ set-up
    def _hull_box(self, hull, lo, hi, extra_vox=2):
        nz, ny, nx = hull.shape
        vox = (hi - lo) / (np.array([nx, ny, nz]) - 1)
        idx = np.argwhere(hull)[:, ::-1]
        a = lo + idx.min(0) * vox
        b = lo + idx.max(0) * vox
        m = self.cfg.box_margin * (b - a).max() + extra_vox * vox.max()
        return a - m, b + m

    def _init_from_hull(self, hull: np.ndarray, hlo: np.ndarray, hhi: np.ndarray) -> None:
        f = self.field
        h = torch.as_tensor(hull, dtype=torch.float32, device=self.device)[None, None]
        pts = f.centres().view(-1, 3)
        g = ((pts - torch.as_tensor(hlo, dtype=torch.float32, device=self.device))
             / torch.as_tensor(hhi - hlo, dtype=torch.float32, device=self.device) * 2 - 1)
        v = F.grid_sample(h, g.view(1, 1, 1, -1, 3), mode="bilinear", padding_mode="zeros", align_corners=True)
        v = v.view(f.shape)
        with torch.no_grad():
            # outside: the same small density (softplus(-6) / v0) whatever density_scale
            out = softplus_inv(F.softplus(torch.tensor(-6.0, dtype=torch.float64)) / self.cfg.density_scale).float()
            inside = torch.tensor(3.0) if self.cfg.hull_od is None else \
                softplus_inv(torch.tensor(float(self.cfg.hull_od)) / self.cfg.density_scale).float()
            f.values[:, 0] = torch.where(v.reshape(-1) > 0.5, inside, out)
            f.values[:, 1:] = 0.0
        f.update_occupancy(dilate=1)

    def _check_volume(self) -> None:
        """Warn about frames whose mask reaches outside the projection of the sampled volume."""
        sc = self.scene
        W, H = sc.size
        lo, hi = self.field.lo.cpu().numpy().astype(np.float64), self.field.hi.cpu().numpy().astype(np.float64)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        P0 = self.pose.numpy()
        bad = []
        for i in range(len(sc.im_ids)):
            cam_from_nerf = sc.cam_from_world[i] @ self.world_from_cam0 @ P0
            p = corners @ cam_from_nerf[:3, :3].T + cam_from_nerf[:3, 3]
            if (p[:, 2] <= 1e-6).any():
                continue
            uv = (p @ sc.K[i].T)[:, :2] / (p @ sc.K[i].T)[:, 2:3]
            poly = np.zeros((H, W), np.uint8)
            cv2.fillConvexPoly(poly, cv2.convexHull(np.round(uv).astype(np.int32)), 1)
            poly = cv2.dilate(poly, np.ones((3, 3), np.uint8)) > 0
            m = sc.mask[i]
            n_out = int((m & ~poly).sum())
            if n_out > max(3, self.cfg.warn_outside_frac * m.sum()):
                bad.append((int(sc.im_ids[i]), n_out / max(1, m.sum())))
        self.outside_frames = bad
        if bad:
            desc = ", ".join(f"{i} ({100 * f:.1f} %)" for i, f in bad[:30])
            msg = (f"the object leaves the sampled volume in {len(bad)} frame(s): {desc} (mask pixels outside "
                   "the volume; the object moved, or masks/poses are wrong there)")
            log.warning(msg)
            self.warnings.append(msg)

    def _build_pool(self) -> None:
        """Pixels of every view whose rays can meet the field's box (at the initial pose)."""
        sc = self.scene
        W, H = sc.size
        P0 = self.pose.numpy()
        lo, hi = self.field.lo.cpu().numpy().astype(np.float64), self.field.hi.cpu().numpy().astype(np.float64)
        fr, us, vs = [], [], []
        for i in range(len(sc.im_ids)):
            box = _box_pixels(sc.K[i], sc.cam_from_world[i] @ self.world_from_cam0 @ P0, lo, hi, W, H, pad=4)
            if box is None:
                continue
            x0, y0, x1, y1 = box
            vv, uu = np.mgrid[y0:y1, x0:x1]
            fr.append(np.full(uu.size, i, np.int64))
            us.append(uu.ravel())
            vs.append(vv.ravel())
        fr, us, vs = np.concatenate(fr), np.concatenate(us), np.concatenate(vs)
        dev = self.device
        self.pool_frame = torch.as_tensor(fr, device=dev)
        self.pool_uv = torch.as_tensor(np.stack([us, vs], -1), dtype=torch.float64, device=dev)
        self.pool_rgb = torch.as_tensor(sc.rgb[fr, vs, us], device=dev)
        self.pool_mask = torch.as_tensor(sc.mask[fr, vs, us], device=dev)
        self.pool_free = self._free_maps(fr, us, vs)
        self.pool_bg = None
        if self.cfg.background:
            from nerfpose.reconstruct.scene import background_estimate

            bg = np.stack([background_estimate(sc.rgb[i], sc.mask[i]) for i in range(len(sc.im_ids))])
            self.pool_bg = torch.as_tensor(bg[fr, vs, us], device=dev)

    def _free_maps(self, fr: np.ndarray, us: np.ndarray, vs: np.ndarray) -> torch.Tensor | None:
        """Per pool pixel (frame ``fr``, pixel ``us``, ``vs``): whether the free-space term bounds its rays
        (the stereo depth confirmed there), and the maps that :meth:`_free_t` reads: the confirmed depths
        of the carving's views, padded (``self._free_depth`` (N, H + 2, W + 2), +inf where none), and the
        length along the ray per millimetre of depth (``self.pool_ray_len``). None when the term is off."""
        st = self.stereo_stats
        if st is None or st.depth is None or self.cfg.w_free <= 0:
            return None
        N = len(self.scene.im_ids)
        depth = np.full((N,) + tuple(np.asarray(st.depth.shape[1:]) + 2), np.inf, np.float32)
        depth[self._stereo_views, 1:-1, 1:-1] = np.where(np.isfinite(st.depth), st.depth, np.inf)
        self._free_depth = torch.as_tensor(depth, device=self.device)
        Kinv = np.linalg.inv(self.scene.K)[fr]  # (M, 3, 3)
        uv1 = np.stack([us, vs, np.ones_like(us)], -1).astype(np.float64)
        ray_len = np.linalg.norm(np.einsum("mij,mj->mi", Kinv, uv1), axis=1)  # mm along the ray per mm of z
        self.pool_ray_len = torch.as_tensor(ray_len.astype(np.float32), device=self.device)
        return torch.as_tensor(np.isfinite(depth[fr, vs + 1, us + 1]), device=self.device)

    def _free_t(self, idx: torch.Tensor, offset: torch.Tensor | None, group: int) -> torch.Tensor | None:
        """Per ray (pool pixels ``idx``, ``group`` rays each at ``offset`` (R, 2) px from the centre, None:
        at it), the distance along the ray in front of which the field should be empty: the confirmed depth
        that bounds it (``free_px``), less ``free_margin_mm``; -inf where its pixel has no depth."""
        if self.pool_free is None:
            return None
        from nerfpose.reconstruct.stereo import free_bound

        uv = self.pool_uv[idx].long()
        rep = (lambda x: x.repeat_interleave(group, 0)) if group > 1 else (lambda x: x)
        d = free_bound(self._free_depth, rep(self.pool_frame[idx]), rep(uv[:, 0]), rep(uv[:, 1]),
                       None if offset is None else offset.to(self._free_depth.dtype), self.cfg.free_px)
        t = d * rep(self.pool_ray_len[idx]) - self.cfg.free_margin_mm
        return torch.where(rep(self.pool_free[idx]) & torch.isfinite(t), t, torch.tensor(-math.inf, device=t.device))

    @torch.no_grad()
    def _rescale_density(self, k: float) -> None:
        """Divide the density unit by ``k`` keeping the density itself (``softplus(raw') * k =
        softplus(raw)``): further steps can then reach ``k`` times sharper surfaces."""
        f = self.field
        f.values[:, 0] = softplus_inv(F.softplus(f.values[:, 0]) / k)
        f.sigma_ref_mm /= k

    def _make_optimisers(self) -> None:
        self.opt = LazyAdam(self.field.values, lr=self.cfg.lr)
        self.opt_c = LazyAdam(self.field.colour, lr=self.cfg.lr) if self.field.colour is not None else None
        if self.appearance is not None and not hasattr(self, "opt_app"):
            self.opt_app = torch.optim.Adam(self.appearance.parameters(), lr=self.cfg.lr_app)

    def shading(self, frames: torch.Tensor | None = None):
        """Appearance of training views ``frames`` (indices), or their mean (None); None without a model."""
        if self.appearance is None:
            return None
        return self.appearance.mean() if frames is None else self.appearance.frames(frames)

    # ------------------------------------------------------------------ schedule
    def stage_iters(self) -> list[int]:
        return [int(round(a * self.cfg.iters)) for a in self.cfg.stage_at[:len(self.cfg.grid)]]

    def _advance_stage(self) -> None:
        """Coarse-to-fine: refit the box to the occupied voxels and resample at the next resolution."""
        self.stage += 1
        f = self.field
        box = f.occupied_box()
        lo, hi = (f.lo.cpu().numpy().astype(np.float64), f.hi.cpu().numpy().astype(np.float64)) if box is None else box
        n = self.cfg.grid[self.stage]
        m = self.cfg.box_margin * (hi - lo).max() + 2 * (hi - lo).max() / (n - 1) + f.voxel_mm
        lo, hi = lo - m, hi + m
        if self.cfg.board_clip_mm is not None:
            # The board plane in the NeRF frame (P0 keeps the NeRF axes close to the board's).
            nfw = np.linalg.inv(self.world_from_nerf())
            z_board = float(nfw[2, 3] + self.cfg.board_clip_mm * nfw[2, 2])
            hi[2] = min(hi[2], z_board) if z_board > lo[2] else hi[2]
        lo_g, hi_g, shape = grid_shape(lo, hi, n)
        self.field = f.resampled(lo_g, hi_g, shape)
        if self.stage == len(self.cfg.grid) - 1 and self.cfg.sharpen_last != 1.0:
            self._rescale_density(self.cfg.sharpen_last)
        if self.appearance is not None:
            self.field.update_normals()
        self._make_optimisers()
        log.debug("stage %d: grid %s, voxel %.3f mm", self.stage, shape, self.field.voxel_mm)

    # ------------------------------------------------------------------ rays and poses
    def nerf_from_world(self) -> torch.Tensor:
        """(4, 4) float64, differentiable in P0."""
        P0 = self.pose()
        R, t = P0[:3, :3], P0[:3, 3]
        inv = torch.eye(4, dtype=P0.dtype, device=P0.device).clone()
        inv[:3, :3] = R.T
        inv[:3, 3] = -R.T @ t
        return inv @ torch.linalg.inv(self._w0c)

    def _rays(self, frame: torch.Tensor, uv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        uv1 = torch.cat([uv, torch.ones_like(uv[:, :1])], -1)
        d_cam = torch.einsum("nij,nj->ni", self._Kinv[frame], uv1)
        Twc = self._world_from_cam[frame]
        d_w = torch.einsum("nij,nj->ni", Twc[:, :3, :3], d_cam)
        d_w = d_w / d_w.norm(dim=-1, keepdim=True)
        o_w = Twc[:, :3, 3]
        Tnw = self.nerf_from_world()
        o = o_w @ Tnw[:3, :3].T + Tnw[:3, 3]
        d = d_w @ Tnw[:3, :3].T
        return o.float(), d.float()

    def centre_error(self) -> torch.Tensor:
        """(N,) reprojection error of the NeRF origin against the box centres, in units of f (differentiable)."""
        cam_from_nerf = self._cam_from_world @ self._w0c @ self.pose()
        t = cam_from_nerf[:, :3, 3]
        uvw = torch.einsum("nij,nj->ni", self._K, t)
        uv = uvw[:, :2] / uvw[:, 2:3]
        return ((uv - self._t2d) / self._K[:, 0, 0, None]).norm(dim=-1)

    def mask_views(self, n: int | None = None):
        """``n`` (default ``cfg.surface_views``) evenly spaced training views for the surface level, or
        None when ``n`` is 0."""
        from nerfpose.reconstruct.export import MaskViews

        n = self.cfg.surface_views if n is None else n
        if n <= 0:
            return None
        sc = self.scene
        idx = np.unique(np.linspace(0, len(sc.im_ids) - 1, min(n, len(sc.im_ids))).round().astype(int))
        return MaskViews(sc.K[idx], sc.cam_from_world[idx] @ self.world_from_nerf(), sc.mask[idx])

    def cam_from_nerf(self) -> np.ndarray:
        """(N, 4, 4) mm: the object (NeRF-frame) pose of every view, ``P_delta_i0 @ P0``."""
        return self.scene.cam_from_world @ self.world_from_cam0 @ self.pose.numpy()

    def world_from_nerf(self) -> np.ndarray:
        """(4, 4) mm."""
        return self.world_from_cam0 @ self.pose.numpy()

    # ------------------------------------------------------------------ training
    def step(self) -> StepStats:
        """One optimisation step (stage changes and occupancy updates included)."""
        cfg = self.cfg
        st = self.stage_iters()
        while self.stage + 1 < len(st) and self.it >= st[self.stage + 1]:
            self._advance_stage()
        s_at = self.surface_iter()
        if s_at is not None and self.it >= s_at and not self.field.is_sdf:
            self._to_surface()
        surface = self.field.is_sdf
        frac = self.it / max(1, cfg.iters)
        decay = cfg.lr_final_ratio ** frac
        if surface:
            fs = (self.it - s_at) / max(1, cfg.iters - s_at)
            b0, b1 = cfg.surface_beta
            self.field.sdf_beta_mm = self.field.voxel_mm * b0 * (b1 / b0) ** fs
            self.opt.lr = cfg.surface_lr * self.field.voxel_mm * 0.1 ** fs
            if self.opt_c is not None:
                self.opt_c.lr = cfg.surface_lr_colour * 0.1 ** fs
        else:
            self.opt.lr = cfg.lr * decay
            if self.opt_c is not None:
                self.opt_c.lr = cfg.lr * decay
        if self.it > 0 and self.it % cfg.occ_every == 0:
            self.field.update_occupancy()
            if self.appearance is not None:
                self.field.update_normals()
        elif surface and self.it % SURFACE_OCC_EVERY == 0:  # the band follows the moving surface
            self.field.update_occupancy()
        self.field.clear_grads()
        if self.appearance is not None:
            for g in self.opt_app.param_groups:
                g["lr"] = cfg.lr_app * decay
        ss = self.pixel_samples
        if surface:  # pixels near the masks only: the surface moves by tenths of a millimetre
            pool = self._near_mask_pool()
            idx = pool[torch.randint(len(pool), (max(1, cfg.rays // ss),), generator=self.gen, device=self.device)]
        else:
            idx = torch.randint(len(self.pool_frame), (max(1, cfg.rays // ss),), generator=self.gen, device=self.device)
        frame = self.pool_frame[idx]
        offset = subpixel_offsets(len(idx), ss, self.gen, self.device)
        uv = self.pool_uv[idx].repeat_interleave(ss, 0) + offset
        o, d = self._rays(frame.repeat_interleave(ss, 0), uv)
        near, far = sample_interval(o.detach(), d.detach(), self.field, o.detach().norm(dim=-1), self.s)
        step = self.field.sample_step_mm if surface else cfg.step_ratio * self.field.voxel_mm
        bg = self.pool_bg[idx].float() / 255.0 if self.pool_bg is not None else None
        free_t = self._free_t(idx, offset if ss > 1 else None, ss)
        b = render_rays(self.field, o, d, near, far, step, generator=self.gen, t_cut=cfg.t_cut,
                        rgb_geometry_grad=self.rgb_geometry_grad(), shading=self.shading(frame),
                        group=ss, background=bg, free_t=free_t)
        m = self.pool_mask[idx].float()
        c = self.pool_rgb[idx].float() / 255.0
        se = ((b.rgb - c) ** 2).mean(-1)
        l_rgb = (m * se).mean()
        l_mask = ((b.opacity - m) ** 2).mean()
        cerr = self.centre_error()
        l_centre = (cerr ** 2).mean()
        loss = l_rgb + cfg.w_mask * l_mask + cfg.w_centre * l_centre.float()
        if b.front is not None:
            loss = loss + cfg.w_free * (b.front ** 2).mean()
        w_tv, w_tv_rgb = (0.0, cfg.surface_w_tv_rgb) if surface else (cfg.w_tv, cfg.w_tv_rgb)
        if w_tv > 0 or w_tv_rgb > 0:
            loss = loss + self.tv_loss(w_tv, w_tv_rgb)
        if self.appearance is not None:
            loss = loss + cfg.w_app_reg * self.appearance.reg()
            self.opt_app.zero_grad()
        self.opt.zero_grad()
        self.pose.xi.grad = None
        loss.backward()
        got = self.field.take_grads()
        if got is not None:
            self.opt.step(got)
        if self.opt_c is not None:
            got = self.field.take_grads(colour=True)
            if got is not None:
                self.opt_c.step(got)
        if self.appearance is not None:
            self.opt_app.step()
        if not surface:  # the surface stage keeps P0 (and so the frame of the surface) fixed
            self._pose_step(decay)
        self.it += 1
        with torch.no_grad():
            nm = m.sum().clamp_min(1)
            mse = float((m * se).sum() / nm)
            pm = b.opacity > 0.5
            mb = m > 0.5
            iou = float((pm & mb).sum() / (pm | mb).sum().clamp_min(1))
            cpx = float((cerr * self._K[:, 0, 0]).mean())
        return StepStats(self.it, float(loss.detach()), -10 * math.log10(max(mse, 1e-10)), iou, cpx,
                         b.n_samples / (len(idx) * ss), int(np.prod(self.field.shape)))

    def rgb_geometry_grad(self) -> float:
        """The colour loss's gradient scale into the geometry at this step (see ``carve_at``)."""
        c = self.cfg.carve_at
        if self.field.is_sdf or (c is not None and self.it >= int(round(c * self.cfg.iters))):
            return 1.0
        return self.cfg.rgb_geometry_grad

    @property
    def pixel_samples(self) -> int:
        """Rays per pixel of the current field's renders (the surface stage's once the field is a surface)."""
        return self.cfg.surface_pixel_samples if self.field.is_sdf else self.cfg.pixel_samples

    def surface_iter(self) -> int | None:
        """The iteration at which the surface stage starts (None: no surface stage)."""
        a = self.cfg.surface_at
        return None if a is None else int(round(a * self.cfg.iters))

    def _near_mask_pool(self, radius_px: int = 4) -> torch.Tensor:
        """Indices (M,) of the pool's pixels within ``radius_px`` of their view's mask."""
        if getattr(self, "_near_pool", None) is None:
            k = np.ones((2 * radius_px + 1, 2 * radius_px + 1), np.uint8)
            near = np.stack([cv2.dilate(m.astype(np.uint8), k) > 0 for m in self.scene.mask])
            fr, uv = self.pool_frame.cpu().numpy(), self.pool_uv.cpu().numpy().astype(np.int64)
            keep = near[fr, uv[:, 1], uv[:, 0]]
            self._near_pool = torch.as_tensor(np.nonzero(keep)[0], device=self.device)
        return self._near_pool

    @torch.no_grad()
    def _to_surface(self) -> None:
        """Turn the density field into a signed-distance field (see ``ReconstructConfig.surface_at``)."""
        from nerfpose.reconstruct.export import signed_distance_grid, surface_mesh

        cfg, f = self.cfg, self.field
        floor = 0.0 if cfg.board_clip_mm is not None else None
        v, faces, solid, _ = surface_mesh(f, self.world_from_nerf(), views=self.mask_views(), floor_z_mm=floor,
                                          fill_unseen=cfg.hull_od is not None)
        lo = f.lo.cpu().numpy().astype(np.float64)
        new = f.resampled(lo, f.hi.cpu().numpy().astype(np.float64), f.shape, colour_upsample=cfg.surface_colour_upsample)
        if floor is not None:  # the mesh's underside is the board plane: voxels below it are outside
            zyx = np.argwhere(solid)
            p = lo + zyx[:, ::-1] * f.voxel_mm
            wfn = self.world_from_nerf()
            below = (p @ wfn[:3, :3].T + wfn[:3, 3])[:, 2] > floor
            solid[tuple(zyx[below].T)] = False
        sdf = signed_distance_grid(v, faces, solid, lo, f.voxel_mm)
        new.values[:, 0] = torch.as_tensor(sdf.reshape(-1), dtype=new.values.dtype, device=new.values.device)
        new.sdf_beta_mm = cfg.surface_beta[0] * f.voxel_mm
        new.update_occupancy()
        if self.appearance is not None:
            new.update_normals()
        self.field = new
        self._make_optimisers()
        log.debug("surface stage: %d vertices, beta %.3f mm", len(v), new.sdf_beta_mm)

    def tv_loss(self, w_tv: float | None = None, w_tv_rgb: float | None = None) -> torch.Tensor:
        """The weighted total variation of the logits over random occupied voxels (see ``w_tv``; the
        weights default to ``cfg.w_tv`` and ``cfg.w_tv_rgb``). A zero weight reads nothing."""
        f, cfg = self.field, self.cfg
        w_tv = cfg.w_tv if w_tv is None else w_tv
        w_tv_rgb = cfg.w_tv_rgb if w_tv_rgb is None else w_tv_rgb
        if getattr(self, "_tv_occ", (None,))[0] is not f.occ:  # the occupancy grid is replaced on update
            self._tv_occ = (f.occ, torch.nonzero(f.occ.view(-1))[:, 0])
        occ = self._tv_occ[1]
        if len(occ) == 0:
            return torch.zeros((), device=self.device)
        sel = occ[torch.randint(len(occ), (cfg.tv_voxels,), generator=self.gen, device=self.device)]
        nz, ny, nx = f.shape
        x, y, z = sel % nx, (sel // nx) % ny, sel // (nx * ny)
        sep = f.colour is not None
        tv = torch.zeros((), device=self.device)
        if w_tv > 0 or not sep:
            w = torch.tensor([w_tv] + ([] if sep else [w_tv_rgb] * 3), device=self.device)
            nbs = [torch.where(ok, sel + stride, sel)  # no neighbour at the far faces: zero difference
                   for ok, stride in ((x + 1 < nx, 1), (y + 1 < ny, nx), (z + 1 < nz, nx * ny))]
            rows = f.gather(torch.stack([sel] + nbs, -1))[..., :len(w)]  # (N, 4 voxels, channels)
            tv = (((rows[:, 1:] - rows[:, :1]) ** 2) * w).sum(-1).sum(-1).mean()
        if sep and w_tv_rgb > 0:  # the colour grid: the same voxels' corners at its resolution
            k = f.colour_upsample
            cz, cy, cx = f.colour_shape
            jitter = torch.randint(k, (3, len(sel)), generator=self.gen, device=self.device)
            X, Y, Z = ((a * k + j).clamp_max(n - 1) for a, j, n in ((x, jitter[0], cx), (y, jitter[1], cy),
                                                                   (z, jitter[2], cz)))
            c0 = (Z * cy + Y) * cx + X
            nbs = [torch.where(ok, c0 + stride, c0) for ok, stride in
                   ((X + 1 < cx, 1), (Y + 1 < cy, cx), (Z + 1 < cz, cx * cy))]
            rows = f.gather(torch.stack([c0] + nbs, -1), colour=True)
            tv = tv + w_tv_rgb * ((rows[:, 1:] - rows[:, :1]) ** 2).sum(-1).sum(-1).mean()
        return tv

    def _pose_step(self, decay: float) -> None:
        """Adam on xi with separate rotation / translation step sizes (manual, so both are exact)."""
        xi = self.pose.xi
        if xi.grad is None:
            return
        st = self.pose_state
        if not st:
            st.update(m=torch.zeros_like(xi), v=torch.zeros_like(xi), k=torch.zeros((), dtype=torch.float64))
        st["k"] += 1
        k = float(st["k"])
        st["m"].mul_(0.9).add_(xi.grad, alpha=0.1)
        st["v"].mul_(0.99).addcmul_(xi.grad, xi.grad, value=0.01)
        mh = st["m"] / (1 - 0.9 ** k)
        vh = st["v"] / (1 - 0.99 ** k)
        lr = torch.tensor([self.cfg.lr_pose_r] * 3 + [self.cfg.lr_pose_t] * 3, dtype=xi.dtype, device=xi.device)
        with torch.no_grad():
            xi -= lr * decay * mh / (vh.sqrt() + 1e-12)

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        f = self.field
        return {
            "it": self.it, "stage": self.stage, "cfg": self.cfg.to_dict(),
            "im_ids": torch.as_tensor(self.scene.im_ids),
            "values": f.values.detach().clone(), "shape": list(f.shape), "lo": f.lo.clone(), "hi": f.hi.clone(), "occ": f.occ.clone(),
            "sigma_ref_mm": f.sigma_ref_mm, "colour_upsample": f.colour_upsample,
            **({"sdf_beta_mm": f.sdf_beta_mm} if f.is_sdf else {}),
            **({"colour": f.colour.detach().clone(), "opt_c": self.opt_c.state_dict()} if f.colour is not None else {}),
            "pose_init": self.pose.init.clone(), "pose_xi": self.pose.xi.detach().clone(),
            "t_scale": self.pose.t_scale.clone(), "s": self.s, "radius_mm": self.radius_mm,
            "world_from_nerf_init": torch.as_tensor(self.world_from_nerf_init),
            "opt": self.opt.state_dict(),
            "opt_pose": {k: v.clone() for k, v in self.pose_state.items()},
            "rng": self.gen.get_state(),
            "normals": f.normals.clone(),
            **({"appearance": self.appearance.state_dict(), "opt_app": self.opt_app.state_dict()}
               if self.appearance is not None else {}),
        }

    def load_state_dict(self, sd: dict) -> None:
        if not np.array_equal(sd["im_ids"].cpu().numpy(), self.scene.im_ids):
            raise InputError("checkpoint was made from other frames than this scene's")
        saved = ReconstructConfig.from_dict(sd["cfg"])
        if saved != self.cfg:
            raise InputError("checkpoint was made with other settings; run without --resume to start again",
                             hint=f"saved: {saved}")
        self.it, self.stage, self.s, self.radius_mm = int(sd["it"]), int(sd["stage"]), float(sd["s"]), float(sd["radius_mm"])
        dev = self.device
        self.field = GridField(sd["lo"].cpu().numpy(), sd["hi"].cpu().numpy(), tuple(sd["shape"]),
                               float(sd["sigma_ref_mm"]), colour_upsample=int(sd.get("colour_upsample", self.cfg.colour_upsample)),
                               sdf_beta_mm=sd.get("sdf_beta_mm")).to(dev)
        with torch.no_grad():
            self.field.values.copy_(sd["values"].to(dev))
            if self.field.colour is not None:
                self.field.colour.copy_(sd["colour"].to(dev))
        self.field.occ = sd["occ"].to(dev)
        self.field._update_coarse()
        self.field.normals = sd["normals"].to(dev)
        self.world_from_nerf_init = sd["world_from_nerf_init"].cpu().numpy()
        self.pose = ReferencePose(sd["pose_init"].cpu().numpy(), float(sd["t_scale"])).to(dev)
        with torch.no_grad():
            self.pose.xi.copy_(sd["pose_xi"].to(dev))
        self._make_optimisers()
        self.opt.load_state_dict(sd["opt"])
        if self.opt_c is not None:
            self.opt_c.load_state_dict(sd["opt_c"])
        if self.appearance is not None:
            self.appearance.load_state_dict(sd["appearance"])
            self.opt_app.load_state_dict(sd["opt_app"])
        self.pose_state = {k: v.to(dev) for k, v in sd["opt_pose"].items()}
        self.gen.set_state(sd["rng"].cpu() if dev.type == "cpu" else sd["rng"])

    def save_checkpoint(self, path: str | Path) -> None:
        with atomic_open(path, "wb") as f:
            torch.save(self.state_dict(), f)

    def load_checkpoint(self, path: str | Path) -> None:
        try:
            sd = torch.load(path, map_location=self.device, weights_only=True)
        except Exception as e:  # noqa: BLE001 - torch raises many types for bad files
            raise InputError(f"cannot read checkpoint: {e}", file=path) from None
        self.load_state_dict(sd)

    def fit(self, until: int | None = None, callback=None, ckpt_path: str | Path | None = None,
            ckpt_every: int = 0) -> StepStats | None:
        """Run steps until iteration ``until`` (default ``cfg.iters``); checkpoint every ``ckpt_every``."""
        until = self.cfg.iters if until is None else until
        stats = None
        while self.it < until:
            stats = self.step()
            if callback is not None:
                callback(stats)
            if ckpt_path is not None and ckpt_every and self.it % ckpt_every == 0 and self.it < self.cfg.iters:
                self.save_checkpoint(ckpt_path)
        return stats
