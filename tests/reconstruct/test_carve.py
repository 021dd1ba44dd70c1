"""OBJ-NeRF carves what the masks cannot: a small open cup seen from 45-65 deg elevation, whose cavity
lies inside every silhouette (the visual hull fills it), is opened by the photo hull that seeds the fit
and stays open through the photometric fit; the exported
mesh, its mask renderer and the NOCS maps follow the carved geometry."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scenegen import make_scene  # noqa: E402

from nerfpose.metrics import mask_iou  # noqa: E402
from nerfpose.reconstruct import export  # noqa: E402
from nerfpose.reconstruct.render import render_image  # noqa: E402
from nerfpose.reconstruct.scene import load_scene  # noqa: E402
from nerfpose.reconstruct.train import ReconstructConfig, Reconstructor  # noqa: E402

# The fit of the cup (200 steps) and its export, end to end: in the full run; the photo hull that opens
# the cup (carve.py) is in the quick loop (test_photo_carve.py).
pytestmark = pytest.mark.slow

#: A tiny fit: two grids (3.4 and 1.7 mm voxels on the 66 mm cup), no surface stage; the photo hull
#: alone (the stereo carving, on by default, has its own fit test in test_stereo.py).
CARVE_TINY = dict(iters=200, surface_at=None, photo_carve=True, stereo_carve=False, carve_at=0.0, hull_od=0.3, grid=(24, 48), stage_at=(0.0, 0.4), occ_every=16, rays=2048,
                  hull_res=40)


def _board_from_obj(d: Path) -> np.ndarray:
    cam = json.loads((d / "scene_camera.json").read_text())["0"]
    gt = json.loads((d / "scene_gt.json").read_text())["0"][0]
    cw, co = np.eye(4), np.eye(4)
    cw[:3, :3], cw[:3, 3] = np.reshape(cam["cam_R_w2c"], (3, 3)), cam["cam_t_w2c"]
    co[:3, :3], co[:3, 3] = np.reshape(gt["cam_R_m2c"], (3, 3)), gt["cam_t_m2c"]
    return np.linalg.inv(cw) @ co


def _alpha(rec: Reconstructor, p_obj: np.ndarray, board_from_obj: np.ndarray) -> np.ndarray:
    """Alpha over one voxel (P,) of the field at cup-frame points (P, 3) mm."""
    nerf_from_obj = np.linalg.inv(rec.world_from_nerf()) @ board_from_obj
    p = p_obj @ nerf_from_obj[:3, :3].T + nerf_from_obj[:3, 3]
    with torch.no_grad():
        sig, _ = rec.field.query(torch.as_tensor(p, dtype=torch.float32), rgb=False)
        return (1 - torch.exp(-sig * rec.field.voxel_mm)).numpy()


@pytest.fixture(scope="module")
def cup(tmp_path_factory):
    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("cup") / "train" / "000001"
    mesh, board_from_obj, K, cams = make_scene(d, "cup", n_views=24, width=160, height=120, elev=(45.0, 65.0))
    # the cup's axis from 4 mm below the rim (model z -20, the opening) to 4 mm above the floor (z 16)
    axis = np.stack([np.zeros(13), np.zeros(13), np.linspace(-16.0, 12.0, 13)], -1)
    hull_alpha = _alpha(Reconstructor(load_scene(d), ReconstructConfig(**{**CARVE_TINY, "photo_carve": False})),
                        axis, board_from_obj)  # the seed from the masks alone
    rec = Reconstructor(load_scene(d), ReconstructConfig(**CARVE_TINY))
    seed_alpha = _alpha(rec, axis, board_from_obj)  # the photo hull's seed
    rec.fit()
    return {"rec": rec, "d": d, "axis": axis, "hull_alpha": hull_alpha, "seed_alpha": seed_alpha, "board_from_obj": board_from_obj,
            "mesh": mesh, "K": K, "cams": cams}


def test_fit_opens_the_cavity_the_visual_hull_fills(cup):
    rec, bfo = cup["rec"], cup["board_from_obj"]
    # the masks alone: the whole axis lies in the visual hull (the initial density is the hull's)
    assert cup["hull_alpha"].min() > 0.9 * (1 - np.exp(-rec.cfg.hull_od))
    assert np.median(cup["seed_alpha"]) < 0.05, cup["seed_alpha"]  # the photo hull is open before the fit
    a = _alpha(rec, cup["axis"], bfo)
    assert a.max() < 0.2, a  # carved: the inside is empty
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    wall = np.stack([28.5 * np.cos(ang), 28.5 * np.sin(ang), np.zeros(12)], -1)
    assert np.median(_alpha(rec, wall, bfo)) > 0.25  # and the 3 mm wall stays (1.7 mm voxels)
    sc = rec.scene
    bfn = rec.world_from_nerf()
    ious = []
    for i in range(0, len(sc.im_ids), 4):
        m = render_image(rec.field, sc.K[i], sc.cam_from_world[i] @ bfn, 160, 120, rec.s, rgb=False)["mask"] > 0.5
        ious.append(mask_iou(m, sc.mask[i]))
    assert min(ious) > 0.93, ious


def test_mesh_and_nocs_follow_the_carved_cavity(cup):
    """The exported mesh is open (a ray down the axis meets the floor, not a lid) and the NOCS map of a
    top view puts the cavity's pixels on the floor."""
    from nerfpose.render import MeshRenderer

    rec, bfo = cup["rec"], cup["board_from_obj"]
    bfn = rec.world_from_nerf()
    # as `nerfpose reconstruct` exports a fit seeded as a fog: the space no view sees empty filled
    model = export.extract_model(rec.field, bfn, views=rec.mask_views(8), floor_z_mm=0.0, fill_unseen=True)
    gtobj_from_obj = np.linalg.inv(bfo) @ model.board_from_obj
    # a camera 250 mm straight above the cup's axis looking down (board z points into the table)
    top = np.eye(4)  # cam axes = board axes: looking along board +z, down
    top[:3, 3] = -(bfo[:3, 3] - np.array([0.0, 0.0, 250.0]))
    K = cup["K"]
    cam_from_obj = top @ model.board_from_obj
    r = MeshRenderer(model.vertices, model.faces).render(K, cam_from_obj, 160, 120, roi=None, outputs=("mask", "xyz_obj", "depth"))
    xyz = r.full("xyz_obj", 0.0)
    depth = r.full("depth")
    u, v = int(round(K[0, 2])), int(round(K[1, 2]))
    win = (slice(v - 2, v + 3), slice(u - 2, u + 3))
    p_gt = xyz[win].reshape(-1, 3) @ gtobj_from_obj[:3, :3].T + gtobj_from_obj[:3, 3]
    assert np.all(p_gt[:, 2] > 10), p_gt[:, 2]  # the floor (model z 16), not the rim plane (z -20)
    img = render_image(rec.field, K, cam_from_obj @ model.obj_from_nerf, 160, 120, rec.s, depth_guide=depth, rgb=False)
    x = img["xyz"][win].reshape(-1, 3) @ model.obj_from_nerf[:3, :3].T + model.obj_from_nerf[:3, 3]
    x = x @ gtobj_from_obj[:3, :3].T + gtobj_from_obj[:3, 3]
    assert np.all(x[:, 2] > 10), x[:, 2]
