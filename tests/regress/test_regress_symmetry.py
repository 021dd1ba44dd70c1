"""Near symmetries (regress/symmetry.py): found on a bent shape, used by the loss only for two-sided views,
the loss commits to a look-alike instead of averaging two, and the colour check picks the true pose.

Why (issue 35): a regressor trained on up + down captures of a banana-like object (a half-turn about
its bisector maps the shape onto itself within ~1 % of its diameter) predicted the middle of the two
look-alike NOCS targets -- a squashed object -- and PnP put it too near the camera.
"""

from __future__ import annotations

import numpy as np
import pytest


def arc_mesh(colour: bool = True):
    """A torus arc (banana-like, ~140 mm long) in the x-y plane, symmetric under the half-turn about y
    only; vertex colours red at the -x end, green at the +x end (what tells the look-alikes apart)."""
    import trimesh

    R, r = 90.0, 14.0
    a = np.linspace(-np.radians(50), np.radians(50), 41)
    b = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    A, B = np.meshgrid(a, b, indexing="ij")
    rho = R + r * np.cos(B)
    v = np.stack([rho * np.sin(A), rho * np.cos(A) - R, r * np.sin(B)], -1).reshape(-1, 3)
    faces = []
    n, m = len(a), len(b)
    for i in range(n - 1):
        for j in range(m):
            p, q = i * m + j, i * m + (j + 1) % m
            faces += [[p, p + m, q], [q, p + m, q + m]]
    for end, sign in ((0, 1), (n - 1, -1)):  # caps
        c = len(v)
        v = np.vstack([v, v[end * m:(end + 1) * m].mean(0)])
        for j in range(m):
            p, q = end * m + j, end * m + (j + 1) % m
            faces.append([c, q, p] if sign > 0 else [c, p, q])
    v = v - 0.5 * (v.min(0) + v.max(0))
    mesh = trimesh.Trimesh(v, np.array(faces), process=False)
    if colour:
        s = (v[:, 0] - v[:, 0].min()) / np.ptp(v[:, 0])
        col = np.stack([255 * (1 - s), 255 * s, 60 + 0 * s, 255 + 0 * s], 1).astype(np.uint8)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=col)
    return mesh


def _views(below: bool, n: int = 12, seed: int = 0) -> np.ndarray:
    """(n, 4, 4) cam_from_obj on a ring above (or below) the object, elevations 20-70 deg."""
    from nerfpose.geometry import look_at

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        el = rng.uniform(np.radians(20), np.radians(70)) * (-1 if below else 1)
        az = rng.uniform(0, 2 * np.pi)
        out.append(look_at(400 * np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)]),
                           np.zeros(3)))
    return np.array(out)


def test_near_symmetry_of_a_bent_shape_and_none_with_a_knob_at_one_end():
    import trimesh

    from nerfpose.regress.symmetry import near_symmetries

    m = arc_mesh()
    syms = near_symmetries(np.asarray(m.vertices), np.asarray(m.faces))
    assert len(syms) == 1 and syms[0].residual < 0.03
    R = syms[0].T[:3, :3]
    assert np.allclose(np.abs(np.diag(R)), 1.0, atol=0.02) and R[1, 1] > 0.98  # the half-turn about y
    v = np.asarray(m.vertices)
    knob = trimesh.creation.icosphere(subdivisions=2, radius=30.0)
    knob.apply_translation(v[np.argmax(v[:, 0])])
    knobbed = trimesh.util.concatenate([trimesh.Trimesh(v, np.asarray(m.faces), process=False), knob])
    assert near_symmetries(np.asarray(knobbed.vertices), np.asarray(knobbed.faces)) == []


def test_auto_uses_them_only_for_views_from_opposite_sides():
    from nerfpose.errors import InputError
    from nerfpose.regress.symmetry import training_symmetries

    m = arc_mesh()
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    up, down = _views(below=False), _views(below=True, seed=1)
    two = np.repeat([1, 2], len(up))
    got, info = training_symmetries("auto", v, f, up)
    assert got == [] and info["two_sided_views"] is False  # an up capture trains as before
    got, info = training_symmetries("auto", v, f, np.concatenate([up, _views(below=False, seed=1)]), two)
    assert got == [] and info["two_sided_views"] is False  # two captures from above: as before
    got, info = training_symmetries("auto", v, f, np.concatenate([up, down]), two)
    assert len(got) == 1 and info["two_sided_views"] and info["candidates"][0]["used"]
    assert training_symmetries("off", v, f, np.concatenate([up, down]), two)[0] == []
    assert len(training_symmetries("on", v, f, up)[0]) == 1
    with pytest.raises(InputError):
        training_symmetries("maybe", v, f, up)


def test_nocs_affine_is_the_turn_in_nocs_coordinates():
    from nerfpose.regress.functional import NocsMapping
    from nerfpose.regress.symmetry import near_symmetries, nocs_symmetry_affines

    m = arc_mesh()
    v = np.asarray(m.vertices)
    mp = NocsMapping.from_bbox(v.min(0), v.max(0) - v.min(0))
    s = near_symmetries(v, np.asarray(m.faces))[0]
    (M, b), = nocs_symmetry_affines([s], mp.offset_mm, mp.scale_mm)
    x = v[::7]
    turned = x @ s.T[:3, :3].T + s.T[:3, 3]
    assert np.allclose(mp.to_nocs(x) @ M.T + b, mp.to_nocs(turned), atol=1e-9)


def test_loss_commits_to_a_look_alike_instead_of_averaging():
    """Two samples with the same input and look-alike targets T and S(T): the plain loss is lowest for
    the average of the two (the squashed prediction), the near-symmetry loss for committing to one."""
    import torch

    from nerfpose.regress.functional import regression_loss

    g = torch.Generator().manual_seed(0)
    n = 16
    yy, xx = torch.meshgrid(torch.linspace(0.1, 0.9, n), torch.linspace(0.1, 0.9, n), indexing="ij")
    T = torch.stack([xx, yy, 0.3 + 0.2 * xx * yy])[None]  # (1, 3, n, n)
    T = T + 0.01 * torch.rand(T.shape, generator=g)
    ST = torch.stack([1 - T[:, 0], T[:, 1], 1 - T[:, 2]], 1)  # the half-turn about y in NOCS
    tgt = torch.cat([T, ST])
    alt = torch.cat([ST, T])[None]
    mask = torch.ones((2, 1, n, n))
    logit = torch.full((2, 1, n, n), 20.0)
    commit = torch.cat([T, T])
    middle = 0.5 * (T + ST).expand(2, -1, -1, -1)
    for norm in ("l1", "l2"):
        plain = {k: float(regression_loss(logit, p, mask, tgt, nocs_norm=norm)["loss"])
                 for k, p in (("commit", commit), ("middle", middle))}
        assert plain["middle"] < plain["commit"]
        sym = {k: regression_loss(logit, p, mask, tgt, nocs_norm=norm, nocs_alt=alt, alt_weight=0.2)
               for k, p in (("commit", commit), ("middle", middle))}
        assert float(sym["commit"]["loss"]) < float(sym["middle"]["loss"])
        assert float(sym["commit"]["alt"]) == 0.5  # the second sample was matched to its look-alike
    # A prediction equal to its target costs nothing either way; without alternatives nothing changes.
    exact = regression_loss(logit, tgt, mask, tgt, nocs_norm="l1", nocs_alt=alt)
    assert float(exact["mse"]) < 1e-6 and float(exact["alt"]) == 0.0
    a = regression_loss(logit, middle, mask, tgt, nocs_norm="l1")
    b = regression_loss(logit, middle, mask, tgt, nocs_norm="l1", nocs_alt=torch.zeros((0, 2, 3, n, n)))
    assert all(torch.allclose(a[k], b[k]) for k in ("loss", "mse", "grad", "normal"))


def test_colour_check_picks_the_true_pose_of_two_look_alikes():
    from nerfpose.geometry import look_at, rotation_angle_deg
    from nerfpose.regress.symmetry import SymmetryChooser, near_symmetries
    from nerfpose.render import MeshRenderer

    m = arc_mesh()
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    col = np.asarray(m.visual.vertex_colors)[:, :3]
    S = near_symmetries(v, f)[0].T
    K = np.array([[300.0, 0, 31.5], [0, 300.0, 31.5], [0, 0, 1]])
    ch = SymmetryChooser(v, f, col, [S])
    for eye in ([60.0, -500.0, 300.0], [-200.0, 100.0, -450.0]):
        T = look_at(np.array(eye), np.zeros(3))
        img, hit = ch.render(K, T, 64)
        img = 0.7 * img + 20.0  # another light
        k, T1, scores = ch.choose(T, img, K)
        assert k == 0 and scores[0] > scores[1]
        k, T2, scores = ch.choose(T @ S, img, K)  # the network committed to the look-alike
        assert k == 1 and rotation_angle_deg(T2[:3, :3], T[:3, :3]) < 1.0
        assert np.linalg.norm(T2[:3, 3] - T[:3, 3]) < 1.0
        # the look-alike's silhouette is (almost) the same: only the colours told them apart
        m1 = MeshRenderer(v, f).render_mask(K, T, 64, 64)
        m2 = MeshRenderer(v, f).render_mask(K, T @ S, 64, 64)
        assert (m1 & m2).sum() / (m1 | m2).sum() > 0.85


def test_training_from_both_sides_stores_them_and_predict_uses_them(tmp_path):
    """`nerfpose train` on a capture from above and one from below of the arc (BOP onboarding sequences
    obj_000001_up / _down, read as the split onboarding_static) keeps its near
    symmetry (and the model's colours) in the checkpoint, `predict` checks each pose's look-alike; on
    the capture from above alone it keeps none."""
    import json
    import shutil

    import torch
    from tinydata import make_tiny_dataset

    from nerfpose.app.cli import main
    from nerfpose.datasets import bop_io

    args = ["--steps", "2", "--batch-size", "4", "--crop-size", "32", "--threads", "1", "--amp", "off",
            "--novel-pool", "8"]
    d = make_tiny_dataset(tmp_path / "arc", n_train=12, n_test=2, mesh=arc_mesh())
    low = make_tiny_dataset(tmp_path / "low", n_train=12, n_test=1, mesh=arc_mesh(), below=True, seed=1)
    on = tmp_path / "onb"  # a BOP onboarding root: the two captures as obj_000001_up / _down
    for name in ("models", "nocs_info.json"):
        (shutil.copytree if name == "models" else shutil.copy)(d["root"] / name, on / name)
    for side, src in (("up", d), ("down", low), ):
        shutil.copytree(src["root"] / "train" / "000001", on / "onboarding_static" / f"obj_000001_{side}")
    shutil.copytree(d["root"] / "train" / "000001", on / "onboarding_static" / "obj_000002_up")  # another object
    from nerfpose.regress.data import scene_dirs

    assert [p.name for p in scene_dirs(on, "onboarding_static", obj_id=1)] == ["obj_000001_down", "obj_000001_up"]
    assert [p.name for p in scene_dirs(on, "onboarding_static", [1], obj_id=1)] == ["obj_000001_up"]
    for both in (True, False):
        ck = tmp_path / f"ck{int(both)}"
        split = ["--split", "onboarding_static"] if both else []
        assert main(["train", str(on if both else d["root"]), "--out", str(ck), *split, *args]) == 0
        c = torch.load(ck / "regressor_obj_000001.pt", weights_only=True)
        rep = json.loads((ck / "regressor_obj_000001_report.json").read_text())
        assert rep["near_symmetry"]["two_sided_views"] is both, rep["near_symmetry"]
        if not both:
            assert c["near_symmetries"] == [] and "model_colors" not in c
            continue
        assert len(c["near_symmetries"]) == 1 and c["near_symmetries"][0]["residual"] < 0.02, rep["near_symmetry"]
        assert c["model_colors"].shape == (c["model_vertices"].shape[0], 3)
        rows = (ck / "regressor_obj_000001.csv").read_text().splitlines()
        assert rows[0].endswith(",alt") and rows[-1].split(",")[-1] != ""
        out = tmp_path / "pred"
        assert main(["predict", str(d["root"]), "--checkpoint", str(ck), "--out", str(out), "--threads", "1",
                     "--no-refine"]) == 0
        # The solver with the network's outputs replaced by the truth's, once as they are and once turned
        # (the network committed to the look-alike): the colour check returns the true pose both times.
        import cv2

        from nerfpose.geometry import rotation_angle_deg
        from nerfpose.regress.data import warp
        from nerfpose.regress.functional import crop_affine, decode_nocs_png, square_box
        from nerfpose.regress.predict import Regressor
        from nerfpose.regress.solver import SolverConfig

        reg = Regressor(c)
        assert reg.chooser is not None and len(reg.sym_inverse) == 1
        sd = d["root"] / "test" / "000001"
        g = bop_io.load_scene_gt(sd / "scene_gt.json")[0][0]
        box = bop_io.load_scene_gt_info(sd / "scene_gt_info.json")[0][0].bbox_visib
        rgb = bop_io.load_rgb(sd / "rgb" / "000000.png")
        nocs, valid = decode_nocs_png(cv2.imread(str(sd / "nocs" / "000000_000000.png"), cv2.IMREAD_UNCHANGED)[..., ::-1])
        n = reg.spec.out_size
        A = crop_affine(*square_box(box, reg.spec.pad), n)
        nc = warp(nocs, A, n, nearest=True)
        mp = warp(valid.astype(np.float32), A, n, nearest=True)
        (M, b), = [(np.linalg.inv(Mi), -np.linalg.inv(Mi) @ bi) for Mi, bi in reg.sym_inverse]  # the turn itself
        for turned, want in ((False, 0), (True, 1)):
            x = np.where(mp[..., None] > 0, nc @ M.T + b, 0.0) if turned else nc
            res = reg.solve(mp, x.astype(np.float32), A, d["K"], SolverConfig(), None, rgb=rgb)
            assert res.info["near_symmetry"]["chosen"] == want, res.info["near_symmetry"]
            assert rotation_angle_deg(res.R, g.R) < 5.0 and np.linalg.norm(res.t - g.t) < 0.05 * d["diameter"]
