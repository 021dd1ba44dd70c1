"""The reconstruct stage end to end: load the scene, fit, export into a BOP dataset root.

Outputs (``OUT`` a dataset root, default the scene's own: ``SCENE/../..``; ``S`` = the scene's
split/scene path under it, e.g. ``train/000001``):

* ``OUT/models/obj_XXXXXX.ply`` (mm, vertex colours), ``OUT/models/models_info.json``;
* ``OUT/S/scene_gt.json`` (pseudo-GT ``cam_R_m2c``/``cam_t_m2c`` of every frame),
  ``OUT/S/scene_gt_info.json`` (boxes of the model rendered at those poses; when this is the input
  scene, labeling's file is kept as ``scene_gt_info_labels.json`` and still read from there),
  ``OUT/S/nocs/IIIIII_GGGGGG.png``;
* ``OUT/nerf/obj_XXXXXX.pt`` (field, P0, frames), ``obj_XXXXXX_frames.json`` (every transform the
  stage invents), ``obj_XXXXXX_report.json``, ``obj_XXXXXX_ckpt.pt`` (while training),
  ``preview/obj_XXXXXX_IIIIII.png``.

Files that exist and were not written by this stage (ground truth of a synthetic capture, say) are
never overwritten: that is an input error unless ``overwrite=True``.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from nerfpose.atomic import write_json
from nerfpose.datasets import bop_io
from nerfpose.errors import InputError
from nerfpose.reconstruct import export
from nerfpose.reconstruct.render import render_image
from nerfpose.reconstruct.scene import LABELS_INFO_NAME, load_scene, mask_path
from nerfpose.reconstruct.train import ReconstructConfig, Reconstructor

log = logging.getLogger(__name__)

OWNER_FILE = "reconstruct_outputs.json"


@dataclass
class ReconstructResult:
    """What a run produced."""

    model: export.Model
    rec: Reconstructor
    paths: dict[str, str]
    timings: dict[str, float]
    warnings: list[str] = field(default_factory=list)


def _owned(out: Path) -> set[str]:
    p = out / OWNER_FILE
    if not p.is_file():
        return set()
    try:
        return set(json.loads(p.read_text())["files"])
    except (ValueError, KeyError, TypeError):
        return set()


def _claim(out: Path, files: list[Path]) -> None:
    owned = _owned(out) | {str(f.relative_to(out)) for f in files}
    write_json(out / OWNER_FILE, {"written_by": "nerfpose reconstruct", "files": sorted(owned)})


def check_targets(out: Path, targets: list[Path], overwrite: bool) -> None:
    """Refuse to overwrite files this stage did not write."""
    owned = _owned(out)
    foreign = [t for t in targets if t.exists() and str(t.relative_to(out)) not in owned]
    if foreign and not overwrite:
        raise InputError("would overwrite files not written by `nerfpose reconstruct` (ground truth?): "
                         + ", ".join(str(f) for f in foreign), file=foreign[0],
                         hint="choose another --out dataset root, or pass --overwrite")


def fit_scene(scene_dir: str | Path, cfg: ReconstructConfig, gt_id: int = 0, device: str = "cpu",
              max_size: int | None = 320, ckpt_path: Path | None = None, resume: bool = False,
              ckpt_every: int = 500, callback=None, im_ids: list[int] | None = None) -> Reconstructor:
    """Load the scene and fit the field (resuming from ``ckpt_path`` when asked and present)."""
    scene = load_scene(scene_dir, gt_id=gt_id, max_size=max_size, im_ids=im_ids)
    rec = Reconstructor(scene, cfg, device=device)
    if resume and ckpt_path is not None and Path(ckpt_path).is_file():
        rec.load_checkpoint(ckpt_path)
        log.info("resumed from %s at iteration %d", ckpt_path, rec.it)
    rec.fit(callback=callback, ckpt_path=ckpt_path, ckpt_every=ckpt_every)
    return rec


def _box_from_mask(m: np.ndarray) -> tuple[int, int, int, int]:
    return bop_io.mask_bbox(m)


def _stereo_report(rec) -> dict | None:
    """What the stereo carving did (voxels before / after, depth pixels found / confirmed in all and per
    carving view), or None when it was off: a capture without texture keeps few depths and its visual hull."""
    st = getattr(rec, "stereo_stats", None)
    if st is None:
        return None
    return {"voxels_before": st.before, "voxels_after": st.after, "depth_px": st.depth_px,
            "kept_px": st.kept_px, "views": st.views, "kept_per_view": list(st.kept_per_view)}


def reconstruct(scene_dir: str | Path, out: str | Path | None = None, obj_id: int = 1, gt_id: int = 0,
                cfg: ReconstructConfig | None = None, device: str = "cpu", max_size: int | None = 320,
                resume: bool = False, ckpt_every: int = 500, overwrite: bool = False, nocs: bool = True,
                previews: int = 4, callback=None, im_ids: list[int] | None = None) -> ReconstructResult:
    """Fit OBJ-NeRF on a weak-label scene and write every export (see the module docstring).

    ``im_ids`` restricts the training views (pseudo-GT and NOCS are still written for every frame
    with a pose)."""
    from nerfpose.render import MeshRenderer

    cfg = cfg or ReconstructConfig()
    scene_dir = Path(scene_dir)
    out = Path(out) if out is not None else scene_dir.parent.parent
    scene_out = out / scene_dir.parent.name / scene_dir.name
    same_scene = scene_out.resolve() == scene_dir.resolve()
    nerf_dir, models_dir = out / "nerf", out / "models"
    name = f"obj_{obj_id:06d}"
    paths = {"model": models_dir / f"{name}.ply", "models_info": models_dir / "models_info.json",
             "scene_gt": scene_out / "scene_gt.json", "scene_gt_info": scene_out / "scene_gt_info.json",
             "weights": nerf_dir / f"{name}.pt", "frames": nerf_dir / f"{name}_frames.json",
             "report": nerf_dir / f"{name}_report.json", "nocs": scene_out / "nocs"}
    targets = [paths["model"], paths["scene_gt"], paths["weights"], paths["frames"]]
    if not same_scene:
        targets.append(paths["scene_gt_info"])
    check_targets(out, targets, overwrite)
    ckpt = nerf_dir / f"{name}_ckpt.pt"
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    timings = {}
    t0 = time.perf_counter()
    rec = fit_scene(scene_dir, cfg, gt_id, device, max_size, ckpt, resume, ckpt_every, callback, im_ids)
    timings["fit_s"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    board_from_nerf = rec.world_from_nerf()
    # The object rests on the board (unless board_clip_mm is None): its underside is the board plane.
    floor = 0.0 if rec.cfg.board_clip_mm is not None else None
    model = export.extract_model(rec.field, board_from_nerf, shading=rec.shading(), views=rec.mask_views(),
                                 floor_z_mm=floor, fill_unseen=rec.cfg.hull_od is not None)
    mesh = model.trimesh()
    bop_io.save_ply(paths["model"], mesh)
    infos = {}
    if paths["models_info"].is_file() and str(paths["models_info"].relative_to(out)) in _owned(out):
        infos = bop_io.load_models_info(paths["models_info"])
    infos[obj_id] = bop_io.ModelInfo(diameter=model.diameter, min_xyz=model.min_xyz, size_xyz=model.size_xyz)
    check_targets(out, [paths["models_info"]], overwrite)
    bop_io.save_models_info(paths["models_info"], infos)
    timings["mesh_s"] = time.perf_counter() - t1

    # Pseudo-GT of every frame with a pose, model renders for the boxes, NOCS maps.
    t2 = time.perf_counter()
    cams = bop_io.load_scene_camera(scene_dir / "scene_camera.json")
    world_from_obj = board_from_nerf @ np.linalg.inv(model.obj_from_nerf)
    renderer = MeshRenderer(model.vertices, model.faces)
    W, H = rec.scene.orig_size
    gts: dict[int, list[bop_io.GtInstance]] = {}
    infos_out: dict[int, list[bop_io.GtInfo]] = {}
    old_gt = bop_io.load_scene_gt(paths["scene_gt"]) if paths["scene_gt"].is_file() and \
        str(paths["scene_gt"].relative_to(out)) in _owned(out) else {}
    info_src = scene_dir / LABELS_INFO_NAME if (scene_dir / LABELS_INFO_NAME).is_file() else scene_dir / "scene_gt_info.json"
    if same_scene and paths["scene_gt_info"].is_file() and not (scene_dir / LABELS_INFO_NAME).is_file():
        shutil.copy2(paths["scene_gt_info"], scene_dir / LABELS_INFO_NAME)
        info_src = scene_dir / LABELS_INFO_NAME
    old_info = bop_io.load_scene_gt_info(info_src) if info_src.is_file() else {}
    nocs_files = []
    preview_ids = set(rec.scene.im_ids[np.linspace(0, len(rec.scene.im_ids) - 1, previews).astype(int)].tolist()) \
        if previews else set()
    for im_id, cam in cams.items():
        if cam.cam_from_world is None:
            continue
        cam_from_obj = cam.cam_from_world @ world_from_obj
        inst = bop_io.GtInstance(obj_id, cam_from_obj[:3, :3], cam_from_obj[:3, 3])
        lst = list(old_gt.get(im_id, []))
        if gt_id < len(lst):
            lst[gt_id] = inst
        elif gt_id == len(lst):
            lst.append(inst)
        else:
            lst = lst + [inst]
        gts[im_id] = lst
        r = renderer.render(cam.K, cam_from_obj, W, H, roi="auto")
        full = r.full("mask", False)
        depth = r.full("depth")
        mp = mask_path(scene_dir, im_id, gt_id)
        visib = full & bop_io.load_mask(mp) if mp is not None else full
        n_all, n_vis = int(full.sum()), int(visib.sum())
        info = bop_io.GtInfo(_box_from_mask(full), _box_from_mask(visib), n_all, n_all, n_vis,
                             n_vis / n_all if n_all else 0.0)
        ilst = list(old_info.get(im_id, [])) if same_scene else []
        if gt_id < len(ilst):
            ilst[gt_id] = info
        else:
            ilst = ilst + [info]
        infos_out[im_id] = ilst
        if nocs or im_id in preview_ids:
            cam_from_nerf = cam_from_obj @ model.obj_from_nerf
            img = render_image(rec.field, cam.K, cam_from_nerf, W, H, rec.s,
                               depth_guide=None if im_id in preview_ids else depth, shading=rec.shading(),
                               rgb=im_id in preview_ids)
            m = (img["mask"] > 0.5) & visib
            xyz = img["xyz"] @ model.obj_from_nerf[:3, :3].T + model.obj_from_nerf[:3, 3]
            code = export.encode_nocs(xyz, m, model.min_xyz, model.size_xyz)
            if nocs:
                f = paths["nocs"] / f"{im_id:06d}_{gt_id:06d}.png"
                bop_io.save_png(f, code)
                nocs_files.append(f)
            if im_id in preview_ids:
                rgb_in = bop_io.load_rgb(scene_dir / "rgb" / f"{im_id:06d}.png") if (scene_dir / "rgb" / f"{im_id:06d}.png").is_file() \
                    else np.zeros((H, W, 3), np.uint8)
                ren = np.clip(img["rgb"] + (1 - img["mask"][..., None]) * 0.0, 0, 1)
                tile = np.concatenate([rgb_in, (ren * 255).astype(np.uint8), (code // 257).astype(np.uint8)], 1)
                bop_io.save_png(nerf_dir / "preview" / f"{name}_{im_id:06d}.png", tile)
    bop_io.save_scene_gt(paths["scene_gt"], gts)
    bop_io.save_scene_gt_info(paths["scene_gt_info"], infos_out)
    timings["poses_nocs_s"] = time.perf_counter() - t2

    # Weights and the transforms this stage invented.
    P0 = rec.pose.numpy()
    frames = {
        "obj_id": obj_id, "units": "mm",
        "reference_im_id": int(rec.scene.im_ids[0]),
        "board_from_obj": model.board_from_obj.tolist(),
        "board_from_nerf": board_from_nerf.tolist(),
        "obj_from_nerf": model.obj_from_nerf.tolist(), "obj_from_nerf_scale": 1.0,
        "cam0_from_nerf_P0": P0.tolist(),
        "nerf_sampling_radius_s_mm": rec.s,
        "nerf_box_mm": {"lo": rec.field.lo.tolist(), "hi": rec.field.hi.tolist()},
        "canonical_frame": model.frame_info,
        "nocs": export.nocs_mapping(model),
        "conventions": "b_from_a maps points of frame a to frame b; board = world of scene_camera.json; "
                       "cam_from_obj_i = cam_i_from_world @ board_from_obj",
    }
    write_json(paths["frames"], frames)
    f = rec.field
    from nerfpose.atomic import atomic_open

    with atomic_open(paths["weights"], "wb") as fh:
        torch.save(checkpoint_weights(rec, model, board_from_nerf, P0), fh)
    timings["total_s"] = time.perf_counter() - t0
    report = {"obj_id": obj_id, "scene": str(scene_dir), "frames": len(rec.scene.im_ids),
              "iterations": rec.it, "grid": list(f.shape), "voxel_mm": f.voxel_mm, "diameter_mm": model.diameter,
              "vertices": len(model.vertices), "faces": len(model.faces), "timings": timings,
              "warnings": rec.warnings, "outside_frames": [i for i, _ in rec.outside_frames],
              "config": rec.cfg.to_dict(), "stereo": _stereo_report(rec),
              "appearance_mean": rec.shading().to_dict() if rec.appearance is not None else None}
    write_json(paths["report"], report)
    _claim(out, [paths["model"], paths["models_info"], paths["scene_gt"], paths["scene_gt_info"],
                 paths["weights"], paths["frames"], paths["report"]])
    if ckpt.is_file():
        ckpt.unlink()
    return ReconstructResult(model, rec, {k: str(v) for k, v in paths.items()}, timings, list(rec.warnings))


def checkpoint_weights(rec: Reconstructor, model: export.Model, board_from_nerf: np.ndarray, P0: np.ndarray) -> dict:
    """The fitted field as the ``nerf/obj_N.pt`` checkpoint holds it (``torch.load(weights_only=True)``
    reads it): grids, box, sampling radius, frames (``board_from_nerf``, the model's ``obj_from_nerf``,
    ``P0`` cam0_from_nerf, 4x4 mm), the config, the training image ids and the appearance state."""
    f = rec.field
    w = {"values": f.values.detach().cpu(), "shape": list(f.shape), "lo": f.lo.cpu(), "hi": f.hi.cpu(),
         "sigma_ref_mm": f.sigma_ref_mm, "s": rec.s, "board_from_nerf": torch.as_tensor(board_from_nerf),
         "obj_from_nerf": torch.as_tensor(model.obj_from_nerf), "P0": torch.as_tensor(P0),
         "reference_im_id": int(rec.scene.im_ids[0]), "cfg": rec.cfg.to_dict(),
         "train_im_ids": torch.as_tensor(rec.scene.im_ids), "colour_upsample": f.colour_upsample}
    if f.is_sdf:
        w["sdf_beta_mm"] = f.sdf_beta_mm
    if f.colour is not None:
        w["colour"] = f.colour.detach().cpu()
    if rec.appearance is not None:
        w["appearance"] = {k: v.detach().cpu() for k, v in rec.appearance.state_dict().items()}
    return w
