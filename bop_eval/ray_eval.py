"""The error computation of ``nerfpose eval`` / ``nerfpose leaderboard --ray``: chunks of images as Ray tasks.

The unit of work is :func:`nerfpose.bop_eval.evaluate.image_chunk_errors` over the pairs of a chunk of
whole target images of one result file (:func:`~nerfpose.bop_eval.evaluate.split_pairs_by_image`);
the matching and scoring stay in the calling process. Every error of a pair depends on that pair
only, so the scores are the single-process scores, bit for bit, however the pairs are chunked.

What travels: the dataset side (:class:`~nerfpose.bop_eval.data.EvalData`: targets, GT, cameras,
models_info, and the evaluation models with their sampled points, hull points and symmetries, built
once here) is put in the object store once per dataset; each result file's parsed estimates once per
file; a task gets references to both plus the index arrays of its chunk. VSD's depth images are
read by the task that needs them (each image by one task) from ``--datasets-root``, which on a
cluster must be a path every node mounts.

Imports Ray only when used (``nerfpose[cluster]``); ``import nerfpose.bop_eval`` never does.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence

import numpy as np

#: Images per task at most (more chunks where the cluster has more CPUs than a file has chunks).
CHUNK_IMAGES = 64


def _chunk_task(data, res, needed: dict[str, np.ndarray], pair_row: np.ndarray, pair_gt: np.ndarray):
    """One chunk in a Ray worker: (raw errors by name, timing)."""
    from nerfpose.bop_eval.evaluate import image_chunk_errors

    timing: dict = {}
    return image_chunk_errors(needed, pair_row, pair_gt, res, data, timing), timing


class RayErrors:
    """``errors_fn`` of :func:`nerfpose.bop_eval.evaluate.evaluate`: one result file's chunks as Ray tasks.

    One instance serves a whole run (many files, several may call it at once from threads): it keeps
    one object-store copy per dataset (keyed by the ``EvalData`` object). ``chunk_images`` caps the
    images of a task; a file is cut into at least ``2 x`` the cluster's CPUs chunks (when it has as
    many images) so that one file alone keeps the cluster busy.
    """

    def __init__(self, ray, chunk_images: int = CHUNK_IMAGES) -> None:
        self.ray = ray
        self.chunk_images = max(1, int(chunk_images))
        self.cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._task = ray.remote(_chunk_task)
        self._data: dict[int, tuple[object, object]] = {}
        self._lock = threading.Lock()
        self.tasks = 0  # submitted so far (for the benchmark's figures)
        self.puts = 0  # datasets put in the object store

    def data_ref(self, data, names: Sequence[str]):
        """The object-store reference of ``data``, its models (and, for MSSD, hull points) built first."""
        with self._lock:
            hit = self._data.get(id(data))
            if hit is not None and hit[0] is data:
                return hit[1]
            for o in sorted({int(o) for o in data.obj_ids()} & {int(k) for k in data.models_info}):
                m = data.model(o)  # the target objects' models (estimates of others are never paired)
                if "mssd" in names:
                    _ = m.hull_pts
            ref = self.ray.put(data)
            self._data[id(data)] = (data, ref)  # keeps ``data`` alive, so its id is not reused
            self.puts += 1
            return ref

    def n_chunks(self, n_images: int) -> int:
        return max(1, min(n_images, max(math.ceil(n_images / self.chunk_images), 2 * self.cpus)))

    def __call__(self, needed: dict[str, np.ndarray], pair_row: np.ndarray, pair_gt: np.ndarray, res, data,
                 timing: dict | None = None, progress: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
        from nerfpose.bop_eval.evaluate import (
            _empty_raw,
            check_depth_available,
            image_chunk_errors,
            split_pairs_by_image,
        )

        if len(pair_row) == 0 or not needed:
            return image_chunk_errors(needed, pair_row, pair_gt, res, data, timing, progress)
        if "vsd" in needed:
            check_depth_available(data)
        dref = self.data_ref(data, list(needed))
        rref = self.ray.put(res)
        n_img = len(np.unique(data.gt_image[pair_gt]))
        chunks = split_pairs_by_image(pair_gt, data, self.n_chunks(n_img))
        refs = [self._task.remote(dref, rref, {n: m[sel] for n, m in needed.items()}, pair_row[sel], pair_gt[sel])
                for sel in chunks]
        with self._lock:
            self.tasks += len(refs)
        out = {n: _empty_raw(n, len(pair_row)) for n in needed}
        durations: list[float] = []
        pos = {r: i for i, r in enumerate(refs)}
        pending = list(refs)
        while pending:
            ready, pending = self.ray.wait(pending, num_returns=1)
            for r in ready:
                sel = chunks[pos[r]]
                vals, tim = self.ray.get(r)
                for n in needed:
                    out[n][sel] = vals[n]
                    if timing is not None:
                        timing[f"{n}_s"] = timing.get(f"{n}_s", 0.0) + tim.get(f"{n}_s", 0.0)
                durations.extend(tim.get("vsd_s_per_pair", []))
                if progress:
                    progress(int(sum(np.count_nonzero(m[sel]) for m in needed.values())))
        if timing is not None and "vsd" in needed:
            timing["vsd_s_per_pair"] = durations
        if timing is not None:
            timing["ray_tasks"] = len(refs)
        return out


def map_files(fn: Callable, items: Sequence, threads: int) -> list:
    """``[fn(x) for x in items]`` with up to ``threads`` at once (each waits on its own Ray tasks, so
    the chunks of all files are in flight together); results in input order, an exception re-raised
    as ``fn`` raised it (the others still finish)."""
    if threads <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=min(threads, len(items))) as ex:
        futs = [ex.submit(fn, x) for x in items]
        return [f.result() for f in futs]
