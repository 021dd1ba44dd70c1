"""What the board method knows about one frame, and about the capture, as it runs its stages.

Each stage (:mod:`.stages`) reads and writes these objects only; the method (:mod:`.method`) is the
ordered list of stages. Per frame the evidence is one :class:`FrameEvidence`; its ``votes`` map says,
per pixel, what the frame tells the visual hull:

* ``STRONG``: the board where the prediction is discriminative (a window that holds a print edge, lit
  or in shadow; ``sure`` where the frame reproduces the edge), or the grain of the table as the other
  views predict it and the frame follows it: nothing stands between camera and board.
* ``WEAK``: the board on uniform print (white paper, a black square): free space unless the object
  looks the same there (:func:`.stages.colour`).
* ``NONE``: no vote (off the modelled sheet and table, the sheet's outline, no board fit).
* ``DIFF``: differs from every board explanation: the object, or something else above the board.

Conventions: board frame (mm; z into the table, the object at z < 0); ``cam_from_board`` (4, 4) mm;
OpenCV pinhole ``K`` (3, 3); images (H, W, 3) uint8 RGB; maps (H, W) at the working size.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from nerfpose.capture.board import BoardSpec
from nerfpose.labeling.hull import HullGrid

STRONG, WEAK, NONE, DIFF = 0, 1, 2, 3


@dataclass
class ColourModel:
    """Colour likelihoods of the object and of the background (board, table) around it.

    Attributes:
        bin_size: grey levels per histogram bin and channel.
        log_ratio: (n, n, n) float32, log p(colour | object) - log p(colour | background) per RGB bin.
    """

    bin_size: int
    log_ratio: np.ndarray

    def object_like(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W) bool: colours at least as likely on the object as on the background."""
        q = (rgb // self.bin_size).astype(np.intp)
        return self.log_ratio[q[..., 0], q[..., 1], q[..., 2]] >= 0.0


@dataclass
class FrameEvidence:
    """One frame's evidence.

    Attributes:
        im_id: the frame. K: (3, 3) at the working size. cam_from_board: (4, 4) mm.
        votes: (H, W) uint8, STRONG / WEAK / NONE / DIFF (see the module docstring).
        sure: (H, W) bool, the STRONG board whose window shows the print's contrast.
        sheet: (H, W) bool, the pixels wholly on the printed sheet.
        silhouette: (H, W) bool, the current hull's silhouette (None before the hull).
        mask: (H, W) bool, the frame's mask (None before the hull's silhouette).
        on_plane: (H, W) int8, near the object what the plane prediction from other views says
            (:func:`.stages.plane`): 1 the pixel matches it, -1 it differs, 0 not predicted (None before).
        colour: the frame's colour models of object and background (None before they are made, or
            where too little of either is seen).
        flags: the report's flags (``board_not_seen``, ``object_leaves_image``, ``hull_off_board``, ``empty``).
        report: numbers for the labeling report (noise sigma, pixel counts).
    """

    im_id: int
    K: np.ndarray
    cam_from_board: np.ndarray
    votes: np.ndarray | None = None
    sure: np.ndarray | None = None
    sheet: np.ndarray | None = None
    silhouette: np.ndarray | None = None
    mask: np.ndarray | None = None
    colour: ColourModel | None = None
    on_plane: np.ndarray | None = None
    flags: list[str] = field(default_factory=list)
    report: dict = field(default_factory=dict)


@dataclass
class Capture:
    """The capture being labelled, and what the scene-wide stages found.

    Attributes:
        get: im_id -> (H, W, 3) uint8 RGB at the working size.
        frames: {im_id: FrameEvidence}, in capture order.
        spec: the board. width, height: the working size (px). px_scale: width / 640 (the settings'
            pixel sizes are at 640 px width).
        hull: the current visual hull (None before the first carving).
        log: the stages' numbers for the report and the log (e.g. the hull's volume).
    """

    get: Callable[[int], np.ndarray]
    frames: dict[int, FrameEvidence]
    spec: BoardSpec
    width: int
    height: int
    px_scale: float
    hull: HullGrid | None = None
    log: dict = field(default_factory=dict)

    def px(self, at_640: float) -> int:
        """A pixel size given at 640 px width, at the working size (at least 1)."""
        return max(int(round(at_640 * self.px_scale)), 1)
