"""Seeded synthetic captures with exact ground truth: an object on a ChArUco board, filmed by a person.

``make_capture(out_dir, SynthConfig(...))`` renders (CPU, deterministic for a seed) a textured object
standing on a printed ChArUco board (OpenCV's own board image of ``board.yaml``) lying on a wooden
table, from a camera trajectory (``hemisphere`` spiral, ``turntable`` ring, ``handheld`` path with roll
and distance jitter), with a moving light, exposure changes, sensor noise, optional motion blur and lens
distortion, and writes::

    OUT/capture/frames/000000.png ...   what a real capture has (distorted when distortion is asked)
    OUT/capture/board.yaml              the board (nerfpose.capture.board schema)
    OUT/capture/camera.json             {"cam_K": 9 floats, "dist": [k1, k2, p1, p2, k3], "width", "height"}
    OUT/gt/                             a BOP dataset root (dataset name "gt" under datasets-root OUT)
      camera.json                       cx, cy, fx, fy, width, height, depth_scale
      models/obj_000001.ply             mm, vertex colours (and models_info.json with symmetries)
      models_eval/obj_000001.ply        the same mesh
      train/000001/                     the capture frames (im_id = frame index)
      test/000001/                      held-out views: other viewpoints, occluders, other lighting
        rgb/IIIIII.png                  undistorted pinhole images (cam_K)
        depth/IIIIII.png                uint16, x depth_scale = Z in mm of the whole scene, 0 = none
        mask/IIIIII_000000.png          full silhouette of the object inside the image
        mask_visib/IIIIII_000000.png    its visible part (BOP19 rule, 15 mm tolerance on depth)
        nocs/IIIIII_000000.png          uint16 RGB = normalised model coordinates (see NOCS below)
        scene_camera.json               cam_K, depth_scale, cam_R_w2c, cam_t_w2c (world = board, mm)
        scene_gt.json                   obj_id 1, cam_R_m2c, cam_t_m2c (= cam_from_world @ board_from_obj)
        scene_gt_info.json              as BOP's calc_gt_info (3x canvas for px_count_all)
      test_targets_bop19.json           test images with inst_count = 1 where visib_fract >= 0.1
      synth_info.json                   board_from_obj (4x4 mm), rest (flip, up_obj), object (a mesh: file name + SHA-256), config, seed, NOCS mapping

World = board frame (OpenCV's: origin at the top-left of the pattern, x right, y down, z into the
table); the object stands on it, occupying z in [-height, 0], near the board centre with a seeded yaw
(with ``flip``: resting on another face, a stable pose of :func:`flipped_rest`, the same model frame).

NOCS: ``nocs = (xyz_obj - nocs_min_mm) / nocs_scale_mm`` per axis, where ``nocs_min_mm`` = models_info's
(min_x, min_y, min_z) and ``nocs_scale_mm`` = max(size_x, size_y, size_z); so nocs is in [0, 1]. Stored as
``uint16 = round(nocs * 65535)`` with R, G, B = x, y, z (``cv2.imread`` returns B, G, R = z, y, x), on
mask_visib pixels only (0 elsewhere; read it together with mask_visib). The mapping is also in
synth_info.json (``nocs``).

Renderers (``SynthConfig.renderer``): ``basic`` (:mod:`nerfpose.synth.scene`) or ``pbr``
(:mod:`nerfpose.synth.pbr`: Mitsuba 3 path tracing of the same scene in a room, with the room's
walls in the GT depth); the trajectory, object, board, lights, occluders and GT are shared.

Ground truth is rendered with :class:`nerfpose.render.MeshRenderer` at OpenCV pixel centres from the
very vertices written to ``models/obj_000001.ply`` (float32) and the very poses written to
``scene_gt.json``; rendering them again gives the masks exactly.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from nerfpose.atomic import atomic_dir
from nerfpose.capture.board import BoardSpec, save_board
from nerfpose.datasets import bop_io
from nerfpose.errors import InputError
from nerfpose.geometry import invert_T, look_at, make_T
from nerfpose.synth.objects import KNOWN_OBJECTS, SynthObject, get_object, mesh_diameter
from nerfpose.synth.scene import (
    Foreground,
    Light,
    RayCaster,
    linear_to_srgb,
    plane_hits,
    render_colour,
)

log = logging.getLogger(__name__)

TRAJECTORIES = ("hemisphere", "turntable", "handheld", "handheld_far")
SCENE_ID = 1
OBJ_ID = 1
VISIB_DELTA_MM = 15.0
DEFAULT_DISTORTION = (-0.12, 0.06, 0.0008, -0.0005, 0.0)
_SPLIT_CODE = {"train": 0, "test": 1}
RENDERERS = ("basic", "pbr")


@dataclass
class SynthConfig:
    """One synthetic capture.

    Attributes:
        object: a procedural object name (``blob``, ``box``, ``cylinder``, ``dark``, ``thin``) or a mesh
            file (OBJ with a UV texture, PLY with vertex colours; a folder takes its first .obj/.ply).
        mesh_units: the mesh file's unit (``mm``, ``cm``, ``m``).
        material: the object's surface for the pbr renderer, one of ``nerfpose.synth.pbr.MATERIALS``
            (None: the object's own; a mesh file's is ``plastic``). The basic renderer ignores it.
        mesh_up: the mesh file's axis pointing up when the object rests on the board (``+z`` ...).
        frames: capture (train) frames. test_frames: held-out test views.
        trajectory: ``hemisphere`` | ``turntable`` | ``handheld`` | ``handheld_far`` (the capture's camera
            path; ``handheld_far``: held farther and lower, the whole board in view with small, strongly
            foreshortened markers, see :func:`handheld_far_trajectory`).
        width, height: image size (px).
        board: the board (default ``BoardSpec()``: 7x5 squares of 40 mm, 20 mm markers, DICT_6X6_250).
        occluders: random textured boxes/cylinders per test view (between camera and object, or beside).
        seed: everything random derives from it (same seed -> byte-identical files).
        distortion: False (pinhole frames), True (DEFAULT_DISTORTION) or [k1, k2, p1, p2, k3].
        blur_px: largest motion-blur length (px) of the capture frames (0: none).
        noise: sensor noise scale (0: none; 1: about 1.5 grey levels plus shot noise).
        shadows: cast hard shadows of the object and occluders.
        focal: focal length as a multiple of the image width.
        depth_scale: mm per unit of the depth PNGs.
        object_yaw_deg: yaw of the object on the board (None: drawn from the seed).
        renderer: ``basic`` (:mod:`nerfpose.synth.scene`: ray cast, Lambertian, hard shadows) or ``pbr``
            (:mod:`nerfpose.synth.pbr`: Mitsuba 3 path tracing; needs ``nerfpose[pbr]``). The same scene and GT.
        spp: pbr samples per pixel. pbr_variant: ``auto`` | ``llvm_ad_rgb`` | ``scalar_rgb``.
        threads: pbr render threads (1: byte-identical output per seed and variant).
        jpeg_quality: 0 (PNG pixels as rendered) or 1..100: the frames go through JPEG at that quality.
        elevation_deg: (low, high) camera elevations (deg) of the ``hemisphere`` path (its spiral
            climbs from low to high) and of the test views (None: the path's own, 15-75 deg).
        flip: the object rests on another face (the "down" capture of BOP's static onboarding): the
            stable resting pose of :func:`flipped_rest` (the one whose up direction is farthest from the
            object's own), the lowest point on the board, a yaw and offset drawn from another stream than
            the upright capture's. The model frame (``models/obj_000001.ply``) is the same as the upright
            capture's, so ``board_from_obj`` of the two captures' ``synth_info.json`` grade a merge.
    """

    object: str = "blob"
    mesh_units: str = "mm"
    mesh_up: str = "+z"
    material: str | None = None
    frames: int = 150
    test_frames: int = 50
    trajectory: str = "hemisphere"
    width: int = 640
    height: int = 480
    board: BoardSpec | None = None
    occluders: int = 0
    seed: int = 0
    distortion: bool | tuple | list = False
    blur_px: float = 0.0
    noise: float = 1.0
    shadows: bool = True
    focal: float = 0.9
    depth_scale: float = 0.1
    object_yaw_deg: float | None = None
    renderer: str = "basic"
    spp: int = 16
    pbr_variant: str = "auto"
    threads: int = 1
    jpeg_quality: int = 0
    elevation_deg: tuple[float, float] | None = None
    flip: bool = False

    def check(self) -> None:
        """Raise :class:`InputError` on a bad field."""
        def bad(msg: str, fld: str) -> InputError:
            return InputError(msg, field=fld)

        for k in ("frames", "test_frames", "width", "height", "occluders", "seed", "spp", "threads", "jpeg_quality"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise bad(f"must be an integer, got {v!r}", k)
        if self.frames < 1:
            raise bad(f"must be >= 1, got {self.frames}", "frames")
        if self.test_frames < 0:
            raise bad(f"must be >= 0, got {self.test_frames}", "test_frames")
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise bad(f"image size must be 16..8192 px, got {self.width}x{self.height}", "size")
        if self.occluders < 0 or self.occluders > 20:
            raise bad(f"must be 0..20, got {self.occluders}", "occluders")
        if self.seed < 0:
            raise bad(f"must be >= 0, got {self.seed}", "seed")
        if self.renderer not in RENDERERS:
            raise bad(f"unknown renderer {self.renderer!r}; known: {', '.join(RENDERERS)}", "renderer")
        if not 1 <= self.spp <= 65536 or not 1 <= self.threads <= 1024:
            raise bad("spp must be 1..65536 and threads 1..1024", "spp" if self.spp < 1 or self.spp > 65536 else "threads")
        if not 0 <= self.jpeg_quality <= 100:
            raise bad(f"must be 0 (off) .. 100, got {self.jpeg_quality}", "jpeg_quality")
        if self.material is not None:
            from nerfpose.synth.pbr import MATERIALS

            if self.material not in MATERIALS:
                raise bad(f"unknown material {self.material!r}; known: {', '.join(MATERIALS)}", "material")
        if self.trajectory not in TRAJECTORIES:
            raise bad(f"unknown trajectory {self.trajectory!r}; known: {', '.join(TRAJECTORIES)}", "trajectory")
        for k in ("blur_px", "noise", "focal", "depth_scale"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise bad(f"must be a non-negative number, got {v!r}", k)
        if self.focal <= 0.1 or self.depth_scale <= 0:
            raise bad("focal must be > 0.1 and depth_scale > 0", "focal" if self.focal <= 0.1 else "depth_scale")
        e = self.elevation_deg
        if e is not None and (len(e) != 2 or not 5 <= float(e[0]) <= float(e[1]) <= 85):
            raise bad(f"must be (low, high) with 5 <= low <= high <= 85 deg, got {e!r}", "elevation_deg")
        d = self.distortion
        if not isinstance(self.flip, bool):
            raise bad(f"must be true or false, got {self.flip!r}", "flip")
        if not isinstance(d, bool):
            arr = np.asarray(d, dtype=float) if isinstance(d, (list, tuple)) else None
            if arr is None or arr.shape != (5,) or not np.all(np.isfinite(arr)):
                raise bad("must be true/false or 5 numbers [k1, k2, p1, p2, k3]", "distortion")

    def dist_coeffs(self) -> np.ndarray:
        if self.distortion is True:
            return np.asarray(DEFAULT_DISTORTION, dtype=np.float64)
        if self.distortion is False:
            return np.zeros(5)
        return np.asarray(self.distortion, dtype=np.float64)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["board"] = (self.board or BoardSpec()).to_dict()
        d["distortion"] = [float(x) for x in self.dist_coeffs()]
        return d


@dataclass
class SynthResult:
    """Paths of what :func:`make_capture` wrote (all under ``root``)."""

    root: Path
    capture_dir: Path
    gt_dir: Path
    train_scene: Path
    test_scene: Path
    frames: list[Path] = field(default_factory=list)
    info_path: Path | None = None
    info: dict = field(default_factory=dict)


# --------------------------------------------------------------------------------------------------
# Camera, placement, trajectories


def camera_K(cfg: SynthConfig) -> np.ndarray:
    """The pinhole K (3, 3) of a capture (depends only on the image size and ``focal``)."""
    W, H = cfg.width, cfg.height
    f = cfg.focal * W
    return np.array([[f, 0.0, (W - 1) / 2.0 + 0.011 * W], [0.0, f * 1.002, (H - 1) / 2.0 - 0.009 * H], [0.0, 0.0, 1.0]])


def board_from_obj_pose(obj: SynthObject, board: BoardSpec, rng: np.random.Generator,
                        yaw_deg: float | None = None) -> np.ndarray:
    """``board_from_obj`` (4, 4): the object resting on the board (its ``up_obj`` along board -z) near the
    board centre, rotated by a yaw about the vertical."""
    from nerfpose.geometry import axis_angle_to_R

    up = obj.up_obj / np.linalg.norm(obj.up_obj)
    # rotation taking up_obj to -z (board up)
    target = np.array([0.0, 0.0, -1.0])
    v = np.cross(up, target)
    c = float(np.dot(up, target))
    if np.linalg.norm(v) < 1e-9:
        R_align = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        R_align = axis_angle_to_R(v, np.arccos(np.clip(c, -1, 1)))
    yaw = np.radians(rng.uniform(0, 360) if yaw_deg is None else yaw_deg)
    R = axis_angle_to_R(np.array([0.0, 0.0, 1.0]), yaw) @ R_align
    verts_b = obj.vertices @ R.T
    offset = rng.uniform(-8, 8, 2) if yaw_deg is None else np.zeros(2)
    # model origin (bounding-box centre) above the board centre; lowest point on the plane z = 0
    t = np.array([board.centre_mm[0] + offset[0], board.centre_mm[1] + offset[1], -verts_b[:, 2].max()])
    return make_T(R, t)


#: A stable pose of :func:`flipped_rest` must catch at least this share of random drops.
FLIP_MIN_PROBABILITY = 0.05


def flipped_rest(obj: SynthObject) -> tuple[np.ndarray, float, list[dict]]:
    """The up direction (3,) in the model frame of the object resting on another face, its probability,
    and every stable pose considered.

    Stable poses are those of the object dropped on a plane (``trimesh.poses.compute_stable_poses``:
    faces of the convex hull that the centre of mass projects into, with the share of random drop
    orientations that end on each); the mesh's own centre of mass where it is a closed volume, else
    the hull's. Chosen: among the poses with probability >= :data:`FLIP_MIN_PROBABILITY`, the one whose
    up direction makes the largest angle with ``obj.up_obj`` (upside down where that is stable, on its
    side otherwise; ties: the more probable). Deterministic (no sampling: ``sigma = 0``)."""
    from trimesh import poses

    mesh = obj.trimesh()
    hull = mesh.convex_hull
    com = mesh.center_mass if mesh.is_volume else hull.center_mass
    Ts, probs = poses.compute_stable_poses(hull, center_mass=com, sigma=0.0, n_samples=1)
    up0 = obj.up_obj / np.linalg.norm(obj.up_obj)
    cands = []
    for T, p in zip(Ts, probs):
        up = T[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # the model direction that the rest pose points up
        ang = float(np.degrees(np.arccos(np.clip(up @ up0, -1.0, 1.0))))
        cands.append({"up_obj": [float(x) for x in up], "probability": float(p), "angle_deg": ang})
    ok = [c for c in cands if c["probability"] >= FLIP_MIN_PROBABILITY and c["angle_deg"] > 30.0]
    if not ok:
        raise InputError(f"object {obj.name!r} has no stable resting pose on another face (stable poses: "
                         + ", ".join(f"{c['angle_deg']:.0f} deg p={c['probability']:.2f}" for c in cands) + ")",
                         field="flip")
    best = max(ok, key=lambda c: (round(c["angle_deg"], 1), c["probability"]))
    return np.asarray(best["up_obj"]), best["probability"], cands


def _smooth(rng: np.random.Generator, n: int, k: int = 3, cycles: tuple[float, float] = (0.5, 3.0)) -> np.ndarray:
    """A smooth random signal over n frames, roughly in [-1, 1]."""
    s = np.linspace(0, 1, n)
    f = rng.uniform(*cycles, k)
    ph = rng.uniform(0, 2 * np.pi, k)
    a = rng.uniform(0.5, 1.0, k)
    out = (a[:, None] * np.sin(2 * np.pi * f[:, None] * s[None] + ph[:, None])).sum(0)
    return out / a.sum()


def _cam_pose(target: np.ndarray, az: float, el: float, dist: float, roll: float) -> np.ndarray:
    """``cam_from_world`` of a camera at azimuth/elevation (rad) and distance (mm) around ``target``,
    looking at it, rolled by ``roll`` (rad) about its optical axis. Board up is -z."""
    from nerfpose.geometry import axis_angle_to_R

    eye = target + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
    T = look_at(eye, target, up=(0.0, 0.0, -1.0))
    Rr = axis_angle_to_R(np.array([0.0, 0.0, 1.0]), roll)
    T[:3, :] = Rr @ T[:3, :]
    return T


def base_distance(obj: SynthObject, board: BoardSpec, cfg: SynthConfig) -> float:
    """Typical camera distance (mm): the object fills about a quarter of the width, the board stays in view."""
    diam = float(np.linalg.norm(obj.size_xyz))
    bw, bh = board.size_mm
    return max(2.6 * diam * 0.9 / cfg.focal, 0.95 * np.hypot(bw, bh) * 0.9 / cfg.focal, 150.0)


def handheld_far_trajectory(n: int, board: BoardSpec, K: np.ndarray, size: tuple[int, int],
                            rng: np.random.Generator) -> np.ndarray:
    """(n, 4, 4) ``cam_from_world`` of a hand-held walk part way round the board, held low and far.

    The camera aims near the board centre from 20-48 deg above the table (strong foreshortening), at the
    distance where the pattern's image spans 40-65 % of the image's limiting side (about 12-25 px
    markers, half that across the foreshortened direction, at 640x480 and the default board; the same
    framing at other sizes), with a person's hand on it: a slow sway of the position (~15 mm) and the
    distance, a rolling wrist (~10 deg) and a per-frame tremor (1.5 mm, 0.3 deg). Every frame keeps the
    whole pattern inside the image with a margin of 4 % of the width (the camera backs off until it does).

    Args:
        board: the board (its pattern's outline is framed); K: (3, 3) pinhole intrinsics; size: (W, H) px.
    """
    from nerfpose.geometry import axis_angle_to_R

    W, H = size
    s = np.linspace(0, 1, n) if n > 1 else np.zeros(1)
    bw, bh = board.size_mm
    outline = np.array([[0.0, 0.0, 0.0], [bw, 0.0, 0.0], [bw, bh, 0.0], [0.0, bh, 0.0]])
    centre = board.centre_mm
    az = rng.uniform(0, 2 * np.pi) + 1.4 * np.pi * (s + 0.04 * _smooth(rng, n, cycles=(2, 6)))
    el = np.radians(34 + 14 * _smooth(rng, n, cycles=(1, 3)))
    fill = 0.525 + 0.125 * _smooth(rng, n, cycles=(1, 4))
    roll = np.radians(10.0) * _smooth(rng, n, cycles=(1, 4))
    aim = centre + np.stack([0.06 * bw * _smooth(rng, n, cycles=(1, 3)), 0.06 * bh * _smooth(rng, n, cycles=(1, 3)),
                             np.zeros(n)], -1)
    sway = 15.0 * np.stack([_smooth(rng, n, cycles=(1, 5)) for _ in range(3)], -1)
    tremor_t = rng.normal(0, 1.5, (n, 3))
    tremor_r = np.radians(0.3) * rng.normal(size=(n, 3))
    margin = 0.04 * W
    out = []

    def extent(T):
        p = outline @ T[:3, :3].T + T[:3, 3]
        if np.any(p[:, 2] <= 1.0):
            return None
        uv = (p @ K.T)[:, :2] / (p @ K.T)[:, 2:3]
        return uv

    for i in range(n):
        def pose(d, i=i):
            T = _cam_pose(aim[i], az[i], el[i], d, roll[i])
            T[:3, 3] -= T[:3, :3] @ (sway[i] + tremor_t[i])
            T[:3, :] = axis_angle_to_R(tremor_r[i], float(np.linalg.norm(tremor_r[i]))) @ T[:3, :] \
                if np.linalg.norm(tremor_r[i]) > 0 else T[:3, :]
            return T

        d = float(np.hypot(bw, bh)) * K[0, 0] / min(W, H)
        for _ in range(3):  # the pattern's image spans `fill` of the limiting side (1/d scaling, refined)
            uv = extent(pose(d))
            if uv is None:
                d *= 1.5
                continue
            span = max((uv[:, 0].max() - uv[:, 0].min()) / W, (uv[:, 1].max() - uv[:, 1].min()) / H)
            d *= span / fill[i]
        for _ in range(60):  # then back off until the whole pattern is inside, with the margin
            uv = extent(pose(d))
            if uv is not None and uv.min() >= margin and uv[:, 0].max() <= W - 1 - margin \
                    and uv[:, 1].max() <= H - 1 - margin:
                break
            d *= 1.04
        out.append(pose(d))
    return np.stack(out)


def make_trajectory(kind: str, n: int, target: np.ndarray, d0: float, rng: np.random.Generator,
                    elevation_deg: tuple[float, float] | None = None, board: BoardSpec | None = None,
                    K: np.ndarray | None = None, size: tuple[int, int] | None = None) -> np.ndarray:
    """(n, 4, 4) ``cam_from_world`` of a capture path around ``target`` (world, mm).

    ``elevation_deg``: the hemisphere spiral's (low, high) elevations (default 15-75). ``board``, ``K``
    and ``size`` (W, H) are needed by ``handheld_far`` only (it frames the board)."""
    s = np.linspace(0, 1, n) if n > 1 else np.zeros(1)
    if kind == "handheld_far":
        if board is None or K is None or size is None:
            raise InputError("trajectory handheld_far needs the board, K and the image size", field="trajectory")
        return handheld_far_trajectory(n, board, K, size, rng)
    if kind == "hemisphere":
        az0 = rng.uniform(0, 2 * np.pi)
        az = az0 + 2 * 2 * np.pi * s + 0.05 * _smooth(rng, n)
        e0, e1 = (15.0, 75.0) if elevation_deg is None else (float(elevation_deg[0]), float(elevation_deg[1]))
        el = np.radians(e0 + (e1 - e0) * s + 3 * _smooth(rng, n) * min(1.0, (e1 - e0) / 60))
        dist = d0 * (1.0 + 0.08 * _smooth(rng, n))
        roll = np.radians(3.0) * _smooth(rng, n)
        jit = 5.0 * np.stack([_smooth(rng, n), _smooth(rng, n), 0.5 * _smooth(rng, n)], -1)
    elif kind == "turntable":
        az0 = rng.uniform(0, 2 * np.pi)
        az = az0 + 2 * np.pi * np.arange(n) / n
        el = np.full(n, np.radians(rng.uniform(28, 38)))
        dist = np.full(n, d0)
        roll = np.zeros(n)
        jit = np.zeros((n, 3))
    elif kind == "handheld":
        az0 = rng.uniform(0, 2 * np.pi)
        prog = s + 0.04 * _smooth(rng, n, cycles=(2, 6))
        az = az0 + 1.7 * np.pi * prog
        el = np.radians(42 + 22 * _smooth(rng, n, cycles=(1, 3)))
        dist = d0 * (1.0 + 0.18 * _smooth(rng, n, cycles=(1, 4)))
        roll = np.radians(14.0) * _smooth(rng, n, cycles=(1, 4)) + np.radians(1.0) * rng.normal(size=n)
        jit = 15.0 * np.stack([_smooth(rng, n, cycles=(1, 5)) for _ in range(3)], -1) + rng.normal(0, 1.0, (n, 3))
    else:
        raise InputError(f"unknown trajectory {kind!r}; known: {', '.join(TRAJECTORIES)}", field="trajectory")
    el = np.clip(el, np.radians(10), np.radians(85))
    return np.stack([_cam_pose(target + jit[i], az[i], el[i], dist[i], roll[i]) for i in range(n)])


def make_test_views(kind: str, n: int, target: np.ndarray, d0: float, rng: np.random.Generator,
                    elevation_deg: tuple[float, float] | None = None) -> np.ndarray:
    """(n, 4, 4) held-out views: independent samples of the capture's view distribution (elevations in
    ``elevation_deg`` when given)."""
    out = []
    for _ in range(n):
        az = rng.uniform(0, 2 * np.pi)
        if elevation_deg is not None:
            lo_e, hi_e = np.radians(np.asarray(elevation_deg, np.float64))
            el = np.arcsin(rng.uniform(np.sin(lo_e), np.sin(hi_e)))
        elif kind == "turntable":
            el = np.radians(rng.uniform(25, 45))
        else:
            el = np.arcsin(rng.uniform(np.sin(np.radians(15)), np.sin(np.radians(75))))
        dist = d0 * rng.uniform(0.85, 1.15)
        roll = np.radians(rng.uniform(-8, 8))
        out.append(_cam_pose(target + rng.uniform(-10, 10, 3) * [1, 1, 0.5], az, el, dist, roll))
    return np.stack(out) if out else np.zeros((0, 4, 4))


# --------------------------------------------------------------------------------------------------
# Occluders and lights


def _occluder_library() -> list[SynthObject]:
    from nerfpose.synth.objects import (
        _box_mesh,
        _cylinder_mesh,
        _finish,
        _procedural,
        _srgb_palette,
        _Waves,
    )

    rng = np.random.default_rng(404)
    out = []
    specs = [("box", (30.0, 22.0, 70.0)), ("cyl", (14.0, 75.0)), ("box", (55.0, 12.0, 40.0)), ("cyl", (22.0, 45.0))]
    pal = _srgb_palette(["3d5a80", "98c1d9", "e0fbfc", "ee6c4d", "293241", "6a994e", "bc4749", "f2e8cf"])
    for i, (kind, dims) in enumerate(specs):
        if kind == "box":
            v, f, nrm = _box_mesh(dims, 6)
        else:
            v, f, nrm = _cylinder_mesh(dims[0], -dims[1] / 2, dims[1] / 2, 48, 6, 3)
        v = _finish(v)
        w1, w2 = _Waves(rng, 4, (8.0, 30.0)), _Waves(rng, 3, (3.0, 8.0))
        c1, c2 = pal[(2 * i) % len(pal)], pal[(2 * i + 3) % len(pal)]

        def colour(xyz, w1=w1, w2=w2, c1=c1, c2=c2):
            m = (w1(xyz) + 0.4 * w2(xyz)) > 0
            return np.where(m[:, None], c1, c2).astype(np.float32)

        out.append(_procedural(f"occluder{i}", v, f, nrm, colour, material=("plastic", "chrome", "matte", "glaze")[i]))
    return out


_OCC_CACHE: list = []


def _occluders() -> list[tuple[SynthObject, object]]:
    from nerfpose.render import MeshRenderer

    if not _OCC_CACHE:
        for o in _occluder_library():
            _OCC_CACHE.append((o, MeshRenderer(o.vertices, o.faces), RayCaster(o.vertices, o.faces)))
    return _OCC_CACHE


def place_occluders(k: int, cam_from_world: np.ndarray, obj_centre_w: np.ndarray, obj_radius: float,
                    rng: np.random.Generator) -> list[tuple[int, np.ndarray]]:
    """k occluders (library index, ``world_from_occ`` (4, 4)): between camera and object, or beside it."""
    from nerfpose.geometry import axis_angle_to_R, rotvec_to_R

    lib = _occluders()
    R = cam_from_world[:3, :3]
    C = -R.T @ cam_from_world[:3, 3]
    out = []
    for _ in range(k):
        idx = int(rng.integers(len(lib)))
        occ = lib[idx][0]
        r_occ = 0.5 * float(np.linalg.norm(occ.size_xyz))
        if rng.uniform() < 0.6:  # held between the camera and the object, covering part of it
            s = rng.uniform(0.3, 0.6)
            p = C + s * (obj_centre_w - C)
            lat = rng.uniform(-1, 1, 2) * obj_radius * 0.9
            p = p + lat[0] * R[0] + lat[1] * R[1]
            Ro = rotvec_to_R(rng.normal(size=3) * 1.5)
        else:  # standing on the table beside the object, towards the camera
            az_cam = np.arctan2(C[1] - obj_centre_w[1], C[0] - obj_centre_w[0])
            az = az_cam + rng.uniform(-1.0, 1.0)
            rad = obj_radius + r_occ * 0.6 + rng.uniform(5, 40)
            Ro = axis_angle_to_R(np.array([0.0, 0.0, 1.0]), rng.uniform(0, 2 * np.pi))
            zmax = (occ.vertices @ Ro.T)[:, 2].max()
            p = np.array([obj_centre_w[0] + rad * np.cos(az), obj_centre_w[1] + rad * np.sin(az), -zmax])
        out.append((idx, make_T(Ro, p)))
    return out


def make_light(split: str, i: int, n: int, centre: np.ndarray, rng: np.random.Generator,
               light_rng: np.random.Generator) -> Light:
    """The light of a frame: capture frames get a slowly moving light, test views random ones."""
    if split == "train":
        s = i / max(n - 1, 1)
        az = light_rng.uniform(0, 2 * np.pi) + 0.8 * s
        el = np.radians(light_rng.uniform(50, 70))
        inten, amb, tint = 0.85, 0.30, None
        light_rng.uniform()  # keep the stream layout stable
    else:
        az = rng.uniform(0, 2 * np.pi)
        el = np.radians(rng.uniform(30, 80))
        inten = rng.uniform(0.5, 1.2)
        amb = rng.uniform(0.15, 0.4)
        tint = np.array([1.0, 1.0, 1.0]) + rng.uniform(-0.12, 0.12, 3)
        tint = (tint / tint.mean()).astype(np.float32)
    dist = 900.0
    pos = centre + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
    return Light(position=pos, intensity=inten, ambient=amb, tint=tint)


# --------------------------------------------------------------------------------------------------
# Ground truth of one view


@dataclass
class ViewGT:
    """Ground truth of one view (W x H pinhole geometry)."""

    depth: np.ndarray          # (H, W) float64 mm, the whole scene, 0 = none (as read back from the PNG)
    depth_png: np.ndarray      # (H, W) uint16, depth / depth_scale
    mask: np.ndarray           # (H, W) bool
    mask_visib: np.ndarray     # (H, W) bool
    nocs: np.ndarray           # (H, W, 3) uint16
    info: bop_io.GtInfo


def _dist_map(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """BOP's depth -> distance map (float64 as in the toolkit; integer pixel indices)."""
    H, W = depth.shape
    xs = (np.arange(W) - K[0, 2]) / K[0, 0]
    ys = (np.arange(H) - K[1, 2]) / K[1, 1]
    d = depth.astype(np.float64)
    return np.sqrt((xs[None, :] * d) ** 2 + (ys[:, None] * d) ** 2 + d ** 2)


def _bbox(xs: np.ndarray, ys: np.ndarray) -> tuple[int, int, int, int]:
    """BOP's calc_2d_bbox: [x_min, y_min, x_max - x_min, y_max - y_min] (not clipped)."""
    if len(xs) == 0:
        return (-1, -1, -1, -1)
    return (int(xs.min()), int(ys.min()), int(xs.max() - xs.min()), int(ys.max() - ys.min()))


def view_gt(K: np.ndarray, W: int, H: int, cam_from_world: np.ndarray, cam_from_obj: np.ndarray,
            renderer, occ_list: list[tuple[object, np.ndarray]], nocs_min: np.ndarray, nocs_scale: float,
            depth_scale: float, plane_depth: np.ndarray | None = None) -> ViewGT:
    """Depth, masks, NOCS and scene_gt_info of the object in one view (see the module docstring)."""
    r = renderer.render(K, cam_from_obj, W, H, roi="auto", outputs=("xyz_obj",))
    mask = r.full("mask", False)
    obj_depth = r.full("depth").astype(np.float64)
    if plane_depth is None:
        _, _, plane_depth, _, _ = plane_hits(K, cam_from_world, W, H)
    depth = np.where(plane_depth > 0, plane_depth, np.inf)
    depth = np.where(mask, np.minimum(depth, obj_depth), depth)
    for occ_renderer, cam_from_occ in occ_list:
        ro = occ_renderer.render(K, cam_from_occ, W, H, roi="auto")
        od = ro.full("depth").astype(np.float64)
        depth = np.where(od > 0, np.minimum(depth, od), depth)
    depth = np.where(np.isfinite(depth), depth, 0.0)
    # What a BOP reader gets back from the depth PNG (values beyond uint16 are dropped: no measurement).
    q = np.round(depth / depth_scale)
    q[q > 65535] = 0
    depth = q * depth_scale
    depth_test = (q.astype(np.float32) * np.float32(depth_scale))
    # BOP19 visibility (section 5.3 step 4), as calc_gt_info / calc_gt_masks do
    visib = np.zeros((H, W), bool)
    bx = (slice(r.y0, r.y1), slice(r.x0, r.x1))
    Kb = K.copy()
    Kb[0, 2] -= r.x0
    Kb[1, 2] -= r.y0
    dist_gt = _dist_map(obj_depth[bx].astype(np.float32), Kb).astype(np.float32)
    dist_test = _dist_map(depth_test[bx], Kb).astype(np.float32)
    visib[bx] = (dist_gt > 0) & (((dist_gt - dist_test) <= VISIB_DELTA_MM) | (dist_test == 0))
    # px_count_all on a 3x canvas (truncated parts too); equal to mask.sum() when nothing is truncated
    box_inside = _box_inside(K, cam_from_obj, renderer.corners, W, H)
    if box_inside:
        ys, xs = np.nonzero(mask)
        n_all = int(mask.sum())
    else:
        Kb = K.copy()
        Kb[0, 2] += W
        Kb[1, 2] += H
        rb = renderer.render(Kb, cam_from_obj, 3 * W, 3 * H, roi="auto")
        big = rb.full("mask", False)
        big[H:2 * H, W:2 * W] = False  # the centre crop is the exact W x H mask
        yb, xb = np.nonzero(big)
        ym, xm = np.nonzero(mask)
        ys = np.concatenate([yb - H, ym])
        xs = np.concatenate([xb - W, xm])
        n_all = len(ys)
    n_visib = int(visib.sum())
    yv, xv = np.nonzero(visib)
    info = bop_io.GtInfo(
        bbox_obj=_bbox(xs, ys), bbox_visib=_bbox(xv, yv), px_count_all=n_all,
        px_count_valid=int((mask & (depth_test > 0)).sum()), px_count_visib=n_visib,
        visib_fract=float(n_visib / n_all) if n_all > 0 else 0.0)
    xyz = r.full("xyz_obj").astype(np.float64)
    nocs = np.clip((xyz - nocs_min) / nocs_scale, 0.0, 1.0)
    nocs16 = np.where(visib[..., None], np.round(nocs * 65535.0), 0).astype(np.uint16)
    return ViewGT(depth=depth, depth_png=q.astype(np.uint16), mask=mask, mask_visib=visib, nocs=nocs16, info=info)


def _box_inside(K, cam_from_obj, corners, W, H) -> bool:
    p = corners @ cam_from_obj[:3, :3].T + cam_from_obj[:3, 3]
    if np.any(p[:, 2] <= 1e-6):
        return False
    uv = (p @ K.T)[:, :2] / (p @ K.T)[:, 2:3]
    return bool(uv[:, 0].min() >= 2 and uv[:, 1].min() >= 2 and uv[:, 0].max() <= W - 3 and uv[:, 1].max() <= H - 3)


# --------------------------------------------------------------------------------------------------
# Writing


def _png_bytes(arr: np.ndarray) -> bytes:
    """PNG bytes of an RGB (H, W, 3) or grey (H, W) uint8/uint16 array (deterministic cv2 encoding)."""
    a = np.asarray(arr)
    if a.ndim == 3:
        a = a[..., ::-1]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(a))
    if not ok:  # pragma: no cover
        raise RuntimeError(f"cannot encode PNG of shape {a.shape}")
    return buf.tobytes()


def _write(path: Path, data: bytes) -> None:
    path.write_bytes(data)  # inside the temporary tree of atomic_dir: no per-file rename needed


def _motion_blur(img: np.ndarray, length: float, angle: float) -> np.ndarray:
    n = int(np.ceil(length)) | 1
    if n <= 1:
        return img
    k = np.zeros((n, n), np.float32)
    c = (n - 1) / 2
    for s in np.linspace(-length / 2, length / 2, 4 * n):
        x, y = c + s * np.cos(angle), c + s * np.sin(angle)
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        for dx, dy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
            if 0 <= x0 + dx < n and 0 <= y0 + dy < n:
                k[y0 + dy, x0 + dx] += w
    k /= k.sum()
    return cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REFLECT)


def _distortion_maps(K: np.ndarray, dist: np.ndarray, W: int, H: int):
    """Maps (distorted pixel -> pinhole pixel) and the canvas margin (px) the pinhole render needs."""
    uu, vv = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    pts = np.stack([uu.ravel(), vv.ravel()], -1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
    und = cv2.undistortPoints(pts, K, dist, R=None, P=K, criteria=crit).reshape(H, W, 2)
    over = max(float(-und[..., 0].min()), float(-und[..., 1].min()),
               float(und[..., 0].max() - (W - 1)), float(und[..., 1].max() - (H - 1)), 0.0)
    m = int(np.ceil(over)) + 2
    return (und[..., 0] + m).astype(np.float32), (und[..., 1] + m).astype(np.float32), m


class _Generator:
    """Renders the views of one capture (state shared by all frames)."""

    def __init__(self, cfg: SynthConfig):
        from nerfpose.render import MeshRenderer

        self.cfg = cfg
        self.board = cfg.board or BoardSpec()
        self.obj = get_object(cfg.object, units=cfg.mesh_units, up=cfg.mesh_up)
        self.rest = {"flip": False, "up_obj": [float(x) for x in self.obj.up_obj]}
        import dataclasses

        if cfg.material is not None:
            self.obj = dataclasses.replace(self.obj, material=cfg.material)  # a copy: get_object may cache
        if cfg.flip:

            up, prob, cands = flipped_rest(self.obj)
            self.obj = dataclasses.replace(self.obj, up_obj=up)  # a copy: get_object may cache
            self.rest = {"flip": True, "up_obj": [float(x) for x in up], "probability": prob,
                         "stable_poses": cands,
                         "rule": "trimesh stable poses of the convex hull (sigma 0); the one farthest from "
                                 "the upright capture's up direction with probability >= "
                                 f"{FLIP_MIN_PROBABILITY}"}
        self.W, self.H = cfg.width, cfg.height
        self.K = camera_K(cfg)
        self.dist = cfg.dist_coeffs()
        self.renderer = MeshRenderer(self.obj.vertices, self.obj.faces)
        self.caster = RayCaster(self.obj.vertices, self.obj.faces)
        rng = np.random.default_rng([cfg.seed, 99, 1] if cfg.flip else [cfg.seed, 99])
        self.board_from_obj = board_from_obj_pose(self.obj, self.board, rng, cfg.object_yaw_deg)
        self.centre_w = self.board_from_obj[:3, :3] @ (0.5 * (self.obj.vertices.min(0) + self.obj.vertices.max(0))) \
            + self.board_from_obj[:3, 3]
        self.radius = 0.5 * float(np.linalg.norm(self.obj.size_xyz))
        self.d0 = base_distance(self.obj, self.board, cfg)
        self.nocs_min = self.obj.min_xyz
        self.nocs_scale = float(self.obj.size_xyz.max())
        self.margin = 0
        self.maps = None
        if np.any(self.dist != 0):
            mx, my, self.margin = _distortion_maps(self.K, self.dist, self.W, self.H)
            self.maps = (mx, my)
        self.Kc = self.K.copy()
        self.Kc[0, 2] += self.margin
        self.Kc[1, 2] += self.margin
        self.light_rng_seed = [cfg.seed, 98]
        self.pbr = None
        if cfg.renderer == "pbr":
            from nerfpose.synth.pbr import PbrScene

            lib = [(o, o.material) for o, _, _ in _occluders()] if cfg.occluders > 0 else []
            self.pbr = PbrScene(self.obj, self.board_from_obj, self.board, self.Kc, self.W + 2 * self.margin,
                                self.H + 2 * self.margin, occluders=lib, occluder_slots=cfg.occluders, spp=cfg.spp,
                                variant=cfg.pbr_variant, threads=cfg.threads)
        self.poses = {
            "train": make_trajectory(cfg.trajectory, cfg.frames, self.centre_w, self.d0,
                                     np.random.default_rng([cfg.seed, 1]), cfg.elevation_deg, board=self.board,
                                     K=self.K, size=(self.W, self.H)),
            "test": make_test_views(cfg.trajectory, cfg.test_frames, self.centre_w, self.d0,
                                    np.random.default_rng([cfg.seed, 2]), cfg.elevation_deg),
        }

    def render_view(self, split: str, i: int) -> tuple[np.ndarray, np.ndarray, ViewGT, np.ndarray]:
        """-> (pinhole rgb (H, W, 3) uint8, capture frame (H, W, 3) uint8, ViewGT, cam_from_obj (4, 4))."""
        cfg = self.cfg
        poses = self.poses[split]
        cam_from_world = poses[i]
        rng = np.random.default_rng([cfg.seed, 10 + _SPLIT_CODE[split], i])
        light = make_light(split, i, len(poses), self.centre_w, rng, np.random.default_rng(self.light_rng_seed))
        occ, occ_lib_idx = [], []
        if split == "test" and cfg.occluders > 0:
            lib = _occluders()
            for idx, world_from_occ in place_occluders(cfg.occluders, cam_from_world, self.centre_w, self.radius, rng):
                occ.append((lib[idx][1], Foreground(lib[idx][2], world_from_occ, lib[idx][0])))
                occ_lib_idx.append(idx)
        fgs = [Foreground(self.caster, self.board_from_obj, self.obj)] + [f for _, f in occ]
        Wc, Hc = self.W + 2 * self.margin, self.H + 2 * self.margin
        if self.pbr is None:
            plane = plane_hits(self.Kc, cam_from_world, Wc, Hc)
            lin = render_colour(self.Kc, cam_from_world, Wc, Hc, self.board, fgs, light, shadows=cfg.shadows,
                                plane=plane)
        else:
            from nerfpose.synth.pbr import background_depth, exposure_poses

            world_from_cams = invert_T(cam_from_world)[None]
            if split == "train" and cfg.blur_px > 0 and len(poses) > 1:
                bw, bh = self.board.size_mm
                pts = np.array([[0.0, 0.0, 0.0], [bw, 0.0, 0.0], [bw, bh, 0.0], [0.0, bh, 0.0], self.centre_w])
                world_from_cams = exposure_poses(self.K, poses, i, pts, cfg.blur_px * rng.uniform(0.3, 1.0))
            occ_idx = [(k, fg.world_from_obj) for k, (_, fg) in zip(occ_lib_idx, occ)]
            lin = self.pbr.render(world_from_cams, light, occ_idx,
                                  seed=int(np.random.default_rng([cfg.seed, 20 + _SPLIT_CODE[split], i]).integers(1 << 24)))
            bg_depth = background_depth(self.K, cam_from_world, self.W, self.H, self.board.centre_mm)
        # exposure
        if split == "train":
            gain = float(np.exp(0.12 * np.sin(2 * np.pi * (i / max(len(poses), 1)) * 1.3 + cfg.seed)
                                + 0.03 * rng.normal()))
        else:
            gain = float(np.exp(rng.uniform(-0.35, 0.3)))
        lin = lin * np.float32(gain)
        if split == "train" and cfg.blur_px > 0 and len(poses) > 1 and self.pbr is None:
            j = min(i + 1, len(poses) - 1)
            k = max(i - 1, 0)
            a = _project(self.K, poses[j], self.centre_w)
            b = _project(self.K, poses[k], self.centre_w)
            ang = float(np.arctan2(a[1] - b[1], a[0] - b[0]))
            lin = _motion_blur(lin, cfg.blur_px * rng.uniform(0.3, 1.0), ang)
        srgb = linear_to_srgb(np.clip(lin, 0, 1))
        if cfg.noise > 0:
            sigma = cfg.noise * np.sqrt((1.5 / 255) ** 2 + (0.012 ** 2) * srgb)
            srgb = srgb + sigma * rng.standard_normal(srgb.shape, dtype=np.float32)
        img = np.clip(np.round(srgb * 255.0), 0, 255).astype(np.uint8)
        m = self.margin
        rgb = img[m:m + self.H, m:m + self.W] if m else img
        frame = rgb
        if self.maps is not None:
            frame = cv2.remap(img, self.maps[0], self.maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if cfg.jpeg_quality > 0:  # what a camera writing JPEG gives (the pinhole image too)
            rgb = _jpeg(np.ascontiguousarray(rgb), cfg.jpeg_quality)
            frame = rgb if self.maps is None else _jpeg(frame, cfg.jpeg_quality)
        cam_from_obj = cam_from_world @ self.board_from_obj
        occ_list = [(rend, cam_from_world @ fg.world_from_obj) for rend, fg in occ]
        gt = view_gt(self.K, self.W, self.H, cam_from_world, cam_from_obj, self.renderer, occ_list,
                     self.nocs_min, self.nocs_scale, cfg.depth_scale,
                     plane_depth=bg_depth if self.pbr is not None else None if m else plane[2])
        return np.ascontiguousarray(rgb), np.ascontiguousarray(frame), gt, cam_from_obj


def _jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    """An RGB uint8 image after JPEG encoding at ``quality`` and decoding (deterministic libjpeg)."""
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(img[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover
        raise RuntimeError("cannot encode JPEG")
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].copy()


def _project(K, cam_from_world, p):
    q = cam_from_world[:3, :3] @ p + cam_from_world[:3, 3]
    return (K @ q)[:2] / q[2]


def models_info_of(obj: SynthObject) -> bop_io.ModelInfo:
    return bop_io.ModelInfo(diameter=mesh_diameter(obj.vertices), min_xyz=obj.min_xyz, size_xyz=obj.size_xyz,
                            symmetries_discrete=obj.symmetries_discrete,
                            symmetries_continuous=list(obj.symmetries_continuous))


def object_source(obj: SynthObject) -> str | dict:
    """``synth_info.json``'s ``object_source``: ``"procedural"``, or the mesh file by name and SHA-256 of
    its bytes (``{"mesh": "fuze.obj", "sha256": ...}``; a texture image it names is not hashed), not by
    its path, so that a dataset moves between machines and still says which mesh made it."""
    if obj.source == "procedural":
        return "procedural"
    return {"mesh": Path(obj.source).name, "sha256": hashlib.sha256(Path(obj.source).read_bytes()).hexdigest()}


def make_capture(out_dir: str | Path, cfg: SynthConfig | None = None,
                 progress: Callable[[int], None] | None = None) -> SynthResult:
    """Render a synthetic capture with its ground truth into ``out_dir`` (see the module docstring).

    The directory is built under a temporary name and renamed into place (an existing ``out_dir`` is
    replaced only on success). ``progress(n)`` is called after each rendered view (for a progress bar).
    """
    cfg = cfg or SynthConfig()
    cfg.check()
    out_dir = Path(out_dir)
    gen = _Generator(cfg)
    minfo = models_info_of(gen.obj)
    with atomic_dir(out_dir) as tmp:
        cap = tmp / "capture"
        gt = tmp / "gt"
        (cap / "frames").mkdir(parents=True)
        save_board(cap / "board.yaml", gen.board)
        bop_io.save_capture_camera(cap / "camera.json", bop_io.CaptureCamera(gen.K, gen.dist, gen.W, gen.H))
        bop_io.save_dataset_camera(gt / "camera.json", bop_io.DatasetCamera(gen.K, gen.W, gen.H, cfg.depth_scale))
        for sub in ("models", "models_eval"):
            bop_io.save_ply(gt / sub / f"obj_{OBJ_ID:06d}.ply", gen.obj.trimesh())
            bop_io.save_models_info(gt / sub / "models_info.json", {OBJ_ID: minfo})
        targets = []
        for split in ("train", "test"):
            n = len(gen.poses[split])
            scene = bop_io.scene_path(gt, split, SCENE_ID)
            for d in ("rgb", "depth", "mask", "mask_visib", "nocs"):
                (scene / d).mkdir(parents=True, exist_ok=True)
            cams, gts, infos = {}, {}, {}
            for i in range(n):
                rgb, frame, vg, cam_from_obj = gen.render_view(split, i)
                rgb_png = _png_bytes(rgb)
                _write(scene / "rgb" / f"{i:06d}.png", rgb_png)
                if split == "train":
                    _write(cap / "frames" / f"{i:06d}.png", rgb_png if frame is rgb else _png_bytes(frame))
                _write(scene / "depth" / f"{i:06d}.png", _png_bytes(vg.depth_png))
                _write(scene / "mask" / f"{i:06d}_000000.png", _png_bytes(vg.mask.astype(np.uint8) * 255))
                _write(scene / "mask_visib" / f"{i:06d}_000000.png", _png_bytes(vg.mask_visib.astype(np.uint8) * 255))
                _write(scene / "nocs" / f"{i:06d}_000000.png", _png_bytes(vg.nocs))
                cw = gen.poses[split][i]
                cams[i] = bop_io.SceneCamera(K=gen.K, depth_scale=cfg.depth_scale, R_cam_from_world=cw[:3, :3], t_cam_from_world=cw[:3, 3])
                gts[i] = [bop_io.GtInstance(OBJ_ID, cam_from_obj[:3, :3], cam_from_obj[:3, 3])]
                infos[i] = [vg.info]
                if split == "test" and vg.info.visib_fract >= 0.1:
                    targets.append(bop_io.Target(SCENE_ID, i, OBJ_ID, 1))
                if progress is not None:
                    progress(1)
            bop_io.save_scene_camera(scene / "scene_camera.json", cams)
            bop_io.save_scene_gt(scene / "scene_gt.json", gts)
            bop_io.save_scene_gt_info(scene / "scene_gt_info.json", infos)
        bop_io.save_test_targets(gt / "test_targets_bop19.json", targets)
        info = {
            "generator": "nerfpose.synth.generate",
            "renderer": cfg.renderer if gen.pbr is None else f"pbr (Mitsuba {gen.pbr.version}, {gen.pbr.variant})",
            "object": gen.obj.name,
            "object_source": object_source(gen.obj),
            "obj_id": OBJ_ID,
            "scene_id": SCENE_ID,
            "seed": cfg.seed,
            "config": {**cfg.to_dict(), "object": gen.obj.name if gen.obj.source != "procedural" else cfg.object},
            "world": "board frame (OpenCV: origin top-left of the pattern, x right, y down, z into the table), mm",
            "board_from_obj": [[float(x) for x in row] for row in gen.board_from_obj],
            "rest": gen.rest,
            "camera_distance_mm": gen.d0,
            "nocs": {
                "formula": "nocs = (xyz_obj_mm - min_mm) / scale_mm; png = round(nocs * 65535), uint16, "
                           "channels R,G,B = x,y,z; 0 outside mask_visib",
                "min_mm": [float(x) for x in gen.nocs_min],
                "scale_mm": gen.nocs_scale,
                "png_max": 65535,
            },
            "visib_delta_mm": VISIB_DELTA_MM,
            "test_targets": len(targets),
            "depth_scale": cfg.depth_scale,
            "splits": {"train": "the capture frames (im_id = frame index)",
                       "test": f"{cfg.test_frames} held-out views, {cfg.occluders} occluders each, random lighting"},
            "known_objects": list(KNOWN_OBJECTS),
        }
        (gt / "synth_info.json").write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
    gt_dir = out_dir / "gt"
    frames = [out_dir / "capture" / "frames" / f"{i:06d}.png" for i in range(cfg.frames)]
    return SynthResult(root=out_dir, capture_dir=out_dir / "capture", gt_dir=gt_dir,
                       train_scene=bop_io.scene_path(gt_dir, "train", SCENE_ID),
                       test_scene=bop_io.scene_path(gt_dir, "test", SCENE_ID), frames=frames,
                       info_path=gt_dir / "synth_info.json", info=info)
