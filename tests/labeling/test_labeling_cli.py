"""`nerfpose label` end to end on a tiny synthetic capture (160x120, 12 frames)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nerfpose.app.cli import main
from nerfpose.datasets.bop_io import load_mask, load_rgb, load_scene_camera, load_scene_gt_info, save_png
from nerfpose.labeling.board import TRACE_STAGES, BoardConfig, label_board
from nerfpose.labeling.scene import mask_box
from nerfpose.metrics import mask_iou


def _ious(scene, out=None):
    out = out or scene
    ids = sorted(int(p.stem) for p in (scene / "rgb").glob("*.png"))
    return np.array([mask_iou(load_mask(out / "mask" / f"{i:06d}_000000.png"),
                              load_mask(scene / "gt_mask" / f"{i:06d}_000000.png")) for i in ids])


def test_board_method(tiny_scene, capsys):
    rc = main(["label", str(tiny_scene), "--voxels", "300000", "--preview"])
    assert rc == 0
    ious = _ious(tiny_scene)
    assert np.median(ious) > 0.85, ious  # tiny images: the object is ~40 px wide
    info = load_scene_gt_info(tiny_scene / "scene_gt_info.json")
    rep = json.loads((tiny_scene / "labeling_report.json").read_text())
    assert rep["method"] == "board" and rep["n_frames"] == 12
    for i, entries in info.items():
        gt = load_mask(tiny_scene / "gt_mask" / f"{i:06d}_000000.png")
        assert np.max(np.abs(np.array(entries[0].bbox_obj) - np.array(mask_box(gt)))) <= 6  # 2 px at 640x480: benchmark
        assert 0.5 <= rep["frames"][str(i)]["consistency"] <= 1.0
    assert (tiny_scene / "preview" / "contact_sheet.png").is_file()


def test_board_method_needs_poses(tiny_scene, capsys):
    cams = json.loads((tiny_scene / "scene_camera.json").read_text())
    for v in cams.values():
        v.pop("cam_R_w2c")
        v.pop("cam_t_w2c")
    (tiny_scene / "scene_camera.json").write_text(json.dumps(cams))
    rc = main(["label", str(tiny_scene), "--method", "board"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "nerfpose capture" in err and "scene_camera.json" in err
    assert not (tiny_scene / "mask").exists()


def test_object_leaving_the_image_is_flagged(tiny_scene):
    ids = sorted(int(p.stem) for p in (tiny_scene / "rgb").glob("*.png"))
    cams = load_scene_camera(tiny_scene / "scene_camera.json")
    imgs = {i: load_rgb(tiny_scene / "rgb" / f"{i:06d}.png") for i in ids}
    Ks = {i: cams[i].K.copy() for i in ids}
    # frame 5 re-framed: the image content moves 70 px right, so the object leaves at the right edge
    s = 70
    im = imgs[5]
    shifted = np.zeros_like(im)
    shifted[:, s:] = im[:, :-s]
    imgs[5] = shifted
    Ks[5][0, 2] += s
    res = label_board(imgs, ids, Ks, {i: cams[i].cam_from_world for i in ids}, load_board_spec(tiny_scene),
                      160, 120, _cfg())
    assert "object_leaves_image" in res.flags[5]
    assert sum("object_leaves_image" in f for f in res.flags.values()) <= 2
    assert res.masks[5][:, -1].any()  # the mask runs to the edge, it is not shrunk
    assert not any("hull_off_board" in f for f in res.flags.values())  # the hull rests on the board


def test_trace_reports_the_stages_in_order(tiny_scene):
    """``label_board(trace=)`` reports each frame's hull silhouette and its mask after each stage, in
    the order of TRACE_STAGES, the last being the returned mask; tracing changes no mask."""
    ids = sorted(int(p.stem) for p in (tiny_scene / "rgb").glob("*.png"))
    cams = load_scene_camera(tiny_scene / "scene_camera.json")
    imgs = {i: load_rgb(tiny_scene / "rgb" / f"{i:06d}.png") for i in ids}
    args = (imgs, ids, {i: cams[i].K for i in ids}, {i: cams[i].cam_from_world for i in ids},
            load_board_spec(tiny_scene), 160, 120, _cfg())
    seen: dict[int, list] = {i: [] for i in ids}
    res = label_board(*args, trace=lambda i, stage, m: seen[i].append((stage, m)))
    plain = label_board(*args)
    order = {s: k for k, s in enumerate(TRACE_STAGES)}
    for i in ids:
        stages = [s for s, _ in seen[i]]
        assert stages[0] == "hull" and stages[-1] == "final", stages
        assert [order[s] for s in stages] == sorted(order[s] for s in stages), stages  # in order, each once
        assert len(set(stages)) == len(stages)
        assert set(stages) == set(TRACE_STAGES) - {"grabcut"}  # the default settings run all but GrabCut
        masks = dict(seen[i])
        assert all(m.shape == (120, 160) and m.dtype == bool for m in masks.values())
        np.testing.assert_array_equal(masks["final"], res.masks[i])
        np.testing.assert_array_equal(res.masks[i], plain.masks[i])
        # the consistency is the final mask's IoU with the hull's silhouette
        assert mask_iou(masks["final"], masks["hull"]) == pytest.approx(res.consistency[i])
    # the trim keeps nothing the hull does not hold
    assert all(not (dict(seen[i])["trim"] & ~dict(seen[i])["hull"]).any() for i in ids)


def _cfg(n_voxels: int = 200_000) -> BoardConfig:
    """The board method's default settings with a coarser hull (the tiny frames need no finer)."""
    cfg = BoardConfig()
    cfg.hull.n_voxels = n_voxels
    return cfg


def load_board_spec(scene):
    from nerfpose.capture.board import load_board

    return load_board(scene / "board.yaml")


def test_grabcut_and_import_and_depth(tiny_scene, tiny_capture, tmp_path):
    ids = sorted(int(p.stem) for p in (tiny_scene / "rgb").glob("*.png"))
    boxes = {}
    for i in ids:
        x, y, w, h = mask_box(load_mask(tiny_scene / "gt_mask" / f"{i:06d}_000000.png"))
        boxes[str(i)] = [x - 2, y - 2, w + 4, h + 4]
    (tmp_path / "boxes.json").write_text(json.dumps(boxes))
    out = tmp_path / "gc"
    assert main(["label", str(tiny_scene), "--method", "grabcut", "--boxes", str(tmp_path / "boxes.json"),
                 "--out", str(out)]) == 0
    assert np.median(_ious(tiny_scene, out)) > 0.7

    # import: the GT masks under another name pattern come back unchanged
    for i in ids:
        save_png(tmp_path / "m" / f"obj_{i}.png", load_mask(tiny_scene / "gt_mask" / f"{i:06d}_000000.png")
                 .astype(np.uint8) * 200)
    out = tmp_path / "imp"
    assert main(["label", str(tiny_scene), "--method", "import", "--masks", str(tmp_path / "m"),
                 "--pattern", "obj_{im_id}.png", "--out", str(out)]) == 0
    assert np.all(_ious(tiny_scene, out) == 1.0)
    # ... and their boxes are the BOP boxes the generator wrote for them (calc_2d_bbox: w = x_max - x_min)
    gt_info = load_scene_gt_info(tiny_capture / "gt" / "train" / "000001" / "scene_gt_info.json")
    got = load_scene_gt_info(out / "scene_gt_info.json")
    assert {i: got[i][0].bbox_visib for i in ids} == {i: gt_info[i][0].bbox_visib for i in ids}
    assert main(["label", str(tiny_scene), "--method", "import", "--masks", str(tmp_path / "m"),
                 "--pattern", "x_{im_id}.png", "--out", str(out)]) == 2

    # depth: the synthetic depth holds the whole scene; the object is what rises above the board
    out = tmp_path / "dep"
    assert main(["label", str(tiny_scene), "--method", "depth", "--out", str(out)]) == 0
    assert np.median(_ious(tiny_scene, out)) > 0.85


def test_sam_without_checkpoint_is_a_clear_error(tiny_scene, tmp_path, capsys):
    (tmp_path / "b.json").write_text(json.dumps({str(i): [10, 10, 20, 20] for i in range(12)}))
    assert main(["label", str(tiny_scene), "--method", "sam", "--boxes", str(tmp_path / "b.json")]) == 2
    assert "--sam-checkpoint" in capsys.readouterr().err


def test_refuses_to_replace_masks_it_did_not_write(tiny_scene, capsys):
    import shutil

    shutil.copytree(tiny_scene / "gt_mask", tiny_scene / "mask_visib")  # e.g. a synthetic capture's GT
    before = sorted((p.name, p.read_bytes()) for p in (tiny_scene / "mask_visib").glob("*.png"))
    args = ["label", str(tiny_scene), "--method", "import", "--masks", str(tiny_scene / "gt_mask"),
            "--pattern", "{im_id:06d}_000000.png"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "mask_visib" in err and "--overwrite" in err
    assert sorted((p.name, p.read_bytes()) for p in (tiny_scene / "mask_visib").glob("*.png")) == before
    assert not (tiny_scene / "labeling_report.json").exists()
    assert main(args + ["--overwrite"]) == 0
    assert main(args) == 0  # now labeling's own masks: replaced without asking


def test_grabcut_reads_bop_boxes_of_frames_that_do_not_see_the_object(tiny_scene, tmp_path):
    """A ``scene_gt_info.json`` as the boxes file: BOP writes [-1, -1, -1, -1] where the object is not
    visible; that frame gets an empty mask, flagged, and the others are labelled as usual (frame 7's
    GrabCut lost the object in its 5th iteration and gave an empty mask before run_grabcut kept the
    last iteration that holds some of it)."""
    from nerfpose.errors import InputError
    from nerfpose.labeling.cli import load_boxes

    ids = sorted(int(p.stem) for p in (tiny_scene / "rgb").glob("*.png"))
    info = {}
    for i in ids:
        x, y, w, h = mask_box(load_mask(tiny_scene / "gt_mask" / f"{i:06d}_000000.png"))
        info[str(i)] = [{"bbox_obj": [x, y, w, h], "bbox_visib": [x - 2, y - 2, w + 4, h + 4]}]
    info["3"][0]["bbox_visib"] = [-1, -1, -1, -1]
    (tmp_path / "info.json").write_text(json.dumps(info))
    out = tmp_path / "gc"
    assert main(["label", str(tiny_scene), "--method", "grabcut", "--boxes", str(tmp_path / "info.json"),
                 "--out", str(out)]) == 0
    assert not load_mask(out / "mask_visib" / "000003_000000.png").any()
    rep = json.loads((out / "labeling_report.json").read_text())
    flags = {int(k): f["flags"] for k, f in rep["frames"].items()}
    assert "empty" in flags[3] and not any("empty" in flags[i] for i in ids if i != 3)
    assert load_scene_gt_info(out / "scene_gt_info.json")[3][0].bbox_visib == (-1, -1, -1, -1)
    assert np.median(np.delete(_ious(tiny_scene, out), ids.index(3))) > 0.7
    # with the multi-view refinement, the frame without the object has no vote in the hull
    out = tmp_path / "mv"
    assert main(["label", str(tiny_scene), "--method", "grabcut", "--boxes", str(tmp_path / "info.json"),
                 "--multiview", "--out", str(out)]) == 0
    rep = json.loads((out / "labeling_report.json").read_text())
    assert rep["frames"]["3"]["area_px"] == 0 and rep["frames"]["3"]["consistency"] is None
    assert all(rep["frames"][str(i)]["consistency"] is not None for i in ids if i != 3)
    assert np.median(np.delete(_ious(tiny_scene, out), ids.index(3))) > 0.7
    # no frame sees the object: every mask empty and flagged, no hull to carve
    (tmp_path / "none.json").write_text(json.dumps({str(i): [-1, -1, -1, -1] for i in ids}))
    out = tmp_path / "none"
    assert main(["label", str(tiny_scene), "--method", "grabcut", "--boxes", str(tmp_path / "none.json"),
                 "--multiview", "--out", str(out)]) == 0
    rep = json.loads((out / "labeling_report.json").read_text())
    assert all(f["area_px"] == 0 and "empty" in f["flags"] for f in rep["frames"].values())

    # one column or row is a box (w = x_max - x_min = 0); a negative size is refused, naming the frame
    W, H = 160, 120
    (tmp_path / "b.json").write_text(json.dumps({"0": [5, 6, 0, 3], "1": [5, 6, 4, -2]}))
    assert load_boxes(tmp_path / "b.json", [0], W, H) == {0: [5.0, 6.0, 0.0, 3.0]}
    with pytest.raises(InputError) as e:
        load_boxes(tmp_path / "b.json", [0, 1], W, H)
    assert e.value.field == "1" and "b.json" in str(e.value)


def test_work_width_option(tiny_scene, capsys):
    from nerfpose.labeling.cli import _work_width

    assert _work_width("0") is None and _work_width("640") == 640
    assert main(["label", str(tiny_scene), "--work-width", "12"]) == 2
    assert "--work-width" in capsys.readouterr().err
    assert not (tiny_scene / "mask").exists()


def test_onboarding_flag_writes_a_sequence(tiny_scene, tmp_path, capsys):
    """--onboarding up --root R: the labelled scene becomes R/onboarding_static/obj_000003_up, which passes
    the layout check; a missing --root, a sequence already there, or an --out without the images exit 2
    before any labeling."""
    from nerfpose.datasets import onboarding

    ids = sorted(int(p.stem) for p in (tiny_scene / "rgb").glob("*.png"))
    for i in ids:
        save_png(tmp_path / "m" / f"{i:06d}.png", load_mask(tiny_scene / "gt_mask" / f"{i:06d}_000000.png")
                 .astype(np.uint8) * 255)
    imp = ["--method", "import", "--masks", str(tmp_path / "m"), "--obj-id", "3"]
    root = tmp_path / "R"
    assert main(["label", str(tiny_scene), *imp, "--onboarding", "up"]) == 2
    assert "--root" in capsys.readouterr().err
    assert main(["label", str(tiny_scene), *imp, "--out", str(tmp_path / "elsewhere"), "--onboarding", "up",
                 "--root", str(root)]) == 2
    assert "rgb" in capsys.readouterr().err and not (tmp_path / "elsewhere").exists()
    assert main(["label", str(tiny_scene), *imp, "--onboarding", "up", "--root", str(root)]) == 0
    seq = onboarding.check_sequence(root / "onboarding_static" / "obj_000003_up")
    assert seq.obj_id == 3 and seq.side == "up" and seq.im_ids == ids and seq.has_poses and seq.has_masks
    assert main(["label", str(tiny_scene), *imp, "--overwrite", "--onboarding", "up", "--root", str(root)]) == 0
    assert main(["label", str(tiny_scene), *imp, "--overwrite", "--root", str(root)]) == 2  # --root alone
    capsys.readouterr()
    assert main(["label", str(tiny_scene), *imp, "--onboarding", "up", "--root", str(root)]) == 2
    assert "onboarding sequence exists" in capsys.readouterr().err
