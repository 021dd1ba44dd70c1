"""OBJ-NeRF reconstruction quality over wall time on synthetic captures (and the lego subset).

Per object: a synthetic capture (nerfpose.synth.generate, 125 hemisphere frames at 320x240, 20 test
views); every 5th capture frame is held out, the other 100 train. Printed: the time-to-quality curve
(held-out mask IoU, masked PSNR, chamfer over training wall time, evaluation time excluded) and the
final table: held-out IoU / PSNR (held-out capture frames: same slowly moving light), IoU on the test
views (other viewpoints and lighting), chamfer (mean of both one-sided mean distances from points
sampled on one mesh to the other mesh's surface, % of the GT diameter; the point-to-point variant
is printed beside it) after the one rigid alignment canonical -> GT model frame computed from the
pseudo-GT and GT poses, the diameter error, the pseudo-GT pose errors under that alignment, wall time.
Also: the centre ablation (initial object centre 20 mm off) and the frame-rule check (two captures of
``blob`` with different camera paths: the canonical frames mapped into the GT model frame must agree).

    OMP_WAIT_POLICY=PASSIVE python benchmarks/reconstruct_quality.py [--objects blob box ...] [--iters N]
        [--threads 2] [--lego] [--no-ablation] [--no-frame-check] [--work DIR]
        [--set surface_at=0.5 ...]   (ReconstructConfig overrides; surface_at=none: no surface stage)
        [--geometry-only]   (no held-out renders: the geometry measures alone, minutes sooner)
        [--lego-iters 2000] [--lego-set w_tv=2e-3 ...]   (the same for the lego fit)

The lego subset alone: ``--objects --no-ablation --no-frame-check --lego``.

Concave objects (``--concave``: ``cup`` and ``bowl`` captured from 45-65 deg elevation, seeds 0 and 1 the
tuning captures, seeds 3 and 4 held out; ``--split`` adds the same measures to any object): the chamfer split into
the part the masks decide (outline) and the part inside every silhouette, the volume wrongly filled as a
share of the cavity's (inside the convex hull, and above the opening), the same for the masks' visual
hull, and the exported NOCS maps' error on the pixels that see inside the silhouette
(:func:`concave_metrics`, :func:`nocs_inside_error`). ``--record NAME`` writes the tables into
benchmarks/RESULTS.md.

    python benchmarks/reconstruct_quality.py --concave --record "reconstruct_quality: concave"
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import cv2  # noqa: E402
import guard  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from nerfpose.datasets import bop_io  # noqa: E402
from nerfpose.geometry import project_to_rotation, rotation_angle_deg  # noqa: E402
from nerfpose.metrics import mask_iou  # noqa: E402
from nerfpose.reconstruct import export  # noqa: E402
from nerfpose.reconstruct.render import render_image  # noqa: E402
from nerfpose.reconstruct.run import reconstruct  # noqa: E402
from nerfpose.reconstruct.scene import load_scene  # noqa: E402
from nerfpose.reconstruct.train import ReconstructConfig  # noqa: E402


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return -10 * np.log10(max(mse, 1e-12))


def _neighbour_weights(train_ids: np.ndarray, im_id: int) -> np.ndarray:
    """Linear-interpolation weights (N,) over the training views for a held-out capture frame (frames in
    capture order: the light and exposure change slowly with the frame index)."""
    w = np.zeros(len(train_ids))
    k = int(np.searchsorted(train_ids, im_id))
    a, b = max(k - 1, 0), min(k, len(train_ids) - 1)
    if a == b or train_ids[b] == train_ids[a]:
        w[a if k > 0 else b] = 1.0
    else:
        f = float(np.clip((im_id - train_ids[a]) / (train_ids[b] - train_ids[a]), 0, 1))
        w[a], w[b] = 1 - f, f
    return w


def heldout_metrics(rec, board_from_nerf: np.ndarray, scene, use_rgb: bool = True, fit: bool = True) -> dict:
    """Means over held-out views (scene: SceneData) of the mask IoU (opacity > 0.5) and masked PSNR (dB).

    PSNR variants (with a per-frame appearance model; otherwise all equal ``psnr``):
    ``psnr_mean``: the training views' mean appearance; ``psnr_interp``: the appearance interpolated
    between the neighbouring training frames (capture order; no fit); ``psnr_fit``: test-time fit of the
    view's 7 appearance numbers (field frozen, NeRF-W style) on the even pixels ((u + v) % 2 == 0) of
    its mask, PSNR on the odd pixels. ``psnr_fit_inner``: the same on the mask eroded by one pixel
    (silhouette pixels blend object and board in the images). Renders use the fit's pixel model:
    ``cfg.pixel_samples`` rays per pixel and, with ``cfg.background``, the object composited over the
    surroundings inpainted from the view's own pixels outside its mask (never from inside it)."""
    from nerfpose.reconstruct.render import fit_view_shading
    from nerfpose.reconstruct.scene import background_estimate

    out = {k: [] for k in ("iou", "psnr_mean", "psnr_interp", "psnr_fit", "psnr_fit_inner")}
    W, H = scene.size
    app = rec.appearance
    ss = rec.pixel_samples
    for i in range(len(scene.im_ids)):
        cam_from_nerf = scene.cam_from_world[i] @ board_from_nerf
        bg = background_estimate(scene.rgb[i], scene.mask[i]) if rec.cfg.background and use_rgb else None
        kw = {"pixel_samples": ss, "background": bg}
        img = render_image(rec.field, scene.K[i], cam_from_nerf, W, H, rec.s, shading=rec.shading(), rgb=use_rgb,
                           **kw)
        m, g = img["mask"] > 0.5, scene.mask[i]
        out["iou"].append(mask_iou(m, g))
        if not use_rgb:
            continue
        gt = scene.rgb[i] / 255.0
        out["psnr_mean"].append(psnr(img["rgb"][g], gt[g]))
        if app is None:
            for k in ("psnr_interp", "psnr_fit"):
                out[k].append(out["psnr_mean"][-1])
            continue
        sh = app.neighbours(_neighbour_weights(rec.scene.im_ids, int(scene.im_ids[i])))
        img = render_image(rec.field, scene.K[i], cam_from_nerf, W, H, rec.s, shading=sh, **kw)
        out["psnr_interp"].append(psnr(img["rgb"][g], gt[g]))
        if not fit:
            continue
        vv, uu = np.nonzero(g)
        even = (uu + vv) % 2 == 0
        sh = fit_view_shading(rec.field, scene.K[i], cam_from_nerf, rec.s, scene.rgb[i],
                              np.stack([uu[even], vv[even]], 1), sh, **kw)
        img = render_image(rec.field, scene.K[i], cam_from_nerf, W, H, rec.s, shading=sh, **kw)
        odd = np.zeros_like(g)
        odd[vv[~even], uu[~even]] = True
        inner = cv2.erode(g.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        out["psnr_fit"].append(psnr(img["rgb"][odd], gt[odd]))
        out["psnr_fit_inner"].append(psnr(img["rgb"][odd & inner], gt[odd & inner]))
    return {k: float(np.mean(v)) if v else float("nan") for k, v in out.items()}


def chamfer_mm(v_a, f_a, v_b, f_b, n: int = 30000, seed: int = 0, to_surface: bool = False) -> float:
    """Mean of the two one-sided mean surface distances (mm) between meshes a and b (same frame).

    Default: nearest of ``n`` samples of the other mesh, which has a floor: the GT against itself
    scores about half the sample spacing, 0.5 * sqrt(area / n) (0.35-0.45 % of the diameter for the
    synthetic objects at n = 30000). ``to_surface``: distance to the other mesh's triangles (no floor)."""
    import trimesh
    from scipy.spatial import cKDTree

    rs = np.random.RandomState(seed)
    pa = trimesh.sample.sample_surface(trimesh.Trimesh(v_a, f_a, process=False), n, seed=rs)[0]
    pb = trimesh.sample.sample_surface(trimesh.Trimesh(v_b, f_b, process=False), n, seed=rs)[0]
    if not to_surface:
        return 0.5 * (cKDTree(pb).query(pa)[0].mean() + cKDTree(pa).query(pb)[0].mean())
    import open3d as o3d

    def dist(p, v, f):
        sc = o3d.t.geometry.RaycastingScene()
        sc.add_triangles(o3d.core.Tensor(np.asarray(v, np.float32)), o3d.core.Tensor(np.asarray(f, np.uint32)))
        return sc.compute_distance(o3d.core.Tensor(np.asarray(p, np.float32))).numpy().astype(np.float64)
    return 0.5 * (dist(pa, v_b, f_b).mean() + dist(pb, v_a, f_a).mean())


#: Width (mm) of the band around the GT surface that counts as "on the surface" in the concave measures:
#: GT surface points within it of the masks' visual hull are seen by the masks; filled volume closer
#: than it to the GT surface is an outline error, not a wrongly filled cavity.
SPLIT_TAU_MM = 1.0


def _o3d_scene(v, f):
    import open3d as o3d

    sc = o3d.t.geometry.RaycastingScene()
    sc.add_triangles(o3d.core.Tensor(np.asarray(v, np.float32)), o3d.core.Tensor(np.asarray(f, np.uint32)))
    return sc


def _occupancy(v, f, pts: np.ndarray) -> np.ndarray:
    """Bool (P,): points (P, 3) inside the closed mesh (v, f) (ray parity, 3 rays voting)."""
    import open3d as o3d

    sc = _o3d_scene(v, f)
    return sc.compute_occupancy(o3d.core.Tensor(np.asarray(pts, np.float32)), nthreads=1, nsamples=3).numpy() > 0.5


def _gt_solid_mesh(v, f):
    """The GT mesh with its vertices merged (procedural objects repeat the vertices of their seams, which
    leaves ray parity undefined along them)."""
    import trimesh

    m = trimesh.Trimesh(v, f, process=False)
    m.merge_vertices()
    return np.asarray(m.vertices), np.asarray(m.faces)


def concave_metrics(v_rec: np.ndarray, f_rec: np.ndarray, gt_mesh, masks: np.ndarray, K: np.ndarray,
                    cam_from_gtobj: np.ndarray, diameter: float, voxel_mm: float = 0.8, n: int = 30000,
                    tau: float = SPLIT_TAU_MM) -> dict:
    """Where the reconstruction (v_rec (V, 3) mm in the GT model frame, f_rec) departs from the GT model,
    split into what the masks decide and what they cannot.

    The visual hull ``VH`` of the training masks (K (N, 3, 3), cam_from_gtobj (N, 4, 4), masks (N, H, W))
    is computed on a ``voxel_mm`` grid in the GT model frame. A GT surface point is *seen by the masks*
    (outline) when it lies within ``tau`` of VH's boundary, else *inside the silhouette* (cavities, the
    inside of a handle's loop, dents). A reconstructed surface point is inside the silhouette when it
    lies in VH but more than ``tau`` outside the GT solid (a lid over a cavity, the dome the masks leave
    above an opening); otherwise it takes the class of its nearest GT sample. Chamfers (% of
    ``diameter``, to the other mesh's triangles): ``chamfer_outline_pct`` / ``chamfer_inside_pct``, the
    mean of the two one-sided means over that class's points (nan when a class has under 1 % of either
    mesh's points), with their point fractions.

    Wrongly filled volume: reconstructed solid more than ``tau`` outside the GT solid, as a share (%) of
    the cavity's volume (convex hull of the GT minus the GT solid, less its ``tau`` band): in all
    (``filled_pct``), inside the convex hull (``filled_cavity_pct``: the cavity itself) and outside it
    (``filled_above_pct``: over the opening, within the GT's box grown by a sixth of its size or the
    reconstruction's box); ``hull_filled_pct``: the same for the visual hull itself
    (what the masks alone leave); nan without a cavity. ``cavity_ml``: the cavity's volume (ml).
    """
    from scipy import ndimage
    from scipy.spatial import ConvexHull, Delaunay, cKDTree

    from nerfpose.reconstruct.field import visual_hull

    vg, fg = _gt_solid_mesh(gt_mesh.vertices, gt_mesh.faces)
    # The GT's box grown by a sixth of its size (room for part of the visual hull's dome over an opening), and the
    # reconstruction's: the visual hull's figures do not depend on the reconstruction unless it reaches beyond.
    ext = vg.max(0) - vg.min(0)
    lo = np.minimum(vg.min(0) - ext / 6, v_rec.min(0)) - 4 * voxel_mm
    hi = np.maximum(vg.max(0) + ext / 6, v_rec.max(0)) + 4 * voxel_mm
    n_max = int(np.ceil((hi - lo).max() / voxel_mm)) + 1
    vh, glo, ghi = visual_hull(masks, K, cam_from_gtobj, lo, hi, n_max=n_max, tolerance=0, dilate_px=0)
    nz, ny, nx = vh.shape
    vox = float((ghi - glo)[0] / (nx - 1))
    zz, yy, xx = np.meshgrid(*(np.arange(k) for k in (nz, ny, nx)), indexing="ij")
    pts = glo + np.stack([xx, yy, zz], -1).reshape(-1, 3) * vox
    gt_in = _occupancy(vg, fg, pts).reshape(vh.shape)
    rec_in = _occupancy(v_rec, f_rec, pts).reshape(vh.shape)
    hull = Delaunay(vg[ConvexHull(vg).vertices]).find_simplex(pts).reshape(vh.shape) >= 0
    d_out = ndimage.distance_transform_edt(~gt_in) * vox  # distance outside the GT solid
    far = d_out > tau
    cavity = hull & far
    wrong = rec_in & far
    # a convex object has no cavity: its filled shares are undefined (nan), not a count over one voxel
    cav = float(cavity.sum()) if cavity.any() else float("nan")
    out = {"cavity_ml": float(cavity.sum()) * vox ** 3 / 1000, "filled_pct": 100 * float(wrong.sum()) / cav,
           "filled_cavity_pct": 100 * float((wrong & hull).sum()) / cav,
           "filled_above_pct": 100 * float((wrong & ~hull).sum()) / cav,
           "hull_filled_pct": 100 * float((vh & far).sum()) / cav}
    # Chamfer split.
    import trimesh

    rs = np.random.RandomState(0)
    pg = trimesh.sample.sample_surface(trimesh.Trimesh(vg, fg, process=False), n, seed=rs)[0]
    pr = trimesh.sample.sample_surface(trimesh.Trimesh(v_rec, f_rec, process=False), n, seed=rs)[0]
    import open3d as o3d

    d_g = _o3d_scene(v_rec, f_rec).compute_distance(o3d.core.Tensor(pg.astype(np.float32)), nthreads=1).numpy()
    d_r = _o3d_scene(vg, fg).compute_distance(o3d.core.Tensor(pr.astype(np.float32)), nthreads=1).numpy()

    def at(grid, p):
        ijk = np.clip(np.round((p - glo) / vox).astype(int), 0, np.array([nx, ny, nz]) - 1)
        return grid[ijk[:, 2], ijk[:, 1], ijk[:, 0]]

    d_vh = ndimage.distance_transform_edt(vh) * vox  # depth inside the visual hull
    g_inside = at(d_vh, pg) > tau + 0.5 * vox
    r_inside = (at(vh, pr) & (at(d_out, pr) > tau)) | (~(at(d_out, pr) > tau) & g_inside[cKDTree(pg).query(pr)[1]])
    for name, gsel, rsel in (("outline", ~g_inside, ~r_inside), ("inside", g_inside, r_inside)):
        ok = gsel.mean() >= 0.01 and rsel.mean() >= 0.01
        out[f"chamfer_{name}_pct"] = float(100 * 0.5 * (d_g[gsel].mean() + d_r[rsel].mean()) / diameter) if ok \
            else float("nan")
        out[f"frac_{name}_gt"], out[f"frac_{name}_rec"] = float(gsel.mean()), float(rsel.mean())
    out["chamfer_all_pct"] = float(100 * 0.5 * (d_g.mean() + d_r.mean()) / diameter)
    out["_vh"] = {"vh": vh, "lo": glo, "vox": vox}
    return out


def evaluate_concave(cap: Path, out: Path, train_ids: list[int]) -> dict:
    """:func:`concave_metrics` and :func:`nocs_inside_error` of the reconstruction ``nerfpose reconstruct``
    wrote into ``out`` from the synthetic capture ``cap`` (its training frames ``train_ids``), read back
    from the files (mesh, pseudo-GT, field weights)."""
    from types import SimpleNamespace

    from nerfpose.reconstruct.field import field_from_weights

    scene_dir = cap / "gt" / "train" / "000001"
    gt_mesh = bop_io.load_ply(cap / "gt" / "models" / "obj_000001.ply")
    gt_info = bop_io.load_models_info(cap / "gt" / "models" / "models_info.json")[1]
    pseudo = bop_io.load_scene_gt(out / "train" / "000001" / "scene_gt.json") if (out / "train").is_dir() else \
        bop_io.load_scene_gt(next(out.rglob("scene_gt.json")))
    gt = bop_io.load_scene_gt(scene_dir / "scene_gt.json")
    A, _, _ = alignment(pseudo, gt)
    m = bop_io.load_ply(next((out / "models").glob("obj_*.ply")))
    w = torch.load(next((out / "nerf").glob("obj_*[0-9].pt")), map_location="cpu", weights_only=True)
    model = SimpleNamespace(vertices=np.asarray(m.vertices, np.float64), faces=np.asarray(m.faces),
                            obj_from_nerf=w["obj_from_nerf"].numpy().astype(np.float64))
    v = model.vertices @ A[:3, :3].T + A[:3, 3]
    tr = load_scene(scene_dir, im_ids=train_ids)
    cam_from_gtobj = np.stack([_T(gt[i][0]) for i in tr.im_ids])
    cm = concave_metrics(v, model.faces, gt_mesh, tr.mask, tr.K, cam_from_gtobj, gt_info.diameter)
    vh = cm.pop("_vh")
    rec = SimpleNamespace(field=field_from_weights(w), s=float(w["s"]))
    test = load_scene(cap / "gt" / "test" / "000001")
    cm.update(nocs_inside_error(rec, model, A, gt_mesh, test, np.linalg.inv(_gt_from_board(cap)), vh))
    return cm


def nocs_inside_error(rec, model, gtobj_from_obj: np.ndarray, gt_mesh, test, board_from_gtobj: np.ndarray,
                      masks_vh: dict) -> dict:
    """NOCS maps of the reconstruction against the GT model's on the test views, over the pixels whose
    GT surface point lies inside the silhouette (``masks_vh``: {"vh": bool grid, "lo", "vox"}: deeper than
    ``SPLIT_TAU_MM`` inside the training masks' visual hull, e.g. a mug's inside).

    The reconstruction's maps are made as ``nerfpose reconstruct`` makes them (the field rendered in the
    band of the exported mesh's depth; xyz in its canonical frame), mapped into the GT model frame by
    ``gtobj_from_obj``. Returns the median / p90 error (mm) of the 3D point behind each inside pixel the
    reconstruction covers, and the share of inside pixels it leaves empty (%)."""
    from scipy import ndimage

    from nerfpose.render import MeshRenderer

    gt_r = MeshRenderer(gt_mesh.vertices, gt_mesh.faces)
    rec_r = MeshRenderer(model.vertices, model.faces)
    vh, glo, vox = masks_vh["vh"], masks_vh["lo"], masks_vh["vox"]
    d_vh = ndimage.distance_transform_edt(vh) * vox
    nz, ny, nx = vh.shape
    W, H = test.size
    errs, n_in, n_miss = [], 0, 0
    for i in range(len(test.im_ids)):
        cam_from_gtobj = test.cam_from_world[i] @ board_from_gtobj
        g = gt_r.render(test.K[i], cam_from_gtobj, W, H, roi="auto", outputs=("mask", "xyz_obj"))
        gm, gx = g.full("mask", False), g.full("xyz_obj", 0.0)
        p = gx[gm]
        ijk = np.clip(np.round((p - glo) / vox).astype(int), 0, np.array([nx, ny, nz]) - 1)
        inside = np.zeros_like(gm)
        inside[gm] = d_vh[ijk[:, 2], ijk[:, 1], ijk[:, 0]] > SPLIT_TAU_MM + 0.5 * vox
        if not inside.any():
            continue
        cam_from_obj = cam_from_gtobj @ gtobj_from_obj
        depth = rec_r.render(test.K[i], cam_from_obj, W, H, roi="auto").full("depth")
        img = render_image(rec.field, test.K[i], cam_from_obj @ model.obj_from_nerf, W, H, rec.s, depth_guide=depth,
                           rgb=False)
        m = img["mask"] > 0.5
        xyz = img["xyz"] @ model.obj_from_nerf[:3, :3].T + model.obj_from_nerf[:3, 3]
        xyz = xyz @ gtobj_from_obj[:3, :3].T + gtobj_from_obj[:3, 3]
        both = inside & m
        n_in += int(inside.sum())
        n_miss += int((inside & ~m).sum())
        errs.append(np.linalg.norm(xyz[both] - gx[both], axis=-1))
    e = np.concatenate(errs) if errs else np.zeros(0)
    return {"nocs_inside_med_mm": float(np.median(e)) if len(e) else float("nan"),
            "nocs_inside_p90_mm": float(np.percentile(e, 90)) if len(e) else float("nan"),
            "nocs_inside_missing_pct": 100 * n_miss / max(n_in, 1), "nocs_inside_px": n_in}


def _T(g) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = g.R, g.t
    return T


def alignment(pseudo: dict, gt: dict) -> tuple[np.ndarray, float, float]:
    """gtobj_from_obj (4, 4) averaged over frames, and the largest per-frame rotation (deg) / translation
    (mm) deviation of pseudo-GT @ obj_from_gtobj from GT."""
    Ts = []
    ids = sorted(set(pseudo) & set(gt))
    for i in ids:
        Ts.append(np.linalg.inv(_T(gt[i][0])) @ _T(pseudo[i][0]))
    Ts = np.stack(Ts)
    A = np.eye(4)
    A[:3, :3] = project_to_rotation(Ts[:, :3, :3].mean(0))
    A[:3, 3] = Ts[:, :3, 3].mean(0)
    inv = np.linalg.inv(A)
    rot, tr = 0.0, 0.0
    for i in ids:
        e = _T(pseudo[i][0]) @ inv
        rot = max(rot, float(rotation_angle_deg(e[:3, :3], gt[i][0].R)))
        tr = max(tr, float(np.linalg.norm(e[:3, 3] - gt[i][0].t)))
    return A, rot, tr


def run_object(obj: str, work: Path, iters: int, seed: int = 0, trajectory: str = "hemisphere",
               cfg_over: dict | None = None, curve_every: int = 0, tag: str = "", log=print,
               elevation: tuple[float, float] | None = None, split: bool = False, frames: int = 125,
               size: tuple[int, int] = (320, 240), heldout: bool = True) -> dict:
    """Capture ``obj`` (cached under ``work``), fit it, and measure it (see the module docstring). ``heldout``
    False: no held-out / test-view renders and no mask-renderer timing (their figures are nan): the
    geometry measures alone, in a few minutes less."""
    from nerfpose.synth.generate import SynthConfig, make_capture

    name = Path(obj).stem if obj not in KNOWN else obj
    el = "" if elevation is None else f"_e{elevation[0]:g}-{elevation[1]:g}"
    cap = work / (f"{name}_{trajectory}{el}_{seed}" + ("" if (frames, size) == (125, (320, 240)) else
                                                        f"_f{frames}_{size[0]}x{size[1]}"))
    if not (cap / "gt" / "synth_info.json").is_file():
        units = MESH_UNITS.get(name, "mm") if obj not in KNOWN else "mm"
        make_capture(cap, SynthConfig(object=obj, mesh_units=units, frames=frames, test_frames=20,
                                      trajectory=trajectory, width=size[0], height=size[1], seed=seed,
                                      elevation_deg=elevation))
    scene_dir = cap / "gt" / "train" / "000001"
    ids = list(range(frames))
    train_ids = [i for i in ids if i % 5]
    held = load_scene(scene_dir, im_ids=[i for i in ids if i % 5 == 0])
    test = load_scene(cap / "gt" / "test" / "000001")
    gt_mesh = bop_io.load_ply(cap / "gt" / "models" / "obj_000001.ply")
    gt_info = bop_io.load_models_info(cap / "gt" / "models" / "models_info.json")[1]
    cfg = ReconstructConfig(iters=iters, **(cfg_over or {}))
    curve = []
    state = {"eval_s": 0.0, "t0": time.perf_counter()}

    def cb(s):
        if curve_every and s.it % curve_every == 0 and s.it < iters:
            te = time.perf_counter()
            rec = cb.rec
            bfn = rec.world_from_nerf()
            hm = heldout_metrics(rec, bfn, held, fit=False)
            iou, p = hm["iou"], hm["psnr_interp"]
            try:
                m = export.extract_model(rec.field, bfn, views=rec.mask_views(6),
                                         floor_z_mm=0.0 if rec.cfg.board_clip_mm is not None else None)
                A = _gt_from_board(cap) @ m.board_from_obj
                v = m.vertices @ A[:3, :3].T + A[:3, 3]
                ch = chamfer_mm(v, m.faces, gt_mesh.vertices, gt_mesh.faces, n=10000, to_surface=True) / gt_info.diameter * 100
            except RuntimeError:
                ch = float("nan")
            state["eval_s"] += time.perf_counter() - te
            wall = time.perf_counter() - state["t0"] - state["eval_s"]
            curve.append((s.it, wall, iou, p, ch))
            log(f"  {tag}{obj} it {s.it:5d} wall {wall:6.1f} s  IoU {iou:.4f}  PSNR {p:5.2f}  chamfer {ch:.2f} %")

    import nerfpose.reconstruct.train as tr
    orig_init = tr.Reconstructor.__init__

    def init(self, *a, **k):
        orig_init(self, *a, **k)
        cb.rec = self
    tr.Reconstructor.__init__ = init
    try:
        out = cap / f"rec{tag}"
        state["t0"] = time.perf_counter()
        res = reconstruct(scene_dir, out=out, cfg=cfg, im_ids=train_ids, overwrite=True, nocs=False, previews=0,
                          callback=cb)
    finally:
        tr.Reconstructor.__init__ = orig_init
    wall_fit = res.timings["fit_s"] - state["eval_s"]
    rec, m = res.rec, res.model
    bfn = rec.world_from_nerf()
    nan = float("nan")
    hm = heldout_metrics(rec, bfn, held) if heldout else dict.fromkeys(
        ("iou", "psnr_mean", "psnr_interp", "psnr_fit", "psnr_fit_inner"), nan)
    iou_h, psnr_h = hm["iou"], hm["psnr_fit"]
    iou_t = heldout_metrics(rec, bfn, test, use_rgb=False)["iou"] if heldout else nan
    pseudo = bop_io.load_scene_gt(Path(res.paths["scene_gt"]))
    gt = bop_io.load_scene_gt(scene_dir / "scene_gt.json")
    A, rot_err, t_err = alignment(pseudo, gt)
    v = m.vertices @ A[:3, :3].T + A[:3, 3]
    ch = chamfer_mm(v, m.faces, gt_mesh.vertices, gt_mesh.faces)
    ch_s = chamfer_mm(v, m.faces, gt_mesh.vertices, gt_mesh.faces, to_surface=True)
    ch_gt = chamfer_mm(gt_mesh.vertices, gt_mesh.faces, gt_mesh.vertices, gt_mesh.faces)
    log(f"  chamfer to the surface (no sample floor) {ch_s / gt_info.diameter * 100:.2f} % ({ch_s:.2f} mm); "
        f"GT against itself (the floor of the sampled chamfer) {ch_gt / gt_info.diameter * 100:.2f} %")
    # The pose solver's mask renderer at 160x120 against the volumetric render: the mesh alone, and
    # with the contour band volume-rendered from the field (MaskRenderer.from_reconstruction).
    from nerfpose.reconstruct.mask_renderer import MaskRenderer
    from nerfpose.reconstruct.scene import scale_K

    renderers = {"mesh": MaskRenderer(m.vertices, m.faces),
                 "mesh+band": MaskRenderer(m.vertices, m.faces, field=rec.field, obj_from_nerf=m.obj_from_nerf, s=rec.s)}
    mr_stats = {}
    vols = []
    for i in range(len(test.im_ids) if heldout else 0):
        K2 = scale_K(test.K[i], 0.5)
        cfn = test.cam_from_world[i] @ bfn
        vols.append((K2, cfn @ np.linalg.inv(m.obj_from_nerf), render_image(rec.field, K2, cfn, 160, 120, rec.s,
                                                                           rgb=False)["mask"] > 0.5))
    for kind, mr in (renderers if heldout else {}).items():
        mr_iou, mr_ms = [], []
        for K2, cfo, vol in vols:
            mr.render_mask(K2, cfo, (160, 120))
            t = time.perf_counter()
            mm = mr.render_mask(K2, cfo, (160, 120))
            mr_ms.append(1000 * (time.perf_counter() - t))
            mr_iou.append(mask_iou(mm, vol))
        mr_stats[kind] = {"ms_median": float(np.median(mr_ms)), "iou_min": float(min(mr_iou)),
                          "iou_mean": float(np.mean(mr_iou))}
        log(f"  mask renderer ({kind}) 160x120: median {np.median(mr_ms):.2f} ms, IoU vs volume min "
            f"{min(mr_iou):.4f} mean {np.mean(mr_iou):.4f}")
    row = {"object": name, "iou_heldout": iou_h, "psnr_heldout": psnr_h, "iou_test": iou_t,
           "psnr_mean": hm["psnr_mean"], "psnr_interp": hm["psnr_interp"], "psnr_fit_inner": hm["psnr_fit_inner"],
           "chamfer_pct": ch / gt_info.diameter * 100, "chamfer_mm": ch,
           "chamfer_surface_pct": ch_s / gt_info.diameter * 100, "chamfer_floor_pct": ch_gt / gt_info.diameter * 100,
           "diam_err_pct": (m.diameter - gt_info.diameter) / gt_info.diameter * 100,
           "pose_rot_deg": rot_err, "pose_t_pct": t_err / gt_info.diameter * 100,
           "fit_s": wall_fit, "total_s": res.timings["total_s"] - state["eval_s"], "curve": curve,
           "gtobj_from_obj": A, "board_from_obj": m.board_from_obj, "gt_board_from_obj": np.linalg.inv(_gt_from_board(cap)),
           "warnings": res.warnings, "frame_info": m.frame_info, "mask_renderer": mr_stats, "seed": seed}
    if split:
        t = time.perf_counter()
        row.update(evaluate_concave(cap, out, train_ids))
        log(f"  concave measures ({time.perf_counter() - t:.0f} s): " + fmt_concave(row))
    return row


#: Procedural objects of the synth generator; anything else is a mesh file.
KNOWN = ("blob", "box", "cylinder", "dark", "thin", "cup", "bowl")
#: Units of the mesh files used here (by file stem).
MESH_UNITS = {"fuze": "m"}


def _gt_from_board(cap: Path) -> np.ndarray:
    import json

    return np.linalg.inv(np.array(json.loads((cap / "gt" / "synth_info.json").read_text())["board_from_obj"]))


def lego_scene(src: Path, dst: Path, size: int = 200, mm_per_unit: float = 100.0) -> list[int]:
    """The lego subset as a weak-label scene at ``size`` px: OpenGL c2w -> OpenCV cam_from_board, where
    board = Blender world rotated 180 deg about x (so Blender's up +z is the board's -z); alpha > 0.5
    = mask; rgb composited on black. Returns the image ids."""
    import json

    meta = json.loads((src / "transforms_train.json").read_text())
    f = 0.5 * size / np.tan(0.5 * meta["camera_angle_x"])
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
    board_from_blender = np.diag([1.0, -1.0, -1.0, 1.0])
    gl_to_cv = np.diag([1.0, -1.0, -1.0, 1.0])
    cams, info = {}, {}
    for i, fr in enumerate(meta["frames"]):
        c2w = np.array(fr["transform_matrix"], dtype=np.float64)
        c2w[:3, 3] *= mm_per_unit
        cam_from_board = np.linalg.inv(board_from_blender @ c2w @ gl_to_cv)
        im = cv2.imread(str(src / (fr["file_path"].lstrip("./") + ".png")), cv2.IMREAD_UNCHANGED)
        im = cv2.resize(im, (size, size), interpolation=cv2.INTER_AREA)
        a = im[..., 3:4].astype(np.float64) / 255
        rgb = (im[..., [2, 1, 0]] * a).round().astype(np.uint8)
        m = a[..., 0] > 0.5
        bop_io.save_png(dst / "rgb" / f"{i:06d}.png", rgb)
        bop_io.save_png(dst / "alpha" / f"{i:06d}.png", im[..., 3])
        bop_io.save_mask(dst / "mask_visib" / f"{i:06d}_000000.png", m)
        cams[i] = bop_io.SceneCamera(K=K, R_cam_from_world=cam_from_board[:3, :3], t_cam_from_world=cam_from_board[:3, 3])
        box = bop_io.mask_bbox(m)
        info[i] = [bop_io.GtInfo(box, box, int(m.sum()), int(m.sum()), int(m.sum()), 1.0)]
    bop_io.save_scene_camera(dst / "scene_camera.json", cams)
    bop_io.save_scene_gt_info(dst / "scene_gt_info.json", info)
    return sorted(cams)


#: Steps of the lego fit: 16 views of a frame-filling object need more than the synthetic captures' 1000
#: (held-out PSNR on white, one loaded thread: 1000 steps 24.02 dB, 2000 steps 25.62 dB, 2800 steps 25.89 dB).
LEGO_ITERS = 2000


def run_lego(work: Path, iters: int = LEGO_ITERS, cfg_over: dict | None = None) -> dict | None:
    src = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "nerf_synthetic_lego_subset"
    if not src.is_dir():
        print(f"lego subset not present: {src}")
        return
    scene_dir = work / "lego" / "train" / "000001"
    ids = lego_scene(src, scene_dir)
    held_ids = ids[::5]
    train_ids = [i for i in ids if i not in held_ids]
    # Renders under constant lighting: no per-frame appearance (the colour grid is the pixel colour).
    # 16 views of a concave, frame-filling object: colour must shape the geometry (rgb_geometry_grad 1),
    # a finer last grid (1 voxel per 0.7 px), a total-variation prior for the unseen directions, and a
    # 16x density unit (sharp surfaces: 3000 steps 24.98 -> 25.85 dB).
    # The surface stage does not help lego (1000 steps, the last 300 as a surface, one loaded thread:
    # 22.87 dB against 24.02 dB without; its thin parts and 16 views): off.
    kw = dict(iters=iters, board_clip_mm=None, appearance="none", rgb_geometry_grad=1.0,
              grid=(48, 96, 192), w_tv=1e-3, w_tv_rgb=3e-4, density_scale=16.0, surface_at=None)
    cfg = ReconstructConfig(**{**kw, **(cfg_over or {})})
    res = reconstruct(scene_dir, out=work / "lego_rec", cfg=cfg, im_ids=train_ids, overwrite=True, nocs=False,
                      previews=0, max_size=None)
    rec = res.rec
    held = load_scene(scene_dir, im_ids=held_ids, max_size=None)
    bfn = rec.world_from_nerf()
    W, H = held.size
    full, masked, ious = [], [], []
    for i in range(len(held.im_ids)):
        img = render_image(rec.field, held.K[i], held.cam_from_world[i] @ bfn, W, H, rec.s)
        a = bop_io._read_image(scene_dir / "alpha" / f"{held.im_ids[i]:06d}.png")[..., None] / 255.0
        gt_white = held.rgb[i] / 255.0 + (1 - a)
        ours_white = img["rgb"] + (1 - img["mask"][..., None])
        full.append(psnr(np.clip(ours_white, 0, 1), np.clip(gt_white, 0, 1)))
        g = held.mask[i]
        masked.append(psnr(img["rgb"][g], held.rgb[i][g] / 255.0))
        m = img["mask"] > 0.5
        ious.append(mask_iou(m, g))
    print(f"lego 200x200, {len(train_ids)} train / {len(held_ids)} held-out views, {iters} its: "
          f"PSNR (white bg) {np.mean(full):.2f} dB, masked PSNR {np.mean(masked):.2f} dB, IoU {np.mean(ious):.4f}, "
          f"fit {res.timings['fit_s']:.0f} s, total {res.timings['total_s']:.0f} s", flush=True)
    return {"psnr_white": float(np.mean(full)), "psnr_masked": float(np.mean(masked)), "iou": float(np.mean(ious)),
            "fit_s": res.timings["fit_s"], "total_s": res.timings["total_s"]}


#: The concave objects of the synth generator (their cavities are inside every silhouette).
CONCAVE = ("cup", "bowl")
#: Seeds of the concave set that settings were chosen on; the others are held out.
CONCAVE_TUNING_SEEDS = (0, 1)  # seed 1 was looked at while choosing the carving settings
CONCAVE_HEADER = ("| object | seed | set | chamfer % | outline % | inside % | filled % (cavity / above) | "
                  "visual hull filled % | cavity ml | NOCS inside median / p90 mm | NOCS inside empty % | fit s |\n"
                  "|---|---|---|---|---|---|---|---|---|---|---|---|")
CONCAVE_NOTE = ("chamfer: to the other mesh's triangles, % of the GT diameter, after the one rigid alignment; outline / "
                "inside: the part the training masks decide (GT surface within 1 mm of their visual hull's boundary) "
                "and the part inside every silhouette (the rest, and reconstructed surface inside the visual hull more "
                "than 1 mm outside the GT solid). filled: reconstructed solid more than 1 mm outside the GT solid, % of "
                "the cavity's volume (convex hull minus the GT solid, less its 1 mm band), inside the convex hull / above "
                "it (within the GT's box grown by a sixth of its size); visual hull filled: the same for the masks' visual hull. NOCS inside: the exported NOCS maps' 3D "
                "error on the test views' pixels whose GT point is inside the silhouette.")


def fmt_concave(r: dict) -> str:
    s = "tuning" if r.get("seed") in CONCAVE_TUNING_SEEDS else "held-out"
    return (f"| {r['object']} | {r.get('seed', 0)} | {s} | {r['chamfer_all_pct']:.2f} | {r['chamfer_outline_pct']:.2f} | "
            f"{r['chamfer_inside_pct']:.2f} | {r['filled_pct']:.1f} ({r['filled_cavity_pct']:.1f} / "
            f"{r['filled_above_pct']:.1f}) | {r['hull_filled_pct']:.1f} | {r['cavity_ml']:.0f} | "
            f"{r['nocs_inside_med_mm']:.2f} / {r['nocs_inside_p90_mm']:.2f} | {r['nocs_inside_missing_pct']:.1f} | "
            f"{r['fit_s']:.0f} |")


def fmt_row(r: dict) -> str:
    return (f"{r['object']:>10s} | {r['iou_heldout']:.4f} | {r['psnr_heldout']:5.2f} {r['psnr_interp']:5.2f} "
            f"{r['psnr_mean']:5.2f} {r['psnr_fit_inner']:5.2f} | {r['iou_test']:.4f} | "
            f"{r['chamfer_surface_pct']:5.2f} % {r['chamfer_pct']:5.2f} % | {r['diam_err_pct']:+5.2f} % | "
            f"{r['pose_rot_deg']:.3f} deg / {r['pose_t_pct']:.3f} % | {r['fit_s']:6.1f} s | {r['total_s']:6.1f} s")


HEADER = ("    object | IoU held | PSNR fit interp mean inner | IoU test | chamfer surf pts (% diam) | diam err | "
          "pseudo-GT pose err | fit | total\n" + "-" * 132)
CHAMFER_NOTE = ("chamfer (% of the GT diameter, mean of the two one-sided mean distances after the alignment "
                "canonical -> GT frame): surf = from 30000 samples of each mesh to the other mesh's triangles "
                "(the definition); pts = to the other mesh's 30000 samples (biased up by about half the sample "
                "spacing: the GT against itself scores 0.3-0.45 % on these objects).")
PSNR_NOTE = ("PSNR (dB, held-out capture frames, object mask; object over the surroundings inpainted from outside "
             "the mask): fit = test-time fit of the view's 7 appearance "
             "numbers (field frozen, NeRF-W style) on half of the mask's pixels (checkerboard), scored on the "
             "other half; interp = appearance interpolated between the neighbouring training frames, no fit; "
             "mean = the training views' mean appearance; inner = fit, on the mask eroded by 1 px.")


def _value(v: str):
    """A --set value: a number, a tuple of numbers (``40,80,128``), ``none`` (None), ``true`` / ``false`` or a string."""
    if v.lower() in ("none", "null"):
        return None
    if v.lower() in ("true", "false"):  # booleans (photo_carve=false: the string "false" would be truthy)
        return v.lower() == "true"
    try:
        return tuple(float(x) if "." in x else int(x) for x in v.split(",")) if "," in v else \
            (float(v) if "." in v or "e" in v else int(v))
    except ValueError:
        return v


def evaluate_only(items: list, record_name: str | None) -> int:
    """The concave measures of reconstructions already made (``--evaluate``), one table row each."""
    import json

    torch.set_num_threads(1)
    lines = []
    for cap, out, label in items:
        cap, out = Path(cap), Path(out)
        info = json.loads((cap / "gt" / "synth_info.json").read_text())
        r = evaluate_concave(cap, out, [i for i in range(125) if i % 5])
        rend = info.get("config", info).get("renderer", "basic")
        rep = next((out / "nerf").glob("obj_*_report.json"), None)
        fit_s = json.loads(rep.read_text())["timings"]["fit_s"] if rep is not None else float("nan")
        r.update(object=info["object"] + ("" if rend == "basic" else f" ({rend})"), seed=info["seed"],
                 fit_s=fit_s)
        row = fmt_concave(r) + f" {label} |"
        for name in ("tuning", "held-out"):  # a label "tuning: ..." names the set (a seed chosen on)
            if label.startswith(name + ":"):
                row = row.replace("| tuning |", f"| {name} |", 1).replace("| held-out |", f"| {name} |", 1)
        print(row, flush=True)
        lines.append(row)
    header = CONCAVE_HEADER.replace("| fit s |", "| fit s | settings |") + "---|"
    print(header + "\n" + "\n".join(lines))
    if record_name:
        from results import record

        note = ("Reconstructions made beforehand (`reconstruct()` on each capture's training frames, every 5th of 125 "
                "held out, 1000 steps unless the settings say otherwise, one thread); fit s: the fit's wall "
                "time from its report (carving included; under the load the settings column states).")
        record(record_name, note + "\n\n" + CONCAVE_NOTE + "\n\n" + header + "\n" + "\n".join(lines) + "\n")
    return 0


#: the figures ``--guard`` checks per object row, with their tolerance (absolute) and better direction
GUARDED = {"iou_heldout": guard.Limit(0.01, "higher"), "iou_test": guard.Limit(0.01, "higher"),
           "psnr_interp": guard.Limit(0.5, "higher"), "chamfer_surface_pct": guard.Limit(0.3, "lower")}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", nargs="*", default=["blob", "box", "cylinder", "dark", "thin", "fuze"],
                    help="procedural names, mesh files, or 'fuze' (../shared/data/pyrender_fuze_bottle); "
                         "none: only the checks")
    ap.add_argument("--ablation-object", default=None, help="object of the centre ablation (default: the first)")
    ap.add_argument("--iters", type=int, default=1000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--curve-every", type=int, default=500)
    ap.add_argument("--work", default=None)
    ap.add_argument("--no-ablation", action="store_true")
    ap.add_argument("--no-frame-check", action="store_true")
    ap.add_argument("--lego", action="store_true", help="also the lego subset (../shared/data)")
    ap.add_argument("--lego-iters", type=int, default=LEGO_ITERS,
                    help=f"steps of the lego fit (default {LEGO_ITERS}; --iters is the synthetic captures')")
    ap.add_argument("--lego-set", nargs="*", default=[], help="ReconstructConfig overrides of the lego fit")
    ap.add_argument("--set", nargs="*", default=[], help="ReconstructConfig overrides NAME=VALUE (floats)")
    ap.add_argument("--elevation", default=None, help="LOW,HIGH camera elevations (deg) of the captures "
                    "(default: the hemisphere path's 15-75)")
    ap.add_argument("--seeds", nargs="*", type=int, default=[0], help="capture seeds of each object")
    ap.add_argument("--split", action="store_true", help="the concave measures for every object (always for "
                    f"{', '.join(CONCAVE)})")
    ap.add_argument("--concave", action="store_true", help=f"the concave set: {', '.join(CONCAVE)} at 45-65 deg, "
                    "seeds 0 1 (tuning) 3 4 (held out), no ablation or frame check (unless objects/seeds are given)")
    ap.add_argument("--evaluate", nargs=3, action="append", default=[], metavar=("CAPTURE", "OUT", "LABEL"),
                    help="only the concave measures of a reconstruction already made: OUT written by `nerfpose "
                         "reconstruct` from CAPTURE's training scene (every 5th of its 125 frames held out, as "
                         "here), labelled LABEL (e.g. its settings); repeatable; no fit is run")
    ap.add_argument("--geometry-only", action="store_true", help="no held-out / test-view renders and no "
                    "mask-renderer timing: chamfer, diameter, pose and (concave) split measures only")
    ap.add_argument("--record", default=None, help="write the final tables into benchmarks/RESULTS.md under "
                    "this section name")
    ap.add_argument("--frames", type=int, default=125, help="capture frames (every 5th held out; default 125)")
    ap.add_argument("--size", default="320x240", help="capture image size WxH (default 320x240)")
    guard.add_arguments(ap)
    args = ap.parse_args(argv)
    size = tuple(int(x) for x in args.size.split("x"))
    if args.concave:
        if "--objects" not in (argv or sys.argv):
            args.objects = list(CONCAVE)
        if "--seeds" not in (argv or sys.argv):
            args.seeds = [0, 1, 3, 4]
        args.elevation = args.elevation or "45,65"
        args.no_ablation = args.no_frame_check = True
    elevation = None if args.elevation is None else tuple(float(x) for x in args.elevation.split(","))
    if args.evaluate:
        return evaluate_only(args.evaluate, args.record)
    torch.set_num_threads(args.threads)
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="nerfpose_rq_"))
    print(f"work dir {work}; torch threads {args.threads}; load average {os.getloadavg()}")
    rows = []
    over = {k: _value(v) for k, v in (a.split("=", 1) for a in args.set)}
    fuze = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pyrender_fuze_bottle" / "fuze.obj"
    objects = [str(fuze) if o == "fuze" else o for o in args.objects]
    missing = [o for o in objects if o not in KNOWN and not Path(o).is_file()]
    for o in missing:
        print(f"skipped {o}: not present")
    objects = [o for o in objects if o not in missing]
    for obj, seed in [(o, sd) for o in objects for sd in args.seeds]:
        r = run_object(obj, work, args.iters, seed=seed, curve_every=0 if args.geometry_only else args.curve_every,
                       cfg_over=over, elevation=elevation, split=args.split or Path(obj).stem in CONCAVE,
                       frames=args.frames, size=size, heldout=not args.geometry_only)
        rows.append(r)
        print(HEADER)
        print(fmt_row(r), flush=True)
        fi = r["frame_info"]
        level = (f"alpha {fi['surface_level_alpha']:.3f}" if "surface_level_alpha" in fi
                 else f"sdf {fi.get('surface_level_sdf_mm', float('nan')):.1f} mm (surface stage)")
        print(f"  surface level {level}; frame sign from {fi['sign_from']} ({fi['sign_margin']:.3f})", flush=True)
    abl = args.ablation_object or (objects[0] if objects else "blob")
    if not args.no_ablation:
        r = run_object(abl, work, args.iters, cfg_over={**over, "centre_offset_mm": (20.0, 0.0, 0.0)},
                       tag="_centre20")
        r["object"] = r["object"] + "+20mm"
        rows.append(r)
    if not args.no_frame_check:
        a = run_object("blob", work, args.iters, seed=3, trajectory="hemisphere", tag="_fa", cfg_over=over)
        b = run_object("blob", work, args.iters, seed=4, trajectory="handheld", tag="_fb", cfg_over=over)
        # Different seeds: another object pose on the board, light, noise; the canonical frames mapped
        # into the GT model frame must agree.
        fa = np.linalg.inv(a["gt_board_from_obj"]) @ a["board_from_obj"]
        fb = np.linalg.inv(b["gt_board_from_obj"]) @ b["board_from_obj"]
        ang = float(rotation_angle_deg(fa[:3, :3], fb[:3, :3]))
        dt = float(np.linalg.norm(fa[:3, 3] - fb[:3, 3]))
        print(f"frame rule, blob hemisphere (seed 3) vs handheld (seed 4): {ang:.3f} deg, {dt:.3f} mm  "
              f"(target <= 0.5 deg, 0.5 mm); sign from {a['frame_info']['sign_from']} "
              f"({a['frame_info']['sign_margin']:.3f}) / {b['frame_info']['sign_from']} ({b['frame_info']['sign_margin']:.3f})")
        a["object"], b["object"] = "blob-hemi", "blob-hand"
        rows += [a, b]
    if args.lego:
        run_lego(work, args.lego_iters, {k: _value(v) for k, v in (a.split("=", 1) for a in args.lego_set)})
    print(f"\nfinal table ({args.threads} CPU threads; the machine is shared, load average {os.getloadavg()}, "
          "timings vary)")
    print(PSNR_NOTE)
    print(CHAMFER_NOTE)
    print(HEADER)
    for r in rows:
        print(fmt_row(r))
    print("\nmask renderer at 160x120 on the test views, against the volumetric render (opacity > 0.5): "
          "median ms per mask, IoU min / mean")
    for r in rows:
        st = r.get("mask_renderer", {})
        print(f"{r['object']:>10s} | " + " | ".join(
            f"{k}: {v['ms_median']:.2f} ms {v['iou_min']:.4f} / {v['iou_mean']:.4f}" for k, v in st.items()))
    split_rows = [r for r in rows if "filled_pct" in r]
    if split_rows:
        print("\nconcave measures\n" + CONCAVE_NOTE + "\n" + CONCAVE_HEADER)
        for r in split_rows:
            print(fmt_concave(r))
    if args.record:
        from results import record

        body = (f"{args.threads} CPU threads, shared machine (load average {os.getloadavg()[0]:.1f}); "
                f"{args.iters} steps; elevations {args.elevation or '15,75'} deg; settings overrides: {over or 'none'}.\n\n"
                + "```\n" + HEADER + "\n" + "\n".join(fmt_row(r) + f"  (seed {r.get('seed', 0)})" for r in rows) + "\n```\n")
        if split_rows:
            body += "\n" + CONCAVE_NOTE + "\n\n" + CONCAVE_HEADER + "\n" + "\n".join(fmt_concave(r) for r in split_rows) + "\n"
        record(args.record, body)
    figures = {f"{r['object']}/{k}": r[k] for r in rows for k in GUARDED}
    return guard.finish(args, "reconstruct_quality", figures,
                        {f"{r['object']}/{k}": lim for r in rows for k, lim in GUARDED.items()})


if __name__ == "__main__":
    sys.exit(main())
