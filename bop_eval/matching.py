"""GT validity (spec section 6) and greedy matching of estimates to GT instances (section 7).

Everything works on flat arrays so that errors computed once per (estimate, GT) pair serve every
threshold: a *pair* links an estimate to a GT instance of the same object in the same image, and a
*group* is one (image, object) with its estimates in matching order.
"""

from __future__ import annotations

import numpy as np


def unique_ints(a: np.ndarray) -> np.ndarray:
    """Sorted distinct values of an integer array (flattened): ``np.unique(a)`` for ints.

    Why not ``np.unique``: its plain form (no ``return_*``) imports ``numpy.ma`` on first use, a
    noticeable share of a short ``nerfpose eval`` run; sorting is all integer ids need.
    """
    a = np.sort(np.ravel(a))
    if a.size < 2:
        return a
    keep = np.empty(a.size, bool)
    keep[0] = True
    np.not_equal(a[1:], a[:-1], out=keep[1:])
    return a[keep]


def bop19_gt_valid(gt_image: np.ndarray, gt_obj: np.ndarray, gt_visib: np.ndarray,
                   quota: dict[tuple[int, int], int]) -> np.ndarray:
    """BOP19 validity (visib_gt_min = -1): per target (image, object), the ``inst_count`` most
    visible GT instances are valid (stable sort by visib_fract, descending); all others are invalid.

    Args:
        gt_image: (G,) image index of each GT instance (GTs of one image in gt_id order).
        gt_obj: (G,) object ids. gt_visib: (G,) visib_fract.
        quota: (image index, obj_id) -> inst_count of the targets file.

    Returns:
        (G,) bool.
    """
    valid = np.zeros(len(gt_obj), bool)
    left = dict(quota)
    # Stable sort by image, then by decreasing visibility (ties keep gt_id order).
    order = np.lexsort((np.arange(len(gt_obj)), -np.asarray(gt_visib, dtype=np.float64), gt_image))
    for g in order:
        key = (int(gt_image[g]), int(gt_obj[g]))
        n = left.get(key, 0)
        if n > 0:
            valid[g] = True
            left[key] = n - 1
    return valid


def greedy_match(pair_est: np.ndarray, pair_gt: np.ndarray, pair_err: np.ndarray, thresholds: np.ndarray,
                 est_rank: np.ndarray, est_group: np.ndarray, gt_allowed: np.ndarray, n_est: int, n_gt: int
                 ) -> np.ndarray:
    """Greedy one-to-one matching, independently for each threshold setting.

    For each group (image, object), estimates in increasing ``est_rank`` (score descending, stable)
    each take, among the allowed and still unmatched GTs of the group, the one with the smallest
    error among those with ``error < threshold`` (strict; ties -> smallest pair index, i.e. gt_id
    order when pairs are listed in gt_id order). NaN never matches.

    Args:
        pair_est, pair_gt: (P,) estimate / GT index of each pair (GT in the estimate's group).
        pair_err: (P, T) error of each pair for each setting (already normalised).
        thresholds: (T,) correctness thresholds.
        est_rank: (E,) global matching order of the estimates (lower first).
        est_group: (E,) group id of each estimate.
        gt_allowed: (G,) bool, GTs that may be matched (BOP19: valid ones; BOP24: all).
        n_est, n_gt: E and G.

    Returns:
        (E, T) int64: the GT index matched to each estimate per setting, -1 if none.
    """
    T = len(thresholds)
    out = np.full((n_est, T), -1, np.int64)
    if len(pair_est) == 0:
        return out
    ok = (pair_err < thresholds[None, :]) & gt_allowed[pair_gt][:, None]
    # Groups where only one GT can be involved are decided without a loop: the first estimate (in
    # order) with an acceptable pair takes the GT.
    grp = est_group[pair_est]
    n_gt_of_group = np.zeros(int(est_group.max()) + 1 if len(est_group) else 0, np.int64)
    # distinct (group, GT) pairs, one integer key each (both are indices, far below 2^31)
    n_gt_key = int(pair_gt.max()) + 1
    key = unique_ints(grp.astype(np.int64) * n_gt_key + pair_gt)
    np.add.at(n_gt_of_group, key // n_gt_key, 1)
    simple = n_gt_of_group[grp] <= 1
    # --- simple groups
    ps = np.flatnonzero(simple)
    if len(ps):
        order = ps[np.lexsort((est_rank[pair_est[ps]], grp[ps]))]
        g_sorted = grp[order]
        ok_s = ok[order].astype(np.int64)
        c = np.cumsum(ok_s, axis=0)
        starts = np.r_[0, np.flatnonzero(np.diff(g_sorted)) + 1]
        # Count of acceptable pairs before each group's start, repeated over the group's rows.
        before = np.vstack([np.zeros((1, T), np.int64), c[:-1]])[starts]
        seg = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(order)]))
        first = (ok_s == 1) & ((c - before[seg]) == 1)
        rows, cols = np.nonzero(first)
        out[pair_est[order[rows]], cols] = pair_gt[order[rows]]
    # --- general groups: loop over their estimates in order, vectorised over settings
    pg = np.flatnonzero(~simple)
    if len(pg):
        order = pg[np.lexsort((pair_gt[pg], est_rank[pair_est[pg]], grp[pg]))]
        err_inf = np.where(ok, pair_err, np.inf)
        g_sorted = grp[order]
        bounds = np.r_[0, np.flatnonzero(np.diff(g_sorted)) + 1, len(order)]
        for a, b in zip(bounds[:-1], bounds[1:]):
            sel = order[a:b]
            gts = unique_ints(pair_gt[sel])
            matched = np.zeros((len(gts), T), bool)
            col = np.searchsorted(gts, pair_gt[sel])
            ests = pair_est[sel]
            e_bounds = np.r_[0, np.flatnonzero(np.diff(ests)) + 1, len(sel)]
            for ea, eb in zip(e_bounds[:-1], e_bounds[1:]):
                cand = np.full((len(gts), T), np.inf)
                cand[col[ea:eb]] = err_inf[sel[ea:eb]]
                cand[matched] = np.inf
                best = np.argmin(cand, axis=0)  # first minimum -> lowest gt index
                has = np.isfinite(cand[best, np.arange(T)])
                matched[best[has], np.flatnonzero(has)] = True
                out[ests[ea], np.flatnonzero(has)] = gts[best[has]]
    return out


def gt_matches(est_match: np.ndarray, n_gt: int) -> np.ndarray:
    """Invert :func:`greedy_match`: (G, T) int64 estimate index matched to each GT, -1 if none."""
    E, T = est_match.shape
    out = np.full((n_gt, T), -1, np.int64)
    e, t = np.nonzero(est_match >= 0)
    out[est_match[e, t], t] = e
    return out
