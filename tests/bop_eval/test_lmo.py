"""Real LM-O data: the official toolkit's expected scores, and GT renders against real depth."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nerfpose.app.cli import main
from nerfpose.bop_eval.data import load_eval_data
from nerfpose.bop_eval.errors.mssd import mssd
from nerfpose.bop_eval.evaluate import _pairs, _row_images, _select_bop24, evaluate
from nerfpose.bop_eval.vsd_render import VsdRenderer
from nerfpose.datasets.bop_io import load_depth, load_results_csv

LMO_CSV = "cnos-fastsammegapose_lmo-test_16ab01bd-f020-4194-9750-d42fc7f875d2.csv"
LMO_GT_CSV = "gt-pbrreal-rgb-mmodel_lmo-test_lmo.csv"


@pytest.fixture(scope="module")
def expected(lmo):
    d = json.loads((lmo[1] / "expected_scores.json").read_text())
    b19 = next(v for k, v in d.items() if k.startswith("bop19"))
    b24 = next(v for k, v in d.items() if k.startswith("bop24"))
    return b19, b24


def test_cli_matches_official_scores(lmo, expected, tmp_path):
    root, resdir = lmo
    b19, b24 = expected
    out = tmp_path / "out"
    rc = main(["eval", str(resdir / LMO_CSV), str(resdir / LMO_GT_CSV), "--datasets-root", str(root),
               "--errors", "mssd,mspd", "--task", "all", "--out", str(out)])
    assert rc == 0
    s19 = json.loads((out / LMO_CSV[:-4] / "scores_bop19.json").read_text())
    s24 = json.loads((out / LMO_CSV[:-4] / "scores_bop24.json").read_text())
    e19, e24 = b19[LMO_CSV], b24[LMO_CSV]
    assert s19["bop19_average_recall_mssd"] == pytest.approx(e19["bop19_average_recall_mssd"], abs=1e-6)
    assert s19["bop19_average_recall_mspd"] == pytest.approx(e19["bop19_average_recall_mspd"], abs=1e-6)
    for k in ("bop24_mAP_mssd", "bop24_mAP_mspd", "bop24_mAP"):
        assert s24[k] == pytest.approx(e24[k], abs=1e-4), k
    g24 = json.loads((out / LMO_GT_CSV[:-4] / "scores_bop24.json").read_text())
    assert g24["bop24_mAP"] == pytest.approx(b24[LMO_GT_CSV]["bop24_mAP"], abs=1e-4)
    assert g24["bop24_mAP"] == pytest.approx(0.9678, abs=1e-4)
    assert (out / LMO_CSV[:-4] / "per_object.csv").read_text().startswith("obj_id,")
    assert "bop19_average_time_per_image" in s19


def test_hull_points_give_exact_mssd(lmo):
    root, resdir = lmo
    res = load_results_csv(resdir / LMO_CSV)
    data = load_eval_data(root, "lmo")
    row_img = _row_images(res, data)
    pr, pg = _pairs(_select_bop24(res, row_img, data, 100), res, row_img, data)
    for o in np.unique(res.obj_id[pr]):
        sel = res.obj_id[pr] == o
        m = data.model(int(o))
        args = (res.R[pr[sel]], res.t[pr[sel]], data.gt_R[pg[sel]], data.gt_t[pg[sel]])
        a = mssd(*args, m.hull_pts, m.sym_R, m.sym_t, diameter=m.diameter)
        b = mssd(*args, m.pts, m.sym_R, m.sym_t, diameter=m.diameter)
        assert len(m.hull_pts) < len(m.pts)
        assert np.array_equal(a, b)


def test_vsd_without_depth_is_input_error(lmo):
    root, resdir = lmo
    res = load_results_csv(resdir / LMO_CSV)
    from nerfpose.errors import InputError

    with pytest.raises(InputError, match="depth"):
        evaluate(res, root, "lmo", errors=("vsd", "mssd", "mspd"))


def test_gt_render_matches_real_depth_of_image_3(lmo):
    """The GT of LM-O test/000002 image 3 rendered (as for VSD) against the real Kinect depth."""
    root, _ = lmo
    data = load_eval_data(root, "lmo")
    k = int(np.flatnonzero((data.im_scene == 2) & (data.im_id == 3))[0])
    depth = load_depth(data.depth_path(k), float(data.im_depth_scale[k]))
    gts = np.flatnonzero(data.gt_image == k)
    models = {int(o): data.model(int(o)) for o in data.gt_obj[gts]}
    ren = VsdRenderer(models, data.width, data.height, data.info.vsd_delta)
    K = data.im_K[k]
    renders = {}
    zbuf = np.full((data.height, data.width), np.inf)
    for g in gts:
        out = ren.renderer(int(data.gt_obj[g])).render(K, np.r_[np.c_[data.gt_R[g], data.gt_t[g]], [[0, 0, 0, 1]]],
                                                         data.width, data.height, pixel_offset=0.5)
        d = out.full("depth")
        renders[g] = d
        zbuf = np.minimum(zbuf, np.where(d > 0, d, np.inf))
    medians = []
    for d in renders.values():
        front = (d > 0) & (d <= zbuf) & (depth > 0)
        if front.sum() < 50:
            continue
        medians.append(float(np.median(np.abs(depth[front] - d[front]))))
    assert len(medians) >= 5
    # PROVENANCE: median 2.8-18 mm per object (GT and Kinect depth disagree by a few mm).
    assert max(medians) < 25.0, medians
    assert min(medians) < 8.0, medians
