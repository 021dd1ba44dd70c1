"""Onboarding merge pieces: global registration with no initial guess, silhouettes, surface seen, merged scene."""

from __future__ import annotations

import numpy as np
import pytest

from nerfpose.geometry import make_T, rotation_angle_deg, rotvec_to_R
from nerfpose.reconstruct.onboard import (
    DOWN_ID_OFFSET,
    merged_scene,
    register_points,
    silhouette_iou,
    surface_seen,
)
from nerfpose.reconstruct.scene import SceneData
from nerfpose.render import MeshRenderer
from nerfpose.synth.objects import get_object


def _turned(T, v):
    return v @ T[:3, :3].T + T[:3, 3]


def test_registration_recovers_a_turn_over_without_a_guess():
    obj = get_object("blob")
    rng = np.random.default_rng(0)
    # the object turned upside down and moved: what the down capture's world sees
    up_from_down = make_T(rotvec_to_R(np.array([np.pi * 0.93, 0.3, 0.1])), np.array([140.0, -60.0, 25.0]))
    down_pts = _turned(np.linalg.inv(up_from_down), obj.vertices) + rng.normal(0, 0.2, obj.vertices.shape)
    diam = float(np.linalg.norm(obj.size_xyz))
    cands = register_points(down_pts, obj.vertices, 0.02 * diam, seeds=3)
    best = cands[0]
    assert best.fitness > 0.9
    assert rotation_angle_deg(best.T[:3, :3], up_from_down[:3, :3]) < 1.0
    assert np.linalg.norm(best.T[:3, 3] - up_from_down[:3, 3]) < 0.01 * diam


def _ring_views(n, centre, dist, K):
    from nerfpose.geometry import look_at

    out = []
    for k in range(n):
        a = 2 * np.pi * k / n
        eye = centre + dist * np.array([np.cos(a) * 0.8, np.sin(a) * 0.8, -0.6])
        out.append(look_at(eye, centre, up=(0.0, 0.0, -1.0)))
    return np.stack(out)


def _box_ring_scene(W: int, H: int, f: float):
    """(the built-in box, a SceneData of its exact masks from 6 ring views at 400 mm, focal ``f`` px, W x H)."""
    obj = get_object("box")
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    T = _ring_views(6, np.zeros(3), 400.0, K)
    rend = MeshRenderer(obj.vertices, obj.faces)
    masks = np.stack([rend.render(K, t, W, H).full("mask", False) for t in T])
    scene = SceneData(scene_dir=None, im_ids=np.arange(6), rgb=np.zeros((6, H, W, 3), np.uint8), mask=masks,
                      K=np.repeat(K[None], 6, 0), cam_from_world=T, box_centre=np.zeros((6, 2)), scale=1.0,
                      orig_size=(W, H))
    return obj, scene


def test_silhouettes_and_surface_seen():
    W, H = 96, 72
    obj, scene = _box_ring_scene(W, H, 90.0)
    K, T = scene.K[0], scene.cam_from_world
    idx = np.arange(6)
    assert silhouette_iou(obj.vertices, obj.faces, scene, idx, np.eye(4)) == pytest.approx(1.0)
    off = make_T(np.eye(3), np.array([15.0, 0, 0]))
    assert silhouette_iou(obj.vertices, obj.faces, scene, idx, off) < 0.85
    # views from above only see the top and the sides, never the bottom face (z = +45 in the model: board z
    # into the table, so the cameras at -z look at the -z face)
    views = [(K, t, W, H) for t in T]
    seen = surface_seen(obj.vertices, obj.faces, views, 4000, tol_mm=1.0)
    sx, sy, sz = obj.size_xyz
    bottom = sx * sy / (2 * (sx * sy + sx * sz + sy * sz))
    assert 0.5 < seen.mean() < 1 - bottom + 0.02
    flipped = [(K, t @ make_T(np.diag([1.0, -1.0, -1.0]), np.zeros(3)), W, H) for t in T]
    both = seen | surface_seen(obj.vertices, obj.faces, flipped, 4000, tol_mm=1.0)
    assert both.mean() > seen.mean() + 0.1


def test_merged_scene_maps_the_down_cameras_into_the_up_world():
    rng = np.random.default_rng(1)

    def scene(n):
        return SceneData(scene_dir=None, im_ids=np.arange(n), rgb=np.zeros((n, 4, 5, 3), np.uint8),
                         mask=np.zeros((n, 4, 5), bool), K=np.repeat(np.eye(3)[None], n, 0),
                         cam_from_world=np.stack([make_T(rotvec_to_R(rng.normal(size=3)), rng.normal(size=3))
                                                  for _ in range(n)]),
                         box_centre=np.zeros((n, 2)), scale=1.0, orig_size=(5, 4))

    up, down = scene(2), scene(3)
    T = make_T(rotvec_to_R(np.array([3.0, 0.0, 0.0])), np.array([1.0, 2.0, 3.0]))
    m = merged_scene(up, down, T)
    assert m.im_ids.tolist() == [0, 1, DOWN_ID_OFFSET, DOWN_ID_OFFSET + 1, DOWN_ID_OFFSET + 2]
    p_down = np.array([0.3, -0.2, 0.5])  # a point of the object in the down world
    p_up = _turned(T, p_down[None])[0]
    for k in range(3):  # each down camera sees it where it did
        np.testing.assert_allclose(_turned(m.cam_from_world[2 + k], p_up[None]),
                                   _turned(down.cam_from_world[k], p_down[None]), atol=1e-9)


def test_symmetric_ties_take_the_turn_over_and_are_reported():
    from nerfpose.reconstruct.onboard import Candidate, OnboardConfig, choose_candidate, turn_over_deg

    flip = make_T(np.diag([1.0, -1.0, -1.0]), np.zeros(3))  # upside down
    yaw = make_T(rotvec_to_R(np.array([0.0, 0.0, np.pi])), np.zeros(3))
    c_keep = Candidate(yaw, "a", iou_up=0.98, iou_down=0.97)  # the best IoU, the object not turned over
    c_turn = Candidate(flip, "b", iou_up=0.97, iou_down=0.965)  # within the best's own disagreement
    c_far = Candidate(flip @ yaw, "c", iou_up=0.80, iou_down=0.78)  # clearly worse
    best, amb, gap = choose_candidate([c_keep, c_turn, c_far], OnboardConfig())
    assert best is c_keep and amb == [c_turn] and gap == pytest.approx(0.025)
    best, amb, gap = choose_candidate([c_keep, c_turn, c_far], OnboardConfig(tie_break="turn_over"))
    assert best is c_turn and turn_over_deg(best.T) == pytest.approx(180.0)
    assert amb == [c_keep]
    # no tie: the best silhouettes win whatever the turn-over
    best, amb, _ = choose_candidate([c_keep, c_far], OnboardConfig(tie_break="turn_over"))
    assert best is c_keep and amb == []


def test_silhouette_polish_of_a_registrations_translation():
    """refine_translation: a fit 3.5 mm off (mostly along the up axis, as a turned-over fit of biased
    models is) comes back to within 0.6 mm by the silhouettes alone, the rotation kept; a fit already
    right stays where it is; the evaluations stay within the budget."""
    from nerfpose.reconstruct.onboard import refine_translation

    obj, scene = _box_ring_scene(320, 240, 300.0)
    idx = np.arange(6)

    def score(Tc):
        return silhouette_iou(obj.vertices, obj.faces, scene, idx, Tc)

    R = rotvec_to_R(np.array([0.0, 0.0, 0.01]))
    off = make_T(R, np.array([1.0, -1.0, 3.2]))
    Tr, s0, s1, n = refine_translation(off, score, 2.5, 0.25, 60)
    assert np.allclose(Tr[:3, :3], R) and s1 > s0 and n <= 60
    assert np.linalg.norm(Tr[:3, 3]) < 0.6 and np.linalg.norm(off[:3, 3]) > 3
    T0, a, b, n0 = refine_translation(np.eye(4), score, 2.5, 0.25, 60)
    assert np.allclose(T0, np.eye(4)) and a == b == pytest.approx(1.0)
    assert n0 == 1 + 6 * 4  # one full compass of six per step size 2.5 .. 0.3125, none better
    _, _, _, n1 = refine_translation(off, score, 2.5, 0.25, 5)
    assert n1 == 5
