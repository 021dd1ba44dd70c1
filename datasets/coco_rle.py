"""COCO run-length encoding of masks and COCO boxes, as bop_toolkit and cocoapi write them.

Used by the BOP22 evaluator (:mod:`nerfpose.bop_eval.coco`) and by ``nerfpose predict --coco`` (the
writer of :mod:`nerfpose.regress.coco_out`). Masks are (H, W) bool; boxes ``[x, y, w, h]`` px with COCO's
``w = x_max - x_min + 1`` (not BOP's ``scene_gt_info`` convention, :func:`nerfpose.datasets.bop_io.mask_bbox`).
"""

from __future__ import annotations

import numpy as np


def binary_mask_to_rle(mask: np.ndarray) -> dict:
    """Uncompressed COCO RLE of a (H, W) bool mask, as pycoco_utils.binary_mask_to_rle writes it.

    ``counts`` alternate runs of 0 and 1 over the column-major pixels, starting with a (possibly empty)
    run of 0; ``size`` is ``[H, W]``.
    """
    m = np.asarray(mask, bool)
    flat = m.ravel(order="F")
    counts: list[int] = []
    if flat.size and flat[0]:
        counts.append(0)
    if flat.size:
        change = np.flatnonzero(flat[:-1] != flat[1:]) + 1
        edges = np.concatenate(([0], change, [flat.size]))
        counts.extend(np.diff(edges).tolist())
    return {"counts": counts, "size": [int(m.shape[0]), int(m.shape[1])]}


def rle_to_string(counts: list[int]) -> str:
    """COCO's compressed RLE string of run lengths (maskApi.c ``rleToString``: 5-bit groups, runs after
    the second stored as the difference to the run two before)."""
    out = []
    for i, x in enumerate(counts):
        x = int(x)
        if i > 2:
            x -= int(counts[i - 2])
        more = True
        while more:
            c = x & 0x1F
            x >>= 5
            more = (x != -1) if (c & 0x10) else (x != 0)
            if more:
                c |= 0x20
            out.append(chr(c + 48))
    return "".join(out)


def rle_from_string(s: str) -> list[int]:
    """Run lengths of a compressed COCO RLE string (maskApi.c ``rleFrString``); ValueError if malformed."""
    counts: list[int] = []
    p = 0
    n = len(s)
    while p < n:
        x = 0
        k = 0
        more = True
        while more:
            if p >= n:
                raise ValueError("truncated RLE string")
            c = ord(s[p]) - 48
            if c < 0 or c > 63:
                raise ValueError(f"character {s[p]!r} is not in an RLE string")
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
        if len(counts) > 2:
            x += counts[-2]
        counts.append(x)
    return counts


def rle_counts(seg: dict) -> list[int]:
    """Run lengths of an RLE dict (``counts`` a list or a compressed string)."""
    c = seg["counts"]
    if isinstance(c, (bytes, bytearray)):
        c = c.decode("ascii")
    return rle_from_string(c) if isinstance(c, str) else [int(v) for v in c]


def rle_decode(seg: dict) -> np.ndarray:
    """(H, W) bool mask of an RLE dict (compressed or not)."""
    h, w = (int(v) for v in seg["size"])
    counts = np.asarray(rle_counts(seg), np.int64)
    vals = np.zeros(len(counts), bool)
    vals[1::2] = True
    flat = np.repeat(vals, counts)
    return flat.reshape((w, h)).T.copy()


def bbox_from_binary_mask(mask: np.ndarray) -> list[int]:
    """COCO box ``[x, y, w, h]`` px of a non-empty mask: ``w = x_max - x_min + 1`` (pycoco_utils)."""
    m = np.asarray(mask, bool)
    rows = np.flatnonzero(m.any(axis=1))
    cols = np.flatnonzero(m.any(axis=0))
    return [int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1)]
