"""BOP-H3 per-stream layout: a dataset written with per-stream files (two pinhole streams, one of them
with an H3 ``cam_model``) evaluates per stream with the same scores as its single-stream copies; a
fisheye camera is refused naming the file and key."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from nerfpose.bop_eval.data import load_eval_data
from nerfpose.bop_eval.evaluate import evaluate
from nerfpose.bop_eval.synthetic import make_estimates, make_synthetic_bop
from nerfpose.datasets.bop_io import save_results_csv
from nerfpose.datasets.streams import TOOLKIT_EVAL_STREAMS, scene_stream, stream_file, streams_in

FILES = ("scene_camera", "scene_gt", "scene_gt_info", "scene_gt_coco")
DIRS = ("depth", "mask", "mask_visib")


def to_streams(sources: dict[str, Path], dst: Path, cam_model: tuple[str, ...] = ()) -> Path:
    """A per-stream copy of single-stream datasets: stream NAME's scene files are those of
    ``sources[NAME]`` renamed ``scene_gt_NAME.json``, ``depth_NAME/``...; dataset files (camera,
    models, targets) come from the first source. Streams in ``cam_model`` get their cameras as H3
    ``cam_model`` entries (PinholePlane) instead of ``cam_K``."""
    first = next(iter(sources.values()))
    dst.mkdir(parents=True)
    for p in first.iterdir():
        if p.name != "test":
            (shutil.copytree if p.is_dir() else shutil.copy)(p, dst / p.name)
    for name, src in sources.items():
        for sdir in sorted((src / "test").iterdir()):
            out = dst / "test" / sdir.name
            out.mkdir(parents=True, exist_ok=True)
            for f in FILES:
                if (sdir / f"{f}.json").is_file():
                    shutil.copy(sdir / f"{f}.json", stream_file(out, f, name))
            for d in DIRS:
                if (sdir / d).is_dir():
                    shutil.copytree(sdir / d, out / f"{d}_{name}")
            if name in cam_model:
                p = stream_file(out, "scene_camera", name)
                cams = json.loads(p.read_text())
                for c in cams.values():
                    K = c.pop("cam_K")
                    c["cam_model"] = {"projection_model_type": "PinholePlane",
                                      "projection_params": [K[0], K[4], K[2], K[5]],
                                      "image_width": 80, "image_height": 60}
                p.write_text(json.dumps(cams))
    return dst


@pytest.fixture(scope="module")
def multi(synth, tmp_path_factory):
    """(root, A dir, B dir, multi dir): A the session dataset, B another seed, multi = streams cam1 (A)
    and cam2 (B, cam_model cameras)."""
    root = tmp_path_factory.mktemp("streams")
    a = synth[1]
    b = make_synthetic_bop(root, name="synthb", width=80, height=60, n_scenes=2, n_images=3, n_instances=4, seed=4)
    m = to_streams({"cam1": a, "cam2": b}, root / "multi", cam_model=("cam2",))
    shutil.copy(b / "test_targets_bop19.json", m / "targets_cam2.json")
    return root, a, b, m


def _scores(out: dict) -> dict:
    return {k: v for k, v in out["bop19"].items() if k != "meta"}


def test_layout_is_per_stream(multi):
    m = multi[3]
    sdir = m / "test" / "000001"
    assert streams_in(sdir) == ["cam1", "cam2"]
    assert not (sdir / "scene_gt.json").exists() and (sdir / "depth_cam2").is_dir()
    assert "cam_model" in json.loads((sdir / "scene_camera_cam2.json").read_text())["0"]


@pytest.mark.parametrize("stream", ["cam1", "cam2"])
def test_each_stream_scores_as_its_single_stream_copy(synth, multi, stream):
    root, a, b, m = multi
    single = a if stream == "cam1" else b
    targets = None if stream == "cam1" else m / "targets_cam2.json"
    res = make_estimates(single, per_gt=2, seed=6)
    names = ("vsd", "mssd", "mspd")
    ref = evaluate(res, single.parent, single.name, "test", names)
    data = load_eval_data(root, "multi", "test", targets=targets, stream=stream)
    assert set(data.scene_streams.values()) == {stream}
    assert data.depth_path(0).parent.name == f"depth_{stream}"
    got = evaluate(res, root, "multi", "test", names, targets=targets, data=data)
    assert _scores(got) == _scores(ref)
    assert got["bop19"]["bop19_average_recall"] > 0.1


def test_cli_stream_flag(synth, multi, tmp_path, capsys):
    from nerfpose.app.cli import main

    root, a, b, m = multi
    res = make_estimates(a, per_gt=1, seed=2)
    f = tmp_path / "m_multi-test.csv"
    save_results_csv(f, res)
    assert main(["eval", str(f), "--datasets-root", str(root), "--stream", "cam1", "--out", str(tmp_path / "o")]) == 0
    got = json.loads((tmp_path / "o" / "m_multi-test" / "scores_bop19.json").read_text())
    ref = evaluate(res, a.parent, a.name, "test", ("vsd", "mssd", "mspd"))
    assert got["bop19_average_recall"] == ref["bop19"]["bop19_average_recall"]
    # Two streams, none chosen: refused, listing them.
    assert main(["eval", str(f), "--datasets-root", str(root)]) == 2
    err = capsys.readouterr().err
    assert "cam1, cam2" in err and "--stream" in err
    assert main(["eval", str(f), "--datasets-root", str(root), "--stream", "rgb"]) == 2
    assert "no stream 'rgb'" in capsys.readouterr().err


def test_fisheye_is_refused_naming_file_and_key(multi, tmp_path, capsys):
    from nerfpose.app.cli import main

    root, a, b, m = multi
    fish = tmp_path / "ds"
    shutil.copytree(m, fish / "multi")
    p = fish / "multi" / "test" / "000001" / "scene_camera_cam2.json"
    cams = json.loads(p.read_text())
    cams["0"]["cam_model"] = {"projection_model_type": "CameraModelType.FISHEYE624",
                              "projection_params": [60.0, 40.0, 30.0] + [0.01] * 12,
                              "image_width": 80, "image_height": 60}
    p.write_text(json.dumps(cams))
    f = tmp_path / "m_multi-test.csv"
    save_results_csv(f, make_estimates(b, per_gt=1, seed=2))
    rc = main(["eval", str(f), "--datasets-root", str(fish), "--stream", "cam2", "--targets",
               str(fish / "multi" / "targets_cam2.json"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and str(p) in err and "0/cam_model/projection_model_type" in err and "FISHEYE624" in err
    assert not (tmp_path / "o").exists()
    # A pinhole with distortion is refused too.
    cams["0"]["cam_model"] = {"projection_model_type": "PinholePlane", "projection_params": [60, 60, 40, 30, 0.1]}
    p.write_text(json.dumps(cams))
    assert main(["eval", str(f), "--datasets-root", str(fish), "--stream", "cam2", "--targets",
                 str(fish / "multi" / "targets_cam2.json")]) == 2
    assert "0/cam_model/projection_params" in capsys.readouterr().err


def test_toolkit_eval_streams(tmp_path):
    """Which stream a scene is read from: the toolkit's table (HOT3D by scene id), else the only one."""
    assert TOOLKIT_EVAL_STREAMS["hot3d"](1300) == "gray1" and TOOLKIT_EVAL_STREAMS["hot3d"](3400) == "rgb"
    d = tmp_path / "001300"
    d.mkdir()
    for s in ("gray1", "gray2"):
        (d / f"scene_camera_{s}.json").write_text("{}")
    assert scene_stream("hot3d", d, 1300) == "gray1"
    assert scene_stream("hot3d", d, 1300, "gray2") == "gray2"
    with pytest.raises(Exception, match="several streams"):
        scene_stream("other", d, 1300)
    (d / "scene_camera_gray2.json").unlink()
    assert scene_stream("other", d, 1300) == "gray1"
    (d / "scene_camera.json").write_text("{}")
    assert scene_stream("other", d, 1300) is None


def test_coco_tracks_per_stream(tmp_path):
    """BOP22 on a HOT3D-style copy (streams gray1 and rgb; HOT3D's table picks gray1 for scenes 1-2)
    equals the single-stream dataset, GT computed from mask_visib_gray1/ and mask_gray1/."""
    pytest.importorskip("pycocotools")
    from nerfpose.bop_eval.coco import evaluate_bop22, load_coco_gt
    from nerfpose.bop_eval.synthetic_coco import make_coco_results, make_synthetic_coco_bop

    a = make_synthetic_coco_bop(tmp_path, name="single", width=160, height=120, n_images=3, n_instances=4, seed=2)
    b = make_synthetic_coco_bop(tmp_path, name="other", width=160, height=120, n_images=3, n_instances=4, seed=3)
    to_streams({"gray1": a, "rgb": b}, tmp_path / "hot3d")
    ents = make_coco_results(a, "shift", seed=4)
    ref = evaluate_bop22(ents, load_coco_gt(tmp_path, "single"))
    gt = load_coco_gt(tmp_path, "hot3d")
    assert evaluate_bop22(ents, gt) == ref
    assert ref["segm"]["AP"] > 0.3
    other = evaluate_bop22(ents, load_coco_gt(tmp_path, "hot3d", stream="rgb"))
    assert other != ref


def test_check_results_reads_the_stream(multi, tmp_path, capsys):
    from nerfpose.app.cli import main

    root, a, b, m = multi
    f = tmp_path / "m_multi-test.csv"
    save_results_csv(f, make_estimates(a, per_gt=1, seed=2))
    assert main(["check-results", str(f), "--datasets-root", str(root), "--stream", "cam1"]) == 0
    assert main(["check-results", str(f), "--datasets-root", str(root)]) == 2
    assert "several streams" in capsys.readouterr().err


def test_image_size_from_the_streams_camera_file(synth, multi, tmp_path):
    """No camera.json (BOP-Industrial ships camera_{sensor}.json): the stream's camera file gives the size."""
    root, a, b, m = multi
    d = tmp_path / "ds" / "multi"
    shutil.copytree(m, d)
    cam = json.loads((d / "camera.json").read_text())
    (d / "camera.json").unlink()
    (d / "camera_cam1.json").write_text(json.dumps(cam))
    res = make_estimates(a, per_gt=1, seed=3)
    data = load_eval_data(tmp_path / "ds", "multi", "test", stream="cam1")
    assert (data.width, data.height) == (80, 60)
    got = evaluate(res, tmp_path / "ds", "multi", "test", ("vsd", "mspd"), data=data)
    assert _scores(got) == _scores(evaluate(res, a.parent, a.name, "test", ("vsd", "mspd")))
    with pytest.raises(Exception, match="image size unknown"):
        load_eval_data(tmp_path / "ds", "multi", "test", targets=d / "targets_cam2.json", stream="cam2")


def test_leaderboard_per_stream(synth, multi, tmp_path, capsys):
    """The leaderboard reads the chosen stream and its cache keys the stream's files."""
    from nerfpose.bop_eval import leaderboard as lb

    root, a, b, m = multi
    f = tmp_path / "m_multi-test.csv"
    save_results_csv(f, make_estimates(a, per_gt=1, seed=2))
    e1 = lb.evaluate_many([f], root, tmp_path / "cache", ("mssd", "mspd"), ("bop19",), stream="cam1")[0]
    e2 = lb.evaluate_many([f], root, tmp_path / "cache", ("mssd", "mspd"), ("bop19",), stream="cam2",
                          targets=m / "targets_cam2.json")[0]
    ref = evaluate(make_estimates(a, per_gt=1, seed=2), a.parent, a.name, "test", ("mssd", "mspd"))
    assert e1.out["bop19"]["bop19_average_recall_mssd"] == ref["bop19"]["bop19_average_recall_mssd"]
    assert e1.key != e2.key and not e2.cached
    d1 = load_eval_data(root, "multi", "test", stream="cam1")
    d2 = load_eval_data(root, "multi", "test", stream="cam2", targets=m / "targets_cam2.json")
    assert lb.dataset_fingerprint(d1, False) != lb.dataset_fingerprint(d2, False)
