"""VSD with rendering: renders estimate and GT depth with :class:`nerfpose.render.MeshRenderer`.

Rendering follows the official (OpenGL) VSD renderer: rays through pixel centres ``i + 0.5``
(``pixel_offset=0.5``), while the depth -> distance conversion uses integer pixel indices (spec 5.6).
GT renders (as distance maps over their projected box) are cached per GT instance, the test-depth
distance map per image; an estimate is rendered only inside its own projected box and the VSD is
computed over the union of the estimate's and the GT's boxes (outside it both masks are empty).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable

import numpy as np

from nerfpose.bop_eval.errors.vsd import (
    BOP19_VSD_TAUS,
    depth_to_dist,
    sphere_projections_overlap,
    vsd_from_dist,
)
from nerfpose.bop_eval.models import EvalModel
from nerfpose.geometry import make_T

_Box = tuple[int, int, int, int]


class VsdRenderer:
    """Computes VSD errors of estimates against GT instances of one dataset.

    Args:
        models: obj_id -> :class:`EvalModel` (vertices, faces, diameter).
        width, height: nominal image size (the render canvas), px.
        delta: visibility tolerance, mm (15 for most BOP datasets).
        taus: misalignment tolerances, fractions of the diameter.
        n_threads: open3d ray-casting threads (0 = all cores).
        cache_size: GT renders kept (least recently used dropped).
    """

    def __init__(self, models: dict[int, EvalModel], width: int, height: int, delta: float,
                 taus=BOP19_VSD_TAUS, n_threads: int = 0, cache_size: int = 4096) -> None:
        self.models = models
        self.width, self.height = int(width), int(height)
        self.delta = float(delta)
        self.taus = np.asarray(taus, dtype=np.float64)
        self.n_threads = n_threads
        self._renderers: dict[int, object] = {}
        self._gt_cache: OrderedDict[Hashable, tuple[_Box | None, np.ndarray]] = OrderedDict()
        self._cache_size = cache_size
        self.render_count = 0

    def renderer(self, obj_id: int):
        r = self._renderers.get(obj_id)
        if r is None:
            from nerfpose.render import MeshRenderer

            m = self.models[obj_id]
            r = MeshRenderer(m.pts, m.faces, n_threads=self.n_threads)
            self._renderers[obj_id] = r
        return r

    def render_dist(self, obj_id: int, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[_Box | None, np.ndarray]:
        """Render ``obj_id`` at (R, t) inside its projected box -> (box (x0, y0, x1, y1) or None, dist (h, w))."""
        self.render_count += 1
        out = self.renderer(obj_id).render(K, make_T(R, t), self.width, self.height, roi="auto",
                                           outputs=("depth",), pixel_offset=0.5)
        if out.x1 <= out.x0 or out.y1 <= out.y0 or not out.mask.any():
            return None, np.zeros((0, 0))
        return (out.x0, out.y0, out.x1, out.y1), depth_to_dist(out.depth, K, out.x0, out.y0)

    def gt_dist(self, key: Hashable, obj_id: int, K: np.ndarray, R: np.ndarray, t: np.ndarray):
        """Cached :meth:`render_dist` of a GT instance (``key`` identifies it, e.g. (scene, im, gt_id))."""
        hit = self._gt_cache.get(key)
        if hit is not None:
            self._gt_cache.move_to_end(key)
            return hit
        val = self.render_dist(obj_id, K, R, t)
        self._gt_cache[key] = val
        if len(self._gt_cache) > self._cache_size:
            self._gt_cache.popitem(last=False)
        return val

    def vsd(self, obj_id: int, K: np.ndarray, R_e: np.ndarray, t_e: np.ndarray, R_g: np.ndarray,
            t_g: np.ndarray, depth_test: np.ndarray, gt_key: Hashable | None = None) -> np.ndarray:
        """VSD (T,) of one estimate against one GT instance.

        Args:
            obj_id: object. K: (3, 3). R_e, R_g: (3, 3). t_e, t_g: (3,) mm.
            depth_test: (height, width) test depth, mm; converted to distances (:func:`depth_to_dist`)
                only inside the union of the two rendered boxes (element-wise: the same values as
                converting the whole image).
            gt_key: cache key of the GT render (None: not cached).
        """
        m = self.models[obj_id]
        if not sphere_projections_overlap(t_e, t_g, 0.5 * m.diameter):
            return np.ones(len(self.taus))
        if not (np.all(np.isfinite(R_e)) and np.all(np.isfinite(t_e))):
            # Nothing is rendered for a NaN pose: every GT pixel is unmatched -> 1.0 (spec 12).
            return np.ones(len(self.taus))
        if gt_key is None:
            box_g, dg = self.render_dist(obj_id, K, R_g, t_g)
        else:
            box_g, dg = self.gt_dist(gt_key, obj_id, K, R_g, t_g)
        box_e, de = self.render_dist(obj_id, K, R_e, t_e)
        boxes = [b for b in (box_g, box_e) if b is not None]
        if not boxes:
            return np.ones(len(self.taus))
        x0 = min(b[0] for b in boxes)
        y0 = min(b[1] for b in boxes)
        x1 = max(b[2] for b in boxes)
        y1 = max(b[3] for b in boxes)
        h, w = y1 - y0, x1 - x0

        def paste(box, d):
            if box is not None and box == (x0, y0, x1, y1):
                return d
            full = np.zeros((h, w))
            if box is not None:
                full[box[1] - y0:box[3] - y0, box[0] - x0:box[2] - x0] = d
            return full

        dist_test = depth_to_dist(depth_test[y0:y1, x0:x1], K, x0, y0)
        return vsd_from_dist(dist_test, paste(box_e, de), paste(box_g, dg), self.delta, self.taus, m.diameter)
