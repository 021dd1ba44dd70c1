"""Reading and writing every BOP file the pipeline touches.

All lengths are millimetres, rotations 3x3 row-major, camera matrices ``K`` (3, 3) with OpenCV's
pixel-centre convention. Readers raise :class:`nerfpose.errors.InputError` naming the file, the line
(where a line is meaningful) and the field; writers are atomic (temporary file, then rename).

Files (``SSSSSS`` scene id, ``IIIIII`` image id, ``GGGGGG`` GT index, all zero-padded to 6 digits):

=============================  ==============================================================
``camera.json``                dataset camera: ``cx, cy, fx, fy, width, height, depth_scale``
capture ``camera.json``        ``{"cam_K": 9 floats, "dist": [k1,k2,p1,p2,k3], "width", "height"}``
``scene_camera.json``          image id -> ``cam_K``, ``depth_scale``, optional ``cam_R_w2c``/``cam_t_w2c``
``scene_gt.json``              image id -> list of ``obj_id``, ``cam_R_m2c``, ``cam_t_m2c``
``scene_gt_info.json``         image id -> list of ``bbox_obj``, ``bbox_visib``, ``px_count_*``, ``visib_fract``
``models_info.json``           obj id -> ``diameter``, ``min_*``, ``size_*``, symmetries
``test_targets_bop19.json``    list of ``scene_id, im_id, obj_id, inst_count``
``depth/IIIIII.png``           uint16; value x ``depth_scale`` = depth (Z) in mm; 0 = no measurement
``mask*/IIIIII_GGGGGG.png``    uint8 0/255
``models*/obj_XXXXXX.ply``     mesh in mm
result CSV                     ``scene_id,im_id,obj_id,score,R,t,time``
=============================  ==============================================================
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nerfpose.atomic import atomic_open, write_json
from nerfpose.errors import InputError

PathLike = str | os.PathLike

# --------------------------------------------------------------------------------------------------
# JSON helpers


def load_json(path: PathLike) -> Any:
    """Load a JSON file; a missing or malformed file is an :class:`InputError` (with the line)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError("file not found", file=path) from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read file: {e}", file=path) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"invalid JSON: {e.msg} (column {e.colno})", file=path, line=e.lineno) from None
    except RecursionError:
        raise InputError("invalid JSON: nested too deeply", file=path) from None


_INT64_MAX = 2**63 - 1


def _int_key(key: Any, path: Path, what: str) -> int:
    try:
        v = int(key)
    except (TypeError, ValueError):
        raise InputError(f"{what} key {key!r} is not an integer", file=path, field=str(key)) from None
    if abs(v) > _INT64_MAX:
        raise InputError(f"{what} key {_short(key)} is out of the 64-bit integer range", file=path,
                         field=_short(key))
    return v


def _as_dict(obj: Any, path: Path, what: str) -> dict:
    if not isinstance(obj, dict):
        raise InputError(f"expected a JSON object ({what}), got {type(obj).__name__}", file=path)
    return obj


_JSON_NUMBERS = frozenset((int, float))
_NO_BOX = [-1, -1, -1, -1]


def _box(value: Any, path: Path, fld: str) -> tuple[int, int, int, int]:
    """A box ``[x, y, w, h]`` (px) -> 4 ints: plain JSON ints as they are, other numbers truncated
    (``int()``) after :func:`_floats`' checks (count, type, finiteness)."""
    if type(value) is list and len(value) == 4 and all(type(v) is int for v in value):
        return tuple(value)
    return tuple(int(x) for x in _floats(value, 4, path, fld))


def _floats(value: Any, n: int | None, path: Path, fld: str, finite: bool = True) -> np.ndarray:
    """A list of numbers -> float64 array (checks count, type and finiteness)."""
    if not isinstance(value, (list, tuple)) or (n is not None and len(value) != n):
        want = f"a list of {n} numbers" if n is not None else "a list of numbers"
        raise InputError(f"expected {want}, got {_short(value)}", file=path, field=fld)
    if _JSON_NUMBERS.issuperset(map(type, value)):  # plain JSON numbers: convert at once
        try:
            out = np.array(value, dtype=np.float64)
        except OverflowError:
            pass
        else:
            if finite and not math.isfinite(sum(value)) and not np.all(np.isfinite(out)):
                raise InputError("contains NaN or infinity", file=path, field=fld)
            return out
    out = np.empty(len(value))
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise InputError(f"element {i} is not a number: {_short(v)}", file=path, field=fld)
        out[i] = v
    if finite and not np.all(np.isfinite(out)):
        raise InputError("contains NaN or infinity", file=path, field=fld)
    return out


def _number(value: Any, path: Path, fld: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"expected a finite number, got {_short(value)}", file=path, field=fld)
    return float(value)


def _integer(value: Any, path: Path, fld: str) -> int:
    if type(value) is int and -_INT64_MAX <= value <= _INT64_MAX:
        return value
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and value.is_integer() and abs(value) <= _INT64_MAX:
            return int(value)
        raise InputError(f"expected an integer, got {_short(value)}", file=path, field=fld)
    if abs(value) > _INT64_MAX:
        raise InputError(f"integer out of the 64-bit range: {_short(value)}", file=path, field=fld)
    return int(value)


def _get(d: dict, key: str, path: Path, where: str) -> Any:
    if key not in d:
        raise InputError(f"missing key '{key}' in {where}", file=path, field=key)
    return d[key]


def _short(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _flat(a: np.ndarray) -> list[float]:
    return [float(x) for x in np.asarray(a, dtype=np.float64).ravel()]


# --------------------------------------------------------------------------------------------------
# Cameras


@dataclass(frozen=True)
class DatasetCamera:
    """Dataset-level ``camera.json``: K (3, 3), image size (px) and depth scale (mm per unit)."""

    K: np.ndarray
    width: int
    height: int
    depth_scale: float = 1.0


def load_dataset_camera(path: PathLike) -> DatasetCamera:
    """Read a BOP dataset ``camera.json`` (``cx, cy, fx, fy, width, height[, depth_scale]``)."""
    path = Path(path)
    d = _as_dict(load_json(path), path, "camera")
    vals = {k: _number(_get(d, k, path, "camera"), path, k) for k in ("fx", "fy", "cx", "cy")}
    K = np.array([[vals["fx"], 0.0, vals["cx"]], [0.0, vals["fy"], vals["cy"]], [0.0, 0.0, 1.0]])
    return DatasetCamera(
        K=K,
        width=_integer(_get(d, "width", path, "camera"), path, "width"),
        height=_integer(_get(d, "height", path, "camera"), path, "height"),
        depth_scale=_number(d.get("depth_scale", 1.0), path, "depth_scale"),
    )


def save_dataset_camera(path: PathLike, cam: DatasetCamera) -> None:
    """Write a BOP dataset ``camera.json``."""
    K = cam.K
    write_json(path, {"cx": float(K[0, 2]), "cy": float(K[1, 2]), "depth_scale": float(cam.depth_scale),
                      "fx": float(K[0, 0]), "fy": float(K[1, 1]), "height": int(cam.height),
                      "width": int(cam.width)})


@dataclass(frozen=True)
class CaptureCamera:
    """Capture ``camera.json``: K (3, 3), OpenCV distortion (5,) ``[k1, k2, p1, p2, k3]``, size (px).

    ``rms_px`` is set when the intrinsics were calibrated from the capture.
    """

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    rms_px: float | None = None


def load_capture_camera(path: PathLike) -> CaptureCamera:
    """Read a capture ``camera.json`` (the format ``nerfpose synth`` writes and ``capture`` reads)."""
    path = Path(path)
    d = _as_dict(load_json(path), path, "camera")
    K = _floats(_get(d, "cam_K", path, "camera"), 9, path, "cam_K").reshape(3, 3)
    dist = d.get("dist", [0.0] * 5)
    dist = _floats(dist, None, path, "dist")
    if len(dist) not in (4, 5, 8, 12, 14):
        raise InputError(f"expected 4, 5, 8, 12 or 14 distortion coefficients, got {len(dist)}",
                         file=path, field="dist")
    rms = d.get("rms_px")
    return CaptureCamera(
        K=K, dist=dist,
        width=_integer(_get(d, "width", path, "camera"), path, "width"),
        height=_integer(_get(d, "height", path, "camera"), path, "height"),
        rms_px=None if rms is None else _number(rms, path, "rms_px"),
    )


def save_capture_camera(path: PathLike, cam: CaptureCamera, extra: dict | None = None) -> None:
    """Write a capture ``camera.json`` (``extra`` keys are added, e.g. per-frame calibration errors)."""
    d: dict[str, Any] = {"cam_K": _flat(cam.K), "dist": _flat(cam.dist), "width": int(cam.width),
                         "height": int(cam.height)}
    if cam.rms_px is not None:
        d["rms_px"] = float(cam.rms_px)
    if extra:
        d.update(extra)
    write_json(path, d)


@dataclass(frozen=True)
class SceneCamera:
    """One image's entry of ``scene_camera.json``.

    Attributes:
        K: (3, 3) intrinsics.
        depth_scale: depth PNG value x depth_scale = mm.
        R_cam_from_world, t_cam_from_world: rotation (3, 3) and translation (3,) mm of ``cam_from_world``
            (the file's ``cam_R_w2c`` / ``cam_t_w2c``), or None.
    """

    K: np.ndarray
    depth_scale: float = 1.0
    R_cam_from_world: np.ndarray | None = None
    t_cam_from_world: np.ndarray | None = None

    @property
    def cam_from_world(self) -> np.ndarray | None:
        """4x4 ``cam_from_world`` (mm) or None when the file has no world pose."""
        if self.R_cam_from_world is None or self.t_cam_from_world is None:
            return None
        T = np.eye(4)
        T[:3, :3] = self.R_cam_from_world
        T[:3, 3] = self.t_cam_from_world
        return T


#: ``cam_model.projection_model_type`` values (BOP-H3 ``scene_camera_{stream}.json``) that are a plain
#: pinhole ``[fx, fy, cx, cy]``: the evaluator's projection. Anything else (HOT3D's
#: ``CameraModelType.FISHEYE624``) or a pinhole with non-zero distortion is refused.
PINHOLE_MODEL_TYPES = ("PinholePlane", "PinholePlaneCameraModel", "Pinhole", "CameraModelType.LINEAR", "Linear")


def pinhole_K_of_cam_model(cm: Any, path: Path, fld: str) -> np.ndarray:
    """K (3, 3) of a BOP-H3 ``cam_model`` entry with a pinhole projection (``projection_params``
    ``[fx, fy, cx, cy, 0...]``); InputError naming ``fld`` for a model the evaluator cannot project."""
    cm = _as_dict(cm, path, f"{fld} (camera model)")
    kind = _get(cm, "projection_model_type", path, fld)
    if not isinstance(kind, str) or kind.lower() not in {k.lower() for k in PINHOLE_MODEL_TYPES}:
        raise InputError(f"camera model {_short(kind)} is not a pinhole: the evaluator cannot project it "
                         f"(accepted: {', '.join(PINHOLE_MODEL_TYPES)})", file=path,
                         field=fld + "/projection_model_type")
    prm = _floats(_get(cm, "projection_params", path, fld), None, path, fld + "/projection_params")
    if len(prm) < 4:
        raise InputError("a pinhole needs projection_params [fx, fy, cx, cy]", file=path,
                         field=fld + "/projection_params")
    if np.any(prm[4:] != 0):
        raise InputError("pinhole with distortion coefficients: the evaluator cannot project it", file=path,
                         field=fld + "/projection_params")
    fx, fy, cx, cy = prm[:4]
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def load_scene_camera(path: PathLike) -> dict[int, SceneCamera]:
    """Read ``scene_camera.json`` (or a stream's ``scene_camera_{stream}.json``) -> {im_id: SceneCamera}.

    An entry gives ``cam_K`` or (BOP-H3) ``cam_model``; a ``cam_model`` must be a pinhole
    (:func:`pinhole_K_of_cam_model`), a fisheye is refused naming the file and key.
    """
    path = Path(path)
    d = _as_dict(load_json(path), path, "image id -> camera")
    out: dict[int, SceneCamera] = {}
    for key, v in d.items():
        im_id = _int_key(key, path, "image id")
        v = _as_dict(v, path, f"camera of image {im_id}")
        pre = f"{im_id}/"
        if "cam_K" not in v and "cam_model" in v:
            K = pinhole_K_of_cam_model(v["cam_model"], path, pre + "cam_model")
        else:
            if "cam_model" in v:
                raise InputError("both 'cam_K' and 'cam_model' are given (the toolkit allows one)", file=path,
                                 field=pre + "cam_model")
            K = _floats(_get(v, "cam_K", path, f"image {im_id}"), 9, path, pre + "cam_K").reshape(3, 3)
        R = t = None
        if "cam_R_w2c" in v or "cam_t_w2c" in v:
            R = _floats(_get(v, "cam_R_w2c", path, f"image {im_id}"), 9, path, pre + "cam_R_w2c").reshape(3, 3)
            t = _floats(_get(v, "cam_t_w2c", path, f"image {im_id}"), 3, path, pre + "cam_t_w2c")
        out[im_id] = SceneCamera(K=K, depth_scale=_number(v.get("depth_scale", 1.0), path, pre + "depth_scale"),
                                 R_cam_from_world=R, t_cam_from_world=t)
    return dict(sorted(out.items()))


def save_scene_camera(path: PathLike, cams: dict[int, SceneCamera]) -> None:
    """Write ``scene_camera.json`` (keys sorted by image id)."""
    d = {}
    for im_id in sorted(cams):
        c = cams[im_id]
        e: dict[str, Any] = {"cam_K": _flat(c.K), "depth_scale": float(c.depth_scale)}
        if c.R_cam_from_world is not None:
            e["cam_R_w2c"] = _flat(c.R_cam_from_world)
            e["cam_t_w2c"] = _flat(c.t_cam_from_world)
        d[str(im_id)] = e
    _write_bop_json(path, d)


# --------------------------------------------------------------------------------------------------
# Ground truth


@dataclass(frozen=True)
class GtInstance:
    """One GT instance: object id and ``cam_from_obj`` as R (3, 3), t (3,) in mm."""

    obj_id: int
    R: np.ndarray
    t: np.ndarray


def load_scene_gt(path: PathLike) -> dict[int, list[GtInstance]]:
    """Read ``scene_gt.json`` -> {im_id: [GtInstance, ...]} (list position = gt_id)."""
    path = Path(path)
    d = _as_dict(load_json(path), path, "image id -> GT list")
    out: dict[int, list[GtInstance]] = {}
    for key, insts in d.items():
        im_id = _int_key(key, path, "image id")
        if not isinstance(insts, list):
            raise InputError("expected a list of GT instances", file=path, field=str(im_id))
        lst = []
        for gt_id, g in enumerate(insts):
            pre = f"{im_id}/{gt_id}/"
            g = _as_dict(g, path, "GT instance")
            lst.append(GtInstance(
                obj_id=_integer(_get(g, "obj_id", path, f"image {im_id} GT {gt_id}"), path, pre + "obj_id"),
                R=_floats(_get(g, "cam_R_m2c", path, f"image {im_id} GT {gt_id}"), 9, path,
                          pre + "cam_R_m2c").reshape(3, 3),
                t=_floats(_get(g, "cam_t_m2c", path, f"image {im_id} GT {gt_id}"), 3, path, pre + "cam_t_m2c"),
            ))
        out[im_id] = lst
    return dict(sorted(out.items()))


def save_scene_gt(path: PathLike, gts: dict[int, list[GtInstance]]) -> None:
    """Write ``scene_gt.json``."""
    d = {str(i): [{"cam_R_m2c": _flat(g.R), "cam_t_m2c": _flat(g.t), "obj_id": int(g.obj_id)}
                  for g in gts[i]] for i in sorted(gts)}
    _write_bop_json(path, d)


@dataclass(frozen=True)
class GtInfo:
    """One entry of ``scene_gt_info.json``. Boxes are ``[x, y, w, h]`` in px (-1s when empty)."""

    bbox_obj: tuple[int, int, int, int]
    bbox_visib: tuple[int, int, int, int]
    px_count_all: int
    px_count_valid: int
    px_count_visib: int
    visib_fract: float

    def to_json(self) -> dict:
        return {"bbox_obj": [int(x) for x in self.bbox_obj], "bbox_visib": [int(x) for x in self.bbox_visib],
                "px_count_all": int(self.px_count_all), "px_count_valid": int(self.px_count_valid),
                "px_count_visib": int(self.px_count_visib), "visib_fract": float(self.visib_fract)}


def load_scene_gt_info(path: PathLike) -> dict[int, list[GtInfo]]:
    """Read ``scene_gt_info.json`` -> {im_id: [GtInfo, ...]} parallel to scene_gt."""
    path = Path(path)
    d = _as_dict(load_json(path), path, "image id -> GT info list")
    out: dict[int, list[GtInfo]] = {}
    for key, infos in d.items():
        im_id = _int_key(key, path, "image id")
        if not isinstance(infos, list):
            raise InputError("expected a list of GT info entries", file=path, field=str(im_id))
        lst = []
        for gt_id, g in enumerate(infos):
            pre = f"{im_id}/{gt_id}/"
            g = _as_dict(g, path, "GT info")
            where = f"image {im_id} GT {gt_id}"
            lst.append(GtInfo(
                bbox_obj=_box(g.get("bbox_obj", _NO_BOX), path, pre + "bbox_obj"),
                bbox_visib=_box(g.get("bbox_visib", _NO_BOX), path, pre + "bbox_visib"),
                px_count_all=_integer(g.get("px_count_all", 0), path, pre + "px_count_all"),
                px_count_valid=_integer(g.get("px_count_valid", 0), path, pre + "px_count_valid"),
                px_count_visib=_integer(g.get("px_count_visib", 0), path, pre + "px_count_visib"),
                visib_fract=_number(_get(g, "visib_fract", path, where), path, pre + "visib_fract"),
            ))
        out[im_id] = lst
    return dict(sorted(out.items()))


def save_scene_gt_info(path: PathLike, infos: dict[int, list[GtInfo]]) -> None:
    """Write ``scene_gt_info.json``."""
    _write_bop_json(path, {str(i): [g.to_json() for g in infos[i]] for i in sorted(infos)})


# --------------------------------------------------------------------------------------------------
# Models


@dataclass(frozen=True)
class ModelInfo:
    """One object of ``models_info.json`` (mm).

    Attributes:
        diameter: largest distance between two model vertices (mm).
        min_xyz, size_xyz: (3,) axis-aligned bounding box (mm), or None.
        symmetries_discrete: (S, 4, 4) rigid transforms, identity not listed.
        symmetries_continuous: list of (axis (3,), offset (3,) mm).
    """

    diameter: float
    min_xyz: np.ndarray | None = None
    size_xyz: np.ndarray | None = None
    symmetries_discrete: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    symmetries_continuous: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)

    def to_json(self) -> dict:
        d: dict[str, Any] = {"diameter": float(self.diameter)}
        if self.min_xyz is not None:
            for k, v in zip("xyz", self.min_xyz):
                d[f"min_{k}"] = float(v)
        if self.size_xyz is not None:
            for k, v in zip("xyz", self.size_xyz):
                d[f"size_{k}"] = float(v)
        if len(self.symmetries_discrete):
            d["symmetries_discrete"] = [_flat(S) for S in self.symmetries_discrete]
        if self.symmetries_continuous:
            d["symmetries_continuous"] = [{"axis": _flat(a), "offset": _flat(o)}
                                          for a, o in self.symmetries_continuous]
        return d


def load_models_info(path: PathLike) -> dict[int, ModelInfo]:
    """Read ``models_info.json`` -> {obj_id: ModelInfo}."""
    path = Path(path)
    d = _as_dict(load_json(path), path, "object id -> model info")
    out: dict[int, ModelInfo] = {}
    for key, v in d.items():
        obj_id = _int_key(key, path, "object id")
        v = _as_dict(v, path, f"model info of object {obj_id}")
        pre = f"{obj_id}/"
        diameter = _number(_get(v, "diameter", path, f"object {obj_id}"), path, pre + "diameter")
        if diameter <= 0:
            raise InputError(f"diameter must be positive, got {diameter}", file=path, field=pre + "diameter")
        mins = sizes = None
        if all(f"min_{k}" in v for k in "xyz"):
            mins = np.array([_number(v[f"min_{k}"], path, pre + f"min_{k}") for k in "xyz"])
        if all(f"size_{k}" in v for k in "xyz"):
            sizes = np.array([_number(v[f"size_{k}"], path, pre + f"size_{k}") for k in "xyz"])
        sd = v.get("symmetries_discrete", [])
        if not isinstance(sd, list):
            raise InputError("expected a list of 16-number lists", file=path, field=pre + "symmetries_discrete")
        syms = [_floats(s, 16, path, pre + f"symmetries_discrete/{i}").reshape(4, 4) for i, s in enumerate(sd)]
        sc = v.get("symmetries_continuous", [])
        if not isinstance(sc, list):
            raise InputError("expected a list of {axis, offset}", file=path, field=pre + "symmetries_continuous")
        cont = []
        for i, s in enumerate(sc):
            s = _as_dict(s, path, "continuous symmetry")
            axis = _floats(_get(s, "axis", path, f"object {obj_id}"), 3, path, pre + f"symmetries_continuous/{i}/axis")
            if np.linalg.norm(axis) == 0:
                raise InputError("axis has zero length", file=path, field=pre + f"symmetries_continuous/{i}/axis")
            offset = _floats(s.get("offset", [0, 0, 0]), 3, path, pre + f"symmetries_continuous/{i}/offset")
            cont.append((axis, offset))
        out[obj_id] = ModelInfo(diameter=diameter, min_xyz=mins, size_xyz=sizes,
                                symmetries_discrete=np.array(syms).reshape(-1, 4, 4),
                                symmetries_continuous=cont)
    return dict(sorted(out.items()))


def save_models_info(path: PathLike, infos: dict[int, ModelInfo]) -> None:
    """Write ``models_info.json``."""
    _write_bop_json(path, {str(i): infos[i].to_json() for i in sorted(infos)})


def load_ply(path: PathLike):
    """Load a mesh (PLY/OBJ, mm for BOP models) with trimesh, ``process=False`` (keeps seam vertices).

    Returns:
        trimesh.Trimesh with vertices (V, 3) float64 and faces (F, 3).
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InputError("model file not found", file=path)
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as e:  # trimesh raises many types on bad files
        raise InputError(f"cannot read mesh: {e}", file=path) from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.vertices) == 0:
        raise InputError("file holds no mesh vertices", file=path)
    return mesh


def save_ply(path: PathLike, mesh) -> None:
    """Write a mesh as binary PLY (vertex colours and normals kept by trimesh)."""
    with atomic_open(path, "wb") as f:
        f.write(mesh.export(file_type="ply"))


# --------------------------------------------------------------------------------------------------
# Test targets


@dataclass(frozen=True)
class Target:
    """One entry of ``test_targets_bop19.json``."""

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int


def load_test_targets(path: PathLike) -> list[Target]:
    """Read ``test_targets_bop19.json`` (a list of ``{scene_id, im_id, obj_id, inst_count}``)."""
    path = Path(path)
    d = load_json(path)
    if not isinstance(d, list):
        raise InputError(f"expected a JSON list of targets, got {type(d).__name__}", file=path)
    out = []
    for i, t in enumerate(d):
        t = _as_dict(t, path, f"target {i}")
        vals = {}
        for k in ("scene_id", "im_id", "obj_id", "inst_count"):
            vals[k] = _integer(_get(t, k, path, f"target {i}"), path, f"{i}/{k}")
        if vals["inst_count"] < 0:
            raise InputError("inst_count must be >= 0", file=path, field=f"{i}/inst_count")
        out.append(Target(**vals))
    return out


def save_test_targets(path: PathLike, targets: list[Target]) -> None:
    """Write ``test_targets_bop19.json``."""
    rows = [{"im_id": t.im_id, "inst_count": t.inst_count, "obj_id": t.obj_id, "scene_id": t.scene_id}
            for t in targets]
    write_text_lines = "[\n" + ",\n".join("  " + json.dumps(r, sort_keys=True) for r in rows) + "\n]\n"
    with atomic_open(path, "w", encoding="utf-8") as f:
        f.write(write_text_lines)


# --------------------------------------------------------------------------------------------------
# Images


def _cv2():
    """OpenCV, imported at its first use (its one import in this module): the JSON and CSV readers,
    all the evaluator needs on a dataset without depth, start faster without it."""
    import cv2

    return cv2


def _read_image(path: Path) -> np.ndarray:
    if not path.is_file():
        raise InputError("image not found", file=path)
    cv2 = _cv2()
    im = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if im is None:
        raise InputError("cannot decode image", file=path)
    return im


def load_depth(path: PathLike, depth_scale: float = 1.0) -> np.ndarray:
    """Read a depth image (uint16 PNG or TIFF) -> (H, W) float32 depth Z in mm (value x depth_scale)."""
    path = Path(path)
    im = _read_image(path)
    if im.ndim != 2:
        raise InputError(f"depth image must have one channel, got shape {im.shape}", file=path)
    return im.astype(np.float32) * np.float32(depth_scale)


def save_depth(path: PathLike, depth_mm: np.ndarray, depth_scale: float = 1.0) -> None:
    """Write depth (H, W) in mm as uint16 PNG storing round(depth / depth_scale); 0 = no measurement."""
    v = np.round(np.nan_to_num(np.asarray(depth_mm, dtype=np.float64), nan=0.0) / depth_scale)
    if v.max(initial=0) > 65535:
        raise ValueError(f"depth exceeds uint16 range with depth_scale {depth_scale}: max {v.max()}")
    ok, buf = _cv2().imencode(".png", np.clip(v, 0, 65535).astype(np.uint16))
    with atomic_open(path, "wb") as f:
        f.write(buf.tobytes())


def load_mask(path: PathLike) -> np.ndarray:
    """Read a mask PNG -> (H, W) bool (any non-zero pixel is in the mask)."""
    path = Path(path)
    im = _read_image(path)
    if im.ndim == 3:
        im = im[..., 0]
    return im > 0


def mask_bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    """BOP box ``(x, y, w, h)`` px of a bool mask (H, W), as bop_toolkit's ``calc_2d_bbox`` writes
    ``bbox_obj`` / ``bbox_visib``: ``x, y`` the first column and row of the mask, ``w = x_max - x_min``,
    ``h = y_max - y_min`` (columns ``x .. x + w`` are inside: a one-pixel mask has ``w = h = 0``);
    ``(-1, -1, -1, -1)`` when empty."""
    mask = np.asarray(mask, bool)
    ys = np.flatnonzero(mask.any(axis=1))
    xs = np.flatnonzero(mask.any(axis=0))
    if len(xs) == 0:
        return (-1, -1, -1, -1)
    return (int(xs[0]), int(ys[0]), int(xs[-1] - xs[0]), int(ys[-1] - ys[0]))


def save_mask(path: PathLike, mask: np.ndarray) -> None:
    """Write a (H, W) bool mask as 8-bit PNG with values 0/255."""
    save_png(path, (np.asarray(mask) > 0).astype(np.uint8) * 255)


def save_png(path: PathLike, image: np.ndarray) -> None:
    """Write an image array (H, W[, 3|4]) uint8/uint16, RGB order, as PNG (atomic)."""
    im = np.asarray(image)
    if im.ndim == 3 and im.shape[2] in (3, 4):
        im = im[..., ::-1] if im.shape[2] == 3 else im[..., [2, 1, 0, 3]]
    ok, buf = _cv2().imencode(".png", np.ascontiguousarray(im))
    if not ok:
        raise ValueError(f"cannot encode image of shape {im.shape} dtype {im.dtype}")
    with atomic_open(path, "wb") as f:
        f.write(buf.tobytes())


def load_rgb(path: PathLike) -> np.ndarray:
    """Read a colour image -> (H, W, 3) uint8 RGB."""
    path = Path(path)
    im = _read_image(path)
    cv2 = _cv2()
    if im.ndim == 2:
        im = cv2.cvtColor(im, cv2.COLOR_GRAY2RGB)
    elif im.shape[2] == 4:
        im = cv2.cvtColor(im, cv2.COLOR_BGRA2RGB)
    else:
        im = cv2.cvtColor(im, cv2.COLOR_BGR2RGB)
    if im.dtype != np.uint8:
        im = (im / 257).astype(np.uint8) if im.dtype == np.uint16 else im.astype(np.uint8)
    return im


# --------------------------------------------------------------------------------------------------
# Result CSV

CSV_HEADER = "scene_id,im_id,obj_id,score,R,t,time"


@dataclass
class Results:
    """Pose estimates of a BOP19 result CSV, as arrays over the N rows in file order.

    Attributes:
        scene_id, im_id, obj_id: (N,) int64.
        score: (N,) float64 confidence.
        R: (N, 3, 3) float64 rotation model->camera (as written; not validated here).
        t: (N, 3) float64 translation model->camera, mm.
        time: (N,) float64 seconds for the whole image (-1: not available).
        line: (N,) int64 1-based line numbers in the file (for messages).
        path: the file read, or None.
    """

    scene_id: np.ndarray
    im_id: np.ndarray
    obj_id: np.ndarray
    score: np.ndarray
    R: np.ndarray
    t: np.ndarray
    time: np.ndarray
    line: np.ndarray
    path: str | None = None

    def __len__(self) -> int:
        return len(self.scene_id)

    @classmethod
    def empty(cls) -> Results:
        z = np.zeros(0, dtype=np.int64)
        return cls(z, z.copy(), z.copy(), np.zeros(0), np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0), z.copy())

    @classmethod
    def from_rows(cls, rows: list[dict]) -> Results:
        """Build from dicts with scene_id, im_id, obj_id, score, R (3x3 or 9), t (3), time."""
        n = len(rows)
        if n == 0:
            return cls.empty()
        return cls(
            scene_id=np.array([r["scene_id"] for r in rows], dtype=np.int64),
            im_id=np.array([r["im_id"] for r in rows], dtype=np.int64),
            obj_id=np.array([r["obj_id"] for r in rows], dtype=np.int64),
            score=np.array([r["score"] for r in rows], dtype=np.float64),
            R=np.array([np.asarray(r["R"], dtype=np.float64).reshape(3, 3) for r in rows]),
            t=np.array([np.asarray(r["t"], dtype=np.float64).reshape(3) for r in rows]),
            time=np.array([r.get("time", -1.0) for r in rows], dtype=np.float64),
            line=np.arange(2, n + 2, dtype=np.int64),
        )


def _parse_int(s: str, path: str, line: int, fld: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise InputError(f"not an integer: {_short(s.strip())}", file=path, line=line, field=fld) from None
    if abs(v) > _INT64_MAX:
        raise InputError(f"integer out of the 64-bit range: {_short(s.strip())}", file=path, line=line, field=fld)
    return v


def _parse_float(s: str, path: str, line: int, fld: str) -> float:
    try:
        return float(s)
    except ValueError:
        raise InputError(f"not a number: {s.strip()!r}", file=path, line=line, field=fld) from None


def _parse_vec(s: str, n: int, path: str, line: int, fld: str) -> list[float]:
    parts = s.split()
    if len(parts) != n:
        raise InputError(f"expected {n} space-separated numbers, got {len(parts)}", file=path, line=line, field=fld)
    return [_parse_float(p, path, line, fld) for p in parts]


def parse_results_csv(text: str, path: str = "<string>") -> Results:
    """Parse result-CSV text exactly as the BOP toolkit does, with typed errors.

    Rules (``BOP_EVAL_SPEC.md`` section 2.7): an optional header (first line containing
    ``scene_id,im_id,obj_id,score,R,t,time``); every other line has exactly 7 comma-separated
    fields; a single trailing newline is fine; a blank line anywhere else is an error. NaN/inf are
    parsed as floats (the evaluator decides what they mean).
    """
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    start = 1 if lines and CSV_HEADER in lines[0] else 0
    rows_i = []
    rows_f = []
    rows_R = []
    rows_t = []
    line_nos = []
    for idx in range(start, len(lines)):
        ln = idx + 1
        raw = lines[idx]
        if raw.endswith("\r"):
            raw = raw[:-1]
        parts = raw.split(",")
        if len(parts) != 7:
            raise InputError(f"expected 7 comma-separated fields ({CSV_HEADER}), got {len(parts)}",
                             file=path, line=ln)
        try:  # a well-formed line at once; any problem: the field-by-field parse below names it
            ids = (int(parts[0]), int(parts[1]), int(parts[2]))
            sf = (float(parts[3]), float(parts[6]))
            R = list(map(float, parts[4].split()))
            t = list(map(float, parts[5].split()))
            ok = len(R) == 9 and len(t) == 3 and max(map(abs, ids)) <= _INT64_MAX
        except ValueError:
            ok = False
        if not ok:
            ids = (_parse_int(parts[0], path, ln, "scene_id"), _parse_int(parts[1], path, ln, "im_id"),
                   _parse_int(parts[2], path, ln, "obj_id"))
            sf = (_parse_float(parts[3], path, ln, "score"), _parse_float(parts[6], path, ln, "time"))
            R = _parse_vec(parts[4], 9, path, ln, "R")
            t = _parse_vec(parts[5], 3, path, ln, "t")
        rows_i.append(ids)
        rows_f.append(sf)
        rows_R.append(R)
        rows_t.append(t)
        line_nos.append(ln)
    if not rows_i:
        res = Results.empty()
        res.path = path
        return res
    ii = np.array(rows_i, dtype=np.int64)
    ff = np.array(rows_f, dtype=np.float64)
    return Results(scene_id=ii[:, 0], im_id=ii[:, 1], obj_id=ii[:, 2], score=ff[:, 0],
                   R=np.array(rows_R, dtype=np.float64).reshape(-1, 3, 3),
                   t=np.array(rows_t, dtype=np.float64), time=ff[:, 1],
                   line=np.array(line_nos, dtype=np.int64), path=path)


def load_results_csv(path: PathLike) -> Results:
    """Read a BOP19 result CSV (see :func:`parse_results_csv`)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError("result file not found", file=path) from None
    except OSError as e:
        raise InputError(f"cannot read result file: {e}", file=path) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[: e.start].count(b"\n") + 1
        raise InputError("not UTF-8 text", file=path, line=line) from None
    return parse_results_csv(text, str(path))


def format_results_csv(res: Results) -> str:
    """Results -> CSV text with header (``repr`` floats, so values round-trip exactly)."""
    out = [CSV_HEADER]
    for k in range(len(res)):
        R = " ".join(repr(float(x)) for x in res.R[k].ravel())
        t = " ".join(repr(float(x)) for x in res.t[k])
        out.append(f"{int(res.scene_id[k])},{int(res.im_id[k])},{int(res.obj_id[k])},{float(res.score[k])!r},"
                   f"{R},{t},{float(res.time[k])!r}")
    return "\n".join(out) + "\n"


def save_results_csv(path: PathLike, res: Results) -> None:
    """Write a BOP19 result CSV (atomic)."""
    with atomic_open(path, "w", encoding="utf-8", newline="") as f:
        f.write(format_results_csv(res))


# --------------------------------------------------------------------------------------------------


def _write_bop_json(path: PathLike, d: dict) -> None:
    """Write a BOP JSON dict with one top-level key per line (the layout the BOP toolkit writes)."""
    items = [f'  "{k}": {json.dumps(v, sort_keys=True)}' for k, v in d.items()]
    text = "{\n" + ",\n".join(items) + "\n}\n"
    with atomic_open(path, "w", encoding="utf-8") as f:
        f.write(text)


def scene_path(root: PathLike, split: str, scene_id: int) -> Path:
    """``root/split/SSSSSS``."""
    return Path(root) / split / f"{scene_id:06d}"
