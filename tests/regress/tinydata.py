"""Tiny BOP datasets for the regression tests, rendered on the fly with nerfpose.render.MeshRenderer.

Imported by the tests as ``from tinydata import make_tiny_dataset`` (pytest puts this folder on sys.path;
a ``from conftest import`` would get whichever folder's conftest was collected last).

The object is an asymmetric lumpy ellipsoid (a trimesh icosphere, displaced) with vertex colours that
vary with position; views on a hemisphere around it; NOCS = (xyz - bbox_min) / bbox_size, documented in
``ROOT/nocs_info.json``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from nerfpose.datasets import bop_io
from nerfpose.geometry import look_at


def make_object_mesh(seed: int = 0):
    """Asymmetric coloured mesh in mm (about 100 mm across), origin at its bbox centre."""
    import trimesh

    rng = np.random.default_rng(seed)
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    v = np.asarray(m.vertices).copy()
    d = np.ones(len(v))
    for _ in range(5):
        c = rng.normal(size=3)
        c /= np.linalg.norm(c)
        d += 0.25 * np.exp(-np.sum((v - c) ** 2, 1) / 0.3)
    v = v * d[:, None] * np.array([55.0, 40.0, 30.0])
    v -= 0.5 * (v.min(0) + v.max(0))
    col = np.clip(128 + 127 * np.sin(v / np.array([13.0, 17.0, 11.0]) + np.array([0.0, 1.0, 2.0])), 0, 255)
    mesh = trimesh.Trimesh(v, np.asarray(m.faces), process=False)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.concatenate(
        [col, np.full((len(v), 1), 255)], 1).astype(np.uint8))
    return mesh


def _colour_image(mesh, out, bg):
    faces = np.asarray(mesh.faces)
    vc = np.asarray(mesh.visual.vertex_colors)[:, :3].astype(np.float64)
    img = bg.copy()
    img[out.mask] = np.clip(out.interpolate(faces, vc), 0, 255)
    return img.astype(np.uint8)


def make_tiny_dataset(root: Path, n_train: int = 12, n_test: int = 4, width: int = 160, height: int = 120,
                      seed: int = 0, mesh=None, below: bool = False) -> dict:
    """Write a BOP dataset (train/000001, test/000001, models/, nocs_info.json) under ``root``: of
    ``mesh`` (default :func:`make_object_mesh`), seen from above, or with ``below`` from below (as the
    down capture of an object turned over sees it)."""
    from nerfpose.regress.functional import NocsMapping, encode_nocs_png
    from nerfpose.render import MeshRenderer

    rng = np.random.default_rng(seed)
    mesh = make_object_mesh(seed) if mesh is None else mesh
    v = np.asarray(mesh.vertices)
    mn, sz = v.min(0), v.max(0) - v.min(0)
    mapping = NocsMapping.from_bbox(mn, sz)
    root.mkdir(parents=True, exist_ok=True)
    (root / "models").mkdir(exist_ok=True)
    bop_io.save_ply(root / "models" / "obj_000001.ply", mesh)
    diam = float(np.max(np.linalg.norm(v[:, None] - v[None, ::7], axis=-1)))
    bop_io.save_models_info(root / "models" / "models_info.json",
                            {1: bop_io.ModelInfo(diameter=diam, min_xyz=mn, size_xyz=sz)})
    shutil.copytree(root / "models", root / "models_eval", dirs_exist_ok=True)
    (root / "nocs_info.json").write_text(json.dumps({"nocs": mapping.to_json()}))
    K = np.array([[180.0, 0, width / 2 - 0.5], [0, 180.0, height / 2 - 0.5], [0, 0, 1]])
    bop_io.save_dataset_camera(root / "camera.json", bop_io.DatasetCamera(K=K, width=width, height=height))
    r = MeshRenderer(v, np.asarray(mesh.faces), n_threads=1)
    targets = []
    for split, n in (("train", n_train), ("test", n_test)):
        sdir = root / split / "000001"
        for sub in ("rgb", "mask_visib", "mask", "nocs"):
            (sdir / sub).mkdir(parents=True, exist_ok=True)
        cams, gts, infos = {}, {}, {}
        for im_id in range(n):
            az = rng.uniform(0, 2 * np.pi)
            el = rng.uniform(np.radians(20), np.radians(70)) * (-1 if below else 1)
            dist = rng.uniform(320, 400)
            eye = dist * np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)])
            T = look_at(eye, rng.normal(size=3) * 5)
            out = r.render(K, T, width, height, roi=None, outputs=("tri_id", "bary", "xyz_obj"))
            bg = rng.uniform(0, 255, size=(1, 1, 3)) * np.ones((height, width, 3))
            bg += rng.normal(0, 20, size=bg.shape)
            img = _colour_image(mesh, out, bg)
            bop_io.save_png(sdir / "rgb" / f"{im_id:06d}.png", img)
            bop_io.save_mask(sdir / "mask_visib" / f"{im_id:06d}_000000.png", out.mask)
            bop_io.save_mask(sdir / "mask" / f"{im_id:06d}_000000.png", out.mask)
            nocs = encode_nocs_png(mapping.to_nocs(out.xyz_obj), out.mask)
            bop_io.save_png(sdir / "nocs" / f"{im_id:06d}_000000.png", nocs)
            box = bop_io.mask_bbox(out.mask)
            cams[im_id] = bop_io.SceneCamera(K=K)
            gts[im_id] = [bop_io.GtInstance(obj_id=1, R=T[:3, :3], t=T[:3, 3])]
            npx = int(out.mask.sum())
            infos[im_id] = [bop_io.GtInfo(bbox_obj=box, bbox_visib=box, px_count_all=npx, px_count_valid=npx,
                                          px_count_visib=npx, visib_fract=1.0)]
            if split == "test":
                targets.append(bop_io.Target(scene_id=1, im_id=im_id, obj_id=1, inst_count=1))
        bop_io.save_scene_camera(sdir / "scene_camera.json", cams)
        bop_io.save_scene_gt(sdir / "scene_gt.json", gts)
        bop_io.save_scene_gt_info(sdir / "scene_gt_info.json", infos)
    bop_io.save_test_targets(root / "test_targets_bop19.json", targets)
    return {"root": root, "mesh": mesh, "mapping": mapping, "K": K, "diameter": diam}
