"""Photo-consistent carving of the visual hull (nerfpose.reconstruct.carve): on a small open cup seen
from 45-65 deg elevation the masks' hull fills the cavity and the carving empties it, keeping the
wall and the floor; on a convex object it carves none of the solid."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scenegen import make_scene  # noqa: E402

from nerfpose.reconstruct.carve import photo_carve  # noqa: E402
from nerfpose.reconstruct.field import size_estimate, triangulate_centres, visual_hull  # noqa: E402
from nerfpose.reconstruct.scene import load_scene  # noqa: E402


def _inside(mesh, p: np.ndarray) -> np.ndarray:
    """Bool (...,): points (..., 3) inside the closed mesh."""
    import open3d as o3d

    sc = o3d.t.geometry.RaycastingScene()
    sc.add_triangles(o3d.core.Tensor(np.asarray(mesh.vertices, np.float32)),
                     o3d.core.Tensor(np.asarray(mesh.faces, np.uint32)))
    occ = sc.compute_occupancy(o3d.core.Tensor(p.reshape(-1, 3).astype(np.float32)), nthreads=1, nsamples=3)
    return occ.numpy().reshape(p.shape[:-1]) > 0.5


def hull_scene(d: Path, kind: str, elev):
    """A tiny scene of ``kind`` (24 views, 160x120) and its visual hull on a 48-voxel grid whose box ends
    1 mm below the board plane (as the fit's, board_clip_mm). Returns (mesh, scene, object centre (3,)
    world mm, hull (nz, ny, nx), lo, hi, voxel centres in the model frame (nz, ny, nx, 3) mm, voxel mm)."""
    mesh, board_from_obj, _, _ = make_scene(d, kind, n_views=24, width=160, height=120, elev=elev)
    sc = load_scene(d)
    K, T = sc.K, sc.cam_from_world
    c = triangulate_centres(K, T, sc.box_centre)
    r = size_estimate(sc.mask, K, T, c)
    lo, hi = c - 1.5 * r, c + 1.5 * r
    hi[2] = 1.0
    hull, lo, hi = visual_hull(sc.mask, K, T, lo, hi, 48, 1)
    nz, ny, nx = hull.shape
    vox = (hi - lo) / (np.array([nx, ny, nz]) - 1)
    Z, Y, X = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    p = lo + np.stack([X, Y, Z], -1).reshape(-1, 3) * vox
    obj_from_board = np.linalg.inv(board_from_obj)
    p_obj = (p @ obj_from_board[:3, :3].T + obj_from_board[:3, 3]).reshape(nz, ny, nx, 3)
    return mesh, sc, c, hull, lo, hi, p_obj, float(vox.max())


def cup_regions(mesh, hull: np.ndarray, p: np.ndarray, vox: float) -> dict:
    """Voxel masks of the tiny cup (grid points ``p`` (..., 3) in its model frame, mm; voxel ``vox`` mm):
    ``core`` the cavity (model z -20 is the rim, the floor's top at z 16), ``low`` its lower half, ``wall``
    and ``floor`` the GT solid inside the visual hull ``hull``."""
    r = np.hypot(p[..., 0], p[..., 1])
    core = (r < 27.0 - 2 * vox) & (p[..., 2] > -20.0 + vox) & (p[..., 2] < 16.0 - 2 * vox)
    solid = _inside(mesh, p)
    return {"core": core, "low": core & (p[..., 2] > 0.0),
            "wall": solid & hull & (r > 27.0) & (p[..., 2] < 18.0),
            "floor": solid & hull & (r < 24.0) & (p[..., 2] > 16.0) & (p[..., 2] < 20.0)}


def _hull_and_carve(d: Path, kind: str, elev):
    mesh, sc, _, hull, lo, hi, p_obj, vox = hull_scene(d, kind, elev)
    carved, stats = photo_carve(hull, lo, hi, sc.rgb, sc.mask, sc.K, sc.cam_from_world)
    return mesh, hull, carved, stats, p_obj, vox


def test_carving_opens_the_cup_and_keeps_its_wall_and_floor(tmp_path):
    mesh, hull, carved, stats, p, vox = _hull_and_carve(tmp_path / "cup", "cup", (45.0, 65.0))
    reg = cup_regions(mesh, hull, p, vox)
    core, wall, floor = reg["core"], reg["wall"], reg["floor"]
    assert hull[core].mean() > 0.95  # the visual hull fills the cavity's core
    assert carved[core].mean() < 0.4, carved[core].mean()
    assert carved[wall].mean() > 0.9, carved[wall].mean()
    assert carved[floor].mean() > 0.9, carved[floor].mean()
    assert stats.after < stats.before and stats.layers > 1


@pytest.mark.parametrize("kind", ["blob", "box"])
def test_carving_leaves_a_convex_object_solid(tmp_path, kind):
    mesh, hull, carved, stats, p, vox = _hull_and_carve(tmp_path / kind, kind, (20.0, 70.0))
    solid = _inside(mesh, p)
    inside = solid & hull
    assert (inside & ~carved).sum() <= 0.02 * inside.sum(), ((inside & ~carved).sum(), inside.sum())
