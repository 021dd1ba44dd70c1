"""Mesh extraction helpers: crevice closing (mask-restricted) and the contour weights of the surface
level calibration."""

from __future__ import annotations

import numpy as np

from nerfpose.reconstruct import export


def _block_with_slits() -> np.ndarray:
    """(40, 40, 40) solid block (voxels 5..34 on each axis) with two slits cut from its top face
    (z index 5) down 8 voxels: one 1 voxel wide (x = 15), one 8 voxels wide (x = 24..31)."""
    s = np.zeros((40, 40, 40), bool)
    s[5:35, 5:35, 5:35] = True
    s[5:13, 5:35, 15] = False
    s[5:13, 5:35, 24:32] = False
    return s


def test_close_crevices_fills_narrow_slits_only():
    s = _block_with_slits()
    c = export.close_crevices(s, 2, np.zeros(3), 1.0)
    assert c[6:13, 6:34, 15].all()  # the 1-voxel slit is filled (but at its mouth and open ends)
    assert not c[5:13, 5:35, 26:30].any()  # the wide notch stays
    assert (c | ~s).all()  # nothing removed
    assert not c[:5].any() and not c[35:].any()  # nothing added outside the block's faces


def test_close_crevices_keeps_what_a_mask_sees_through():
    """A camera above the block (looking along +z) whose mask is empty along the narrow slit's
    column: the views say the slit is open, so the closing may not fill it."""
    s = _block_with_slits()
    H = W = 101
    K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
    cam = np.eye(4)
    cam[:3, 3] = [-15.0, -20.0, 200.0]  # voxel x = 15 projects onto column u = 50
    mask = np.ones((H, W), bool)
    mask[:, 50] = False
    views = export.MaskViews(K[None], cam[None], mask[None])
    c = export.close_crevices(s, 2, np.zeros(3), 1.0, views)
    assert not c[5:13, 5:35, 15].any()
    # Without the evidence it is filled.
    assert export.close_crevices(s, 2, np.zeros(3), 1.0)[6:13, 6:34, 15].all()


def test_inside_masks_projection():
    K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
    cam = np.eye(4)
    cam[:3, 3] = [0.0, 0.0, 100.0]
    mask = np.zeros((101, 101), bool)
    mask[40:61, 40:61] = True  # |u - 50| <= 10 px = |x| <= 10 mm at z 0
    views = export.MaskViews(K[None], cam[None], mask[None])
    pts = np.array([[0.0, 0, 0], [9.0, 0, 0], [12.0, 0, 0], [0, -15.0, 0], [0, 0, -150.0]])
    # The last point is behind the camera: no evidence, inside.
    assert export.inside_masks(pts, views).tolist() == [True, True, False, False, True]


def test_contour_weights_count_views_per_cell():
    """A rim cell on every view's contour weighs 1/N per pixel; a wall cell seen by one view, 1."""
    rim = np.array([[0, 0, 0]])
    views = [np.concatenate([rim, rim, [[5, i, 0]]]) for i in range(4)]  # 2 rim pixels + 1 own wall pixel
    w = export.contour_weights(views).reshape(4, 3)
    assert np.allclose(w[:, :2], 0.25) and np.allclose(w[:, 2], 1.0)
    # Every view's wall cell counts as much as the rim, which all of them share.
    assert np.isclose(w[:, :2].sum(), w[:, 2].sum() / 2)
    assert export.contour_weights([np.zeros((0, 3), np.int64)]).shape == (0,)
