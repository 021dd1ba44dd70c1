"""A tiny synthetic BOP dataset with exact GT and rendered depth, plus perturbed estimates.

For tests and benchmarks of the evaluator (seeded, made on the fly in a temporary folder): three
objects (an asymmetric box, a cylinder with a continuous symmetry, a box with a listed discrete
symmetry), several instances per image with occlusions, depth rendered with
:class:`nerfpose.render.MeshRenderer` (with a hole of missing depth), ``scene_gt_info.json`` with
visib_fract from the bop19 visibility rule, and ``test_targets_bop19.json`` (visib_fract >= 0.1).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from nerfpose.bop_eval.errors.vsd import depth_to_dist, visib_mask
from nerfpose.datasets.bop_io import (
    DatasetCamera,
    GtInfo,
    GtInstance,
    ModelInfo,
    Results,
    SceneCamera,
    Target,
    save_dataset_camera,
    save_depth,
    save_models_info,
    save_scene_camera,
    save_scene_gt,
    save_scene_gt_info,
    save_test_targets,
)
from nerfpose.geometry import axis_angle_to_R, make_T, rotvec_to_R


def _meshes():
    import trimesh

    box = trimesh.creation.box(extents=(80.0, 50.0, 30.0))
    # Break the box's own symmetries with a bump so that "no symmetry listed" is the truth.
    bump = trimesh.creation.box(extents=(20.0, 20.0, 20.0))
    bump.apply_translation((30.0, 15.0, 20.0))
    asym = trimesh.util.concatenate([box, bump])
    cyl = trimesh.creation.cylinder(radius=30.0, height=70.0, sections=48)
    flip = trimesh.creation.box(extents=(100.0, 40.0, 24.0))
    return {1: asym, 2: cyl, 3: flip}


def _cylinder_rings(radius: float, height: float, sections: int, rings: int):
    """A closed cylinder about z with ``rings`` rings of ``sections`` vertices and two cap centres."""
    import trimesh

    ang = np.arange(sections) * (2.0 * math.pi / sections)
    zs = np.linspace(-height / 2, height / 2, rings)
    ring = np.stack([radius * np.cos(ang), radius * np.sin(ang)], axis=1)
    v = np.concatenate([np.c_[ring, np.full(sections, z)] for z in zs] + [[[0, 0, zs[0]], [0, 0, zs[-1]]]])
    f = []
    for r in range(rings - 1):
        a = r * sections + np.arange(sections)
        b = r * sections + (np.arange(sections) + 1) % sections
        f += [np.c_[a, b, b + sections], np.c_[a, b + sections, a + sections]]
    lo, hi = len(v) - 2, len(v) - 1
    a, b = np.arange(sections), (np.arange(sections) + 1) % sections
    top = (rings - 1) * sections
    f += [np.c_[np.full(sections, lo), b, a], np.c_[np.full(sections, hi), top + a, top + b]]
    return trimesh.Trimesh(v, np.concatenate(f), process=False)


def _bench_meshes():
    """The official toolkit's timing case (BOP_TOOLKIT_TIMING.md): a box with 4 symmetries, a
    cylinder with 630 (continuous about z, and a flip) of 1986 vertices, a blob with none."""
    import trimesh

    box = trimesh.creation.box(extents=(80.0, 50.0, 30.0))
    for _ in range(3):
        box = box.subdivide()
    cyl = _cylinder_rings(30.0, 70.0, sections=124, rings=16)
    blob = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    u = np.asarray(blob.vertices)
    r = 35.0 * (1.0 + 0.18 * np.sin(3 * u[:, 0] + 1.0) * np.cos(2 * u[:, 1]) + 0.1 * np.sin(5 * u[:, 2] + 0.5))
    blob = trimesh.Trimesh(u * r[:, None] * [1.0, 0.8, 0.7], blob.faces, process=False)
    return {1: box, 2: cyl, 3: blob}


def _bench_symmetries(oid: int):
    flip = {a: make_T(axis_angle_to_R(np.eye(3)[a], math.pi), np.zeros(3)) for a in range(3)}
    if oid == 1:
        return np.stack([flip[0], flip[1], flip[2]]), []
    if oid == 2:
        return flip[0][None], [(np.array([0.0, 0.0, 1.0]), np.zeros(3))]
    return np.zeros((0, 4, 4)), []


def _write_ply(path: Path, v: np.ndarray, f: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\nproperty float x\nproperty float y\n"
            f"property float z\nelement face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
    fv = np.zeros(len(f), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    fv["n"] = 3
    fv["v"] = f
    path.write_bytes(head.encode() + v.astype("<f4").tobytes() + fv.tobytes())


def _diameter(v: np.ndarray) -> float:
    from scipy.spatial.distance import pdist

    return float(pdist(v).max())


def image_targets(scene_id: int, im_id: int, insts: list[GtInstance], infos: list[GtInfo],
                  min_visib: float = 0.1) -> list[Target]:
    """The ``test_targets_bop19.json`` entries of one image: per object (in id order), the number of its GT
    instances with ``visib_fract >= min_visib``; objects with none are no target."""
    counts: dict[int, int] = {}
    for g, gi in zip(insts, infos):
        if gi.visib_fract >= min_visib:
            counts[g.obj_id] = counts.get(g.obj_id, 0) + 1
    return [Target(scene_id=scene_id, im_id=im_id, obj_id=oid, inst_count=counts[oid]) for oid in sorted(counts)]


def make_synthetic_bop(root: str | Path, name: str = "synthbop", width: int = 96, height: int = 72,
                       n_scenes: int = 2, n_images: int = 3, n_instances: int = 4, seed: int = 0,
                       depth_hole: bool = True, objects: str = "small") -> Path:
    """Write a synthetic BOP dataset ``root/name`` and return its folder.

    Args:
        width, height: image size (px). The focal length scales with the width.
        n_scenes, n_images: scenes and images per scene. n_instances: GT instances per image (objects
            drawn with replacement, so an image can hold several instances of one object).
        objects: ``small`` (an asymmetric box, a cylinder of 98 vertices with a continuous symmetry,
            a box with one listed flip) or ``bench`` (the toolkit timing case's objects: a box with
            4 symmetries, a 1986-vertex cylinder with 630, a 2562-vertex blob with none).
    """
    from nerfpose.render import MeshRenderer

    rng = np.random.default_rng(seed)
    root = Path(root) / name
    if objects not in ("small", "bench"):
        raise ValueError(f"objects must be 'small' or 'bench', not {objects!r}")
    meshes = _meshes() if objects == "small" else _bench_meshes()
    infos: dict[int, ModelInfo] = {}
    renderers = {}
    for oid, m in meshes.items():
        v = np.asarray(m.vertices, dtype=np.float32).astype(np.float64)
        f = np.asarray(m.faces, dtype=np.int64)
        _write_ply(root / "models_eval" / f"obj_{oid:06d}.ply", v, f)
        _write_ply(root / "models" / f"obj_{oid:06d}.ply", v, f)
        lo, hi = v.min(0), v.max(0)
        sd = np.zeros((0, 4, 4))
        sc = []
        if objects == "bench":
            sd, sc = _bench_symmetries(oid)
        elif oid == 2:
            sc = [(np.array([0.0, 0.0, 1.0]), np.zeros(3))]
        elif oid == 3:
            sd = make_T(axis_angle_to_R(np.array([0.0, 0.0, 1.0]), math.pi), np.zeros(3))[None]
        infos[oid] = ModelInfo(diameter=_diameter(v), min_xyz=lo, size_xyz=hi - lo, symmetries_discrete=sd,
                               symmetries_continuous=sc)
        renderers[oid] = MeshRenderer(v, f)
    save_models_info(root / "models_eval" / "models_info.json", infos)
    save_models_info(root / "models" / "models_info.json", infos)
    f_px = 1.1 * width
    K = np.array([[f_px, 0, width / 2 - 0.3], [0, f_px, height / 2 + 0.2], [0, 0, 1.0]])
    save_dataset_camera(root / "camera.json", DatasetCamera(K=K, width=width, height=height, depth_scale=0.1))
    targets: list[Target] = []
    for s in range(1, n_scenes + 1):
        sdir = root / "test" / f"{s:06d}"
        gts: dict[int, list[GtInstance]] = {}
        gtis: dict[int, list[GtInfo]] = {}
        cams: dict[int, SceneCamera] = {}
        for im in range(n_images):
            insts = []
            depths = []
            for _ in range(n_instances):
                oid = int(rng.integers(1, 4))
                R = rotvec_to_R(rng.normal(size=3) * 1.5)
                z = rng.uniform(450.0, 650.0)
                xy = rng.uniform(-0.28, 0.28, size=2) * z * np.array([width, height]) / f_px
                t = np.array([xy[0], xy[1], z])
                insts.append(GtInstance(obj_id=oid, R=R, t=t))
                depths.append(renderers[oid].render(K, make_T(R, t), width, height, roi="auto",
                                                    pixel_offset=0.5).full("depth"))
            stack = np.stack([np.where(d > 0, d, np.inf) for d in depths])
            scene_depth = stack.min(axis=0)
            scene_depth[~np.isfinite(scene_depth)] = 0.0
            if depth_hole:
                y0, x0 = int(rng.integers(0, height // 2)), int(rng.integers(0, width // 2))
                scene_depth[y0:y0 + height // 6, x0:x0 + width // 6] = 0.0
            save_depth(sdir / "depth" / f"{im:06d}.png", scene_depth.astype(np.float32), depth_scale=0.1)
            from nerfpose.datasets.bop_io import load_depth

            test_depth = load_depth(sdir / "depth" / f"{im:06d}.png", 0.1)
            dist_test = depth_to_dist(test_depth, K)
            infos_im = []
            for d in depths:
                dist = depth_to_dist(d, K)
                vis = visib_mask(dist_test, dist, 15.0)
                n_all = int((d > 0).sum())
                n_vis = int(vis.sum())
                infos_im.append(GtInfo(bbox_obj=(-1, -1, -1, -1), bbox_visib=(-1, -1, -1, -1), px_count_all=n_all,
                                       px_count_valid=int(((d > 0) & (test_depth > 0)).sum()), px_count_visib=n_vis,
                                       visib_fract=(n_vis / n_all if n_all else 0.0)))
            gts[im] = insts
            gtis[im] = infos_im
            cams[im] = SceneCamera(K=K, depth_scale=0.1)
            targets += image_targets(s, im, insts, infos_im)
        save_scene_gt(sdir / "scene_gt.json", gts)
        save_scene_gt_info(sdir / "scene_gt_info.json", gtis)
        save_scene_camera(sdir / "scene_camera.json", cams)
    save_test_targets(root / "test_targets_bop19.json", targets)
    return root


def make_estimates(dataset_dir: str | Path, per_gt: int = 3, seed: int = 1, rot_noise_deg: float = 6.0,
                   t_noise_mm: float = 8.0, extras: bool = True) -> Results:
    """Perturbed copies of every GT pose of a (synthetic) dataset as result rows.

    Per GT instance ``per_gt`` estimates with random rotation (degrees, normal) and translation (mm)
    noise, growing with the copy index. With ``extras``: an exact symmetric equivalent for symmetric
    objects, exact duplicates, score ties, a far-off wrong estimate and an estimate of an object that
    is not in the image. Times are one random value per image.
    """
    from nerfpose.datasets.bop_io import load_models_info, load_scene_gt

    rng = np.random.default_rng(seed)
    d = Path(dataset_dir)
    infos = load_models_info(d / "models_eval" / "models_info.json")
    rows = []
    for sdir in sorted(p for p in (d / "test").iterdir() if p.is_dir()):
        s = int(sdir.name)
        for im, insts in load_scene_gt(sdir / "scene_gt.json").items():
            tim = float(rng.uniform(0.1, 2.0))
            present = {g.obj_id for g in insts}
            for g in insts:
                for c in range(per_gt):
                    ang = np.deg2rad(rot_noise_deg * (c + 0.3)) * rng.normal(size=3) / math.sqrt(3)
                    R = g.R @ rotvec_to_R(ang)
                    t = g.t + rng.normal(size=3) * t_noise_mm * (c + 0.3)
                    rows.append(dict(scene_id=s, im_id=im, obj_id=g.obj_id, score=float(np.round(rng.uniform(), 2)),
                                     R=R, t=t, time=tim))
                if not extras:
                    continue
                info = infos[g.obj_id]
                if len(info.symmetries_discrete) or info.symmetries_continuous:
                    if info.symmetries_continuous:
                        axis, off = info.symmetries_continuous[0]
                        Rs = axis_angle_to_R(axis, 1.234)
                        ts = off - Rs @ off
                    else:
                        Rs, ts = info.symmetries_discrete[0][:3, :3], info.symmetries_discrete[0][:3, 3]
                    rows.append(dict(scene_id=s, im_id=im, obj_id=g.obj_id, score=0.5, R=g.R @ Rs,
                                     t=g.R @ ts + g.t, time=tim))
                if rng.uniform() < 0.5:  # exact duplicate of the last row (same score: a tie)
                    rows.append(dict(rows[-1]))
            if extras:
                oid = insts[0].obj_id
                rows.append(dict(scene_id=s, im_id=im, obj_id=oid, score=0.99, R=insts[0].R,
                                 t=insts[0].t + np.array([0.0, 0.0, 400.0]), time=tim))
                absent = [o for o in infos if o not in present]
                if absent:
                    rows.append(dict(scene_id=s, im_id=im, obj_id=absent[0], score=0.7, R=np.eye(3),
                                     t=np.array([0.0, 0.0, 500.0]), time=tim))
    return Results.from_rows(rows)
