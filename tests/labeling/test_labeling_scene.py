"""The scene writer: BOP names, scene_gt_info values, report and preview."""

from __future__ import annotations

import json

import numpy as np

from nerfpose.datasets.bop_io import SceneCamera, load_mask, load_scene_gt_info, save_png, save_scene_camera
from nerfpose.labeling.scene import FrameLabel, gt_info, load_scene, mask_box, write_labels


def _scene(tmp_path, n=3, W=40, H=30):
    for i in range(n):
        save_png(tmp_path / "rgb" / f"{i:06d}.png", np.full((H, W, 3), 100 + i, np.uint8))
    save_scene_camera(tmp_path / "scene_camera.json", {i: SceneCamera(K=np.eye(3)) for i in range(n)})
    return load_scene(tmp_path)


def test_mask_box_and_info():
    m = np.zeros((30, 40), bool)
    m[5:9, 10:20] = True
    assert mask_box(m) == (10, 5, 9, 3)  # BOP's calc_2d_bbox: w = x_max - x_min
    assert mask_box(np.zeros((3, 3), bool)) == (-1, -1, -1, -1)
    v = m.copy()
    v[5:9, 15:20] = False
    info = gt_info(m, v)
    assert info.px_count_all == 40 and info.px_count_visib == 20 and info.visib_fract == 0.5
    assert info.bbox_visib == (10, 5, 4, 3)
    depth = np.zeros((30, 40), np.float32)
    depth[5:7] = 500.0
    assert gt_info(m, v, depth).px_count_valid == 20


def test_write_labels(tmp_path):
    sc = _scene(tmp_path)
    assert not sc.has_poses()
    labels = {}
    for i in sc.im_ids:
        m = np.zeros((30, 40), bool)
        m[2 + i:12, 3:20] = True
        labels[i] = FrameLabel(m, m, 0.9, ["touches_border"] if i == 1 else [])
    rep = write_labels(sc, labels, obj_id=5, method="import", preview=True)
    for i in sc.im_ids:
        assert np.array_equal(load_mask(tmp_path / "mask" / f"{i:06d}_000000.png"), labels[i].mask)
        assert (tmp_path / "mask_visib" / f"{i:06d}_000000.png").is_file()
        assert (tmp_path / "preview" / f"{i:06d}.png").is_file()
    assert (tmp_path / "preview" / "contact_sheet.png").is_file()
    info = load_scene_gt_info(tmp_path / "scene_gt_info.json")
    assert info[2][0].bbox_obj == (3, 4, 16, 7)
    assert info[2][0].px_count_all == 17 * 8
    on_disk = json.loads((tmp_path / "labeling_report.json").read_text())
    assert on_disk == rep
    assert rep["obj_id"] == 5 and rep["frames"]["1"]["flags"] == ["touches_border"]
    assert rep["summary"]["n_flagged"] == 1
