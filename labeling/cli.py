"""Automatic object masks and boxes for a captured scene (BOP mask/, mask_visib/, scene_gt_info.json).

Methods: ``board`` (default when the scene has camera poses and a board: the staged method of
labeling/board/: what differs from the predicted board and from the board plane seen from other
views, carved into a visual hull across the views, projected back, trimmed), ``grabcut`` (from 2D
boxes per frame; ``--multiview`` then carves a visual hull with the scene's cameras and refines),
``depth`` (RGB-D: points above the board plane), ``sam`` (a local SAM checkpoint) and ``import``
(a folder of PNGs). Writes labeling_report.json (per frame: area, cross-view consistency, flags) and,
with --preview, overlays and a contact sheet in preview/. With ``--onboarding up|down|dynamic --root DIR``
the labelled scene is then also written as that BOP onboarding sequence of ``--obj-id`` (what
``nerfpose onboarding write`` does; checked before the labeling starts).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np

from nerfpose.capture.board import board_from_dict, load_board
from nerfpose.errors import InputError

log = logging.getLogger(__name__)

METHODS = ("board", "grabcut", "depth", "sam", "import")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", metavar="SCENE_DIR", help="BOP scene folder with rgb/ and scene_camera.json")
    p.add_argument("--method", type=_method, choices=METHODS, default=None,
                   help="labeling method (default: board when the scene has camera poses, else grabcut)")
    p.add_argument("--obj-id", type=int, default=1, help="object id written to the report (default 1)")
    p.add_argument("--boxes", type=Path, default=None,
                   help="JSON {im_id: [x, y, w, h]} (px, BOP's: w = x_max - x_min) or a scene_gt_info.json "
                        "(its bbox_visib) for grabcut / sam / depth; [-1, -1, -1, -1]: not visible")
    p.add_argument("--board", type=Path, default=None,
                   help="board.yaml (default: beside the scene, or the board in capture_report.json)")
    p.add_argument("--out", type=Path, default=None, help="write the labels here (default: SCENE_DIR)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace masks that `nerfpose label` did not write (e.g. ground truth)")
    p.add_argument("--preview", action="store_true", help="write overlay PNGs and a contact sheet")
    p.add_argument("--refine", choices=("none", "grabcut"), default="none",
                   help="board method: refine the outlines with GrabCut (default none)")
    p.add_argument("--multiview", action="store_true",
                   help="grabcut: make the masks agree through a visual hull carved with the scene's cameras")
    p.add_argument("--masks", type=Path, default=None, help="import: folder of mask PNGs")
    p.add_argument("--pattern", default="{im_id:06d}.png",
                   help="import: file name pattern (default '{im_id:06d}.png')")
    p.add_argument("--sam-checkpoint", type=Path, default=None, help="sam: local checkpoint file")
    p.add_argument("--voxels", type=int, default=1_500_000,
                   help="board: voxels of the fine visual-hull grid (default 1.5M; fewer is faster)")
    p.add_argument("--max-height", type=float, default=None,
                   help="board/depth: height (mm) of the volume above the board (default: its longer side)")
    p.add_argument("--work-width", type=_work_width, default=640, metavar="PX",
                   help="board: label frames wider than this at this width and bring the masks back to full "
                        "size along the image's colour edges (default 640, the width the method's settings "
                        "were measured at; much faster on larger frames; 0: every frame at its own size)")
    p.add_argument("--onboarding", choices=("up", "down", "dynamic"), default=None,
                   help="also write the labelled scene as this BOP onboarding sequence of --obj-id under --root "
                        "(onboarding_static/obj_N_up|down or onboarding_dynamic/obj_N; datasets/onboarding.py)")
    p.add_argument("--root", type=Path, default=None, help="--onboarding: the dataset root to write into")


def _method(text: str) -> str:
    """``--method``'s value; ``board-legacy`` (the board method before labeling/board/, removed) is refused
    with what to use instead (a usage error, exit 2)."""
    if text == "board-legacy":
        raise argparse.ArgumentTypeError("board-legacy was removed (the board method of labeling/board/ replaced "
                                         "it): use --method board")
    return text


def _work_width(text: str) -> int | None:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0 or 0 < v < 64:
        raise argparse.ArgumentTypeError(f"expected 0 (full size) or a width of at least 64 px, got {text!r}")
    return v or None


def _find_board(scene_dir: Path, given: Path | None):
    if given is not None:
        return load_board(given)
    for cand in (scene_dir / "board.yaml", scene_dir.parent / "board.yaml",
                 scene_dir.parents[2] / "capture" / "board.yaml" if len(scene_dir.parents) > 2 else None):
        if cand is not None and cand.is_file():
            return load_board(cand)
    rep = scene_dir / "capture_report.json"
    if rep.is_file():
        try:
            d = json.loads(rep.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as e:
            raise InputError(f"cannot read capture report: {e}", file=rep) from None
        if isinstance(d, dict) and isinstance(d.get("board"), dict):
            return board_from_dict(d["board"], str(rep))
        if isinstance(d, dict) and d.get("board_file") and Path(d["board_file"]).is_file():
            return load_board(d["board_file"])
    return None


def load_boxes(path: Path, im_ids: list[int], width: int, height: int) -> dict[int, list[float] | None]:
    """{im_id: [x, y, w, h] or None} from a JSON file: ``{"0": [x, y, w, h], ...}`` or BOP-like
    ``{"0": [{"bbox_visib": [...]}, ...]}`` (``scene_gt_info.json``); every image must have one.
    Boxes are BOP's (``w = x_max - x_min``, so 0 is one column); ``[-1, -1, -1, -1]``, BOP's box of an
    object that is not visible, gives ``None`` (an empty mask, flagged ``empty``)."""
    from nerfpose.labeling.grabcut import is_absent_box

    try:
        d = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("boxes file not found", file=path) from None
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"cannot read boxes JSON: {e}", file=path, line=getattr(e, "lineno", None)) from None
    if not isinstance(d, dict):
        raise InputError("boxes file must map image ids to [x, y, w, h]", file=path)
    out = {}
    for im in im_ids:
        v = d.get(str(im), d.get(f"{im:06d}"))
        if v is None:
            raise InputError(f"no box for image {im}", file=path, field=str(im))
        if isinstance(v, list) and v and isinstance(v[0], dict):
            v = v[0].get("bbox_visib", v[0].get("bbox_obj"))
        if isinstance(v, dict):
            v = v.get("bbox_visib", v.get("bbox_obj", v.get("bbox")))
        try:
            box = [float(x) for x in v]
        except (TypeError, ValueError):
            box = []
        if len(box) == 4 and is_absent_box(box):
            out[im] = None
            continue
        if len(box) != 4 or not np.all(np.isfinite(box)) or box[2] < 0 or box[3] < 0:
            raise InputError(f"box must be [x, y, w, h] with w, h >= 0 (BOP: w = x_max - x_min) or "
                             f"[-1, -1, -1, -1] (not visible), got {v!r}", file=path, field=str(im))
        if box[0] >= width or box[1] >= height or box[0] + box[2] < 0 or box[1] + box[3] < 0:
            raise InputError(f"box {box} lies outside the {width}x{height} image", file=path, field=str(im))
        out[im] = box
    return out


def run(args: argparse.Namespace) -> int:
    from nerfpose.labeling.scene import (
        CAPTURE_HINT,
        FrameLabel,
        border_flags,
        check_output,
        load_scene,
        write_labels,
    )
    from nerfpose.progress import progress_bar as tqdm

    scene = load_scene(args.scene)
    check_output(args.out if args.out is not None else scene.root, args.overwrite)  # before minutes of work
    _check_onboarding(args, scene.root)
    method = args.method
    if method is None:
        method = "board" if scene.has_poses() else "grabcut"
        log.info("method: %s", method)
    ids = scene.im_ids

    def bar(it, desc=""):
        return tqdm(it, desc=desc, leave=False)

    labels: dict[int, FrameLabel] = {}
    extra_summary = {}
    if method == "board":
        scene.require_poses()
        spec = _find_board(scene.root, args.board)
        if spec is None:
            raise InputError("no board.yaml beside the scene and none in capture_report.json: pass --board",
                             file=scene.root, field="--board", hint=CAPTURE_HINT)
        from nerfpose.labeling.board import BoardConfig, label_board

        cfg = BoardConfig(work_width=args.work_width)
        cfg.refine.refine, cfg.hull.max_height_mm, cfg.hull.n_voxels = args.refine, args.max_height, args.voxels
        res = label_board(scene.rgb, ids, {i: scene.cameras[i].K for i in ids},
                          {i: scene.cameras[i].cam_from_world for i in ids}, spec, scene.width, scene.height,
                          cfg, progress=bar)
        for i in ids:
            labels[i] = FrameLabel(res.masks[i], res.masks[i], res.consistency[i], res.flags[i],
                                   {"board": res.extra[i]})
        extra_summary["hull_volume_cm3"] = round(res.hull.volume_mm3() / 1000.0, 2) if res.hull else None
    elif method in ("grabcut", "sam"):
        if args.boxes is None:
            raise InputError(f"the {method} method needs --boxes FILE (JSON {{im_id: [x, y, w, h]}})",
                             field="--boxes")
        boxes = load_boxes(args.boxes, ids, scene.width, scene.height)
        if method == "sam":
            from nerfpose.labeling.sam_method import sam_masks

            masks = sam_masks(scene.rgb, ids, boxes, args.sam_checkpoint)
        else:
            from nerfpose.labeling.grabcut import grabcut_box

            masks = {i: grabcut_box(scene.rgb(i), boxes[i]) for i in bar(ids, desc="grabcut")}
        cons = {i: None for i in ids}
        seen = [i for i in ids if boxes[i] is not None]  # a frame that does not see the object has no vote
        if args.multiview and seen:
            from nerfpose.labeling.multiview import multiview_refine

            scene.require_poses()
            K = np.stack([scene.cameras[i].K for i in seen])
            T = np.stack([scene.cameras[i].cam_from_world for i in seen])
            refined, seen_cons = multiview_refine(scene.rgb, seen, K, T, {i: masks[i] for i in seen}, progress=bar)
            masks.update(refined)
            cons.update(seen_cons)
        for i in ids:
            labels[i] = FrameLabel(masks[i], masks[i], cons[i], border_flags(masks[i]))
    elif method == "depth":
        labels = _depth_labels(scene, args, bar)
    elif method == "import":
        from nerfpose.labeling.import_method import import_masks

        if args.masks is None:
            raise InputError("the import method needs --masks FOLDER", field="--masks")
        masks = import_masks(args.masks, ids, scene.width, scene.height, args.pattern)
        for i in ids:
            labels[i] = FrameLabel(masks[i], masks[i], None, border_flags(masks[i]))
    rep = write_labels(scene, labels, args.out, obj_id=args.obj_id, method=method, preview=args.preview,
                       overwrite=args.overwrite,
                       summary_extra=extra_summary)
    print(f"labelled {rep['n_frames']} frames ({method}); median area {rep['summary']['median_area_px']:.0f} px; "
          f"{rep['summary']['n_flagged']} flagged -> {args.out or scene.root}")
    if args.onboarding is not None:
        from nerfpose.datasets import onboarding

        seq = onboarding.write_sequence(args.root, args.obj_id, args.onboarding, args.out or scene.root,
                                        overwrite=args.overwrite)
        print(f"wrote {seq}")
    return 0


def _check_onboarding(args: argparse.Namespace, scene_root: Path) -> None:
    """``--onboarding``'s inputs, before the labeling runs: ``--root`` given, the labelled folder one
    that holds the images and cameras (``--out`` the scene itself, or a copy of it), and the sequence
    not there yet (without ``--overwrite``). InputError (exit 2) otherwise."""
    if args.onboarding is None:
        if args.root is not None:
            raise InputError("--root is only for --onboarding", field="--root")
        return
    from nerfpose.datasets import onboarding

    if args.root is None:
        raise InputError("--onboarding needs --root (the dataset root to write the sequence into)", field="--root")
    out = Path(args.out) if args.out is not None else Path(scene_root)
    for need in ("rgb", "scene_camera.json"):
        if not (out / need).exists():
            raise InputError(f"--onboarding writes the labelled folder, which has no {need}", file=out / need,
                             hint="label into the scene itself (no --out) or into a copy of it")
    seq = onboarding.sequence_dir(args.root, args.obj_id, args.onboarding)
    if seq.exists() and not args.overwrite:
        raise InputError("onboarding sequence exists", file=seq, hint="pass --overwrite to replace it")


def _depth_labels(scene, args, bar):
    from nerfpose.labeling.depth_method import depth_mask
    from nerfpose.labeling.scene import FrameLabel, border_flags

    if not scene.depth_paths:
        raise InputError("the depth method needs depth/ images in the scene", file=scene.root / "depth")
    scene.require_poses()
    spec = _find_board(scene.root, args.board)
    if spec is not None:
        from nerfpose.labeling.board import board_outline_mm

        x0, y0, x1, y1 = board_outline_mm(spec)
        hmax = args.max_height if args.max_height is not None else float(max(spec.size_mm))
        lo, hi = np.array([x0, y0, -hmax]), np.array([x1, y1, 0.0])
    else:
        lo, hi = np.full(3, -1e9), np.array([1e9, 1e9, 0.0])
    boxes = load_boxes(args.boxes, scene.im_ids, scene.width, scene.height) if args.boxes else None
    labels = {}
    for i in bar(scene.im_ids, desc="depth"):
        m = depth_mask(scene.depth(i), scene.cameras[i].K, scene.cameras[i].cam_from_world, lo, hi)
        if boxes is not None:
            x, y, w, h = boxes[i]
            keep = np.zeros_like(m)
            # BOP boxes (calc_2d_bbox): columns x .. x + w are inside
            keep[max(int(y), 0):int(np.floor(y + h)) + 1, max(int(x), 0):int(np.floor(x + w)) + 1] = True
            m &= keep
        labels[i] = FrameLabel(m, m, None, border_flags(m))
    return labels
