"""Shared helpers of the error functions: argument checks and chunking over pose pairs."""

from __future__ import annotations

import numpy as np

from nerfpose.errors import check_shape


def as_poses(R: np.ndarray, t: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(R (..., 3, 3), t (..., 3) or (..., 3, 1)) -> float64 arrays with shapes (P, 3, 3), (P, 3), and
    the leading shape."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    check_shape(f"R_{name}", R, (..., 3, 3))
    lead = R.shape[:-2]
    if t.shape == lead + (3, 1):
        t = t[..., 0]
    check_shape(f"t_{name}", t, lead + (3,))
    return R.reshape(-1, 3, 3), t.reshape(-1, 3), lead


def chunks(n_pairs: int, per_pair: int, budget: int = 2_000_000):
    """Slices over ``n_pairs`` so that one chunk holds about ``budget`` elements of ``per_pair`` each."""
    step = max(1, budget // max(1, per_pair))
    for a in range(0, n_pairs, step):
        yield slice(a, min(n_pairs, a + step))


#: Up to this many symmetries MSSD / MSPD evaluate every (symmetry, point) (:func:`filtered_max`);
#: beyond it the min over symmetries is pruned (:func:`min_sym_max_pts`).
DENSE_MAX_SYM = 8

#: Unit roundoff of float64 (2**-53): the error bounds of :func:`filtered_max`'s callers are multiples of it.
U64 = 2.0 ** -53


def filtered_max(n_rows: int, n_pts: int, approx_block, exact_at, eps: np.ndarray, safe: np.ndarray,
                 budget: int = 262_144, constant: np.ndarray | None = None) -> np.ndarray:
    """``out[r] = max_p exact(r, p)`` over every point ``p``, exactly, computing ``exact`` at few points.

    ``approx_block(rows)`` -> (C, N) values that differ from the exact ones by at most ``eps[r]`` at
    every point of a ``safe`` row (a fast form: one matrix product); ``exact_at(rows, pts)`` -> the
    exact values at (row, point) pairs ((M,) each), computed element-wise so that a value does not
    depend on which other elements are computed with it.

    Exactness: let ``p*`` be the exact argmax and ``q`` the approximate one; then ``approx(p*) >=
    exact(p*) - eps >= exact(q) - eps >= approx(q) - 2 eps``. So every point with ``approx >=
    max approx - 2 eps`` (nearly always one point) is evaluated exactly, and their max is the exact
    max over all points, to the bit. Rows that are not ``safe``, or whose approximation is not finite,
    are evaluated exactly at every point (NaN where numpy's max gives NaN). ``constant`` safe rows are
    known to have the same exact value at every point (e.g. an estimate equal to its GT to the bit):
    they are evaluated at the first point only.

    Args:
        n_rows, n_pts: R rows, N points. eps: (R,) float64 >= 0. safe: (R,) bool.
        budget: approximate values per block. constant: (R,) bool or None.

    Returns:
        (R,) float64.
    """
    out = np.empty(n_rows)
    every = np.arange(n_pts)

    def dense(rows):
        step = max(1, budget // max(1, n_pts))
        for a in range(0, len(rows), step):
            rs = rows[a:a + step]
            v = exact_at(np.repeat(rs, n_pts), np.tile(every, len(rs)))
            out[rs] = v.reshape(len(rs), n_pts).max(axis=1)

    dense(np.flatnonzero(~safe))
    if constant is not None and n_pts:
        const = np.flatnonzero(safe & constant)
        out[const] = exact_at(const, np.zeros(len(const), np.int64))
        safe = safe & ~constant
    rows = np.flatnonzero(safe)
    step = max(1, budget // max(1, n_pts))
    for a in range(0, len(rows), step):
        rs = rows[a:a + step]
        G = approx_block(rs)
        am = G.argmax(axis=1)
        lim = G[np.arange(len(rs)), am] - 2.0 * eps[rs]
        ok = np.isfinite(lim)
        if not ok.all():
            dense(rs[~ok])
            rs, G, lim, am = rs[ok], G[ok], lim[ok], am[ok]
        if len(rs) == 0:
            continue
        near = G >= lim[:, None]
        one = np.count_nonzero(near, axis=1) == 1  # the approximate argmax alone: evaluate it
        out[rs[one]] = exact_at(rs[one], am[one])
        if not one.all():
            ci, pi = np.nonzero(near[~one])
            r = rs[~one][ci]
            v = exact_at(r, pi)
            starts = np.r_[0, np.flatnonzero(np.diff(ci)) + 1]
            out[r[starts]] = np.maximum.reduceat(v, starts)
    return out


def probe_points(pts: np.ndarray, n_dirs: int = 48) -> np.ndarray:
    """Indices of extreme points of ``pts`` (N, 3), coarse first: the 8 farthest from the centre, then
    the farthest both ways along ``n_dirs`` fixed directions (each index once, in that order).

    A max over the points of a pose error is attained among such points (MSSD: always on the hull;
    MSPD: nearly always), so the max over a prefix is a tight lower bound of the max over all points
    (:func:`min_sym_max_pts` uses the first 16, then all of them)."""
    pts = np.asarray(pts, dtype=np.float64)
    # Fibonacci sphere directions (deterministic).
    k = np.arange(n_dirs) + 0.5
    z = 1.0 - 2.0 * k / n_dirs
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = k * (np.pi * (3.0 - np.sqrt(5.0)))
    dirs = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    c = pts - 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    proj = c @ dirs.T
    far = np.argsort(-np.einsum("ni,ni->n", c, c), kind="stable")[:8]
    cand = np.concatenate([far, np.stack([proj.argmax(axis=0), proj.argmin(axis=0)], axis=1).reshape(-1)])
    _, first = np.unique(cand, return_index=True)
    return cand[np.sort(first)]


def min_sym_max_pts(n_pairs: int, n_sym: int, n_pts: int, sq_block, probe: np.ndarray, safe: np.ndarray,
                    budget: int = 500_000, step: int = 4, coarse: int = 16) -> np.ndarray:
    """``out[k] = min_s max_p sq(k, s, p)`` for pairs ``k``, symmetries ``s`` and points ``p``, exactly.

    ``sq_block(k, s, p)`` -> (C, Q) float64 values for C (pair, symmetry) rows ``k``, ``s`` (C,) and
    the points ``p`` (Q,) index array (or a slice for all). It must compute each element by
    element-wise operations only, so that an element's value does not depend on the block it is
    computed in (no matmul / einsum / reductions over the block).

    Exactness: for a pair known to have no NaN element (``safe``), the max over some of the points
    (the first ``coarse`` of ``probe``, later all of ``probe``) of symmetry s is one of the values
    its full max is taken over, so it is a lower bound ``LB_s <= max_p sq(k, s, p)`` in floating
    point too. Symmetries are evaluated in full in increasing ``LB_s`` order, and a symmetry is
    dropped once ``LB_s >=`` the least full max so far, which it then cannot undercut. So the result
    equals the dense ``sq.max(points).min(symmetries)`` of the same elements to the bit. Pairs that
    are not ``safe`` get that dense evaluation (NaN anywhere gives NaN, as numpy's max/min do).

    Args:
        n_pairs, n_sym, n_pts: P, S, N. probe: (Q,) point indices, coarse first. safe: (P,) bool.
        budget: elements per block. step: symmetries per pair evaluated in full in the first round
            (doubled each round).

    Returns:
        (P,) float64.
    """
    out = np.empty(n_pairs)
    every = slice(None)
    rows_per_block = max(1, budget // max(1, n_pts))
    probe = np.asarray(probe, dtype=np.int64)
    if n_sym <= 2 * step or len(probe) >= n_pts:
        dense = np.arange(n_pairs)
    else:
        dense = np.flatnonzero(~safe)
    # Dense: every (pair, symmetry) row over all points, pair-major.
    if len(dense):
        maxes = np.empty(len(dense) * n_sym)
        for a in range(0, len(maxes), rows_per_block):
            r = np.arange(a, min(len(maxes), a + rows_per_block))
            maxes[r] = sq_block(dense[r // n_sym], r % n_sym, every).max(axis=1)
        out[dense] = maxes.reshape(len(dense), n_sym).min(axis=1)
    if len(dense) == n_pairs:
        return out
    todo = np.flatnonzero(safe)
    T = len(todo)
    lb = np.full((T, n_sym), -np.inf)
    alive = np.ones((T, n_sym), bool)
    best = np.full(T, np.inf)

    def bound(points):
        """Raise lb of the alive (pair, symmetry) entries to the max over ``points``."""
        ti, si = np.nonzero(alive)
        rows = max(1, budget // max(1, len(points)))
        for a in range(0, len(ti), rows):
            sl = slice(a, a + rows)
            v = sq_block(todo[ti[sl]], si[sl], points).max(axis=1)
            lb[ti[sl], si[sl]] = np.maximum(lb[ti[sl], si[sl]], v)

    def evaluate_lowest(n):
        """Evaluate in full the ``n`` alive symmetries of least lb of every pair; update best."""
        key = np.where(alive, lb, np.inf)
        n = min(n, n_sym)
        cand = np.argpartition(key, n - 1, axis=1)[:, :n] if n < n_sym else np.broadcast_to(np.arange(n_sym), (T, n_sym))
        ok = np.take_along_axis(alive, cand, axis=1)
        ti, ci = np.nonzero(ok)
        si = cand[ti, ci]
        full = np.empty(len(ti))
        for a in range(0, len(ti), rows_per_block):
            sl = slice(a, a + rows_per_block)
            full[sl] = sq_block(todo[ti[sl]], si[sl], every).max(axis=1)
        np.minimum.at(best, ti, full)
        alive[ti, si] = False

    levels = [probe[:coarse], probe] if len(probe) > coarse else [probe]
    bound(levels[0])
    evaluate_lowest(step)
    alive &= lb < best[:, None]
    for pts_level in levels[1:]:
        bound(pts_level)
        alive &= lb < best[:, None]
    n = step
    while alive.any():
        n *= 2
        evaluate_lowest(n)
        alive &= lb < best[:, None]
    out[todo] = best
    return out
