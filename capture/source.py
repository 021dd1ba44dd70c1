"""Frame sources: a folder of images (sorted by name) or a video (OpenCV ``VideoCapture``).

A frame's index is its position in the input: the N-th image file of the folder in sorted order, or
the N-th frame of the video. ``every`` keeps the frames whose index is a multiple of it; the index is
what becomes the BOP ``im_id``, so every written image can be traced back to its input frame.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2
import numpy as np

from nerfpose.errors import InputError

log = logging.getLogger(__name__)

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_EXTS = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg", ".wmv")


def _read_image(path: Path) -> np.ndarray | None:
    im = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if im is None or im.size == 0:
        return None
    return im


class FrameSource:
    """Frames of a capture, read lazily (BGR uint8 images).

    Args:
        path: a folder of images or a video file.
        every: keep every K-th frame (K >= 1).
        max_index: ignore frames with a larger index (None: all).
    """

    def __init__(self, path: str | os.PathLike, every: int = 1, max_index: int | None = None) -> None:
        self.path = Path(path)
        if every < 1:
            raise InputError(f"--every must be >= 1, got {every}", field="every")
        self.every = every
        self.max_index = max_index
        if self.path.is_dir():
            self.kind = "images"
            files = sorted(p for p in self.path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTS)
            if not files:
                raise InputError(f"no image files ({', '.join(IMAGE_EXTS)}) in the folder", file=self.path)
            self.files = files
        elif self.path.is_file():
            if self.path.suffix.lower() in IMAGE_EXTS:
                raise InputError("expected a folder of frames or a video, got a single image", file=self.path)
            self.kind = "video"
            cap = cv2.VideoCapture(str(self.path))
            ok = cap.isOpened()
            cap.release()
            if not ok:
                raise InputError("cannot open the video (unknown format or codec)", file=self.path)
            self.files = []
        else:
            raise InputError("input not found (expected a folder of images or a video)", file=self.path)

    def _wanted(self, index: int) -> bool:
        return index % self.every == 0 and (self.max_index is None or index <= self.max_index)

    def name_of(self, index: int) -> str:
        return self.files[index].name if self.kind == "images" else f"frame_{index:06d}"

    def items(self) -> Iterator[tuple[int, str, Callable[[], np.ndarray | None]]]:
        """(index, name, load) of the kept frames; for a video the frame is decoded here, in order."""
        if self.kind == "images":
            for i, f in enumerate(self.files):
                if self._wanted(i):
                    yield i, f.name, (lambda f=f: _read_image(f))
            return
        for i, im in self._video_frames(None):
            yield i, self.name_of(i), (lambda im=im: im)

    def _video_frames(self, indices: set[int] | None) -> Iterator[tuple[int, np.ndarray]]:
        cap = cv2.VideoCapture(str(self.path))
        try:
            i = -1
            last = max(indices) if indices else None
            while True:
                i += 1
                if self.max_index is not None and i > self.max_index:
                    break
                if last is not None and i > last:
                    break
                want = self._wanted(i) if indices is None else i in indices
                if not want:
                    if not cap.grab():
                        break
                    continue
                ok, im = cap.read()
                if not ok:
                    break
                yield i, im
        finally:
            cap.release()

    def read(self, indices: list[int]) -> Iterator[tuple[int, np.ndarray | None]]:
        """Frames with the given indices (sorted), as (index, image or None)."""
        if self.kind == "images":
            for i in sorted(indices):
                yield i, _read_image(self.files[i])
            return
        yield from self._video_frames(set(indices))
