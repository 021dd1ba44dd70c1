"""Reading a weak-label scene for OBJ-NeRF: images, masks, intrinsics, board poses, 2D boxes.

The scene is a BOP scene folder (see COMMON contracts): ``rgb/IIIIII.png``, ``scene_camera.json``
(``cam_K``, ``cam_R_w2c``, ``cam_t_w2c``; world = board, mm), ``mask_visib/IIIIII_GGGGGG.png`` (or
``mask/``) and ``scene_gt_info.json`` (2D boxes for the centre term). ``scene_gt.json`` is never
read here: it is ground truth in synthetic captures, or our own pseudo-GT output.

Images are downscaled (area interpolation) so that the longer side is at most ``max_size``; ``K`` is
scaled with them (OpenCV pixel centres: ``u' = (u + 0.5) * s - 0.5``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from nerfpose.datasets import bop_io
from nerfpose.errors import InputError
from nerfpose.geometry import scale_K

log = logging.getLogger(__name__)

#: Name under which labeling's scene_gt_info.json is kept when reconstruct writes its own beside it.
LABELS_INFO_NAME = "scene_gt_info_labels.json"


@dataclass
class SceneData:
    """Training views of one object, already downscaled.

    Attributes:
        scene_dir: the scene folder read.
        im_ids: (N,) int image ids.
        rgb: (N, H, W, 3) uint8.
        mask: (N, H, W) bool object mask (visible part).
        K: (N, 3, 3) intrinsics of the downscaled images.
        cam_from_world: (N, 4, 4) mm (world = board).
        box_centre: (N, 2) centre of the 2D object box in downscaled px.
        scale: downscale factor applied (new px per original px).
        orig_size: (width, height) of the original images.
    """

    scene_dir: Path
    im_ids: np.ndarray
    rgb: np.ndarray
    mask: np.ndarray
    K: np.ndarray
    cam_from_world: np.ndarray
    box_centre: np.ndarray
    scale: float
    orig_size: tuple[int, int]

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the stored images."""
        return int(self.rgb.shape[2]), int(self.rgb.shape[1])

    def subset(self, idx: np.ndarray) -> SceneData:
        """The views ``idx`` (indices into the arrays, not image ids)."""
        idx = np.asarray(idx)
        return SceneData(self.scene_dir, self.im_ids[idx], self.rgb[idx], self.mask[idx], self.K[idx],
                         self.cam_from_world[idx], self.box_centre[idx], self.scale, self.orig_size)


def background_estimate(rgb: np.ndarray, mask: np.ndarray, ring_px: int = 2, radius_px: int = 3) -> np.ndarray:
    """The surroundings behind the object, (H, W, 3) uint8, from pixels outside the mask only.

    Silhouette pixels of a camera image blend the object with what lies behind it; the colour loss
    composites the rendered object over this estimate there. The mask grown by ``ring_px`` (pixels
    just outside a silhouette still hold some object colour) is filled by inpainting (Telea) from the
    pixels around it; outside that region the image itself is returned.

    Args:
        rgb: (H, W, 3) uint8. mask: (H, W) bool.
    """
    grown = cv2.dilate(mask.astype(np.uint8), np.ones((2 * ring_px + 1, 2 * ring_px + 1), np.uint8))
    if not grown.any():
        return rgb.copy()
    return cv2.inpaint(np.ascontiguousarray(rgb), grown, radius_px, cv2.INPAINT_TELEA)


def _fmt_ids(ids) -> str:
    ids = [int(i) for i in ids]
    s = ", ".join(str(i) for i in ids[:20])
    return s + (f", ... ({len(ids)} in all)" if len(ids) > 20 else "")


def mask_path(scene_dir: Path, im_id: int, gt_id: int) -> Path | None:
    """The mask file of (im_id, gt_id): ``mask_visib/`` first, then ``mask/``; None when neither."""
    for sub in ("mask_visib", "mask"):
        p = scene_dir / sub / f"{im_id:06d}_{gt_id:06d}.png"
        if p.is_file():
            return p
    return None


def box_info_path(scene_dir: Path) -> Path:
    """labeling's ``scene_gt_info.json`` (its kept copy when reconstruct has written its own)."""
    kept = scene_dir / LABELS_INFO_NAME
    return kept if kept.is_file() else scene_dir / "scene_gt_info.json"


def load_scene(scene_dir: str | Path, gt_id: int = 0, max_size: int | None = 320,
               im_ids: list[int] | None = None) -> SceneData:
    """Load the views of one object of a weak-label scene.

    Args:
        scene_dir: the scene folder.
        gt_id: index of the object's masks (``IIIIII_GGGGGG.png``) and boxes.
        max_size: longer image side after downscaling (None: keep).
        im_ids: only these image ids (default: every ``rgb/*.png``).
    Raises:
        InputError: no images, or frames without a pose or a mask (all of them named).
    """
    scene_dir = Path(scene_dir)
    rgb_dir = scene_dir / "rgb"
    files = sorted(rgb_dir.glob("*.png")) + sorted(rgb_dir.glob("*.jpg"))
    if not files:
        raise InputError("no images (rgb/*.png)", file=rgb_dir)
    by_id: dict[int, Path] = {}
    for f in files:
        try:
            by_id[int(f.stem)] = f
        except ValueError:
            raise InputError("image name is not an image id (IIIIII.png)", file=f) from None
    ids = sorted(by_id) if im_ids is None else [int(i) for i in im_ids]
    missing_rgb = [i for i in ids if i not in by_id]
    if missing_rgb:
        raise InputError(f"no image for frames {_fmt_ids(missing_rgb)}", file=rgb_dir)
    cam_path = scene_dir / "scene_camera.json"
    cams = bop_io.load_scene_camera(cam_path)
    no_pose = [i for i in ids if i not in cams or cams[i].cam_from_world is None]
    if no_pose:
        raise InputError(f"frames without a camera pose (cam_R_w2c/cam_t_w2c): {_fmt_ids(no_pose)}",
                         file=cam_path, field="cam_R_w2c", hint="run `nerfpose capture` or drop those images")
    no_mask = [i for i in ids if mask_path(scene_dir, i, gt_id) is None]
    if no_mask:
        raise InputError(f"frames without an object mask (mask_visib/ or mask/ IIIIII_{gt_id:06d}.png): "
                         f"{_fmt_ids(no_mask)}", file=scene_dir / "mask_visib",
                         hint="run `nerfpose label` or drop those images")
    info_path = box_info_path(scene_dir)
    infos = bop_io.load_scene_gt_info(info_path) if info_path.is_file() else {}

    rgbs, masks, Ks, Ts, centres = [], [], [], [], []
    scale, orig = 1.0, None
    for i in ids:
        im = bop_io.load_rgb(by_id[i])
        m = bop_io.load_mask(mask_path(scene_dir, i, gt_id))
        h, w = im.shape[:2]
        if m.shape != (h, w):
            raise InputError(f"mask shape {m.shape} differs from the image's {(h, w)}",
                             file=mask_path(scene_dir, i, gt_id))
        if orig is None:
            orig = (w, h)
            scale = 1.0 if not max_size or max(w, h) <= max_size else max_size / max(w, h)
        elif orig != (w, h):
            raise InputError(f"image size {(w, h)} differs from the first image's {orig}", file=by_id[i])
        # 2D box centre: labeling's bbox_visib, else the mask's own box.
        box = None
        if i in infos and gt_id < len(infos[i]):
            b = infos[i][gt_id].bbox_visib
            if b[0] >= 0 and b[2] >= 0 and b[3] >= 0:
                box = b
        if box is None:
            box = bop_io.mask_bbox(m)
            if box[0] < 0:
                raise InputError(f"frame {i}: empty mask and no box", file=mask_path(scene_dir, i, gt_id))
        # BOP boxes (calc_2d_bbox): columns x .. x + w are inside, so the centre is x + w / 2
        c = np.array([box[0] + 0.5 * box[2], box[1] + 0.5 * box[3]])
        if scale != 1.0:
            nw, nh = round(w * scale), round(h * scale)
            im = cv2.resize(im, (nw, nh), interpolation=cv2.INTER_AREA)
            m = cv2.resize(m.astype(np.float32), (nw, nh), interpolation=cv2.INTER_AREA) > 0.5
            c = (c + 0.5) * scale - 0.5
        rgbs.append(im)
        masks.append(m)
        Ks.append(scale_K(cams[i].K, scale))
        Ts.append(cams[i].cam_from_world)
        centres.append(c)
    return SceneData(scene_dir=scene_dir, im_ids=np.array(ids), rgb=np.stack(rgbs), mask=np.stack(masks),
                     K=np.stack(Ks), cam_from_world=np.stack(Ts), box_centre=np.stack(centres),
                     scale=scale, orig_size=orig)
