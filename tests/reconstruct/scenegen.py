"""Tiny weak-label scenes rendered on the fly (trimesh primitives with vertex colours on a board).

Used by the tests (and the benchmark as a fallback); world = board frame, mm, up = -z.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from nerfpose.datasets import bop_io
from nerfpose.geometry import look_at, make_T
from nerfpose.render import MeshRenderer


def make_object(kind: str = "blob", seed: int = 0):
    """A coloured mesh (trimesh) in its model frame (mm), about 60-80 mm across, asymmetric."""
    import trimesh

    if kind == "box":
        m = trimesh.creation.box((60.0, 40.0, 30.0))
    elif kind == "cup":
        return make_cup()
    else:
        m = trimesh.creation.icosphere(subdivisions=4, radius=30.0)
        v = m.vertices.copy()
        rng = np.random.default_rng(seed)
        # Smooth asymmetric bumps: a few radial Gaussians.
        for _ in range(5):
            c = rng.normal(size=3)
            c /= np.linalg.norm(c)
            amp = rng.uniform(4, 10)
            v += (amp * np.exp(-8 * (1 - (v / 30.0) @ c)))[:, None] * (v / 30.0)
        v *= np.array([1.3, 1.0, 0.8])
        m = trimesh.Trimesh(v, m.faces, process=False)
    v = m.vertices
    u = (v - v.min(0)) / np.ptp(v, axis=0)
    col = np.stack([0.2 + 0.7 * u[:, 0], 0.3 + 0.5 * (np.sin(v[:, 1] / 6) * 0.5 + 0.5), 0.9 - 0.6 * u[:, 2]], -1)
    m.visual.vertex_colors = np.c_[(col * 255).astype(np.uint8), np.full(len(v), 255, np.uint8)]
    return m


def make_cup():
    """An open cup (trimesh, mm): outer radius 30, 40 tall, 3 mm wall, 4 mm floor, its opening toward
    model -z (up, once rested on the board by :func:`make_scene`); stripes outside, a checker inside
    (texture that photometric consistency can place)."""
    import trimesh

    from nerfpose.synth.objects import _lathe

    prof = [(0.0, -20.0), (30.0, -20.0), (30.0, 20.0), (27.0, 20.0), (27.0, -16.0), (0.0, -16.0)]
    v, f, _ = _lathe(prof, 48, seg=2.5)
    v[:, 2] *= -1  # the opening toward -z
    f = f[:, ::-1]
    r = np.hypot(v[:, 0], v[:, 1])
    ang = np.arctan2(v[:, 1], v[:, 0])
    inner = (r < 28.5) & (v[:, 2] < 15.5)
    check = ((np.floor(ang / (np.pi / 8)) + np.floor(v[:, 2] / 8.0)) % 2 == 0)
    col = np.where(inner[:, None], np.where(check[:, None], [0.95, 0.85, 0.2], [0.15, 0.3, 0.8]),
                   np.where((np.floor(ang / (np.pi / 5)) % 2 == 0)[:, None], [0.8, 0.2, 0.2], [0.9, 0.9, 0.9]))
    m = trimesh.Trimesh(v, f, process=False)
    m.visual.vertex_colors = np.c_[(col * 255).astype(np.uint8), np.full(len(v), 255, np.uint8)]
    return m


def hemisphere_cams(n: int, radius: float, target: np.ndarray, seed: int = 0, elev=(20.0, 70.0)) -> np.ndarray:
    """(n, 4, 4) ``cam_from_world`` on a hemisphere above the board (up = -z) looking at ``target``."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        az = 2 * np.pi * (i + rng.uniform(0, 0.5)) / n * 2.3
        el = np.radians(rng.uniform(*elev))
        eye = target + radius * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
        out.append(look_at(eye, target, up=(0.0, 0.0, -1.0)))
    return np.stack(out)


def write_scene(scene_dir: Path, mesh, board_from_obj: np.ndarray, cams: np.ndarray, K: np.ndarray,
                width: int, height: int, bg=(90, 90, 90)) -> None:
    """Render ``mesh`` at ``board_from_obj`` from ``cams`` (cam_from_world) into a weak-label scene + GT."""
    scene_dir = Path(scene_dir)
    r = MeshRenderer.from_trimesh(mesh)
    vcol = np.asarray(mesh.visual.vertex_colors)[:, :3].astype(np.float64)
    faces = np.asarray(mesh.faces)
    cams_json, gt, info = {}, {}, {}
    for i, cam_from_world in enumerate(cams):
        cam_from_obj = cam_from_world @ board_from_obj
        out = r.render(K, cam_from_obj, width, height, roi=None, outputs=("tri_id", "bary"))
        mask = out.mask
        img = np.empty((height, width, 3), np.uint8)
        img[:] = bg
        img[mask] = np.clip(out.interpolate(faces, vcol), 0, 255).astype(np.uint8)
        bop_io.save_png(scene_dir / "rgb" / f"{i:06d}.png", img)
        bop_io.save_mask(scene_dir / "mask_visib" / f"{i:06d}_000000.png", mask)
        bop_io.save_mask(scene_dir / "mask" / f"{i:06d}_000000.png", mask)
        box = list(bop_io.mask_bbox(mask))
        cams_json[str(i)] = {"cam_K": K.ravel().tolist(), "depth_scale": 1.0,
                             "cam_R_w2c": cam_from_world[:3, :3].ravel().tolist(),
                             "cam_t_w2c": cam_from_world[:3, 3].tolist()}
        gt[str(i)] = [{"obj_id": 1, "cam_R_m2c": cam_from_obj[:3, :3].ravel().tolist(),
                       "cam_t_m2c": cam_from_obj[:3, 3].tolist()}]
        info[str(i)] = [{"bbox_obj": box, "bbox_visib": box, "px_count_all": int(mask.sum()),
                         "px_count_valid": int(mask.sum()), "px_count_visib": int(mask.sum()), "visib_fract": 1.0}]
    for name, d in (("scene_camera.json", cams_json), ("scene_gt.json", gt), ("scene_gt_info.json", info)):
        (scene_dir / name).write_text(json.dumps(d))


def make_scene(scene_dir: Path, kind: str = "blob", n_views: int = 24, width: int = 160, height: int = 120,
               seed: int = 0, elev=(20.0, 70.0)):
    """A full tiny scene; returns (mesh, board_from_obj (4, 4), K (3, 3), cams (n, 4, 4))."""
    mesh = make_object(kind, seed)
    a = np.radians(25.0)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])
    # Rest the object on the board: its highest model z (toward +z = into the board) at z = 0.
    t = np.array([120.0, 90.0, -float(mesh.vertices[:, 2].max())])
    board_from_obj = make_T(R, t)
    f = 1.1 * width
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    target = board_from_obj[:3, 3]
    cams = hemisphere_cams(n_views, 300.0, target, seed=seed, elev=elev)
    write_scene(scene_dir, mesh, board_from_obj, cams, K, width, height)
    return mesh, board_from_obj, K, cams
