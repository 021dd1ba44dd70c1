"""BOP's model-free onboarding layout: write, read and check onboarding sequences.

BOP (``docs/bop_datasets_format.md`` of bop_toolkit, BOP-H3 2024-) onboards an object without a CAD
model from videos stored in a dataset root as::

    ROOT/onboarding_static/obj_{id:06d}_up/     the object standing, filmed around
    ROOT/onboarding_static/obj_{id:06d}_down/   the same object resting on another face (its underside up)
    ROOT/onboarding_dynamic/obj_{id:06d}/       the object moved by hand

each a BOP scene folder: ``rgb/IIIIII.png`` (or ``.jpg``), ``mask_visib/IIIIII_GGGGGG.png`` (and
optionally ``mask/``, ``depth/``), ``scene_camera.json`` (``cam_K``; ``cam_R_w2c``/``cam_t_w2c`` mm, the
world of one sequence), ``scene_gt.json`` (``obj_id``, ``cam_R_m2c``, ``cam_t_m2c`` mm) and
``scene_gt_info.json``. A static sequence needs a camera pose for every image (nerfpose's world = the
board under the object); the up and down sequences have different worlds (the object was turned over
between them) and the same object id.

:func:`write_sequence` turns a captured, labelled scene (capture + label, or synth's ``train/000001``)
into a sequence; :func:`adopt_capture` moves a scene ``nerfpose capture`` has just written into place as
one (``capture --onboarding``; its masks come later, from ``nerfpose label`` run on the sequence); :func:`check_sequence` / :func:`check_layout` check names, keys and units;
:func:`read_onboarding` gives the sequences of one object. Bad input raises :class:`OnboardingError`
(an :class:`~nerfpose.errors.InputError`: exit status 2) naming the file and field.
"""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nerfpose.atomic import atomic_dir, replace_dir
from nerfpose.datasets import bop_io
from nerfpose.errors import InputError

STATIC = "onboarding_static"
DYNAMIC = "onboarding_dynamic"
SIDES = ("up", "down", "dynamic")
_STATIC_RE = re.compile(r"^obj_(\d{6})_(up|down)$")
_DYNAMIC_RE = re.compile(r"^obj_(\d{6})$")
_MASK_RE = re.compile(r"^(\d{6})_(\d{6})\.png$")
_IMAGE_SUFFIXES = (".png", ".jpg")

#: Camera-centre distances from the world origin (mm) a sequence's median must lie in: below it the
#: translations are most likely metres, above it not a table-top capture.
CAMERA_DISTANCE_MM = (20.0, 20000.0)


class OnboardingError(InputError):
    """An onboarding folder that is not BOP's layout (a name, a key, a unit, a missing sequence)."""


def sequence_dir(root: str | Path, obj_id: int, side: str) -> Path:
    """``ROOT/onboarding_static/obj_{id:06d}_{up|down}`` or ``ROOT/onboarding_dynamic/obj_{id:06d}``."""
    if side not in SIDES:
        raise OnboardingError(f"unknown onboarding side {side!r} (known: {', '.join(SIDES)})", field="side")
    _check_obj_id(obj_id)
    root = Path(root)
    if side == "dynamic":
        return root / DYNAMIC / f"obj_{obj_id:06d}"
    return root / STATIC / f"obj_{obj_id:06d}_{side}"


def _check_obj_id(obj_id: int) -> None:
    if isinstance(obj_id, bool) or not isinstance(obj_id, (int, np.integer)) or not 0 <= int(obj_id) <= 999999:
        raise OnboardingError(f"object id must be an integer 0..999999, got {obj_id!r}", field="obj_id")


def parse_sequence_name(path: str | Path) -> tuple[int, str]:
    """``(obj_id, side)`` of a sequence folder from its name and its parent's; OnboardingError otherwise."""
    path = Path(path)
    parent = path.parent.name
    if parent == STATIC:
        m = _STATIC_RE.match(path.name)
        if m:
            return int(m.group(1)), m.group(2)
        raise OnboardingError("a static onboarding folder is named obj_IIIIII_up or obj_IIIIII_down "
                              "(six-digit object id)", file=path)
    if parent == DYNAMIC:
        m = _DYNAMIC_RE.match(path.name)
        if m:
            return int(m.group(1)), "dynamic"
        raise OnboardingError("a dynamic onboarding folder is named obj_IIIIII (six-digit object id)", file=path)
    raise OnboardingError(f"not inside {STATIC}/ or {DYNAMIC}/ of a dataset root", file=path)


@dataclass
class Sequence:
    """One checked onboarding sequence.

    Attributes:
        path: the folder. obj_id, side: from its name (``up``, ``down``, ``dynamic``).
        im_ids: image ids (sorted) of ``rgb/``. size: (width, height) px of the images.
        cams: ``scene_camera.json`` {im_id: SceneCamera}.
        has_poses: every image has ``cam_R_w2c``/``cam_t_w2c``.
        gt_id: the index of the object's masks (``IIIIII_GGGGGG.png``; 0 in the sequences written here).
        has_masks: every image has a mask (``mask_visib/``, else ``mask/``) of ``gt_id``.
        has_gt: ``scene_gt.json`` is present (object poses, checked against the object id).
    """

    path: Path
    obj_id: int
    side: str
    im_ids: list[int]
    size: tuple[int, int]
    cams: dict[int, bop_io.SceneCamera]
    has_poses: bool
    gt_id: int = 0
    has_masks: bool = True
    has_gt: bool = False
    warnings: list[str] = field(default_factory=list)


def _images(path: Path) -> dict[int, Path]:
    rgb = path / "rgb"
    files = sorted(f for f in rgb.glob("*") if f.suffix.lower() in _IMAGE_SUFFIXES) if rgb.is_dir() else []
    if not files:
        raise OnboardingError("no images (rgb/IIIIII.png or .jpg)", file=rgb)
    out = {}
    for f in files:
        if not re.fullmatch(r"\d{6}", f.stem):
            raise OnboardingError("image name is not a six-digit image id (IIIIII.png)", file=f)
        out[int(f.stem)] = f
    return out


def _image_size(path: Path) -> tuple[int, int]:
    from PIL import Image

    try:
        with Image.open(path) as im:
            return im.size
    except OSError as e:
        raise OnboardingError(f"cannot read image: {e}", file=path) from None


def _pixels(path: Path) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(path) as im:
            a = np.asarray(im)
    except OSError as e:
        raise OnboardingError(f"cannot read mask: {e}", file=path) from None
    return a[..., 0] if a.ndim == 3 else a


def _ids(ids) -> str:
    ids = [int(i) for i in ids]
    return ", ".join(str(i) for i in ids[:10]) + (f", ... ({len(ids)} in all)" if len(ids) > 10 else "")


def check_sequence(path: str | Path, obj_id: int | None = None, require_poses: bool | None = None,
                   require_masks: bool = True, gt_id: int = 0, check_pixels: bool = True) -> Sequence:
    """Check one sequence folder against BOP's layout and return what it holds.

    Checked: the folder's name (its object id equals ``obj_id`` when given), images named by
    six-digit ids, ``scene_camera.json`` with ``cam_K`` for every image and (static sequences, or
    ``require_poses``) ``cam_R_w2c``/``cam_t_w2c`` for every image, rotations orthonormal,
    translations in mm (the median camera distance from the world origin within
    :data:`CAMERA_DISTANCE_MM`), masks named ``IIIIII_GGGGGG.png`` of existing images, of the image size
    and binary (0/255; ``check_pixels``), one per image when ``require_masks``, ``scene_gt.json``
    (when present) keyed by image ids, its ``obj_id`` the folder's, rotations orthonormal.

    Raises:
        OnboardingError: the first problem, naming the file and field.
    """
    path = Path(path)
    if not path.is_dir():
        raise OnboardingError("no such onboarding sequence folder", file=path)
    oid, side = parse_sequence_name(path)
    if obj_id is not None and oid != int(obj_id):
        raise OnboardingError(f"folder is for object {oid}, expected object {int(obj_id)}", file=path)
    if require_poses is None:
        require_poses = side != "dynamic"
    return _check(path, oid, side, require_poses, require_masks, gt_id, check_pixels)


def _check(path: Path, oid: int, side: str, require_poses: bool, require_masks: bool, gt_id: int,
           check_pixels: bool) -> Sequence:
    images = _images(path)
    size = _image_size(next(iter(images.values())))
    cam_path = path / "scene_camera.json"
    if not cam_path.is_file():
        raise OnboardingError("missing scene_camera.json (cam_K, cam_R_w2c, cam_t_w2c)", file=cam_path)
    cams = bop_io.load_scene_camera(cam_path)
    no_cam = [i for i in images if i not in cams]
    if no_cam:
        raise OnboardingError(f"no camera (cam_K) for images {_ids(no_cam)}", file=cam_path, field="cam_K")
    extra = [i for i in cams if i not in images]
    no_pose = [i for i in images if cams[i].cam_from_world is None]
    if no_pose and require_poses:
        raise OnboardingError(f"missing camera poses (cam_R_w2c/cam_t_w2c) for images {_ids(no_pose)}",
                              file=cam_path, field="cam_R_w2c",
                              hint="a static onboarding sequence needs every camera pose (nerfpose capture)")
    for i in images:
        K = cams[i].K
        if not (K[0, 0] > 1 and K[1, 1] > 1 and K[2, 2] == 1 and K[2, 0] == 0 and K[2, 1] == 0):
            raise OnboardingError(f"image {i}: cam_K is not a pinhole matrix in px [[fx,0,cx],[0,fy,cy],[0,0,1]]",
                                  file=cam_path, field=f"{i}/cam_K")
        R = cams[i].R_cam_from_world
        if R is not None and not (np.allclose(R @ R.T, np.eye(3), atol=1e-4) and np.linalg.det(R) > 0):
            raise OnboardingError(f"image {i}: cam_R_w2c is not a rotation", file=cam_path, field=f"{i}/cam_R_w2c")
    posed = [cams[i].cam_from_world for i in images if cams[i].cam_from_world is not None]
    if posed:
        dist = float(np.median([np.linalg.norm(T[:3, :3].T @ T[:3, 3]) for T in posed]))
        lo, hi = CAMERA_DISTANCE_MM
        if not lo <= dist <= hi:
            unit = " (metres? BOP's translations are mm)" if dist < lo else ""
            raise OnboardingError(f"median camera distance from the world origin is {dist:.3g}, outside "
                                  f"{lo:g}..{hi:g} mm{unit}", file=cam_path, field="cam_t_w2c")
    masks_dir = path / "mask_visib" if (path / "mask_visib").is_dir() else path / "mask"
    have = set()
    if masks_dir.is_dir():
        for f in sorted(masks_dir.iterdir()):
            m = _MASK_RE.match(f.name)
            if not m:
                raise OnboardingError("mask name is not IIIIII_GGGGGG.png (image id, GT index)", file=f)
            im_id, g = int(m.group(1)), int(m.group(2))
            if im_id not in images:
                raise OnboardingError(f"mask of image {im_id}, which has no rgb/ image", file=f)
            if g == gt_id:
                have.add(im_id)
                if check_pixels:
                    a = _pixels(f)
                    if (a.shape[1], a.shape[0]) != size:
                        raise OnboardingError(f"mask size {a.shape[1]}x{a.shape[0]} differs from the images' "
                                              f"{size[0]}x{size[1]}", file=f)
                    if not np.isin(np.unique(a), (0, 255)).all():
                        raise OnboardingError("mask is not binary (0 / 255)", file=f)
    no_mask = [i for i in images if i not in have]
    if no_mask and require_masks:
        raise OnboardingError(f"no mask (mask_visib/IIIIII_{gt_id:06d}.png) for images {_ids(no_mask)}",
                              file=path / "mask_visib", hint="run `nerfpose label` on the sequence")
    gt_path = path / "scene_gt.json"
    has_gt = gt_path.is_file()
    if has_gt:
        gts = bop_io.load_scene_gt(gt_path)
        for i, lst in gts.items():
            if i not in images:
                raise OnboardingError(f"GT of image {i}, which has no rgb/ image", file=gt_path, field=str(i))
            for k, g in enumerate(lst):
                if g.obj_id != oid:
                    raise OnboardingError(f"obj_id {g.obj_id} in the onboarding sequence of object {oid}",
                                          file=gt_path, field=f"{i}/{k}/obj_id")
                if not (np.allclose(g.R @ g.R.T, np.eye(3), atol=1e-4) and np.linalg.det(g.R) > 0):
                    raise OnboardingError("cam_R_m2c is not a rotation", file=gt_path, field=f"{i}/{k}/cam_R_m2c")
    seq = Sequence(path=path, obj_id=oid, side=side, im_ids=sorted(images), size=size, cams=cams,
                   has_poses=not no_pose, gt_id=gt_id, has_masks=not no_mask, has_gt=has_gt)
    if extra:
        seq.warnings.append(f"scene_camera.json has cameras of images without rgb/: {_ids(extra)}")
    return seq


@dataclass
class Onboarding:
    """The onboarding sequences of one object (``down`` and ``dynamic`` may be None)."""

    obj_id: int
    up: Sequence | None
    down: Sequence | None = None
    dynamic: Sequence | None = None

    @property
    def static(self) -> list[Sequence]:
        return [s for s in (self.up, self.down) if s is not None]


def read_onboarding(root: str | Path, obj_id: int, require_masks: bool = True,
                    check_pixels: bool = True) -> Onboarding:
    """The checked sequences of object ``obj_id`` under dataset root ``root``.

    Raises:
        OnboardingError: no sequence of the object; a ``_down`` without its ``_up``; any sequence
            failing :func:`check_sequence`; up and down images of different sizes.
    """
    _check_obj_id(obj_id)
    root = Path(root)
    up_dir, down_dir, dyn_dir = (sequence_dir(root, obj_id, s) for s in SIDES)
    if down_dir.is_dir() and not up_dir.is_dir():
        raise OnboardingError(f"{down_dir.name} has no {up_dir.name} beside it (the down capture is registered "
                              "to the up capture's frame)", file=down_dir)
    if not up_dir.is_dir() and not dyn_dir.is_dir():
        found = sorted(p.name for d in (root / STATIC, root / DYNAMIC) if d.is_dir() for p in d.iterdir())
        raise OnboardingError(f"no onboarding sequence of object {obj_id} (found: {', '.join(found) or 'none'})",
                              file=up_dir)
    kw = dict(obj_id=obj_id, require_masks=require_masks, check_pixels=check_pixels)
    up = check_sequence(up_dir, **kw) if up_dir.is_dir() else None
    down = check_sequence(down_dir, **kw) if down_dir.is_dir() else None
    dyn = check_sequence(dyn_dir, **kw) if dyn_dir.is_dir() else None
    if up is not None and down is not None and up.size != down.size:
        raise OnboardingError(f"down images are {down.size[0]}x{down.size[1]}, up images {up.size[0]}x{up.size[1]} "
                              "(one camera for both)", file=down_dir / "rgb")
    return Onboarding(obj_id, up, down, dyn)


def check_layout(root: str | Path, check_pixels: bool = True) -> list[Sequence]:
    """Check every sequence under ``root``'s onboarding folders (names, keys, units; every ``_down``
    beside its ``_up``). Returns them; OnboardingError on the first problem."""
    root = Path(root)
    seqs = []
    if not (root / STATIC).is_dir() and not (root / DYNAMIC).is_dir():
        raise OnboardingError(f"no {STATIC}/ or {DYNAMIC}/ folder", file=root)
    for sub in (STATIC, DYNAMIC):
        d = root / sub
        if not d.is_dir():
            continue
        for p in sorted(d.iterdir()):
            if p.name.startswith("."):
                continue
            oid, side = parse_sequence_name(p)
            if side == "down" and not sequence_dir(root, oid, "up").is_dir():
                raise OnboardingError(f"{p.name} has no obj_{oid:06d}_up beside it", file=p)
            seqs.append(check_sequence(p, check_pixels=check_pixels))
    return seqs


def write_sequence(root: str | Path, obj_id: int, side: str, scene_dir: str | Path, gt_id: int = 0,
                   overwrite: bool = False, with_gt: bool = True) -> Path:
    """Write a captured, labelled BOP scene as the onboarding sequence ``side`` of object ``obj_id``.

    Copies ``rgb/`` (all images), the object's masks ``mask_visib/`` and ``mask/``
    (``IIIIII_{gt_id}.png`` -> ``IIIIII_000000.png``), ``depth/`` when present, ``scene_camera.json``
    (as it is), and with ``with_gt`` the object's entry ``gt_id`` of ``scene_gt.json`` /
    ``scene_gt_info.json`` when present (``obj_id`` rewritten to ``obj_id``). The folder is built under
    a temporary name and renamed into place, then checked with :func:`check_sequence`.

    Raises:
        OnboardingError: the target exists (without ``overwrite``), or the scene lacks what the
            sequence needs (images, cameras, static: camera poses; masks).
    """
    scene_dir = Path(scene_dir)
    out = sequence_dir(root, obj_id, side)
    if out.exists() and not overwrite:
        raise OnboardingError("onboarding sequence exists", file=out, hint="pass --overwrite to replace it")
    images = _images(scene_dir)
    cam_path = scene_dir / "scene_camera.json"
    if not cam_path.is_file():
        raise OnboardingError("missing scene_camera.json", file=cam_path, hint="run `nerfpose capture` first")
    cams = bop_io.load_scene_camera(cam_path)
    if side != "dynamic":
        no_pose = [i for i in images if i not in cams or cams[i].cam_from_world is None]
        if no_pose:
            raise OnboardingError(f"missing camera poses (cam_R_w2c/cam_t_w2c) for images {_ids(no_pose)}",
                                  file=cam_path, field="cam_R_w2c")
    tag = f"_{gt_id:06d}.png"
    with atomic_dir(out) as tmp:
        (tmp / "rgb").mkdir()
        for f in images.values():
            shutil.copy2(f, tmp / "rgb" / f.name)
        for sub in ("mask_visib", "mask"):
            src = scene_dir / sub
            if not src.is_dir():
                continue
            (tmp / sub).mkdir()
            for f in sorted(src.glob("*" + tag)):
                if int(f.name[:6]) in images:
                    shutil.copy2(f, tmp / sub / f"{f.name[:6]}_000000.png")
        if (scene_dir / "depth").is_dir():
            shutil.copytree(scene_dir / "depth", tmp / "depth")
        bop_io.save_scene_camera(tmp / "scene_camera.json", {i: cams[i] for i in images if i in cams})
        if with_gt and (scene_dir / "scene_gt.json").is_file():
            gts = bop_io.load_scene_gt(scene_dir / "scene_gt.json")
            bop_io.save_scene_gt(tmp / "scene_gt.json", {
                i: [bop_io.GtInstance(int(obj_id), lst[gt_id].R, lst[gt_id].t)]
                for i, lst in gts.items() if i in images and gt_id < len(lst)})
        if with_gt and (scene_dir / "scene_gt_info.json").is_file():
            infos = bop_io.load_scene_gt_info(scene_dir / "scene_gt_info.json")
            bop_io.save_scene_gt_info(tmp / "scene_gt_info.json", {
                i: [lst[gt_id]] for i, lst in infos.items() if i in images and gt_id < len(lst)})
        _check(tmp, int(obj_id), side, require_poses=side != "dynamic", require_masks=True, gt_id=0,
               check_pixels=True)  # before the rename: a bad scene leaves nothing behind
    return out


def adopt_capture(root: str | Path, obj_id: int, side: str, scene_dir: str | Path, overwrite: bool = False) -> Path:
    """Move a scene that ``nerfpose capture`` has just written into place as the onboarding sequence
    ``side`` of object ``obj_id`` (``capture --onboarding``).

    ``scene_dir`` (capture's output: ``rgb/``, ``scene_camera.json`` with the cameras in mm, board world,
    and capture's own ``capture_report.json`` / ``preview.png`` / ``transforms.json``, kept so that
    ``nerfpose label`` finds the board) is renamed, whole, onto the sequence's folder; it should sit on
    the same file system (beside the target). Masks are not needed yet: ``nerfpose label SEQ`` adds
    ``mask/`` and ``mask_visib/`` in place, after which :func:`check_sequence` passes in full. Checked
    before the move as :func:`check_sequence` checks (names, cam_K, static: every camera pose, mm),
    masks excepted; on any problem nothing is moved.

    Raises:
        OnboardingError: the target exists (without ``overwrite``), or the scene fails the check.
    """
    scene_dir = Path(scene_dir)
    out = sequence_dir(root, obj_id, side)
    if out.exists() and not overwrite:
        raise OnboardingError("onboarding sequence exists", file=out, hint="pass --overwrite to replace it")
    _check(scene_dir, int(obj_id), side, require_poses=side != "dynamic", require_masks=False, gt_id=0,
           check_pixels=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    replace_dir(scene_dir, out)
    return out
