"""Seconds per frame of ``nerfpose synth`` at 640x480 (render + ground truth + PNG encoding).

Usage: python benchmarks/synth_speed.py [--frames 20] [--object blob] [--occluders 2]
                                        [--renderer basic pbr] [--pbr-frames 3] [--spp 16] [--record]

Prints, for capture (train) frames and occluded test views: median wall and CPU seconds per frame of
everything make_capture does per frame (colour render, GT render, visibility, PNG encoding), and the
one-off setup time. Also the ChArUco corner error of the pinhole frames (OpenCV detector vs the GT
board pose). On a shared machine the wall time depends on the load: the CPU time is the steadier figure.
Each renderer in ``--renderer`` is measured in turn on the same capture (the pbr renderer on its first
``--pbr-frames`` views of each split, at ``--spp``, one thread, the variant it picks); ``--record`` writes
the table into benchmarks/RESULTS.md (section "synth speed").
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--object", default="blob")
    ap.add_argument("--occluders", type=int, default=2)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--renderer", nargs="+", default=["basic"], choices=("basic", "pbr"))
    ap.add_argument("--pbr-frames", type=int, default=3, help="views per split for the pbr renderer")
    ap.add_argument("--spp", type=int, default=None, help="pbr samples per pixel (default: SynthConfig's)")
    ap.add_argument("--record", action="store_true", help="write the table into benchmarks/RESULTS.md")
    args = ap.parse_args()
    from nerfpose.capture.board import charuco_corners_mm, make_cv_board
    from nerfpose.geometry import project_points
    from nerfpose.synth.generate import SynthConfig, _Generator, _png_bytes

    w, h = (int(x) for x in args.size.split("x"))
    rows = []
    for renderer in args.renderer:
        n = args.frames if renderer == "basic" else args.pbr_frames
        extra = {} if renderer == "basic" else {"renderer": "pbr", **({"spp": args.spp} if args.spp else {})}
        cfg = SynthConfig(object=args.object, frames=n, test_frames=n, occluders=args.occluders,
                          width=w, height=h, seed=0, **extra)
        t0, c0 = time.perf_counter(), time.process_time()
        gen = _Generator(cfg)
        gen.render_view("train", 0)  # first view builds the textures (and compiles the pbr kernel)
        setup = (time.perf_counter() - t0, time.process_time() - c0)
        name = renderer if gen.pbr is None else f"pbr spp {cfg.spp} ({gen.pbr.variant})"
        print(f"{name}: setup (object, textures, first view): {setup[0]:.2f} s wall, {setup[1]:.2f} s cpu")
        det = cv2.aruco.CharucoDetector(make_cv_board(gen.board))
        P = charuco_corners_mm(gen.board)
        for split in ("train", "test"):
            wall, cpu, errs = [], [], []
            for i in range(n):
                t, c = time.perf_counter(), time.process_time()
                rgb, frame, vg, _ = gen.render_view(split, i)
                for a in (rgb, vg.depth_png, vg.mask.astype(np.uint8) * 255, vg.mask_visib.astype(np.uint8) * 255,
                          vg.nocs):
                    _png_bytes(a)
                wall.append(time.perf_counter() - t)
                cpu.append(time.process_time() - c)
                corners, ids, _, _ = det.detectBoard(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
                if ids is not None and len(ids):
                    cw = gen.poses[split][i]
                    uv = project_points(gen.K, cw[:3, :3], cw[:3, 3], P[np.asarray(ids).ravel()])
                    errs.append(np.linalg.norm(np.asarray(corners).reshape(-1, 2) - uv, axis=1))
            e = np.concatenate(errs) if errs else np.zeros(0)
            med = np.median(e) if len(e) else float("nan")
            p90 = np.percentile(e, 90) if len(e) else float("nan")
            print(f"{name:24s} {split:5s} {w}x{h} {args.object}: wall {np.median(wall):.3f} s/frame (median; min "
                  f"{min(wall):.3f}), cpu {np.median(cpu):.3f} s/frame; corners: {len(e)} in {len(errs)} frames, "
                  f"median {med:.3f} px, p90 {p90:.3f} px")
            rows.append(f"| {name} | {split} | {n} | {np.median(wall):.3f} | {np.median(cpu):.3f} | {setup[1]:.1f} | "
                        f"{len(e)} / {len(errs)} | {med:.3f} | {p90:.3f} |")
    load = os.getloadavg()[0]
    if args.record:
        from results import record

        body = (f"{w}x{h}, object {args.object}, {args.occluders} occluders per test view, seed 0; one process, "
                f"one thread; load average {load:.1f} on {os.cpu_count()} cores during the run (a shared "
                "machine: CPU seconds are the steadier figure).\n\n"
                "| renderer | split | views | wall s/frame (median) | cpu s/frame (median) | setup cpu s | "
                "corners / frames | corner err median px | p90 px |\n|---|---|---|---|---|---|---|---|---|\n"
                + "\n".join(rows))
        record("synth speed", body)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
