"""The ``board`` labeling method: object masks from a known board pose in every frame.

The method is the ordered list :data:`STAGES`; each stage is a function of :mod:`.stages` on the
capture's evidence (:class:`.evidence.Capture`, one :class:`.evidence.FrameEvidence` per frame), with
its own settings group in :class:`BoardConfig`:

========== ======================================================================= ==============
stage      what it does                                                            writes
========== ======================================================================= ==============
board      the board's prediction from the pose: lit / shadowed board, strong     votes, sheet
           where the print has an edge, weak on uniform print
carve      first visual hull of the non-board regions (closed)                     hull, silhouette
plane      the plane z = 0 predicted from other views: weak board that moves       votes
           against the print is refuted; the table near the object votes
colour     object / background colour models: weak board in the object's colours  votes
           gives no vote
recarve    the hull again, from the revised votes                                  hull, silhouette
hull       each frame's mask is the hull's silhouette                              mask
trim       less the board the frame shows at the outline                           mask
off_model  where the mask lies off the models (wall, far table), colour decides     mask
grow       out to the colour edge                                                  mask
grabcut    (``refine="grabcut"``) GrabCut on the outline                           mask
========== ======================================================================= ==============

``label_board(trace=)`` reports each frame's mask after every stage that writes one (:data:`TRACE_STAGES`,
derived from the list), then ``final``, the returned mask at the frame's own size.

Conventions: board frame (OpenCV's, mm; z into the table); ``cam_from_board`` (4, 4) mm; OpenCV
pinhole ``K`` (3, 3); images (H, W, 3) uint8 RGB.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields, is_dataclass

import numpy as np

from nerfpose.capture.board import BoardSpec
from nerfpose.errors import InputError
from nerfpose.geometry import scale_K
from nerfpose.labeling.board import stages as st
from nerfpose.labeling.board.evidence import Capture, FrameEvidence
from nerfpose.labeling.hull import HullGrid, HullProjector
from nerfpose.labeling.resample import resize_rgb, upsample_mask, working_size
from nerfpose.metrics import mask_iou

log = logging.getLogger(__name__)


@dataclass
class RefineSettings:
    """Settings of the optional last stage: ``refine`` "none" or "grabcut" (GrabCut on a band along
    the outline, seeded by the mask)."""

    refine: str = "none"


def _grabcut(cap: Capture, s: RefineSettings) -> None:
    """Each ``mask`` refined by GrabCut on a 3 px band along its outline (``s.refine == "grabcut"``)."""
    from nerfpose.labeling.grabcut import grabcut_refine

    for im, ev in cap.frames.items():
        if ev.mask.any():
            ev.mask = grabcut_refine(cap.get(im), ev.mask, band_px=3.0, iters=3)


@dataclass
class BoardConfig:
    """The method's settings, one group per stage (see each group's docstring), and the working width.

    Attributes:
        work_width: frames wider than this (px) are labelled at this width (aspect kept, area-averaged,
            intrinsics scaled; the pixel sizes of the settings are at 640 px width) and the masks
            brought back to the frame's size along its colour edges (None: every frame at its size).
    """

    board: st.BoardSettings = field(default_factory=st.BoardSettings)
    hull: st.HullSettings = field(default_factory=st.HullSettings)
    plane: st.PlaneSettings = field(default_factory=st.PlaneSettings)
    colour: st.ColourSettings = field(default_factory=st.ColourSettings)
    trim: st.TrimSettings = field(default_factory=st.TrimSettings)
    off_model: st.OffModelSettings = field(default_factory=st.OffModelSettings)
    grow: st.GrowSettings = field(default_factory=st.GrowSettings)
    refine: RefineSettings = field(default_factory=RefineSettings)
    work_width: int | None = 640


def n_settings(cfg: BoardConfig | None = None) -> int:
    """How many settings the method has: the fields of its settings groups, and the working width."""
    cfg = cfg or BoardConfig()
    return sum(len(fields(getattr(cfg, f.name))) if is_dataclass(getattr(cfg, f.name)) else 1 for f in fields(cfg))


@dataclass(frozen=True)
class Stage:
    """One stage: its name, its function ``run(cap, settings)``, the name of its settings group in
    :class:`BoardConfig` (None: none), and whether it writes the frames' masks (then it is traced)."""

    name: str
    run: Callable
    settings: str | None
    writes_mask: bool = False
    when: Callable[[BoardConfig], bool] = lambda cfg: True


STAGES: tuple[Stage, ...] = (
    Stage("board", st.board, "board"),
    Stage("carve", st.carve, "hull"),
    Stage("plane", st.plane, "plane"),
    Stage("colour", st.colour, "colour"),
    Stage("recarve", st.recarve, "hull"),
    Stage("hull", st.silhouette, None, writes_mask=True),
    Stage("trim", st.trim, "trim", writes_mask=True),
    Stage("off_model", st.off_model, "off_model", writes_mask=True),
    Stage("grow", st.grow, "grow", writes_mask=True),
    Stage("grabcut", _grabcut, "refine", writes_mask=True, when=lambda cfg: cfg.refine.refine == "grabcut"),
)

#: The masks ``label_board(trace=)`` reports, in order: after each stage that writes one, then ``final``.
TRACE_STAGES: tuple[str, ...] = tuple(s.name for s in STAGES if s.writes_mask) + ("final",)


@dataclass
class BoardLabels:
    """Result of :func:`label_board`: per frame the mask (H, W) bool at the frame's size, its
    consistency (IoU with the hull's silhouette), flags (``board_not_seen``, ``object_leaves_image``,
    ``hull_off_board``, ``empty``) and report numbers; the hull (mm, board frame)."""

    masks: dict[int, np.ndarray]
    consistency: dict[int, float]
    flags: dict[int, list[str]]
    extra: dict[int, dict] = field(default_factory=dict)
    hull: HullGrid | None = None


def label_board(images, im_ids: list[int], Ks: dict[int, np.ndarray], cam_from_board: dict[int, np.ndarray],
                spec: BoardSpec, width: int, height: int, cfg: BoardConfig | None = None, progress=None,
                trace=None) -> BoardLabels:
    """Masks of the object standing on the board in every frame.

    Args:
        images: {im_id: (H, W, 3) uint8 RGB} or a function im_id -> image.
        im_ids: the frames to label. Ks: {im_id: (3, 3)}; cam_from_board: {im_id: (4, 4) mm}.
        spec: the board. width, height: the frames' size (px).
        cfg: settings (default :class:`BoardConfig`). progress: optional iterable wrapper (tqdm).
        trace: optional ``trace(im_id, stage, mask)``, called with each frame's (H, W) bool mask after
            each stage of :data:`TRACE_STAGES` that runs (at the working size; ``final`` at the frame's).
    Returns :class:`BoardLabels`; raises InputError when the board is fitted in fewer than 2 frames.
    """
    cfg = cfg or BoardConfig()
    get_full = images if callable(images) else images.__getitem__
    wrap = progress or (lambda it, **kw: it)
    w, h = working_size(width, height, cfg.work_width)
    cache: dict[int, np.ndarray] = {}

    def get(im: int) -> np.ndarray:
        if im not in cache:
            cache[im] = resize_rgb(get_full(im), (w, h))
        return cache[im]

    frames = {im: FrameEvidence(int(im), scale_K(Ks[im], (w / width, h / height)),
                                np.asarray(cam_from_board[im], np.float64)) for im in im_ids}
    cap = Capture(get, frames, spec, w, h, w / 640.0)
    for stage in wrap([s for s in STAGES if s.when(cfg)], desc="board method"):
        t0 = time.perf_counter()
        stage.run(cap, None if stage.settings is None else getattr(cfg, stage.settings))
        log.info("stage %s: %.1f s", stage.name, time.perf_counter() - t0)
        if stage.name == "board" and sum("board_not_seen" not in ev.flags for ev in frames.values()) < 2:
            raise InputError("the board was found in fewer than 2 frames; the board method needs the board "
                             "visible in at least 2 (check the board file and the camera poses)", field="board")
        if stage.writes_mask and trace is not None:
            for im, ev in frames.items():
                trace(im, stage.name, ev.mask.copy())
    proj = HullProjector(cap.hull)
    masks, cons, flags, extra = {}, {}, {}, {}
    for im, ev in frames.items():
        m = ev.mask
        if (w, h) != (width, height):
            m = upsample_mask(get_full(im), m) if m.any() else np.zeros((height, width), bool)
            ev.report["work_size"] = [w, h]
        if trace is not None:
            trace(im, "final", m.copy())
        P = proj.mask(np.asarray(Ks[im], float), ev.cam_from_board, width, height)
        masks[im], cons[im] = m, (mask_iou(m, P) if P.any() else 0.0)
        flags[im] = ev.flags + ([] if m.any() else ["empty"])
        extra[im] = ev.report
    log.info("board method: %s", cap.log)
    return BoardLabels(masks, cons, flags, extra, cap.hull)
