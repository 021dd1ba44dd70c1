"""The CAD-free refiner (nerfpose.regress.refine): contour + NOCS agreement pull a perturbed pose back."""

from __future__ import annotations

import numpy as np
import pytest

from nerfpose.geometry import look_at, rotation_angle_deg, rotvec_to_R
from nerfpose.regress.functional import NocsMapping
from nerfpose.regress.refine import ContourRenderer, RefineConfig, refine_pose, signed_distance, upscaled_K
from nerfpose.render import MeshRenderer


def test_signed_distance_and_upscaled_K():
    m = np.zeros((9, 9), bool)
    m[3:6, 3:6] = True
    D = signed_distance(m)
    assert D[4, 4] < 0 and D[3, 3] == pytest.approx(-0.5) and D[2, 4] == pytest.approx(0.5)
    assert D[0, 4] == pytest.approx(2.5) and np.all(D[m] < 0) and np.all(D[~m] > 0)
    K = np.array([[50.0, 0, 15.5], [0, 50.0, 15.5], [0, 0, 1]])
    Ks = upscaled_K(K, 4)
    # the centre pixel of the coarse grid (15.5) is the centre of the fine one (63.5)
    assert Ks[0, 0] == 200 and Ks[0, 2] == pytest.approx(63.5)


@pytest.fixture(scope="module")
def scene():
    from tinydata import make_object_mesh

    mesh = make_object_mesh(0)
    v = np.asarray(mesh.vertices)
    mapping = NocsMapping.from_bbox(v.min(0), v.max(0) - v.min(0))
    return mesh, mapping, MeshRenderer(v, np.asarray(mesh.faces), n_threads=1), ContourRenderer(v, mesh.faces)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_refine_pulls_a_perturbed_pose_back(scene, seed):
    """Network outputs = the model's own soft mask and noisy NOCS at the true pose (32x32 crop); from 4-6 deg
    and 10-30 mm off, the refined pose is closer in rotation and translation, its energy lower."""
    mesh, mapping, r, cr = scene
    rng = np.random.default_rng(seed)
    n = 32
    K = np.array([[60.0, 0, 15.5], [0, 60.0, 15.5], [0, 0, 1]])
    eye = rng.normal(size=3)
    T = look_at(380 * eye / np.linalg.norm(eye), np.zeros(3))
    # a soft mask: the render at 4x, averaged down (what a network's probability looks like at the rim)
    big = r.render(upscaled_K(K, 4), T, 4 * n, 4 * n, roi=None).mask.astype(np.float32)
    mp = big.reshape(n, 4, n, 4).mean((1, 3))
    out = r.render(K, T, n, n, roi=None, outputs=("xyz_obj",))
    nocs = (mapping.to_nocs(out.xyz_obj) + rng.normal(0, 0.01, (n, n, 3))) * out.mask[..., None]
    ax = rng.normal(size=3)
    R0 = rotvec_to_R(ax / np.linalg.norm(ax) * np.radians(rng.uniform(4, 6))) @ T[:3, :3]
    dt = rng.normal(size=3)
    t0 = T[:3, 3] + dt / np.linalg.norm(dt) * rng.uniform(10, 30)
    res = refine_pose(R0, t0, mp, nocs, K, mapping, cr, RefineConfig())
    e_r0, e_r1 = rotation_angle_deg(R0, T[:3, :3]), rotation_angle_deg(res.R, T[:3, :3])
    e_t0, e_t1 = np.linalg.norm(t0 - T[:3, 3]), np.linalg.norm(res.t - T[:3, 3])
    assert res.energy < res.energy0 and res.info["iou"] > res.info["iou0"]
    assert e_r1 < 0.5 * e_r0 and e_t1 < 0.5 * e_t0, (e_r0, e_r1, e_t0, e_t1)
    # at the true pose there is nothing to gain
    res2 = refine_pose(T[:3, :3], T[:3, 3], mp, nocs, K, mapping, cr, RefineConfig())
    assert rotation_angle_deg(res2.R, T[:3, :3]) < 1.5 and np.linalg.norm(res2.t - T[:3, 3]) < 5


def _true_silhouette(r, n: int = 32):
    """(n, K (3, 3), cam_from_obj T (4, 4) mm, the mask probabilities (n, n) of the model at T, rendered
    at 4x and averaged: what a perfect network would predict) for the contour-only tests."""
    K = np.array([[60.0, 0, 15.5], [0, 60.0, 15.5], [0, 0, 1]])
    T = look_at(np.array([200.0, -250.0, 200.0]), np.zeros(3))
    big = r.render(upscaled_K(K, 4), T, 4 * n, 4 * n, roi=None).mask.astype(np.float32)
    return n, K, T, big.reshape(n, 4, n, 4).mean((1, 3))


def test_contour_term_alone_fixes_depth(scene):
    """With NOCS off, the silhouette alone moves a pose 15 % too far back to the right depth."""
    mesh, mapping, r, cr = scene
    n, K, T, mp = _true_silhouette(r)
    nocs = np.zeros((n, n, 3))
    t0 = T[:3, 3] * 1.15
    res = refine_pose(T[:3, :3], t0, mp, nocs, K, mapping, cr, RefineConfig(nocs_weight=0.0))
    assert abs(res.t[2] - T[2, 3]) < 0.3 * abs(t0[2] - T[2, 3])


def test_contour_renderer_matches_a_full_fine_render(scene):
    """The two-level contour: the same fine silhouette as a full render at 4x (up to parts thinner than an
    output pixel: none here), contour points on the model's surface, on the mask's outline."""
    mesh, mapping, r, cr = scene
    n, s = 32, 4
    K = np.array([[60.0, 0, 15.5], [0, 60.0, 15.5], [0, 0, 1]])
    T = look_at(np.array([250.0, 200.0, 180.0]), np.zeros(3))
    uv, X, fine = cr.contour(K, T, n, s)
    full = r.render(upscaled_K(K, s), T, n * s, n * s, roi=None).mask
    assert (fine != full).sum() <= 0.002 * full.sum()
    assert len(uv) > 100 and np.all(fine[uv[:, 1].astype(int), uv[:, 0].astype(int)])
    P = X @ T[:3, :3].T + T[:3, 3]
    proj = P @ upscaled_K(K, s).T
    assert np.abs(proj[:, :2] / proj[:, 2:] - uv).max() < 0.01  # each point is its pixel's hit


@pytest.mark.parametrize("start", [0.97, 1.0, 1.03])
def test_contour_term_has_no_depth_bias(scene, start):
    """The silhouette alone holds the true depth and brings a pose 3 % nearer or farther to within 0.8 %
    (the rendered contour pixels lie half a fine pixel inside the outline, as the predicted mask's inner
    boundary pixels do; comparing them with the outline itself biased the depth)."""
    mesh, mapping, r, cr = scene
    n, K, T, mp = _true_silhouette(r)
    res = refine_pose(T[:3, :3], T[:3, 3] * start, mp, np.zeros((n, n, 3)), K, mapping, cr,
                      RefineConfig(nocs_weight=0.0, iterations=10))
    assert abs(res.t[2] / T[2, 3] - 1) < 0.008, res.t[2] / T[2, 3]
