"""Pose-estimation ablation on a synthetic capture (the shape of the paper's Table "Ablation", E1-E3).

For each training time budget (minutes on this machine) and each variant (with / without novel-view
augmentation), trains the regressor on the train split, predicts the test split with NeRF-PnP+RANSAC
and with plain PnP+RANSAC, and prints ADD-0.1d, 2 cm, 2 deg, BOP AR (``nerfpose eval``, when the
evaluator is installed) and the solver's median time per object. First, the solvers are run on the
ground-truth mask_visib + NOCS of the test split (what the solver alone achieves).

Examples:
    # the lead's CPU ablation (2 cores; about 2 x (5+10+20+40) minutes of training):
    python benchmarks/pose_ablation.py --data /tmp/abl --budgets 5,10,20,40
    # only the solver on GT inputs (seconds):
    python benchmarks/pose_ablation.py --data /tmp/abl --budgets ""
    # trained on an OBJ-NeRF reconstruction's NOCS (its own canonical frame; aligned to GT for grading):
    python benchmarks/pose_ablation.py --data /tmp/abl --train-root /tmp/abl/recon --budgets 40
    # full settings on a GPU:
    python benchmarks/pose_ablation.py --data /tmp/abl --budgets 10 --device cuda --crop-size 128 --batch-size 64

A budget is the training loop's wall time (steps, augmentation and novel-view renders included; the
one-off data preparation, about 10-20 s, is not). The canonical->GT offset for a reconstruction is
computed from the train frames' pseudo-GT and GT poses (the paper's protocol) until ``nerfpose align``
is used. The synthetic capture is made with ``nerfpose.synth.generate.make_capture`` when ``DATA/gt`` is
missing. Results: a table on stdout and ``OUT/ablation.json``. Load is whatever the machine has:
say so when quoting figures.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import cv2
import guard
import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def ensure_data(args) -> Path:
    gt = Path(args.data) / "gt"
    if not (gt / "test_targets_bop19.json").is_file():
        from nerfpose.synth.generate import SynthConfig, make_capture

        t0 = time.perf_counter()
        make_capture(args.data, SynthConfig(object=args.object, frames=args.frames, test_frames=args.test_frames,
                                            occluders=args.occluders, seed=args.seed, width=args.width,
                                            height=args.height))
        print(f"made synthetic capture {args.data} in {time.perf_counter() - t0:.0f} s", flush=True)
    return gt


def load_gt(gt_root: Path, split: str = "test"):
    from nerfpose.datasets import bop_io

    sd = gt_root / split / "000001"
    return (bop_io.load_scene_gt(sd / "scene_gt.json"), bop_io.load_scene_gt_info(sd / "scene_gt_info.json"),
            bop_io.load_scene_camera(sd / "scene_camera.json"), bop_io.load_test_targets(gt_root / "test_targets_bop19.json"))


def canon_from_gt(train_root: Path, gt_root: Path, obj_id: int) -> np.ndarray:
    """Rigid offset between the training data's object frame and the GT model frame, from the train
    frames' poses (pseudo-GT vs GT): ``cam_from_gt = cam_from_canon @ canon_from_gt``, averaged."""
    from nerfpose.datasets import bop_io
    from nerfpose.geometry import project_to_rotation

    a = bop_io.load_scene_gt(train_root / "train" / "000001" / "scene_gt.json")
    b = bop_io.load_scene_gt(gt_root / "train" / "000001" / "scene_gt.json")
    Ts = []
    for im in sorted(set(a) & set(b)):
        ga = [g for g in a[im] if g.obj_id == obj_id]
        gb = [g for g in b[im] if g.obj_id == obj_id]
        if ga and gb:
            Tc = np.eye(4)
            Tc[:3, :3], Tc[:3, 3] = ga[0].R, ga[0].t
            Tg = np.eye(4)
            Tg[:3, :3], Tg[:3, 3] = gb[0].R, gb[0].t
            Ts.append(np.linalg.inv(Tc) @ Tg)
    if not Ts:
        raise SystemExit("no common train frames to align the canonical frame to GT")
    Ts = np.array(Ts)
    T = np.eye(4)
    T[:3, :3] = project_to_rotation(Ts[:, :3, :3].mean(0))
    T[:3, 3] = np.median(Ts[:, :3, 3], axis=0)
    return T


def metrics(rows: dict, gt_root: Path, obj_id: int) -> dict:
    """rows: {(scene, im): (R, t)} best estimate per target image. ADD(-S)-0.1d, 2 cm, 2 deg."""
    from nerfpose.datasets import bop_io
    from nerfpose.geometry import rotation_angle_deg
    from nerfpose.metrics import add_error, adi_error

    gts, _, _, targets = load_gt(gt_root)
    mesh = bop_io.load_ply(gt_root / "models" / f"obj_{obj_id:06d}.ply")
    info = bop_io.load_models_info(gt_root / "models" / "models_info.json")[obj_id]
    sym = len(info.symmetries_discrete) > 0 or len(info.symmetries_continuous) > 0
    pts = np.asarray(mesh.vertices)[:: max(1, len(mesh.vertices) // 3000)]
    ok_add, ok_2cm, ok_2deg, adds = [], [], [], []
    for t in targets:
        if t.obj_id != obj_id:
            continue
        g = [x for x in gts[t.im_id] if x.obj_id == obj_id][0]
        est = rows.get((t.scene_id, t.im_id))
        if est is None:
            ok_add.append(False), ok_2cm.append(False), ok_2deg.append(False)
            continue
        R, tt = est
        e = (adi_error if sym else add_error)(R, tt, g.R, g.t, pts)
        adds.append(e)
        ok_add.append(e < 0.1 * info.diameter)
        ok_2cm.append(float(np.linalg.norm(np.asarray(tt) - g.t)) < 20.0)
        ok_2deg.append(float(rotation_angle_deg(np.asarray(R), g.R)) < 2.0)
    return {"ADD-0.1d": float(np.mean(ok_add)), "2cm": float(np.mean(ok_2cm)), "2deg": float(np.mean(ok_2deg)),
            "median_ADD_mm": float(np.median(adds)) if adds else float("nan"), "targets": len(ok_add)}


def gt_input_check(gt_root: Path, obj_id: int, solvers: list[str]) -> list[dict]:
    """Solvers on GT mask_visib + GT NOCS crops of the test split."""
    from nerfpose.datasets import bop_io
    from nerfpose.regress.data import CropSpec, find_nocs_mapping, warp
    from nerfpose.regress.functional import crop_affine, crop_K, decode_nocs_png, square_box
    from nerfpose.regress.solver import MeshMaskRenderer, SolverConfig, solve_pose

    gts, infos, cams, targets = load_gt(gt_root)
    sd = gt_root / "test" / "000001"
    mapping = find_nocs_mapping(gt_root, sd, obj_id)
    mesh = bop_io.load_ply(gt_root / "models" / f"obj_{obj_id:06d}.ply")
    rend = MeshMaskRenderer(mesh.vertices, mesh.faces, n_threads=1)
    spec = CropSpec(64)
    inputs = []
    for t in targets:
        gi = [i for i, x in enumerate(gts[t.im_id]) if x.obj_id == obj_id][0]
        m = bop_io.load_mask(sd / "mask_visib" / f"{t.im_id:06d}_{gi:06d}.png")
        nocs, _ = decode_nocs_png(cv2.imread(str(sd / "nocs" / f"{t.im_id:06d}_{gi:06d}.png"), cv2.IMREAD_UNCHANGED)[..., ::-1])
        A = crop_affine(*square_box(infos[t.im_id][gi].bbox_visib, spec.pad), spec.out_size)
        inputs.append((t, warp(m.astype(np.float32), A, spec.out_size), warp(nocs, A, spec.out_size, nearest=True),
                       crop_K(cams[t.im_id].K, A)))
    out = []
    for method in solvers:
        cfg = SolverConfig(method=method)
        rows, ms = {}, []
        for t, mp, nc, Kc in inputs:
            t0 = time.perf_counter()
            r = solve_pose(mp, nc, Kc, mapping, cfg, rend)
            ms.append(1e3 * (time.perf_counter() - t0))
            if r is not None:
                rows[(t.scene_id, t.im_id)] = (r.R, r.t)
        out.append({"run": "GT inputs", "solver": method, **metrics(rows, gt_root, obj_id),
                    "solver_ms_median": float(np.median(ms))})
    return out


def bop_ar(csv_path: Path, datasets_root: Path, out_dir: Path) -> float | None:
    try:
        import nerfpose.bop_eval.cli  # noqa: F401
    except ImportError:
        return None
    from nerfpose.app.cli import main

    rc = main(["eval", str(csv_path), "--datasets-root", str(datasets_root), "--out", str(out_dir)])
    f = out_dir / csv_path.stem / "scores_bop19.json"
    if rc != 0 or not f.is_file():
        return None
    return float(json.loads(f.read_text())["bop19_average_recall"])


def aligned_csv(src: Path, dst: Path, T_canon_from_gt: np.ndarray) -> dict:
    """Rewrite a CSV with poses mapped to the GT frame; returns the best estimate per image."""
    from nerfpose.datasets import bop_io

    res = bop_io.load_results_csv(src)
    for k in range(len(res)):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = res.R[k], res.t[k]
        T = T @ T_canon_from_gt
        res.R[k], res.t[k] = T[:3, :3], T[:3, 3]
    dst.parent.mkdir(parents=True, exist_ok=True)
    bop_io.save_results_csv(dst, res)
    best: dict = {}
    for k in np.argsort(-res.score, kind="stable"):
        key = (int(res.scene_id[k]), int(res.im_id[k]))
        best.setdefault(key, (res.R[k], res.t[k]))
    return best


#: the figures ``--guard`` checks per solver on GT inputs, with their tolerance (absolute)
GUARDED = {"ADD-0.1d": guard.Limit(0.02, "higher"), "2deg": guard.Limit(0.05, "higher"),
           "median_ADD_mm": guard.Limit(0.2, "lower")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="synthetic capture folder (DATA/gt is the BOP root)")
    p.add_argument("--train-root", default=None, help="BOP root with train/ + nocs/ to train on (default DATA/gt)")
    p.add_argument("--out", default=None, help="output folder (default DATA/ablation)")
    p.add_argument("--budgets", default="5,10,20,40", help="training minutes, comma-separated ('' = GT check only)")
    p.add_argument("--variants", default="novel,real", help="novel (with novel views), real (without)")
    p.add_argument("--solvers", default="nerf-pnp,pnp")
    p.add_argument("--mask-dir", default="mask_visib", help="training masks (e.g. the labeling stage's)")
    p.add_argument("--obj-id", type=int, default=1)
    p.add_argument("--object", default="blob")
    p.add_argument("--frames", type=int, default=150)
    p.add_argument("--test-frames", type=int, default=50)
    p.add_argument("--occluders", type=int, default=2)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="auto")
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--crop-size", type=int, default=64)
    p.add_argument("--batch-size", type=int, default=None, help="default: TrainConfig's")
    p.add_argument("--lr", type=float, default=None, help="peak learning rate (default: TrainConfig's)")
    p.add_argument("--nocs-loss", choices=("l2", "l1"), default=None, help="default: TrainConfig's")
    p.add_argument("--pretrained", default=None)
    guard.add_arguments(p)
    args = p.parse_args(argv)

    from nerfpose.regress.predict import PredictConfig, predict
    from nerfpose.regress.solver import SolverConfig
    from nerfpose.regress.train import TrainConfig, train

    gt_root = ensure_data(args)
    train_root = Path(args.train_root) if args.train_root else gt_root
    out = Path(args.out) if args.out else Path(args.data) / "ablation"
    out.mkdir(parents=True, exist_ok=True)
    solvers = [s for s in args.solvers.split(",") if s]
    results = gt_input_check(gt_root, args.obj_id, solvers)
    for r in results:
        print(json.dumps(r), flush=True)
    T_align = np.eye(4) if train_root.resolve() == gt_root.resolve() else canon_from_gt(train_root, gt_root, args.obj_id)
    budgets = [float(b) for b in args.budgets.split(",") if b.strip()]
    for variant in [v for v in args.variants.split(",") if v]:
        for minutes in budgets:
            tag = f"{variant}{minutes:g}m"
            ck_dir = out / f"ck-{tag}"
            opt = {k: v for k, v in (("batch_size", args.batch_size), ("lr", args.lr), ("nocs_norm", args.nocs_loss))
                   if v is not None}
            cfg = TrainConfig(root=str(train_root), obj_id=args.obj_id, out_dir=str(ck_dir), crop_size=args.crop_size,
                              **opt, time_budget_s=60 * minutes,
                              novel_views=(variant == "novel"), device=args.device, threads=args.threads,
                              pretrained=args.pretrained, seed=args.seed, checkpoint_every_s=600, keep_resume=False,
                              images_root=str(gt_root), mask_dir=args.mask_dir)
            t0 = time.perf_counter()
            summ = train(cfg)
            print(f"trained {tag}: {summ['steps']} steps, {summ['median_s_per_step']:.2f} s/step, "
                  f"{time.perf_counter() - t0:.0f} s", flush=True)
            for solver in solvers:
                method = f"{tag}-{solver}"
                pc = PredictConfig(root=str(gt_root), split="test", method=method, out_dir=str(out / "raw"),
                                   checkpoints=[str(ck_dir)], solver=SolverConfig(method=solver), refine=False,
                                   device=args.device,
                                   threads=args.threads, obj_id=args.obj_id)
                ps = predict(pc)
                final = out / "csv" / Path(ps["csv"]).name
                best = aligned_csv(Path(ps["csv"]), final, T_align)
                row = {"run": tag, "variant": variant, "minutes": minutes, "solver": solver, "steps": summ["steps"],
                       "s_per_step": summ["median_s_per_step"], **metrics(best, gt_root, args.obj_id),
                       "solver_ms_median": ps["median_solver_ms"], "image_s_median": ps["median_image_s"],
                       "BOP_AR": bop_ar(final, Path(args.data), out / "eval")}
                results.append(row)
                print(json.dumps(row), flush=True)
    cols = ["run", "solver", "ADD-0.1d", "2cm", "2deg", "BOP_AR", "median_ADD_mm", "solver_ms_median", "steps",
            "s_per_step"]
    print("\n" + "  ".join(f"{c:>14}" for c in cols))
    for r in results:
        print("  ".join(f"{(f'{r[c]:.3f}' if isinstance(r.get(c), float) else str(r.get(c, '-'))):>14}" for c in cols))
    (out / "ablation.json").write_text(json.dumps({"args": vars(args), "results": results}, indent=2) + "\n")
    # Guarded: the solvers on GT inputs (deterministic); the trained rows depend on a wall-time budget.
    gt_rows = [r for r in results if r["run"] == "GT inputs"]
    figures = {f"gt_inputs/{r['solver']}/{k}": r[k] for r in gt_rows for k in GUARDED}
    return guard.finish(args, "pose_ablation", figures,
                        {f"gt_inputs/{r['solver']}/{k}": lim for r in gt_rows for k, lim in GUARDED.items()})


if __name__ == "__main__":
    sys.exit(main())
