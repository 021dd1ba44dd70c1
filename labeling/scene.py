"""The weak-label scene: reading a captured BOP scene and writing its masks, boxes and reports.

Reads ``SCENE/rgb/IIIIII.png`` (or ``.jpg``), ``SCENE/scene_camera.json`` (``cam_K``, optional
``cam_R_w2c``/``cam_t_w2c``, world = board, mm) and, when present, ``SCENE/depth/``.
Writes, for one object (``gt_id`` 0):

* ``mask/IIIIII_000000.png`` (the full silhouette) and ``mask_visib/IIIIII_000000.png`` (its visible
  part; the same unless something occludes the object), 0/255 PNGs;
* ``scene_gt_info.json``: ``bbox_obj``, ``bbox_visib`` (``[x, y, w, h]`` px, ``-1`` when empty),
  ``px_count_all``, ``px_count_valid`` (mask pixels with a depth measurement, or all of them without
  depth), ``px_count_visib``, ``visib_fract``;
* ``labeling_report.json``: per frame the mask area, its cross-view consistency (IoU of the frame's
  own evidence with the multi-view result, where the method has one) and flags; and a summary;
* with ``preview``: ``preview/IIIIII.png`` overlays and ``preview/contact_sheet.png``.

Mask folders are built under temporary names and swapped in whole (``nerfpose.atomic``), so a failed
run leaves the previous labels as they were.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nerfpose.atomic import atomic_dir, write_json
from nerfpose.datasets.bop_io import (
    GtInfo,
    SceneCamera,
    load_depth,
    load_rgb,
    load_scene_camera,
    save_mask,
    save_png,
    save_scene_gt_info,
)
from nerfpose.errors import InputError

log = logging.getLogger(__name__)

IMAGE_EXTS = (".png", ".jpg", ".jpeg")
CAPTURE_HINT = "make camera poses with `nerfpose capture FRAMES_DIR --board board.yaml --out SCENE_DIR`"


@dataclass
class Scene:
    """A captured scene: image ids, paths and cameras.

    Attributes:
        root: the scene folder.
        im_ids: sorted image ids with an RGB file.
        rgb_paths: {im_id: Path}.
        cameras: {im_id: SceneCamera} (``scene_camera.json``; empty dict when the file is absent).
        width, height: image size (px) of the first image.
        depth_paths: {im_id: Path} when ``depth/`` exists.
    """

    root: Path
    im_ids: list[int]
    rgb_paths: dict[int, Path]
    cameras: dict[int, SceneCamera]
    width: int
    height: int
    depth_paths: dict[int, Path] = field(default_factory=dict)

    def rgb(self, im_id: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB of one image."""
        im = load_rgb(self.rgb_paths[im_id])
        if im.shape[:2] != (self.height, self.width):
            raise InputError(f"image size {im.shape[1]}x{im.shape[0]} differs from the scene's "
                             f"{self.width}x{self.height}", file=self.rgb_paths[im_id])
        return im

    def depth(self, im_id: int) -> np.ndarray | None:
        """(H, W) float32 depth in mm (0 = none), or None without ``depth/``."""
        p = self.depth_paths.get(im_id)
        if p is None:
            return None
        cam = self.cameras.get(im_id)
        return load_depth(p, cam.depth_scale if cam is not None else 1.0)

    def has_poses(self) -> bool:
        return bool(self.cameras) and all(
            im in self.cameras and self.cameras[im].cam_from_world is not None for im in self.im_ids)

    def require_poses(self) -> None:
        """Raise InputError (naming the command that makes them) unless every image has a camera pose."""
        path = self.root / "scene_camera.json"
        if not self.cameras:
            raise InputError("no scene_camera.json: the board method needs a camera pose per image",
                             file=path, hint=CAPTURE_HINT)
        missing = [im for im in self.im_ids if im not in self.cameras or self.cameras[im].cam_from_world is None]
        if missing:
            raise InputError(f"{len(missing)} image(s) have no camera pose (first: {missing[0]}); the board "
                             "method needs one per image", file=path, field="cam_R_w2c", hint=CAPTURE_HINT)


def _image_files(folder: Path) -> dict[int, Path]:
    out: dict[int, Path] = {}
    if not folder.is_dir():
        return out
    for p in sorted(folder.iterdir()):
        m = re.fullmatch(r"(\d+)", p.stem)
        if m and p.suffix.lower() in IMAGE_EXTS + (".tif", ".tiff"):
            out.setdefault(int(m.group(1)), p)
    return out


def load_scene(root: str | Path) -> Scene:
    """Read a scene folder (see the module docstring). Raises InputError when it is not one."""
    import cv2

    root = Path(root)
    if not root.is_dir():
        raise InputError("scene folder not found", file=root)
    rgbs = _image_files(root / "rgb")
    if not rgbs:
        raise InputError("no images in rgb/ (expected rgb/000000.png ...)", file=root / "rgb",
                         hint="a scene is made by `nerfpose capture` or `nerfpose synth`")
    cams = {}
    if (root / "scene_camera.json").is_file():
        cams = load_scene_camera(root / "scene_camera.json")
        missing = [im for im in rgbs if im not in cams]
        if missing:
            raise InputError(f"no camera for image {missing[0]} ({len(missing)} missing)",
                             file=root / "scene_camera.json", field=str(missing[0]))
    first = next(iter(rgbs.values()))
    im = cv2.imread(str(first), cv2.IMREAD_UNCHANGED)
    if im is None:
        raise InputError("cannot decode image", file=first)
    h, w = im.shape[:2]
    depth = _image_files(root / "depth")
    return Scene(root=root, im_ids=sorted(rgbs), rgb_paths=rgbs, cameras=cams, width=w, height=h,
                 depth_paths={k: v for k, v in depth.items() if k in rgbs})


def mask_box(mask: np.ndarray) -> tuple[int, int, int, int]:
    """BOP box ``(x, y, w, h)`` px of a bool mask (H, W), ``w = x_max - x_min`` as bop_toolkit's
    ``calc_2d_bbox`` (see :func:`nerfpose.datasets.bop_io.mask_bbox`); ``(-1, -1, -1, -1)`` when empty."""
    from nerfpose.datasets.bop_io import mask_bbox

    return mask_bbox(mask)


def gt_info(mask: np.ndarray, mask_visib: np.ndarray, depth: np.ndarray | None = None) -> GtInfo:
    """``scene_gt_info`` entry from the full and visible masks (H, W) bool and optional depth (mm)."""
    n_all = int(mask.sum())
    n_vis = int((mask_visib & mask).sum())
    n_valid = n_all if depth is None else int((mask & (depth > 0)).sum())
    return GtInfo(bbox_obj=mask_box(mask), bbox_visib=mask_box(mask_visib & mask), px_count_all=n_all,
                  px_count_valid=n_valid, px_count_visib=n_vis,
                  visib_fract=float(n_vis / n_all) if n_all else 0.0)


@dataclass
class FrameLabel:
    """The labels of one frame.

    Attributes:
        mask: (H, W) bool full silhouette; mask_visib: (H, W) bool visible part.
        consistency: IoU of the frame's own evidence with the multi-view result, or None.
        flags: strings such as ``object_leaves_image``, ``touches_border``, ``empty``.
        extra: method-specific numbers for the report.
    """

    mask: np.ndarray
    mask_visib: np.ndarray
    consistency: float | None = None
    flags: list[str] = field(default_factory=list)
    extra: dict = field(default_factory=dict)


def border_flags(mask: np.ndarray, margin: int = 1) -> list[str]:
    """``["touches_border"]`` when the mask reaches the outer ``margin`` px of the image."""
    if not mask.any():
        return []
    m = margin
    if mask[:m].any() or mask[-m:].any() or mask[:, :m].any() or mask[:, -m:].any():
        return ["touches_border"]
    return []


def overlay(rgb: np.ndarray, mask: np.ndarray, colour=(40, 220, 60)) -> np.ndarray:
    """RGB (H, W, 3) uint8 with the mask tinted and its outline drawn."""
    import cv2

    out = rgb.astype(np.float32).copy()
    c = np.asarray(colour, np.float32)
    out[mask] = 0.55 * out[mask] + 0.45 * c
    out = out.astype(np.uint8)
    cnts, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, cnts, -1, (255, 40, 40), 1)
    return out


def contact_sheet(images: list[np.ndarray], labels: list[str], thumb_w: int = 200, cols: int = 8) -> np.ndarray:
    """Grid (RGB uint8) of thumbnails with their labels."""
    import cv2

    if not images:
        return np.zeros((1, 1, 3), np.uint8)
    h0, w0 = images[0].shape[:2]
    th = max(1, int(round(thumb_w * h0 / w0)))
    cols = max(1, min(cols, len(images)))
    rows = (len(images) + cols - 1) // cols
    sheet = np.full((rows * (th + 16), cols * thumb_w, 3), 30, np.uint8)
    for i, (im, lab) in enumerate(zip(images, labels)):
        r, c = divmod(i, cols)
        t = cv2.resize(im, (thumb_w, th), interpolation=cv2.INTER_AREA)
        y = r * (th + 16)
        sheet[y:y + th, c * thumb_w:(c + 1) * thumb_w] = t
        cv2.putText(sheet, lab, (c * thumb_w + 3, y + th + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.38,
                    (230, 230, 230), 1, cv2.LINE_AA)
    return sheet


def check_output(out: str | Path, overwrite: bool = False) -> None:
    """Refuse to replace masks that `nerfpose label` did not write (the ground truth of a synthetic
    capture, a user's hand-made masks): ``mask/`` or ``mask_visib/`` with PNGs but no
    ``labeling_report.json`` beside them, unless ``overwrite``."""
    out = Path(out)
    if overwrite or (out / "labeling_report.json").is_file():
        return
    for sub in ("mask_visib", "mask"):
        d = out / sub
        if d.is_dir() and any(d.glob("*.png")):
            raise InputError(f"{sub}/ holds masks that `nerfpose label` did not write (ground truth?)", file=d,
                             hint="write the labels elsewhere with --out DIR, or pass --overwrite to replace them")


def write_labels(
    scene: Scene,
    labels: dict[int, FrameLabel],
    out_dir: str | Path | None = None,
    obj_id: int = 1,
    method: str = "board",
    preview: bool = False,
    summary_extra: dict | None = None,
    overwrite: bool = False,
) -> dict:
    """Write mask/, mask_visib/, scene_gt_info.json, labeling_report.json (and preview/) for ``labels``.

    Args:
        out_dir: where to write (default: the scene folder itself).
        overwrite: replace masks not written by labeling (see :func:`check_output`).
    Returns:
        the report dict that was written.
    """
    out = Path(out_dir) if out_dir is not None else scene.root
    check_output(out, overwrite)
    out.mkdir(parents=True, exist_ok=True)
    infos: dict[int, list[GtInfo]] = {}
    frames = {}
    for im_id in sorted(labels):
        lab = labels[im_id]
        info = gt_info(lab.mask, lab.mask_visib, scene.depth(im_id) if scene.depth_paths else None)
        infos[im_id] = [info]
        flags = list(lab.flags)
        if info.px_count_all == 0 and "empty" not in flags:
            flags.append("empty")
        frames[str(im_id)] = {
            "area_px": info.px_count_all, "area_visib_px": info.px_count_visib,
            "bbox_obj": list(info.bbox_obj), "bbox_visib": list(info.bbox_visib),
            "consistency": None if lab.consistency is None else round(float(lab.consistency), 4),
            "flags": flags, **lab.extra,
        }
    areas = np.array([f["area_px"] for f in frames.values()], np.float64)
    cons = np.array([f["consistency"] for f in frames.values() if f["consistency"] is not None], np.float64)
    flagged = {k: f["flags"] for k, f in frames.items() if f["flags"]}
    report = {
        "method": method, "obj_id": int(obj_id), "n_frames": len(frames),
        "summary": {
            "median_area_px": float(np.median(areas)) if len(areas) else 0.0,
            "median_consistency": float(np.median(cons)) if len(cons) else None,
            "min_consistency": float(cons.min()) if len(cons) else None,
            "n_flagged": len(flagged), **(summary_extra or {}),
        },
        "frames": frames,
    }
    name = f"{{:06d}}_{0:06d}.png"
    with atomic_dir(out / "mask") as d_all, atomic_dir(out / "mask_visib") as d_vis:
        for im_id, lab in labels.items():
            save_mask(d_all / name.format(im_id), lab.mask)
            save_mask(d_vis / name.format(im_id), lab.mask_visib)
        save_scene_gt_info(out / "scene_gt_info.json", infos)
        write_json(out / "labeling_report.json", report)
    if preview:
        with atomic_dir(out / "preview") as d_prev:
            thumbs, labs = [], []
            for im_id in sorted(labels):
                ov = overlay(scene.rgb(im_id), labels[im_id].mask)
                save_png(d_prev / f"{im_id:06d}.png", ov)
                thumbs.append(ov)
                c = frames[str(im_id)]["consistency"]
                labs.append(f"{im_id}" + ("" if c is None else f" c={c:.2f}")
                            + (" !" if frames[str(im_id)]["flags"] else ""))
            save_png(d_prev / "contact_sheet.png", contact_sheet(thumbs, labs))
    log.info("wrote labels of %d frames to %s (%d flagged)", len(labels), out, len(flagged))
    return report
