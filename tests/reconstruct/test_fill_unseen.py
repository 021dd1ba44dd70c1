"""export.fill_unseen_interior: the inside of a hollow shell that no view sees (open only underneath,
towards the board) is filled; a cup's cavity that the views see into from above stays open."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from nerfpose.geometry import look_at
from nerfpose.reconstruct.export import MaskViews, fill_unseen_interior

VOX = 2.0
N = 40
LO = np.full(3, -(N - 1) / 2 * VOX)


def _grid():
    i = np.arange(N) * VOX + LO[0]
    Z, Y, X = np.meshgrid(i, i, i, indexing="ij")
    return X, Y, Z


def _views_from_above(n=12):
    """Cameras 300 mm away at 45-65 deg elevation all around (board z points down: they sit at -z)."""
    K = np.array([[300.0, 0, 80], [0, 300.0, 60], [0, 0, 1]])
    Ks, Ts = [], []
    for k in range(n):
        az = 2 * np.pi * k / n
        el = np.deg2rad(45 + 20 * (k % 3) / 2)
        eye = 300 * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
        Ts.append(look_at(eye, np.zeros(3), up=(0.0, 0.0, -1.0)))
        Ks.append(K)
    return MaskViews(np.stack(Ks), np.stack(Ts), np.ones((n, 120, 160), bool))  # masks silent: all inside


def test_hidden_inside_of_a_shell_open_underneath_is_filled():
    X, Y, Z = _grid()
    r = np.sqrt(X ** 2 + Y ** 2 + Z ** 2)
    solid = (r < 30) & (r > 25) & ~((Z > 20) & (np.hypot(X, Y) < 8))  # a hole in the underside
    inside = r < 24
    assert not ndimage.binary_fill_holes(solid)[inside].any()  # hole filling alone leaves it hollow
    out = fill_unseen_interior(solid, LO, VOX, _views_from_above())
    assert out[inside].mean() > 0.98, out[inside].mean()
    assert out[solid].all()
    assert not out[(r > 32) & (Z < 0)].any()  # nothing outside the shell where the views see it empty


def test_cavity_seen_from_above_stays_open():
    X, Y, Z = _grid()
    rr = np.hypot(X, Y)
    outer = (rr < 30) & (Z > -30) & (Z < 30)
    solid = outer & ~((rr < 26) & (Z < 24))  # a cup: open at the top (-z), a floor at +z
    cavity = (rr < 20) & (Z > -26) & (Z < 10)  # its upper two thirds: seen over the rim from 45-65 deg
    out = fill_unseen_interior(solid, LO, VOX, _views_from_above())
    assert out[solid].all()
    assert out[cavity].mean() < 0.05, out[cavity].mean()
