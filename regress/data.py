"""Training data of the regressor: object crops prepared once into tensors, augmented per batch.

Each training instance (an image and one GT entry of the object) is stored once as a *context crop*:
a square of ``ctx_factor x pad x max(w, h)`` px around its 2D box, resampled to
``ctx_size = round(ctx_factor x crop_size)`` px (RGB uint8, visible mask, NOCS float16 + valid mask).
A batch samples the network crop (``crop_size``) and the targets (``crop_size / 2``) from the context
crops with one ``grid_sample`` (box jitter: scale, shift, a small in-plane rotation), replaces the
background using the mask, paints occluding rectangles, and jitters colours; all in torch, batched.

Test-time crops use the same two steps without jitter (:func:`prepare_context` then
:func:`center_crop`), so training and inference resample images identically.

Files read (BOP): ``SPLIT/SSSSSS/rgb/IIIIII.png``, ``mask_visib/IIIIII_GGGGGG.png``,
``nocs/IIIIII_GGGGGG.png`` (or ``nocs/IIIIII.png``; uint16, 3 channels, 0 = background),
``scene_gt_info.json`` (``bbox_visib``), ``scene_gt.json`` (obj ids and the poses used for the
novel-view distribution; optional for a single-object scene), ``scene_camera.json`` (``cam_K``).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from nerfpose.datasets import bop_io
from nerfpose.errors import InputError
from nerfpose.regress.functional import (
    NocsMapping,
    crop_affine,
    decode_nocs_png,
    load_nocs_mapping,
    parse_nocs_mapping,
    square_box,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CropSpec:
    """Geometry of crops. ``pad``: crop side / box side; ``ctx_factor``: context side / crop side."""

    crop_size: int = 64
    pad: float = 1.2
    ctx_factor: float = 1.5

    @property
    def ctx_size(self) -> int:
        return int(round(self.ctx_factor * self.crop_size))

    @property
    def out_size(self) -> int:
        return (self.crop_size + 1) // 2


@dataclass
class SampleBank:
    """Context crops of N instances (see module docstring).

    Attributes:
        rgb: (N, 3, C, C) uint8. mask: (N, 1, C, C) uint8 {0, 1} visible mask.
        nocs: (N, 3, C, C) float16 in [0, 1]. valid: (N, 1, C, C) uint8 NOCS target valid.
        cam_from_obj: (N, 4, 4) float64 mm (NaN when unknown). K: (N, 3, 3) full-image intrinsics.
        keys: (scene_id, im_id, gt_id) per instance (-1s for rendered views).
        squares: (N, 3) the nominal crop square (cx, cy, side) in full-image px; the output grid of
            an un-jittered batch is ``crop_affine(cx, cy, side, out_size)`` of it.
        backgrounds: (M, 3, C, C) uint8 patches of the training images away from the object (real
            backgrounds for background replacement), possibly empty.
    """

    rgb: torch.Tensor
    mask: torch.Tensor
    nocs: torch.Tensor
    valid: torch.Tensor
    cam_from_obj: np.ndarray
    K: np.ndarray
    keys: list = field(default_factory=list)
    squares: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    backgrounds: torch.Tensor | None = None

    def __len__(self) -> int:
        return int(self.rgb.shape[0])

    @classmethod
    def empty(cls, ctx: int) -> SampleBank:
        return cls(torch.zeros((0, 3, ctx, ctx), dtype=torch.uint8), torch.zeros((0, 1, ctx, ctx), dtype=torch.uint8),
                   torch.zeros((0, 3, ctx, ctx), dtype=torch.float16), torch.zeros((0, 1, ctx, ctx), dtype=torch.uint8),
                   np.zeros((0, 4, 4)), np.zeros((0, 3, 3)), [], np.zeros((0, 3)))

    def concat(self, other: SampleBank) -> SampleBank:
        return SampleBank(torch.cat([self.rgb, other.rgb]), torch.cat([self.mask, other.mask]),
                          torch.cat([self.nocs, other.nocs]), torch.cat([self.valid, other.valid]),
                          np.concatenate([self.cam_from_obj, other.cam_from_obj]), np.concatenate([self.K, other.K]),
                          list(self.keys) + list(other.keys), np.concatenate([self.squares, other.squares]),
                          self.backgrounds if self.backgrounds is not None else other.backgrounds)


# --------------------------------------------------------------------------------------------------
# Crops of full images


def context_affine(box_xywh, spec: CropSpec) -> tuple[np.ndarray, tuple[float, float, float]]:
    """``ctx_from_image`` (2, 3) and the nominal crop square (cx, cy, side) of a box."""
    cx, cy, side = square_box(box_xywh, spec.pad)
    return crop_affine(cx, cy, side * spec.ctx_factor, spec.ctx_size), (cx, cy, side)


def warp(image: np.ndarray, A: np.ndarray, size: int, nearest: bool = False) -> np.ndarray:
    """Resample ``image`` (H, W[, C]) by ``dst = src(A^-1 x)`` into (size, size[, C]); anti-aliased.

    For a down-scaling affine the image is first reduced with ``cv2.pyrDown`` until the remaining scale
    is >= 0.5 (pyrDown maps pixel u to u / 2), so that a small crop of a large box does not alias.
    """
    A = np.asarray(A, np.float64).copy()
    im = image
    if not nearest:
        while abs(A[0, 0]) < 0.5 and min(im.shape[:2]) > 16:
            im = cv2.pyrDown(im)
            A[:, :2] *= 2.0
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.warpAffine(im, A, (size, size), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def prepare_context(rgb: np.ndarray, box_xywh, spec: CropSpec) -> tuple[np.ndarray, tuple[float, float, float]]:
    """Context crop (C, C, 3) uint8 of an RGB image around a box, and the crop square (cx, cy, side)."""
    A, sq = context_affine(box_xywh, spec)
    return warp(rgb, A, spec.ctx_size), sq


def center_crop(ctx_rgb: torch.Tensor, spec: CropSpec) -> torch.Tensor:
    """(B, 3, C, C) context crops (uint8 or float) -> (B, 3, S, S) float network crops (no jitter)."""
    B = ctx_rgb.shape[0]
    theta = torch.zeros((B, 2, 3))
    theta[:, 0, 0] = theta[:, 1, 1] = 1.0 / spec.ctx_factor
    grid = torch.nn.functional.affine_grid(theta, (B, 3, spec.crop_size, spec.crop_size), align_corners=False)
    return torch.nn.functional.grid_sample(ctx_rgb.float(), grid, mode="bilinear", padding_mode="zeros",
                                           align_corners=False)


# --------------------------------------------------------------------------------------------------
# Reading a BOP split


def find_nocs_mapping(root: Path, scene_dir: Path, obj_id: int, explicit: str | None = None) -> NocsMapping:
    """The NOCS mapping of a dataset: ``explicit`` file, else the first JSON that has one among
    ``ROOT/nerf/obj_XXXXXX_frames.json`` (``nerfpose reconstruct``), ``SCENE/nocs/*.json``, ``SCENE/*.json`` (not BOP scene files), ``ROOT/*.json`` (e.g. the synth's
    ``synth_info.json``), ``ROOT/../*.json``. A per-object form ``{"1": {...}}`` / ``{"objects": {"1": ...}}``
    is accepted. Raises InputError when none is found."""
    if explicit:
        return load_nocs_mapping(explicit)
    cands: list[Path] = [root / "nerf" / f"obj_{obj_id:06d}_frames.json"]  # nerfpose reconstruct's
    cands = [p for p in cands if p.is_file()]
    for d in (scene_dir / "nocs", scene_dir, root, root.parent):
        if d.is_dir():
            cands += sorted(p for p in d.glob("*.json") if not p.name.startswith(("scene_", "test_targets"))
                            and p.name not in ("camera.json", "models_info.json"))
    for p in cands:
        try:
            if p.stat().st_size > 2_000_000:
                continue
            d = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError, UnicodeDecodeError):
            continue
        if not isinstance(d, dict):
            continue
        for sub in (d.get("objects"), d):
            if isinstance(sub, dict) and isinstance(sub.get(str(obj_id)), dict):
                d = sub[str(obj_id)]
                break
        try:
            m = parse_nocs_mapping(d, file=p)
        except InputError:
            continue
        log.info("NOCS mapping from %s: offset %s scale %s", p, m.offset_mm, m.scale_mm)
        return m
    raise InputError("no NOCS mapping found for the NOCS maps", file=scene_dir / "nocs",
                     hint="pass --nocs-mapping FILE (JSON with offset_mm, scale_mm: xyz_mm = offset + nocs*scale)")


def _nocs_path(scene_dir: Path, nocs_dir: str, im_id: int, gt_id: int) -> Path:
    p = scene_dir / nocs_dir / f"{im_id:06d}_{gt_id:06d}.png"
    if not p.is_file():
        alt = scene_dir / nocs_dir / f"{im_id:06d}.png"
        if alt.is_file():
            return alt
    return p


#: Scene numbers of onboarding sequences in a training bank's keys (``SampleBank.keys``).
ONBOARDING_SCENE_NUMBERS = {"up": 1, "down": 2, "dynamic": 3}


def scene_number(sdir: Path) -> int:
    """The scene id of a scene folder: its number, or for a BOP onboarding sequence
    (``onboarding_static/obj_IIIIII_up|down``, ``onboarding_dynamic/obj_IIIIII``) 1 / 2 / 3 by side."""
    sdir = Path(sdir)
    if sdir.name.isdigit():
        return int(sdir.name)
    from nerfpose.datasets.onboarding import parse_sequence_name

    return ONBOARDING_SCENE_NUMBERS[parse_sequence_name(sdir)[1]]


def scene_dirs(root: Path, split: str, scene_ids: list[int] | None = None, obj_id: int | None = None) -> list[Path]:
    """Scene folders of a split (all numeric sub-folders, or the given ids). A BOP onboarding split
    (``onboarding_static`` / ``onboarding_dynamic``) gives the sequences of ``obj_id`` (all objects'
    when None): so ``nerfpose train OUT --split onboarding_static --images-root ROOT`` trains on a merged
    reconstruction's up and down sequences."""
    from nerfpose.datasets.onboarding import DYNAMIC, STATIC, parse_sequence_name

    d = Path(root) / split
    if not d.is_dir():
        raise InputError("split folder not found", file=d)
    if split in (STATIC, DYNAMIC):
        out = []
        for p in sorted(d.iterdir()):
            if not p.is_dir():
                continue
            oid, side = parse_sequence_name(p)
            if (obj_id is None or oid == obj_id) and (not scene_ids or ONBOARDING_SCENE_NUMBERS[side] in scene_ids):
                out.append(p)
        if not out:
            raise InputError(f"no onboarding sequence of object {obj_id}", file=d, field="obj_id")
        return out
    if scene_ids:
        return [bop_io.scene_path(root, split, s) for s in scene_ids]
    return sorted(p for p in d.iterdir() if p.is_dir() and p.name.isdigit())


def image_scene_dir(sdir: Path, split: str, images_root: str | Path | None) -> Path:
    """Where a scene's rgb/, masks and scene_camera.json are: the scene itself, or (when it has no
    rgb/, e.g. a reconstruction written to another dataset root) the same scene under ``images_root``."""
    if (sdir / "rgb").is_dir() or images_root is None:
        return sdir
    alt = Path(images_root) / split / sdir.name
    if not (alt / "rgb").is_dir():
        raise InputError("no rgb/ folder for the scene", file=alt / "rgb", hint="check --images-root")
    return alt


def load_split(root, split: str, obj_id: int, spec: CropSpec, scene_ids: list[int] | None = None,
               nocs_dir: str = "nocs", mask_dir: str = "mask_visib", min_visib_px: int = 64,
               max_images: int | None = None, images_root: str | Path | None = None) -> SampleBank:
    """Read every instance of ``obj_id`` in a split into a :class:`SampleBank` (context crops).

    NOCS maps, ``scene_gt.json`` and ``scene_gt_info.json`` come from ``root``; images, masks and
    ``scene_camera.json`` from the same scene, or from ``images_root`` when ``root``'s scene has no
    ``rgb/`` (see :func:`image_scene_dir`).
    """
    root = Path(root)
    C = spec.ctx_size
    rgbs, masks, nocss, valids, poses, Ks, keys, squares, bgs = [], [], [], [], [], [], [], [], []
    rng = np.random.default_rng(0)
    for sdir in scene_dirs(root, split, scene_ids, obj_id):
        scene_id = scene_number(sdir)
        idir = image_scene_dir(sdir, split, images_root)
        infos = bop_io.load_scene_gt_info(sdir / "scene_gt_info.json")
        cams = bop_io.load_scene_camera((sdir if (sdir / "scene_camera.json").is_file() else idir)
                                        / "scene_camera.json")
        gt_path = sdir / "scene_gt.json"
        gts = bop_io.load_scene_gt(gt_path) if gt_path.is_file() else None
        if gts is None:
            log.warning("%s: no scene_gt.json, assuming every instance is object %d", sdir, obj_id)
        n_img = 0
        for im_id, lst in infos.items():
            if max_images is not None and n_img >= max_images:
                break
            rgb = None
            for gt_id, info in enumerate(lst):
                if gts is not None:
                    if im_id not in gts or gt_id >= len(gts[im_id]) or gts[im_id][gt_id].obj_id != obj_id:
                        continue
                if info.px_count_visib < min_visib_px or info.bbox_visib[2] <= 0:
                    continue
                if rgb is None:
                    rgb = bop_io.load_rgb(idir / "rgb" / f"{im_id:06d}.png")
                    n_img += 1
                mask = bop_io.load_mask(idir / mask_dir / f"{im_id:06d}_{gt_id:06d}.png")
                npath = _nocs_path(sdir, nocs_dir, im_id, gt_id)
                if not npath.is_file():
                    raise InputError("NOCS map not found", file=npath,
                                     hint="run `nerfpose reconstruct` (it renders nocs/) or pass --nocs-dir")
                nim = cv2.imread(str(npath), cv2.IMREAD_UNCHANGED)
                if nim is None or nim.ndim != 3:
                    raise InputError("cannot read a 3-channel NOCS image", file=npath)
                nocs, nvalid = decode_nocs_png(nim[..., ::-1])  # BGR on disk -> RGB = xyz
                A, sq = context_affine(info.bbox_visib, spec)
                squares.append(sq)
                bg = _background_patch(rgb, info.bbox_obj if info.bbox_obj[2] > 0 else info.bbox_visib, sq[2] *
                                       spec.ctx_factor, C, rng)
                if bg is not None:
                    bgs.append(bg)
                rgbs.append(warp(rgb, A, C))
                m = warp(mask.astype(np.uint8), A, C, nearest=True)
                masks.append(m)
                nocss.append(warp(nocs, A, C, nearest=True))
                valids.append(warp(nvalid.astype(np.uint8), A, C, nearest=True) * m)
                if gts is not None:
                    g = gts[im_id][gt_id]
                    T = np.eye(4)
                    T[:3, :3], T[:3, 3] = g.R, g.t
                else:
                    T = np.full((4, 4), np.nan)
                poses.append(T)
                Ks.append(cams[im_id].K if im_id in cams else np.full((3, 3), np.nan))
                keys.append((scene_id, im_id, gt_id))
    if not rgbs:
        raise InputError(f"no instance of object {obj_id} with a visible mask in split '{split}'",
                         file=root / split, field="obj_id")
    return SampleBank(
        rgb=torch.from_numpy(np.stack(rgbs)).permute(0, 3, 1, 2).contiguous(),
        mask=torch.from_numpy(np.stack(masks))[:, None].contiguous(),
        nocs=torch.from_numpy(np.stack(nocss).astype(np.float16)).permute(0, 3, 1, 2).contiguous(),
        valid=torch.from_numpy(np.stack(valids))[:, None].contiguous(),
        cam_from_obj=np.stack(poses), K=np.stack(Ks), keys=keys, squares=np.array(squares, np.float64),
        backgrounds=torch.from_numpy(np.stack(bgs)).permute(0, 3, 1, 2).contiguous() if bgs else None)


def _background_patch(rgb: np.ndarray, box_xywh, side: float, size: int, rng: np.random.Generator,
                      tries: int = 10) -> np.ndarray | None:
    """A (size, size, 3) patch of ``rgb`` overlapping the object's box by < 10 %: ``side`` px, or a half
    or a quarter of it when the object leaves no room; None when none is found."""
    H, W = rgb.shape[:2]
    bx, by, bw, bh = (float(v) for v in box_xywh)
    for sd in (side, side / 2, side / 4):
        sd = min(sd, 0.9 * min(H, W))
        for _ in range(tries):
            x0, y0 = rng.uniform(0, W - sd), rng.uniform(0, H - sd)
            ix = max(0.0, min(x0 + sd, bx + bw) - max(x0, bx))
            iy = max(0.0, min(y0 + sd, by + bh) - max(y0, by))
            if ix * iy < 0.1 * min(bw * bh, sd * sd):
                return warp(rgb, crop_affine(x0 + (sd - 1) / 2, y0 + (sd - 1) / 2, sd, size), size)
    return None


# --------------------------------------------------------------------------------------------------
# Augmentation


@dataclass(frozen=True)
class AugmentConfig:
    """Per-batch augmentation. Probabilities per sample; jitters as fractions of the crop side.

    Occluders (``p_occlude``) are ellipses or rectangles painted in *context* coordinates with a
    texture from the background sources (real background patches, smooth colour fields, blocks), each
    hiding at most ``max_occlude_frac`` of the nominal crop and leaving at least ``occlude_min_visib``
    of the object's visible pixels. With ``box_from_visible`` the crop is then centred on the box of
    the *remaining* visible mask (``pad x max(w, h)``), as a test-time ``bbox_visib`` or detector box
    of an occluded object is: smaller than the object and off its centre.
    """

    scale_jitter: float = 0.15
    shift_jitter: float = 0.10
    rot_deg: float = 10.0
    p_background: float = 0.7
    p_occlude: float = 0.5
    max_occlude_frac: float = 0.35
    occlude_min_visib: float = 0.25
    box_from_visible: bool = True
    brightness: float = 0.3
    contrast: float = 0.3
    saturation: float = 0.3
    channel_gain: float = 0.1
    noise_std: float = 6.0
    real_background_frac: float = 0.5
    """Of the replaced backgrounds and occluder textures, the fraction taken from the capture's own
    images (the board and table); the rest are procedural colour fields and blocks."""
    shading: float = 0.0
    """Light jitter: the crop times ``1 + shading * f``, ``f`` a smooth random field in [-1, 1] (3 x 3
    control points, bilinear): light from another side, soft shadows. 0 = off."""
    p_highlight: float = 0.0
    """Probability of a specular highlight on the object: a Gaussian spot (sigma 1.5-6 px, up to +160
    grey levels) centred on a random object pixel."""
    gamma: float = 0.0
    """Tone jitter: ``255 (x / 255) ** exp(u)``, ``u`` uniform in [-gamma, gamma]. 0 = off."""
    p_blur: float = 0.0
    """Probability of a Gaussian blur (sigma uniform in [0.3, ``blur_sigma``] px of the network crop):
    defocus and motion in another camera."""
    blur_sigma: float = 1.5


#: ``nerfpose train --augment``: ``capture`` (the defaults above) or ``scene``: also light, tone,
#: highlight and blur jitter and fewer of the capture's own backgrounds, for test images in other scenes;
#: ``occluded``: the capture defaults with heavier occluders (more often, larger, less of the object left),
#: tried for test views where other objects hide much of it; benchmarks/RESULTS.md ("Scene transfer ...
#: augment scene / occluded", "Demo budget ... augment occluded") has it no better than ``capture`` there.
AUGMENT_PRESETS = {
    "capture": {},
    "scene": {"real_background_frac": 0.25, "shading": 0.5, "p_highlight": 0.3, "gamma": 0.35, "p_blur": 0.3},
    "occluded": {"p_occlude": 0.8, "max_occlude_frac": 0.6, "occlude_min_visib": 0.15},
}


def _random_backgrounds(n: int, size: int, g: torch.Generator, bank_rgb: torch.Tensor | None,
                        p_real: float = 0.5) -> torch.Tensor:
    """(n, 3, size, size) float backgrounds: smooth colour fields plus noise, or (with ``p_real``)
    real background patches ``bank_rgb`` (M, 3, C, C), flipped at random."""
    low = torch.rand((n, 3, 4, 4), generator=g) * 255
    bg = torch.nn.functional.interpolate(low, size=(size, size), mode="bilinear", align_corners=False)
    hi = torch.rand((n, 3, size // 4, size // 4), generator=g) * 255
    hi = torch.nn.functional.interpolate(hi, size=(size, size), mode="nearest")
    a = torch.rand((n, 1, 1, 1), generator=g)
    bg = a * bg + (1 - a) * hi
    if bank_rgb is not None and len(bank_rgb) > 1:
        use_real = torch.rand((n,), generator=g) < p_real
        if use_real.any():
            idx = torch.randint(0, len(bank_rgb), (int(use_real.sum()),), generator=g)
            real = bank_rgb[idx].float()
            real = torch.flip(real, dims=(-1,)) if torch.rand((), generator=g) < 0.5 else real
            bg[use_real] = torch.nn.functional.interpolate(real, size=(size, size), mode="bilinear",
                                                           align_corners=False)
    return bg


def _occlude(rgb: torch.Tensor, mask: torch.Tensor, valid: torch.Tensor, spec: CropSpec, aug: AugmentConfig,
             g: torch.Generator, bg_rgb: torch.Tensor | None) -> None:
    """Paint occluders into context crops in place (see :class:`AugmentConfig`).

    rgb (B, 3, C, C) float, mask / valid (B, 1, C, C) float; mask and valid are cleared under them.
    """
    B, C = rgb.shape[0], rgb.shape[-1]
    occ = torch.rand(B, generator=g) < aug.p_occlude
    if not occ.any():
        return
    base = 1.0 / spec.ctx_factor  # nominal crop half-side in normalised context coordinates
    # Half-sizes as fractions of the nominal crop half-side, area <= max_occlude_frac of the crop.
    hw = torch.rand((B, 2), generator=g) * 0.6 + 0.2
    area = hw[:, 0] * hw[:, 1] * torch.where(torch.rand(B, generator=g) < 0.5, math.pi / 4, 1.0)
    hw = hw * torch.clamp(aug.max_occlude_frac / area, max=1.0).sqrt()[:, None]
    ctr = (torch.rand((B, 2), generator=g) * 2 - 1) * base * 0.9
    ell = torch.rand(B, generator=g) < 0.5
    ax = (torch.arange(C, dtype=torch.float32) * 2 + 1) / C - 1
    du = (ax.view(1, 1, C) - ctr[:, 0].view(B, 1, 1)) / (hw[:, 0].view(B, 1, 1) * base)
    dv = (ax.view(1, C, 1) - ctr[:, 1].view(B, 1, 1)) / (hw[:, 1].view(B, 1, 1) * base)
    inside = torch.where(ell.view(B, 1, 1), du ** 2 + dv ** 2 < 1, (du.abs() < 1) & (dv.abs() < 1))
    inside = (inside & occ.view(B, 1, 1)).unsqueeze(1).float()
    vis0 = mask.sum((1, 2, 3))
    vis1 = (mask * (1 - inside)).sum((1, 2, 3))
    inside = inside * (vis1 >= aug.occlude_min_visib * vis0).float().view(B, 1, 1, 1)
    tex = _random_backgrounds(B, C, g, bg_rgb, aug.real_background_frac)
    shade = 0.6 + 0.6 * torch.rand((B, 1, 1, 1), generator=g)
    rgb.mul_(1 - inside).add_((tex * shade).clamp(0, 255) * inside)
    mask.mul_(1 - inside)
    valid.mul_(1 - inside)


def _visible_box_theta(mask: torch.Tensor, spec: CropSpec) -> tuple[torch.Tensor, torch.Tensor]:
    """Per sample (centre (B, 2), half-side (B,)) in normalised context coordinates of the square crop
    ``pad x max(w, h)`` around the box of the visible mask (B, 1, C, C); the nominal crop when empty."""
    C = mask.shape[-1]
    m = mask[:, 0] > 0.5
    ar = torch.arange(C, dtype=torch.float32)
    cols, rows = m.any(1), m.any(2)  # (B, C) over x, over y
    big = float(C + 1)
    x0 = torch.where(cols, ar, big).amin(1)
    x1 = torch.where(cols, ar, -big).amax(1)
    y0 = torch.where(rows, ar, big).amin(1)
    y1 = torch.where(rows, ar, -big).amax(1)
    ok = (x1 >= x0) & (y1 >= y0)
    w, h = (x1 - x0 + 1).clamp(min=1), (y1 - y0 + 1).clamp(min=1)
    ctr = torch.stack([(x0 + x1 + 1) / C - 1, (y0 + y1 + 1) / C - 1], 1)
    half = spec.pad * torch.maximum(w, h) / C
    nominal = 1.0 / spec.ctx_factor
    ctr = torch.where(ok[:, None], ctr, torch.zeros_like(ctr))
    half = torch.where(ok, half, torch.full_like(half, nominal))
    return ctr, half


def make_batch(bank: SampleBank, idx: torch.Tensor, spec: CropSpec, aug: AugmentConfig | None,
               g: torch.Generator) -> dict[str, torch.Tensor]:
    """A training batch from bank entries ``idx`` (B,).

    Returns:
        ``rgb`` (B, 3, S, S) float in [0, 255]; ``mask`` (B, 1, n, n) float {0, 1};
        ``nocs`` (B, 3, n, n) float; ``valid`` (B, 1, n, n) float, n = S / 2 (rounded up).
    """
    F = torch.nn.functional
    B = len(idx)
    S, n, C = spec.crop_size, spec.out_size, spec.ctx_size
    rgb = bank.rgb[idx].float()
    mask = bank.mask[idx].float()
    nocs = bank.nocs[idx].float()
    valid = bank.valid[idx].float()
    theta = torch.zeros((B, 2, 3))
    base = 1.0 / spec.ctx_factor
    if aug is not None:
        if aug.p_background > 0:
            rep = (torch.rand((B, 1, 1, 1), generator=g) < aug.p_background).float()
            bg = _random_backgrounds(B, C, g, bank.backgrounds, aug.real_background_frac)
            rgb = rgb * (1 - rep * (1 - mask)) + bg * rep * (1 - mask)
        if aug.p_occlude > 0:
            valid = valid * mask
            _occlude(rgb, mask, valid, spec, aug, g, bank.backgrounds)
        if aug.box_from_visible:
            ctr, half = _visible_box_theta(mask, spec)
        else:
            ctr, half = torch.zeros((B, 2)), torch.full((B,), base)
        s = half * (1 + (torch.rand(B, generator=g) * 2 - 1) * aug.scale_jitter)
        ang = (torch.rand(B, generator=g) * 2 - 1) * math.radians(aug.rot_deg)
        sh = (torch.rand((B, 2), generator=g) * 2 - 1) * aug.shift_jitter * 2 * half[:, None]
        theta[:, 0, 0] = s * torch.cos(ang)
        theta[:, 0, 1] = -s * torch.sin(ang)
        theta[:, 1, 0] = s * torch.sin(ang)
        theta[:, 1, 1] = s * torch.cos(ang)
        theta[:, :, 2] = ctr + sh
    else:
        theta[:, 0, 0] = theta[:, 1, 1] = base
    grid_in = F.affine_grid(theta, (B, 3, S, S), align_corners=False)
    grid_out = F.affine_grid(theta, (B, 3, n, n), align_corners=False)
    x = F.grid_sample(rgb, grid_in, mode="bilinear", padding_mode="zeros", align_corners=False)
    tgt = F.grid_sample(torch.cat([mask, nocs, valid], 1), grid_out, mode="nearest", padding_mode="zeros",
                        align_corners=False)
    m, o, v = tgt[:, :1], tgt[:, 1:4], tgt[:, 4:5]
    if aug is not None:
        # Colour jitter: brightness, contrast, saturation, per-channel gain, noise.
        br = 1 + (torch.rand((B, 1, 1, 1), generator=g) * 2 - 1) * aug.brightness
        ct = 1 + (torch.rand((B, 1, 1, 1), generator=g) * 2 - 1) * aug.contrast
        sat = 1 + (torch.rand((B, 1, 1, 1), generator=g) * 2 - 1) * aug.saturation
        gain = 1 + (torch.rand((B, 3, 1, 1), generator=g) * 2 - 1) * aug.channel_gain
        gray = x.mean(1, keepdim=True)
        x = gray + (x - gray) * sat
        mean = x.mean((1, 2, 3), keepdim=True)
        x = (x - mean) * ct + mean
        x = _light_jitter(x, m, aug, g)
        x = x * br * gain + torch.randn(x.shape, generator=g) * aug.noise_std
        x = x.clamp(0, 255)
    return {"rgb": x, "mask": m, "nocs": o, "valid": v * m}


def _light_jitter(x: torch.Tensor, m: torch.Tensor, aug: AugmentConfig, g: torch.Generator) -> torch.Tensor:
    """Shading field, highlights, tone and blur (``AugmentConfig``) of network crops x (B, 3, S, S) float
    in [0, 255], the object's mask m (B, 1, n, n) at the output resolution. Returns the new crops."""
    F = torch.nn.functional
    B, _, S, _ = x.shape
    if aug.shading > 0:
        f = F.interpolate(torch.rand((B, 1, 3, 3), generator=g) * 2 - 1, size=(S, S), mode="bilinear",
                          align_corners=True)
        x = x * (1 + aug.shading * torch.rand((B, 1, 1, 1), generator=g) * f).clamp(min=0.1)
    if aug.p_highlight > 0:
        on = torch.rand(B, generator=g) < aug.p_highlight
        mm = F.interpolate(m, size=(S, S), mode="nearest")[:, 0] > 0.5  # (B, S, S)
        w = torch.rand((B, S, S), generator=g) * mm
        flat = w.flatten(1).argmax(1)
        cy, cx = (flat // S).float(), (flat % S).float()
        sig = 1.5 + 4.5 * torch.rand(B, generator=g)
        amp = 160 * torch.rand(B, generator=g) * (on & mm.flatten(1).any(1)).float()
        ax = torch.arange(S, dtype=torch.float32)
        d2 = (ax.view(1, 1, S) - cx.view(B, 1, 1)) ** 2 + (ax.view(1, S, 1) - cy.view(B, 1, 1)) ** 2
        x = x + (amp.view(B, 1, 1) * torch.exp(-0.5 * d2 / sig.view(B, 1, 1) ** 2)).unsqueeze(1)
    if aug.gamma > 0:
        e = torch.exp((torch.rand((B, 1, 1, 1), generator=g) * 2 - 1) * aug.gamma)
        x = 255.0 * (x.clamp(0, 255) / 255.0) ** e
    if aug.p_blur > 0:
        on = torch.rand(B, generator=g) < aug.p_blur
        sig = 0.3 + (aug.blur_sigma - 0.3) * torch.rand(B, generator=g)
        r = max(1, int(math.ceil(2.5 * aug.blur_sigma)))
        t = torch.arange(-r, r + 1, dtype=torch.float32)
        k = torch.exp(-0.5 * (t.view(1, -1) / sig.view(B, 1)) ** 2)
        k = k / k.sum(1, keepdim=True)
        k = torch.where(on.view(B, 1), k, (t == 0).float().view(1, -1))  # (B, 2r + 1), identity when off
        kk = k.repeat_interleave(3, 0)  # (3B, 2r + 1): one kernel per channel
        y = F.pad(x.reshape(1, 3 * B, S, S), (r, r, r, r), mode="replicate")
        y = F.conv2d(y, kk.view(3 * B, 1, 1, -1), groups=3 * B)
        y = F.conv2d(y, kk.view(3 * B, 1, -1, 1), groups=3 * B)
        x = y.view(B, 3, S, S)
    return x
