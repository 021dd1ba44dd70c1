"""Round trips and typed errors of the BOP file I/O."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nerfpose.datasets import bop_io as io
from nerfpose.errors import InputError


def _rot(seed: int) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.random(random_state=seed).as_matrix()


def test_scene_camera_round_trip(tmp_path):
    K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
    cams = {3: io.SceneCamera(K=K, depth_scale=0.1, R_cam_from_world=_rot(1), t_cam_from_world=np.array([1.0, -2.0, 500.0])),
            0: io.SceneCamera(K=K)}
    p = tmp_path / "scene_camera.json"
    io.save_scene_camera(p, cams)
    back = io.load_scene_camera(p)
    assert list(back) == [0, 3]
    assert back[0].R_cam_from_world is None and back[0].cam_from_world is None
    np.testing.assert_array_equal(back[3].K, K)
    np.testing.assert_array_equal(back[3].R_cam_from_world, cams[3].R_cam_from_world)
    assert back[3].depth_scale == 0.1
    assert back[3].cam_from_world.shape == (4, 4)


def test_scene_gt_and_info_round_trip(tmp_path):
    gts = {5: [io.GtInstance(1, _rot(2), np.array([1.5, 2.5, 900.0])), io.GtInstance(7, _rot(3), np.zeros(3))]}
    io.save_scene_gt(tmp_path / "scene_gt.json", gts)
    back = io.load_scene_gt(tmp_path / "scene_gt.json")
    assert [g.obj_id for g in back[5]] == [1, 7]
    np.testing.assert_array_equal(back[5][0].R, gts[5][0].R)
    infos = {5: [io.GtInfo((1, 2, 3, 4), (1, 2, 3, 3), 100, 90, 80, 0.8)]}
    io.save_scene_gt_info(tmp_path / "scene_gt_info.json", infos)
    assert io.load_scene_gt_info(tmp_path / "scene_gt_info.json") == infos


def test_models_info_round_trip(tmp_path):
    sym = np.eye(4)
    sym[:3, :3] = np.diag([-1.0, -1.0, 1.0])
    infos = {1: io.ModelInfo(diameter=102.1, min_xyz=np.array([-1.0, -2, -3]), size_xyz=np.array([2.0, 4, 6]),
                             symmetries_discrete=sym[None],
                             symmetries_continuous=[(np.array([0.0, 0, 1]), np.zeros(3))])}
    p = tmp_path / "models_info.json"
    io.save_models_info(p, infos)
    back = io.load_models_info(p)[1]
    assert back.diameter == 102.1
    np.testing.assert_array_equal(back.symmetries_discrete, sym[None])
    np.testing.assert_array_equal(back.symmetries_continuous[0][0], [0, 0, 1])
    raw = json.loads(p.read_text())
    assert raw["1"]["min_x"] == -1.0 and len(raw["1"]["symmetries_discrete"][0]) == 16


def test_targets_round_trip(tmp_path):
    t = [io.Target(2, 3, 1, 1), io.Target(2, 3, 5, 2)]
    io.save_test_targets(tmp_path / "t.json", t)
    assert io.load_test_targets(tmp_path / "t.json") == t


def test_depth_and_mask_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    depth = np.round(rng.uniform(300, 1500, (12, 16)), 1).astype(np.float32)
    depth[0, 0] = 0
    io.save_depth(tmp_path / "d.png", depth, depth_scale=0.1)
    back = io.load_depth(tmp_path / "d.png", depth_scale=0.1)
    assert back.dtype == np.float32
    np.testing.assert_allclose(back, depth, atol=0.051)
    assert back[0, 0] == 0
    m = rng.uniform(size=(7, 9)) > 0.5
    io.save_mask(tmp_path / "m.png", m)
    np.testing.assert_array_equal(io.load_mask(tmp_path / "m.png"), m)


def test_mask_bbox_is_calc_2d_bbox():
    """BOP boxes as bop_toolkit's calc_2d_bbox writes them: w = x_max - x_min (a one-pixel mask: w = 0)."""
    m = np.zeros((30, 40), bool)
    m[5:9, 10:20] = True
    assert io.mask_bbox(m) == (10, 5, 9, 3)
    one = np.zeros((30, 40), bool)
    one[7, 3] = True
    assert io.mask_bbox(one) == (3, 7, 0, 0)
    assert io.mask_bbox(np.zeros((3, 3), bool)) == (-1, -1, -1, -1)
    rng = np.random.default_rng(0)
    r = rng.random((50, 60)) > 0.97
    ys, xs = np.nonzero(r)
    assert io.mask_bbox(r) == (xs.min(), ys.min(), xs.max() - xs.min(), ys.max() - ys.min())


def test_results_csv_round_trip(tmp_path):
    rows = [dict(scene_id=2, im_id=3, obj_id=1, score=0.9, R=_rot(4), t=[1.0, 2.0, 3.0], time=0.5),
            dict(scene_id=2, im_id=3, obj_id=5, score=0.1, R=_rot(5), t=[4.0, 5.0, 6.0], time=0.5)]
    res = io.Results.from_rows(rows)
    p = tmp_path / "m_lmo-test.csv"
    io.save_results_csv(p, res)
    back = io.load_results_csv(p)
    np.testing.assert_array_equal(back.R, res.R)  # repr floats round-trip exactly
    np.testing.assert_array_equal(back.t, res.t)
    assert back.line.tolist() == [2, 3]


@pytest.mark.parametrize(
    ("text", "line", "field"),
    [
        ("scene_id,im_id,obj_id,score,R,t,time\n1,2,3,0.5,1 0 0 0 1 0 0 0 1,0 0 0\n", 2, None),
        ("1,2,x,0.5,1 0 0 0 1 0 0 0 1,0 0 0,1\n", 1, "obj_id"),
        ("1,2,3,0.5,1 0 0 0 1 0 0 0,0 0 0,1\n", 1, "R"),
        ("1,2,3,0.5,1 0 0 0 1 0 0 0 1,0 0 zz,1\n", 1, "t"),
        ("1,2,3,0.5,1 0 0 0 1 0 0 0 1,0 0 0,1\n\n1,2,3,0.5,1 0 0 0 1 0 0 0 1,0 0 0,1\n", 2, None),
    ],
)
def test_results_csv_errors_name_line_and_field(text, line, field):
    with pytest.raises(InputError) as e:
        io.parse_results_csv(text, "r.csv")
    assert e.value.line == line
    assert e.value.field == field
    assert "r.csv" in str(e.value)


def test_results_csv_accepts_crlf_nan_and_no_header():
    res = io.parse_results_csv("1,2,3,0.5,1 0 0 0 1 0 0 0 1,nan 0 0,1\r\n", "r.csv")
    assert len(res) == 1 and np.isnan(res.t[0, 0])


def test_json_errors_are_typed(tmp_path):
    p = tmp_path / "scene_gt.json"
    p.write_text('{"1": [{"obj_id": 1, "cam_R_m2c": [1, 0, 0], "cam_t_m2c": [0, 0, 0]}]}')
    with pytest.raises(InputError, match="cam_R_m2c"):
        io.load_scene_gt(p)
    p.write_text('{"1": [\n{"obj_id": 1,,}]}')
    with pytest.raises(InputError) as e:
        io.load_scene_gt(p)
    assert e.value.line == 2
    with pytest.raises(InputError, match="not found"):
        io.load_scene_camera(tmp_path / "missing.json")


@pytest.mark.parametrize("t, ok", [
    ("[0, 0.5, 1e308]", True),  # finite, though their sum overflows
    ("[1, 2, 3]", True),
    ("[0, true, 1]", "element 1 is not a number"),
    ('[0, "1", 1]', "element 1 is not a number"),
    ("[0, NaN, 1]", "NaN or infinity"),
    ("[1e308, -Infinity, 1]", "NaN or infinity"),
    ("[0, 1]", "a list of 3 numbers"),
])
def test_gt_numbers_are_checked(tmp_path, t, ok):
    """The fast conversion of plain JSON numbers keeps every check of the element-wise one."""
    p = tmp_path / "scene_gt.json"
    p.write_text('{"1": [{"obj_id": 1, "cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": ' + t + '}]}')
    if ok is True:
        assert np.array_equal(io.load_scene_gt(p)[1][0].t, np.array(json.loads(t), np.float64))
    else:
        with pytest.raises(InputError, match=ok) as e:
            io.load_scene_gt(p)
        assert e.value.field == "1/0/cam_t_m2c"
