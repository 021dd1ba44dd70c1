"""``nerfpose capture`` and ``nerfpose board`` end to end, in-process, on tiny renders."""

from __future__ import annotations

import json

import cv2
import numpy as np
from boardcap import make_board_capture

from nerfpose.app.cli import main
from nerfpose.capture.board import BoardSpec, save_board
from nerfpose.datasets.bop_io import load_capture_camera, load_scene_camera
from nerfpose.metrics import camera_pose_errors


def _errors(scene, cap):
    sc = load_scene_camera(scene / "scene_camera.json")
    err = camera_pose_errors({i: c.cam_from_world for i, c in sc.items()}, dict(enumerate(cap.poses)))
    return sc, err.rot_deg, err.t_mm


def test_capture_with_camera_writes_scene(tmp_path):
    cap = make_board_capture(tmp_path / "cap", n=8, ext=".jpg", noise=0.5)
    (cap.frames / "0003.jpg").write_bytes(b"not an image")  # unreadable: skipped and listed
    out = tmp_path / "scene"
    rc = main(["capture", str(cap.frames), "--board", str(cap.board), "--camera", str(cap.camera), "--out", str(out)])
    assert rc == 0
    for f in ("scene_camera.json", "capture_report.json", "preview.png", "transforms.json"):
        assert (out / f).is_file()
    sc, rot, tr = _errors(out, cap)
    assert 3 not in sc and len(sc) >= 4
    assert sorted(int(p.stem) for p in (out / "rgb").iterdir()) == sorted(sc)  # im_id = input index
    assert np.median(rot) < 0.1 and np.median(tr) < 1.0
    rep = json.loads((out / "capture_report.json").read_text())
    f3 = rep["frames"][3]
    assert f3["name"] == "0003.jpg" and f3["reason"] == "unreadable" and not f3["kept"]
    kept = [f for f in rep["frames"] if f["kept"]]
    assert all(f["rms_px"] is not None and len(f["corners"]) == f["n_corners"] for f in kept)
    assert rep["method"] == "board" and rep["metric"] is True
    tj = json.loads((out / "transforms.json").read_text())
    assert len(tj["frames"]) == len(sc) and tj["cx"] == cap.K[0, 2] + 0.5


def test_calibrate_from_capture(tmp_path):
    dist = [-0.1, 0.04, 0.0005, -0.0005, 0.0]
    cap = make_board_capture(tmp_path / "cap", n=24, dist=dist, seed=2)
    out = tmp_path / "scene"
    assert main(["capture", str(cap.frames), "--board", str(cap.board), "--calibrate", "--out", str(out)]) == 0
    cam = load_capture_camera(out / "camera_calibrated.json")
    assert cam.rms_px < 0.3
    assert abs(cam.K[0, 0] / cap.K[0, 0] - 1) < 0.01 and abs(cam.K[1, 1] / cap.K[1, 1] - 1) < 0.01
    assert np.abs(cam.K[:2, 2] - cap.K[:2, 2]).max() < 4.0
    assert abs(cam.dist[0] - dist[0]) < 0.03
    rep = json.loads((out / "capture_report.json").read_text())
    assert rep["intrinsics"]["source"] == "calibrated"
    assert sum(f["calib_rms_px"] is not None for f in rep["frames"]) >= 10


def test_no_board_exits_2_with_reasons(tmp_path, capsys):
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(3):
        cv2.imwrite(str(frames / f"{i}.png"), np.full((120, 160, 3), 40 * i + 50, np.uint8))
    (frames / "3.png").write_bytes(b"")
    save_board(tmp_path / "board.yaml", BoardSpec())
    from nerfpose.datasets.bop_io import CaptureCamera, save_capture_camera

    save_capture_camera(tmp_path / "camera.json", CaptureCamera(K=np.array([[150.0, 0, 79.5], [0, 150, 59.5], [0, 0, 1]]),
                                                                dist=np.zeros(5), width=160, height=120))
    out = tmp_path / "scene"
    rc = main(["capture", str(frames), "--board", str(tmp_path / "board.yaml"), "--camera", str(tmp_path / "camera.json"),
               "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err
    assert "0.png: no_board" in err and "3.png: unreadable" in err
    assert not (out / "scene_camera.json").exists()


def test_all_unreadable_exits_2(tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "a.png").write_bytes(b"xx")
    save_board(tmp_path / "board.yaml", BoardSpec())
    assert main(["capture", str(frames), "--board", str(tmp_path / "board.yaml"), "--out", str(tmp_path / "s")]) == 2


def test_legacy_mismatch_hint(tmp_path, capsys):
    legacy = BoardSpec(squares_x=5, squares_y=4, square_mm=50.0, marker_mm=36.0, legacy_pattern=True)
    cap = make_board_capture(tmp_path / "cap", n=3, spec=legacy, render_spec=legacy)
    save_board(cap.board, BoardSpec(squares_x=5, squares_y=4, square_mm=50.0, marker_mm=36.0, legacy_pattern=False))
    out = tmp_path / "scene"
    rc = main(["capture", str(cap.frames), "--board", str(cap.board), "--camera", str(cap.camera), "--out", str(out)])
    assert rc == 2
    assert "legacy_pattern: true" in capsys.readouterr().err
    rep = json.loads((out / "capture_report.json").read_text())
    assert rep["status"] == "failed" and rep["summary"]["corners_found"] == 0
    assert "legacy_pattern: true" in rep["hint"]
    rc = main(["capture", str(cap.frames), "--board", str(cap.board), "--camera", str(cap.camera),
               "--legacy-pattern", "true", "--out", str(out)])
    assert rc == 0


def test_video_every_k(tmp_path):
    cap = make_board_capture(tmp_path / "cap", n=6, noise=0.5)
    video = tmp_path / "cap.avi"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (640, 480))
    assert vw.isOpened()
    for p in sorted(cap.frames.iterdir()):
        vw.write(cv2.imread(str(p)))
    vw.release()
    out = tmp_path / "scene"
    rc = main(["capture", str(video), "--board", str(cap.board), "--camera", str(cap.camera), "--every", "2",
               "--out", str(out)])
    assert rc == 0
    sc, rot, _ = _errors(out, cap)
    assert set(sc) <= {0, 2, 4} and len(sc) >= 2
    assert np.median(rot) < 0.2


def test_board_print_true_scale(tmp_path):
    from PIL import Image

    save_board(tmp_path / "board.yaml", BoardSpec())
    assert main(["board", str(tmp_path / "board.yaml"), "--out", str(tmp_path / "b.png"), "--dpi", "200"]) == 0
    im = Image.open(tmp_path / "b.png")
    assert im.info["dpi"][0] == __import__("pytest").approx(200, abs=0.01)
    w_mm = im.size[0] / 200 * 25.4
    assert abs(w_mm - (280 + 2 * 10)) < 0.2
    # the pattern inside: first black square is 40 mm wide
    a = np.asarray(im)
    m = int(round(10 / 25.4 * 200))
    row = a[m + 20, :] < 128
    first = np.flatnonzero(row)[0]
    run = np.flatnonzero(~row[first:])[0]
    assert abs(run / 200 * 25.4 - 40.0) < 0.2
    assert main(["board", str(tmp_path / "board.yaml"), "--out", str(tmp_path / "b.pdf")]) == 0
    head = (tmp_path / "b.pdf").read_bytes()
    import re

    box = [float(x) for x in re.search(rb"MediaBox \[ ?([\d. ]+)\]", head).group(1).split()]
    assert abs(box[2] / 72 * 25.4 - 300.0) < 0.3
    assert main(["board", str(tmp_path / "board.yaml"), "--out", str(tmp_path / "b.gif")]) == 2


def test_capture_as_an_onboarding_sequence(tmp_path, capsys):
    """capture --onboarding up --obj-id 3 --root R writes R/onboarding_static/obj_000003_up (BOP's layout,
    masks to come), `label` on it in place completes it (the layout check passes with masks); a missing
    --root, --out beside --onboarding, --root without it, no output at all, a sequence already there, and a
    failed capture exit 2 naming the flag / file, and write no sequence."""
    from nerfpose.datasets import onboarding

    cap = make_board_capture(tmp_path / "cap", n=6, width=320, height=240)
    base = ["capture", str(cap.frames), "--board", str(cap.board), "--camera", str(cap.camera)]
    r = tmp_path / "R"
    for extra, word in ((["--onboarding", "up"], "--root"),
                        (["--onboarding", "up", "--root", str(r), "--out", str(tmp_path / "o")], "--out"),
                        (["--out", str(tmp_path / "o"), "--root", str(r)], "--root"),
                        ([], "--out"),
                        (["--onboarding", "up", "--root", str(r), "--obj-id", "-1"], "object id")):
        assert main([*base, *extra]) == 2
        assert word in capsys.readouterr().err
    assert not r.exists() and not (tmp_path / "o").exists()
    assert main([*base, "--onboarding", "up", "--obj-id", "3", "--root", str(r)]) == 0
    seq = r / "onboarding_static" / "obj_000003_up"
    assert json.loads(capsys.readouterr().out)["out"] == str(seq)
    assert sorted(p.name for p in seq.parent.iterdir()) == ["obj_000003_up"]  # no work folder left
    s = onboarding.check_sequence(seq, obj_id=3, require_masks=False)
    assert s.has_poses and not s.has_masks and len(s.im_ids) >= 4
    _, rot, tr = _errors(seq, cap)
    assert np.median(rot) < 0.1 and np.median(tr) < 1.0
    assert main([*base, "--onboarding", "up", "--obj-id", "3", "--root", str(r)]) == 2
    assert "onboarding sequence exists" in capsys.readouterr().err
    # the masks come from label, in place (any masks will do here)
    m = tmp_path / "m"
    m.mkdir()
    for i in s.im_ids:
        a = np.zeros((240, 320), np.uint8)
        a[100:140, 140:180] = 255
        cv2.imwrite(str(m / f"{i:06d}.png"), a)
    assert main(["label", str(seq), "--method", "import", "--masks", str(m), "--obj-id", "3"]) == 0
    full = onboarding.read_onboarding(r, 3).up
    assert full.has_masks and full.im_ids == s.im_ids
    # a capture that fails (no board in the frames): exit 2, the sequence not written
    blank = tmp_path / "blank"
    blank.mkdir()
    for i in range(3):
        cv2.imwrite(str(blank / f"{i:04d}.png"), np.full((240, 320, 3), 128, np.uint8))
    capsys.readouterr()
    assert main(["capture", str(blank), "--board", str(cap.board), "--camera", str(cap.camera),
                 "--onboarding", "down", "--obj-id", "3", "--root", str(r)]) == 2
    assert not (r / "onboarding_static" / "obj_000003_down").exists()
    assert "obj_000003_down" in capsys.readouterr().err  # the report in the hidden work folder, named
