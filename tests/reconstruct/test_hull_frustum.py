"""The initial visual hull when the object fills the frame (close cameras, narrow field of view)."""

from __future__ import annotations

import numpy as np

from nerfpose.geometry import look_at
from nerfpose.reconstruct.field import visual_hull


def _sphere_views(n=12, radius=60.0, dist=200.0, size=64, f=90.0):
    """Masks (n, size, size) of a sphere at the origin seen from a ring of close cameras."""
    K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1.0]])
    Ks, Ts, masks = [], [], []
    vv, uu = np.mgrid[0:size, 0:size]
    for k in range(n):
        a = 2 * np.pi * k / n
        eye = dist * np.array([np.cos(a) * 0.8, np.sin(a) * 0.8, -0.6])
        T = look_at(eye, np.zeros(3), up=np.array([0.0, 0.0, -1.0]))
        d = np.stack([(uu - K[0, 2]) / f, (vv - K[1, 2]) / f, np.ones_like(uu, float)], -1)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        o = T[:3, 3]  # the sphere centre in the camera frame
        along = d @ o
        miss2 = (o @ o) - along ** 2
        masks.append((miss2 <= radius ** 2) & (along > 0))
        Ks.append(K)
        Ts.append(T)
    return np.array(masks), np.array(Ks), np.array(Ts)


def test_hull_is_tight_when_the_object_fills_the_frame():
    masks, K, T = _sphere_views()
    assert masks.mean() > 0.25 and not masks[:, 0].any()  # big in the frame, yet whole in every view
    hull, lo, hi = visual_hull(masks, K, T, np.full(3, -400.0), np.full(3, 400.0), 64, tolerance=1)
    vox = (hi - lo) / (np.array(hull.shape[::-1]) - 1)
    idx = np.argwhere(hull)[:, ::-1]
    a, b = lo + idx.min(0) * vox, lo + idx.max(0) * vox
    # the sphere's box (+-60 mm) up to the cone left by the ring of views; nothing near the cameras
    assert np.all(a > -120) and np.all(b < 120), (a, b)
    assert np.all(a < -45) and np.all(b > 45), (a, b)  # the sphere itself survives
