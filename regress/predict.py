"""Inference: detections -> crops -> mask + NOCS -> NeRF-PnP+RANSAC -> BOP19 result CSV.

The ``time`` column is the whole per-image time: the detector's time for the image plus the
regression of all its crops (one batched forward pass) plus every solver call, including the mask
renders; image decoding is not counted. Every estimate of an image carries the same time (what the
BOP toolkit requires). An image without a detection of a target object gives no row.

Poses are in the frame of the checkpoint's NOCS maps (the reconstruction's canonical frame); grade
against a CAD frame through ``nerfpose eval --align``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from nerfpose.datasets import bop_io
from nerfpose.errors import InputError
from nerfpose.reconstruct.mask_renderer import MaskRenderer
from nerfpose.regress.data import CropSpec, center_crop, prepare_context, scene_dirs
from nerfpose.regress.detections import Detection, from_bop_json, from_masks, from_scene_gt_info
from nerfpose.regress.functional import crop_affine, crop_K, parse_nocs_mapping
from nerfpose.regress.model import normalise
from nerfpose.regress.refine import ContourRenderer, RefineConfig, refine_pose
from nerfpose.regress.solver import (
    CallableMaskRenderer,
    MeshMaskRenderer,
    PoseResult,
    SolverConfig,
    solve_pose,
)
from nerfpose.regress.train import load_checkpoint, model_from_checkpoint

log = logging.getLogger(__name__)


def make_mask_renderer(kind: str, vertices: np.ndarray, faces: np.ndarray, n_threads: int = 1):
    """The solver's silhouette renderer of the model (mm, NOCS frame).

    ``batched``: :class:`MeshMaskRenderer`, all hypotheses in one ray cast (default, fastest);
    ``reconstruct``: ``nerfpose.reconstruct.mask_renderer.MaskRenderer.render_mask``, one pose at a time.
    """
    if kind == "batched":
        return MeshMaskRenderer(vertices, faces, n_threads=n_threads)
    if kind == "reconstruct":
        return CallableMaskRenderer(MaskRenderer(vertices, faces, n_threads=n_threads).render_mask)
    raise InputError(f"unknown mask renderer {kind!r} (known: batched, reconstruct)", field="--mask-renderer")


class Regressor:
    """A trained regressor + its solver inputs (NOCS mapping, mask renderer), from a checkpoint dict.

    ``refine_model``: mesh file (PLY, mm, the checkpoint's NOCS frame) the refiner renders; default the
    checkpoint's own (decimated) model. ``refine=True`` needs one of the two (InputError otherwise)."""

    def __init__(self, ck: dict, device: torch.device | str = "cpu", mask_renderer: str = "batched",
                 render_threads: int = 1, refine: bool = False, refine_model: str | None = None):
        self.obj_id = int(ck["obj_id"])
        self.spec = CropSpec(int(ck["crop_size"]), float(ck["pad"]), float(ck["ctx_factor"]))
        self.mapping = parse_nocs_mapping(ck["nocs_mapping"])
        self.device = torch.device(device)
        self.net = model_from_checkpoint(ck).to(self.device)
        self.vertices = ck["model_vertices"].numpy().astype(np.float64)
        self.faces = ck["model_faces"].numpy()
        self.diameter = float(ck.get("diameter", 0.0))
        self.dataset = ck.get("dataset", {})
        # (a checkpoint without a mesh can still run plain PnP without refinement)
        self.mask_renderer = make_mask_renderer(mask_renderer, self.vertices, self.faces, render_threads) \
            if len(self.faces) else None
        self.chooser, self.sym_inverse = None, []
        syms = [np.asarray(d["T"], np.float64) for d in ck.get("near_symmetries") or []]
        if syms and "model_colors" in ck and len(self.faces):
            from nerfpose.regress.symmetry import NearSymmetry, SymmetryChooser, nocs_symmetry_affines

            self.chooser = SymmetryChooser(self.vertices, self.faces, ck["model_colors"].numpy(), syms, render_threads)
            inv = [NearSymmetry(T=np.linalg.inv(T), residual=0.0, axis=-1) for T in syms]
            self.sym_inverse = nocs_symmetry_affines(inv, self.mapping.offset_mm, self.mapping.scale_mm)
        self.refine_renderer = None
        if refine:
            if refine_model is not None:
                p = Path(refine_model)
                if not p.is_file():
                    raise InputError("model file for --refine not found", file=p, field="--refine-model")
                try:
                    m = bop_io.load_ply(p)
                    v, f = np.asarray(m.vertices, np.float64), np.asarray(m.faces)
                except Exception as e:  # noqa: BLE001 - trimesh raises many types on bad files
                    raise InputError(f"cannot read the model: {e}", file=p, field="--refine-model") from None
            else:
                v, f = self.vertices, self.faces
            if len(v) == 0 or len(f) == 0:
                raise InputError("--refine needs the object model: the checkpoint holds none",
                                 field="--refine-model", hint="pass --refine-model PLY or --no-refine")
            self.refine_renderer = ContourRenderer(v, f, n_threads=render_threads)

    @torch.no_grad()
    def regress(self, rgb: np.ndarray, boxes: list) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Crops of ``rgb`` (H, W, 3) uint8 at ``boxes`` [(x, y, w, h)] -> per box
        (mask probability (n, n), NOCS (n, n, 3), ``crop_from_image`` (2, 3) of the n x n output grid)."""
        if not boxes:
            return []
        ctxs, affs = [], []
        for b in boxes:
            ctx, (cx, cy, side) = prepare_context(rgb, b, self.spec)
            ctxs.append(ctx)
            affs.append(crop_affine(cx, cy, side, self.spec.out_size))
        x = center_crop(torch.from_numpy(np.stack(ctxs)).permute(0, 3, 1, 2), self.spec)
        x = normalise(x).to(self.device)
        mask_logit, nocs = self.net(x)
        mp = torch.sigmoid(mask_logit)[:, 0].float().cpu().numpy()
        nc = nocs.permute(0, 2, 3, 1).float().cpu().numpy()
        return [(mp[i], nc[i], affs[i]) for i in range(len(boxes))]

    def solve(self, mask_prob, nocs, crop_from_image, K, cfg: SolverConfig,
              refine: RefineConfig | None = None, rgb: np.ndarray | None = None) -> PoseResult | None:
        """NeRF-PnP (or PnP) on one crop's outputs; then, for a checkpoint trained with near symmetries
        and given the image ``rgb`` (H, W, 3), the pose or one of its look-alikes by the model's colours
        (:class:`~nerfpose.regress.symmetry.SymmetryChooser`; the NOCS map turned to match, the scores in
        ``info["near_symmetry"]``); then (``refine`` given and a refine renderer loaded)
        :func:`~nerfpose.regress.refine.refine_pose`; its figures go into ``info["refine"]``."""
        Kc = crop_K(K, crop_from_image)
        res = solve_pose(mask_prob, nocs, Kc, self.mapping, cfg, self.mask_renderer)
        if res is not None and self.chooser is not None and rgb is not None:
            nocs = self._choose_look_alike(res, mask_prob, nocs, crop_from_image, K, cfg.mask_threshold, rgb)
        if res is None or refine is None or self.refine_renderer is None:
            return res
        rr = refine_pose(res.R, res.t, mask_prob, nocs, Kc, self.mapping, self.refine_renderer, refine)
        res.R, res.t = rr.R, rr.t
        res.info["refine"] = {"energy0": rr.energy0, "energy": rr.energy, "iterations": rr.iterations, **rr.info}
        return res


    def _choose_look_alike(self, res: PoseResult, mask_prob, nocs, crop_from_image, K, threshold: float,
                           rgb: np.ndarray) -> np.ndarray:
        """Replace ``res``'s pose by its best-coloured look-alike (in place); the NOCS map to go on with."""
        from nerfpose.regress.data import warp

        n, S = nocs.shape[0], self.spec.crop_size
        k = float(crop_from_image[0, 0])  # n / side
        side = n / k
        x0 = 0.5 - (float(crop_from_image[0, 2]) + 0.5) / k
        y0 = 0.5 - (float(crop_from_image[1, 2]) + 0.5) / k
        A = crop_affine(x0 + (side - 1) / 2.0, y0 + (side - 1) / 2.0, side, S)  # the same square at S x S px
        crop = warp(rgb, A, S).astype(np.float64)
        mask = cv2.resize((np.asarray(mask_prob) >= threshold).astype(np.uint8), (S, S),
                          interpolation=cv2.INTER_NEAREST) > 0
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = res.R, res.t
        j, Tj, scores = self.chooser.choose(T, crop, crop_K(K, A), mask)
        res.info["near_symmetry"] = {"chosen": j, "scores": [round(s, 4) for s in scores]}
        if j == 0:
            return nocs
        res.R, res.t = Tj[:3, :3].copy(), Tj[:3, 3].copy()
        M, b = self.sym_inverse[j - 1]
        return (np.asarray(nocs, np.float64) @ M.T + b).astype(np.float32)


@dataclass
class PredictConfig:
    """Settings of ``nerfpose predict``."""

    root: str = ""
    split: str = "test"
    method: str = "nerfpose"
    out_dir: str = "."
    checkpoints: list[str] = field(default_factory=list)
    """Checkpoint files or folders (``regressor_obj_*.pt``); default ROOT/checkpoints."""
    detections: str = "gt"
    """"gt" (scene_gt_info boxes), "masks:DIR", or a BOP detections JSON file."""
    obj_id: int | None = None
    crop_size: int | None = None
    targets: str | None = None
    """test_targets_bop19.json (default for a test split: ROOT/test_targets_bop19.json when present;
    else every image with a detection)."""
    scene_ids: list[int] | None = None
    dataset_name: str | None = None
    solver: SolverConfig = field(default_factory=SolverConfig)
    refine: bool = True
    """Polish each NeRF-PnP pose against the model (:mod:`nerfpose.regress.refine`)."""
    refine_cfg: RefineConfig = field(default_factory=RefineConfig)
    refine_model: str | None = None
    """Mesh the refiner renders (default: the checkpoint's model)."""
    mask_renderer: str = "batched"
    device: str = "auto"
    threads: int = 0
    preview: bool = False
    preview_max: int = 50
    coco: bool = False
    """Also write ``{method}_{dataset}-{split}.json``: COCO detections of the masks (regress/coco_out.py)."""


def result_filename(method: str, dataset: str, split: str) -> str:
    """BOP19 result file name; ``method`` must not contain '_' (the BOP server splits on it)."""
    if "_" in method or not method:
        raise InputError(f"method name must be non-empty and contain no '_' (BOP naming), got {method!r}",
                         field="--method")
    return f"{method}_{dataset}-{split}.csv"


def load_regressors(cfg: PredictConfig, device) -> dict[int, Regressor]:
    paths: list[Path] = []
    srcs = cfg.checkpoints or [str(Path(cfg.root) / "checkpoints")]
    for s in srcs:
        p = Path(s)
        if p.is_dir():
            paths += sorted(p.glob("regressor_obj_*.pt"))
        elif p.is_file():
            paths.append(p)
        else:
            raise InputError("checkpoint file or folder not found", file=p)
    if not paths:
        raise InputError("no regressor checkpoints (regressor_obj_*.pt) found", file=srcs[0],
                         hint="run `nerfpose train` first or pass --checkpoint")
    regs: dict[int, Regressor] = {}
    for p in paths:
        ck = load_checkpoint(p, cfg.obj_id, cfg.crop_size)
        r = Regressor(ck, device, cfg.mask_renderer, refine=cfg.refine, refine_model=cfg.refine_model)
        if r.mask_renderer is None and cfg.solver.method == "nerf-pnp":
            raise InputError("the checkpoint holds no object model for NeRF-PnP's mask scores", file=p,
                             hint="use --solver pnp --no-refine")
        regs[r.obj_id] = r
    return regs


def get_detections(cfg: PredictConfig, sdirs: list[Path]):
    if cfg.detections == "gt":
        return from_scene_gt_info(cfg.root, cfg.split, sdirs, cfg.obj_id)
    if cfg.detections.startswith("masks:"):
        return from_masks(sdirs, cfg.detections.split(":", 1)[1], cfg.obj_id)
    return from_bop_json(cfg.detections)


def _preview(path: Path, rgb: np.ndarray, K: np.ndarray, ests: list, regs: dict[int, Regressor]) -> None:
    from nerfpose.render import MeshRenderer

    img = rgb.copy()
    H, W = img.shape[:2]
    for det, res in ests:
        x, y, w, h = (int(round(v)) for v in det.bbox)
        cv2.rectangle(img, (x, y), (x + w, y + h), (255, 255, 0), 1)  # BOP box: columns x .. x + w
        r = regs[det.obj_id]
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = res.R, res.t
        m = MeshRenderer(r.vertices, r.faces, n_threads=1).render_mask(K, T, W, H)
        cnts, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, cnts, -1, (0, 255, 0), 1)
        cv2.putText(img, f"{det.obj_id}:{res.score:.2f}", (x, max(y - 3, 10)), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 255, 0), 1)
    bop_io.save_png(path, img)


def predict(cfg: PredictConfig, progress: Callable[[int, int], None] | None = None) -> dict:
    """Run inference over a split and write ``{method}_{dataset}-{split}.csv`` into ``out_dir``."""
    from nerfpose.regress.train import free_threads, pick_device

    root = Path(cfg.root)
    if not root.is_dir():
        raise InputError("dataset root not found", file=root)
    dataset = cfg.dataset_name or root.name
    out_csv = Path(cfg.out_dir) / result_filename(cfg.method, dataset, cfg.split)
    device = pick_device(cfg.device)
    if device.type == "cpu":
        torch.set_num_threads(cfg.threads if cfg.threads > 0 else free_threads())
    regs = load_regressors(cfg, device)
    sdirs = scene_dirs(root, cfg.split, cfg.scene_ids)
    dets = get_detections(cfg, sdirs)
    # Targets: which objects (and how many instances) per image.
    tpath = Path(cfg.targets) if cfg.targets else root / "test_targets_bop19.json"
    wanted: dict[tuple[int, int], dict[int, int]] | None = None
    if cfg.targets or (tpath.is_file() and cfg.split.startswith("test")):
        wanted = {}
        for t in bop_io.load_test_targets(tpath):
            wanted.setdefault((t.scene_id, t.im_id), {})[t.obj_id] = t.inst_count
    scene_ids_ok = {int(s.name) for s in sdirs}
    if not any(d.obj_id in regs for k, ds in dets.items() if k[0] in scene_ids_ok for d in ds):
        raise InputError(f"no detection of object(s) {', '.join(map(str, sorted(regs)))} in split '{cfg.split}'",
                         file=Path(cfg.detections) if Path(cfg.detections).is_file() else root / cfg.split,
                         field="--detections", hint="check the detections' scene/image/category ids")
    images = sorted(wanted) if wanted is not None else sorted(dets)
    images = [k for k in images if k[0] in scene_ids_ok]
    cams = {int(s.name): bop_io.load_scene_camera(s / "scene_camera.json") for s in sdirs}
    rows, times, solver_ms, solver_cpu_ms = [], [], [], []
    coco_masks: list = []
    coco_rows: list[dict] = []
    n_prev = 0
    for i, (sid, im_id) in enumerate(images):
        if progress is not None:
            progress(i, len(images))
        cand = [d for d in dets.get((sid, im_id), []) if d.obj_id in regs]
        if wanted is not None:
            w = wanted.get((sid, im_id), {})
            keep = []
            for oid, n in w.items():
                ds = sorted([d for d in cand if d.obj_id == oid], key=lambda d: -d.score)
                keep += ds[:max(n, 1)]
            cand = keep
        if not cand:
            continue
        if im_id not in cams[sid]:
            raise InputError(f"no camera for image {im_id}", file=bop_io.scene_path(root, cfg.split, sid)
                             / "scene_camera.json", field=str(im_id))
        K = cams[sid][im_id].K
        rgb = bop_io.load_rgb(bop_io.scene_path(root, cfg.split, sid) / "rgb" / f"{im_id:06d}.png")
        t0 = time.perf_counter()
        ests = []
        by_obj: dict[int, list[Detection]] = {}
        for d in cand:
            by_obj.setdefault(d.obj_id, []).append(d)
        for oid, ds in by_obj.items():
            outs = regs[oid].regress(rgb, [d.bbox for d in ds])
            for d, (mp, nc, A) in zip(ds, outs):
                ts, cs = time.perf_counter(), time.process_time()
                res = regs[oid].solve(mp, nc, A, K, cfg.solver, cfg.refine_cfg if cfg.refine else None, rgb=rgb)
                solver_ms.append(1e3 * (time.perf_counter() - ts))
                solver_cpu_ms.append(1e3 * (time.process_time() - cs))
                if cfg.coco:
                    coco_masks.append((sid, im_id, d, mp, A, res, rgb.shape))
                if res is not None and np.all(np.isfinite(res.R)) and np.all(np.isfinite(res.t)):
                    ests.append((d, res))
        dt = time.perf_counter() - t0 + max((d.time_s for d in cand), default=0.0)
        times.append(dt)
        if cfg.coco:
            from nerfpose.regress.coco_out import coco_detections

            coco_rows += coco_detections(coco_masks, dt, cfg.solver.mask_threshold)
            coco_masks.clear()
        for d, res in ests:
            rows.append({"scene_id": sid, "im_id": im_id, "obj_id": d.obj_id, "score": float(res.score * d.score),
                         "R": res.R, "t": res.t, "time": dt})
        if cfg.preview and ests and n_prev < cfg.preview_max:
            _preview(Path(cfg.out_dir) / "preview" / f"{cfg.method}_{sid:06d}_{im_id:06d}.png", rgb, K, ests, regs)
            n_prev += 1
    res = bop_io.Results.from_rows(rows)
    bop_io.save_results_csv(out_csv, res)
    if cfg.coco:
        from nerfpose.regress.coco_out import coco_filename, save_coco_results

        save_coco_results(out_csv.with_name(coco_filename(out_csv.name)), coco_rows)
    return {"csv": str(out_csv), "images": len(images), "estimates": len(rows),
            "median_image_s": float(np.median(times)) if times else float("nan"),
            "median_solver_ms": float(np.median(solver_ms)) if solver_ms else float("nan"),
            "median_solver_cpu_ms": float(np.median(solver_cpu_ms)) if solver_cpu_ms else float("nan")}
