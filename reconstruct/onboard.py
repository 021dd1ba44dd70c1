"""The whole object from BOP's static onboarding: the up and down captures merged into one model.

An object on a board never shows its underside; BOP's model-free onboarding films it twice, standing
(``onboarding_static/obj_N_up``) and turned over (``obj_N_down``), each sequence with its own world
(the board under it). :func:`reconstruct_onboarding`:

1. fits each sequence alone (:func:`nerfpose.reconstruct.run.fit_scene`, the given masks and camera
   poses as they are) and extracts its model, closed at its board plane (a guess underneath);
2. registers the down model to the up model with no initial guess: FPFH features + RANSAC
   (open3d) from several seeds, and the 24 axis permutations of the principal axes, each refined by
   point-to-plane ICP, of the down model's points its views saw (the vertices near its board plane,
   where the guess closes the model, left out) to the whole up model; the candidates are then scored
   by silhouette agreement in both captures' frames (each model rendered into the other capture's
   views, IoU with its masks). Candidates whose agreement is within the best's own disagreement
   (``ambiguity_iou``, ``ambiguity_rel``) are indistinguishable (a symmetric shape): the best (or,
   ``tie_break="turn_over"``, the one under which the down capture rests on another face, as the
   protocol turns the object over) is used, and the distinct others (rotations more than ``ambiguity_deg`` apart) are reported as an ambiguous fit;
   the used fit's translation is then polished by the same silhouette agreement
   (:func:`refine_translation`: ICP meets the up model's board closure, exact, with the down model's
   seen faces, which a short fit puts a little outside the surface);
3. fits one field to all frames of both captures in the up capture's world (down cameras:
   ``cam_from_down_world @ down_world_from_up_world``), the down frames' initial light from their own
   board's up; exports one mesh (not closed by a floor: the underside is seen), models_info, the
   pseudo-GT poses, boxes and NOCS maps of every frame of both sequences, in the up capture's
   canonical object frame (:mod:`nerfpose.reconstruct.frame`);
4. reports the registration's residuals, the silhouette agreement, and the share of the merged
   model's surface that the up frames, the down frames and both see.

With only ``_up`` (or only ``_dynamic`` with camera poses) it is the single-capture fit written
into the onboarding layout. Transforms are named ``b_from_a`` (mm); ``up_world_from_down_world`` maps a
point of the object in the down board's coordinates to the same point in the up board's.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from nerfpose.atomic import atomic_open, write_json
from nerfpose.datasets import bop_io, onboarding
from nerfpose.errors import InputError
from nerfpose.geometry import rotation_angle_deg
from nerfpose.reconstruct import export
from nerfpose.reconstruct.render import render_image
from nerfpose.reconstruct.run import checkpoint_weights
from nerfpose.reconstruct.scene import SceneData, load_scene, mask_path
from nerfpose.reconstruct.train import ReconstructConfig, Reconstructor

log = logging.getLogger(__name__)

#: Image ids of the down frames inside the merged fit (the sequences' own ids are kept in the files).
DOWN_ID_OFFSET = 1_000_000


@dataclass
class OnboardConfig:
    """Registration and merge settings.

    Attributes:
        voxel_frac: FPFH / ICP point spacing, share of the up model's diameter.
        seeds: RANSAC runs (each a seed); with the 24 principal-axis starts, every one refined by ICP.
        floor_band_vox: vertices closer than this many field voxels to their board plane are left out
            of the registration (there the model is the fit's guess, closed at the plane).
        silhouette_views: views per capture (evenly spaced) for the silhouette agreement.
        ambiguity_iou, ambiguity_rel: candidates within ``max(ambiguity_iou, ambiguity_rel * (1 - best IoU))``
            of the best mean IoU are equally good: their difference is within the best fit's own
            disagreement with the masks (the two reconstructions' errors), so the silhouettes cannot decide.
        ambiguity_deg: ... and count as distinct when their rotations differ by more than this.
        tie_break: ``iou`` (the best silhouette agreement) or ``turn_over`` (of the tied fits, the one
            that turns the object over): see :func:`choose_candidate`. For a symmetric shape with a
            symmetric texture the two are the same object; ``turn_over`` makes the down frames count as
            views of the underside, at the registration accuracy of the turned fit.
        seen_samples: surface points sampled for the share of the surface seen.
        seen_tol_frac: a point is seen by a view when it lies within this share of the diameter of
            the depth the view sees there.
        single_iters: iterations of each capture's own fit (None: the fit's ``iters``).
        single_surface: each capture's own fit has the surface stage (False: density only, faster; its
            model only serves the registration and the comparison).
        refine_step_frac, refine_min_mm, refine_evals: the chosen fit's translation polished by the
            silhouettes (:func:`refine_translation`): first step (share of the diameter), last step
            (mm), most IoU evaluations; ``refine_evals=0`` keeps the ICP fit as it is.
    """

    voxel_frac: float = 0.02
    seeds: int = 3
    floor_band_vox: float = 1.5
    silhouette_views: int = 8
    ambiguity_iou: float = 0.005
    ambiguity_rel: float = 1.0
    tie_break: str = "iou"

    def __post_init__(self) -> None:
        if self.tie_break not in ("iou", "turn_over"):
            raise InputError(f"tie_break must be 'iou' or 'turn_over', got {self.tie_break!r}", field="tie_break")
    ambiguity_deg: float = 10.0
    seen_samples: int = 20000
    seen_tol_frac: float = 0.01
    single_iters: int | None = None
    single_surface: bool = False
    refine_step_frac: float = 0.02
    refine_min_mm: float = 0.25
    refine_evals: int = 40


# --------------------------------------------------------------------------------------------------
# Geometry helpers


def board_vertices(model: export.Model) -> np.ndarray:
    """(V, 3) the model's vertices in its board (world) frame, mm."""
    R, t = model.board_from_obj[:3, :3], model.board_from_obj[:3, 3]
    return model.vertices @ R.T + t


def registration_points(model: export.Model, band_mm: float) -> np.ndarray:
    """Vertices (board frame) at least ``band_mm`` above the board plane (board z points into the table)."""
    v = board_vertices(model)
    keep = v[:, 2] < -band_mm
    return v[keep] if keep.sum() >= 50 else v


def _pcd(pts: np.ndarray, voxel: float):
    import open3d as o3d

    p = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(pts, np.float64)))
    p = p.voxel_down_sample(voxel)
    p.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * voxel, max_nn=30))
    p.orient_normals_towards_camera_location(np.asarray(p.get_center()) + np.array([0.0, 0.0, -1e6]))
    return p


def _outward_normals(p) -> None:
    """Point the normals away from the cloud's centre (closed, roughly star-shaped surfaces)."""
    n = np.asarray(p.normals)
    d = np.asarray(p.points) - np.asarray(p.get_center())
    flip = (n * d).sum(1) < 0
    n[flip] *= -1
    import open3d as o3d

    p.normals = o3d.utility.Vector3dVector(n)


def _axis_starts(src: np.ndarray, dst: np.ndarray) -> list[np.ndarray]:
    """The 24 proper rotations taking src's principal axes onto dst's (signed permutations), as 4x4
    ``dst_from_src`` about the centroids."""
    import itertools

    def axes(p):
        c = p.mean(0)
        _, _, vt = np.linalg.svd(p - c, full_matrices=False)
        return c, vt.T

    cs, As = axes(src)
    cd, Ad = axes(dst)
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            P = np.zeros((3, 3))
            for i, (j, s) in enumerate(zip(perm, signs)):
                P[j, i] = s
            R = Ad @ P @ As.T
            if np.linalg.det(R) < 0:
                continue
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = cd - R @ cs
            out.append(T)
    return out


@dataclass
class Candidate:
    """One registration hypothesis ``up_world_from_down_world`` and its figures."""

    T: np.ndarray
    source: str
    fitness: float = 0.0
    rmse_mm: float = 0.0
    iou_up: float = 0.0
    iou_down: float = 0.0

    @property
    def iou(self) -> float:
        return 0.5 * (self.iou_up + self.iou_down)

    def to_dict(self) -> dict:
        return {"up_world_from_down_world": self.T.tolist(), "source": self.source, "icp_fitness": self.fitness,
                "icp_rmse_mm": self.rmse_mm, "silhouette_iou_up": self.iou_up,
                "silhouette_iou_down": self.iou_down}


def _rank(c: Candidate) -> tuple[float, float]:
    """ICP fitness to 0.01 (near 1 for many wrong fits of a smooth shape), then RMSE."""
    return (-round(c.fitness, 2), c.rmse_mm)


def register_points(src: np.ndarray, dst: np.ndarray, voxel: float, seeds: int = 6,
                    fine: int = 12) -> list[Candidate]:
    """Global registration of point sets (mm) with no initial guess: ``dst_from_src`` candidates.

    FPFH + RANSAC (``seeds`` runs) and the 24 principal-axis starts, each refined by point-to-plane
    ICP (correspondences within 4 ``voxel``), the ``fine`` best again within 1.5 ``voxel``; distinct results (rotation > 2 deg or translation >
    ``voxel`` apart) sorted by ICP fitness (to 0.01), then RMSE."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    ps, pd = _pcd(src, voxel), _pcd(dst, voxel)
    _outward_normals(ps)
    _outward_normals(pd)
    feat = dict(search_param=o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
    fs, fd = reg.compute_fpfh_feature(ps, **feat), reg.compute_fpfh_feature(pd, **feat)
    starts = []
    for k in range(seeds):
        o3d.utility.random.seed(1000 + k)
        r = reg.registration_ransac_based_on_feature_matching(
            ps, pd, fs, fd, True, 1.5 * voxel, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(1.5 * voxel)],
            reg.RANSACConvergenceCriteria(50000, 0.999))
        starts.append((np.asarray(r.transformation), f"fpfh_ransac_seed{k}"))
    starts += [(T, f"principal_axes_{i}") for i, T in enumerate(_axis_starts(np.asarray(ps.points),
                                                                            np.asarray(pd.points)))]
    def icp(T, dist, iters):
        r = reg.registration_icp(ps, pd, dist, T, reg.TransformationEstimationPointToPlane(),
                                 reg.ICPConvergenceCriteria(max_iteration=iters))
        return np.asarray(r.transformation), float(r.fitness), float(r.inlier_rmse)

    # coarse ICP from every start, the fine ICP from the best `fine` of them
    coarse = []
    for T0, name in starts:
        T, fit, rmse = icp(T0, 4 * voxel, 20)
        coarse.append(Candidate(T, name, fit, rmse))
    coarse.sort(key=_rank)
    cands: list[Candidate] = []
    for c0 in coarse[:fine]:
        T, fit, rmse = icp(c0.T, 1.5 * voxel, 40)
        c = Candidate(T.copy(), c0.source, fit, rmse)
        dup = next((k for k, d in enumerate(cands) if float(rotation_angle_deg(d.T[:3, :3], c.T[:3, :3])) < 2.0
                    and np.linalg.norm(d.T[:3, 3] - c.T[:3, 3]) < voxel), None)
        if dup is None:
            cands.append(c)
        elif _rank(c) < _rank(cands[dup]):
            cands[dup] = c
    cands.sort(key=_rank)
    return cands


def turn_over_deg(up_world_from_down_world: np.ndarray) -> float:
    """Angle (deg) between the down board's up direction, mapped into the up world, and the up board's."""
    up = np.array([0.0, 0.0, -1.0])
    return float(np.degrees(np.arccos(np.clip(up @ (up_world_from_down_world[:3, :3] @ up), -1.0, 1.0))))


def choose_candidate(cands: list[Candidate], ocfg: OnboardConfig) -> tuple[Candidate, list[Candidate], float]:
    """(the fit used, the distinct others as good, the IoU gap counted as a tie) of silhouette-scored fits.

    Fits within ``max(ambiguity_iou, ambiguity_rel * (1 - best IoU))`` of the best mean IoU cannot be told
    apart by the silhouettes (a symmetric shape). ``tie_break``: ``iou`` uses the best agreement;
    ``turn_over`` the one under which the down capture rests on another face (the largest
    :func:`turn_over_deg`, to the degree; then the IoU), as the onboarding protocol turns the object
    over. The others more than ``ambiguity_deg`` from it are returned (reported, never hidden)."""
    top = max(cands, key=lambda c: c.iou)
    gap = max(ocfg.ambiguity_iou, ocfg.ambiguity_rel * (1.0 - top.iou))
    tied = [c for c in cands if top.iou - c.iou <= gap]
    best = max(tied, key=lambda c: (round(turn_over_deg(c.T)), c.iou)) if ocfg.tie_break == "turn_over" else top
    ambiguous = [c for c in tied if c is not best
                 and float(rotation_angle_deg(best.T[:3, :3], c.T[:3, :3])) > ocfg.ambiguity_deg]
    return best, ambiguous, gap


def refine_translation(T: np.ndarray, score, step_mm: float, min_mm: float, max_evals: int
                       ) -> tuple[np.ndarray, float, float, int]:
    """The translation of ``T`` (4, 4) polished by a compass search on ``score(T)`` (higher is better):
    steps of ``step_mm`` along +-x, +-y, +-z of the target frame, the best improving one taken, the step
    halved when none improves, until it is below ``min_mm`` or ``max_evals`` scores were taken. The
    rotation is kept. Returns (T, score before, score after, evaluations).

    Why: ICP fits the down model's seen points to the whole up model, including the up model's closure
    at its board, which lies exactly on the plane the object stood on, while the seen faces of a short
    fit lie a little outside the true surface (a density-only field is a few mm too large). Under a
    turn-over the down capture's seen face meets that closure, so the fit is off by the bias along the
    up direction; the silhouettes of both captures' views measure the object's extent directly.
    """
    T = np.asarray(T, np.float64).copy()
    s0 = best = float(score(T))
    n, step = 1, float(step_mm)
    dirs = np.concatenate([np.eye(3), -np.eye(3)])
    while step >= min_mm and n < max_evals:
        trial = None
        for d in dirs:
            if n >= max_evals:
                break
            Tc = T.copy()
            Tc[:3, 3] += step * d
            v = float(score(Tc))
            n += 1
            if v > best + 1e-6 and (trial is None or v > trial[0]):
                trial = (v, Tc)
        if trial is None:
            step /= 2
        else:
            best, T = trial
    return T, s0, best, n


def _views(scene: SceneData, n: int) -> np.ndarray:
    return np.unique(np.linspace(0, len(scene.im_ids) - 1, min(n, len(scene.im_ids))).round().astype(int))


def silhouette_iou(vertices_world: np.ndarray, faces: np.ndarray, scene: SceneData, idx: np.ndarray,
                   scene_from_mesh_world: np.ndarray) -> float:
    """Mean mask IoU of a mesh (vertices in its world, mm) rendered into ``scene``'s views ``idx``
    (``scene_from_mesh_world`` maps the mesh's world into the scene's) against their masks."""
    from nerfpose.metrics import mask_iou
    from nerfpose.render import MeshRenderer

    rend = MeshRenderer(vertices_world, faces)
    W, H = scene.size
    out = []
    for i in idx:
        m = rend.render(scene.K[i], scene.cam_from_world[i] @ scene_from_mesh_world, W, H).full("mask", False)
        out.append(mask_iou(m, scene.mask[i]))
    return float(np.mean(out)) if out else 0.0


def surface_seen(vertices: np.ndarray, faces: np.ndarray, views: list[tuple[np.ndarray, np.ndarray, int, int]],
                 n: int, tol_mm: float, seed: int = 0) -> np.ndarray:
    """(n,) bool: which of ``n`` points sampled uniformly (seeded) on the mesh some view sees.

    ``views``: (K (3, 3), cam_from_mesh (4, 4) mm, width, height). A point is seen when it projects
    inside the image in front of the camera and within ``tol_mm`` of the depth the mesh has there."""
    import trimesh

    from nerfpose.render import MeshRenderer

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    rend = MeshRenderer(vertices, faces)
    seen = np.zeros(len(pts), bool)
    for K, T, W, H in views:
        q = pts @ T[:3, :3].T + T[:3, 3]
        z = q[:, 2]
        ok = z > 1e-6
        uv = (q @ K.T)[:, :2] / np.where(ok, z, 1.0)[:, None]
        u, v = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        ok &= (u >= 0) & (u < W) & (v >= 0) & (v < H)
        depth = rend.render(K, T, W, H, roi=None).full("depth")
        d = np.zeros(len(pts))
        d[ok] = depth[v[ok], u[ok]]
        seen |= ok & (d > 0) & (np.abs(z - d) <= tol_mm)
    return seen


def merged_scene(up: SceneData, down: SceneData, up_world_from_down_world: np.ndarray) -> SceneData:
    """The frames of both captures as one scene in the up capture's world (down ids offset by
    :data:`DOWN_ID_OFFSET`)."""
    if up.size != down.size:
        raise InputError(f"up and down images differ in size after downscaling ({up.size} vs {down.size})",
                         file=down.scene_dir / "rgb")
    down_world_from_up_world = np.linalg.inv(up_world_from_down_world)
    return SceneData(scene_dir=up.scene_dir, im_ids=np.concatenate([up.im_ids, down.im_ids + DOWN_ID_OFFSET]),
                     rgb=np.concatenate([up.rgb, down.rgb]), mask=np.concatenate([up.mask, down.mask]),
                     K=np.concatenate([up.K, down.K]),
                     cam_from_world=np.concatenate([up.cam_from_world, down.cam_from_world @ down_world_from_up_world]),
                     box_centre=np.concatenate([up.box_centre, down.box_centre]), scale=up.scale,
                     orig_size=up.orig_size)


# --------------------------------------------------------------------------------------------------
# Fits


def _fit(scene: SceneData, cfg: ReconstructConfig, device: str, light_up: np.ndarray | None = None,
         callback=None) -> Reconstructor:
    """Fit a field to ``scene``; ``light_up`` (N, 3): each frame's initial light direction (world)."""
    rec = Reconstructor(scene, cfg, device=device)
    if light_up is not None and rec.appearance is not None:
        with torch.no_grad():
            # the NeRF frame has the world's axes up to P0's rotation (a gauge, its step tiny)
            R = rec.world_from_nerf()[:3, :3]
            L = torch.as_tensor((light_up @ R) * float(rec.appearance.light[0].norm()), dtype=torch.float32)
            rec.appearance.light.copy_(L.to(rec.appearance.light.device))
    rec.fit(callback=callback)
    return rec


def _model(rec: Reconstructor, floor: bool) -> export.Model:
    return export.extract_model(rec.field, rec.world_from_nerf(), shading=rec.shading(), views=rec.mask_views(),
                                floor_z_mm=0.0 if floor and rec.cfg.board_clip_mm is not None else None,
                                fill_unseen=rec.cfg.hull_od is not None)


def _weights(rec: Reconstructor, model: export.Model) -> dict:
    return checkpoint_weights(rec, model, rec.world_from_nerf(), rec.pose.numpy())


def _export_sequence(seq: onboarding.Sequence, out_dir: Path, obj_id: int, rec: Reconstructor,
                     model: export.Model, world_from_obj: np.ndarray, nocs: bool) -> list[Path]:
    """Pseudo-GT (scene_gt.json), boxes (scene_gt_info.json) and NOCS maps of every posed frame of a
    sequence whose world is mapped to the object by ``world_from_obj`` (mm)."""
    from nerfpose.render import MeshRenderer

    renderer = MeshRenderer(model.vertices, model.faces)
    W, H = seq.size
    gts, infos, files = {}, {}, []
    for im_id, cam in seq.cams.items():
        if cam.cam_from_world is None or im_id not in seq.im_ids:
            continue
        cam_from_obj = cam.cam_from_world @ world_from_obj
        gts[im_id] = [bop_io.GtInstance(obj_id, cam_from_obj[:3, :3], cam_from_obj[:3, 3])]
        r = renderer.render(cam.K, cam_from_obj, W, H, roi="auto")
        full, depth = r.full("mask", False), r.full("depth")
        mp = mask_path(seq.path, im_id, seq.gt_id)
        visib = full & bop_io.load_mask(mp) if mp is not None else full
        n_all, n_vis = int(full.sum()), int(visib.sum())
        infos[im_id] = [bop_io.GtInfo(bop_io.mask_bbox(full), bop_io.mask_bbox(visib), n_all, n_all, n_vis,
                                      n_vis / n_all if n_all else 0.0)]
        if nocs:
            img = render_image(rec.field, cam.K, cam_from_obj @ model.obj_from_nerf, W, H, rec.s, depth_guide=depth,
                               shading=rec.shading(), rgb=False)
            m = (img["mask"] > 0.5) & visib
            xyz = img["xyz"] @ model.obj_from_nerf[:3, :3].T + model.obj_from_nerf[:3, 3]
            f = out_dir / "nocs" / f"{im_id:06d}_{seq.gt_id:06d}.png"
            bop_io.save_png(f, export.encode_nocs(xyz, m, model.min_xyz, model.size_xyz))
            files.append(f)
    bop_io.save_scene_gt(out_dir / "scene_gt.json", gts)
    bop_io.save_scene_gt_info(out_dir / "scene_gt_info.json", infos)
    return [out_dir / "scene_gt.json", out_dir / "scene_gt_info.json"] + files


@dataclass
class OnboardResult:
    """What :func:`reconstruct_onboarding` produced (``report`` is also written as JSON)."""

    model: export.Model
    rec: Reconstructor
    report: dict
    paths: dict[str, str]
    up_model: export.Model | None = None
    down_model: export.Model | None = None
    up_world_from_down_world: np.ndarray | None = None
    candidates: list[Candidate] = field(default_factory=list)


def reconstruct_onboarding(root: str | Path, obj_id: int, out: str | Path | None = None,
                           cfg: ReconstructConfig | None = None, ocfg: OnboardConfig | None = None,
                           device: str = "cpu", max_size: int | None = 320, overwrite: bool = False,
                           nocs: bool = True, callback=None) -> OnboardResult:
    """Reconstruct object ``obj_id`` from the onboarding sequences under ``root`` (see the module
    docstring) and write into the dataset root ``out`` (default ``root``):

    * ``OUT/models/obj_N.ply`` + ``models_info.json`` (the merged model, canonical frame of the up capture);
    * ``OUT/onboarding_static/obj_N_up|down/scene_gt.json`` (pseudo-GT of every posed frame),
      ``scene_gt_info.json``, ``nocs/``;
    * ``OUT/nerf/obj_N.pt`` (the merged field), ``obj_N_frames.json`` (``board_from_obj`` of the up
      world, ``up_world_from_down_world``), ``obj_N_onboarding_report.json``, and each capture's own
      model ``obj_N_up.ply`` / ``obj_N_down.ply`` (closed at its board; for comparison).

    Files that exist and were not written by ``nerfpose reconstruct`` (a sequence's given
    ``scene_gt.json``, say) are refused unless ``overwrite``.
    """
    from nerfpose.reconstruct.run import _claim, check_targets

    cfg = cfg or ReconstructConfig()
    ocfg = ocfg or OnboardConfig()
    root = Path(root)
    out = Path(out) if out is not None else root
    ob = onboarding.read_onboarding(root, obj_id)
    seqs = [s for s in (ob.up, ob.down) if s is not None] or [ob.dynamic]
    if not seqs[0].has_poses:
        raise onboarding.OnboardingError("the sequence has no camera poses to fit with", file=seqs[0].path /
                                         "scene_camera.json", field="cam_R_w2c")
    name = f"obj_{obj_id:06d}"
    nerf_dir, models_dir = out / "nerf", out / "models"
    seq_out = {s.side: onboarding.sequence_dir(out, obj_id, s.side) for s in seqs}
    paths = {"model": models_dir / f"{name}.ply", "models_info": models_dir / "models_info.json",
             "weights": nerf_dir / f"{name}.pt", "frames": nerf_dir / f"{name}_frames.json",
             "report": nerf_dir / f"{name}_onboarding_report.json"}
    for side, d in seq_out.items():
        paths[f"scene_gt_{side}"] = d / "scene_gt.json"
        paths[f"scene_gt_info_{side}"] = d / "scene_gt_info.json"
    check_targets(out, [Path(p) for p in paths.values()], overwrite)
    timings: dict[str, float] = {}
    report: dict = {"obj_id": obj_id, "root": str(root), "sequences": {s.side: str(s.path) for s in seqs}}
    t0 = time.perf_counter()
    scenes = {s.side: load_scene(s.path, gt_id=s.gt_id, max_size=max_size) for s in seqs}
    single_cfg = ReconstructConfig.from_dict({**cfg.to_dict(), **({"iters": ocfg.single_iters}
                                                                  if ocfg.single_iters else {}),
                                              **({} if ocfg.single_surface else {"surface_at": None})})
    res = OnboardResult(model=None, rec=None, report=report, paths={})  # type: ignore[arg-type]
    if ob.up is None or ob.down is None:
        side = seqs[0].side
        rec = _fit(scenes[side], cfg, device, callback=callback)
        model = _model(rec, floor=True)
        timings["fit_s"] = time.perf_counter() - t0
        exports = [(seqs[0], rec.world_from_nerf() @ np.linalg.inv(model.obj_from_nerf))]
        report["merged"] = False
    else:
        # 1. each capture alone
        recs, models = {}, {}
        for side in ("up", "down"):
            t = time.perf_counter()
            recs[side] = _fit(scenes[side], single_cfg, device)
            models[side] = _model(recs[side], floor=True)
            timings[f"fit_{side}_s"] = time.perf_counter() - t
            nerf_dir.mkdir(parents=True, exist_ok=True)
            bop_io.save_ply(nerf_dir / f"{name}_{side}.ply", models[side].trimesh())
        res.up_model, res.down_model = models["up"], models["down"]
        # 2. registration down -> up
        t = time.perf_counter()
        diam = models["up"].diameter
        voxel = ocfg.voxel_frac * diam
        band = ocfg.floor_band_vox * max(recs["up"].field.voxel_mm, recs["down"].field.voxel_mm)
        # the down model's points that its views saw (its board-plane closure left out) against the
        # whole up model: under the true turn-over the down capture's underside meets the up model's
        # closure at its board, which lies on the object where it touched the board
        src = registration_points(models["down"], band)
        dst = board_vertices(models["up"])
        cands = register_points(src, dst, voxel, ocfg.seeds)
        vu, vd = board_vertices(models["up"]), board_vertices(models["down"])
        iu, idn = _views(scenes["up"], ocfg.silhouette_views), _views(scenes["down"], ocfg.silhouette_views)
        for c in cands[:12]:
            # the down model in the up frames, the up model in the down frames
            c.iou_up = silhouette_iou(vd, models["down"].faces, scenes["up"], iu, c.T)
            c.iou_down = silhouette_iou(vu, models["up"].faces, scenes["down"], idn, np.linalg.inv(c.T))
        scored = sorted(cands[:12], key=lambda c: -c.iou)
        best, ambiguous, gap = choose_candidate(scored, ocfg)
        refined = None
        if ocfg.refine_evals > 0:

            def agreement(Tc):
                return 0.5 * (silhouette_iou(vd, models["down"].faces, scenes["up"], iu, Tc)
                              + silhouette_iou(vu, models["up"].faces, scenes["down"], idn, np.linalg.inv(Tc)))

            T_ref, s0, s1, n_ev = refine_translation(best.T, agreement, ocfg.refine_step_frac * diam,
                                                     ocfg.refine_min_mm, ocfg.refine_evals)
            refined = {"moved_mm": [float(x) for x in T_ref[:3, 3] - best.T[:3, 3]], "iou_before": s0,
                       "iou_after": s1, "evaluations": n_ev}
            best = Candidate(T_ref, f"{best.source}+silhouettes", best.fitness, best.rmse_mm,
                             silhouette_iou(vd, models["down"].faces, scenes["up"], iu, T_ref),
                             silhouette_iou(vu, models["up"].faces, scenes["down"], idn, np.linalg.inv(T_ref)))
        timings["register_s"] = time.perf_counter() - t
        T = best.T
        res.up_world_from_down_world, res.candidates = T, scored
        report["registration"] = {
            "method": "FPFH + RANSAC (open3d) and principal-axis starts, point-to-plane ICP, scored by silhouette "
                      "agreement in both captures' frames; the used fit's translation polished by it",
            "voxel_mm": voxel, "floor_band_mm": band, "points": [len(src), len(dst)],
            "best": {**best.to_dict(), "turn_over_deg": turn_over_deg(best.T)},
            "tied_within_iou": gap,
            "refined": refined,
            "tie_break": ocfg.tie_break,
            "ambiguous": bool(ambiguous),
            "ambiguous_fits": [{**c.to_dict(), "angle_to_best_deg": float(rotation_angle_deg(best.T[:3, :3], c.T[:3, :3])),
                                "turn_over_deg": turn_over_deg(c.T)} for c in ambiguous],
            "candidates": [{k: v for k, v in c.to_dict().items() if k != "up_world_from_down_world"} for c in scored],
        }
        if ambiguous:
            log.warning("registration of %s down -> up is ambiguous: %d other fits agree with the silhouettes "
                        "within %.3f IoU (a symmetric shape?); the best is used", name, len(ambiguous),
                        ocfg.ambiguity_iou)
        # 3. one field from both
        t = time.perf_counter()
        merged = merged_scene(scenes["up"], scenes["down"], T)
        up_dir = np.array([0.0, 0.0, -1.0])
        light = np.concatenate([np.tile(up_dir, (len(scenes["up"].im_ids), 1)),
                                np.tile(T[:3, :3] @ up_dir, (len(scenes["down"].im_ids), 1))])
        rec = _fit(merged, cfg, device, light_up=light, callback=callback)
        model = _model(rec, floor=False)
        timings["fit_merged_s"] = time.perf_counter() - t
        world_from_obj = rec.world_from_nerf() @ np.linalg.inv(model.obj_from_nerf)
        exports = [(ob.up, world_from_obj), (ob.down, np.linalg.inv(T) @ world_from_obj)]
        report["merged"] = True
        # 4. silhouettes and the share of the surface seen
        nu = len(scenes["up"].im_ids)
        views_up = [(merged.K[i], merged.cam_from_world[i] @ world_from_obj, *merged.size) for i in range(nu)]
        views_down = [(merged.K[i], merged.cam_from_world[i] @ world_from_obj, *merged.size)
                      for i in range(nu, len(merged.im_ids))]
        tol = ocfg.seen_tol_frac * model.diameter
        s_up = surface_seen(model.vertices, model.faces, views_up, ocfg.seen_samples, tol)
        s_down = surface_seen(model.vertices, model.faces, views_down, ocfg.seen_samples, tol)
        vw = model.vertices @ world_from_obj[:3, :3].T + world_from_obj[:3, 3]
        report["merged_silhouette_iou"] = {
            "up": silhouette_iou(vw, model.faces, scenes["up"], iu, np.eye(4)),
            "down": silhouette_iou(vw, model.faces, scenes["down"], idn, np.linalg.inv(T))}
        report["surface_seen"] = {"up": float(s_up.mean()), "down": float(s_down.mean()),
                                  "both": float((s_up | s_down).mean()),
                                  "samples": ocfg.seen_samples, "tolerance_mm": tol}
    # exports
    t = time.perf_counter()
    models_dir.mkdir(parents=True, exist_ok=True)
    bop_io.save_ply(paths["model"], model.trimesh())
    from nerfpose.reconstruct.run import _owned

    infos = {}
    if paths["models_info"].is_file() and str(paths["models_info"].relative_to(out)) in _owned(out):
        infos = bop_io.load_models_info(paths["models_info"])
    infos[obj_id] = bop_io.ModelInfo(diameter=model.diameter, min_xyz=model.min_xyz, size_xyz=model.size_xyz)
    bop_io.save_models_info(paths["models_info"], infos)
    written = [paths["model"], paths["models_info"]]
    for seq, w_from_o in exports:
        written += _export_sequence(seq, seq_out[seq.side], obj_id, rec, model, w_from_o, nocs)
    timings["export_s"] = time.perf_counter() - t
    frames = {"obj_id": obj_id, "units": "mm",
              "board_from_obj": model.board_from_obj.tolist(),
              "board_from_nerf": rec.world_from_nerf().tolist(), "obj_from_nerf": model.obj_from_nerf.tolist(),
              "canonical_frame": model.frame_info, "nocs": export.nocs_mapping(model),
              "conventions": "b_from_a maps points of frame a to frame b; board = the up sequence's world; "
                             "cam_from_obj = cam_from_world @ board_from_obj (up frames), "
                             "cam_from_down_world @ inv(up_world_from_down_world) @ board_from_obj (down frames)"}
    if res.up_world_from_down_world is not None:
        frames["up_world_from_down_world"] = res.up_world_from_down_world.tolist()
        frames["single_models"] = {s: {"file": f"{name}_{s}.ply", "board_from_obj": m.board_from_obj.tolist()}
                                   for s, m in (("up", res.up_model), ("down", res.down_model))}
    write_json(paths["frames"], frames)
    with atomic_open(paths["weights"], "wb") as fh:
        torch.save(_weights(rec, model), fh)
    timings["total_s"] = time.perf_counter() - t0
    report.update({"diameter_mm": model.diameter, "vertices": len(model.vertices), "faces": len(model.faces),
                   "frames": {s.side: len(s.im_ids) for s in seqs}, "timings": timings, "warnings": rec.warnings,
                   "config": rec.cfg.to_dict(), "onboard_config": asdict(ocfg)})
    write_json(paths["report"], json.loads(json.dumps(report, default=float)))
    extra = [nerf_dir / f"{name}_{s}.ply" for s in ("up", "down") if (nerf_dir / f"{name}_{s}.ply").is_file()]
    _claim(out, [p for p in written if p.suffix != ".png"] + [paths["weights"], paths["frames"], paths["report"]]
           + extra)
    res.model, res.rec, res.report = model, rec, report
    res.paths = {k: str(v) for k, v in paths.items()}
    return res
