"""The ``board`` labeling method: object masks from a known board pose in every frame.

For each frame the board's appearance is predicted from its pose and the board image
(:func:`predict_board`), fitted to the frame photometrically (a per-channel gain and offset that vary
smoothly over the image, robust to the object and its shadow, clipped paper left out:
:func:`fit_photometry`), and every pixel
is classified (:func:`classify_pixels`) as

* ``BOARD``: explained by the lit board (with a half-pixel tolerance at the pattern's edges), or by the
  board in shadow (the board pattern, darkened by a common factor in all channels);
* ``UNKNOWN``: off the board (the table is not modelled), at the board's outline, or dark where the
  board is uniformly black (a dark object and the black print cannot be told apart there);
* ``DIFFERENT``: neither: the object (or anything else above the board);
* ``AMBIGUOUS``: explained only as a shadow on uniform print at the frame's shadow level (measured
  where a shadow reproduces the print, or taken from the neighbouring frames where too little of it is
  seen: :func:`shadow_priors`) and in the shadows' hue over a window (a shadow darkens every channel
  alike: a cream surface on the paper in shadow is yellower), which a dark surface over a black square
  also is; decided by the plane
  prediction from other views, where a first hull does not hide the plane in them (a shadow lies on
  the plane, the object does not). What that does not refute stays weak evidence of board: it carves
  only where many views agree.

The pixels along a shadow's outline (partly shadowed board, :func:`shadow_edge`) are board too: left
DIFFERENT, they form thin lines around the shadow, to which the closing below would bridge the object.

A voxel of the volume above the board survives only if it projects onto a non-``BOARD`` pixel in
nearly all the views where it is in the image (tolerant visual-hull carving, :mod:`.hull`); each
view's non-``BOARD`` region is first closed morphologically, because object surface that matches the
print (cream on paper, dark on black) shows up as bites into it and would carve true voxels. The
closing leaves open the board seen through a hole in the object (:func:`close_candidate`). The hull's
surface is rendered back into every frame and the pixels that the frame itself shows to be board, in a
band along the hull's outline, are removed, which gives pixel-sharp outlines against the board; the
unrefuted AMBIGUOUS pixels are removed at any depth when nothing inside the object passes for a
shadow (:func:`object_shadow_like`), and so is the table that matches its prediction from the other
views (:func:`table_sure_board`: the cap of the hull above a mug's rim, which no view carves). The
sheet's outline, where neither model holds, is no evidence (:func:`quiet_outline`); the board on the
print's pattern, where the frame reproduces it, is trimmed at any depth (:func:`print_sure_board`),
and the lit board the band did not reach by trims from the new outline (:func:`retrim_explained`);
thin spurs that the trim leaves of the hull's overshoot go (:func:`drop_spurs`); the outline pixels
that are, pixel by pixel, the lit board or the paper in shadow are peeled (:func:`peel_board_outline`;
the windowed shadow test fails next to the object), on the print tones the object does not pass for
(:func:`object_print_likeness`), and, on the tones it does pass for in shadow, those that are the
print in shadow, neutral and unlike the object's mean colour inside them (:func:`peel_unlike_shadow`),
and the outline pixels the object covers less than half go
(:func:`refine_edge_coverage`). Where the
mask lies over what is not modelled (walls, far table: no view can carve the hull there), GrabCut
decides by colour (:func:`refine_off_model`). Last, the masks vote on each other: each is cut to the
silhouette of the tolerant visual hull of all of them (:func:`consensus_hull`), except where it
differs from the board. Then what lies over the black print brighter than the lit print can look
(neither the print nor a shadow on it: :func:`bright_over_print`) in a colour the object shows is its
surface, and joins the mask with the pixels in the object's colours between them (:func:`bridge_to`):
a pale body's edge beyond a strip of it that passes for the paper in shadow. Optionally GrabCut
refines the whole outline (``refine="grabcut"``).

Limit: where the object's surface and the board behind it look the same pixel for pixel, no frame
shows the outline there, and the mask follows what the other views carved. A white mug's rim over
the white paper (both 245-255 in every channel, clipped: synthetic ``thin`` seeds 1 and 3) is lost by
its thickness, 3-4 px at 640 px width, in the frames where it lies over the paper, and the hull's own
outline there is no better (3 px over to 4 px short). Those frames were 19 of the 50 boxes more than
2 px off in ``benchmarks/label_quality.py`` at 150 frames (5 objects x seeds 0-4, 3750 frames); a
dark surface over the black print is the same case (dark seed 1, 4 frames: the hull right, the trim
takes the frame's word for it). Taking the paper near the clip (predicted within 5 grey levels of 255,
seen within 10) for no evidence does not help: as UNKNOWN (no vote, no trim) it kept the rim in 6 of
thin seed 3's 14 frames at 150 frames, but the paper seen through the mug's handle is then neither
carved nor trimmed (thin seed 1, 40 frames: IoU median 0.9822 -> 0.9793, p5 0.9658 -> 0.9528, the
hole filled: 340-820 px more in 7 frames); as no vote in the carving only, the same loss and no box
gained (thin seeds 1 and 3 at 40 frames: 1 and 4 boxes over 2 px either way).

Conventions: world = board frame (OpenCV's, mm; z into the table, so the object is at z < 0);
``cam_from_board`` (4, 4) mm; OpenCV pinhole ``K`` (3, 3); images (H, W, 3) uint8 RGB.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from nerfpose.capture.board import BoardSpec, board_image
from nerfpose.errors import InputError
from nerfpose.labeling.board.photometry import (  # noqa: F401  (predict_board, fit_photometry: used by tests)
    Photometry,
    _basis,
    board_outline_mm,
    fit_photometry,
    predict_board,
    reflectance_envelope,
)
from nerfpose.labeling.hull import HullGrid, HullProjector, carve, intersect_hulls, visual_hull
from nerfpose.labeling.resample import grow_to_colour_edges, resize_rgb, upsample_mask, working_size

# the board's prediction and its photometric model: the staged method's, the same code
from nerfpose.metrics import mask_iou

log = logging.getLogger(__name__)

BOARD, UNKNOWN, DIFFERENT, AMBIGUOUS = 0, 1, 2, 3

#: The stages :func:`label_board` reports to its ``trace`` callback, in the order they run (a stage
#: its settings turn off is not reported): the hull's silhouette, then the frame's mask after each step
#: that changes it; ``consensus_hull`` is the silhouette the consensus cuts each mask to (the masks'
#: own hull), not a mask; ``final`` is the returned mask, at the frame's size.
TRACE_STAGES = ("hull", "trim", "retrim", "off_model", "spurs", "peel_outline", "peel_unlike_shadow",
                "edge_coverage", "colour_peel", "consensus_hull", "consensus", "bright", "wide_peel", "grow",
                "grabcut", "final")


@dataclass
class BoardConfig:
    """Settings of the board method (lengths in mm, pixels of the frame).

    Attributes:
        px_per_mm: resolution of the predicted board texture.
        supersample: the board is warped at this many samples per pixel side, then area-averaged.
        work_width: frames wider than this (px) are labelled at this width (aspect kept, area-averaged,
            intrinsics scaled) and the masks brought back to the frame's size along its colour edges
            (:func:`nerfpose.labeling.resample.upsample_mask`): the pixel sizes below were set and
            measured at 640 px width, and the work grows with the pixel count (None: every frame at
            its own size). 24 frames at 1920 x 1080, seed 0, IoU median / p5, box error max (px at
            1920), frames within 2 px: box 0.9955 / 0.9868, 19 px, 79 %; blob 0.9956 / 0.9939, 10 px,
            96 %; thin 0.9944 / 0.9850, 7 px, 79 % (labelled at 640 x 360: 2 px at 1920 is 0.67 px
            there); 2.1-2.4 s per frame. Labelled at full size (an older version of the method):
            50-71 s per frame, box 0.9947 / 0.9743, 37 px; blob 0.9778 / 0.9370, 43 px.
        diff_rel: a pixel differs from the board when some channel is off by more than this fraction
            of the local black-to-white contrast (or than ``diff_sigma`` noise sigmas, whichever is larger).
        diff_sigma: noise sigmas (estimated per frame) for the same test.
        shadow_range: darkening factors (sRGB) accepted as the board in shadow.
        shadow_window: side (px) of the window in which a shadow must reproduce the board pattern.
        chroma_rel: a lit-board match is refused where the residual's hue departs from neutral by
            more than this fraction of the contrast, over a window (see :func:`tinted`; 0: off).
        chroma_sigmas: ... or by more than this many robust spreads of the board's own window means.
        shadow_chroma: the same test for the shadows on uniform print (white paper, black squares):
            a match is refused where the window mean of the residual to the darkened prediction
            departs in hue from the frame's shadow-like pixels' median (their own light's colour) by
            more than ``chroma_rel`` of the darkened contrast or ``chroma_sigmas`` of their spread (a
            cream base over the paper in its own shadow, 10-15 grey levels short in blue, is not the
            paper in shadow; see :func:`tinted`). The spread is measured over those pixels, so a
            surface that covers most of them is not told apart. Whether the object passes for a
            shadow (``weak_trim_max_fraction``, ``tone_gate_fraction``) is still measured without it:
            the per-pixel shadow tests those gates protect have no hue term (cylinder s3 with the
            gates measured with it: the top's white ring trimmed at any depth, f5 IoU 0.9935 ->
            0.9445). 40 frames x 25 rows (seeds 0-4), against the code without it: the mug's IoU
            median +0.0033..+0.0081 per row (thin s3 0.9769 -> 0.9849), all rows' median 0.9926 /
            0.9934 (seeds 0-2 / 3-4, were 0.9922 / 0.9932), p5 0.9768 / 0.9773 (0.9755 / 0.9737),
            boxes over 2 px 4 / 6 (4 / 8); no other row's median down by more than 0.0002.
        edge_tolerance_px: the lit board's prediction tolerates a pose error of this many pixels at
            the print's edges (<= 0.5: :func:`reflectance_envelope`; larger: the 3 x 3 min / max).
        shadow_edges: also explain as board the pixels along a shadow's outline, between the lit
            board and the shadow (see :func:`shadow_edge`).
        min_shadow_px: a frame's shadow level is measured only on at least this many pixels.
        shadow_min_ref_px, shadow_max_spread: a frame whose own shadow level rests on fewer pixels,
            or whose relative spread is larger, takes the level (ratio to the lit gain) of the
            ``shadow_prior_frames`` frames nearest in the sequence that measure it well (see
            :func:`classify_pixels`).
        max_height_mm: height of the carving volume above the board (None: the board's longer side).
        footprint_margin_mm: how far beyond the board's outline (incl. its white margin) the object may reach.
        tolerance: fraction of the views seeing a voxel that may call it board without carving it.
        min_views: voxels seen by fewer views are carved.
        min_image_frac: ... and voxels inside fewer than this fraction of the carving views' images
            (see :func:`nerfpose.labeling.hull.carve_points`): with 150 frames (80 carving views) the
            voxels near the cameras' path, each in the few images that look past it at the object,
            made a ring larger than the object, and the hull kept a piece of it (box seed 4: every
            mask empty, IoU 0; 40 frames, or 38 of the 150, were right).
        max_hull_gap_mm: a hull whose lowest voxel lies more than this (mm) above the board is not
            the object, which rests on it: warned, and every frame flagged ``hull_off_board`` (None:
            no check); e.g. the ring near the cameras' path, were ``min_image_frac`` 0.
        max_carve_views: at most this many views (spread over the sequence) carve the hull.
        n_voxels: voxels of the fine hull grid.
        base_cut_mm: the hull's lowest layer of this height is replaced by the section above it
            extruded down to the board (see :func:`extrude_base`).
        refine: "none" or "grabcut" (GrabCut on the outline band, seeded by the result).
        min_component_px: specks smaller than this (px) are dropped from a mask.
        open_px: board pixels are kept only where a disc of this diameter (px) of them fits (opening).
        close_px: before carving, each view's candidate (non-board) region is closed with a disc of this
            diameter (px at 640 px image width; scaled with the width): object surface that matches
            the print (cream on paper, dark on black) shows as bites and holes in the candidate, which
            would otherwise carve true voxels (0: off).
        open_holes: the closing leaves open the print seen through a hole in the object (a mug's
            handle; see :func:`close_candidate`).
        table: also classify the table around the sheet (the plane z = 0 beyond the board), by
            predicting it from ``table_partners`` other views warped onto the plane
            (:mod:`.plane`): where the prediction matches within ``table_thr`` grey levels it is BOARD
            (evidence of empty space), elsewhere DIFFERENT; so that low views, in which a tall object
            stands against the table, vote there. Not predicted (sky, walls): UNKNOWN, no vote.
        table_reach_mm: how far beyond the sheet the table is modelled (None: twice the volume height).
        trim_band_px: the back-projected hull loses only the board pixels within this distance (px at
            640 px width, scaled) of its outline (see :func:`trim_to_board`; None: every board pixel
            that reaches the outline). Ambiguous pixels (see :func:`classify_pixels`) that the plane
            prediction did not refute are trimmed as board.
        trim_table_deep: the table pixels that match their prediction from other views (with
            ``table``) are trimmed at any depth, not only in the band (see :func:`table_sure_board`).
        outline_band_px: the DIFFERENT pixels within this distance (px) of the sheet's outline are
            UNKNOWN, and the band is left out of the candidate's closing (see :func:`quiet_outline`; 0: off).
        spur_px: parts of a mask narrower than this (px at 640 px width, scaled) where the projected
            hull is wider go (see :func:`drop_spurs`; <= 1: off).
        edge_coverage, edge_min_contrast: outline pixels that the object covers less than half go,
            where object and board differ by this many grey levels (see :func:`refine_edge_coverage`).
        trim_weak_deep, weak_trim_max_fraction: with ``resolve_ambiguous``, when no more than this
            fraction of the object's surface passes for a shadow on the print (AMBIGUOUS deep inside
            the first hull's silhouettes, :func:`object_shadow_like`), the AMBIGUOUS pixels that the
            plane prediction did not refute are trimmed at any depth, not only in the band (see
            :func:`trim_to_board`): they are shadow, not object (the shadow under an overhang, which no
            view carves; blob: 0.0000-0.0004; dark, cylinder, box, thin: 0.0043-0.037).
        resolve_ambiguous: with ``table``, decide the AMBIGUOUS pixels by the plane prediction from
            other views (nearest in the sequence, at least 25 degrees away), where a first hull does
            not hide the plane in them, and carve again: refuted: UNKNOWN (no vote); confirmed or not
            predicted: weak board (see ``weak_tolerance``). Off (or without ``table``): AMBIGUOUS
            counts as BOARD.
        weak_tolerance: with ``resolve_ambiguous``, the AMBIGUOUS pixels that the plane prediction
            did not refute are weak evidence of board: the hull is the intersection of one carved
            with them as no vote (and left out of the closing) at ``tolerance``, and one carved with
            them as board at this (larger) tolerance, so they carve a voxel only when more than this
            fraction of the views seeing it agree (a shadow next to the object is in shadow in many
            views; a dark surface over its own shadow looks so in a few). None: they count as board.
        refine_off_model: decide by colour (GrabCut, :func:`refine_off_model`) the mask pixels over what
            is not modelled (UNKNOWN: walls, far table), where the hull cannot be carved.
        off_model_band_px: the background band (px at 640 px width, scaled) around the mask for that.
        trim_print_deep: the board pixels on the print's pattern where the frame reproduces it (a
            ``shadow_window`` window with a print edge, mostly explained as lit or shadowed board on
            both tones) are trimmed at any depth, not only in the band (see :func:`print_sure_board`):
            an object surface does not reproduce the pattern, and the hull overshoots by more than
            the band under an overhang (blob s1 f12: the bottom 8 px low).
        retrim_passes: after the trim, up to this many more trims (each in the band of the outline
            the previous one left) of the board pixels explained as lit or shadowed board, not as a
            shadow on uniform print, on the print tones the object does not pass for (see
            ``tone_gate_fraction``, :func:`retrim_explained`; 0: off): the lit board the first band
            did not reach (box s2 f20: the left edge 7 px out; on a cream mug's paper it ate into the
            mug, thin s0 IoU p5 0.9727 -> 0.9687).
        peel_px: the mask's outline pixels on the paper that the frame explains pixel by pixel as lit
            board or as the paper in shadow at the frame's shadow level are peeled, up to this many
            layers, before the coverage test (see :func:`peel_board_outline`; 0: off): the windowed
            shadow test fails within half a window of the object, so the shadowed paper along the
            contact stays in the mask (blob, dark: box error median 2 -> 1 px).
        peel_dark_print: the peel's shadow test works on the black print too when nothing inside
            the object passes for a shadow on the print (``weak_trim_max_fraction``,
            :func:`object_shadow_like`); else on the paper only (a dark surface over the black print
            is what its shadow looks like: peeled there too, dark s1 p5 IoU 0.9641 -> 0.9589, box s2
            0.9835 -> 0.9763; blob s0 box max 5 -> 3 px).
        unlike_shadow_px: where that gate (or ``tone_gate_fraction``) keeps the shadow test off a print
            tone, the outline pixels that are that tone in shadow, neutral (hue within
            ``unlike_shadow_hue`` grey levels) and unlike the mean colour of the object inside them
            within ``unlike_shadow_radius_px`` (by more than ``unlike_shadow_sigmas`` noise sigmas
            summed over channels) are peeled all the same, up to this many layers (see
            :func:`peel_unlike_shadow`; 0: off): the strip of shadowed black print a dark object or a
            box's shaded face stands in. 40 frames x 5 objects, held-out seeds 3-4: boxes over 2 px 16
            -> 8 of 400 (box s4 4 -> 1, dark s4 4 -> 0, box s3 1 -> 0; max 12 -> 9), IoU median
            0.9931 -> 0.9932, p5 0.9718 -> 0.9737 (box s4 0.9715 -> 0.9813, box s3 0.9777 -> 0.9884,
            dark s4 0.9871 -> 0.9918); seeds 0-2 (the tuned rows): median 0.9922 =, p5 0.9759 ->
            0.9755, the same 4 over. 3 layers: 11 over of the 400, the tuned rows as with 6.
        tone_gate_fraction: the retrim and the peel leave alone a print tone that more than this
            fraction of the object's surface passes for (deep inside the hull's silhouettes, see
            :func:`object_print_likeness`): as the lit print (retrim, the peel's lit test), as a
            shadow on it (the peel's shadow test). Lit paper: blob 0.0014-0.0018, dark 0, thin (a
            cream mug) 0.014-0.018, box (a white face) 0.027; shadowed paper: blob, dark 0-0.0002,
            thin 0.12-0.16, box 0.04-0.05.
        colour_gate: where the tone gate leaves a tone alone, the board the frame explains as lit or
            shadowed board in a colour the object does not show in that frame (see
            :func:`object_colour_likeness`) is trimmed at any depth, retrimmed and peeled all the same
            (box s1 f20: 8 px of lit paper beside the box's red face, the tone gate closed by its white
            face; the left edge 3 -> 0 px out, IoU 0.9689 -> 0.9779).
        colour_gate_bin, colour_gate_fraction: the object's colour histogram's bin (grey levels per
            channel) and the fraction of its pixels that a colour's bin and its 26 neighbours must hold.
        colour_gate_ring_px, colour_gate_ratio: and at least this fraction of what they hold of the
            ring this wide (px at 640 px width) around the hull's silhouette.
        colour_peel_layers: last, up to this many outline layers whose colour is the background's
            next to them rather than the object's are peeled (see :func:`peel_colour_strips`; 0: off):
            the strips of contact shadow, far table and sheet edge the models leave (40 frames x 15
            rows: boxes within 2 px 91.6 % -> 96.2 % of the frames, p95 <= 2 px in 4 -> 11 rows; IoU
            median -0.0003..+0.0023, p5 -0.0035..+0.0037).
        colour_peel_radius_px, colour_peel_inner_px: how far (px at 640 px width) the background's and
            the object's reference colours are looked for around an outline pixel.
        colour_peel_ratio, colour_peel_max_dist: a pixel goes when its distance to the background's
            nearest colour is below this fraction of its distance to the object's, and below this many
            grey levels (sum over R, G, B).
        colour_peel_alien_max_dist: with ``colour_gate``, an outline pixel in a colour the object does
            not show goes when its distance to the background's nearest colour is below this, whatever
            the mask holds inside it (a strip of textured table 3-5 px thick).
        colour_peel_hue_weight: the peel's colour distance counts the difference in hue (less its
            channel mean) this many times on top of the plain one: the navy end of the box's apex is
            within 20 grey levels of the black print in shadow, but not of its hue (0: the plain one).
        consensus_misses: last, each mask is cut to what the frames' masks allow together (see
            :func:`consensus_hull`: their visual hull, where a voxel may fall outside this many
            of them; None: off): the strips of paper, shadow or table one frame took for the object.
            With ``colour_gate``, the pixels that differ from the board in a colour the object shows
            (:func:`object_colour_likeness` about the mask) stay: the frame's own evidence (an edge of
            the object that a few other frames lose over the print).
        consensus_miss_frac: ... or this fraction of the voting masks (at most ``max_carve_views``,
            rounded down) where that is more: 2 of 40, 4 of 80. A part of the object that passes for
            the board over a stretch of the sequence is lost in more neighbouring masks the denser
            the frames. 150 frames (80 voting), 6 rows (box s2, thin s1, thin s3, blob s2, dark s1,
            cylinder s0), 2 misses -> 4: IoU median +0.0003 .. +0.0011 on five, -0.0003 on the
            cylinder; p5 -0.0031 (thin s1) .. +0.0015; boxes over 2 px 38 -> 32 of 900 (box s2
            10 -> 5). Below 60 voting masks it is ``consensus_misses`` and nothing changes.
        consensus_own_px: ... that frame's own evidence stays only within this distance (px at 640 px
            width) of what the consensus allows (None: anywhere): paper in the object's penumbra can
            be as grey as its shaded side, and the silhouette of the others tells them apart (40 frames
            x 15 rows: boxes over 2 px 10 -> 7 of 600; IoU median 0.9909, p5 0.9734 -> 0.9731).
        consensus_slack_px: the masks are widened by this much (px at 640 px width) before they vote.
        consensus_voxels: voxels of that hull's grid.
        consensus_fill_px: ... and the pixels within this distance (px at 640 px width) of the mask that
            the hull allows (deeper than the slack) and that differ from the board are added (what a
            peel took of the object in a colour like the background's; 0: off). The whole step, 40
            frames x 15 rows: boxes within 2 px 96.8 % -> 98.0 % of the frames (19 -> 12 over), IoU
            median 0.9887 -> 0.9909, p5 0.9705 -> 0.9721; 34 s per 40 frames at 8 M voxels (one core).
        consensus_tip_px, consensus_tip_max_px, consensus_tip_hue: ... but a part of the mask the cut
            removes within ``consensus_tip_px`` (px at 640 px width) of what the hull allows, of at
            most ``consensus_tip_max_px`` pixels (at 640 px width, scaled with the area), that does not
            differ from the board and whose mean colour differs in hue from the background around it by
            ``consensus_tip_hue`` grey levels or more, stays (:func:`keep_tips`; 0 px: off). The hull
            of masks cuts a corner's tip: the tip is thin in every view, and a few views that lose it
            carve it (box s2 f37: 8 of the views lose the apex by 1.4-7.5 px; the hull allows it 4 px
            short). 40 frames x 15 rows: boxes over 2 px 6 -> 5 of 600 (box s2 f37 top+4 -> +2), IoU
            median 0.9909, p5 0.9731 unchanged; 465 pixels kept in 133 frames, 73 % of them the object's.
        bright_print_frac: after the consensus, the pixels over the black print (1 px or more from its
            edges) brighter than the lit print by more than this fraction of the print-paper contrast,
            that differ from the board in a colour the object shows, are the object's surface (neither
            the print nor a shadow on it: a shadow darkens), and are added with the pixels in the
            object's colours that join them to the mask (see :func:`bright_over_print`,
            :func:`bridge_to`; None: off): a pale body's edge over the print, beyond a strip of it that
            passes for the paper in shadow (40 frames x 15 rows, on the kept masks: boxes over 2 px
            12 -> 10, IoU p5 0.9721 -> 0.9734).
        bright_print_px: ... within this distance (px at 640 px width) of the mask.
        wide_peel_layers, wide_peel_gap_px, wide_peel_radius_px, wide_peel_inner_px, wide_peel_ratio,
            wide_peel_max_dist: last, the colour peel (:func:`peel_colour_strips`) again, up to this
            many layers, its references ``wide_peel_gap_px`` (px at 640 px width) away on both sides
            of the outline (the background's within ``wide_peel_radius_px``, the object's within
            ``wide_peel_inner_px``), a pixel going below a stricter ratio and distance (0 layers:
            off). The first peel's 2 px gap makes a strip 2-3 px thick its own inner reference (box
            s1 f0: 3 columns of the black print in the box's shadow beside its red face, left edge
            3 px out); this one reaches past it. 40 frames x 15 rows, on the kept masks: boxes over
            2 px 5 -> 4 of 600 (box s1 f0 left-3 -> -0), IoU median 0.9909 -> 0.9910, p5 0.9731 ->
            0.9730; 855 pixels peeled in 229 frames, 86 % of them not the object's.
        grow_px, grow_eps: after that, the outline grows out to the colour edge it stopped short of,
            up to this far (px at 640 px width; 0: off), by a guided filter of the mask with this
            regulariser (:func:`nerfpose.labeling.resample.grow_to_colour_edges`). 40 frames x 15
            rows: IoU median 0.9910 -> 0.9922, p5 0.9730 -> 0.9755, min 0.9379 -> 0.9435, every row's
            median up; 21 k pixels added, 83 % of them the object's; the same 4 boxes over 2 px.
    """

    px_per_mm: float = 4.0
    supersample: int = 3
    work_width: int | None = 640
    diff_rel: float = 0.10
    diff_sigma: float = 4.0
    shadow_range: tuple[float, float] = (0.30, 0.93)
    shadow_window: int = 5
    shadow_edges: bool = True
    chroma_rel: float = 0.03
    chroma_sigmas: float = 4.0
    shadow_chroma: bool = True
    edge_tolerance_px: float = 0.5
    max_height_mm: float | None = None
    footprint_margin_mm: float = 0.0
    tolerance: float = 0.08
    min_views: int = 3
    min_image_frac: float = 0.5
    max_hull_gap_mm: float | None = 20.0
    max_carve_views: int = 80
    n_voxels: int = 1_500_000
    refine: str = "none"
    min_shadow_px: int = 30
    shadow_min_ref_px: int = 200
    shadow_max_spread: float = 0.08
    shadow_prior_frames: int = 4
    base_cut_mm: float = 3.0
    min_component_px: int = 20
    open_px: int = 5
    close_px: int = 21
    open_holes: bool = True
    weak_tolerance: float | None = 0.25
    table: bool = True
    table_thr: float = 16.0
    table_partners: int = 6
    table_reach_mm: float | None = None
    trim_band_px: float | None = 6.0
    trim_weak_deep: bool = True
    trim_table_deep: bool = True
    outline_band_px: int = 2
    spur_px: int = 5
    edge_coverage: bool = True
    edge_min_contrast: float = 20.0
    weak_trim_max_fraction: float = 0.002
    resolve_ambiguous: bool = True
    refine_off_model: bool = True
    off_model_band_px: float = 10.0
    trim_print_deep: bool = True
    retrim_passes: int = 3
    peel_px: int = 3
    peel_dark_print: bool = True
    unlike_shadow_px: int = 6
    unlike_shadow_radius_px: float = 6.0
    unlike_shadow_hue: float = 10.0
    unlike_shadow_sigmas: float = 2.5
    tone_gate_fraction: float = 0.005
    colour_gate: bool = True
    colour_gate_bin: int = 16
    colour_gate_fraction: float = 0.002
    colour_gate_ring_px: float = 10.0
    colour_gate_ratio: float = 0.1
    colour_peel_layers: int = 5
    colour_peel_radius_px: float = 4.0
    colour_peel_inner_px: float = 6.0
    colour_peel_ratio: float = 0.5
    colour_peel_max_dist: float = 20.0
    colour_peel_alien_max_dist: float = 40.0
    colour_peel_hue_weight: float = 0.5
    consensus_misses: int | None = 2
    consensus_miss_frac: float = 0.05
    consensus_own_px: float | None = 1.0
    consensus_slack_px: float = 1.0
    consensus_voxels: int = 8_000_000
    consensus_fill_px: float = 3.0
    consensus_tip_px: float = 2.0
    consensus_tip_max_px: int = 12
    consensus_tip_hue: float = 10.0
    bright_print_frac: float | None = 0.33
    bright_print_px: float = 6.0
    wide_peel_layers: int = 3
    wide_peel_gap_px: float = 4.0
    wide_peel_radius_px: float = 4.0
    wide_peel_inner_px: float = 8.0
    wide_peel_ratio: float = 0.35
    wide_peel_max_dist: float = 15.0
    grow_px: float = 3.0
    grow_eps: float = 1e-3


# --------------------------------------------------------------------------------------------------
# Prediction of the board


# --------------------------------------------------------------------------------------------------
# Photometric fit


# --------------------------------------------------------------------------------------------------
# Pixel classes


def tinted(img: np.ndarray, lo: np.ndarray, hi: np.ndarray, A: np.ndarray, sigma: np.ndarray,
           cfg: BoardConfig, lit: np.ndarray | None = None, refl: np.ndarray | None = None,
           centred: bool = False) -> np.ndarray:
    """Pixels (H, W) bool whose colour departs from the lit board's in hue, consistently over a
    ``cfg.shadow_window`` window: the print is neutral, so the residual to the prediction of a lit
    board pixel is about the same in every channel (exposure and shading errors are common to them),
    while a coloured surface that is close to the print in every channel (dark green on black) is
    off in one channel more than in the others.

    Args:
        img: (H, W, 3) float32 frame; lo, hi: (H, W, 3) the prediction's one-pixel envelope; A: (H, W, 3)
            the photometric gain; sigma: (3,) noise sigmas (grey levels).
        lit: (H, W) bool, the pixels that match the lit board in every channel: only they enter the
            window means (the object's own colours next to the board would tint it).
        refl: (H, W) the predicted reflectance: the spread is then measured separately on dark and
            on bright print.
        centred: the hue is measured from the median window mean over the ``lit`` pixels (per tone)
            rather than from neutral: for a shadow, lit by a light of another colour than the one
            the photometric fit saw.
    Returns:
        where the window's mean residual, less its channel mean, exceeds ``cfg.chroma_rel`` of the
        black-to-white contrast in some channel, or ``cfg.chroma_sigmas`` times the robust spread of
        that window mean over the ``lit`` pixels (mostly board: how far the neutral print's window
        means scatter in this frame); without ``lit``, two noise sigmas. The window mean's own spread,
        not the per-pixel noise sigma, is the scale: averaging the window removes most of the noise
        (a cream surface on white paper, 9 grey levels off in blue, passes a 2-sigma test at sigma 7).
    """
    import cv2

    d = img - np.clip(img, lo, hi)  # signed residual beyond the envelope
    d = d - d.mean(-1, keepdims=True)
    ksz = (cfg.shadow_window, cfg.shadow_window)
    if lit is None:
        dm = cv2.blur(d, ksz)
        floor = 2.0 * np.asarray(sigma, np.float32)[None, None, :]
    else:
        w = lit.astype(np.float32)
        dm = cv2.blur(d * w[..., None], ksz) / np.maximum(cv2.blur(w, ksz), 1e-3)[..., None]
        # the spread by print tone (the model fits black print less well than white paper)
        tones = [np.ones(lit.shape, bool)] if refl is None else [refl < 0.5, refl >= 0.5]
        floor = np.zeros(dm.shape, np.float32)
        rng = np.random.default_rng(0)
        for tone in tones:
            sample = dm[lit & tone]
            if len(sample) > 20000:
                sample = sample[rng.choice(len(sample), 20000, replace=False)]
            if len(sample) >= 50:
                med = np.median(sample, axis=0)
                f = cfg.chroma_sigmas * 1.4826 * np.median(np.abs(sample - med), axis=0)
                if centred:
                    dm[tone] -= med
            else:
                f = 2.0 * np.asarray(sigma, np.float32)
            floor[tone] = f
    thr = np.maximum(cfg.chroma_rel * A, floor)
    return np.any(np.abs(dm) > thr, axis=-1)


def shadow_edge(img: np.ndarray, pred: np.ndarray, lo: np.ndarray, hi: np.ndarray, A: np.ndarray,
                sig: np.ndarray, lit: np.ndarray, shadowed: np.ndarray, cfg: BoardConfig,
                s_exp: np.ndarray | None = None) -> np.ndarray:
    """The board at a shadow's outline (H, W) bool: pixels between the lit board and its shadow.

    The windowed shadow test of :func:`classify_pixels` fails within half a window of a shadow's
    outline (the window mixes lit and shadowed board, so its darkening factor fits neither), which
    leaves a thin line of DIFFERENT pixels around every shadow; the hull's closing then bridges the
    object to that line and fills the board between them (a skirt over the shadow). Such a pixel is
    the board darkened by a factor of its own, the same in every channel, between the shadow's and 1
    (partly shadowed), and it lies within half a window of both the lit board and the shadow.

    Args:
        img: (H, W, 3) float32 frame; pred, lo, hi: (H, W, 3) the lit board's prediction and its
            one-pixel envelope; A: (H, W, 3) the photometric gain; sig: (1, 1, 3) noise sigmas.
        lit, shadowed: (H, W) bool pixels already explained as lit board and as board in shadow.
        s_exp: (H, W) the frame's shadow darkening factor (None: the lower end of ``shadow_range``).
    """
    import cv2

    num = (img * pred).sum(-1)
    s_px = num / np.maximum((pred * pred).sum(-1), 1e-6)
    sp = s_px[..., None]
    e = np.maximum(np.maximum(img - sp * hi, sp * lo - img), 0.0)
    ok = np.all(e <= cfg.diff_rel * 0.8 * sp * A + 3.0 * sig, axis=-1)
    floor = cfg.shadow_range[0] if s_exp is None else 0.9 * s_exp
    ok &= (s_px >= floor) & (s_px <= 1.0 + cfg.diff_rel) & ~lit & ~shadowed
    r = cfg.shadow_window // 2 + 1
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    near_lit = cv2.dilate(lit.astype(np.uint8), k) > 0
    near_sh = cv2.dilate(shadowed.astype(np.uint8), k) > 0
    return ok & near_lit & near_sh


def classify_pixels(rgb: np.ndarray, refl: np.ndarray, cov: np.ndarray, cfg: BoardConfig,
                    seed: int = 0, maps: dict | None = None,
                    shadow_prior: tuple[float, float] | None = None) -> tuple[np.ndarray, dict]:
    """Classes (H, W) uint8 of one frame, and numbers for the report.

    BOARD, UNKNOWN, DIFFERENT as in the module docstring, and AMBIGUOUS: explained only as a shadow on
    uniform print (white paper or a black square) at this frame's shadow level, which a surface that
    happens to look like shadowed print (a dark object over a black square) also is; :func:`label_board`
    decides these pixels by the plane prediction from other views (a shadow lies on the plane).

    ``maps``: when given, receives (H, W) bool maps ``print_dark`` and ``print_light`` (the print's
    two tones away from its edges) and ``explained`` (board explained as lit or shadowed board), by
    which :func:`close_candidate` tells the board seen through a hole from a surface that matches one
    print tone by chance.

    The shadow level is measured where a shadow reproduces the print's pattern; ``shadow_prior``
    (ratio of the shadow level to the lit gain, relative spread), measured in other frames, replaces
    it where that rests on fewer than ``cfg.shadow_min_ref_px`` pixels or spreads more than
    ``cfg.shadow_max_spread`` (in a top view the object hides most of its shadow, and the few
    pattern-matching pixels left, penumbra and object, give a level that accepts almost any dark
    surface). The report's ``shadow_own`` is this frame's own [ratio, spread, pixels].
    """
    import cv2

    H, W = refl.shape
    img = rgb.astype(np.float32)
    sheet = cov > 0.999
    # the sheet, one pixel in from its outline
    inner = cv2.erode(sheet.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    k3 = np.ones((3, 3), np.uint8)
    rmin = cv2.erode(refl, k3)
    rmax = cv2.dilate(refl, k3)
    flat = inner & (rmax - rmin < 0.05)
    ph = fit_photometry(rgb, refl, flat, seed=seed)
    if cfg.edge_tolerance_px <= 0.5:
        rmin, rmax = reflectance_envelope(refl, cfg.edge_tolerance_px)
    cls = np.full((H, W), UNKNOWN, np.uint8)
    if ph is None:
        return cls, {"board_fit": False}
    A, C = ph.maps(W, H)
    A = np.maximum(A, 1.0)
    lo = A * rmin[..., None] + C
    hi = A * rmax[..., None] + C
    lo_lit = np.minimum(lo, 255.0)  # the camera clips: paper predicted above 255 is seen at 255
    res = np.maximum(np.maximum(img - hi, lo_lit - img), 0.0)
    thr = np.maximum(cfg.diff_rel * A, cfg.diff_sigma * ph.sigma[None, None, :].astype(np.float32))
    lit = inner & np.all(res <= thr, axis=-1)
    if cfg.chroma_rel > 0:
        lit &= ~tinted(img, lo_lit, hi, A, ph.sigma, cfg, lit, cv2.blur(refl, (cfg.shadow_window,) * 2))

    # the board in shadow: obs = s * prediction over a small window, the same s in every channel
    pred = A * refl[..., None] + C
    ksz = (cfg.shadow_window, cfg.shadow_window)
    op = cv2.boxFilter((img * pred).sum(-1), -1, ksz, normalize=False)
    pp = cv2.boxFilter((pred * pred).sum(-1), -1, ksz, normalize=False)
    s_hat = op / np.maximum(pp, 1e-6)
    mean_b = cv2.blur(refl, ksz)
    std_b = np.sqrt(np.maximum(cv2.blur(refl * refl, ksz) - mean_b ** 2, 0))
    textured = std_b > 0.2
    white = (mean_b > 0.85) & ~textured
    black = (mean_b < 0.15) & ~textured
    # per pixel: every channel close to the window's darkening of the prediction (noise-aware)
    sig = ph.sigma[None, None, :].astype(np.float32)
    sh = s_hat[..., None]
    e = np.maximum(np.maximum(img - sh * hi, sh * lo - img), 0.0)  # with the edge tolerance
    px_ok = np.all(e <= cfg.diff_rel * 0.8 * s_hat[..., None] * A + 3.0 * sig, axis=-1)
    # and most of the window so (a shadow reproduces the board pattern around the pixel)
    win_ok = cv2.blur(px_ok.astype(np.float32), ksz) >= 0.8
    s_lo, s_hi = cfg.shadow_range
    in_range = (s_hat >= s_lo) & (s_hat <= s_hi)
    shadow_like = inner & ~lit & in_range & px_ok & win_ok
    strong = shadow_like & textured  # the shadow reproduces the print's pattern: strong evidence
    weak = shadow_like & white & ~textured
    dark_on_black = inner & ~lit & black & (s_hat <= s_hi) & px_ok
    if cfg.shadow_chroma and cfg.chroma_rel > 0 and (weak | dark_on_black).any():
        # a shadow darkens every channel alike: a surface that matches the print in shadow in every
        # channel but departs from it in hue over the window (a cream base on the paper in its own
        # shadow) is not one
        off = tinted(img, sh * lo, sh * hi, np.maximum(sh, 1e-3) * A, ph.sigma, cfg, strong | weak | dark_on_black,
                     cv2.blur(refl, ksz), centred=True)
        refused = (weak | dark_on_black) & off
        weak = weak & ~off
        dark_on_black = dark_on_black & ~off
    else:
        refused = None
    # Shadows on uniform print (white paper, black squares): only where the darkening matches this
    # frame's shadow level, measured where a shadow reproduces the pattern (the shadowed board is lit
    # by the ambient light alone, so s * A is about constant). A surface that merely looks like the
    # paper somewhat darkened (cream, grey) is not taken for it; a match stays AMBIGUOUS (a dark
    # object over a black square looks the same).
    s_level = None
    shadow = strong
    ref = strong if int(strong.sum()) >= cfg.min_shadow_px else strong | weak
    Am = A.mean(-1)
    own = None  # this frame's shadow level: (ratio to the lit gain, relative spread, pixels)
    if int(ref.sum()) >= cfg.min_shadow_px:
        q = s_hat[ref] * Am[ref]
        lvl = float(np.median(q))
        own = (lvl / float(np.median(Am[ref])),
               max(float(1.4826 * np.median(np.abs(q - lvl))) / lvl, 0.03), int(ref.sum()))
    level_from = None
    if own is not None and own[2] >= cfg.shadow_min_ref_px and own[1] <= cfg.shadow_max_spread:
        level_from, (ratio, spread) = "frame", own[:2]
    elif shadow_prior is not None:
        # too little shadow seen (a top view: the object hides its own), or a mixture (penumbra, the
        # object): the level measured in other frames (the ambient share of the light changes slowly)
        level_from, (ratio, spread) = "prior", shadow_prior
    elif own is not None:
        level_from, (ratio, spread) = "frame", own[:2]
    if level_from is not None:
        s_level = ratio * float(np.median(Am[ref] if level_from == "frame" else Am[inner]))
        s_exp = s_level / Am
        level_ok = np.abs(s_hat - s_exp) <= np.maximum(3.0 * spread, 0.06) * s_exp
        ambiguous = (weak | dark_on_black) & level_ok
    else:
        ambiguous = np.zeros_like(strong)
    pen = np.zeros_like(lit)
    if cfg.shadow_edges:
        pen = shadow_edge(img, pred, lo, hi, A, sig, lit, shadow | ambiguous, cfg,
                          None if s_level is None else s_level / A.mean(-1)) & inner
    if pen.any():
        # next to an ambiguous shadow only, the edge is as ambiguous as the shadow
        r = cfg.shadow_window // 2 + 1
        kr = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        ambiguous = ambiguous | (pen & ~(cv2.dilate(shadow.astype(np.uint8), kr) > 0))
    cls[inner] = DIFFERENT
    board = lit | shadow | ambiguous | pen
    if cfg.open_px > 1:
        # the board is a large connected surface: specks that match it (object texture that happens
        # to look like the print) are not board
        kk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (cfg.open_px, cfg.open_px))
        board = cv2.morphologyEx(board.astype(np.uint8), cv2.MORPH_OPEN, kk) > 0
    cls[board] = BOARD
    cls[board & ambiguous] = AMBIGUOUS
    cls[dark_on_black & ~board] = UNKNOWN
    if maps is not None:
        maps["photometry"] = ph  # for the coverage test at the final outline (refine_edge_coverage)
        # the print away from its edges (at an edge the one-pixel tolerance accepts any grey between
        # black and white), by tone, and where the frame explains it as board
        maps["print_dark"] = flat & (refl < 0.5)
        maps["print_light"] = flat & (refl >= 0.5)
        maps["explained"] = board & (lit | shadow)
        # AMBIGUOUS as it would be without the shadows' hue test (for the gates that protect the
        # per-pixel shadow tests, which have no hue term: label_board), specks opened away alike
        any_hue = cls == AMBIGUOUS
        if refused is not None and level_from is not None and (refused & level_ok).any():
            amb_all = ambiguous | (refused & level_ok)
            board_all = lit | shadow | amb_all | pen
            if cfg.open_px > 1:
                board_all = cv2.morphologyEx(board_all.astype(np.uint8), cv2.MORPH_OPEN, kk) > 0
            any_hue = board_all & amb_all
        maps["ambiguous_any_hue"] = any_hue
        maps["shadow_level"] = s_level  # (for peel_board_outline; None: not measured)
    return cls, {"board_fit": True, "noise_sigma": [round(float(x), 2) for x in ph.sigma],
                 "board_px": int(inner.sum()), "shadow_px": int(shadow.sum()),
                 "ambiguous_px": int((board & ambiguous).sum()),
                 "shadow_level": None if s_level is None else round(s_level, 2),
                 "shadow_level_from": level_from,
                 "shadow_own": None if own is None else [round(own[0], 4), round(own[1], 4), own[2]]}


# --------------------------------------------------------------------------------------------------
# The method


@dataclass
class BoardLabels:
    """Result of :func:`label_board`: per-frame masks and what the report needs. ``flags`` per frame:
    ``object_leaves_image`` (part of the hull projects outside the image), ``board_not_seen`` (no
    board fit), ``hull_off_board`` (the hull floats above the board, see
    ``BoardConfig.max_hull_gap_mm``), ``empty``."""

    masks: dict[int, np.ndarray]
    consistency: dict[int, float]
    flags: dict[int, list[str]]
    extra: dict[int, dict] = field(default_factory=dict)
    hull: HullGrid | None = None


def extrude_base(hull: HullGrid, cut_mm: float) -> HullGrid:
    """Replace the hull's lowest ``cut_mm`` (just above the board, z in (-cut_mm, 0]) by the
    cross-section at z = -cut_mm extruded down to the board.

    A shadow lies on the board in every view, so carving cannot remove a thin layer above it; the
    object's own base is, near the board, close to its cross-section slightly higher up.
    """
    z = hull.origin[2] + hull.voxel_mm * np.arange(hull.field.shape[2])
    below = np.flatnonzero(z <= -cut_mm)
    if len(below) == 0 or len(below) == len(z):
        return hull
    kc = int(below.max())  # the layer at (or just above) the cut, counting up from -hmax
    f = hull.field.copy()
    f[:, :, kc + 1:] = f[:, :, kc:kc + 1]
    return HullGrid(f, hull.origin, hull.voxel_mm, hull.n_views)


def trim_to_board(proj: np.ndarray, board_px: np.ndarray, band_px: float | None = None,
                  sure_px: np.ndarray | None = None) -> np.ndarray:
    """The projected hull ``proj`` (H, W) bool minus the pixels this frame shows to be board, where
    those reach the hull's outline (enclosed board-like specks inside the object are its texture).

    With ``band_px``, only board pixels within that distance (px) of the hull's outline are removed:
    the hull, consistent across views, places the outline to a few pixels; deeper board-like bites
    are object surface that happens to look like the print (cream on paper, dark on black). The
    ``sure_px`` (H, W) bool board pixels (known not to be the object's: the shadow-like pixels when
    nothing in the object looks like them, see :func:`object_shadow_like`) are removed at any depth,
    where board pixels connect them to the outline: the hull overshoots by more than the band where no
    view can carve it (the board in shadow under an overhang, seen in the low views only).
    """
    import cv2

    if band_px is not None and proj.any():
        d_in = cv2.distanceTransform(proj.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        near = d_in <= band_px
        if sure_px is not None:
            near = near | sure_px
        board_px = board_px & near
    region = (board_px | ~proj).astype(np.uint8)
    n, lab = cv2.connectedComponents(region, connectivity=4)
    outside = np.zeros(n, bool)
    outside[np.unique(lab[~proj])] = True
    outside[0] = False
    return proj & ~outside[lab]


def table_classes(get, im_ids: list[int], Ks: dict, cam_from_board: dict, spec: BoardSpec, width: int,
                  height: int, sheets: dict[int, np.ndarray], reach_mm: float, cfg: BoardConfig, wrap,
                  extra_px: dict[int, np.ndarray] | None = None, fit_px: dict[int, np.ndarray] | None = None,
                  exclude: dict[int, np.ndarray] | None = None, nearest_in_time: bool = False):
    """Per frame (in ``im_ids`` order): classes (H, W) uint8 of the table pixels around the sheet, and
    where the table was predicted (H, W) bool (off the sheet, within ``reach_mm`` of its outline, seen
    by at least 3 of the partner views). The table is the plane z = 0: each frame's table is predicted
    by the median of ``cfg.table_partners`` other frames warped onto it (:func:`.plane.predict_from_others`).

    ``extra_px``: per frame, (H, W) bool pixels on the sheet to classify the same way (e.g. shadows
    that cannot be told from a dark object by the frame alone); ``fit_px``: per frame, (H, W) bool
    pixels known to be on the plane (the lit board) on which the partners' photometric gains are
    fitted as well as on the table; ``exclude``: per frame, (H, W) bool pixels of that frame not to use
    when it predicts the others (where it shows the object). ``reach_mm`` None: no table, only
    ``extra_px``. ``nearest_in_time``: the partners are the frames nearest in the sequence among those
    at least 25 degrees away in viewing direction (the light, and so the shadows, change slowly), rather
    than views spread over all directions."""
    import cv2

    from nerfpose.labeling.plane import (
        pick_partners,
        plane_points,
        plane_residual,
        predict_from_others,
        to_linear,
    )

    x0, y0, x1, y1 = board_outline_mm(spec)
    C = np.stack([-cam_from_board[i][:3, :3].T @ cam_from_board[i][:3, 3] for i in im_ids])
    ctr = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.0])
    dirs = (C - ctr) / np.maximum(np.linalg.norm(C - ctr, axis=1, keepdims=True), 1e-9)
    k3 = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (cfg.open_px, cfg.open_px))
    out = []
    for k, im in enumerate(wrap(im_ids, desc="table prediction")):
        xy, hit = plane_points(Ks[im], cam_from_board[im], width, height)
        if reach_mm is None:
            near = np.zeros((height, width), bool)
        else:
            near = hit & (xy[..., 0] > x0 - reach_mm) & (xy[..., 0] < x1 + reach_mm) \
                & (xy[..., 1] > y0 - reach_mm) & (xy[..., 1] < y1 + reach_mm) & ~sheets[im]
        fit = near.copy()
        if fit_px is not None and fit_px.get(im) is not None:
            fit |= fit_px[im] & hit
        if extra_px is not None and extra_px.get(im) is not None:
            near |= extra_px[im] & hit
        cls = np.full((height, width), UNKNOWN, np.uint8)
        if not near.any() or fit.sum() < 100:
            out.append((cls, np.zeros((height, width), bool)))
            continue
        rgb = get(im)
        if nearest_in_time:
            order = np.argsort(np.abs(np.arange(len(im_ids)) - k), kind="stable")
            far = dirs[order] @ dirs[k] <= np.cos(np.radians(25.0))
            part = [int(p) for p in order[far][: cfg.table_partners]]
        else:
            part = pick_partners(dirs, k, cfg.table_partners, 25.0)
        others = [(get(im_ids[p]), Ks[im_ids[p]], cam_from_board[im_ids[p]]) for p in part]
        ex = None if exclude is None else [exclude.get(im_ids[p]) for p in part]
        pred, cnt = predict_from_others(to_linear(rgb), xy, near | fit, others, exclude=ex, min_valid=3,
                                        seed=int(im), fit_mask=fit)
        ok = near & (cnt >= 3)
        e = plane_residual(rgb, pred, ok)
        board = ok & (e < cfg.table_thr)
        if cfg.open_px > 1:
            board = cv2.morphologyEx(board.astype(np.uint8), cv2.MORPH_OPEN, k3) > 0
        cls[ok] = DIFFERENT
        cls[board] = BOARD
        out.append((cls, ok))
    return out


def shadow_priors(im_ids: list[int], extra: dict[int, dict], cfg: BoardConfig
                  ) -> dict[int, tuple[float, float]]:
    """For each frame whose own shadow level (``extra[im]["shadow_own"]`` from :func:`classify_pixels`)
    is missing or poorly measured (fewer than ``cfg.shadow_min_ref_px`` pixels, or relative spread
    above ``cfg.shadow_max_spread``): (ratio, spread), the medians over the
    ``cfg.shadow_prior_frames`` frames nearest in the sequence that measure it well. Frames without
    such neighbours are left out."""
    good = []
    for k, im in enumerate(im_ids):
        own = extra[im].get("shadow_own")
        if own is not None and own[2] >= cfg.shadow_min_ref_px and own[1] <= cfg.shadow_max_spread:
            good.append((k, own[0], own[1]))
    if not good:
        return {}
    pos = np.array([g[0] for g in good])
    measured = set(pos.tolist())
    out = {}
    for k, im in enumerate(im_ids):
        if not extra[im].get("board_fit") or k in measured:
            continue
        near = np.argsort(np.abs(pos - k), kind="stable")[: max(cfg.shadow_prior_frames, 1)]
        out[im] = (float(np.median([good[j][1] for j in near])), float(np.median([good[j][2] for j in near])))
    return out


def object_shadow_like(silhouettes: dict[int, np.ndarray], ambiguous: dict[int, np.ndarray],
                       sheets: dict[int, np.ndarray], depth_px: float) -> float:
    """The fraction of the object's surface, over the sheet, that passes for a shadow on the print:
    AMBIGUOUS pixels (``ambiguous`` (H, W) bool per frame) among the sheet pixels deeper than
    ``depth_px`` inside the hull's silhouette (``silhouettes`` (H, W) bool per frame), pooled over the
    frames. There, away from the outline, the pixels are the object's; 0 when none is that deep."""
    import cv2

    n_in = n_amb = 0
    for im, sil in silhouettes.items():
        if not sil.any():
            continue
        inner = cv2.distanceTransform(sil.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) > depth_px
        inner &= sheets[im]
        n_in += int(inner.sum())
        n_amb += int((inner & ambiguous[im]).sum())
    return n_amb / n_in if n_in else 0.0


def _spread(ids: list[int], n: int) -> list[int]:
    if len(ids) <= n:
        return list(ids)
    idx = np.unique(np.round(np.linspace(0, len(ids) - 1, n)).astype(int))
    return [ids[i] for i in idx]


def _close(mask: np.ndarray, diameter_px: int) -> np.ndarray:
    """Morphological closing of ``mask`` (H, W) bool with a disc of ``diameter_px`` (<= 1: unchanged)."""
    import cv2

    if diameter_px <= 1 or not mask.any():
        return mask
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (int(diameter_px), int(diameter_px)))
    return cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, k) > 0


def close_candidate(cand: np.ndarray, diameter_px: int, exclude: np.ndarray | None = None,
                    print_maps: dict | None = None, different: np.ndarray | None = None,
                    min_tone_px: int = 10, min_board: float = 0.9, seal_px: int = 7) -> np.ndarray:
    """The candidate (non-board) region (H, W) bool of a view, closed with a disc of ``diameter_px``,
    except over the print seen through a hole in the object.

    The closing bridges the bites that object surface matching one print tone leaves in the
    candidate; it would as well fill the board seen through a hole in the object (a mug's handle),
    which the hull could then never carve. A region enclosed by ``different`` (H, W) bool (the pixels
    that differ from the board, default ``cand``; a connected part of the rest that neither touches
    the image border nor is the largest) is the board seen through a hole when it reproduces the
    print: in each print tone (away from the print's edges) at least ``min_tone_px`` of its pixels
    are explained as lit or shadowed board, and ``min_board`` of them are board (a surface that
    matches one tone by chance does not match the other). Its board pixels then stay open. The
    enclosure is first closed with a disc of ``seal_px`` (gaps of a few pixels do not open it). Bites, which reach the board around
    the object, are closed whatever they hold.

    Args:
        print_maps: (H, W) bool maps ``print_dark``, ``print_light`` (the print's two tones, away
            from its edges) and ``explained`` (board pixels explained as lit or shadowed board),
            as :func:`classify_pixels` gives them; None: plain closing.
        exclude: pixels left out of the closing (added back as they were).
    """
    import cv2

    base = cand if exclude is None else cand & ~exclude
    closed = _close(base, diameter_px) | cand
    if print_maps is None or not (print_maps["explained"] & ~cand).any():
        return closed
    # gaps of a few pixels in the enclosure (a print edge under the handle's outline, which the
    # one-pixel tolerance explains) do not open the hole to the board around
    diff = _close(cand if different is None else different, seal_px)
    n, lab = cv2.connectedComponents((~diff).astype(np.uint8), connectivity=4)
    if n <= 2:
        return closed
    outer = np.zeros(n, bool)
    outer[np.unique(np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]]))] = True
    area = np.bincount(lab.ravel(), minlength=n)
    area[0] = 0
    outer[int(np.argmax(area))] = True
    hole = ~outer
    hole[0] = False
    ex = print_maps["explained"] & ~cand
    for tone in (print_maps["print_dark"], print_maps["print_light"]):
        n_t = np.bincount(lab[tone], minlength=n)
        n_b = np.bincount(lab[tone & ~cand], minlength=n)
        n_e = np.bincount(lab[tone & ex], minlength=n)
        hole &= (n_e >= min_tone_px) & (n_b >= min_board * n_t)
    if not hole.any():
        return closed
    opened = cv2.dilate(hole[lab].astype(np.uint8), np.ones((seal_px, seal_px), np.uint8)) > 0  # and its rim
    return closed & ~(opened & ~cand)


def _clean(mask: np.ndarray, min_px: int) -> np.ndarray:
    import cv2

    if not mask.any() or min_px <= 0:
        return mask
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_px
    return keep[lab]


def _carve_board(classes: dict, sheets: dict, carve_ids: list[int], Ks: dict, cam_from_board: dict,
                 spec: BoardSpec, cfg: BoardConfig, px_scale: float, no_close: dict | None = None,
                 tolerance: float | None = None, grid: HullGrid | None = None,
                 print_maps: dict | None = None) -> HullGrid:
    """The tolerant visual hull of the non-board regions of ``carve_ids`` (UNKNOWN pixels: no vote).

    ``no_close``: per frame, (H, W) bool pixels (UNKNOWN: no vote) left out of the closing of the
    candidate region, so that the closing does not bridge the object to them. ``tolerance``: instead
    of ``cfg.tolerance``. ``grid``: carve on that hull's voxel grid (one pass, every part kept).
    ``print_maps``: per frame, the maps of :func:`classify_pixels` by which the closing leaves the
    board seen through holes open (see :func:`close_candidate`).
    """
    close_px = int(round(cfg.close_px * px_scale)) | 1 if cfg.close_px > 1 else 0

    def cand(im):
        c = classes[im] != BOARD
        ex = None if no_close is None else no_close.get(im)
        pm = None if print_maps is None else print_maps.get(im)
        return close_candidate(c, close_px, ex, pm, different=classes[im] == DIFFERENT)

    masks = np.stack([cand(im) for im in carve_ids])
    valid = np.stack([sheets[im] & (classes[im] != UNKNOWN) for im in carve_ids])
    KK = np.stack([Ks[im] for im in carve_ids])
    TT = np.stack([cam_from_board[im] for im in carve_ids])
    x0, y0, x1, y1 = board_outline_mm(spec)
    mg = cfg.footprint_margin_mm
    hmax = cfg.max_height_mm if cfg.max_height_mm is not None else float(max(spec.size_mm))
    lo = np.array([x0 - mg, y0 - mg, -hmax])
    hi = np.array([x1 + mg, y1 + mg, 0.0])
    tol = cfg.tolerance if tolerance is None else tolerance
    if grid is not None:
        g_lo = grid.origin - 0.5 * grid.voxel_mm
        g_hi = g_lo + (np.array(grid.field.shape) - 0.5) * grid.voxel_mm
        hull = carve(masks, KK, TT, g_lo, g_hi, grid.voxel_mm, tolerance=tol, min_views=cfg.min_views, valid=valid,
                     min_image_frac=cfg.min_image_frac)
    else:
        hull = visual_hull(masks, KK, TT, lo, hi, n_voxels=cfg.n_voxels, tolerance=tol,
                           min_views=cfg.min_views, valid=valid, min_image_frac=cfg.min_image_frac)
    if cfg.base_cut_mm > 0:
        hull = extrude_base(hull, cfg.base_cut_mm)
    return hull


def refine_off_model(rgb: np.ndarray, mask: np.ndarray, cls: np.ndarray, band_px: float, iters: int = 3,
                     min_fraction: float = 0.02) -> np.ndarray:
    """Decide by colour (GrabCut) the part of ``mask`` (H, W) bool that this frame cannot check.

    Where the mask lies over the board or the predicted table, the frame itself says object or not;
    where it lies over what is not modelled (``cls`` UNKNOWN: walls, far table), only the hull does,
    and the hull is too large there when no view could carve it (above a tall object seen against
    the wall). Those pixels are "probably object", the checked ones "surely", the rest of the image
    within ``band_px`` (px) of the mask "probably background", farther "surely"; GrabCut's colour
    models then decide the uncertain pixels. Masks with less than ``min_fraction`` unchecked are
    returned unchanged. ``rgb`` (H, W, 3) uint8 RGB; ``cls`` (H, W) uint8 classes.
    """
    import cv2

    unk = mask & (cls == UNKNOWN)
    if not mask.any() or unk.sum() < min_fraction * mask.sum():
        return mask
    H, W = mask.shape
    b = int(np.ceil(band_px))
    ys, xs = np.nonzero(mask)
    y0, y1 = max(ys.min() - 2 * b, 0), min(ys.max() + 2 * b + 1, H)
    x0, x1 = max(xs.min() - 2 * b, 0), min(xs.max() + 2 * b + 1, W)
    m = mask[y0:y1, x0:x1]
    near = cv2.dilate(m.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * b + 1, 2 * b + 1))) > 0
    gc = np.full(m.shape, cv2.GC_BGD, np.uint8)
    gc[near & ~m] = cv2.GC_PR_BGD
    gc[m] = cv2.GC_FGD
    gc[unk[y0:y1, x0:x1]] = cv2.GC_PR_FGD
    img = np.ascontiguousarray(rgb[y0:y1, x0:x1, ::-1])
    from nerfpose.labeling.grabcut import run_grabcut

    out = mask.copy()
    out[y0:y1, x0:x1] = run_grabcut(img, gc, iters) & m
    return out


def table_sure_board(table_cls: np.ndarray, pred_ok: np.ndarray, sheet: np.ndarray) -> np.ndarray:
    """The table pixels (H, W) bool that match their prediction from the other views (``table_cls``
    BOARD where ``pred_ok``, off the ``sheet``; see :func:`table_classes`): board that
    :func:`trim_to_board` removes at any depth (``sure_px``).

    The trim band protects object surface that looks like the print (cream on paper, dark on
    black: a uniform tone, matched pixel by pixel); the table's prediction is the same plane point
    seen by other views, and the object there would have to reproduce what they see. Where the
    visual hull overshoots the object by more than the band, no view can carve it: the cap above a
    mug's rim, seen from above in every view but the lowest (thin f10: 18 px above the rim, the
    table behind it), which only the frame's own evidence removes."""
    return pred_ok & ~sheet & (table_cls == BOARD)


def quiet_outline(cls: np.ndarray, outline: np.ndarray, radius_px: int) -> np.ndarray:
    """The band (H, W) bool within ``radius_px`` of the sheet's ``outline`` pixels (H, W) bool; its
    DIFFERENT pixels in ``cls`` (H, W) uint8 become UNKNOWN (in place).

    Along the outline neither the sheet's model nor the table's holds (the paper's edge, a pose
    error of a pixel), and a line of DIFFERENT pixels follows it on both sides. That line is no
    evidence of the object: it must not vote, and the candidate's closing must not bridge the object
    to it (leave the band out of the closing: a wedge of the hull, up to 10 px beyond the object,
    where its silhouette crosses the outline, and a spur of the mask along the line)."""
    import cv2

    r = int(radius_px)
    if r <= 0 or not outline.any():
        return np.zeros(outline.shape, bool)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    band = cv2.dilate(outline.astype(np.uint8), disc) > 0
    cls[band & (cls == DIFFERENT)] = UNKNOWN
    return band


def drop_spurs(mask: np.ndarray, proj: np.ndarray, width_px: int = 5) -> np.ndarray:
    """``mask`` (H, W) bool less its parts narrower than ``width_px`` (px, odd) where the projected
    hull ``proj`` (H, W) bool is not that narrow.

    The trim removes the board around the object; what it leaves of the hull's overshoot are lines
    of pixels that fit neither the board nor its shadow: a print edge or a shadow's outline in a
    contact shadow, the sheet's edge (1-2 px wide, up to 9 px long; dark s1 f8: the bottom 9 px
    low). A thin part of the object is thin in the hull too and stays; one narrower than
    ``width_px`` whose hull is ``width_px`` or wider (a wire, 2 px at 640 px width, under a hull
    that overshoots it) goes too.
    """
    import cv2

    if not mask.any() or width_px <= 1:
        return mask
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (int(width_px), int(width_px)))
    om = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, k) > 0
    op = cv2.morphologyEx(proj.astype(np.uint8), cv2.MORPH_OPEN, k) > 0
    cand = mask & ~om & op
    if not cand.any():
        return mask
    # a candidate that joins two parts of the rest (the root of a thin part, where the body's hull
    # is thick) is a bridge, not a spur: it stays
    n_c, lab_c = cv2.connectedComponents(cand.astype(np.uint8), connectivity=8)
    _n_r, lab_r = cv2.connectedComponents((mask & ~cand).astype(np.uint8), connectivity=8)
    near = cv2.dilate(lab_c.astype(np.uint16), np.ones((3, 3), np.uint8))  # (label ties: rare)
    touch = (near > 0) & (lab_r > 0)
    pairs = np.unique(np.stack([near[touch], lab_r[touch]], 1), axis=0)
    n_parts = np.bincount(pairs[:, 0], minlength=n_c) if len(pairs) else np.zeros(n_c, np.int64)
    drop = n_parts <= 1
    drop[0] = False
    return mask & ~drop[lab_c]


def hull_gap_mm(hull: HullGrid) -> float | None:
    """How far (mm) the hull's lowest occupied voxel lies above the board plane z = 0 (the board
    frame's z points into the board: up is negative z); 0 where it reaches the plane, None when the
    hull is empty."""
    b = hull.bounds()
    return None if b is None else max(float(-b[1][2]), 0.0)


def consensus_hull(masks: dict[int, np.ndarray], Ks: dict, cam_from_board: dict, lo: np.ndarray, hi: np.ndarray,
                   misses: int = 2, slack_px: int = 1, n_voxels: int = 8_000_000,
                   miss_frac: float = 0.0) -> HullProjector | None:
    """What the frames' masks allow together: the visual hull of the masks themselves, to render into
    each frame (``.mask(K, cam_from_board, width, height)``).

    Each mask is first widened by ``slack_px`` (px); a voxel survives when it falls outside at most
    ``misses`` of the masks that see it, or ``miss_frac`` of the masks that vote where that is more
    (fewer where fewer frames see it). A bite out of a few masks
    (object taken for the board) therefore carves nobody, while a strip that one frame took for the
    object (paper, shadow, table next to it), and that the frames seeing past it leave out, falls
    outside that frame's silhouette of the hull.

    Args:
        masks: {im_id: (H, W) bool} the frames' masks (empty ones give no vote).
        Ks, cam_from_board: {im_id: (3, 3)}, {im_id: (4, 4) mm}.
        lo, hi: (3,) board-frame corners (mm) of the volume the object lies in.
        misses: how many masks may leave a voxel out without carving it.
        slack_px: the masks' widening (px).
        n_voxels: voxels of the fine grid.
        miss_frac: ... or this fraction of the voting masks (rounded down), where that is more: a
            part of the object that passes for the board over a stretch of the sequence is lost in
            as many neighbouring views, more of them the denser the frames.
    Returns:
        the hull's projector, or None where fewer than ``misses + 3`` masks vote (no consensus).
    """
    import cv2

    ids = [im for im in masks if masks[im].any()]
    if len(ids) < misses + 3:
        return None
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * slack_px + 1, 2 * slack_px + 1))
    wide = np.stack([cv2.dilate(masks[im].astype(np.uint8), k) > 0 if slack_px > 0 else masks[im] for im in ids])
    misses = max(int(misses), int(np.floor(miss_frac * len(ids) + 1e-9)))
    hull = visual_hull(wide, np.stack([Ks[im] for im in ids]), np.stack([cam_from_board[im] for im in ids]),
                       lo, hi, n_voxels=n_voxels, max_misses=misses, tolerance=misses / len(ids))
    return HullProjector(hull)


def consensus_cut(mask: np.ndarray, allowed: np.ndarray, different: np.ndarray, slack_px: int,
                  fill_px: int, keep: np.ndarray | None = None, keep_px: int | None = None) -> np.ndarray:
    """``mask`` (H, W) bool cut to ``allowed`` (H, W) bool (:func:`consensus_hull`, widened by
    ``slack_px``) except where ``keep`` (H, W) bool within ``keep_px`` (px; None: anywhere) of
    ``allowed``, and filled, within ``fill_px`` of it, with the ``different`` (H, W) bool pixels that
    ``allowed`` holds deeper than the slack (0: no fill)."""
    import cv2

    def disc(r):
        return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))

    if keep is not None and keep_px is not None:
        keep = keep & (cv2.dilate(allowed.astype(np.uint8), disc(keep_px)) > 0 if keep_px > 0 else allowed)
    m = mask & (allowed if keep is None else allowed | keep)
    if fill_px <= 0 or not m.any():
        return m

    core = cv2.erode(allowed.astype(np.uint8), disc(slack_px)) > 0 if slack_px > 0 else allowed
    near = cv2.dilate(m.astype(np.uint8), disc(fill_px)) > 0
    return m | (core & different & near)


def _hue_sum3(diff: np.ndarray) -> np.ndarray:
    """Three times the hue difference of colour differences ``diff`` (..., 3): the sum over channels of
    |3 d - sum(d)| (integer for integer input; a scaled grey difference has none)."""
    return np.abs(3 * diff - diff.sum(-1, keepdims=True)).sum(-1, dtype=diff.dtype if diff.dtype.kind == "f" else np.int32)


def keep_tips(before: np.ndarray, cut: np.ndarray, allowed: np.ndarray, different: np.ndarray,
              rgb, reach_px: int = 2, max_px: int = 12, min_hue: float = 10.0, ring_px: int = 4) -> np.ndarray:
    """``cut`` (H, W) bool (:func:`consensus_cut` of ``before`` (H, W) bool) with back the small parts
    it removed next to a corner of what the hull allows, where the frame's colours say "object".

    A part is a connected (8) set of ``before & ~cut`` pixels within ``reach_px`` (px) of ``allowed``
    (H, W) bool, of at most ``max_px`` pixels, none of them ``different`` (H, W) bool (a strip that
    differs from the board, a shadow, is what the cut is for); it comes back when its mean colour
    differs in hue from the mean of the pixels outside ``before`` within ``ring_px`` of it by
    ``min_hue`` or more (the sum over channels of |3 d - sum(d)| / 3, d the difference of the two
    means: a scaled colour (a shadow, a darker strip of the same paper or print) has none). Why: a
    corner's tip is thin in every view, so the few views whose masks lose it carve it from the
    hull of the masks (:func:`consensus_hull`), which then allows less than the frame holds there;
    the box's navy apex over the black print is not told from the print by the board model, but by
    its hue. What comes back lies within ``reach_px`` of ``allowed``, so a box edge moves by that at
    most. ``rgb``: (H, W, 3) uint8, or a function returning it (called only when a part qualifies
    by size and place).
    """
    import cv2

    if reach_px <= 0 or max_px <= 0:
        return cut
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * reach_px + 1, 2 * reach_px + 1))
    lost = before & ~cut & (cv2.dilate(allowed.astype(np.uint8), k) > 0)
    if not lost.any():
        return cut
    n, lab, stats, _ = cv2.connectedComponentsWithStats(lost.astype(np.uint8), connectivity=8)
    cand = [i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] <= max_px]
    if not cand:
        return cut
    img = None
    kr = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * ring_px + 1, 2 * ring_px + 1))
    back = np.zeros(n, bool)
    for i in cand:
        x, y, w, h = stats[i, :4]
        y0, y1 = max(y - ring_px, 0), min(y + h + ring_px, lab.shape[0])
        x0, x1 = max(x - ring_px, 0), min(x + w + ring_px, lab.shape[1])
        part = lab[y0:y1, x0:x1] == i
        if different[y0:y1, x0:x1][part].any():
            continue
        ring = (cv2.dilate(part.astype(np.uint8), kr) > 0) & ~before[y0:y1, x0:x1]
        if not ring.any():
            continue
        if img is None:
            img = rgb() if callable(rgb) else rgb
        crop = img[y0:y1, x0:x1].astype(np.float32)
        back[i] = float(_hue_sum3(crop[part].mean(0) - crop[ring].mean(0))) / 3.0 >= min_hue
    if not back.any():
        return cut
    return cut | back[lab]


def bright_over_print(rgb: np.ndarray, refl: np.ndarray, cov: np.ndarray, A: np.ndarray, C: np.ndarray,
                      frac: float, edge_px: int = 1) -> np.ndarray:
    """(H, W) bool: the pixels over the black print, ``edge_px`` (px) or more from its edges (the
    predicted reflectance ``refl`` (H, W) < 0.05 and coverage ``cov`` (H, W) > 0.999 there), whose grey
    level exceeds the lit print's (the :class:`Photometry` offset ``C`` (H, W, 3)) by more than ``frac``
    times the print-paper contrast (its gain ``A`` (H, W, 3)). Neither the print nor a shadow on it
    (a shadow only darkens) looks so: a surface above the board does. ``rgb`` (H, W, 3) uint8."""
    import cv2

    on = (refl < 0.05) & (cov > 0.999)
    if edge_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * edge_px + 1, 2 * edge_px + 1))
        on = cv2.erode(on.astype(np.uint8), k) > 0
    grey = rgb.astype(np.float32).mean(-1)
    return on & (grey > C.mean(-1) + float(frac) * A.mean(-1))


def bridge_to(mask: np.ndarray, anchors: np.ndarray, path: np.ndarray, reach_px: int) -> np.ndarray:
    """``mask`` (H, W) bool with the ``anchors`` (H, W) bool within ``reach_px`` (px) of it that the
    ``path`` (H, W) bool pixels (with the anchors, 8-connected, within that reach) join to it, and the
    path pixels between them and the mask (those a closing of the mask and the anchors by a disc of
    that radius covers)."""
    import cv2

    if reach_px <= 0 or not mask.any() or not anchors.any():
        return mask
    ring = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 3)
    ring = (ring > 0) & (ring <= reach_px)
    if not (anchors & ring).any():
        return mask
    cand = ring & (path | anchors)
    n, lab = cv2.connectedComponents(cand.astype(np.uint8), connectivity=8)
    k1 = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    touch = np.zeros(n, bool)
    touch[np.unique(lab[(cv2.dilate(mask.astype(np.uint8), k1) > 0) & cand])] = True
    anchored = np.zeros(n, bool)
    anchored[np.unique(lab[anchors & ring])] = True
    ok = touch & anchored
    ok[0] = False
    if not ok.any():
        return mask
    joined = ok[lab]
    a = anchors & joined
    kr = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * reach_px + 1, 2 * reach_px + 1))
    closed = cv2.morphologyEx((mask | a).astype(np.uint8), cv2.MORPH_CLOSE, kr) > 0
    return mask | a | (closed & joined)


def print_sure_board(refl: np.ndarray, cov: np.ndarray, board_px: np.ndarray, explained: np.ndarray,
                     window: int = 5, min_explained: float = 0.8, min_tone: float = 0.15) -> np.ndarray:
    """The board pixels (H, W) bool on the print's pattern, where the frame reproduces it: ``board_px``
    (H, W) bool on the sheet (``cov`` (H, W) > 0.999) where, over a ``window`` x ``window`` window,
    the predicted reflectance ``refl`` (H, W) spreads by more than 0.2 (standard deviation: a print
    edge in it), at least ``min_explained`` of the pixels are ``explained`` (H, W) bool (explained as
    lit or shadowed board), and at least ``min_tone`` of them so on each print tone. Board that
    :func:`trim_to_board` removes at any depth (``sure_px``).

    The trim band protects object surface that looks like one print tone (cream on paper, dark on
    black); the pattern itself, both tones and their edge in place, no surface reproduces. Where the
    hull overshoots by more than the band (the board in shadow under an overhang, which only the
    low views see: blob s1 f12, the bottom 8 px low), that board is then trimmed all the same. The
    window's test matters: at a print edge the half-pixel tolerance takes any grey between black and
    white for the lit board, and on the edge pixels alone a cream mug was trimmed along the print's
    lines, deep into its body (thin s1: IoU p5 0.955 -> 0.908)."""
    import cv2

    ksz = (int(window), int(window))
    mb = cv2.blur(refl, ksz)
    sb = np.sqrt(np.maximum(cv2.blur(refl * refl, ksz) - mb * mb, 0.0))
    f_all = cv2.blur(explained.astype(np.float32), ksz)
    f_dark = cv2.blur((explained & (refl < 0.5)).astype(np.float32), ksz)
    f_light = cv2.blur((explained & (refl >= 0.5)).astype(np.float32), ksz)
    return (board_px & (sb > 0.2) & (cov > 0.999) & (f_all >= min_explained) & (f_dark >= min_tone)
            & (f_light >= min_tone))


def object_print_likeness(silhouettes: dict[int, np.ndarray], tones: dict[int, tuple], looks: dict[int, np.ndarray],
                          depth_px: float) -> tuple[float, float]:
    """The fraction of the object's surface that passes for the print, per print tone (dark, light):
    among the pixels of each tone (``tones``: per frame the (H, W) bool maps of the dark and the
    light print away from its edges) deeper than ``depth_px`` inside the hull's silhouette
    (``silhouettes`` (H, W) bool per frame), those in ``looks`` (H, W) bool per frame (e.g. explained
    as lit board, or AMBIGUOUS), pooled over the frames. There, away from the outline, the pixels are
    the object's (as in :func:`object_shadow_like`); a tone with no such pixel gives 0."""
    import cv2

    n = np.zeros((2, 2))
    for im, sil in silhouettes.items():
        if not sil.any() or tones.get(im) is None or looks.get(im) is None or tones[im][0] is None:
            continue
        deep = cv2.distanceTransform(sil.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) > depth_px
        for t in (0, 1):
            z = deep & tones[im][t]
            n[t, 0] += int(z.sum())
            n[t, 1] += int((z & looks[im]).sum())
    return tuple(float(n[t, 1] / n[t, 0]) if n[t, 0] else 0.0 for t in (0, 1))


def object_colour_likeness(rgb: np.ndarray, sil: np.ndarray, cls: np.ndarray, deep_px: float,
                           bin_size: int = 16, min_fraction: float = 0.002, min_count: int = 3,
                           ring_px: float = 10.0, min_ratio: float = 0.1) -> np.ndarray:
    """(H, W) bool: the pixels whose colour the object shows in this frame.

    The object's colours are those of the hull's silhouette ``sil`` (H, W) bool deeper than
    ``deep_px`` (object, whatever it looks like) and of its pixels the board's and the table's
    models call DIFFERENT (``cls`` (H, W) uint8, the classes of :func:`classify_pixels`) 2 px in or
    deeper (the object's outline where it stands out: a cream rim over the black print). A colour is
    the object's when, in a histogram of ``bin_size`` grey levels per channel, its bin and the 26
    around it hold at least ``min_fraction`` of those pixels (and ``min_count``), and at least
    ``min_ratio`` times the fraction they hold of the pixels outside the silhouette within
    ``ring_px`` of it: a strip of the background inside the silhouette (the hull's overshoot,
    DIFFERENT where the table's model fails) is a far larger part of what lies around the
    silhouette than of what lies in it. Board that the
    frame explains as board in a colour the object does not show is no object surface that passes
    for the print: the trims and the peel take it whatever the print tone gate says
    (``BoardConfig.colour_gate``). ``rgb`` (H, W, 3) uint8."""
    import cv2

    like = np.zeros(sil.shape, bool)
    if not sil.any():
        return like
    d = cv2.distanceTransform(sil.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    ref = sil & ((d > deep_px) | ((cls == DIFFERENT) & (d > 2.0)))
    n = int(ref.sum())
    if n == 0:
        return like
    nb = 256 // int(bin_size) + (256 % int(bin_size) > 0)
    q = (rgb.astype(np.int32) // int(bin_size))
    idx = (q[..., 0] * nb + q[..., 1]) * nb + q[..., 2]

    def near(px: np.ndarray) -> np.ndarray:  # per bin, the pixels in it and in its 26 neighbours
        hp = np.pad(np.bincount(idx[px], minlength=nb ** 3).reshape(nb, nb, nb), 1)
        return sum(hp[1 + a:nb + 1 + a, 1 + b:nb + 1 + b, 1 + c:nb + 1 + c]
                   for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1))

    near_in = near(ref)
    ok = near_in >= max(int(min_count), float(min_fraction) * n)
    if ring_px > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * int(round(ring_px)) + 1,) * 2)
        ring = (cv2.dilate(sil.astype(np.uint8), k) > 0) & ~sil
        n_out = int(ring.sum())
        if n_out:
            ok &= near_in / n >= float(min_ratio) * near(ring) / n_out
    return ok.reshape(-1)[idx]


def retrim_explained(mask: np.ndarray, explained: np.ndarray, band_px: float | None, passes: int,
                     min_px: int = 0) -> np.ndarray:
    """``mask`` (H, W) bool trimmed again, up to ``passes`` times, of the ``explained`` (H, W) bool
    board pixels (explained as lit or shadowed board, not only as a shadow on uniform print) within
    ``band_px`` of the outline the previous pass left (see :func:`trim_to_board`).

    The first trim reaches ``band_px`` into the hull's silhouette; where the hull overshoots the
    object by more (box s2 f20: the lit black print 13 px deep beside the box, its left edge 7 px
    out), the board the band did not reach stays. The trims that follow measure the band from the
    new outline. The ambiguous shadow pixels (:func:`classify_pixels`), which a dark surface over
    the black print also is, are left to the first trim: followed by further trims they eat into a
    dark object (dark s1 f34: 300 object pixels more lost)."""
    m = mask
    for _ in range(max(int(passes), 0)):
        m2 = _clean(trim_to_board(m, explained, band_px), min_px)
        if np.array_equal(m2, m):
            break
        m = m2
    return m


def _shadow_tolerance(s: np.ndarray, A: np.ndarray, sig: np.ndarray, cfg: BoardConfig) -> np.ndarray:
    """Per-channel tolerance (H, W, 3) of a pixel against the board darkened by the factor ``s`` (H, W):
    ``cfg.diff_rel`` of the darkened contrast, less a fifth, plus 3 noise sigmas ``sig`` (1, 1, 3)."""
    return cfg.diff_rel * 0.8 * s[..., None] * A + 3.0 * sig


def peel_board_outline(rgb: np.ndarray, mask: np.ndarray, pred: np.ndarray, A: np.ndarray, sigma: np.ndarray,
                       shadow_level: float | None, usable: np.ndarray, cfg: BoardConfig, layers: int = 3,
                       usable_shadow: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``mask`` (H, W) bool less its outline layers (up to ``layers``) that the frame explains pixel by
    pixel as board, and the peeled pixels (H, W) bool.

    :func:`classify_pixels` tests the board in shadow over a window; within half a window of the
    object the window holds object pixels and the test fails, so a line of DIFFERENT pixels, 1-3 px
    wide, follows the object where it meets its shadow, and the board's opening removes the strips of
    shadow narrower than its disc between the object and the lit board; the trim keeps them, and
    without board pixels around them the coverage test (:func:`refine_edge_coverage`) cannot decide
    the outline (blob, dark: the bottom edge 1-2 px low in most frames). Here an outline pixel (a
    4-neighbour outside the mask) goes when, on its own, it is the lit board (``pred`` (H, W, 3), every
    channel within ``cfg.diff_rel`` of the contrast or ``cfg.diff_sigma`` noise sigmas) or the board
    darkened by one factor in every channel, within 10 % of the frame's shadow level
    (``shadow_level``, grey levels, as a factor of the gain ``A`` (H, W, 3); None: the lit test only).
    The lit test applies on the ``usable`` (H, W) bool pixels, the shadow test on ``usable_shadow``
    (default ``usable``): :func:`label_board` leaves out the print tones the object itself passes
    for (:func:`object_print_likeness`; a cream mug is lit paper, and in its shading paper in shadow:
    thin s0 IoU p5 0.9727 -> 0.9650 without that), and the black print in shadow unless nothing in the
    object passes for a shadow (a dark surface over the black print is what its shadow looks like:
    dark s1 p5 IoU 0.9641 -> 0.9589). The pixels mixing object and board match neither and stay for
    the coverage test, to which the peeled pixels are board. ``sigma`` (3,) noise sigmas; ``rgb``
    (H, W, 3) uint8."""
    peeled = np.zeros(mask.shape, bool)
    if layers <= 0 or not mask.any():
        return mask, peeled
    usable_shadow = usable if usable_shadow is None else usable_shadow
    import cv2

    img = rgb.astype(np.float32)
    sig = np.asarray(sigma, np.float32)[None, None, :]
    lit = np.all(np.abs(img - pred) <= np.maximum(cfg.diff_rel * A, cfg.diff_sigma * sig), axis=-1)
    ok = lit & usable
    if shadow_level is not None:
        s_exp = float(shadow_level) / np.maximum(A.mean(-1), 1e-6)
        s_px = (img * pred).sum(-1) / np.maximum((pred * pred).sum(-1), 1e-6)
        e = np.abs(img - s_px[..., None] * pred)
        shadow = np.all(e <= _shadow_tolerance(s_px, A, sig, cfg), axis=-1)
        shadow &= np.abs(s_px - s_exp) <= 0.1 * s_exp
        ok |= shadow & usable_shadow
    if not ok.any():
        return mask, peeled
    cross = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)
    m = mask.copy()
    for _ in range(int(layers)):
        drop = m & ok & (cv2.dilate((~m).astype(np.uint8), cross) > 0)
        if not drop.any():
            break
        m &= ~drop
        peeled |= drop
    return m, peeled


def peel_unlike_shadow(rgb: np.ndarray, mask: np.ndarray, pred: np.ndarray, A: np.ndarray, sigma: np.ndarray,
                       shadow_level: float, gated: np.ndarray, cfg: BoardConfig, layers: int = 6,
                       radius_px: float = 6.0, depth_px: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """``mask`` (H, W) bool less its outline layers (up to ``layers``) that are the print in shadow where
    :func:`peel_board_outline` does not test for it (``gated`` (H, W) bool; :func:`label_board` passes
    the complement of where that peel's shadow test applies: the print tones the object passes for in
    shadow, and the sheet's outline and beyond), when they are also unlike the object beside them; and
    the peeled pixels.

    The tone gate is right on the whole (a dark surface over the black print is what its shadow looks
    like) but leaves the strip of shadowed print the object stands in: 3-7 px below a dark blob or a
    box whose shaded face passes for the black print in shadow, which the colour peel cannot take
    either once it is thicker than its reference gap (dark s4 f7, f8, f17, f18 bottom +3..+4; box s4
    f39 bottom +7; box s4 f15 left +12, the shadow beside its grey face). An outline pixel (a
    4-neighbour outside the mask) goes when
    - it is the board darkened to the frame's shadow level (``shadow_level`` grey levels, as a factor
      of the gain ``A`` (H, W, 3)): every channel within :func:`peel_board_outline`'s tolerance of
      ``s * pred`` (``pred`` (H, W, 3) the lit board), and neutral as the print is (the hue of the
      difference, :func:`_hue_sum3` / 3, at most ``cfg.unlike_shadow_hue`` grey levels: navy dots on
      a box are as dark as the shadowed print but not as grey);
    - and the mean colour of the mask's pixels at least ``depth_px`` + 1 inside the outline within
      ``radius_px`` differs from it, in the sum over channels, by more than
      ``cfg.unlike_shadow_sigmas`` times the sum of the noise sigmas ``sigma`` (3,) and by more than
      twice its own difference from the shadow prediction (the mean, not the nearest colour: the
      nearest of a dark surface's noisy pixels is as close to the shadow as the shadow is).
    ``rgb`` (H, W, 3) uint8.
    """
    import cv2

    peeled = np.zeros(mask.shape, bool)
    if layers <= 0 or shadow_level is None or not mask.any():
        return mask, peeled
    img = rgb.astype(np.float32)
    sig = np.asarray(sigma, np.float32)[None, None, :]
    s_exp = float(shadow_level) / np.maximum(A.mean(-1), 1e-6)
    d = img - s_exp[..., None] * pred
    e = np.abs(d)
    r_s = e.sum(-1)
    ok = (np.all(e <= _shadow_tolerance(s_exp, A, sig, cfg), axis=-1)
          & (_hue_sum3(d) / 3.0 <= cfg.unlike_shadow_hue) & gated)
    if not ok.any():
        return mask, peeled
    noise = cfg.unlike_shadow_sigmas * float(np.sum(sigma))
    cross = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)
    r = int(radius_px)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2).astype(np.float32)
    k_deep = np.ones((2 * depth_px + 1,) * 2, np.uint8)
    m = mask.copy()
    for _ in range(int(layers)):
        cand = m & ok & (cv2.dilate((~m).astype(np.uint8), cross) > 0)
        if not cand.any():
            break
        deep = cv2.erode(m.astype(np.uint8), k_deep) > 0
        w = cv2.filter2D(deep.astype(np.float32), -1, disc, borderType=cv2.BORDER_CONSTANT)
        total = cv2.filter2D(img * deep[..., None], -1, disc, borderType=cv2.BORDER_CONSTANT)
        contrast = np.abs(img - total / np.maximum(w, 1e-6)[..., None]).sum(-1)
        drop = cand & (w > 0.5) & (contrast > noise) & (contrast > 2.0 * r_s)
        if not drop.any():
            break
        m &= ~drop
        peeled |= drop
    return m, peeled


def peel_colour_strips(rgb: np.ndarray, mask: np.ndarray, layers: int = 5, radius_px: float = 4.0,
                       inner_px: float = 6.0, gap_px: int = 2, ratio: float = 0.5,
                       max_dist: float = 20.0, alien: np.ndarray | None = None,
                       alien_max_dist: float = 40.0, hue_weight: float = 0.5) -> np.ndarray:
    """``mask`` (H, W) bool less the outline layers (up to ``layers``) whose colour is the background's
    next to them, not the object's.

    What the board's and the table's models leave of the hull's overshoot is a strip 1-5 px wide along
    the outline: a contact shadow where the windowed shadow test fails, a sliver of the far table or
    of the sheet's edge above the object that GrabCut gave to it. It moves a box edge by those pixels
    (40-frame table, before: 8.4 % of the boxes more than 2 px out, nearly all of them too large)
    and costs little IoU. Per layer, an outline pixel (8-neighbour outside the mask) is compared, by
    the sum of absolute RGB differences, with its nearest colour among the pixels outside the mask at
    least ``gap_px`` from it within ``radius_px`` (``d_out``), and among the mask's pixels at least
    ``gap_px`` inside the outline within ``inner_px`` (``d_in``); it goes when ``d_out < ratio *
    d_in`` and ``d_out < max_dist`` (grey levels). A pixel with no object pixel that deep within
    ``inner_px`` stays (a thin part, a corner's tip: no colour to compare with). The nearest colour,
    not a mean, so that a textured object or background is its own reference. What it cannot tell
    apart: an object's dark outline over the black print (the box's apex: s0 f29 top edge 1 -> 3 px,
    s2 f32 2 -> 4 px, by the plain distance; see ``hue_weight``), and a strip thicker than the reference
    gap whose own deep pixels are its reference (cylinder s1 f29: 5 px of paper above the rim, left;
    :func:`label_board` peels again with a gap of 4 px, ``BoardConfig.wide_peel_*``).
    ``hue_weight`` adds that many times the sum of absolute differences of the two colours less their
    channel means (their hue): a dark coloured surface (navy, 20 grey levels from the black print in
    shadow in sum) is then told from the neutral print and its shadow, which were the reference of the
    box's apex above; a shadow strip and its reference (both neutral) differ by noise in hue. (The
    alien test below keeps the plain distance: a textured table's grain varies in hue with its
    brightness.)
    With ``alien`` (H, W) bool, the pixels in a colour the object does not show
    (:func:`object_colour_likeness`), an outline pixel there also goes when ``d_out <
    alien_max_dist``, whatever the mask holds inside it: a strip of textured table 3-5 px thick
    (its own pixels its reference, its texture beyond ``max_dist``).
    ``rgb`` (H, W, 3) uint8.
    """
    import cv2

    if layers <= 0 or not mask.any():
        return mask
    H, W = mask.shape
    R, Ri, g = float(radius_px), float(inner_px), max(int(gap_px), 1)
    Rm = int(np.ceil(max(R, Ri)))
    ys, xs = np.nonzero(mask)
    pad = Rm + g + 2
    y0, y1 = max(ys.min() - pad, 0), min(ys.max() + pad + 1, H)
    x0, x1 = max(xs.min() - pad, 0), min(xs.max() + pad + 1, W)
    img = rgb[y0:y1, x0:x1].astype(np.int16)
    m = mask[y0:y1, x0:x1].copy()
    al = None if alien is None else alien[y0:y1, x0:x1]
    h, w = m.shape
    offs = [(dy, dx) for dy in range(-Rm, Rm + 1) for dx in range(-Rm, Rm + 1)
            if 0 < dy * dy + dx * dx <= max(R, Ri) ** 2]
    k3 = np.ones((3, 3), np.uint8)
    k_in = np.ones((2 * g + 1, 2 * g + 1), np.uint8)
    k_out = np.ones((2 * g - 1, 2 * g - 1), np.uint8)
    for _ in range(int(layers)):
        mu = m.astype(np.uint8)
        outline = m & ~(cv2.erode(mu, k3, borderType=cv2.BORDER_CONSTANT, borderValue=1) > 0)
        inner = (cv2.erode(mu, k_in, borderType=cv2.BORDER_CONSTANT, borderValue=1) > 0) & ~outline
        outer = ~(cv2.dilate(mu, k_out) > 0) if g > 1 else ~m
        py, px = np.nonzero(outline)
        if len(py) == 0:
            break
        c = img[py, px]
        d_in = np.full(len(py), np.iinfo(np.int16).max, np.int32)
        d_out = d_in.copy()
        d_alien = d_in.copy()  # the plain distance to the background, for the alien test
        for dy, dx in offs:
            yy, xx = py + dy, px + dx
            ok = (yy >= 0) & (yy < h) & (xx >= 0) & (xx < w)
            yy, xx = np.clip(yy, 0, h - 1), np.clip(xx, 0, w - 1)
            diff = img[yy, xx] - c
            d0 = d = np.abs(diff).sum(1, dtype=np.int32)
            if hue_weight > 0:  # |3 diff - its channel sum| / 3: the hue's part of the difference
                dh = _hue_sum3(diff)
                d = d0 + (float(hue_weight) / 3.0 * dh).astype(np.int32)
            r2 = dy * dy + dx * dx
            if r2 <= Ri * Ri:
                d_in = np.where(ok & inner[yy, xx], np.minimum(d_in, d), d_in)
            if r2 <= R * R:
                d_out = np.where(ok & outer[yy, xx], np.minimum(d_out, d), d_out)
                if al is not None:
                    d_alien = np.where(ok & outer[yy, xx], np.minimum(d_alien, d0), d_alien)
        has_in = d_in < np.iinfo(np.int16).max
        drop = has_in & (d_out < ratio * d_in) & (d_out < max_dist)
        if al is not None:
            drop |= al[py, px] & (d_alien < alien_max_dist)
        if not drop.any():
            break
        m[py[drop], px[drop]] = False
    out = mask.copy()
    out[y0:y1, x0:x1] = m
    return out


def refine_edge_coverage(rgb: np.ndarray, mask: np.ndarray, pred: np.ndarray, board_px: np.ndarray,
                         min_contrast: float = 20.0, window: int = 5) -> np.ndarray:
    """``mask`` (H, W) bool less its outline pixels that the object covers less than half.

    A pixel at the object's outline mixes the object's colour and the board's; it differs from the
    board (and so enters the mask) at a small coverage already, which puts the outline half a pixel
    to a pixel outside the object's (and the box a pixel or two too large). For each outline pixel
    (a 4-neighbour outside the mask) the object's colour is the mean of the mask pixels 2-4 px in,
    the board's the lit board's prediction ``pred`` (H, W, 3) darkened by the shadow factor of the
    ``board_px`` (H, W) bool pixels outside the mask around it (``window`` x ``window``); the
    coverage is the pixel's colour projected on the line between the two. Pixels below one half
    go, where both colours are measured and differ by at least ``min_contrast`` grey levels.
    One pass (a pixel's inner neighbour is mostly covered). ``rgb`` (H, W, 3) uint8.
    """
    import cv2

    if not mask.any():
        return mask
    img = rgb.astype(np.float32)
    m8 = mask.astype(np.uint8)
    d_in = cv2.distanceTransform(m8, cv2.DIST_L2, 3)
    cross = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)
    edge = mask & ~(cv2.erode(m8, cross, borderType=cv2.BORDER_CONSTANT, borderValue=1) > 0)
    k = np.ones((window, window), np.float32)

    def box(a):
        return cv2.filter2D(a, -1, k, borderType=cv2.BORDER_CONSTANT)

    ref = (mask & (d_in >= 2) & (d_in <= 4)).astype(np.float32)
    n_o = box(ref)
    obj = box(img * ref[..., None]) / np.maximum(n_o, 1e-6)[..., None]
    bo = (board_px & ~mask).astype(np.float32)
    n_b = box(bo)
    s = box((img * pred).sum(-1) * bo) / np.maximum(box((pred * pred).sum(-1) * bo), 1e-6)
    bg = pred * np.clip(s, 0.2, 1.1)[..., None]
    dv = obj - bg
    dd = (dv * dv).sum(-1)
    alpha = ((img - bg) * dv).sum(-1) / np.maximum(dd, 1e-6)
    drop = edge & (n_o >= 3) & (n_b >= 3) & (dd >= min_contrast ** 2) & (alpha < 0.5)
    return mask & ~drop


def label_board(
    images: dict[int, np.ndarray] | callable,
    im_ids: list[int],
    Ks: dict[int, np.ndarray],
    cam_from_board: dict[int, np.ndarray],
    spec: BoardSpec,
    width: int,
    height: int,
    cfg: BoardConfig | None = None,
    progress=None,
    trace=None,
) -> BoardLabels:
    """Masks of the object standing on the board in every frame.

    Args:
        images: {im_id: (H, W, 3) uint8 RGB} or a function im_id -> image (read lazily, once per pass over the frames).
        im_ids: the frames to label.
        Ks: {im_id: (3, 3)}; cam_from_board: {im_id: (4, 4) mm}.
        spec: the board. width, height: image size (px); a frame wider than ``cfg.work_width`` is
            labelled at that width and its mask upsampled (see ``BoardConfig.work_width``).
        progress: optional wrapper for iterables (e.g. tqdm) used by the CLI.
        trace: optional ``trace(im_id, stage, mask)``, called with each frame's (H, W) bool mask after
            each stage of :data:`TRACE_STAGES` that runs (the caller may keep it: it is not written
            again), to tell which step adds or loses what (``benchmarks/label_trace.py``); a frame
            wider than ``cfg.work_width`` reports the stages at the work size, ``final`` at its own.
    Returns:
        masks (H, W) bool at the frames' own size.
    """
    import cv2

    cfg = cfg or BoardConfig()
    get = images if callable(images) else images.__getitem__
    wrap = progress or (lambda it, **kw: it)
    if working_size(width, height, cfg.work_width) != (width, height):
        return _label_at_work_width(get, im_ids, Ks, cam_from_board, spec, width, height, cfg, progress, trace)

    def _t(im, stage, mask):
        if trace is not None:
            trace(im, stage, mask.copy())

    tex = board_image(spec, cfg.px_per_mm, margin=True)
    classes: dict[int, np.ndarray] = {}
    extra: dict[int, dict] = {}
    sheets: dict[int, np.ndarray] = {}
    print_maps: dict[int, dict | None] = {}
    deep_trim: dict[int, np.ndarray] = {}  # board pixels trimmed at any depth (see trim_to_board)
    table_board: dict[int, np.ndarray] = {}  # the table matching its prediction (ditto)
    photometry: dict[int, Photometry | None] = {}
    explained: dict[int, np.ndarray | None] = {}  # board explained as lit or shadowed board (retrim_explained)
    shadow_level: dict[int, float | None] = {}  # the frame's shadow level (peel_board_outline)
    tones: dict[int, tuple] = {}  # the print's dark and light tones away from its edges
    sheet0: dict[int, np.ndarray] = {}  # the sheet (without the table)
    outline: dict[int, np.ndarray] = {}  # the pixels on the sheet's outline
    ambig_any_hue: dict[int, np.ndarray | None] = {}  # AMBIGUOUS but for the shadows' hue test

    def classify(im, prior=None) -> np.ndarray:
        """Frame ``im``'s classes and maps into the dicts above (``prior``: the shadow level measured in
        other frames, see :func:`classify_pixels`); returns its sheet coverage (H, W)."""
        rgb = get(im)
        refl, cov = predict_board(spec, Ks[im], cam_from_board[im], width, height, cfg.px_per_mm,
                                  cfg.supersample, _tex=tex)
        maps: dict = {}
        classes[im], extra[im] = classify_pixels(rgb, refl, cov, cfg, seed=int(im), maps=maps, shadow_prior=prior)
        photometry[im] = maps.pop("photometry", None)
        explained[im] = maps.get("explained")
        shadow_level[im] = maps.pop("shadow_level", None)
        tones[im] = (maps.get("print_dark"), maps.get("print_light"))
        print_maps[im] = maps if cfg.open_holes and maps else None
        ambig_any_hue[im] = maps.get("ambiguous_any_hue")
        return cov

    for im in wrap(im_ids, desc="board prediction"):
        cov = classify(im)
        sheets[im] = cov > 0.999
        sheet0[im] = sheets[im].copy()
        outline[im] = (cov > 1e-3) & ~sheets[im]
    # frames that see too little of the shadow to measure its level take it from their neighbours
    for im, prior in shadow_priors(im_ids, extra, cfg).items():
        classify(im, prior)
    ambig = {im: classes[im] == AMBIGUOUS for im in im_ids}
    # whether the object passes for a shadow (the gates below) is asked of the per-pixel shadow tests,
    # which have no hue term: without the shadows' hue test
    gate_ambig = {im: ambig[im] if ambig_any_hue.get(im) is None else ambig_any_hue[im] for im in im_ids}
    for im in im_ids:
        classes[im][ambig[im]] = BOARD
    if cfg.table:
        hmax0 = cfg.max_height_mm if cfg.max_height_mm is not None else float(max(spec.size_mm))
        reach = cfg.table_reach_mm if cfg.table_reach_mm is not None else 2.0 * hmax0
        for im, (cls_t, pred_ok) in zip(im_ids, table_classes(get, im_ids, Ks, cam_from_board, spec, width, height,
                                                               sheets, reach, cfg, wrap)):
            classes[im] = np.where(pred_ok & ~sheets[im], cls_t, classes[im]).astype(np.uint8)
            if cfg.trim_table_deep:
                table_board[im] = table_sure_board(cls_t, pred_ok, sheets[im])
            sheets[im] = sheets[im] | pred_ok
    no_close_0: dict[int, np.ndarray] | None = None
    if cfg.outline_band_px > 0:
        # Along the sheet's outline neither the sheet's nor the table's model holds (the edge of the
        # paper, a pose error of a pixel): the DIFFERENT pixels there (a line 1-3 px either side of
        # it) are no evidence, and the candidate's closing must not bridge the object to that line
        # (a wedge of the hull, 10 px beyond the object, where its silhouette crosses the outline).
        no_close_0 = {im: quiet_outline(classes[im], outline[im], cfg.outline_band_px) for im in im_ids}
    fitted = [im for im in im_ids if extra[im].get("board_fit")]
    if len(fitted) < 2:
        raise InputError(f"the board was found in only {len(fitted)} frame(s); the board method needs the "
                         "board visible in at least 2 (check the board file and the camera poses)",
                         field="board")
    carve_ids = _spread(fitted, cfg.max_carve_views)
    px_scale = width / 640.0
    band_px = None if cfg.trim_band_px is None else cfg.trim_band_px * px_scale
    hull = _carve_board(classes, sheets, carve_ids, Ks, cam_from_board, spec, cfg, px_scale, no_close_0,
                        print_maps=print_maps)
    no_shadow_like = False  # nothing inside the object passes for a shadow on the print (object_shadow_like)
    if cfg.table and cfg.resolve_ambiguous and any(a.any() for a in ambig.values()):
        # Ambiguous pixels (a shadow on uniform print, or a surface that looks like one): a shadow lies
        # on the plane, so the other views, warped through the plane where the first hull does not
        # hide it, show the same there; the object does not.
        proj1 = HullProjector(hull)
        k5 = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
        excl = {im: cv2.dilate(proj1.mask(Ks[im], cam_from_board[im], width, height).astype(np.uint8), k5) > 0
                for im in im_ids}
        # (the silhouettes are dilated by 2 px; deeper than two trim bands, the pixels are the object's)
        shadow_like = object_shadow_like(excl, gate_ambig, sheets,
                                         2.0 * (cfg.trim_band_px or 6.0) * px_scale + 2.0)
        fit_px = {im: (classes[im] == BOARD) & ~ambig[im] for im in im_ids}
        res_t = table_classes(get, im_ids, Ks, cam_from_board, spec, width, height, sheets, None, cfg, wrap,
                              extra_px=ambig, fit_px=fit_px, exclude=excl, nearest_in_time=True)
        no_shadow_like = shadow_like <= cfg.weak_trim_max_fraction
        refuted, weak = {}, {}
        for im, (cls_t, pred_ok) in zip(im_ids, res_t):
            refuted[im] = ambig[im] & pred_ok & (cls_t != BOARD)
            weak[im] = ambig[im] & ~refuted[im]
            classes[im] = np.where(refuted[im], UNKNOWN, classes[im]).astype(np.uint8)
            if cfg.trim_weak_deep and shadow_like <= cfg.weak_trim_max_fraction:
                # nothing inside the object passes for a shadow on the print: neither do the
                # shadow-like pixels around it, which the hull overshoots where no view carves it
                deep_trim[im] = weak[im]
        log.info("object surface that passes for a shadow: %.4f of the hulls' interiors", shadow_like)
        if cfg.weak_tolerance is None:
            hull = _carve_board(classes, sheets, carve_ids, Ks, cam_from_board, spec, cfg, px_scale, no_close_0,
                                print_maps=print_maps)
        else:
            # The ambiguous pixels left are weak evidence of board (a shadow, or a surface that looks
            # like one, which the plane prediction cannot refute where the same plane point is in
            # shadow in the other views too): they carve only where many views agree (a shadow is
            # there in many views, a dark surface over it in few), and give no vote otherwise.
            strict = {im: np.where(weak[im], UNKNOWN, classes[im]).astype(np.uint8) for im in im_ids}
            no_close = {im: weak[im] | refuted[im] | (no_close_0[im] if no_close_0 else False) for im in im_ids}
            h_strict = _carve_board(strict, sheets, carve_ids, Ks, cam_from_board, spec, cfg, px_scale, no_close,
                                    print_maps=print_maps)
            h_loose = _carve_board(classes, sheets, carve_ids, Ks, cam_from_board, spec, cfg, px_scale,
                                   tolerance=cfg.weak_tolerance, grid=h_strict, print_maps=print_maps)
            hull = intersect_hulls(h_strict, h_loose)
    log.info("hull: %.0f cm^3 in a %s grid of %.2f mm voxels", hull.volume_mm3() / 1000, hull.field.shape,
             hull.voxel_mm)
    gap = hull_gap_mm(hull)
    off_board = cfg.max_hull_gap_mm is not None and gap is not None and gap > cfg.max_hull_gap_mm
    if off_board:
        log.warning("the hull's lowest voxel lies %.0f mm above the board: it is not the object, which rests "
                    "on the board (every frame flagged hull_off_board)", gap)
    proj = HullProjector(hull)
    out_masks, cons, flags = {}, {}, {}
    sil = {im: proj.mask(Ks[im], cam_from_board[im], width, height) for im in im_ids}
    # how much of the object passes for the lit print, or for a shadow on it, per tone (dark, light):
    # where it does, the retrim and the peel leave that tone alone (a cream mug on the paper)
    deep_px = 2.0 * (cfg.trim_band_px or 6.0) * px_scale + 2.0
    looks_lit = object_print_likeness(sil, tones, explained, deep_px) if explained else (0.0, 0.0)
    looks_shadow = object_print_likeness(sil, tones, gate_ambig, deep_px)
    tone_ok_lit = [f <= cfg.tone_gate_fraction for f in looks_lit]
    tone_ok_shadow = [looks_shadow[0] <= cfg.tone_gate_fraction and no_shadow_like and cfg.peel_dark_print,
                      looks_shadow[1] <= cfg.tone_gate_fraction]
    log.info("object surface that passes for the lit print %.4f / %.4f, for its shadow %.4f / %.4f (dark / light)",
             *looks_lit, *looks_shadow)
    own: dict[int, np.ndarray] = {}  # per frame, the mask's pixels the consensus does not cut
    bright: dict[int, np.ndarray] = {}  # per frame, the object's surface over the print (bright_over_print)
    paths: dict[int, np.ndarray] = {}  # ... and the pixels in the object's colours that may join it to the mask
    k_like = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * int(round(3 * px_scale)) + 1,) * 2)
    for im in wrap(im_ids, desc="back-projection"):
        P = sil.pop(im)
        _t(im, "hull", P)
        rgb_im = get(im)  # read once: the steps below all look at it
        board_px = classes[im] == BOARD
        sure = deep_trim.get(im)
        if im in table_board:
            sure = table_board[im] if sure is None else sure | table_board[im]
        refl = cov = None
        if cfg.trim_print_deep or cfg.peel_px > 0 or cfg.edge_coverage:
            refl, cov = predict_board(spec, Ks[im], cam_from_board[im], width, height, cfg.px_per_mm,
                                      cfg.supersample, _tex=tex)
        if cfg.trim_print_deep and explained.get(im) is not None:
            on_print = print_sure_board(refl, cov, board_px, board_px & explained[im], cfg.shadow_window)
            sure = on_print if sure is None else sure | on_print
        alien = None  # the pixels in a colour the object does not show (object_colour_likeness)
        if cfg.colour_gate:
            alien = ~object_colour_likeness(rgb_im, P, classes[im], deep_px, cfg.colour_gate_bin,
                                            cfg.colour_gate_fraction, ring_px=cfg.colour_gate_ring_px * px_scale,
                                            min_ratio=cfg.colour_gate_ratio)
        if alien is not None and explained.get(im) is not None:
            alien_board = board_px & explained[im] & ~ambig[im] & alien
            sure = alien_board if sure is None else sure | alien_board
        m = _clean(trim_to_board(P, board_px, band_px, sure), cfg.min_component_px)
        _t(im, "trim", m)
        if cfg.retrim_passes > 0 and m.any() and explained.get(im) is not None and (any(tone_ok_lit) or
                                                                                      alien is not None):
            ok_tone = np.where(refl >= 0.5, tone_ok_lit[1], tone_ok_lit[0])
            if alien is not None:
                ok_tone = ok_tone | alien
            m = retrim_explained(m, board_px & explained[im] & ~ambig[im] & ok_tone, band_px, cfg.retrim_passes,
                                 cfg.min_component_px)
            _t(im, "retrim", m)
        fl = ["hull_off_board"] if off_board else []
        if cfg.refine_off_model and m.any():
            m = _clean(refine_off_model(rgb_im, m, classes[im], cfg.off_model_band_px * px_scale),
                       cfg.min_component_px)
            _t(im, "off_model", m)
        if cfg.spur_px > 1 and m.any():
            m = _clean(drop_spurs(m, P, int(round(cfg.spur_px * px_scale)) | 1), cfg.min_component_px)
            _t(im, "spurs", m)
        if (cfg.edge_coverage or cfg.peel_px > 0) and m.any() and photometry.get(im) is not None:
            A, C = photometry[im].maps(width, height)
            A = np.maximum(A, 1.0)
            pred = A * refl[..., None] + C
            cov_board = board_px & sheet0[im]
            if cfg.peel_px > 0:
                inner = cv2.erode(sheet0[im].astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
                light = refl >= 0.5
                use_lit = np.where(light, tone_ok_lit[1], tone_ok_lit[0])
                use_shadow = np.where(light, tone_ok_shadow[1], tone_ok_shadow[0])
                if alien is not None:
                    use_lit, use_shadow = use_lit | alien, use_shadow | alien
                shadow_tested = inner & use_shadow
                m, peeled = peel_board_outline(rgb_im, m, pred, A, photometry[im].sigma, shadow_level.get(im),
                                               inner & use_lit, cfg, int(round(cfg.peel_px * px_scale)),
                                               shadow_tested)
                _t(im, "peel_outline", m)
                if cfg.unlike_shadow_px > 0 and m.any():
                    m, peeled2 = peel_unlike_shadow(
                        rgb_im, m, pred, A, photometry[im].sigma, shadow_level.get(im), ~shadow_tested, cfg,
                        int(round(cfg.unlike_shadow_px * px_scale)), cfg.unlike_shadow_radius_px * px_scale,
                        max(int(round(2 * px_scale)), 1))
                    peeled |= peeled2
                m = _clean(m, cfg.min_component_px)
                if cfg.unlike_shadow_px > 0:
                    _t(im, "peel_unlike_shadow", m)
                cov_board = cov_board | peeled
            if cfg.edge_coverage:
                m = _clean(refine_edge_coverage(rgb_im, m, pred, cov_board, cfg.edge_min_contrast),
                           cfg.min_component_px)
                _t(im, "edge_coverage", m)
        if cfg.colour_peel_layers > 0 and m.any():
            m = _clean(peel_colour_strips(rgb_im, m, cfg.colour_peel_layers, cfg.colour_peel_radius_px * px_scale,
                                          cfg.colour_peel_inner_px * px_scale, max(int(round(2 * px_scale)), 1),
                                          cfg.colour_peel_ratio, cfg.colour_peel_max_dist, alien,
                                          cfg.colour_peel_alien_max_dist, cfg.colour_peel_hue_weight),
                       cfg.min_component_px)
            _t(im, "colour_peel", m)
        if (cfg.consensus_misses is not None or cfg.bright_print_frac is not None) and cfg.colour_gate and m.any():
            # the frame's own evidence, which the consensus below does not cut: differing from the
            # board in a colour the object shows (object_colour_likeness, about the mask)
            like = object_colour_likeness(rgb_im, cv2.dilate(m.astype(np.uint8), k_like) > 0, classes[im], deep_px,
                                          cfg.colour_gate_bin, cfg.colour_gate_fraction,
                                          ring_px=cfg.colour_gate_ring_px * px_scale, min_ratio=cfg.colour_gate_ratio)
            if cfg.consensus_misses is not None:
                own[im] = (classes[im] == DIFFERENT) & like
            if cfg.bright_print_frac is not None and photometry.get(im) is not None:
                if refl is None:
                    refl, cov = predict_board(spec, Ks[im], cam_from_board[im], width, height, cfg.px_per_mm,
                                              cfg.supersample, _tex=tex)
                A, C = photometry[im].maps(width, height)
                anchors = ((classes[im] == DIFFERENT) & like
                           & bright_over_print(rgb_im, refl, cov, np.maximum(A, 1.0), C, cfg.bright_print_frac))
                if anchors.any():  # a frame with none holds nothing until the end
                    bright[im], paths[im] = anchors, like
        if not proj.inside_image(Ks[im], cam_from_board[im], width, height):
            fl.append("object_leaves_image")
        if not extra[im].get("board_fit"):
            fl.append("board_not_seen")
        out_masks[im] = m
        flags[im] = fl
    bounds = hull.bounds()
    if cfg.consensus_misses is not None and bounds is not None:
        # what one frame took for the object and the frames that see past it leave out goes
        voting = {im: out_masks[im] for im in _spread(fitted, cfg.max_carve_views)}
        mg = 4.0 * hull.voxel_mm
        lo, hi = bounds[0] - mg, np.minimum(bounds[1] + mg, [np.inf, np.inf, 0.0])
        slack = max(int(round(cfg.consensus_slack_px * px_scale)), 1)
        fill = int(round(cfg.consensus_fill_px * px_scale))
        own_px = (None if cfg.consensus_own_px is None else 0 if cfg.consensus_own_px <= 0
                  else max(int(round(cfg.consensus_own_px * px_scale)), 1))  # a pixel at least, as the slack
        t_c = time.perf_counter()
        agreed = consensus_hull(voting, Ks, cam_from_board, lo, hi, cfg.consensus_misses, slack, cfg.consensus_voxels,
                                cfg.consensus_miss_frac)
        log.info("consensus of %d masks: %.1f s", len(voting), time.perf_counter() - t_c)
        tip = int(round(cfg.consensus_tip_px * px_scale))
        tip_max = int(round(cfg.consensus_tip_max_px * px_scale * px_scale))
        for im in im_ids if agreed is not None else []:
            q = agreed.mask(Ks[im], cam_from_board[im], width, height)
            _t(im, "consensus_hull", q)
            diff = classes[im] == DIFFERENT
            m = consensus_cut(out_masks[im], q, diff, slack, fill, own.pop(im, None), own_px)
            if tip > 0:  # (the frame is read again only where a part qualifies)
                m = keep_tips(out_masks[im], m, q, diff, lambda im=im: get(im), tip, tip_max, cfg.consensus_tip_hue)
            out_masks[im] = _clean(m, cfg.min_component_px)
            _t(im, "consensus", out_masks[im])
    if bright:
        # a pale body's edge over the print, beyond a strip of it that passes for the paper in shadow
        reach = max(int(round(cfg.bright_print_px * px_scale)), 1)
        n_added = 0
        for im in list(bright):
            m = bridge_to(out_masks[im], bright.pop(im), paths.pop(im), reach)
            n_added += int(m.sum() - out_masks[im].sum())
            out_masks[im] = m
            _t(im, "bright", m)
        log.info("bright surface over the print: %d pixels added", n_added)
    wide_gap = max(int(round(cfg.wide_peel_gap_px * px_scale)), 1)
    for im in im_ids:
        m = out_masks[im]
        P = proj.mask(Ks[im], cam_from_board[im], width, height)
        rgb_im = get(im) if m.any() and (cfg.wide_peel_layers > 0 or cfg.grow_px > 0 or cfg.refine == "grabcut") else None
        if cfg.wide_peel_layers > 0 and m.any():
            # a strip 2-3 px thick that the first peel's 2 px gap made its own reference
            m = out_masks[im] = _clean(
                peel_colour_strips(rgb_im, m, cfg.wide_peel_layers, cfg.wide_peel_radius_px * px_scale,
                                   cfg.wide_peel_inner_px * px_scale, wide_gap, cfg.wide_peel_ratio,
                                   cfg.wide_peel_max_dist, hue_weight=cfg.colour_peel_hue_weight),
                cfg.min_component_px)
            _t(im, "wide_peel", m)
        if cfg.grow_px > 0 and m.any():
            # the outline out to the colour edge it stopped short of (never in)
            m = out_masks[im] = grow_to_colour_edges(rgb_im, m, max(int(round(cfg.grow_px * px_scale)), 1),
                                                     cfg.grow_eps)
            _t(im, "grow", m)
        if cfg.refine == "grabcut" and m.any():
            from nerfpose.labeling.grabcut import grabcut_refine

            m = out_masks[im] = grabcut_refine(rgb_im, m, band_px=3.0, iters=3, sure_bg=(classes[im] == BOARD) & ~P)
            _t(im, "grabcut", m)
        _t(im, "final", m)
        if not m.any():
            flags[im].append("empty")
        cons[im] = mask_iou(m, P) if P.any() else 0.0
    return BoardLabels(out_masks, cons, flags, extra, hull)


def _label_at_work_width(get, im_ids, Ks, cam_from_board, spec, width, height, cfg, progress,
                         trace=None) -> BoardLabels:
    """:func:`label_board` on the frames resized to ``cfg.work_width``; the masks upsampled to
    ``width`` x ``height`` along each frame's colour edges, their consistency measured again against
    the hull projected at full size (the hull is in mm and does not depend on the image size)."""
    from dataclasses import replace

    from nerfpose.geometry import scale_K

    w, h = working_size(width, height, cfg.work_width)
    s = (w / width, h / height)
    log.info("labelling %dx%d frames at %dx%d", width, height, w, h)

    def inner(im, stage, m):  # the stages at the work size; "final" below, at the frame's size
        if stage != "final":
            trace(im, stage, m)

    small = label_board(lambda im: resize_rgb(get(im), (w, h)), im_ids, {im: scale_K(Ks[im], s) for im in im_ids},
                        cam_from_board, spec, w, h, replace(cfg, work_width=None), progress,
                        None if trace is None else inner)
    proj = HullProjector(small.hull)
    wrap = progress or (lambda it, **kw: it)
    masks, cons = {}, {}
    for im in wrap(im_ids, desc="upsampling masks"):
        m = small.masks[im]
        masks[im] = upsample_mask(get(im), m) if m.any() else np.zeros((height, width), bool)
        if trace is not None:
            trace(im, "final", masks[im].copy())
        P = proj.mask(Ks[im], cam_from_board[im], width, height)
        cons[im] = mask_iou(masks[im], P) if P.any() else 0.0
        small.extra[im]["work_size"] = [w, h]  # the report's pixel counts are at this size
    return BoardLabels(masks, cons, small.flags, small.extra, small.hull)
