"""Frames or a video of an object on a printed board -> intrinsics and metric camera poses (a BOP scene).

Writes SCENE_DIR/rgb/IIIIII.png (undistorted to the stored pinhole K; IIIIII = the frame's index in the
input), scene_camera.json (cam_K, cam_R_w2c, cam_t_w2c in mm, world = board frame),
capture_report.json (per-frame corners, RMS and the reason for every dropped frame), preview.png,
transforms.json (nerfstudio) and, with --calibrate, camera_calibrated.json.

With ``--onboarding up|down|dynamic --obj-id N --root DIR`` (instead of --out) the scene is written as
that BOP onboarding sequence of object N under the dataset root DIR (``onboarding_static/obj_N_up|down``
or ``onboarding_dynamic/obj_N``; :func:`nerfpose.datasets.onboarding.adopt_capture`): captured beside it
under a hidden name, checked against BOP's layout (cam_K, camera poses in mm), then renamed into place.
Its masks come next, from ``nerfpose label`` run on the sequence folder (in place). A capture that fails
or does not pass the check is left in the hidden folder the error names; the sequence is not written.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from nerfpose.errors import InputError

from .detect import DetectorConfig
from .run import POSE_MODES, CaptureConfig, run_capture
from .select import SelectConfig


def _bool(s: str) -> bool:
    v = s.strip().lower()
    if v in ("true", "1", "yes"):
        return True
    if v in ("false", "0", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {s!r}")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", type=Path, help="folder of frames (png/jpg/jpeg/bmp/tif, sorted by name) or a video file")
    p.add_argument("--board", type=Path, help="board.yaml (needed unless --poses colmap with --camera)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--camera", type=Path, help="camera.json: cam_K, dist (OpenCV), width, height")
    g.add_argument("--calibrate", action="store_true",
                   help="calibrate the intrinsics from the ChArUco corners of the capture (default without --camera)")
    p.add_argument("--poses", choices=POSE_MODES, default="board",
                   help="board: PnP on the board (default); colmap: SfM (aligned to the board when it is seen "
                        "in >= 3 registered frames, else up to scale); board+colmap: board poses, COLMAP for "
                        "frames without a usable board, and a cross-check")
    p.add_argument("--every", type=int, default=1, metavar="K", help="use every K-th frame (default 1)")
    p.add_argument("--max-frames", type=int, default=None, metavar="N",
                   help="keep at most N frames, chosen to cover the view sphere evenly")
    p.add_argument("--matching", choices=("sequential", "exhaustive"), default="sequential", help="COLMAP matching")
    p.add_argument("--colmap-model", type=Path, default=None,
                   help="import this COLMAP model folder instead of running SfM (image names = input names)")
    p.add_argument("--legacy-pattern", type=_bool, default=None, metavar="true|false",
                   help="override legacy_pattern of board.yaml (OpenCV < 4.6 ChArUco layout)")
    p.add_argument("--workers", type=int, default=2, help="detection threads (default 2)")
    p.add_argument("--max-rms", type=float, default=SelectConfig.max_rms_px, help="drop frames above this RMS (px)")
    p.add_argument("--max-rot-err", type=float, default=SelectConfig.max_rot_err_deg,
                   help="drop frames whose predicted rotation error (3 sigma, from the pose covariance and "
                        "the image noise) exceeds this (deg, default %(default)s)")
    p.add_argument("--max-trans-err", type=float, default=SelectConfig.max_trans_err_mm,
                   help="drop frames whose predicted translation error (3 sigma) exceeds this (mm, default "
                        "%(default)s)")
    p.add_argument("--dup-deg", type=float, default=SelectConfig.dup_deg, help="near-duplicate rotation (deg)")
    p.add_argument("--dup-mm", type=float, default=SelectConfig.dup_mm, help="near-duplicate camera distance (mm)")
    p.add_argument("--out", type=Path, default=None,
                   help="SCENE_DIR to write (replaced when complete); needed unless --onboarding")
    p.add_argument("--onboarding", choices=("up", "down", "dynamic"), default=None,
                   help="write the scene as this BOP onboarding sequence of --obj-id under --root instead of --out "
                        "(onboarding_static/obj_N_up|down or onboarding_dynamic/obj_N); then `nerfpose label` "
                        "the sequence folder for its masks")
    p.add_argument("--obj-id", type=int, default=1, help="--onboarding: the object's id (default 1)")
    p.add_argument("--root", type=Path, default=None, help="--onboarding: the dataset root to write into")
    p.add_argument("--overwrite", action="store_true", help="--onboarding: replace an existing sequence")


def run(args: argparse.Namespace) -> int:
    from nerfpose.progress import progress_bar as tqdm

    bars = []

    def progress(desc: str, total: int):
        bar = tqdm(total=total or None, desc=desc, unit="frame", leave=False)
        bars.append(bar)
        return bar.update

    seq = _onboarding_target(args)
    out = args.out if seq is None else seq.parent / f".{seq.name}.capture"
    cfg = CaptureConfig(
        input=args.input, out=out, board=args.board, camera=args.camera, calibrate=args.calibrate,
        poses=args.poses, every=args.every, max_frames=args.max_frames, matching=args.matching,
        colmap_model=args.colmap_model, workers=args.workers, legacy_pattern=args.legacy_pattern,
        detector=DetectorConfig(),
        select=SelectConfig(max_rms_px=args.max_rms, max_rot_err_deg=args.max_rot_err,
                            max_trans_err_mm=args.max_trans_err, dup_deg=args.dup_deg,
                            dup_mm=args.dup_mm))
    try:
        rep = run_capture(cfg, progress)
    finally:
        for b in bars:
            b.close()
    if seq is not None:
        from nerfpose.datasets import onboarding

        if not rep["metric"]:
            raise onboarding.OnboardingError(
                "the capture's camera poses are up to scale (COLMAP without the board); an onboarding sequence "
                "needs them in mm", file=out / "scene_camera.json", field="cam_t_w2c",
                hint="capture with the board in view (--poses board or board+colmap)")
        onboarding.adopt_capture(args.root, args.obj_id, args.onboarding, out, overwrite=args.overwrite)
    s = rep["summary"]
    print(json.dumps({"out": str(args.out if seq is None else seq), "kept": s["kept"], "frames": s["frames"],
                      "dropped": s["dropped"],
                      "method": rep["method"], "metric": rep["metric"],
                      "median_board_rms_px": s["median_board_rms_px"],
                      "calib_rms_px": (rep["intrinsics"] or {}).get("rms_px")}))
    return 0


def _onboarding_target(args: argparse.Namespace) -> Path | None:
    """The onboarding sequence folder ``--onboarding`` writes (None without it), checked before any
    work: ``--root`` given, no ``--out`` beside it, a valid ``--obj-id``, the sequence not there yet
    (without ``--overwrite``); ``--out`` needed without it. InputError (exit 2) otherwise."""
    if args.onboarding is None:
        for flag, val in (("--root", args.root), ("--overwrite", args.overwrite or None)):
            if val is not None:
                raise InputError(f"{flag} is only for --onboarding", field=flag)
        if args.out is None:
            raise InputError("give --out SCENE_DIR (or --onboarding up|down|dynamic with --root)", field="--out")
        return None
    from nerfpose.datasets import onboarding

    if args.root is None:
        raise InputError("--onboarding needs --root (the dataset root to write the sequence into)", field="--root")
    if args.out is not None:
        raise InputError("--onboarding writes the sequence under --root: give no --out", field="--out")
    seq = onboarding.sequence_dir(args.root, args.obj_id, args.onboarding)
    if seq.exists() and not args.overwrite:
        raise onboarding.OnboardingError("onboarding sequence exists", file=seq, hint="pass --overwrite to replace it")
    return seq
