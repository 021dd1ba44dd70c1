"""Free space from multi-view stereo (nerfpose.reconstruct.stereo): the plane sweep finds a textured
plane's depth; on a small open cup seen from 45-65 deg elevation the masks' hull fills the cavity and
the stereo carving empties it, keeping the wall and the floor; on convex objects it carves none of the
solid."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_photo_carve import _inside, cup_regions, hull_scene  # noqa: E402

from nerfpose.reconstruct.stereo import (  # noqa: E402
    _box,
    agreeing_depths,
    fuse_depths,
    matching_images,
    stereo_carve,
    supported_peaks,
    sweep_depth,
    view_neighbours,
)


def _look_at(eye: np.ndarray) -> np.ndarray:
    """cam_from_world (4, 4) of a camera at ``eye`` (mm) looking at the origin, OpenCV axes."""
    z = -eye / np.linalg.norm(eye)
    x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z])
    T[:3, 3] = -T[:3, :3] @ eye
    return T


def _plane_views(eyes, W=96, H=72, f=120.0):
    """Views of the textured plane z = 0 (world mm): rgb (N, H, W, 3) float32, K, cam_from_world, true depth."""
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1.0]])
    uu, vv = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    ray_c = np.stack([uu, vv, np.ones_like(uu)], -1) @ np.linalg.inv(K).T
    imgs, Ts, depths = [], [], []
    for eye in eyes:
        T = _look_at(np.asarray(eye, np.float64))
        R, t = T[:3, :3], T[:3, 3]
        C = -R.T @ t
        d_w = ray_c @ R  # ray directions in world, per unit camera z
        s = -C[2] / d_w[..., 2]  # camera z of the plane point
        X = C + s[..., None] * d_w
        x, y = X[..., 0], X[..., 1]
        col = np.stack([np.sin(0.31 * x) * np.cos(0.23 * y), np.sin(0.17 * x + 0.29 * y), np.cos(0.41 * y - 0.13 * x)], -1)
        imgs.append((0.5 + 0.4 * col).astype(np.float32))
        Ts.append(T)
        depths.append(s)
    return np.stack(imgs), np.repeat(K[None], len(eyes), 0), np.stack(Ts), np.stack(depths)


def test_box_mean_is_the_border_clipped_window_mean():
    x = torch.rand(3, 2, 11, 13, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    ref = torch.nn.functional.avg_pool2d(x, 5, 1, 2, count_include_pad=False)
    assert torch.allclose(_box(x, 5), ref, atol=1e-12)


def test_sweep_finds_a_textured_plane_and_neighbours_confirm_it():
    img, K, T, true = _plane_views([(0, -60, 300), (50, -60, 290), (-50, -55, 295), (0, 20, 300)])
    H, W = true.shape[1:]
    nbs = view_neighbours(T, np.zeros(3), k=3, min_deg=3.0, max_deg=40.0)
    assert all(len(n) == 3 for n in nbs)
    depth = np.full(true.shape, np.nan)
    for i in range(len(T)):
        front, back = true[i] - 25.0, true[i] + 25.0  # the hull's span: 50 mm around the plane
        d, score, gap, tex = sweep_depth(i, nbs[i], img, np.ones((H, W), bool), K, T, front, back, step_mm=1.0)
        core = (slice(8, H - 8), slice(8, W - 8))
        err = np.abs(d - true[i])[core]
        assert np.median(err) < 1.0, np.median(err)
        assert np.median(score[core]) > 0.9
        depth[i] = d
    # the second hypothesis: none where the window leaves the mask (here: an empty mask), else a depth
    # at least unique_mm from the best one where a second peak exists
    for m, want_any in ((np.zeros((H, W), bool), False), (np.ones((H, W), bool), True)):
        second = {}
        d, *_ = sweep_depth(0, nbs[0], img, m, K, T, true[0] - 25.0, true[0] + 25.0, second_out=second)
        assert second["depth"].shape == (H, W) and np.isfinite(second["depth"]).any() == want_any
        ok = np.isfinite(second["depth"])
        assert (np.abs(second["depth"][ok] - d[ok]) > 4.0).all()
    # a wrong depth (the plane pushed 20 mm back in view 0) is not confirmed by the others
    depth[0] += 20.0
    kept = agreeing_depths(depth, K, T, nbs, agree_mm=2.0)
    assert np.isfinite(kept[0]).mean() < 0.05
    assert np.isfinite(kept[1]).mean() > 0.5


def test_fusion_averages_the_views_and_drops_a_depth_behind_their_surface():
    """Six views' depths of a plane with 1 mm of noise each: fused, the noise is well below a view's own;
    a patch that one view found 6 mm behind the plane is dropped or put back on it (the other views'
    points lie in front of it), and a patch another view found 6 mm in front (an error in the safe
    direction) drops none of the first view's true depths."""
    eyes = [(0, -60, 300), (50, -60, 290), (-50, -55, 295), (0, 20, 300), (40, 10, 300), (-40, 0, 300)]
    _, K, T, true = _plane_views(eyes)
    rng = np.random.default_rng(0)
    depth = true + rng.normal(0.0, 1.0, true.shape)
    depth[:, :, :4] = np.nan  # some pixels without a depth
    patch = (slice(30, 40), slice(40, 55))
    depth[0][patch] += 6.0
    depth[1][patch] -= 6.0
    fused, count = fuse_depths(depth, K, T, band_mm=3.0, max_deg=60.0, centre=np.zeros(3))
    core = np.zeros(true.shape[1:], bool)
    core[8:-8, 8:-8] = True
    rest = core.copy()
    rest[patch] = False
    err_raw = np.abs(depth - true)[:, rest]
    err = np.abs(fused - true)[:, rest]
    assert np.nanmedian(err) < 0.6 * np.nanmedian(err_raw), (np.nanmedian(err), np.nanmedian(err_raw))
    assert np.isfinite(fused[:, rest]).mean() > 0.95  # true depths stay
    assert np.median(count[:, rest]) >= 4
    bad = fused[0][patch] - true[0][patch]
    assert (np.isnan(bad) | (np.abs(bad) < 1.5)).mean() > 0.95, np.nanmedian(bad)
    assert np.isnan(fused[:, :, :4]).all()


def test_a_pixel_without_a_depth_takes_the_hypothesis_the_other_views_see():
    """View 0 has no depth of its own; its two hypotheses per pixel are a wrong one 20 mm in front (the
    rim an occluding edge's window matched) and the plane. The other views' points lie on the plane, so
    the plane is taken; a pixel whose only hypothesis lies 20 mm behind the plane (behind what the others
    see) or in front of it (nothing there) gets none, and one view's support is not enough."""
    eyes = [(0, -60, 300), (50, -60, 290), (-50, -55, 295), (0, 20, 300), (40, 10, 300), (-40, 0, 300)]
    _, K, T, true = _plane_views(eyes)
    fused = true.copy()
    fused[0] = np.nan
    N, H, W = true.shape
    cand = np.full((N, 2, H, W), np.nan)
    cand[0, 0] = true[0] - 20.0
    cand[0, 1] = true[0]
    cand[0, 1, :, :20] = true[0][:, :20] + 20.0  # only a hypothesis behind the plane
    cand[0, 0, :, 70:] = np.nan  # only the wrong one in front
    cand[0, 1, :, 70:] = np.nan
    cand[0, 0, :, 70:] = true[0][:, 70:] - 20.0
    got = supported_peaks(fused, cand, K, T, band_mm=3.0, min_views=2, max_deg=60.0, centre=np.zeros(3))
    core = np.zeros((H, W), bool)
    core[8:-8, 24:66] = True
    assert np.isfinite(got[0][core]).mean() > 0.95
    assert np.nanmax(np.abs(got[0][core] - true[0][core])) < 0.5
    assert np.isnan(got[0][:, :20]).all() and np.isnan(got[0][:, 70:]).all()
    assert np.array_equal(got[1:], fused[1:])
    one = np.full_like(fused, np.nan)
    one[0], one[1] = np.nan, true[1]
    assert np.isnan(supported_peaks(one, cand, K, T, 3.0, 2, 60.0, np.zeros(3))[0]).all()


def test_blur_keeps_the_depths_of_a_noisy_low_contrast_texture():
    """Pixel noise on a faint texture (a renderer's samples, a sensor) sinks the 5 x 5 correlation of the
    raw images below the match and uniqueness rules; the blurred images in a 7 x 7 window still match,
    at the true depth."""
    img, K, T, true = _plane_views([(0, -60, 300), (50, -60, 290), (-50, -55, 295), (0, 20, 300)])
    H, W = true.shape[1:]
    rng = np.random.default_rng(0)
    faint = 0.5 + (img - 0.5) * 0.15 / 0.4 + rng.normal(0, 0.04, img.shape)
    u8 = (np.clip(faint, 0, 1) * 255).round().astype(np.uint8)
    nbs = view_neighbours(T, np.zeros(3), k=3, min_deg=3.0, max_deg=40.0)
    core = (slice(8, H - 8), slice(8, W - 8))
    passed = {}
    for blur, win in ((0.0, 5), (1.0, 7)):
        d, s, g, _ = sweep_depth(0, nbs[0], matching_images(u8, blur), np.ones((H, W), bool), K, T,
                                 true[0] - 25.0, true[0] + 25.0, win=win)
        ok = ((s > 0.7) & (g > 0.1))[core]
        passed[blur] = ok.mean()
        if blur:
            assert np.median(np.abs(d - true[0])[core][ok]) <= 1.0
    assert passed[0.0] < 0.8 and passed[1.0] > 0.95, passed


def _hull_and_stereo(d: Path, kind: str, elev):
    mesh, sc, c, hull, lo, hi, p_obj, vox = hull_scene(d, kind, elev)
    carved, stats = stereo_carve(hull, lo, hi, sc.rgb, sc.mask, sc.K, sc.cam_from_world, c, board_z_mm=1.0)
    return mesh, hull, carved, stats, p_obj, vox


def test_stereo_opens_the_cup_and_keeps_its_wall_and_floor(tmp_path):
    mesh, hull, carved, stats, p, vox = _hull_and_stereo(tmp_path / "cup", "cup", (45.0, 65.0))
    reg = cup_regions(mesh, hull, p, vox)  # the cavity, its lower half too; the wall and floor
    core, low, wall, floor = reg["core"], reg["low"], reg["wall"], reg["floor"]
    assert hull[core].mean() > 0.95
    assert carved[core].mean() < 0.3, carved[core].mean()
    assert carved[low].mean() < 0.4, carved[low].mean()
    assert carved[wall].mean() > 0.9, carved[wall].mean()
    assert carved[floor].mean() > 0.9, carved[floor].mean()
    assert stats.after < stats.before and 0 < stats.kept_px <= stats.depth_px


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["blob", "box"])
def test_stereo_leaves_a_convex_object_solid(tmp_path, kind):
    mesh, hull, carved, stats, p, vox = _hull_and_stereo(tmp_path / kind, kind, (20.0, 70.0))
    solid = _inside(mesh, p)
    inside = solid & hull
    assert (inside & ~carved).sum() <= 0.02 * inside.sum(), ((inside & ~carved).sum(), inside.sum())


@pytest.mark.slow  # a 200-step fit (about 25 CPU-s); the quick loop has the carving of the same cup
def test_fit_opens_the_cup_the_visual_hull_fills(tmp_path):
    """The fit with ``stereo_carve`` (the seed carved, the free-space term on the confirmed depths) leaves
    the tiny cup's cavity empty, which its visual hull fills, and keeps its wall and floor solid."""
    from scenegen import make_scene

    from nerfpose.reconstruct.scene import load_scene
    from nerfpose.reconstruct.train import ReconstructConfig, Reconstructor

    torch.set_num_threads(1)
    mesh, board_from_obj, _, _ = make_scene(tmp_path / "cup", "cup", n_views=24, width=160, height=120,
                                            elev=(45.0, 65.0))
    mesh_h, sc, c, hull, lo, hi, p, vox = hull_scene(tmp_path / "cup", "cup", (45.0, 65.0))
    cfg = ReconstructConfig(iters=200, grid=(24, 48), stage_at=(0.0, 0.4), occ_every=16, rays=2048,
                            hull_res=40, surface_at=None, stereo_carve=True, carve_views=24)
    rec = Reconstructor(load_scene(tmp_path / "cup"), cfg)
    assert rec.pool_free is not None and torch.isfinite(rec.pool_free).any()
    rec.fit()
    nerf_from_obj = np.linalg.inv(rec.world_from_nerf()) @ board_from_obj
    q = p.reshape(-1, 3) @ nerf_from_obj[:3, :3].T + nerf_from_obj[:3, 3]
    with torch.no_grad():
        sigma = rec.field.query(torch.as_tensor(q, dtype=torch.float32), rgb=False)[0]
    sigma = sigma.numpy().reshape(p.shape[:3])
    full = 1 - np.exp(-sigma * vox) > 0.5  # a voxel's own opacity
    r = np.hypot(p[..., 0], p[..., 1])
    core = (r < 27.0 - 2 * vox) & (p[..., 2] > -20.0 + vox) & (p[..., 2] < 16.0 - 2 * vox)
    assert hull[core].mean() > 0.95
    assert full[core].mean() < 0.2, full[core].mean()
    solid = _inside(mesh, p)
    deep = solid & (r > 27.5) & (r < 29.5) & (p[..., 2] > -15.0) & (p[..., 2] < 15.0)  # the wall's middle
    floor = solid & (r < 24.0) & (p[..., 2] > 17.0) & (p[..., 2] < 19.0)
    assert full[deep].mean() > 0.8, full[deep].mean()
    assert full[floor].mean() > 0.8, full[floor].mean()


def test_free_space_opacity_is_what_lies_in_front_of_the_depth():
    """``render_rays(free_t=...)``: the opacity of the samples in front of each ray's free distance, with
    the density's gradient (the fit's free-space term); none in front of -inf; all of it past the far
    side; a ray whose free distance lies in front of the ball sees nothing there."""
    from nerfpose.reconstruct.field import GridField
    from nerfpose.reconstruct.render import render_rays

    f = GridField(np.array([-10.0] * 3), np.array([10.0] * 3), (11, 11, 11), sigma_ref_mm=2.0)
    with torch.no_grad():
        c = f.centres().view(-1, 3)
        f.values[:, 0] = torch.where(c.norm(dim=-1) < 6, 4.0, -10.0)  # an opaque ball of radius ~6 mm
    f.update_occupancy()
    o = torch.tensor([[0.0, 0, -30]]).expand(4, 3)
    d = torch.tensor([[0.0, 0, 1]]).expand(4, 3)
    near, far = torch.full((4,), 15.0), torch.full((4,), 45.0)
    free = torch.tensor([-np.inf, 20.0, 50.0, 30.0])  # nothing; in front of the ball; past it; its middle
    b = render_rays(f, o, d, near, far, 0.5, free_t=free)
    assert b.front[0] == 0 and b.front[1] < 1e-3
    assert torch.allclose(b.front[2], b.opacity[2]) and b.opacity[2] > 0.99
    assert 0.9 < float(b.front[3].detach()) <= float(b.opacity[3].detach())
    f.clear_grads()
    b.front[3].backward()
    rows, grad = f.take_grads()
    assert len(rows) and float(grad[:, 0].abs().sum()) > 0


def test_free_bound_is_the_nearest_depth_of_the_rays_own_stencil():
    """A ray through a pixel's centre is bounded by that pixel's confirmed depth, not by the nearest of
    its 3 x 3 neighbourhood (on a wall seen obliquely, here 4 mm of depth per pixel, that lies 4 mm in
    front of the wall); a sub-pixel ray by the nearest of the four centres around it; no depth: +inf."""
    from nerfpose.reconstruct.stereo import free_bound

    H, W = 6, 8
    depth = 100.0 + 4.0 * np.arange(W)[None].repeat(H, 0) + 0.5 * np.arange(H)[:, None]  # an oblique plane
    depth[0, 0] = np.inf  # no depth confirmed there
    pad = torch.full((1, H + 2, W + 2), float("inf"), dtype=torch.float64)
    pad[0, 1:-1, 1:-1] = torch.as_tensor(depth)
    u = torch.tensor([3, 3, 3, 3, 0])
    v = torch.tensor([2, 2, 2, 2, 0])
    f = torch.zeros(5, dtype=torch.long)
    centred = free_bound(pad, f, u, v, None, 1.0)
    assert torch.allclose(centred[:4], torch.tensor(depth[2, 3]).double()) and torch.isinf(centred[4])
    assert torch.allclose(free_bound(pad, f, u, v, None, 1.5)[:4], torch.tensor(depth[1, 2]).double())
    off = torch.tensor([[0.3, 0.2], [-0.3, 0.2], [0.3, -0.2], [-0.3, -0.2], [0.0, 0.0]], dtype=torch.float64)
    got = free_bound(pad, f, u, v, off, 1.0)
    want = [depth[2, 3], depth[2, 2], depth[1, 3], depth[1, 2]]  # the stencil's nearest (left / up)
    assert torch.allclose(got[:4], torch.tensor(want)) and torch.isinf(got[4])


def test_fit_bounds_each_ray_by_its_own_pixels_depth(tmp_path):
    """With ``free_px=1`` (the default) the fit's free-space distance of a pixel-centred ray is its own pixel's
    fused depth (along the ray, less the margin), with 1.5 the nearest of its 3 x 3 neighbourhood;
    a view without depths has none (-inf)."""
    from scenegen import make_scene

    from nerfpose.reconstruct.scene import load_scene
    from nerfpose.reconstruct.train import ReconstructConfig, Reconstructor

    torch.set_num_threads(1)
    make_scene(tmp_path / "cup", "cup", n_views=12, width=120, height=90, elev=(45.0, 65.0))
    cfg = ReconstructConfig(iters=1, grid=(24,), stage_at=(0.0,), hull_res=32, surface_at=None, carve_views=6,
                            free_margin_mm=1.5, free_px=1.0)
    rec = Reconstructor(load_scene(tmp_path / "cup"), cfg)
    idx = torch.arange(len(rec.pool_frame))
    t = rec._free_t(idx, None, 1)
    rec.cfg.free_px = 1.5  # the nearest of the 3 x 3 neighbourhood, never behind the own depth
    t3 = rec._free_t(idx, None, 1)
    assert (t3 <= t).all() and (t3 < t - 0.5).any()
    fr, uv = rec.pool_frame.numpy(), rec.pool_uv.numpy().astype(int)
    full = np.full((len(rec.scene.im_ids),) + rec.stereo_stats.depth.shape[1:], np.nan)
    full[rec._stereo_views] = rec.stereo_stats.depth
    own = full[fr, uv[:, 1], uv[:, 0]]
    has = np.isfinite(own)
    assert has.sum() > 100
    want = own[has] * rec.pool_ray_len.numpy()[has] - 1.5
    assert np.allclose(t.numpy()[has], want, atol=1e-3)
    assert torch.isinf(t[torch.as_tensor(~has)]).all()
    unused = ~np.isin(fr, rec._stereo_views)
    assert unused.any() and torch.isinf(t[torch.as_tensor(unused)]).all()
