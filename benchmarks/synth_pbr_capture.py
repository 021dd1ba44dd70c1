"""``nerfpose capture`` on physically based captures (``nerfpose synth --renderer pbr``) against their GT.

Usage: python benchmarks/synth_pbr_capture.py [--objects thin cylinder] [--seeds 0] [--frames 16]
                                              [--trajectory hemisphere] [--spp 16] [--size 640x480]
                                              [--work DIR] [--record]

For each object and seed: a PBR capture (the generator's defaults otherwise: board in view, the object
standing on it, sensor noise, one thread), then ``nerfpose capture`` with the true camera.json. Prints
per capture the frames kept, the rotation (deg) and translation (mm) errors of ``cam_R_w2c`` /
``cam_t_w2c`` against gt/train/000001/scene_camera.json (median, worst) and the seconds per synthesised
frame; ``--record`` writes the table into benchmarks/RESULTS.md (section "synth pbr capture").
Captures already in ``--work`` are reused.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", nargs="+", default=["thin", "cylinder"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--trajectory", default="hemisphere")
    ap.add_argument("--spp", type=int, default=None, help="samples per pixel (default: SynthConfig's)")
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--record", action="store_true")
    args = ap.parse_args()
    from nerfpose.capture.run import CaptureConfig, run_capture
    from nerfpose.datasets.bop_io import load_scene_camera
    from nerfpose.geometry import rotation_angle_deg
    from nerfpose.synth.generate import SynthConfig, make_capture

    w, h = (int(x) for x in args.size.split("x"))
    work = args.work or Path(tempfile.mkdtemp(prefix="pbr_capture_"))
    rows = []
    for obj in args.objects:
        for seed in args.seeds:
            cfg = SynthConfig(object=obj, frames=args.frames, test_frames=0, seed=seed, width=w, height=h,
                              trajectory=args.trajectory, renderer="pbr",
                              **({"spp": args.spp} if args.spp else {}))
            root = work / f"{obj}_s{seed}_{args.trajectory}_{w}x{h}_spp{cfg.spp}_{args.frames}"
            per_frame = float("nan")
            if not (root / "gt" / "synth_info.json").is_file():
                t = time.perf_counter()
                make_capture(root, cfg)
                per_frame = (time.perf_counter() - t) / args.frames
            out = root / "scene"
            run_capture(CaptureConfig(input=root / "capture" / "frames", out=out, board=root / "capture" / "board.yaml",
                                      camera=root / "capture" / "camera.json", workers=1))
            gt = load_scene_camera(root / "gt" / "train" / "000001" / "scene_camera.json")
            sc = load_scene_camera(out / "scene_camera.json")
            rot = np.array([rotation_angle_deg(c.R_cam_from_world, gt[i].R_cam_from_world) for i, c in sc.items()])
            tr = np.array([np.linalg.norm(c.t_cam_from_world - gt[i].t_cam_from_world) for i, c in sc.items()])
            row = (f"| {obj} | {seed} | {args.trajectory} | {w}x{h} | {cfg.spp} | {len(sc)} / {args.frames} | "
                   f"{np.median(rot):.4f} | {rot.max():.4f} | {np.median(tr):.3f} | {tr.max():.3f} | {per_frame:.1f} |")
            print(row, flush=True)
            rows.append(row)
    load = os.getloadavg()[0]
    print(f"load average {load:.1f} on {os.cpu_count()} cores; captures in {work}")
    if args.record:
        from results import record

        body = ("PBR captures (Mitsuba, one thread, the variant picked at run time), `nerfpose capture` with the true "
                f"camera.json; load average {load:.1f} on {os.cpu_count()} cores (s/frame is wall time of "
                "make_capture, nan = capture reused).\n\n"
                "| object | seed | trajectory | size | spp | frames kept | rot median deg | rot max deg | "
                "trans median mm | trans max mm | synth s/frame |\n|---|---|---|---|---|---|---|---|---|---|---|\n"
                + "\n".join(rows))
        record("synth pbr capture", body)


if __name__ == "__main__":
    main()
