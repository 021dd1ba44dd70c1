"""The board method's stages: each a function ``stage(cap, settings)`` on a :class:`.evidence.Capture`,
with its own small settings group; their order, and what each reads and writes, is in :mod:`.method`.

The cues, in order: the board's own prediction from the pose (:func:`board`); the visual hull of
what is not the board (:func:`carve`); the board plane seen from other views (:func:`plane`: what
lies on z = 0 looks the same from every view, what stands above it moves against the print);
colour models of the object (one for all views) and of the background around it (:func:`colour`);
then each frame's hull silhouette trimmed to what the frame shows to be board (:func:`trim`), colour
deciding where no model checks (:func:`off_model`), the outline grown to the colour edge (:func:`grow`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from nerfpose.labeling.board.evidence import DIFF, NONE, STRONG, WEAK, Capture, ColourModel
from nerfpose.labeling.board.photometry import (
    board_outline_mm,
    fit_photometry,
    predict_board,
    reflectance_envelope,
)
from nerfpose.labeling.hull import HullGrid, HullProjector, visual_hull

log = logging.getLogger(__name__)


def _disc(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _dilate(m: np.ndarray, r: int, erode: bool = False) -> np.ndarray:
    """(H, W) bool ``m`` dilated (``erode``: eroded) by a disc of radius ``r`` px."""
    return m.copy() if r <= 0 else (cv2.erode if erode else cv2.dilate)(m.astype(np.uint8), _disc(r)) > 0


def _correlated(f: np.ndarray, g: np.ndarray, k: int) -> np.ndarray:
    """(H, W) bool: the greys ``f`` and ``g`` (H, W) float32 correlate (by at least 0.5) over each
    ``k`` x ``k`` window: the frame reproduces the prediction's texture, not merely lies in its range."""
    mf, mg = cv2.blur(f, (k, k)), cv2.blur(g, (k, k))
    var = (cv2.blur(f * f, (k, k)) - mf * mf) * (cv2.blur(g * g, (k, k)) - mg * mg)
    return cv2.blur(f * g, (k, k)) - mf * mg >= 0.5 * np.sqrt(np.maximum(var, 1e-6))


def _clean(mask: np.ndarray, min_px: int) -> np.ndarray:
    """``mask`` less its 8-connected parts smaller than ``min_px`` pixels."""
    if not mask.any():
        return mask
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = (stats[:, cv2.CC_STAT_AREA] >= min_px) & (np.arange(n) > 0)
    return keep[lab]


# --- 1. The board's prediction -------------------------------------------------------------------


@dataclass
class BoardSettings:
    """Settings of :func:`board`.

    Attributes:
        denoise_px: frame and prediction are compared after a median filter of this side (px; 1: none;
            <= 5): the speckle of path tracing and high ISO is heavy-tailed, no per-pixel tolerance fits.
        diff_rel: a pixel is the lit board when every channel is within this fraction of the local
            black-to-white contrast of the prediction (or ``diff_sigma`` noise sigmas, if larger).
        diff_sigma: noise sigmas (estimated per frame) of the same test.
        shadow_range: darkening factors (sRGB) accepted as the board in shadow.
        window_px: side (px at 640 px width) of the window over which a shadow must reproduce the
            print (one darkening for the window, in every channel), and in which a print edge makes
            the board's evidence STRONG.
    """

    denoise_px: int = 3
    diff_rel: float = 0.08
    diff_sigma: float = 4.0
    shadow_range: tuple[float, float] = (0.30, 0.93)
    window_px: int = 5


def frame_votes(rgb: np.ndarray, refl: np.ndarray, cov: np.ndarray, s: BoardSettings, window: int,
                seed: int = 0) -> tuple[np.ndarray, np.ndarray, dict]:
    """One frame's votes (H, W) uint8 from the board's prediction, the sure board (H, W) bool, and
    numbers for the report.

    Frame and prediction are first median-filtered (``s.denoise_px``; the noise sigmas are those left).
    The photometric fit (:func:`.photometry.fit_photometry`) gives ``A * refl + C`` per channel; a
    pixel is the lit board where it lies within that prediction's sub-pixel envelope (to ``s.diff_rel``
    of the contrast), or the board in shadow where a ``window`` window of it is the prediction darkened
    by one factor in ``s.shadow_range``, every channel alike. Board on a window with a print edge is
    STRONG, on uniform print WEAK; board specks narrower than the window are not board; the rest of
    the sheet is DIFF, except within half a window of the sheet's outline (NONE: neither the sheet's
    model nor anything else holds there); off the sheet NONE. Sure: STRONG whose window shows board of
    both tones and the frame's grey correlates with the prediction's (a dark or grey surface lies in
    the envelope beside an edge; it does not reproduce the edge).

    Args:
        rgb: (H, W, 3) uint8. refl, cov: (H, W) the predicted reflectance and sheet coverage
            (:func:`.photometry.predict_board`). window: the window side (px, odd).
    """
    H, W = refl.shape
    votes = np.full((H, W), NONE, np.uint8)
    sheet = cov > 0.999
    inner = cv2.erode(sheet.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    flat = inner & (cv2.dilate(refl, np.ones((3, 3))) - cv2.erode(refl, np.ones((3, 3))) < 0.05)
    if s.denoise_px > 1:  # the prediction alike, so that fine print is compared like with like
        rgb, refl = (cv2.medianBlur(np.ascontiguousarray(x), min(int(s.denoise_px) | 1, 5)) for x in (rgb, refl))
    ph = fit_photometry(rgb, refl, flat, seed=seed)
    if ph is None:
        return votes, np.zeros((H, W), bool), {"board_fit": False}
    img = rgb.astype(np.float32)
    A, C = ph.maps(W, H)
    A = np.maximum(A, 1.0)
    rmin, rmax = reflectance_envelope(refl, 0.5)
    lo, hi = A * rmin[..., None] + C, A * rmax[..., None] + C
    sig = ph.sigma[None, None, :].astype(np.float32)
    res = np.maximum(np.maximum(img - hi, np.minimum(lo, 255.0) - img), 0.0)  # the camera clips at 255
    lit = np.all(res <= np.maximum(s.diff_rel * A, s.diff_sigma * sig), axis=-1)
    # the board in shadow: img = k * prediction over the window, one k for every channel
    pred = A * refl[..., None] + C
    ksz = (window, window)
    k_hat = (cv2.boxFilter((img * pred).sum(-1), -1, ksz, normalize=False)
             / np.maximum(cv2.boxFilter((pred * pred).sum(-1), -1, ksz, normalize=False), 1e-6))
    kk = k_hat[..., None]
    e = np.maximum(np.maximum(img - kk * hi, kk * lo - img), 0.0)
    px_ok = np.all(e <= s.diff_rel * 0.8 * kk * A + 3.0 * sig, axis=-1)
    shadow = (px_ok & (cv2.blur(px_ok.astype(np.float32), ksz) >= 0.8)
              & (k_hat >= s.shadow_range[0]) & (k_hat <= s.shadow_range[1]))
    board = inner & (lit | shadow)
    board = cv2.morphologyEx(board.astype(np.uint8), cv2.MORPH_OPEN, _disc(window // 2)) > 0
    mean_b = cv2.blur(refl, ksz)
    textured = np.sqrt(np.maximum(cv2.blur(refl * refl, ksz) - mean_b ** 2, 0.0)) > 0.2
    votes[inner] = DIFF
    votes[board & ~textured] = WEAK
    votes[board & textured] = STRONG
    outline = (cov > 1e-3) & ~sheet
    votes[_dilate(outline, window // 2 + 1) & (votes == DIFF)] = NONE
    tone = [cv2.boxFilter((board & t).astype(np.float32), -1, ksz, normalize=False) >= 3
            for t in (rmax < 0.25, rmin > 0.75)]
    sure = board & textured & tone[0] & tone[1] & _correlated(img.mean(-1), pred.mean(-1), window)
    return votes, sure, {"board_fit": True, "noise_sigma": [round(float(x), 2) for x in ph.sigma],
                   "board_px": int(board.sum()), "shadow_px": int((board & shadow & ~lit).sum())}


def board(cap: Capture, s: BoardSettings) -> None:
    """Every frame's ``votes``, ``sure`` and ``sheet`` from the board's prediction (:func:`frame_votes`);
    a frame without a board fit is flagged ``board_not_seen`` and gives no vote."""
    from nerfpose.capture.board import board_image

    tex = board_image(cap.spec, 4.0, margin=True)
    window = max(cap.px(s.window_px), 3) | 1
    for im, ev in cap.frames.items():
        refl, cov = predict_board(cap.spec, ev.K, ev.cam_from_board, cap.width, cap.height, 4.0, 3, _tex=tex)
        ev.votes, ev.sure, rep = frame_votes(cap.get(im), refl, cov, s, window, seed=int(im))
        ev.sheet = cov > 0.999
        ev.report.update(rep)
        if not rep["board_fit"]:
            ev.flags.append("board_not_seen")


# --- 2. The visual hull --------------------------------------------------------------------------


@dataclass
class HullSettings:
    """Settings of :func:`carve`.

    Attributes:
        max_height_mm: height of the volume above the board (None: the board's longer side).
        n_voxels: voxels of the fine grid.
        tolerance: fraction of the voting views that may see a voxel as board without carving it.
        min_views: voxels seen by fewer voting views are carved.
        min_image_frac: voxels inside fewer than this fraction of the carving views' images are
            carved (near the cameras' path a point is in few images, all looking past it).
        close_px: the first carving closes each view's non-board region with a disc of this
            diameter (px at 640 px width): object surface that matches the print shows as bites in
            it before the colour models say where the frame cannot tell (0: off).
        max_views: at most this many views, spread over the sequence, carve.
        max_gap_mm: a hull whose lowest voxel lies more than this above the board is not the object
            (which rests on it): the first is carved again (:func:`carve`), a later flags ``hull_off_board``.
    """

    max_height_mm: float | None = None
    n_voxels: int = 1_500_000
    tolerance: float = 0.08
    min_views: int = 3
    min_image_frac: float = 0.5
    close_px: int = 21
    max_views: int = 80
    max_gap_mm: float = 20.0


def _spread(ids: list[int], n: int) -> list[int]:
    pick = np.unique(np.round(np.linspace(0, len(ids) - 1, n)).astype(int))  # at most n, evenly spread
    return list(ids) if len(ids) <= n else [ids[i] for i in pick]


def carve_votes(cap: Capture, s: HullSettings, close_px: int = 0, sure_only: bool = False) -> HullGrid:
    """The tolerant visual hull of the frames' DIFF pixels, every non-NONE pixel voting
    (:func:`nerfpose.labeling.hull.visual_hull`), in the volume above the sheet. ``close_px`` > 1:
    each view's DIFF region is first closed with a disc of that diameter, its STRONG board left open
    (the print seen through a hole in the object reproduces the pattern; a bite of object surface
    that matches one print tone does not). ``sure_only``: of the board, only the ``sure`` votes."""
    ids = _spread([im for im, ev in cap.frames.items() if "board_not_seen" not in ev.flags], s.max_views)
    masks, valid = [], []
    for im in ids:
        v = cap.frames[im].votes
        if sure_only:
            v = np.where(cap.frames[im].sure, STRONG, np.where(v == DIFF, DIFF, NONE)).astype(np.uint8)
        cand = v == DIFF
        if close_px > 1:
            k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close_px, close_px))
            cand = (cv2.morphologyEx(cand.astype(np.uint8), cv2.MORPH_CLOSE, k) > 0) & (v != STRONG) | cand
        masks.append(cand)
        valid.append((v != NONE) | cand)
    x0, y0, x1, y1 = board_outline_mm(cap.spec)
    hmax = s.max_height_mm if s.max_height_mm is not None else float(max(cap.spec.size_mm))
    return visual_hull(np.stack(masks), np.stack([cap.frames[i].K for i in ids]),
                       np.stack([cap.frames[i].cam_from_board for i in ids]), np.array([x0, y0, -hmax]),
                       np.array([x1, y1, 0.0]), n_voxels=s.n_voxels, tolerance=s.tolerance,
                       min_views=s.min_views, valid=np.stack(valid), min_image_frac=s.min_image_frac)


def _set_hull(cap: Capture, hull: HullGrid, s: HullSettings) -> None:
    """Adopt ``hull``: every frame's ``silhouette``; the ``hull_off_board`` check."""
    cap.hull = hull
    proj = HullProjector(hull)
    for ev in cap.frames.values():
        ev.silhouette = proj.mask(ev.K, ev.cam_from_board, cap.width, cap.height)
    b = hull.bounds()
    gap = None if b is None else max(float(-b[1][2]), 0.0)
    cap.log["hull_cm3"], cap.log["hull_gap_mm"] = round(hull.volume_mm3() / 1000.0, 2), gap
    if gap is not None and gap > s.max_gap_mm:
        log.warning("the hull's lowest voxel lies %.0f mm above the board: it is not the object, which rests "
                    "on the board (every frame flagged hull_off_board)", gap)
        for ev in cap.frames.values():
            if "hull_off_board" not in ev.flags:
                ev.flags.append("hull_off_board")


def carve(cap: Capture, s: HullSettings) -> None:
    """The first hull: the frames' DIFF regions closed (``s.close_px``), carved; sets ``cap.hull``
    and every frame's ``silhouette``. Votes that cannot tell a surface in a print tone from the print
    carve it from the bottom up, and the hull ends off the board the object rests on: then only the
    ``sure`` board carves (:func:`frame_votes`); the other STRONG votes become WEAK (:func:`colour`)."""
    close = cap.px(s.close_px) | 1 if s.close_px > 1 else 0
    hull = carve_votes(cap, s, close)
    b = hull.bounds()
    if b is not None and -b[1][2] > s.max_gap_mm:
        hull, cap.log["sure_only"] = carve_votes(cap, s, close, sure_only=True), True
        for ev in cap.frames.values():
            ev.votes[(ev.votes == STRONG) & ~ev.sure] = WEAK
    _set_hull(cap, hull, s)


def recarve(cap: Capture, s: HullSettings) -> None:
    """The hull carved again from the revised votes (no closing: what the frame cannot tell no longer votes)."""
    _set_hull(cap, carve_votes(cap, s), s)


# --- 3. The board plane from other views ---------------------------------------------------------


@dataclass
class PlaneSettings:
    """Settings of :func:`plane`.

    Attributes:
        partners: other views (nearest in the sequence among those at least 25 degrees away) that
            predict a frame's plane.
        thr: a pixel matches the prediction within this many grey levels (largest channel, with a
            one-pixel tolerance).
        reach_px: the plane is checked within this distance (px at 640 px width) of the hull's
            silhouette.
    """

    partners: int = 6
    thr: float = 16.0
    reach_px: int = 40


def plane(cap: Capture, s: PlaneSettings) -> None:
    """Decide the WEAK and NONE pixels near the object by the plane prediction from other views.

    Each frame's plane (z = 0: the sheet and the table) near the hull's silhouette is predicted by
    ``s.partners`` other frames warped onto it (:func:`nerfpose.labeling.plane.predict_from_others`,
    leaving out where the hull hides the plane in them); ``on_plane`` records per pixel whether it
    matches (within ``s.thr`` or 3.5 noise sigmas). A board pixel (WEAK or STRONG) that differs is
    not on the plane (a dark surface passing for a shadow, a texture meeting a print edge): DIFF; one
    inside the silhouette not confirmed may be object surface in a print tone: NONE. A NONE pixel off
    the sheet (the table) that matches is STRONG where the prediction is textured and the frame
    follows it (:func:`_correlated`), else no vote (a dark surface lies in a dark grain's range, a
    uniform one matches a uniform table); one that differs is DIFF.
    Reads ``votes``, ``silhouette``, ``report``; writes ``votes``, ``on_plane``."""
    from nerfpose.labeling.plane import plane_points, plane_residual, predict_from_others, to_linear, to_srgb

    ids = list(cap.frames)
    C = np.stack([-ev.cam_from_board[:3, :3].T @ ev.cam_from_board[:3, 3] for ev in cap.frames.values()])
    x0, y0, x1, y1 = board_outline_mm(cap.spec)
    ctr = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.0])
    dirs = (C - ctr) / np.maximum(np.linalg.norm(C - ctr, axis=1, keepdims=True), 1e-9)
    hide = {im: _dilate(ev.silhouette, cap.px(3)) for im, ev in cap.frames.items()}
    reach = cap.px(s.reach_px)
    for k, (im, ev) in enumerate(cap.frames.items()):
        if not ev.silhouette.any():
            continue
        near = _dilate(ev.silhouette, reach)
        ev.on_plane = np.zeros(near.shape, np.int8)
        ask = near & ((ev.votes == WEAK) | ((ev.votes == NONE) & ~ev.sheet))
        if ask.sum() < 20:
            continue
        ys, xs = np.nonzero(near)
        sl = (slice(ys.min(), ys.max() + 1), slice(xs.min(), xs.max() + 1))
        xy, hit = plane_points(ev.K, ev.cam_from_board, cap.width, cap.height)
        order = np.argsort(np.abs(np.arange(len(ids)) - k), kind="stable")
        far = dirs[order] @ dirs[k] <= np.cos(np.radians(25.0))
        part = [ids[int(p)] for p in order[far][: s.partners]]
        others = [(cap.get(j), cap.frames[j].K, cap.frames[j].cam_from_board) for j in part]
        rgb = cap.get(im)[sl]
        fit = (ev.votes[sl] == STRONG) | ask[sl]
        pred, cnt = predict_from_others(to_linear(rgb), xy[sl], hit[sl] & near[sl], others,
                                        exclude=[hide[j] for j in part], min_valid=3, seed=int(im), fit_mask=fit)
        e = plane_residual(rgb, pred, cnt >= 3)
        thr = max(s.thr, 3.5 * max(ev.report.get("noise_sigma", [0.0])))
        ev.on_plane[sl] = np.where(near[sl] & (cnt >= 3), np.where(e < thr, 1, -1), 0)
        v = ev.votes[sl]
        said_board = (v == WEAK) | (v == STRONG)
        refuted = near[sl] & (cnt >= 3) & (e >= thr) & said_board
        table = ask[sl] & (cnt >= 3) & (v == NONE)
        # a match is discriminative where the prediction varies over the window by more than half the
        # threshold (the table's grain) and the frame follows it
        g = to_srgb(pred).mean(-1)
        mu = cv2.blur(g, (5, 5))
        tex = np.sqrt(np.maximum(cv2.blur(g * g, (5, 5)) - mu * mu, 0.0)) > 0.5 * s.thr
        tex &= _correlated(rgb.astype(np.float32).mean(-1), g, 5)
        v[refuted] = DIFF
        v[ev.silhouette[sl] & said_board & ~refuted & (ev.on_plane[sl] != 1)] = NONE
        v[table] = np.where(e[table] < thr, np.where(tex[table], STRONG, NONE), DIFF)


# --- 4. Colour models of the object and of the background ----------------------------------------


@dataclass
class ColourSettings:
    """Settings of :func:`colour`.

    Attributes:
        bin_size: grey levels per channel of the colour histograms' bins.
        ring_px: the background's colours are taken within this distance (px at 640 px width) of
            the hull's silhouettes; the object's deeper than ``ring_px / 4`` inside them.
    """

    bin_size: int = 8
    ring_px: int = 24


def colour_model(samples_obj: np.ndarray, samples_bg: np.ndarray, bin_size: int) -> ColourModel:
    """The colour models from (N, 3) uint8 samples of the object and of the background: histograms of
    ``bin_size`` grey levels per channel, smoothed over a bin and normalised, and their log ratio."""
    from scipy.ndimage import gaussian_filter

    n = 256 // bin_size + (256 % bin_size > 0)

    def hist(x):
        h = np.zeros((n, n, n), np.float64)
        q = (np.asarray(x, np.int64) // bin_size)
        np.add.at(h, (q[:, 0], q[:, 1], q[:, 2]), 1.0)
        h = gaussian_filter(h, 1.0, mode="constant")
        return h / max(h.sum(), 1e-9) + 1e-7

    return ColourModel(bin_size, np.log(hist(samples_obj) / hist(samples_bg)).astype(np.float32))


def colour(cap: Capture, s: ColourSettings) -> None:
    """Per frame, colour models of the object and of the background (:func:`colour_model`): the
    background is what lies in a ring outside the frame's hull silhouette (the hull holds the object,
    so that is background whatever the frame's votes); the object is one object in every view, so its
    model pools the DIFF pixels deeper than a quarter of the ring inside the silhouettes of all the
    frames (a rim seen only at this frame's outline is deep inside in others). Then the WEAK pixels
    whose colour is as likely on the object (:meth:`.evidence.ColourModel.object_like`) give no vote
    (NONE). Reads ``votes``, ``silhouette``; writes ``colour``, ``votes``."""
    rng = np.random.default_rng(0)

    def sample(px, k):
        return px[rng.choice(len(px), min(len(px), k), replace=False)]

    rings, obj = {}, []
    for im, ev in cap.frames.items():
        ev.colour = None
        if not ev.silhouette.any():
            continue
        rgb = cap.get(im)
        deep = _dilate(ev.silhouette, cap.px(s.ring_px / 4), erode=True) & (ev.votes == DIFF)
        ring = _dilate(ev.silhouette, cap.px(s.ring_px)) & ~_dilate(ev.silhouette, cap.px(2))
        if ring.sum() >= 50:
            rings[im] = sample(rgb[ring], 20000)
        if deep.sum() >= 50:
            obj.append(sample(rgb[deep], max(20000 // len(cap.frames), 500)))
    if not obj:
        return
    obj = np.concatenate(obj)

    for im, bg in rings.items():
        ev = cap.frames[im]
        ev.colour = colour_model(obj, bg, s.bin_size)
        ev.votes[(ev.votes == WEAK) & ev.colour.object_like(cap.get(im))] = NONE


# --- 5. Masks ------------------------------------------------------------------------------------


def silhouette(cap: Capture, s: None = None) -> None:
    """Every frame's ``mask`` is the hull's ``silhouette``; frames where part of the hull falls
    outside the image are flagged ``object_leaves_image``."""
    proj = HullProjector(cap.hull)
    for ev in cap.frames.values():
        ev.mask = ev.silhouette.copy()
        if not proj.inside_image(ev.K, ev.cam_from_board, cap.width, cap.height):
            ev.flags.append("object_leaves_image")


@dataclass
class TrimSettings:
    """Settings of :func:`trim`.

    Attributes:
        band_px: pixels in the background's colours are trimmed within this distance (px at 640 px
            width) of the mask's outline; STRONG board at any depth.
        min_component_px: parts of a mask smaller than this (px at 640 px width) go.
    """

    band_px: float = 6.0
    min_component_px: int = 20


def trim_to_board(mask: np.ndarray, board_px: np.ndarray, sure_px: np.ndarray, band_px: float) -> np.ndarray:
    """``mask`` (H, W) bool less the ``board_px`` (H, W) bool pixels within ``band_px`` of its outline
    and the ``sure_px`` at any depth, where such pixels connect to the outside (4-connected): board
    enclosed by the object is its texture."""
    if not mask.any():
        return mask
    d_in = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    region = ((board_px & (d_in <= band_px)) | sure_px | ~mask).astype(np.uint8)
    n, lab = cv2.connectedComponents(region, connectivity=4)
    outside = np.zeros(n, bool)
    outside[np.unique(lab[~mask])] = True
    outside[0] = False
    return mask & ~outside[lab]


def trim(cap: Capture, s: TrimSettings) -> None:
    """Each ``mask`` less what the frame shows to be board at its outline (:func:`trim_to_board`):
    STRONG board at any depth; within the band, what is in the background's colours rather than the
    object's (:class:`.evidence.ColourModel`; without colour models, the WEAK board): the penumbra
    and the contact shadow, which neither board model explains pixel by pixel."""
    band = s.band_px * cap.px_scale
    min_px = int(round(s.min_component_px * cap.px_scale ** 2)) or 1
    for im, ev in cap.frames.items():
        unlike = ev.votes == WEAK
        if ev.colour is not None:  # colour says background, and the other views do not refute the plane
            unlike = ~ev.colour.object_like(cap.get(im))
            if ev.on_plane is not None:
                unlike &= (ev.votes != DIFF) | (ev.on_plane >= 0)
        ev.mask = _clean(trim_to_board(ev.mask, unlike, ev.votes == STRONG, band), min_px)


@dataclass
class OffModelSettings:
    """Settings of :func:`off_model`.

    Attributes:
        band_px: the background's colours are taken within this distance (px at 640 px width) of the
            mask; a mask with less than 2 % of its pixels off the models is left alone.
    """

    band_px: float = 10.0


def off_model_cut(rgb: np.ndarray, mask: np.ndarray, unchecked: np.ndarray, band_px: int, iters: int = 3
                  ) -> np.ndarray:
    """GrabCut (:func:`nerfpose.labeling.grabcut.run_grabcut`) of the ``unchecked`` part of ``mask``
    (H, W) bool: the mask's checked pixels are sure object, its unchecked ones probable object, the
    band of ``band_px`` around it probable background, farther sure background; the colour models
    of the two decide the probable pixels."""
    from nerfpose.labeling.grabcut import run_grabcut

    H, W = mask.shape
    ys, xs = np.nonzero(mask)
    y0, y1 = max(ys.min() - 2 * band_px, 0), min(ys.max() + 2 * band_px + 1, H)
    x0, x1 = max(xs.min() - 2 * band_px, 0), min(xs.max() + 2 * band_px + 1, W)
    m = mask[y0:y1, x0:x1]
    gc = np.full(m.shape, cv2.GC_BGD, np.uint8)
    gc[_dilate(m, band_px) & ~m] = cv2.GC_PR_BGD
    gc[m] = cv2.GC_FGD
    gc[m & unchecked[y0:y1, x0:x1]] = cv2.GC_PR_FGD
    out = mask.copy()
    out[y0:y1, x0:x1] = run_grabcut(np.ascontiguousarray(rgb[y0:y1, x0:x1, ::-1]), gc, iters) & m
    return out


def off_model(cap: Capture, s: OffModelSettings) -> None:
    """Where a ``mask`` lies over what no model checks (NONE: the wall, the far table, where no view
    carves the hull), colour decides (:func:`off_model_cut`)."""
    for im, ev in cap.frames.items():
        unchecked = ev.mask & (ev.votes == NONE)
        if ev.mask.any() and unchecked.sum() >= 0.02 * ev.mask.sum():
            ev.mask = off_model_cut(cap.get(im), ev.mask, ev.votes == NONE, cap.px(s.band_px))


@dataclass
class GrowSettings:
    """Settings of :func:`grow`.

    Attributes:
        grow_px: the outline grows out (never in) to the colour edge it stopped short of, up to this
            far (px at 640 px width; 0: off).
    """

    grow_px: float = 3.0


def grow(cap: Capture, s: GrowSettings) -> None:
    """Each ``mask`` grown to its frame's colour edges (:func:`nerfpose.labeling.resample.grow_to_colour_edges`)."""
    from nerfpose.labeling.resample import grow_to_colour_edges

    if s.grow_px <= 0:
        return
    r = cap.px(s.grow_px)
    for im, ev in cap.frames.items():
        if ev.mask.any():
            ev.mask = grow_to_colour_edges(cap.get(im), ev.mask, r)
