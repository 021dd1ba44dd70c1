"""Transfer beyond the capture scene: one demo's training graded on capture-scene and on other-scene test
views, side by side, with ``--augment capture`` (the defaults) and other presets (``--augments``, default
``scene``; ``occluded``: heavier occluders).

Given a finished ``nerfpose demo`` run (DEMO: its synthetic capture, pipeline dataset, checkpoint and
``align.json``), this script

1. makes two test sets of the same object with the same seed, so the same camera views
   (``nerfpose.synth.generate.make_capture``; the object's shape and its GT model frame do not depend on
   the seed): *capture-scene*, the demo's own renderer and scene (basic ray caster, the demo's occluder
   count; its train split is the demo's, frame for frame), *other-scene*, the PBR renderer (Mitsuba
   path tracing: area + sky light, soft shadows, inter-reflection, glossy materials, the room) with more
   occluders (``--other-occluders``: clutter and heavier occlusion), and *capture-occluded*, the
   capture's renderer with other-scene's occluders (what the occlusion alone costs; the board and the
   table are in all three);
2. trains the regressor once more per preset of ``--augments`` on the demo's dataset with the demo's own
   train options (same steps, network and seed) but ``--augment PRESET`` (one thread); the demo's
   checkpoint is the ``capture`` one;
3. runs ``nerfpose predict`` (GT boxes, the refiner on, as the demo does) and ``nerfpose eval`` with the
   demo's ``align.json`` on every (checkpoint, test set) pair.

Per pair the table gives ADD-0.1d and BOP19 AR (``nerfpose eval``), the targets' mean occlusion
(1 - visib_fract), ADD-0.1d on the targets at least 30 % occluded (visib_fract <= 0.7) and the solver +
refiner's median ms per object; per checkpoint the gap, capture-scene ADD-0.1d minus other-scene's.

Example (a demo --fast run of seed 5, 20 views per test set):
    python benchmarks/scene_transfer.py --demo /work/scratch/demo/fast_s5 --out /work/scratch/demo/st_s5 \\
        --set held-out --record
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def per_view_add(csv_path: Path, root: Path, cad_from_canon: np.ndarray, scale: float, obj_id: int = 1) -> dict:
    """{im_id: (ADD / diameter, visib_fract)} of the best-scored estimate per target image (ADD in the GT
    frame, after ``align.json``'s canonical -> GT transform; inf where the image has no estimate)."""
    from nerfpose.datasets import bop_io
    from nerfpose.metrics import add_error

    sd = root / "test" / "000001"
    gts, infos = bop_io.load_scene_gt(sd / "scene_gt.json"), bop_io.load_scene_gt_info(sd / "scene_gt_info.json")
    pts = np.asarray(bop_io.load_ply(root / "models" / f"obj_{obj_id:06d}.ply").vertices)
    diam = bop_io.load_models_info(root / "models" / "models_info.json")[obj_id].diameter
    res = bop_io.load_results_csv(csv_path)
    best: dict = {}
    for k in np.argsort(-res.score, kind="stable"):
        best.setdefault(int(res.im_id[k]), k)
    inv = np.linalg.inv(cad_from_canon)
    out = {}
    for t in bop_io.load_test_targets(root / "test_targets_bop19.json"):
        gi = [i for i, g in enumerate(gts[t.im_id]) if g.obj_id == obj_id][0]
        g, vis = gts[t.im_id][gi], infos[t.im_id][gi].visib_fract
        if t.im_id not in best:
            out[t.im_id] = (np.inf, vis)
            continue
        k = best[t.im_id]
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = res.R[k], res.t[k]
        T = np.diag([scale, scale, scale, 1.0]) @ T @ inv  # S(s) @ cam_from_canon @ inv(cad_from_canon)
        out[t.im_id] = (add_error(T[:3, :3], T[:3, 3], g.R, g.t, pts) / diam, vis)
    return out


def make_tests(demo: Path, out: Path, views: int, other_occluders: int, spp: int) -> dict[str, Path]:
    """The two test sets (made once; reused when their marker matches). -> {name: BOP root}."""
    from nerfpose.synth.generate import SynthConfig, make_capture

    sd = json.loads((demo / "synth" / "synth_done.json").read_text())
    sets = {"capture-scene": dict(frames=sd["frames"], occluders=sd["occluders"], renderer="basic"),
            "capture-occluded": dict(frames=1, occluders=other_occluders, renderer="basic"),
            "other-scene": dict(frames=1, occluders=other_occluders, renderer="pbr", spp=spp)}
    roots = {}
    for name, kw in sets.items():
        d = out / "tests" / name
        want = json.dumps({**kw, "views": views, "object": sd["object"], "seed": sd["seed"]}, sort_keys=True)
        marker = d / "made.json"
        if not (marker.exists() and marker.read_text() == want):
            t0 = time.perf_counter()
            make_capture(d, SynthConfig(object=sd["object"], test_frames=views, seed=sd["seed"], **kw))
            marker.write_text(want)
            print(f"made {name} test views ({views}, {kw}) in {time.perf_counter() - t0:.0f} s", flush=True)
        roots[name] = d / "gt"
    return roots


def train_preset(demo: Path, out: Path, preset: str = "scene") -> tuple[Path, dict]:
    """The demo's training again with ``--augment PRESET`` (made once). -> (checkpoint, its report)."""
    from nerfpose.app.pipeline import _opts

    ck = out / f"ck-{preset}"
    pt = ck / "regressor_obj_000001.pt"
    if not pt.exists():
        train = yaml.safe_load((demo / "demo_pipeline.yaml").read_text())["train"]
        cmd = [sys.executable, "-m", "nerfpose.app.cli", "train", str(demo / "runs" / "demo" / "dataset"), "--obj-id",
               "1", "--split", "train", "--drop-resume", "--out", str(ck), *_opts(train, "train"), "--augment", preset,
               "--threads", "1"]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL,
                       env={**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"})
        print(f"trained --augment {preset} in {time.perf_counter() - t0:.0f} s", flush=True)
    return pt, json.loads(pt.with_name(pt.stem + "_report.json").read_text())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--demo", required=True, type=Path, help="output folder of a finished `nerfpose demo` run")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--views", type=int, default=20, help="test views per test set")
    p.add_argument("--other-occluders", type=int, default=4, help="occluders per other-scene test view")
    p.add_argument("--spp", type=int, default=8, help="samples per pixel of the other-scene renders (noisier than "
                   "the PBR default 16, half its render time)")
    p.add_argument("--augments", default="scene",
                   help="comma-separated --augment presets trained beside the demo's capture one (scene, occluded)")
    p.add_argument("--set", default="tuning", help="tuning or held-out (named in the table)")
    p.add_argument("--record", action="store_true")
    p.add_argument("--section", default=None, help="RESULTS.md section (default: by the demo's seed)")
    args = p.parse_args(argv)

    from nerfpose.app.cli import main as cli
    from nerfpose.regress.predict import PredictConfig, predict

    demo = args.demo
    sd = json.loads((demo / "synth" / "synth_done.json").read_text())
    rep = json.loads((demo / "demo_report.json").read_text())
    align = demo / "runs" / "demo" / "align.json"
    al = json.loads(align.read_text())["objects"]["1"]
    cad_from_canon, scale = np.asarray(al["cad_from_canon"], np.float64), float(al.get("scale", 1.0))
    load0 = os.getloadavg()
    tests = make_tests(demo, args.out, args.views, args.other_occluders, args.spp)
    ck_capture = demo / "runs" / "demo" / "dataset" / "checkpoints" / "regressor_obj_000001.pt"
    presets = [a for a in args.augments.split(",") if a]
    trained = {a: train_preset(demo, args.out, a) for a in presets}
    checkpoints = [("capture", ck_capture)] + [(a, trained[a][0]) for a in presets]
    lines = ["| augment | test views | views | mean occlusion | ADD-0.1d | BOP19 AR | ADD-0.1d, >= 30 % occluded "
             "(views) | solver + refiner ms (wall / CPU) |", "|---|---|---|---|---|---|---|---|"]
    rows = []
    for cname, ck in checkpoints:
        for tname, root in tests.items():
            o = args.out / "graded" / f"{cname}-{tname}"
            r = predict(PredictConfig(root=str(root), split="test", method=f"{cname}{tname}".replace("-", ""),
                                      out_dir=str(o), checkpoints=[str(ck)], obj_id=1, detections="gt", threads=1))
            rc = cli(["eval", r["csv"], "--datasets-root", str(root.parent), "--out", str(o / "eval"), "--align",
                      str(align), "--errors", "vsd,mssd,mspd,add"])
            if rc != 0:
                return rc
            s = json.loads(next((o / "eval").glob("*/scores_bop19.json")).read_text())
            pv = per_view_add(Path(r["csv"]), root, cad_from_canon, scale)
            e = np.array([v[0] for v in pv.values()])
            vis = np.array([v[1] for v in pv.values()])
            occ = vis <= 0.7
            row = {"augment": cname, "test": tname, "views": len(e), "mean_occlusion": float(1 - vis.mean()),
                   "ADD-0.1d": float(s["errors"]["add"]["average_recall"]), "AR": float(s["bop19_average_recall"]),
                   "ADD-0.1d_own": float((e < 0.1).mean()), "occluded_views": int(occ.sum()),
                   "ADD-0.1d_occluded": float((e[occ] < 0.1).mean()) if occ.any() else float("nan"),
                   "solver_ms": r["median_solver_ms"], "solver_cpu_ms": r["median_solver_cpu_ms"]}
            rows.append(row)
            print(json.dumps(row), flush=True)
            lines.append(f"| {cname} | {tname} | {row['views']} | {row['mean_occlusion']:.2f} | {row['ADD-0.1d']:.3f} | "
                         f"{row['AR']:.3f} | {row['ADD-0.1d_occluded']:.3f} ({row['occluded_views']}) | "
                         f"{row['solver_ms']:.1f} / {row['solver_cpu_ms']:.1f} |")
    load1 = os.getloadavg()
    gaps = []
    for cname, _ in checkpoints:
        a = {r["test"]: r["ADD-0.1d"] for r in rows if r["augment"] == cname}
        gaps.append(f"{cname} {100 * (a['capture-scene'] - a['other-scene']):+.1f}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "scene_transfer.json").write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                                              "load": [load0, load1], "rows": rows}, indent=2) + "\n")
    steps = rep["stages"]["train"].get("steps")
    note = (f"{args.set} data: `nerfpose demo{' --fast' if rep['settings'].get('fast') else ''}` seed {sd['seed']} "
            f"({sd['object']}; demo figures on its own {sd['test_frames']} views: AR {rep['bop19_average_recall']:.3f}, "
            f"ADD-0.1d {rep['add_0.1d']:.3f}); every checkpoint {steps} steps with the demo's train options, "
            f"`capture` = the demo's checkpoint"
            + "".join(f", `{a}` = the same training with `--augment {a}` ({trained[a][1].get('steps')} steps)"
                      for a in presets) + "."
            f" Test sets of {args.views} views, the same camera views in both "
            f"(seed {sd['seed']}): capture-scene = the demo's renderer and scene, {sd['occluders']} occluder(s) per "
            f"view; other-scene = PBR (Mitsuba, spp {args.spp}), {args.other_occluders} occluders per view; "
            f"capture-occluded = the capture's renderer with {args.other_occluders} occluders per view. GT boxes, "
            f"refiner on, one thread; ADD-0.1d and AR by `nerfpose eval` with the demo's align.json. Gap "
            f"(capture-scene minus other-scene ADD-0.1d, points): {', '.join(gaps)}. Load average "
            f"{load0[0]:.1f} -> {load1[0]:.1f} on {os.cpu_count()} cores.")
    table = "\n".join(lines)
    print("\n" + table + "\n\n" + note)
    if args.record:
        from results import record

        record(args.section or f"Scene transfer: demo{' --fast' if rep['settings'].get('fast') else ''} seed "
               f"{sd['seed']}, {args.set} (scene_transfer.py)", table + "\n\n" + note)
    return 0


if __name__ == "__main__":
    sys.exit(main())
