"""Crop affines, NOCS mapping, and the loss (fast vs naive, invariances)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nerfpose.errors import InputError
from nerfpose.regress.functional import (
    LossWeights,
    NocsMapping,
    apply_affine,
    crop_affine,
    crop_K,
    decode_nocs_png,
    encode_nocs_png,
    invert_affine,
    parse_nocs_mapping,
    regression_loss,
    square_box,
)


def test_crop_affine_maps_square_onto_pixel_centres():
    A = crop_affine(100.0, 50.0, 40.0, 20)  # 2 full px per crop px
    # The square's left edge (continuous) x = 80 maps to the crop's left edge -0.5.
    np.testing.assert_allclose(apply_affine(A, np.array([[80.0, 30.0], [120.0, 70.0]])), [[-0.5, -0.5], [19.5, 19.5]])
    np.testing.assert_allclose(apply_affine(invert_affine(A), apply_affine(A, np.array([[3.0, 7.0]]))), [[3.0, 7.0]])


def test_crop_K_equals_affine_after_projection():
    rng = np.random.default_rng(0)
    K = np.array([[500.0, 0, 320], [0, 510.0, 240], [0, 0, 1]])
    A = crop_affine(*square_box([200, 100, 80, 60], 1.2), 32)
    p = rng.normal(size=(10, 3)) * 30 + [0, 0, 500]
    uv = (p @ K.T)[:, :2] / (p @ K.T)[:, 2:]
    Kc = crop_K(K, A)
    uvc = (p @ Kc.T)[:, :2] / (p @ Kc.T)[:, 2:]
    np.testing.assert_allclose(uvc, apply_affine(A, uv), atol=1e-9)


def test_nocs_mapping_forms_and_png_roundtrip():
    m = parse_nocs_mapping({"nocs": {"offset_mm": [-1, -2, -3], "scale_mm": 10}})
    assert m.scale_mm == (10.0, 10.0, 10.0)
    m2 = parse_nocs_mapping({"min_xyz": [-1, -2, -3], "size_xyz": [10, 10, 10]})
    assert m2 == m
    xyz = np.array([[0.5, 1.0, 2.0]])
    np.testing.assert_allclose(m.to_mm(m.to_nocs(xyz)), xyz)
    with pytest.raises(InputError, match="scale"):
        parse_nocs_mapping({"offset_mm": [0, 0, 0], "scale_mm": [1, 0, 1]})
    with pytest.raises(InputError):
        parse_nocs_mapping({"foo": 1})
    nocs = np.random.default_rng(0).uniform(0, 1, (4, 5, 3))
    valid = np.zeros((4, 5), bool)
    valid[1:3, 1:4] = True
    dec, v = decode_nocs_png(encode_nocs_png(nocs, valid))
    assert (v == valid).all()
    np.testing.assert_allclose(dec[valid], nocs[valid], atol=1 / 65535)
    assert NocsMapping.from_bbox([0, 0, 0], [2, 4, 8]).to_nocs(np.array([1.0, 2.0, 4.0])).tolist() == [0.5, 0.5, 0.5]


def _naive_loss(ml, op, mg, og, w: LossWeights, gs: float):
    """Per-pixel loops of the same definitions."""
    B, _, H, W = op.shape
    p = torch.sigmoid(ml)
    lm = ((p - mg) ** 2).mean()
    mse = sum(float(((op[b, :, i, j] - og[b, :, i, j]) ** 2).sum()) * float(mg[b, 0, i, j])
              for b in range(B) for i in range(H) for j in range(W)) / (float(mg.sum()) + 1)
    gx = gy = 0.0
    nx = ny = 0.0
    nrm = 0.0
    nn_ = 0.0
    for b in range(B):
        for i in range(H):
            for j in range(W):
                if j + 1 < W and mg[b, 0, i, j] * mg[b, 0, i, j + 1]:
                    d = (op[b, :, i, j + 1] - op[b, :, i, j] - og[b, :, i, j + 1] + og[b, :, i, j]) * gs
                    gx += float((d ** 2).sum())
                    nx += 1
                if i + 1 < H and mg[b, 0, i, j] * mg[b, 0, i + 1, j]:
                    d = (op[b, :, i + 1, j] - op[b, :, i, j] - og[b, :, i + 1, j] + og[b, :, i, j]) * gs
                    gy += float((d ** 2).sum())
                    ny += 1
                if i + 1 < H and j + 1 < W and mg[b, 0, i, j] * mg[b, 0, i, j + 1] * mg[b, 0, i + 1, j]:
                    c = 0.0
                    for ch in range(3):
                        a, g = (torch.stack([(o[b, ch, i, j + 1] - o[b, ch, i, j]) * gs,
                                             (o[b, ch, i + 1, j] - o[b, ch, i, j]) * gs, torch.tensor(-1.0)])
                                for o in (op, og))
                        c += float((1 - torch.dot(a, g) / (a.norm() * g.norm())) ** 2)
                    nrm += c / 3
                    nn_ += 1
    grad = gx / (nx + 1) + gy / (ny + 1)
    normal = nrm / (nn_ + 1)
    return w.w1 * lm + w.w2 * (w.l1 * mse + w.l2 * grad + w.l3 * normal)


def test_loss_matches_naive_and_is_zero_at_target():
    g = torch.Generator().manual_seed(0)
    B, H, W = 2, 6, 7
    og = torch.rand((B, 3, H, W), generator=g)
    op = torch.rand((B, 3, H, W), generator=g)
    mg = (torch.rand((B, 1, H, W), generator=g) > 0.3).float()
    ml = torch.randn((B, 1, H, W), generator=g)
    w = LossWeights(1.0, 2.0, 1.0, 0.3, 0.7)
    out = regression_loss(ml, op, mg, og, w, grad_scale=5.0)
    assert float(out["loss"]) == pytest.approx(float(_naive_loss(ml, op, mg, og, w, 5.0)), rel=1e-5)
    same = regression_loss(torch.full_like(ml, 30.0) * (2 * mg - 1), og.clone(), mg, og, w)
    assert float(same["mse"]) == 0 and float(same["grad"]) == 0 and float(same["normal"]) < 1e-10
    assert float(same["mask"]) < 1e-10


def test_grad_and_normal_terms_ignore_constant_offsets():
    g = torch.Generator().manual_seed(1)
    og = torch.rand((1, 3, 8, 8), generator=g)
    mg = torch.ones((1, 1, 8, 8))
    op = (og + 0.1).requires_grad_(True)
    out = regression_loss(torch.zeros((1, 1, 8, 8)), op, mg, og)
    vals = {k: float(v.detach()) for k, v in out.items()}
    assert vals["mse"] > 0.02
    assert vals["grad"] < 1e-10 and vals["normal"] < 1e-10
    out["loss"].backward()
    assert torch.isfinite(op.grad).all()


def test_l1_nocs_option_and_lr_schedules():
    import torch

    from nerfpose.regress.train import TrainConfig, lr_at

    g = torch.Generator().manual_seed(0)
    m = torch.ones((1, 1, 8, 8))
    t = torch.rand((1, 3, 8, 8), generator=g)
    p = t + 0.1
    logit = torch.full((1, 1, 8, 8), 10.0)
    l2 = regression_loss(logit, p, m, t)["mse"]
    l1 = regression_loss(logit, p, m, t, nocs_norm="l1")["mse"]
    assert abs(float(l2) - 3 * 0.01 * 64 / 65) < 1e-5 and abs(float(l1) - 3 * 0.1 * 64 / 65) < 1e-5
    with pytest.raises(ValueError):
        regression_loss(logit, p, m, t, nocs_norm="huber")
    cfg = TrainConfig(lr=1e-3, warmup_frac=0.1)
    assert lr_at(cfg, 0.0) == pytest.approx(5e-5) and lr_at(cfg, 0.1) == pytest.approx(1e-3)
    assert lr_at(cfg, 1.0) == pytest.approx(2e-5) and lr_at(cfg, 0.05) < lr_at(cfg, 0.1) > lr_at(cfg, 0.5)
    assert lr_at(TrainConfig(lr=1e-3, schedule="cosine"), 0.0) == pytest.approx(1e-3)
