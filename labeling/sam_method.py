"""The ``sam`` labeling method: Segment Anything prompted with a box per frame.

Only with a local SAM checkpoint (``--sam-checkpoint PATH``) and the ``segment_anything`` package
installed; nerfpose never downloads weights. Without either, :func:`sam_masks` raises an InputError
that says what is missing.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from nerfpose.errors import InputError


def sam_masks(images, im_ids: list[int], boxes: dict[int, list[float] | None], checkpoint: str | Path | None,
              model_type: str = "vit_b") -> dict[int, np.ndarray]:
    """{im_id: (H, W) bool}: SAM's best mask for the box (x, y, w, h) of each frame (BOP's: columns
    x .. x + w inside); an empty mask where the box is ``None`` (not visible)."""
    if checkpoint is None:
        raise InputError("the sam method needs a local SAM checkpoint: pass --sam-checkpoint PATH "
                         "(nerfpose does not download weights)", field="--sam-checkpoint")
    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise InputError("SAM checkpoint not found", file=checkpoint, field="--sam-checkpoint")
    if importlib.util.find_spec("segment_anything") is None:
        raise InputError("the sam method needs the 'segment_anything' package "
                         "(pip install segment-anything), which is not installed", field="--method")
    from segment_anything import SamPredictor, sam_model_registry  # pragma: no cover - optional

    if model_type not in sam_model_registry:  # pragma: no cover
        raise InputError(f"unknown SAM model type {model_type!r}; known: {sorted(sam_model_registry)}")
    sam = sam_model_registry[model_type](checkpoint=str(checkpoint))  # pragma: no cover
    pred = SamPredictor(sam)  # pragma: no cover
    out = {}
    for im in im_ids:  # pragma: no cover
        if boxes[im] is None:
            img = images(im)
            out[im] = np.zeros(img.shape[:2], bool)
            continue
        x, y, w, h = boxes[im]
        pred.set_image(images(im))
        masks, scores, _ = pred.predict(box=np.array([x, y, x + w, y + h]), multimask_output=True)
        out[im] = masks[int(np.argmax(scores))].astype(bool)
    return out
