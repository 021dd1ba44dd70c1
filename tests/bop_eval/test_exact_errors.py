"""MSSD and MSPD with pruned symmetries equal their dense evaluation to the bit (no tolerance), and the
toolkit's per-symmetry loops to 1e-12."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nerfpose.bop_eval.errors._common import filtered_max, min_sym_max_pts, probe_points
from nerfpose.bop_eval.errors.mspd import mspd
from nerfpose.bop_eval.errors.mssd import mssd
from nerfpose.bop_eval.symmetry import symmetry_transforms
from nerfpose.geometry import axis_angle_to_R, make_T, rotvec_to_R

K = np.array([[600.0, 0, 320.5], [0, 610, 239.5], [0, 0, 1]])


def _cylinder(n=40, rings=5):
    ang = np.arange(n) * (2 * math.pi / n)
    return np.concatenate([np.c_[30 * np.cos(ang), 30 * np.sin(ang), np.full(n, z)] for z in np.linspace(-35, 35, rings)])


def _case(seed, n_pairs=60):
    """A 630-symmetry cylinder (continuous z, a flip), estimates from exact symmetric copies (ties
    of the min) to far off, GT translations far and near."""
    rng = np.random.default_rng(seed)
    pts = _cylinder() + rng.normal(size=(200, 3)) * 1e-3
    sR, sT = symmetry_transforms(make_T(axis_angle_to_R(np.array([1.0, 0, 0]), math.pi), np.zeros(3))[None],
                                 [(np.array([0.0, 0.0, 1.0]), np.array([0.5, -0.3, 0.0]))])
    Rg = rotvec_to_R(rng.normal(size=(n_pairs, 3)) * 2)
    tg = np.c_[rng.uniform(-100, 100, n_pairs), rng.uniform(-80, 80, n_pairs), rng.uniform(300, 1200, n_pairs)]
    s = rng.integers(0, len(sR), n_pairs)
    scale = rng.choice([0.0, 1e-12, 1e-3, 0.05, 0.5, 2.0], n_pairs)
    Re = Rg @ sR[s] @ rotvec_to_R(rng.normal(size=(n_pairs, 3)) * scale[:, None])
    te = np.einsum("pij,pj->pi", Rg, sT[s]) + tg + rng.normal(size=(n_pairs, 3)) * (scale[:, None] * 20)
    return pts, sR, sT, Re, te, Rg, tg


def _dense_mssd(Re, te, Rg, tg, pts, sR, sT):
    """The same element-wise float64 formula over every (pair, symmetry, point): no pruning."""
    A = Re[:, None] - np.einsum("pij,sjk->psik", Rg, sR)
    b = te[:, None] - (np.einsum("pij,sj->psi", Rg, sT) + tg[:, None])
    X, Y, Z = pts[:, 0], pts[:, 1], pts[:, 2]
    acc = None
    for i in range(3):
        d = A[..., i, 0, None] * X + A[..., i, 1, None] * Y + A[..., i, 2, None] * Z + b[..., i, None]
        d = d * d
        acc = d if acc is None else acc + d
    return np.sqrt(acc.max(axis=-1).min(axis=-1))


def _dense_mspd(Re, te, Rg, tg, K, pts, sR, sT):
    X, Y, Z = pts[:, 0], pts[:, 1], pts[:, 2]

    def proj(M, c):
        w = [M[..., i, 0, None] * X + M[..., i, 1, None] * Y + M[..., i, 2, None] * Z + c[..., i, None] for i in range(3)]
        return w[0] / w[2], w[1] / w[2]

    ue, ve = proj(K @ Re, (K @ te[:, :, None])[..., 0])
    Rgs = np.einsum("pij,sjk->psik", Rg, sR)
    tgs = np.einsum("pij,sj->psi", Rg, sT) + tg[:, None]
    ug, vg = proj(K[None, None] @ Rgs, (K[None, None] @ tgs[..., None])[..., 0])
    du, dv = ue[:, None] - ug, ve[:, None] - vg
    return np.sqrt((du * du + dv * dv).max(axis=-1).min(axis=-1))


def _toolkit_mssd(Re, te, Rg, tg, pts, sR, sT):
    """bop_toolkit_lib.pose_error.mssd, one pair (per-symmetry loop, transformed points' distances)."""
    pe = (Re @ pts.T + te[:, None]).T
    return min(np.linalg.norm(pe - (Rg @ Rs @ pts.T + (Rg @ ts + tg)[:, None]).T, axis=1).max() for Rs, ts in zip(sR, sT))


def _toolkit_mspd(Re, te, Rg, tg, K, pts, sR, sT):
    def proj(R, t):
        x = K @ np.hstack((R, t[:, None])) @ np.hstack((pts, np.ones((len(pts), 1)))).T
        return (x[:2] / x[2]).T

    pe = proj(Re, te)
    return min(np.linalg.norm(pe - proj(Rg @ Rs, Rg @ ts + tg), axis=1).max() for Rs, ts in zip(sR, sT))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pruned_equals_dense_to_the_bit(seed):
    pts, sR, sT, Re, te, Rg, tg = _case(seed)
    got_s = mssd(Re, te, Rg, tg, pts, sR, sT)
    got_p = mspd(Re, te, Rg, tg, K, pts, sR, sT)
    assert np.array_equal(got_s, _dense_mssd(Re, te, Rg, tg, pts, sR, sT))
    assert np.array_equal(got_p, _dense_mspd(Re, te, Rg, tg, K, pts, sR, sT))
    # Exact symmetric copies are among the pairs: their min is attained (near 0) at one symmetry.
    assert np.sum(got_s < 1e-9) >= 3
    for k in range(0, len(Re), 12):  # and the toolkit's loops agree closely (other rounding)
        assert got_s[k] == pytest.approx(_toolkit_mssd(Re[k], te[k], Rg[k], tg[k], pts, sR, sT), rel=1e-12, abs=1e-10)
        assert got_p[k] == pytest.approx(_toolkit_mspd(Re[k], te[k], Rg[k], tg[k], K, pts, sR, sT), rel=1e-12, abs=1e-10)


@pytest.mark.parametrize("make", ["many", "few"])
def test_unsafe_pairs_are_dense(make):
    """NaN / inf poses, and GT poses whose model crosses the camera plane (a division by ~0 possible),
    take the dense path: NaN where numpy's max/min give NaN, the rest to the bit. ``many``: the pruned
    path over > 8 symmetries (a model of radius ~46 mm); ``few``: the filtered max (a box, half-diagonal
    ~50 mm)."""
    if make == "many":
        pts, sR, sT, Re, te, Rg, tg = _case(3, n_pairs=12)
    else:
        pts, sR, sT, Re, te, Rg, tg = _few_sym_case(2, n_pairs=10)
    Re[0, 0, 0] = np.nan
    te[1, 2] = np.inf
    tg[2] = [0.0, 0.0, 20.0]  # the model reaches z <= 0
    tg[3] = [0.0, 0.0, -500.0]  # behind the camera
    te[4] = [1e200, 0.0, 500.0]
    with np.errstate(all="ignore"):
        got_p = mspd(Re, te, Rg, tg, K, pts, sR, sT)
        want_p = _dense_mspd(Re, te, Rg, tg, K, pts, sR, sT)
        got_s = mssd(Re, te, Rg, tg, pts, sR, sT)
        want_s = _dense_mssd(Re, te, Rg, tg, pts, sR, sT)
    assert np.array_equal(got_p, want_p, equal_nan=True) and np.isnan(got_p[0])
    assert np.array_equal(got_s, want_s, equal_nan=True) and np.isnan(got_s[0])


def test_min_sym_max_pts_bound_is_exact_on_adversarial_values():
    """Many symmetries with equal maxima, maxima away from the probe points, +inf elements: the
    pruned min equals the dense one, and pruning evaluates fewer symmetries in full."""
    rng = np.random.default_rng(4)
    P, S, N = 30, 64, 500
    vals = rng.uniform(0, 1, size=(P, S, N)).round(2)  # many ties
    vals[:5, :, 123] = 5.0  # max off the probe points
    vals[5:8, 3:, :] = np.inf
    full_rows = []

    def sq_block(k, s, p):
        if isinstance(p, slice):
            full_rows.append(len(k))
            return vals[k, s]
        return vals[k[:, None], s[:, None], p[None, :]]

    want = vals.max(axis=2).min(axis=1)
    got = min_sym_max_pts(P, S, N, sq_block, probe_points(rng.normal(size=(N, 3))), np.ones(P, bool))
    assert np.array_equal(got, want)
    assert sum(full_rows) < P * S


def test_probe_points_coarse_first():
    pts = np.random.default_rng(5).normal(size=(1000, 3))
    pr = probe_points(pts)
    assert len(np.unique(pr)) == len(pr) and len(pr) > 16
    d = np.linalg.norm(pts - 0.5 * (pts.min(0) + pts.max(0)), axis=1)
    assert set(np.argsort(-d)[:8]) == set(pr[:8])


def _few_sym_case(seed, n_pairs=80):
    """A box with 4 symmetries (the dense-filtered path, <= DENSE_MAX_SYM) and pairs from exact GT copies
    (every point ties) and 1e-15 perturbations to far off."""
    rng = np.random.default_rng(seed)
    g = np.linspace(-1, 1, 9)
    box = np.array([[x, y, z] for x in g for y in g for z in g]) * [40.0, 25.0, 15.0]
    pts = box + rng.normal(size=box.shape) * 1e-3
    sR, sT = symmetry_transforms(np.stack([make_T(axis_angle_to_R(np.array(a), math.pi), np.zeros(3))
                                           for a in ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0])]), [])
    Rg = rotvec_to_R(rng.normal(size=(n_pairs, 3)) * 2)
    tg = np.c_[rng.uniform(-100, 100, n_pairs), rng.uniform(-80, 80, n_pairs), rng.uniform(300, 1200, n_pairs)]
    scale = rng.choice([0.0, 1e-15, 1e-9, 1e-3, 0.05, 0.5, 2.0], n_pairs)
    Re = Rg @ rotvec_to_R(rng.normal(size=(n_pairs, 3)) * scale[:, None])
    te = tg + rng.normal(size=(n_pairs, 3)) * (scale[:, None] * 20)
    return pts, sR, sT, Re, te, Rg, tg


@pytest.mark.parametrize("seed", [0, 1])
def test_few_symmetries_filtered_equals_dense_to_the_bit(seed):
    """Up to DENSE_MAX_SYM symmetries (one matrix-product approximation, exact values where the max can
    be): equal to the element-wise formula over every point, GT copies (all points tie) included."""
    pts, sR, sT, Re, te, Rg, tg = _few_sym_case(seed)
    assert 1 < len(sR) <= 8
    for S in (1, len(sR)):
        got_s = mssd(Re, te, Rg, tg, pts, sR[:S], sT[:S])
        got_p = mspd(Re, te, Rg, tg, K, pts, sR[:S], sT[:S])
        assert np.array_equal(got_s, _dense_mssd(Re, te, Rg, tg, pts, sR[:S], sT[:S]))
        assert np.array_equal(got_p, _dense_mspd(Re, te, Rg, tg, K, pts, sR[:S], sT[:S]))
    assert np.sum(got_s == 0.0) >= 3  # exact GT copies


def test_filtered_max_is_exact_within_the_bound():
    """Approximations off by up to eps (the exact max not at the approximate argmax), ties, rows that are
    not safe or not finite: the exact max of every row."""
    rng = np.random.default_rng(6)
    R, N = 50, 300
    exact = rng.uniform(0, 1, size=(R, N)).round(3)  # ties
    eps = np.full(R, 1e-3)
    approx = exact + rng.uniform(-1, 1, size=(R, N)) * eps[:, None]
    approx[:10, 7] = exact[:10].max(axis=1) + eps[:10]  # a wrong approximate argmax
    approx[10] = np.nan
    safe = np.ones(R, bool)
    safe[11] = False
    exact[11, 5] = np.nan
    seen = []

    def exact_at(r, p):
        seen.append(len(r))
        return exact[r, p]

    got = filtered_max(R, N, lambda rows: approx[rows], exact_at, eps, safe, budget=N * 7)
    assert np.array_equal(got, exact.max(axis=1), equal_nan=True) and np.isnan(got[11])
    assert sum(seen) < R * N / 4
