"""Frames or a video of an object on a printed board -> intrinsics and metric camera poses (a BOP scene).

Writes SCENE_DIR/rgb/IIIIII.png (undistorted to the stored pinhole K; IIIIII = the frame's index in the
input), scene_camera.json (cam_K, cam_R_w2c, cam_t_w2c in mm, world = board frame),
capture_report.json (per-frame corners, RMS and the reason for every dropped frame), preview.png,
transforms.json (nerfstudio) and, with --calibrate, camera_calibrated.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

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
    p.add_argument("--out", type=Path, required=True, help="SCENE_DIR to write (replaced when complete)")


def run(args: argparse.Namespace) -> int:
    from nerfpose.progress import progress_bar as tqdm

    bars = []

    def progress(desc: str, total: int):
        bar = tqdm(total=total or None, desc=desc, unit="frame", leave=False)
        bars.append(bar)
        return bar.update

    cfg = CaptureConfig(
        input=args.input, out=args.out, board=args.board, camera=args.camera, calibrate=args.calibrate,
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
    s = rep["summary"]
    print(json.dumps({"out": str(args.out), "kept": s["kept"], "frames": s["frames"], "dropped": s["dropped"],
                      "method": rep["method"], "metric": rep["metric"],
                      "median_board_rms_px": s["median_board_rms_px"],
                      "calib_rms_px": (rep["intrinsics"] or {}).get("rms_px")}))
    return 0
