"""The physically based renderer of ``nerfpose synth`` (Mitsuba 3): pixel alignment with the GT, the
room's depth, variants, options, and board poses recovered by ``nerfpose capture`` from its frames.

The GT self-consistency tests shared with the basic renderer (masks and depth agree with the mesh, GT
poses as estimates give AR 1.0, byte-identical per seed) are in test_synth.py, run for both renderers.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

mi = pytest.importorskip("mitsuba", reason="the pbr renderer needs nerfpose[pbr] (Mitsuba 3)")

from nerfpose.app.cli import main  # noqa: E402
from nerfpose.datasets import bop_io  # noqa: E402
from nerfpose.errors import InputError  # noqa: E402
from nerfpose.geometry import invert_T, rotation_angle_deg  # noqa: E402
from nerfpose.synth import pbr as sp  # noqa: E402
from nerfpose.synth.generate import SynthConfig, _Generator, make_capture, make_light  # noqa: E402

TINY = dict(width=160, height=120, renderer="pbr", spp=4)


def _light(gen, split, i):
    n = len(gen.poses[split])
    return make_light(split, i, n, gen.centre_w, np.random.default_rng([gen.cfg.seed, 10, i]),
                      np.random.default_rng(gen.light_rng_seed))


@pytest.mark.parametrize("obj", ["thin", "box"])
def test_pixels_align_with_the_mesh_and_room(obj):
    """Mitsuba's own shape-index and depth passes at pixel centres give the GT mask to the pixel and the
    GT depth (object, board, table, floor, walls): its camera is the OpenCV camera of scene_camera.json."""
    gen = _Generator(SynthConfig(object=obj, frames=3, test_frames=0, seed=4, **TINY))
    obj_index = gen.pbr.shape_index_of("object")
    for i in range(3):
        _, _, vg, _ = gen.render_view("train", i)
        cam_from_world = gen.poses["train"][i]
        aov = gen.pbr.aov(invert_T(cam_from_world), _light(gen, "train", i), [])
        si, dist = aov[..., 0], aov[..., 1].astype(np.float64)
        np.testing.assert_array_equal(si == obj_index, vg.mask)
        # Mitsuba's depth AOV: the distance along its square-pixel ray (x, y fy / fx, 1) (nerfpose.synth.pbr._set_camera)
        # from the near plane
        K = gen.K
        x = (np.arange(gen.W) - K[0, 2]) / K[0, 0]
        y = (np.arange(gen.H) - K[1, 2]) / K[1, 1]
        Z = dist / np.sqrt(x[None, :] ** 2 + (y[:, None] * K[1, 1] / K[0, 0]) ** 2 + 1.0)
        assert np.array_equal(Z > 0, vg.depth > 0)
        Z = np.where(Z > 0, Z + sp.NEAR_CLIP_MM, 0.0)
        ok = vg.depth > 0
        assert np.abs(Z[ok] - vg.depth[ok]).max() <= 0.05 + 2e-4 * vg.depth[ok].max()
        seen = {int(v) for v in np.unique(si)}
        assert {gen.pbr.shape_index_of(n) for n in ("object", "board", "table")} <= seen


@pytest.mark.slow  # a path-traced capture through `nerfpose capture`
def test_board_corners_and_capture_poses(tmp_path):
    """640x480 PBR frames: OpenCV finds the ChArUco corners where the GT board pose projects them, and
    ``nerfpose capture`` recovers the GT camera poses from the frames."""
    from nerfpose.capture.board import charuco_corners_mm, make_cv_board
    from nerfpose.geometry import project_points

    if sp.pick_variant("auto") != "llvm_ad_rgb":
        pytest.skip("640x480 path tracing takes minutes with scalar_rgb (no working llvm_ad_rgb variant here)")
    res = make_capture(tmp_path / "c", SynthConfig(object="dark", frames=4, test_frames=0, seed=2, renderer="pbr",
                                                   spp=4))
    det = cv2.aruco.CharucoDetector(make_cv_board(_board(res)))
    P = charuco_corners_mm(_board(res))
    cams = bop_io.load_scene_camera(res.train_scene / "scene_camera.json")
    errs = []
    for i, c in cams.items():
        grey = cv2.imread(str(res.frames[i]), cv2.IMREAD_GRAYSCALE)
        corners, ids, _, _ = det.detectBoard(grey)
        if ids is not None and len(ids) >= 4:
            uv = project_points(c.K, c.R_cam_from_world, c.t_cam_from_world, P[np.asarray(ids).ravel()])
            errs.append(np.linalg.norm(np.asarray(corners).reshape(-1, 2) - uv, axis=1))
    assert len(errs) == 4
    e = np.concatenate(errs)
    assert len(e) >= 24 and np.median(e) <= 0.3, (len(e), np.median(e))
    cap = res.capture_dir
    out = tmp_path / "scene"
    assert main(["capture", str(cap / "frames"), "--board", str(cap / "board.yaml"), "--camera",
                 str(cap / "camera.json"), "--out", str(out)]) == 0
    sc = bop_io.load_scene_camera(out / "scene_camera.json")
    assert len(sc) >= 3
    rot = np.array([rotation_angle_deg(c.R_cam_from_world, cams[i].R_cam_from_world) for i, c in sc.items()])
    tr = np.array([np.linalg.norm(c.t_cam_from_world - cams[i].t_cam_from_world) for i, c in sc.items()])
    assert np.median(rot) <= 0.1 and np.median(tr) <= 0.5 and rot.max() <= 0.5, (rot, tr)


def _board(res):
    from nerfpose.capture.board import load_board

    return load_board(res.capture_dir / "board.yaml")


def test_light_transport_is_physical():
    """Soft shadows, inter-reflection and materials: the shadowed board is lit by the sky and the room
    (never black), a shadow has a penumbra, paper is far brighter than ink, and glossy materials show
    highlights brighter than their diffuse colour allows."""
    gen = _Generator(SynthConfig(object="cylinder", frames=2, test_frames=0, seed=1, noise=0, **TINY))
    rgb, _, vg, _ = gen.render_view("train", 0)
    lin = gen.pbr.render(invert_T(gen.poses["train"][0])[None], _light(gen, "train", 0), [], seed=5)
    assert np.isfinite(lin).all() and lin.min() >= 0
    grey = lin.mean(-1)
    board = ~vg.mask & (vg.depth > 0)
    assert np.percentile(grey[board], 1) > 0.001  # no black: sky and indirect light everywhere
    hi = np.percentile(grey[board], 95)
    lo = np.percentile(grey[board], 5)
    assert hi / lo > 5  # paper vs ink (and shadow)
    # the metal can mirrors the bright sky / light: some of its pixels outshine any diffuse paper
    assert grey[vg.mask].max() > hi


def test_materials_and_bad_input():
    mi_ = sp._mitsuba(sp.pick_variant("auto"), 1)
    tex = {"type": "rgb", "value": [0.5, 0.4, 0.3]}
    for m in sp.MATERIALS:
        assert mi_.load_dict(sp._bsdf(m, tex)) is not None
    with pytest.raises(InputError, match="unknown material"):
        sp._bsdf("velvet", tex)
    with pytest.raises(InputError, match="unknown Mitsuba variant"):
        sp.pick_variant("cuda_spectral_polarized")
    with pytest.raises(InputError, match="renderer"):
        SynthConfig(renderer="raytracer").check()
    with pytest.raises(InputError, match="jpeg"):
        SynthConfig(jpeg_quality=101).check()


def test_material_option_replaces_the_objects_surface():
    """``SynthConfig.material`` gives the object (a mesh file's default plastic, a built-in's own) another
    surface: chrome mirrors the room where matte shows its colour; the cached object keeps its own."""
    from nerfpose.synth.objects import procedural_object

    cfg = dict(object="box", frames=1, test_frames=0, seed=2, noise=0, **TINY)
    gens = {m: _Generator(SynthConfig(material=m, **cfg)) for m in ("matte", "chrome")}
    assert gens["chrome"].obj.material == "chrome" and procedural_object("box").material == "matte"
    out = {}
    for m, gen in gens.items():
        rgb, _, vg, _ = gen.render_view("train", 0)
        out[m] = rgb.astype(np.float32)[vg.mask]
    assert np.abs(out["chrome"] - out["matte"]).mean() > 20.0
    with pytest.raises(InputError, match="unknown material"):
        SynthConfig(material="velvet").check()


def test_variant_falls_back_to_scalar_with_a_warning(monkeypatch, caplog):
    sp._llvm_probe.cache_clear()
    monkeypatch.setattr(sp, "_llvm_probe", lambda: "exit status -6: LLVM ERROR")
    with caplog.at_level("WARNING"):
        assert sp.pick_variant("auto") == "scalar_rgb"
    assert "llvm_ad_rgb" in caplog.text and "scalar_rgb" in caplog.text and "LLVM ERROR" in caplog.text
    assert sp.pick_variant("scalar_rgb") == "scalar_rgb"


def test_atlas_reproduces_the_colour_function():
    """The baked atlas, sampled bilinearly at a triangle's interior points, gives the object's colour."""
    from nerfpose.synth.objects import procedural_object

    o = procedural_object("box")
    at = sp.object_atlas(o)
    rng = np.random.default_rng(0)
    tri = rng.integers(len(o.faces), size=400)
    b = rng.dirichlet([2, 2, 2], size=400)
    uv = (b[:, :1] * at.uv[tri, 0] + b[:, 1:2] * at.uv[tri, 1] + b[:, 2:] * at.uv[tri, 2])
    Ha, Wa = at.image.shape[:2]
    px = cv2.remap(at.image, (uv[:, 0] * Wa - 0.5).astype(np.float32).reshape(-1, 1),
                   (uv[:, 1] * Ha - 0.5).astype(np.float32).reshape(-1, 1), cv2.INTER_NEAREST).reshape(-1, 3)
    xyz = np.einsum("nk,nkj->nj", b, o.vertices[o.faces[tri]])
    want = np.round(o.albedo(tri, b[:, 1:], xyz) * 255)
    assert np.mean(np.all(np.abs(px - want) <= 1, axis=1)) > 0.9  # nearest texel: texture edges differ


@pytest.mark.slow  # path-traced captures, blurred and not
def test_motion_blur_and_jpeg_keep_the_gt(tmp_path):
    """Motion blur (sub-frames along the path) smooths the background's edges; JPEG changes the pixels a
    little; neither moves the ground truth."""
    base = dict(object="box", frames=3, test_frames=0, seed=6, noise=0, width=128, height=96, renderer="pbr", spp=16)
    sharp = make_capture(tmp_path / "s", SynthConfig(**base))
    blurred = make_capture(tmp_path / "b", SynthConfig(blur_px=12.0, **base))
    jpeg = make_capture(tmp_path / "j", SynthConfig(jpeg_quality=60, **base))
    ratios = []
    for i in range(3):
        a, b, j = (cv2.imread(str(r.frames[i]), cv2.IMREAD_GRAYSCALE).astype(np.float32) for r in (sharp, blurred, jpeg))
        mask = bop_io.load_mask(sharp.train_scene / "mask" / f"{i:06d}_000000.png").astype(np.uint8)
        bg = cv2.dilate(mask, np.ones((7, 7), np.uint8)) == 0  # the object is the orbit's pivot: hardly moves
        grad = [np.hypot(*np.gradient(cv2.GaussianBlur(x, (0, 0), 1.5)))[bg].mean() for x in (a, b)]
        ratios.append(grad[1] / grad[0])
        assert 0 < np.abs(a - j).mean() < 12  # quality 60 on a small, noisy image
    assert max(ratios) < 0.95 and np.mean(ratios) < 0.85, ratios
    for r in (blurred, jpeg):
        for sub in ("scene_gt.json", "scene_camera.json", "scene_gt_info.json"):
            assert (sharp.train_scene / sub).read_bytes() == (r.train_scene / sub).read_bytes()


def test_cli(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["synth", str(out), "--renderer", "pbr", "--spp", "2", "--frames", "1", "--test-frames", "1",
                 "--size", "64x48", "--occluders", "1", "--jpeg", "90"]) == 0
    info = json.loads((out / "gt" / "synth_info.json").read_text())
    assert info["renderer"].startswith("pbr (Mitsuba ") and info["config"]["spp"] == 2
    capsys.readouterr()
    assert main(["synth", str(tmp_path / "x"), "--renderer", "pbr", "--spp", "0"]) == 2
    assert "spp" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
