"""BOP model-free onboarding folders: written by synth, read back, checked; bad input exits 2 naming the file."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from nerfpose.app.cli import main
from nerfpose.datasets import bop_io, onboarding
from nerfpose.datasets.onboarding import OnboardingError

SYNTH = ["--object", "box", "--frames", "3", "--test-frames", "0", "--size", "64x48", "--noise", "0"]


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """ROOT with onboarding_static/obj_000007_up and _down written by synth (the down one --flip)."""
    base = tmp_path_factory.mktemp("onb")
    r = base / "ROOT"
    assert main(["synth", str(base / "up"), *SYNTH, "--onboarding", "up", "--obj-id", "7",
                 "--onboarding-root", str(r)]) == 0
    assert main(["synth", str(base / "down"), *SYNTH, "--flip", "--onboarding", "down", "--obj-id", "7",
                 "--onboarding-root", str(r)]) == 0
    return r


def _copy(root, tmp_path):
    dst = tmp_path / "R"
    shutil.copytree(root, dst)
    return dst


def test_layout_is_bops(root):
    for side in ("up", "down"):
        d = root / "onboarding_static" / f"obj_000007_{side}"
        assert sorted(p.name for p in d.iterdir()) == ["depth", "mask", "mask_visib", "rgb", "scene_camera.json",
                                                      "scene_gt.json", "scene_gt_info.json"]
        assert sorted(p.name for p in (d / "mask_visib").iterdir()) == [f"{i:06d}_000000.png" for i in range(3)]
        cam = json.loads((d / "scene_camera.json").read_text())
        assert set(cam) == {"0", "1", "2"} and set(cam["0"]) == {"cam_K", "depth_scale", "cam_R_w2c", "cam_t_w2c"}
        gt = json.loads((d / "scene_gt.json").read_text())
        assert [g["obj_id"] for g in gt["0"]] == [7] and set(gt["0"][0]) == {"obj_id", "cam_R_m2c", "cam_t_m2c"}
        # mm: the camera a few hundred mm from the board origin
        T = bop_io.load_scene_camera(d / "scene_camera.json")[0].cam_from_world
        assert 150 < np.linalg.norm(T[:3, :3].T @ T[:3, 3]) < 2000


def test_read_back_and_check(root, capsys):
    ob = onboarding.read_onboarding(root, 7)
    assert ob.up.side == "up" and ob.down.side == "down" and ob.dynamic is None
    assert ob.up.im_ids == [0, 1, 2] and ob.up.size == (64, 48) and ob.up.has_poses and ob.up.has_masks
    assert len(onboarding.check_layout(root)) == 2
    assert main(["onboarding", "check", str(root)]) == 0
    assert capsys.readouterr().out.count("ok ") == 2


def test_down_without_up(root, tmp_path, capsys):
    r = _copy(root, tmp_path)
    shutil.rmtree(r / "onboarding_static" / "obj_000007_up")
    with pytest.raises(OnboardingError, match="no obj_000007_up") as e:
        onboarding.read_onboarding(r, 7)
    assert e.value.file.endswith("obj_000007_down")
    assert main(["onboarding", "check", str(r)]) == 2
    assert "obj_000007_down" in capsys.readouterr().err


def test_mismatched_obj_id(root, tmp_path, capsys):
    r = _copy(root, tmp_path)
    p = r / "onboarding_static" / "obj_000007_down" / "scene_gt.json"
    d = json.loads(p.read_text())
    d["1"][0]["obj_id"] = 3
    p.write_text(json.dumps(d))
    with pytest.raises(OnboardingError, match="obj_id 3") as e:
        onboarding.read_onboarding(r, 7)
    assert e.value.file == str(p) and e.value.field == "1/0/obj_id"
    assert main(["onboarding", "check", str(r)]) == 2
    assert "scene_gt.json" in capsys.readouterr().err
    with pytest.raises(OnboardingError, match="no onboarding sequence of object 8"):
        onboarding.read_onboarding(r, 8)


def test_missing_camera_poses_and_metres(root, tmp_path, capsys):
    r = _copy(root, tmp_path)
    p = r / "onboarding_static" / "obj_000007_up" / "scene_camera.json"
    d = json.loads(p.read_text())
    orig = json.loads(json.dumps(d))
    del d["2"]["cam_R_w2c"], d["2"]["cam_t_w2c"]
    p.write_text(json.dumps(d))
    with pytest.raises(OnboardingError, match="missing camera poses") as e:
        onboarding.read_onboarding(r, 7)
    assert e.value.file == str(p)
    assert main(["onboarding", "check", str(r)]) == 2
    assert "scene_camera.json" in capsys.readouterr().err
    for v in orig.values():  # translations in metres
        v["cam_t_w2c"] = [x / 1000 for x in v["cam_t_w2c"]]
    p.write_text(json.dumps(orig))
    with pytest.raises(OnboardingError, match="metres"):
        onboarding.check_sequence(p.parent)


def test_bad_names_and_masks(root, tmp_path):
    r = _copy(root, tmp_path)
    st = r / "onboarding_static"
    (st / "obj_7_up").mkdir()
    with pytest.raises(OnboardingError, match="obj_IIIIII_up") as e:
        onboarding.check_layout(r)
    assert e.value.file.endswith("obj_7_up")
    (st / "obj_7_up").rmdir()
    m = st / "obj_000007_up" / "mask_visib" / "000001_000000.png"
    bop_io.save_png(m, np.full((48, 64), 7, np.uint8))
    with pytest.raises(OnboardingError, match="not binary") as e:
        onboarding.check_layout(r)
    assert e.value.file == str(m)
    m.unlink()
    with pytest.raises(OnboardingError, match="no mask"):
        onboarding.read_onboarding(r, 7)
    assert onboarding.read_onboarding(r, 7, require_masks=False).up.has_masks is False


def test_write_from_a_labelled_scene_and_refusals(root, tmp_path, capsys):
    scene = tmp_path / "scene"
    shutil.copytree(root / "onboarding_static" / "obj_000007_up", scene)
    (scene / "scene_gt.json").unlink()
    out = tmp_path / "R2"
    assert main(["onboarding", "write", str(scene), "--root", str(out), "--side", "dynamic", "--obj-id", "12"]) == 0
    seq = onboarding.check_sequence(out / "onboarding_dynamic" / "obj_000012", obj_id=12)
    assert seq.side == "dynamic" and not seq.has_gt
    capsys.readouterr()
    # exists: refused, named
    assert main(["onboarding", "write", str(scene), "--root", str(out), "--side", "dynamic", "--obj-id", "12"]) == 2
    assert "obj_000012" in capsys.readouterr().err
    # a static sequence from a scene without poses: refused before anything is written
    d = json.loads((scene / "scene_camera.json").read_text())
    del d["0"]["cam_R_w2c"], d["0"]["cam_t_w2c"]
    (scene / "scene_camera.json").write_text(json.dumps(d))
    assert main(["onboarding", "write", str(scene), "--root", str(out), "--side", "up", "--obj-id", "12"]) == 2
    assert "scene_camera.json" in capsys.readouterr().err
    assert not (out / "onboarding_static").exists()
    # synth refuses to replace a sequence before rendering anything
    assert main(["synth", str(tmp_path / "s"), *SYNTH, "--onboarding", "up", "--obj-id", "7",
                 "--onboarding-root", str(root)]) == 2
    assert not (tmp_path / "s").exists()


def test_adopt_capture_moves_an_unlabelled_scene_or_nothing(root, tmp_path):
    """adopt_capture (capture --onboarding): a scene without masks is renamed whole onto the sequence
    (layout check passes with masks not yet required); one missing a camera pose, or a sequence already
    there, is refused naming the file, and nothing moves."""
    scene = tmp_path / "cap"
    shutil.copytree(root / "onboarding_static" / "obj_000007_up", scene)
    for sub in ("mask", "mask_visib"):
        shutil.rmtree(scene / sub)
    for f in ("scene_gt.json", "scene_gt_info.json"):  # a capture writes no object poses
        (scene / f).unlink()
    (scene / "capture_report.json").write_text("{}")
    bad = tmp_path / "bad"
    shutil.copytree(scene, bad)
    p = bad / "scene_camera.json"
    d = json.loads(p.read_text())
    del d["1"]["cam_R_w2c"], d["1"]["cam_t_w2c"]
    p.write_text(json.dumps(d))
    r = tmp_path / "R"
    with pytest.raises(OnboardingError, match="missing camera poses") as e:
        onboarding.adopt_capture(r, 4, "down", bad)
    assert e.value.file == str(p) and bad.is_dir() and not (r / "onboarding_static").exists()
    seq = onboarding.adopt_capture(r, 4, "down", scene)
    assert seq == r / "onboarding_static" / "obj_000004_down" and not scene.exists()
    assert (seq / "capture_report.json").is_file()
    s = onboarding.check_sequence(seq, obj_id=4, require_masks=False)
    assert not s.has_masks and s.has_poses and s.side == "down"
    with pytest.raises(OnboardingError, match="no mask"):
        onboarding.check_sequence(seq)
    shutil.copytree(seq, scene)
    with pytest.raises(OnboardingError, match="exists") as e:
        onboarding.adopt_capture(r, 4, "down", scene)
    assert e.value.file == str(seq) and scene.is_dir()
    assert onboarding.adopt_capture(r, 4, "down", scene, overwrite=True) == seq and not scene.exists()
    assert sorted(p.name for p in seq.parent.iterdir()) == ["obj_000004_down"]
