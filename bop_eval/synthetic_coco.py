"""A tiny synthetic BOP dataset with instance masks, and perturbed COCO results, for the BOP22 tracks.

For tests and benchmarks of :mod:`nerfpose.bop_eval.coco` (seeded, made on the fly). Objects are
rotated ellipses in three size classes (COCO small < 32^2 px, medium, large > 96^2 px) stacked in depth
order: ``mask/`` is an ellipse clipped to the image, ``mask_visib/`` what the nearer ones leave of it,
``scene_gt_info.json`` its visib_fract. Some instances are put behind a bigger one so that they are
under 10 % visible (the GT ``ignore`` flag) or hidden. Poses are placeholders (identity, 1 m away):
only the 2D side is meaningful. The last image of every scene is not a target.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from nerfpose.bop_eval.synthetic import image_targets
from nerfpose.datasets.bop_io import (
    DatasetCamera,
    GtInfo,
    GtInstance,
    ModelInfo,
    SceneCamera,
    Target,
    load_mask,
    load_scene_gt,
    load_test_targets,
    mask_bbox,
    save_dataset_camera,
    save_mask,
    save_models_info,
    save_scene_camera,
    save_scene_gt,
    save_scene_gt_info,
    save_test_targets,
)

#: Kinds of :func:`make_coco_results`.
RESULT_KINDS = ("gt", "shift", "erode", "fp", "missing", "tied")


def _ellipse(width: int, height: int, c: tuple[float, float], axes: tuple[float, float], angle: float) -> np.ndarray:
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    ca, sa = np.cos(angle), np.sin(angle)
    u = (xx - c[0]) * ca + (yy - c[1]) * sa
    v = -(xx - c[0]) * sa + (yy - c[1]) * ca
    return (u / axes[0]) ** 2 + (v / axes[1]) ** 2 <= 1.0


def make_synthetic_coco_bop(root: str | Path, name: str = "synthcoco", width: int = 640, height: int = 480,
                            n_scenes: int = 2, n_images: int = 4, n_instances: int = 6, seed: int = 0,
                            obj_ids: tuple[int, ...] = (1, 5, 6, 8)) -> Path:
    """Write the dataset ``root/name`` (see the module docstring) and return its folder.

    Args:
        width, height: image size (px). n_scenes, n_images: scenes (ids 1..) and images per scene (ids 0..).
        n_instances: instances per image (objects drawn with replacement).
    """
    rng = np.random.default_rng(seed)
    root = Path(root) / name
    K = np.array([[1.1 * width, 0.0, width / 2], [0.0, 1.1 * width, height / 2], [0.0, 0.0, 1.0]])
    save_dataset_camera(root / "camera.json", DatasetCamera(K=K, width=width, height=height, depth_scale=1.0))
    infos = {o: ModelInfo(diameter=100.0, min_xyz=np.full(3, -50.0), size_xyz=np.full(3, 100.0)) for o in obj_ids}
    save_models_info(root / "models_eval" / "models_info.json", infos)
    save_models_info(root / "models" / "models_info.json", infos)
    radii = {"small": (5.0, 14.0), "medium": (20.0, 45.0), "large": (60.0, 110.0)}
    targets: list[Target] = []
    for s in range(1, n_scenes + 1):
        sdir = root / "test" / f"{s:06d}"
        gts, gtis, cams = {}, {}, {}
        for im in range(n_images):
            full, depth, insts = [], [], []
            for k in range(n_instances):
                oid = int(obj_ids[rng.integers(len(obj_ids))])
                if k >= 2 and rng.random() < 0.4:
                    # Behind the biggest one so far, near its rim: a few % visible (GT ``ignore``) or
                    # hidden, whichever of 30 tries comes closest to 4 % visible.
                    j = int(np.argmax([m.sum() for m in full]))
                    ys, xs = np.nonzero(full[j])
                    rj = np.sqrt(full[j].sum() / np.pi)
                    r = max(6.0, 0.3 * rj)
                    z = depth[j] + rng.uniform(10.0, 100.0)
                    best = None
                    for _ in range(30):
                        a = rng.uniform(0, 2 * np.pi)
                        off = rng.uniform(0.5, 1.0) * rj
                        cc = (float(xs.mean()) + off * np.cos(a), float(ys.mean()) + off * np.sin(a))
                        ax = (r, r * rng.uniform(0.6, 1.0))
                        m = _ellipse(width, height, cc, ax, 0.0)
                        hide = np.zeros_like(m)
                        for jj in range(len(full)):
                            if depth[jj] < z:
                                hide |= full[jj]
                        f = (m & ~hide).sum() / max(m.sum(), 1)
                        if m.sum() and (best is None or abs(f - 0.04) < best[0]):
                            best = (abs(f - 0.04), cc, ax)
                    c, axes = (best[1], best[2]) if best is not None else ((width / 2, height / 2), (r, r))
                else:
                    lo, hi = radii[("small", "medium", "large")[int(rng.integers(3))]]
                    axes = (rng.uniform(lo, hi), rng.uniform(lo, hi))
                    c = (rng.uniform(-0.05, 1.05) * width, rng.uniform(-0.05, 1.05) * height)
                    z = rng.uniform(500.0, 1500.0)
                m = _ellipse(width, height, c, axes, rng.uniform(0, np.pi))
                if m.sum() == 0:
                    m = _ellipse(width, height, (width / 2, height / 2), axes, 0.0)
                full.append(m)
                depth.append(z)
                insts.append(GtInstance(obj_id=oid, R=np.eye(3), t=np.array([0.0, 0.0, 1000.0])))
            infos_im = []
            for k, m in enumerate(full):
                nearer = np.zeros_like(m)
                for j in range(len(full)):
                    if depth[j] < depth[k]:
                        nearer |= full[j]
                vis = m & ~nearer
                save_mask(sdir / "mask" / f"{im:06d}_{k:06d}.png", m)
                save_mask(sdir / "mask_visib" / f"{im:06d}_{k:06d}.png", vis)
                n_all, n_vis = int(m.sum()), int(vis.sum())
                infos_im.append(GtInfo(bbox_obj=mask_bbox(m), bbox_visib=mask_bbox(vis), px_count_all=n_all,
                                       px_count_valid=n_all, px_count_visib=n_vis,
                                       visib_fract=n_vis / n_all if n_all else 0.0))
            gts[im], gtis[im] = insts, infos_im
            cams[im] = SceneCamera(K=K, depth_scale=1.0)
            if im == n_images - 1:
                continue  # not a target image
            targets += image_targets(s, im, insts, infos_im)
        save_scene_gt(sdir / "scene_gt.json", gts)
        save_scene_gt_info(sdir / "scene_gt_info.json", gtis)
        save_scene_camera(sdir / "scene_camera.json", cams)
    save_test_targets(root / "test_targets_bop19.json", targets)
    return root


def _shift(m: np.ndarray, dx: int, dy: int) -> np.ndarray:
    out = np.zeros_like(m)
    h, w = m.shape
    ys, xs = slice(max(dy, 0), h + min(dy, 0)), slice(max(dx, 0), w + min(dx, 0))
    yd, xd = slice(max(-dy, 0), h + min(-dy, 0)), slice(max(-dx, 0), w + min(-dx, 0))
    out[ys, xs] = m[yd, xd]
    return out


def make_coco_results(dataset_dir: str | Path, kind: str = "gt", seed: int = 0, compressed: bool = True) -> list[dict]:
    """COCO results (the toolkit's BOP22 format) made from a dataset's GT masks, then perturbed.

    Every GT instance with a visible pixel, of every image (targets or not), gives a detection: its
    amodal box (of ``mask/``, COCO ``w = x_max - x_min + 1``), its ``mask_visib`` RLE, a random score.
    ``kind``: ``gt`` as is; ``shift`` box and mask moved by up to 6 px; ``erode`` masks (and the box of
    the eroded full mask) eroded by 1-3 px; ``fp`` plus 3 false positives per image (one of an object
    the dataset lacks, one in a scene that is no target) with the scores shuffled; ``missing`` 35 % of
    detections dropped; ``tied`` scores on 3 levels, and a shifted copy before each third detection.
    compressed: RLE counts as COCO strings for every other entry (else all uncompressed lists).
    """
    from nerfpose.bop_eval.coco import bbox_from_binary_mask, binary_mask_to_rle, rle_to_string

    if kind not in RESULT_KINDS:
        raise ValueError(f"kind {kind!r} is not one of {RESULT_KINDS}")
    rng = np.random.default_rng(seed)
    d = Path(dataset_dir)
    tg = load_test_targets(d / "test_targets_bop19.json")
    obj_ids = sorted({t.obj_id for t in tg})
    out: list[dict] = []

    def det(scene, im, oid, full, vis, score, t):
        if vis.sum() == 0 or full.sum() == 0:
            return None
        return {"scene_id": scene, "image_id": im, "category_id": oid, "score": float(score),
                "bbox": bbox_from_binary_mask(full), "segmentation": binary_mask_to_rle(vis), "time": t}

    for sdir in sorted(p for p in (d / "test").iterdir() if p.is_dir()):
        scene = int(sdir.name)
        gt = load_scene_gt(sdir / "scene_gt.json")
        for im, insts in gt.items():
            t = round(0.05 + 0.01 * im + 0.1 * scene, 6)
            dets = []
            for gid, g in enumerate(insts):
                full = load_mask(sdir / "mask" / f"{im:06d}_{gid:06d}.png")
                vis = load_mask(sdir / "mask_visib" / f"{im:06d}_{gid:06d}.png")
                if kind == "shift":
                    dx, dy = (int(v) for v in rng.integers(-6, 7, size=2))
                    full, vis = _shift(full, dx, dy), _shift(vis, dx, dy)
                elif kind == "erode":
                    ker = np.ones((3, 3), np.uint8)
                    it = int(rng.integers(1, 4))
                    full = cv2.erode(full.astype(np.uint8), ker, iterations=it) > 0
                    vis = cv2.erode(vis.astype(np.uint8), ker, iterations=it) > 0
                score = rng.uniform(0.3, 1.0) if kind != "tied" else (0.5, 0.7, 0.9)[int(rng.integers(3))]
                e = det(scene, im, g.obj_id, full, vis, score, t)
                if e is None:
                    continue
                if kind == "missing" and rng.random() < 0.35:
                    continue
                if kind == "tied" and gid % 3 == 0:
                    dx, dy = (int(v) for v in rng.integers(-8, 9, size=2))
                    e2 = det(scene, im, g.obj_id, _shift(full, dx, dy), _shift(vis, dx, dy), score, t)
                    if e2 is not None:
                        dets.append(e2)
                dets.append(e)
            if kind == "fp":
                h, w = vis.shape
                for k in range(3):
                    m = _ellipse(w, h, (rng.uniform(0, w), rng.uniform(0, h)), (rng.uniform(5, 60),
                                 rng.uniform(5, 60)), rng.uniform(0, np.pi))
                    oid = 2 if k == 0 else int(obj_ids[rng.integers(len(obj_ids))])
                    e = det(scene, im, oid, m, m, rng.uniform(0.0, 1.0), t)
                    if e is not None:
                        dets.insert(int(rng.integers(len(dets) + 1)), e)
                sc = [e["score"] for e in dets]
                for e, s in zip(dets, rng.permutation(sc)):
                    e["score"] = float(s)
            out += dets
    if kind == "fp" and out:
        stray = dict(out[0])
        stray["scene_id"] = 999
        out.append(stray)
    if compressed:
        for i, e in enumerate(out):
            if i % 2 == 1:
                e["segmentation"] = {"counts": rle_to_string(e["segmentation"]["counts"]),
                                     "size": e["segmentation"]["size"]}
    return out
