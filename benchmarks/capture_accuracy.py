"""Capture accuracy on ``nerfpose synth`` captures: board poses, self-calibration and COLMAP vs GT.

Usage: python benchmarks/capture_accuracy.py [--presets] [--seeds 0 1 2] [--objects blob box cylinder]
                                             [--distortion off on] [--frames 150] [--colmap-frames 20]
                                             [--work DIR]

The issue's full set by default: ``nerfpose synth`` captures with the generator's defaults (150 frames,
640x480, hemisphere path, the object standing on the board and hiding part of it) of several objects
(box included) and 3 seeds, each without and with lens distortion (``distortion=True``). For each:
``nerfpose capture`` with the true camera.json (pose errors: rotation deg, translation mm of
cam_R_w2c / cam_t_w2c against gt/train/000001/scene_camera.json) and with --calibrate (focal error %,
principal point error px, the distortion model kept, and the pose errors with the calibrated
intrinsics). Prints one table row per capture and the criteria over all of them. With
``--colmap-frames`` > 0, the COLMAP path on the first object/seed: board made unusable (a board.yaml
with another dictionary) -> relative rotation error over all pairs after similarity alignment; board
usable -> metric scale error (camera-distance ratios).

Captures already in ``--work`` are reused (synthesis takes 30-60 s per capture on one core).

``--presets``: instead, the trajectory presets at both image sizes (issue 30): ``handheld_far`` (24
frames: small, foreshortened markers, the whole board in view) and the default ``hemisphere`` (30
frames), at 640x480 and 1280x720, for the TUNING captures (the settings were chosen on these) and
the HELD_OUT ones (other objects and seeds, not looked at while choosing). Per capture: frames with
the whole board in view and how many of them were kept, rotation / translation error of the kept
frames (median, max), ChArUco corners per frame (recovered ones among them) and the drop reasons;
recorded in benchmarks/RESULTS.md ("capture presets").

``--presets --renderer pbr``: the same table on physically based captures (``nerfpose synth --renderer
pbr``, one thread, ~10 s per 640x480 frame), for the captures of ``--captures`` (default PBR_HELD_OUT:
objects and seeds nobody tuned capture or the PBR look on, 8-12 frames each); recorded
as "capture presets (pbr)". ``--synth-only`` only synthesises the captures (to render them in two
processes sharing ``--work``; a later run without it reuses them, captures and records).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import guard
import numpy as np

from nerfpose.capture.board import load_board, save_board
from nerfpose.capture.colmap import umeyama
from nerfpose.capture.run import CaptureConfig, run_capture
from nerfpose.datasets.bop_io import load_scene_camera
from nerfpose.geometry import invert_T, rotation_angle_deg
from nerfpose.metrics import camera_pose_errors
from nerfpose.synth.generate import SynthConfig, make_capture


def pose_errors(scene: Path, gt_scene: Path) -> tuple[np.ndarray, np.ndarray, int]:
    """Rotation (deg) and ``cam_from_world`` translation (mm) errors (N,) of the scene's cameras against
    the GT scene's (:func:`nerfpose.metrics.camera_pose_errors`), and the number of GT frames."""
    gt = load_scene_camera(gt_scene / "scene_camera.json")
    sc = load_scene_camera(scene / "scene_camera.json")
    err = camera_pose_errors({i: c.cam_from_world for i, c in sc.items()},
                             {i: c.cam_from_world for i, c in gt.items()})
    return err.rot_deg, err.t_mm, len(gt)


def colmap_figures(root: Path, work: Path) -> None:
    cap = root / "capture"
    gt = load_scene_camera(root / "gt" / "train" / "000001" / "scene_camera.json")
    spec = load_board(cap / "board.yaml")
    from dataclasses import replace

    save_board(work / "wrong.yaml", replace(spec, dictionary="DICT_4X4_50"))
    for name, board in (("board unusable", work / "wrong.yaml"), ("board usable", cap / "board.yaml")):
        out = work / f"colmap_{name.split()[1]}"
        t0 = time.perf_counter()
        rep = run_capture(CaptureConfig(input=cap / "frames", out=out, board=board, camera=cap / "camera.json",
                                        poses="colmap", matching="sequential"))
        dt = time.perf_counter() - t0
        sc = load_scene_camera(out / "scene_camera.json")
        ids = sorted(sc)
        # similarity alignment of the camera centres to GT, then relative rotations over all pairs
        c = np.stack([invert_T(sc[i].cam_from_world)[:3, 3] for i in ids])
        g = np.stack([invert_T(gt[i].cam_from_world)[:3, 3] for i in ids])
        s, R, t = umeyama(c, g)
        rel = [rotation_angle_deg(sc[b].R_cam_from_world @ sc[a].R_cam_from_world.T, gt[b].R_cam_from_world @ gt[a].R_cam_from_world.T)
               for a in ids for b in ids if a < b]
        absr = [rotation_angle_deg(sc[i].R_cam_from_world @ R.T, gt[i].R_cam_from_world) for i in ids]
        dc = np.linalg.norm(c[:, None] - c[None], axis=-1)
        dg = np.linalg.norm(g[:, None] - g[None], axis=-1)
        iu = np.triu_indices(len(ids), 1)
        scale_err = float(np.median(dc[iu] / dg[iu]) - 1) * 100
        print(f"  COLMAP, {name}: {len(ids)}/{len(gt)} registered, metric={rep['metric']}, "
              f"relative rotation median {np.median(rel):.4f} max {np.max(rel):.4f} deg, rotation after Sim3 "
              f"median {np.median(absr):.4f} deg, " + (f"scale error {scale_err:+.3f} % " if rep["metric"] else "")
              + f"({dt:.0f} s)")


# (object, seed): the settings of issue 30 (corner fit, keep rule, 2x re-detection) were chosen on TUNING
# only. cylinder s5 and dark s6 were the first held-out set; the 2x re-detection of small markers was
# added after looking at its two dropped frames, so they are tuning data now and the held-out set is
# new (thin s7 and the real fuze-bottle mesh of ../shared/data, 0.215 m tall, s8).
SHARED = Path(os.environ.get("NERFPOSE_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
TUNING = [("blob", 0), ("box", 1), ("cylinder", 5), ("dark", 6)]
HELD_OUT = [("thin", 7), ("pyrender_fuze_bottle/fuze.obj", 8)]
PRESETS = [("handheld_far", 24), ("hemisphere", 30)]
# PBR captures (object, seed, trajectory, size): none of these objects/seeds was used to tune capture
# (TUNING, HELD_OUT above) or the PBR renderer's look (seeds 1-3).
# Frames per capture: few (a PBR 1280x720 frame takes ~1 min wall on a loaded core).
PBR_HELD_OUT = [("box", 11, "handheld_far", "640x480", 12), ("box", 11, "hemisphere", "640x480", 12),
                ("dark", 12, "handheld_far", "640x480", 12), ("dark", 12, "hemisphere", "640x480", 12),
                ("thin", 13, "handheld_far", "1280x720", 12), ("thin", 13, "hemisphere", "1280x720", 8)]
SIZES = [(640, 480), (1280, 720)]


def board_in_view(gt_scene: Path, cap: Path) -> dict[int, bool]:
    """Per frame: do all four outer corners of the board's pattern project inside the image (GT pose)?"""
    spec = load_board(cap / "board.yaml")
    cam = json.loads((cap / "camera.json").read_text())
    K = np.array(cam["cam_K"]).reshape(3, 3)
    W, H = cam["width"], cam["height"]
    bw, bh = spec.size_mm
    outline = np.array([[0, 0, 0], [bw, 0, 0], [bw, bh, 0], [0, bh, 0.0]])
    out = {}
    for i, c in load_scene_camera(gt_scene / "scene_camera.json").items():
        q = (outline @ c.R_cam_from_world.T + c.t_cam_from_world) @ K.T
        uv = q[:, :2] / q[:, 2:]
        out[i] = bool(uv.min() >= 0 and uv[:, 0].max() <= W - 1 and uv[:, 1].max() <= H - 1)
    return out


def preset_captures(renderer: str, captures: list[str] | None, frames: int | None) -> list[tuple]:
    """(split, object, seed, trajectory, (W, H), frames) of the preset table for ``renderer``.

    basic: TUNING and HELD_OUT x PRESETS x SIZES (frames per preset, or ``frames``); pbr: ``captures``
    ("object:seed:trajectory:WxH[:frames]" each; default PBR_HELD_OUT), all held out, ``frames`` (default
    12) each unless the capture names its own (PBR_HELD_OUT does).
    """
    if renderer == "basic" and not captures:
        return [(split, obj, seed, traj, (W, H), frames or n) for split, sets in (("tuning", TUNING), ("held-out", HELD_OUT))
                for obj, seed in sets for traj, n in PRESETS for W, H in SIZES]
    spec = [c.split(":") for c in captures] if captures else [(o, str(s), t, z, str(n)) for o, s, t, z, n in PBR_HELD_OUT]
    out = []
    for c in spec:
        if len(c) not in (4, 5):
            raise SystemExit(f"--captures wants object:seed:trajectory:WxH[:frames], got {':'.join(c)!r}")
        W, H = (int(v) for v in c[3].split("x"))
        out.append(("held-out", c[0], int(c[1]), c[2], (W, H), int(c[4]) if len(c) == 5 else frames or 12))
    return out


def preset_figures(work: Path, renderer: str = "basic", captures: list[str] | None = None,
                   frames: int | None = None, synth_only: bool = False) -> None:
    """The issue-30 table: presets x sizes x (tuning, held-out) captures, rendered by ``renderer``."""
    from collections import Counter

    from results import record

    rows = []
    agg = {"tuning": [], "held-out": []}
    t_synth = []
    for split, obj, seed, traj, (W, H), n_frames in preset_captures(renderer, captures, frames):
        mesh = obj.endswith((".obj", ".ply"))
        if mesh and not (SHARED / obj).is_file():
            print(f"skipped {obj}: {SHARED / obj} not present")
            continue
        name = Path(obj).stem if mesh else obj
        root = work / (f"{name}_{seed}_{traj}_{W}x{H}" if renderer == "basic"
                       else f"{name}_{seed}_{traj}_{W}x{H}_{renderer}_{n_frames}")
        if not (root / "gt" / "synth_info.json").exists():
            t0 = time.process_time()
            make_capture(root, SynthConfig(object=str(SHARED / obj) if mesh else obj,
                                           mesh_units="m" if mesh else "mm", frames=n_frames,
                                           test_frames=0, seed=seed, trajectory=traj, width=W, height=H,
                                           renderer=renderer))
            t_synth.append(f"{name} s{seed} {traj} {W}x{H}: {(time.process_time() - t0) / n_frames:.1f}")
            print(f"synthesised {root.name}: {t_synth[-1]} s CPU/frame", flush=True)
        if synth_only:
            continue
        cap = root / "capture"
        gts = root / "gt" / "train" / "000001"
        t0 = time.perf_counter()
        rep = run_capture(CaptureConfig(input=cap / "frames", out=root / "scene", board=cap / "board.yaml",
                                        camera=cap / "camera.json"))
        dt = time.perf_counter() - t0
        rot, tr, n = pose_errors(root / "scene", gts)
        sc = load_scene_camera(root / "scene" / "scene_camera.json")
        inview = board_in_view(gts, cap)
        n_in = sum(inview.values())
        kept_in = sum(1 for i in sc if inview.get(i))
        fr = rep["frames"]
        nc = np.mean([f["n_corners"] for f in fr])
        nrec = np.mean([f["n_recovered"] for f in fr])
        drops = dict(Counter(f["reason"] for f in fr if not f["kept"]))
        # the keep rule's prediction against the truth: measured error / predicted RMS error
        gt = load_scene_camera(gts / "scene_camera.json")
        pred = {f["index"]: f["rot_std_deg"] for f in fr if f["kept"] and f["rot_std_deg"]}
        ratio = np.array([rotation_angle_deg(sc[i].R_cam_from_world, gt[i].R_cam_from_world) / pred[i] for i in sc if i in pred])
        agg[split].append((rot, tr, n_in, kept_in, ratio))
        rows.append(f"| {split} | {name} s{seed} | {traj} | {W}x{H} | {kept_in}/{n_in} | {len(rot)}/{n} | "
                    f"{np.median(rot):.4f} | {rot.max():.4f} | {np.median(tr):.3f} | {tr.max():.3f} | "
                    f"{nc:.1f} ({nrec:.1f}) | {np.median(ratio):.2f} / {ratio.max():.2f} | {drops or '-'} | "
                    f"{dt:.0f} |")
        print(rows[-1], flush=True)
        for f in fr:
            if not f["kept"]:
                print(f"  dropped frame {f['index']} (whole board in view: {inview.get(f['index'])}): "
                      f"{f['reason']}: {f.get('why')}", flush=True)
    lines = ["| set | object | trajectory | size | whole-board frames kept | all kept | rot med deg | rot max deg "
             "| tr med mm | tr max mm | corners/frame (recovered) | rot err / predicted RMS (med / max) | dropped | s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|", *rows, ""]
    for split, a in agg.items():
        if not a:
            continue
        r = np.concatenate([x[0] for x in a])
        t = np.concatenate([x[1] for x in a])
        n_in = sum(x[2] for x in a)
        k_in = sum(x[3] for x in a)
        q = np.concatenate([x[4] for x in a])
        lines.append(f"- {split}: whole-board frames kept {k_in}/{n_in} ({100 * k_in / max(n_in, 1):.1f} %, goal >= 95 %), "
                     f"rotation median {np.median(r):.4f} deg (<= 0.05), translation median {np.median(t):.3f} mm "
                     f"(<= 0.3), worst kept {r.max():.3f} deg (<= 0.5); rotation error / predicted RMS error: median "
                     f"{np.median(q):.2f}, 99th percentile {np.percentile(q, 99):.2f}, max {q.max():.2f} (the keep rule "
                     "bounds 3x the predicted RMS)")
    if synth_only:
        return
    if renderer == "basic" and not captures:
        lines.append(f"- tuning = {TUNING}, held-out = {HELD_OUT} (object, seed; the mesh under ../shared/data); "
                     "cylinder s5 / dark s6 were held out first and are tuning since the 2x re-detection was added "
                     "after looking at them; known intrinsics; seconds = capture only, under load (2 shared cores)")
    else:
        held = ("every capture held out: objects and seeds used neither to tune capture (blob s0, box s1, cylinder "
                "s5, dark s6, thin s7, fuze s8) nor the PBR look (seeds 1-3)" if not captures
                else f"captures {captures} (given on the command line)")
        lines.append(f"- renderer {renderer} (pbr: Mitsuba, SynthConfig's spp, one thread); {held}; known intrinsics; "
                     "seconds = capture only, under load (2 shared cores)"
                     + (f"; synthesis s CPU/frame: {'; '.join(t_synth)}" if t_synth else ""))
    body = "\n".join(lines)
    print(body)
    record("capture presets" if renderer == "basic" and not captures else f"capture presets ({renderer})", body)


def calib_errors(K: np.ndarray, Kg: np.ndarray) -> tuple[float, float, np.ndarray]:
    """(worst focal error %, worst principal point error px, (dcx, dcy) px) of K against the true Kg."""
    fe = 100 * max(abs(K[0, 0] / Kg[0, 0] - 1), abs(K[1, 1] / Kg[1, 1] - 1))
    d = K[:2, 2] - Kg[:2, 2]
    return fe, float(np.abs(d).max()), d


#: the figures ``--guard`` checks (the known-intrinsics poses and the self-calibration), tolerance absolute
GUARDED = {"known/rot_deg_median": guard.Limit(0.01, "lower"), "known/rot_deg_max": guard.Limit(0.1, "lower"),
           "known/t_mm_median": guard.Limit(0.05, "lower"), "calib/focal_err_pct_max": guard.Limit(0.1, "lower"),
           "calib/pp_err_px_max": guard.Limit(0.5, "lower")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--objects", nargs="+", default=["blob", "box", "cylinder"])
    ap.add_argument("--distortion", nargs="+", choices=("off", "on"), default=["off", "on"])
    ap.add_argument("--frames", type=int, default=SynthConfig.frames, help="frames per capture (synth default)")
    ap.add_argument("--colmap-frames", type=int, default=20)
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--presets", action="store_true", help="the trajectory-preset table (see above) instead")
    ap.add_argument("--renderer", choices=("basic", "pbr"), default="basic", help="--presets: synth renderer")
    ap.add_argument("--captures", nargs="+", default=None,
                    help="--presets: object:seed:trajectory:WxH[:frames] each (pbr default: PBR_HELD_OUT)")
    ap.add_argument("--preset-frames", type=int, default=None, help="--presets: frames per capture")
    ap.add_argument("--synth-only", action="store_true", help="--presets: only synthesise the captures")
    guard.add_arguments(ap)
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="capture_bench_"))
    work.mkdir(parents=True, exist_ok=True)
    if args.presets:
        preset_figures(work, args.renderer, args.captures, args.preset_frames, args.synth_only)
        return 0
    all_rot, all_tr, worst = [], [], 0.0
    f_err, pp_err, rows = [], [], []
    hdr = (f"{'object':9s} {'seed':>4s} {'dist':>4s} {'kept':>7s} | {'rot med':>8s} {'rot max':>8s} {'tr med':>7s} "
           f"{'tr max':>7s} | {'model':10s} {'rms px':>6s} {'focal %':>7s} {'dcx px':>6s} {'dcy px':>6s} "
           f"{'rot med':>8s} {'tr med':>7s} {'time':>5s}")
    print("known intrinsics (deg, mm) | self-calibration (focal %, principal point px, poses with them)")
    print(hdr)
    for obj in args.objects:
        for dist in args.distortion:
            for seed in args.seeds:
                root = work / f"{obj}_{seed}_{'d' if dist == 'on' else 'p'}"
                if not (root / "capture").exists():
                    make_capture(root, SynthConfig(object=obj, frames=args.frames, test_frames=0, seed=seed,
                                                   distortion=dist == "on"))
                cap = root / "capture"
                gts = root / "gt" / "train" / "000001"
                t0 = time.perf_counter()
                rep = run_capture(CaptureConfig(input=cap / "frames", out=root / "scene", board=cap / "board.yaml",
                                                camera=cap / "camera.json"))
                rot, tr, n = pose_errors(root / "scene", gts)
                all_rot.append(rot)
                all_tr.append(tr)
                worst = max(worst, float(rot.max()))
                repc = run_capture(CaptureConfig(input=cap / "frames", out=root / "scene_cal",
                                                 board=cap / "board.yaml", calibrate=True))
                dt = time.perf_counter() - t0
                intr = repc["intrinsics"]
                K = np.array(intr["cam_K"]).reshape(3, 3)
                Kg = np.array(json.loads((cap / "camera.json").read_text())["cam_K"]).reshape(3, 3)
                fe, pe, d = calib_errors(K, Kg)
                f_err.append(fe)
                pp_err.append(pe)
                rc, tc, _ = pose_errors(root / "scene_cal", gts)
                print(f"{obj:9s} {seed:4d} {dist:>4s} {len(rot):3d}/{n:<3d} | {np.median(rot):8.4f} {rot.max():8.4f} "
                      f"{np.median(tr):7.3f} {tr.max():7.3f} | {intr['dist_model']:10s} {intr['rms_px']:6.3f} "
                      f"{fe:7.3f} {d[0]:+6.2f} {d[1]:+6.2f} {np.median(rc):8.4f} {np.median(tc):7.3f} {dt:4.0f}s",
                      flush=True)
                rows.append(rep["summary"]["dropped"])
    r = np.concatenate(all_rot)
    t = np.concatenate(all_tr)
    print(f"ALL known intrinsics ({len(all_rot)} captures): rotation median {np.median(r):.4f} deg (<= 0.05), "
          f"translation median {np.median(t):.3f} mm (<= 0.3), worst kept frame {worst:.3f} deg (<= 0.5)")
    print(f"ALL self-calibration: worst focal error {max(f_err):.3f} % (<= 0.5), worst principal point "
          f"{max(pp_err):.2f} px (<= 2), median principal point {np.median(pp_err):.2f} px")
    if args.colmap_frames > 0:
        root = work / f"colmap_{args.objects[0]}"
        if not (root / "capture").exists():
            make_capture(root, SynthConfig(object=args.objects[0], frames=args.colmap_frames, test_frames=0,
                                           seed=args.seeds[0]))
        colmap_figures(root, root)
    print(f"work folder: {work}")
    figures = {"known/rot_deg_median": float(np.median(r)), "known/rot_deg_max": worst,
               "known/t_mm_median": float(np.median(t)), "calib/focal_err_pct_max": max(f_err),
               "calib/pp_err_px_max": max(pp_err)}
    return guard.finish(args, "capture_accuracy", figures, GUARDED)


if __name__ == "__main__":
    sys.exit(main())
