"""The geometry chain (crops, targets, NOCS, K of the crop) and the solvers on ground-truth inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfpose.datasets import bop_io
from nerfpose.metrics import add_error
from nerfpose.regress.data import AugmentConfig, CropSpec, center_crop, load_split, make_batch
from nerfpose.regress.functional import NocsMapping, crop_affine, crop_K
from nerfpose.regress.novel_views import NovelViewRenderer
from nerfpose.regress.solver import (
    CallableMaskRenderer,
    MeshMaskRenderer,
    SolverConfig,
    mask_scores,
    solve_pose,
)

SPEC = CropSpec(crop_size=64)


@pytest.fixture(scope="module")
def bank(tiny_dataset):
    return load_split(tiny_dataset["root"], "train", 1, SPEC)


def _solve_bank(bank, tiny, cfg, renderer, idx=None):
    idx = torch.arange(len(bank)) if idx is None else idx
    b = make_batch(bank, idx, SPEC, None, torch.Generator().manual_seed(0))
    verts = np.asarray(tiny["mesh"].vertices)
    errs = []
    for k, i in enumerate(idx.tolist()):
        cx, cy, side = bank.squares[i]
        Kc = crop_K(bank.K[i], crop_affine(cx, cy, side, SPEC.out_size))
        res = solve_pose(b["mask"][k, 0].numpy(), b["nocs"][k].permute(1, 2, 0).numpy(), Kc, tiny["mapping"], cfg,
                         renderer)
        T = bank.cam_from_obj[i]
        errs.append(add_error(res.R, res.t, T[:3, :3], T[:3, 3], verts))
    return np.array(errs)


@pytest.mark.parametrize("method", ["nerf-pnp", "pnp"])
def test_solvers_on_gt_targets_of_the_training_batches(bank, tiny_dataset, method):
    """Un-jittered batch targets + the crop's K give back the GT poses: ADD-0.1d 100 %."""
    mesh = tiny_dataset["mesh"]
    r = MeshMaskRenderer(mesh.vertices, mesh.faces, n_threads=1)
    errs = _solve_bank(bank, tiny_dataset, SolverConfig(method=method), r)
    assert np.all(errs < 0.1 * tiny_dataset["diameter"]), errs
    assert np.median(errs) < 0.03 * tiny_dataset["diameter"]


def test_center_crop_equals_unjittered_batch(bank):
    b = make_batch(bank, torch.arange(3), SPEC, None, torch.Generator().manual_seed(0))
    torch.testing.assert_close(center_crop(bank.rgb[:3], SPEC), b["rgb"])


def test_augmented_batch_shapes_and_ranges(bank):
    g = torch.Generator().manual_seed(0)
    b = make_batch(bank, torch.arange(len(bank)), SPEC, AugmentConfig(p_occlude=1.0, p_background=1.0), g)
    assert b["rgb"].shape == (len(bank), 3, 64, 64) and b["nocs"].shape == (len(bank), 3, 32, 32)
    assert float(b["rgb"].min()) >= 0 and float(b["rgb"].max()) <= 255
    assert set(torch.unique(b["mask"]).tolist()) <= {0.0, 1.0}
    assert float((b["valid"] * (1 - b["mask"])).abs().sum()) == 0
    # Occluders remove some object pixels from the targets.
    b0 = make_batch(bank, torch.arange(len(bank)), SPEC, AugmentConfig(p_occlude=0.0, p_background=1.0),
                    torch.Generator().manual_seed(0))
    assert float(b["mask"].sum()) < float(b0["mask"].sum())


def test_mask_renderers_and_scores(tiny_dataset, bank):
    mesh = tiny_dataset["mesh"]
    r = MeshMaskRenderer(mesh.vertices, mesh.faces, n_threads=1)
    from nerfpose.render import MeshRenderer

    ref = MeshRenderer(np.asarray(mesh.vertices), np.asarray(mesh.faces), n_threads=1)
    T = bank.cam_from_obj[0]
    K = bank.K[0]
    fn = CallableMaskRenderer(lambda K, T, size: ref.render(K, T, size[0], size[1], roi=None).mask)
    a = r.render_masks(K, np.stack([T, T]), 160, 120)
    b = fn.render_masks(K, T[None], 160, 120)
    assert a.shape == (2, 120, 160)
    assert (a[0] != b[0]).mean() < 0.002
    prec, rec = mask_scores(a, b[0])
    assert prec[0] > 0.99 and rec[0] > 0.99
    T2 = T.copy()
    T2[0, 3] += 30
    prec2, rec2 = mask_scores(r.render_masks(K, T2[None], 160, 120), b[0])
    assert prec2[0] < prec[0] - 0.1


def test_solver_needs_points():
    m = np.zeros((32, 32))
    m[0, :3] = 1
    mp = NocsMapping((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    assert solve_pose(m, np.zeros((32, 32, 3)), np.eye(3), mp, SolverConfig()) is None


def test_novel_views_are_consistent(tiny_dataset, bank):
    """Rendered views: the NOCS target + the view's square and K give back its pose."""
    nv = NovelViewRenderer(tiny_dataset["mesh"], tiny_dataset["mapping"], bank.cam_from_obj, bank.K, SPEC)
    pool = nv.render_bank(6, np.random.default_rng(0), torch.Generator().manual_seed(0), bank.backgrounds)
    assert len(pool) == 6 and pool.rgb.dtype == torch.uint8
    mesh = tiny_dataset["mesh"]
    errs = _solve_bank(pool, tiny_dataset, SolverConfig(), MeshMaskRenderer(mesh.vertices, mesh.faces, n_threads=1))
    assert np.all(errs < 0.05 * tiny_dataset["diameter"]), errs
    # Colours: the rendered object pixels are not the flat fallback grey.
    obj = pool.rgb.permute(0, 2, 3, 1)[pool.mask[:, 0].bool()].float()
    assert obj.std(0).mean() > 10


def test_load_split_reads_ground_truth(tiny_dataset, bank):
    assert len(bank) == 12
    assert bank.backgrounds is not None and bank.backgrounds.shape[1:] == (3, SPEC.ctx_size, SPEC.ctx_size)
    gts = bop_io.load_scene_gt(tiny_dataset["root"] / "train" / "000001" / "scene_gt.json")
    np.testing.assert_allclose(bank.cam_from_obj[0][:3, :3], gts[0][0].R)


def test_reconstruction_layout_reads_images_from_another_root(tiny_dataset, tmp_path):
    """A reconstruction exported to its own root (nocs/, scene_gt*, models/, nerf/*_frames.json, no rgb/)."""
    import json
    import shutil

    from nerfpose.regress.data import find_nocs_mapping

    src = tiny_dataset["root"] / "train" / "000001"
    dst = tmp_path / "recon" / "train" / "000001"
    dst.mkdir(parents=True)
    for f in ("scene_gt.json", "scene_gt_info.json"):
        shutil.copy(src / f, dst / f)
    shutil.copytree(src / "nocs", dst / "nocs")
    m = tiny_dataset["mapping"]
    (tmp_path / "recon" / "nerf").mkdir()
    (tmp_path / "recon" / "nerf" / "obj_000001_frames.json").write_text(json.dumps(
        {"obj_id": 1, "nocs": {"min_mm": list(m.offset_mm), "scale_mm": list(m.scale_mm)}}))
    assert find_nocs_mapping(tmp_path / "recon", dst, 1) == m
    b = load_split(tmp_path / "recon", "train", 1, SPEC, images_root=tiny_dataset["root"])
    assert len(b) == 12 and np.isfinite(b.K).all()
    from nerfpose.errors import InputError

    with pytest.raises(InputError, match="rgb"):
        load_split(tmp_path / "recon", "train", 1, SPEC, images_root=tmp_path)


def test_box_from_visible_mask_recentres_on_the_visible_part(bank):
    """Occluding one half of the object moves the crop onto the other half, as a test-time bbox_visib."""
    from nerfpose.regress.data import _visible_box_theta

    m = bank.mask[:4].float()
    ctr0, half0 = _visible_box_theta(m, SPEC)
    # Un-occluded: the nominal crop (centre 0, half-side 1 / ctx_factor) up to a pixel.
    assert float(ctr0.abs().max()) < 2.5 / SPEC.ctx_size
    assert np.allclose(half0.numpy(), 1 / SPEC.ctx_factor, atol=3 * SPEC.pad / SPEC.ctx_size)
    cut = m.clone()
    C = SPEC.ctx_size
    cut[..., : C // 2] = 0  # left half hidden
    ctr1, half1 = _visible_box_theta(cut, SPEC)
    # The centre moves right; the side (pad x max(w, h)) never grows and shrinks where w was the max.
    assert torch.all(ctr1[:, 0] > ctr0[:, 0] + 0.05) and torch.all(half1 <= half0 + 1e-6)
    assert bool((half1 < half0 - 0.05).any())


def test_occluders_keep_enough_of_the_object(bank):
    g = torch.Generator().manual_seed(1)
    aug = AugmentConfig(p_occlude=1.0, p_background=0.0, occlude_min_visib=0.5, scale_jitter=0, shift_jitter=0,
                        rot_deg=0, box_from_visible=False)
    idx = torch.arange(len(bank))
    b = make_batch(bank, idx, SPEC, aug, g)
    b0 = make_batch(bank, idx, SPEC, None, g)
    frac = b["mask"].sum((1, 2, 3)) / b0["mask"].sum((1, 2, 3))
    assert torch.all(frac >= 0.45) and float(frac.mean()) < 0.99
    assert float((b["valid"] * (1 - b["mask"])).abs().sum()) == 0


def test_scene_augmentation_changes_pixels_not_targets(bank):
    """Light, highlight, tone and blur jitter (AUGMENT_PRESETS["scene"] less its background mix) move the
    crop's pixels only: same targets as the capture preset under the same seed; the capture preset
    draws nothing extra (its batches are the ones the first version made)."""
    from dataclasses import replace

    from nerfpose.regress.data import AUGMENT_PRESETS, _light_jitter

    idx = torch.arange(len(bank))
    light = replace(AugmentConfig(**AUGMENT_PRESETS["scene"]), real_background_frac=0.5,
                    p_highlight=1.0, p_blur=1.0)
    b0 = make_batch(bank, idx, SPEC, AugmentConfig(), torch.Generator().manual_seed(3))
    b1 = make_batch(bank, idx, SPEC, light, torch.Generator().manual_seed(3))
    for k in ("mask", "nocs", "valid"):
        assert torch.equal(b0[k], b1[k])
    assert float((b0["rgb"] - b1["rgb"]).abs().mean()) > 5 and 0 <= float(b1["rgb"].min()) <= float(b1["rgb"].max()) <= 255
    g = torch.Generator().manual_seed(5)
    x = torch.rand((4, 3, 64, 64)) * 255
    state = g.get_state()
    assert torch.equal(_light_jitter(x, b0["mask"][:4], AugmentConfig(), g), x) and torch.equal(g.get_state(), state)
    # blur alone: a flat crop stays flat, an impulse spreads and keeps its sum
    blur = AugmentConfig(p_blur=1.0, blur_sigma=1.5)
    flat = torch.full((2, 3, 64, 64), 100.0)
    assert torch.allclose(_light_jitter(flat, b0["mask"][:2], blur, g), flat, atol=1e-3)
    imp = torch.zeros((2, 3, 64, 64))
    imp[:, :, 32, 32] = 255.0
    y = _light_jitter(imp, b0["mask"][:2], blur, g)
    assert float(y[:, :, 32, 32].max()) < 255 and torch.allclose(y.sum((2, 3)), imp.sum((2, 3)), rtol=1e-4)
