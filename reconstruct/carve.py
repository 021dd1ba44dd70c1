"""Photo-consistent carving of the visual hull: the space inside every silhouette that no surface fills.

Inside a silhouette the masks say only that a ray meets the object somewhere; a cavity, the space
above an opening seen from above, a dent, stay in the visual hull whatever the views. The colours
decide it: a voxel on the true surface looks the same from the views that see it, a voxel of empty
space inside the hull (a lid over an opening) projects onto different surface points behind it in
each view (the inside walls, the floor), so their colours disagree. This is space carving (Kutulakos
and Seitz, "A theory of shape by space carving", 2000): peel, layer by layer, the voxels of the hull
that the views see and disagree about, updating what each view sees after each layer, until every
visible voxel is consistent.

Four rules keep it safe on objects without cavities and on real captures (why: reconstruct/design.md):

* The masks stay explained: a voxel that is seen and is the last solid along its ray in a view where
  that pixel is in the mask is never carved (carving it would open a hole in that silhouette); a
  cavity's floor (the last solid above the board) and thin walls seen edge-on are therefore kept.
* Consistency is robust and lighting-tolerant: colours are compared as chromaticity (rgb / mean, so a
  moving shadow or a per-frame exposure does not count as disagreement) with a median absolute
  deviation over the views that see the voxel (so specular highlights and shadows in a minority of
  views do not either). A grey texture gives no chromatic contrast and is left as the hull.
* The threshold is calibrated on the capture itself: ``ratio`` times the median spread of the
  protected voxels (surface the masks decide, seen at every angle and light of this capture).
* One voxel layer of the carved space next to the kept solid is given back at the end (a voxel whose
  centre lies just inside the surface disagrees across views about as much as free space).

Frames: world (mm), voxel centres ``lo + index * voxel`` as :func:`nerfpose.reconstruct.field.visual_hull`
returns them (grids (nz, ny, nx)).
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass

import numpy as np
import torch

log = logging.getLogger(__name__)


@dataclass
class CarveStats:
    """What :func:`photo_carve` did: voxels before and after, layers peeled, the threshold used."""

    before: int
    after: int
    layers: int
    threshold: float


def _boundary(solid: np.ndarray) -> np.ndarray:
    """Solid voxels with an empty 6-neighbour (the grid's outside counts as empty)."""
    p = np.pad(solid, 1, constant_values=False)
    inner = (p[:-2, 1:-1, 1:-1] & p[2:, 1:-1, 1:-1] & p[1:-1, :-2, 1:-1] & p[1:-1, 2:, 1:-1]
             & p[1:-1, 1:-1, :-2] & p[1:-1, 1:-1, 2:])
    return solid & ~inner


def _chroma(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) colours in [0, 1] -> chromaticity rgb / mean(rgb) (grey: 1, 1, 1)."""
    return rgb / (rgb.mean(-1, keepdims=True) + 0.02)


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(H, W, 3) float image at pixel positions (u, v) (OpenCV: centres at integers), clamped."""
    H, W = img.shape[:2]
    u = np.clip(u, 0, W - 1.001)
    v = np.clip(v, 0, H - 1.001)
    u0, v0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    a, b = (u - u0)[:, None], (v - v0)[:, None]
    return ((1 - a) * (1 - b) * img[v0, u0] + a * (1 - b) * img[v0, u0 + 1]
            + (1 - a) * b * img[v0 + 1, u0] + a * b * img[v0 + 1, u0 + 1])


def photo_carve(solid: np.ndarray, lo: np.ndarray, hi: np.ndarray, rgb: np.ndarray, masks: np.ndarray,
                K: np.ndarray, cam_from_world: np.ndarray, ratio: float = 2.5, min_views: int = 4,
                max_layers: int = 200) -> tuple[np.ndarray, CarveStats]:
    """Carve the voxels of ``solid`` that the views see and disagree about (see the module docstring).

    Args:
        solid: (nz, ny, nx) bool, the visual hull. lo, hi: (3,) world mm of the first / last voxel centre.
        rgb: (N, H, W, 3) uint8 views. masks: (N, H, W) bool. K: (N, 3, 3). cam_from_world: (N, 4, 4) mm.
        ratio: a voxel is carved when its colour spread exceeds ``ratio`` times the median spread of the
            protected (mask-decided) surface voxels.
        min_views: voxels seen by fewer views are kept (too little evidence).
        max_layers: most peeling rounds.
    Returns:
        (carved solid (nz, ny, nx) bool, :class:`CarveStats`).
    """
    hull = solid
    solid = solid.copy()
    nz, ny, nx = solid.shape
    lo = np.asarray(lo, np.float64)
    vox = (np.asarray(hi, np.float64) - lo) / (np.array([nx, ny, nz]) - 1)
    tol = 2.0 * float(vox.max())
    img = rgb.astype(np.float32) / 255.0
    N, H, W = masks.shape
    before = int(solid.sum())
    Rt = torch.as_tensor(cam_from_world[:, :3, :3], dtype=torch.float64)
    tt = torch.as_tensor(cam_from_world[:, :3, 3], dtype=torch.float64)
    Kt = torch.as_tensor(K, dtype=torch.float64)
    threshold = None
    layers = 0
    while layers < max_layers:
        layers += 1
        zyx = np.argwhere(_boundary(solid))
        if len(zyx) == 0:
            break
        P = lo + zyx[:, ::-1] * vox
        M = len(P)
        cols = np.full((N, M, 3), np.nan, np.float32)
        protect = np.zeros(M, bool)
        Pt = torch.as_tensor(P)
        for i in range(N):
            p = Pt @ Rt[i].T + tt[i]
            z = p[:, 2]
            ok = z > 1e-6
            uvw = p @ Kt[i].T
            u = uvw[:, 0] / z.clamp_min(1e-6)
            v = uvw[:, 1] / z.clamp_min(1e-6)
            ok &= (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
            idx = torch.nonzero(ok)[:, 0]
            u, v, zo = u[idx], v[idx], z[idx]
            # depth buffers on cells a little larger than a voxel's image: every cell that a surface
            # covers then holds the centre of one of its voxels (no holes), and within a cell the
            # surface's depth varies by about a voxel even when seen at 45 deg (within ``tol``)
            cell = max(1.0, 1.25 * float(K[i, 0, 0]) * float(vox.max()) / float(zo.median())) if len(zo) else 1.0
            gw, gh = int(W / cell) + 2, int(H / cell) + 2
            own = (u / cell).floor().long() + (v / cell).floor().long() * gw
            front = torch.full((gh * gw,), float("inf"), dtype=zo.dtype).scatter_reduce_(0, own, zo, "amin")
            back = torch.full((gh * gw,), float("-inf"), dtype=zo.dtype).scatter_reduce_(0, own, zo, "amax")
            seen = zo <= front[own] + tol
            ru, rv = u.round().long(), v.round().long()
            inmask = torch.as_tensor(masks[i])[rv, ru]
            last = seen & (zo >= back[own] - tol) & inmask  # the only solid on its ray: it holds the mask
            idx_np = idx.numpy()
            protect[idx_np[last.numpy()]] = True
            sn = seen.numpy()
            s = idx_np[sn]
            cols[i, s] = _chroma(_bilinear(img[i], u.numpy()[sn], v.numpy()[sn]))
        n_seen = np.isfinite(cols[..., 0]).sum(0)
        with np.errstate(all="ignore"):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                med = np.nanmedian(cols, axis=0)
                spread = np.nanmedian(np.abs(cols - med[None]).sum(-1), axis=0)
        if threshold is None:
            ref = spread[protect & (n_seen >= min_views)]
            if len(ref) == 0:
                break
            threshold = ratio * float(np.median(ref))
        carve = (~protect) & (n_seen >= min_views) & (spread > threshold)
        if not carve.any():
            break
        solid[tuple(zyx[carve].T)] = False
    # Give back one voxel layer of what was carved next to what stays: a voxel whose centre lies just
    # inside the surface can disagree across views as much as free space does (its centre projects off
    # the surface point), and the fit removes a thin excess more easily than it regrows a lost layer.
    q = np.pad(solid, 1, constant_values=False)
    grown = solid | q[:-2, 1:-1, 1:-1] | q[2:, 1:-1, 1:-1] | q[1:-1, :-2, 1:-1] | q[1:-1, 2:, 1:-1] \
        | q[1:-1, 1:-1, :-2] | q[1:-1, 1:-1, 2:]
    solid = grown & hull
    after = int(solid.sum())
    log.debug("photo carving: %d -> %d voxels in %d layers (threshold %.3f)", before, after, layers, threshold or 0)
    return solid, CarveStats(before, after, layers, float(threshold or 0.0))
