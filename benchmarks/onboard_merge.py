"""Up + down onboarding captures merged into one model (nerfpose.reconstruct.onboard) against the up capture alone.

Per object (the built-in ``box``, the YCB banana and scissors and LM-O's duck of ../shared/data, each with a
distinct underside):
two synthetic captures of the same object (nerfpose.synth.generate: ``--frames`` hemisphere frames each,
the second ``flip``: resting on another stable face), written as BOP onboarding sequences
``onboarding_static/obj_000001_up|down`` with their exact masks and camera poses, then
``reconstruct_onboarding``. Printed per object:

* registration down -> up: ICP fitness / RMSE (mm), silhouette IoU in the up and down frames, the number
  of other candidates as good (ambiguous), and its error against the GT turn-over (deg, % of the GT
  diameter at the model's vertices; symmetry-aware);
* the share of the merged model's surface the up frames / both captures see;
* chamfer (% of the GT diameter; the mean of both one-sided mean distances between 30000 surface samples,
  as benchmarks/reconstruct_quality.py) of the up-only model (``nerfpose reconstruct`` of the up capture
  alone with the merged field's settings, closed at the board) and of the merged model, over the whole surface, and the one-sided GT -> model distance
  over the GT underside alone (the lowest 20 % of the object's height as it stands in the up capture);
  each model put into the GT model frame by one rigid alignment from its up frames' pseudo-GT and GT poses;
* the down capture's pseudo-GT pose errors under that one alignment (from the up frames only: the down
  frames take no part in it): median and max rotation (deg) and translation (% diameter), symmetry-aware;
* wall and CPU seconds (one process; the load average before / after is printed with them).

    OMP_NUM_THREADS=1 python benchmarks/onboard_merge.py [--objects box banana scissors] [--frames 20] [--size 320x240]
        [--iters 400] [--single-iters 250] [--seed 0] [--work DIR] [--record "onboard_merge"]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from reconstruct_quality import _T, alignment, chamfer_mm  # noqa: E402

from nerfpose.datasets import bop_io, onboarding  # noqa: E402
from nerfpose.geometry import rotation_angle_deg  # noqa: E402
from nerfpose.reconstruct.onboard import OnboardConfig, reconstruct_onboarding  # noqa: E402
from nerfpose.reconstruct.run import reconstruct  # noqa: E402
from nerfpose.reconstruct.train import ReconstructConfig  # noqa: E402
from nerfpose.synth.generate import SynthConfig, make_capture  # noqa: E402
from nerfpose.synth.objects import get_object  # noqa: E402

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
OBJECTS = {
    "box": dict(object="box"),
    "banana": dict(object=str(SHARED / "ycb_textured_meshes_pybullet" / "YcbBanana"), mesh_units="m"),
    "scissors": dict(object=str(SHARED / "ycb_textured_meshes_pybullet" / "YcbScissors"), mesh_units="m"),
    # LM-O's duck (obj 9; vertex colours, mm, +z up as it stands on its flat base)
    "duck": dict(object=str(SHARED / "bop" / "lmo" / "models" / "obj_000009.ply"), mesh_units="mm"),
}
UNDERSIDE_FRAC = 0.2


def _sym_list(obj) -> list[np.ndarray]:
    return [np.eye(4)] + [np.asarray(S) for S in obj.symmetries_discrete]


def pose_errors(pseudo: dict, gt: dict, A: np.ndarray, syms: list[np.ndarray], diam: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame rotation (deg) and translation (% diam) errors of pseudo-GT @ inv(A) against GT (the
    best of the GT's discrete symmetries)."""
    inv = np.linalg.inv(A)
    rots, trs = [], []
    for i in sorted(set(pseudo) & set(gt)):
        e = _T(pseudo[i][0]) @ inv
        best = None
        for S in syms:
            g = _T(gt[i][0]) @ S
            r = float(rotation_angle_deg(e[:3, :3], g[:3, :3]))
            t = float(np.linalg.norm(e[:3, 3] - g[:3, 3])) / diam * 100
            if best is None or r < best[0]:
                best = (r, t)
        rots.append(best[0])
        trs.append(best[1])
    return np.array(rots), np.array(trs)


def registration_error(T: np.ndarray, B_u: np.ndarray, B_d: np.ndarray, syms: list[np.ndarray], gt_v: np.ndarray,
                       diam: float) -> tuple[float, float]:
    """A registration ``up_world_from_down_world`` against the GT turn-over (``B_u``, ``B_d``: GT
    board_from_obj of the two captures), the GT symmetry nearest in rotation: (rotation error deg, mean
    displacement of the GT model's vertices in % of ``diam``)."""
    reg_deg, reg_pct = 1e9, 1e9
    for S in syms:
        Tg = B_u @ np.linalg.inv(B_d @ S)
        a = float(rotation_angle_deg(T[:3, :3], Tg[:3, :3]))
        p_down = gt_v @ B_d[:3, :3].T + B_d[:3, 3]  # the GT model in the down world
        d = float(np.linalg.norm(p_down @ (T[:3, :3] - Tg[:3, :3]).T + (T[:3, 3] - Tg[:3, 3]), axis=1).mean())
        if a < reg_deg:
            reg_deg, reg_pct = a, d / diam * 100
    return reg_deg, reg_pct


def underside_distance(gt_v, gt_f, gt_board_from_obj, v, f, n: int = 30000) -> float:
    """Mean distance (mm) from GT surface samples on the underside (lowest UNDERSIDE_FRAC of the height
    in the up capture's board frame) to the model's triangles (same frame as the GT)."""
    import open3d as o3d
    import trimesh

    pts = trimesh.sample.sample_surface(trimesh.Trimesh(gt_v, gt_f, process=False), n, seed=np.random.RandomState(3))[0]
    z = pts @ gt_board_from_obj[2, :3] + gt_board_from_obj[2, 3]  # board z, into the table: 0 at the bottom
    low = pts[z > z.min() + (1 - UNDERSIDE_FRAC) * (z.max() - z.min())]
    sc = o3d.t.geometry.RaycastingScene()
    sc.add_triangles(o3d.core.Tensor(np.asarray(v, np.float32)), o3d.core.Tensor(np.asarray(f, np.uint32)))
    return float(sc.compute_distance(o3d.core.Tensor(low.astype(np.float32))).numpy().mean())


def run_object(name: str, work: Path, args) -> dict | None:
    spec = OBJECTS[name]
    if name != "box" and not Path(spec["object"]).exists():
        print(f"skip {name}: {spec['object']} absent")
        return None
    w, h = args.size
    base = dict(frames=args.frames, test_frames=0, width=w, height=h, seed=args.seed, **spec)
    root, out = work / name / "ROOT", work / name / "OUT"
    caps = {}
    for side, flip in (("up", False), ("down", True)):
        caps[side] = make_capture(work / name / f"synth_{side}", SynthConfig(flip=flip, **base))
        onboarding.write_sequence(root, 1, side, caps[side].train_scene, overwrite=True)
    obj = get_object(spec["object"], units=spec.get("mesh_units", "mm"))
    gt_mesh = bop_io.load_ply(caps["up"].gt_dir / "models" / "obj_000001.ply")
    gt_v, gt_f = np.asarray(gt_mesh.vertices, np.float64), np.asarray(gt_mesh.faces)
    diam = float(bop_io.load_models_info(caps["up"].gt_dir / "models" / "models_info.json")[1].diameter)
    cfg = ReconstructConfig(iters=args.iters)
    load0, cpu0, t0 = os.getloadavg()[0], time.process_time(), time.perf_counter()
    res = reconstruct_onboarding(root, 1, out=out, cfg=cfg, overwrite=True,
                                 ocfg=OnboardConfig(single_iters=args.single_iters, tie_break=args.tie_break))
    wall, cpu, load1 = time.perf_counter() - t0, time.process_time() - cpu0, os.getloadavg()[0]
    B_u = np.asarray(caps["up"].info["board_from_obj"])
    B_d = np.asarray(caps["down"].info["board_from_obj"])
    syms = _sym_list(obj)
    reg_deg, reg_pct = registration_error(res.up_world_from_down_world, B_u, B_d, syms, gt_v, diam)
    seqs = {s: onboarding.sequence_dir(out, 1, s) for s in ("up", "down")}
    pseudo = {s: bop_io.load_scene_gt(seqs[s] / "scene_gt.json") for s in seqs}
    gt = {s: bop_io.load_scene_gt(caps[s].train_scene / "scene_gt.json") for s in seqs}
    A, up_rot_max, up_tr_max = alignment(pseudo["up"], gt["up"])
    d_rot, d_tr = pose_errors(pseudo["down"], gt["down"], A, syms, diam)
    u_rot, u_tr = pose_errors(pseudo["up"], gt["up"], A, syms, diam)
    m = res.model
    v_m = m.vertices @ A[:3, :3].T + A[:3, 3]  # merged model in the GT model frame
    # the up-only pipeline: `nerfpose reconstruct` of the up capture alone, the merged field's settings
    t1, cpu1 = time.perf_counter(), time.process_time()
    uponly = work / name / "UPONLY"
    ru = reconstruct(caps["up"].train_scene, out=uponly, cfg=ReconstructConfig(iters=args.iters), overwrite=True)
    wall_u, cpu_u = time.perf_counter() - t1, time.process_time() - cpu1
    um = ru.model
    A_u, _, _ = alignment(bop_io.load_scene_gt(uponly / "train" / "000001" / "scene_gt.json"), gt["up"])
    v_u = um.vertices @ A_u[:3, :3].T + A_u[:3, 3]
    # the registration's own single-capture up model (density only, fewer steps), for reference
    rm = res.up_model
    A_r = np.linalg.inv(B_u) @ rm.board_from_obj  # same board world as the GT: gtobj_from_obj exactly
    v_r = rm.vertices @ A_r[:3, :3].T + A_r[:3, 3]
    row = {
        "object": name if args.tie_break == "iou" else f"{name} (tie-break turn_over)", "frames": f"{len(gt['up'])}+{len(gt['down'])}", "diameter_mm": diam,
        "reg": res.report["registration"]["best"], "ambiguous": len(res.report["registration"]["ambiguous_fits"]),
        "reg_err_deg": reg_deg, "reg_err_pct": reg_pct,
        "seen": res.report["surface_seen"],
        "chamfer_up_pct": chamfer_mm(v_u, um.faces, gt_v, gt_f) / diam * 100,
        "chamfer_reg_up_pct": chamfer_mm(v_r, rm.faces, gt_v, gt_f) / diam * 100,
        "wall_up_only_s": wall_u, "cpu_up_only_s": cpu_u,
        "chamfer_merged_pct": chamfer_mm(v_m, m.faces, gt_v, gt_f) / diam * 100,
        "under_up_pct": underside_distance(gt_v, gt_f, B_u, v_u, um.faces) / diam * 100,
        "under_merged_pct": underside_distance(gt_v, gt_f, B_u, v_m, m.faces) / diam * 100,
        "down_rot_med": float(np.median(d_rot)), "down_rot_max": float(d_rot.max()),
        "down_tr_med": float(np.median(d_tr)), "down_tr_max": float(d_tr.max()),
        "up_rot_max": float(u_rot.max()), "up_tr_max": float(u_tr.max()),
        "diam_err_pct": (m.diameter - diam) / diam * 100,
        "wall_s": wall, "cpu_s": cpu, "load": (load0, load1), "timings": res.report["timings"],
    }
    (work / name / "row.json").write_text(json.dumps(row, indent=2, default=float))
    return row


def table(rows: list[dict], args) -> str:
    head = ("| object | frames up+down | ICP fitness / RMSE mm | silhouette IoU up / down | ambiguous | "
            "registration err deg / % diam | surface seen up / both | chamfer up-only % | chamfer merged % | "
            "underside GT->model up-only % / merged % | down pseudo-GT err median / max: deg, % diam | "
            "registration's up model chamfer % | wall s (CPU s) merged / up-only |\n|" + "---|" * 13)
    lines = [head]
    for r in rows:
        g = r["reg"]
        lines.append(
            f"| {r['object']} | {r['frames']} | {g['icp_fitness']:.3f} / {g['icp_rmse_mm']:.2f} | "
            f"{g['silhouette_iou_up']:.3f} / {g['silhouette_iou_down']:.3f} | {r['ambiguous']} | "
            f"{r['reg_err_deg']:.2f} / {r['reg_err_pct']:.2f} | {r['seen']['up']:.1%} / {r['seen']['both']:.1%} | "
            f"{r['chamfer_up_pct']:.2f} | {r['chamfer_merged_pct']:.2f} | {r['under_up_pct']:.2f} / "
            f"{r['under_merged_pct']:.2f} | {r['down_rot_med']:.2f} / {r['down_rot_max']:.2f} deg, "
            f"{r['down_tr_med']:.2f} / {r['down_tr_max']:.2f} % | {r['chamfer_reg_up_pct']:.2f} | "
            f"{r['wall_s']:.0f} ({r['cpu_s']:.0f}) / {r['wall_up_only_s']:.0f} ({r['cpu_up_only_s']:.0f}) |")
    loads = ", ".join(f"{r['object']} {r['load'][0]:.1f} -> {r['load'][1]:.1f}" for r in rows)
    lines.append("")
    lines.append(f"Synthetic captures ({args.frames} frames each, {args.size[0]}x{args.size[1]}, seed {args.seed}; "
                 f"the down capture `flip`), exact masks and camera poses; fits: {args.single_iters} steps per "
                 f"capture alone for the registration (density only), {args.iters} for the merged field (surface "
                 f"stage at 0.7) and for the up-only model (`nerfpose reconstruct` of the up capture, the same "
                 f"settings). "
                 f"Chamfer: mean of both one-sided mean sample distances (30000 samples, floor about half the "
                 f"sample spacing), % of the GT diameter, after one rigid alignment from the up frames' "
                 f"pseudo-GT and GT poses (the down frames' errors are under that same alignment). Underside: "
                 f"GT samples in the lowest {UNDERSIDE_FRAC:.0%} of the height (as the object stands in the up "
                 f"capture) to the model's surface. Load average before -> after on "
                 f"{os.cpu_count()} cores: {loads}. Tuning: the registration's tie rule (`ambiguity_rel`, the "
                 f"`tie_break` choice) was set looking at the box capture of seed 0 (tuning data for it); nothing "
                 f"was tuned on the banana, the scissors or the duck.")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--objects", nargs="*", default=list(OBJECTS), choices=list(OBJECTS))
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--size", type=lambda s: tuple(int(x) for x in s.split("x")), default=(320, 240))
    ap.add_argument("--iters", type=int, default=400)
    ap.add_argument("--single-iters", type=int, default=250)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", default="/work/scratch/onboard/bench")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--tie-break", choices=("iou", "turn_over"), default="iou",
                    help="registration fits the silhouettes cannot tell apart: reconstruct --tie-break")
    ap.add_argument("--record", default=None, metavar="SECTION", help="write the table into RESULTS.md")
    ap.add_argument("--rows-from", nargs="*", default=[], metavar="ROW_JSON",
                    help="rows of earlier runs of this script (WORK/OBJECT/row.json) to add to the table")
    ap.add_argument("--note", default="", help="a sentence for the table's text")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    work = Path(args.work)
    rows = []
    for name in args.objects:
        r = run_object(name, work, args)
        if r is not None:
            rows.append(r)
            print(table([r], args).split("\n\n")[0], flush=True)
    rows += [json.loads(Path(f).read_text()) for f in args.rows_from]
    text = table(rows, args) + (f" {args.note}" if args.note else "")
    from results import report

    report(text, args.record if rows else None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
