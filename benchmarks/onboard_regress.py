"""The regressor trained from the up + down onboarding captures against one trained from the up capture alone.

Reads what ``benchmarks/onboard_merge.py`` left in ``--work`` for an object (the two synthetic captures,
the onboarding root and the merged reconstruction) and adds:

* the up-only pipeline: ``nerfpose reconstruct`` of the up capture alone (the default fit, ``--iters``),
  its pseudo-GT and NOCS maps;
* two regressors with the same settings and steps (``nerfpose train``: default network, novel views
  from each pipeline's own model): one on the up frames with the up-only reconstruction, one on the
  up and down frames with the merged reconstruction;
* test views of the object resting on its other face (``synth --flip``, another seed, held-out
  viewpoints, one occluder each) and of it standing (``synth``, another seed), ``nerfpose predict``
  with the GT boxes (``--detections gt``), each prediction put into the GT model frame by the one rigid
  alignment of its pipeline (from the up frames' pseudo-GT and GT poses), ADD-0.1d (ADD-S for the
  symmetric box) over the test targets (a target without an estimate counts as a miss).

    OMP_NUM_THREADS=1 python benchmarks/onboard_regress.py --objects box [--steps 200] [--test-views 20]
        [--work DIR] [--record "onboard_regress"]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
from onboard_merge import OBJECTS  # noqa: E402
from reconstruct_quality import alignment  # noqa: E402

from nerfpose.datasets import bop_io, onboarding  # noqa: E402
from nerfpose.metrics import add_error, adi_error  # noqa: E402
from nerfpose.synth.generate import SynthConfig, make_capture  # noqa: E402

NERFPOSE = str(Path(sys.executable).with_name("nerfpose"))


def _link(dst: Path, src: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    if dst.is_symlink() or dst.exists():
        dst.unlink()
    dst.symlink_to(src.resolve())


def train_root(root: Path, scenes: list[tuple[Path, Path]], recon: Path) -> Path:
    """A BOP root for `nerfpose train`: train/00000k = (images + masks + cameras from ``inp``, pseudo-GT,
    boxes and NOCS from ``outp``), models/ and nerf/ of the reconstruction ``recon``."""
    for k, (inp, outp) in enumerate(scenes, 1):
        s = root / "train" / f"{k:06d}"
        for name in ("rgb", "mask_visib", "scene_camera.json"):
            _link(s / name, inp / name)
        for name in ("scene_gt.json", "scene_gt_info.json", "nocs"):
            _link(s / name, outp / name)
    _link(root / "models", recon / "models")
    _link(root / "nerf", recon / "nerf")
    return root


def run(cmd: list[str], log: Path) -> list[float]:
    """Run ``cmd`` (output to ``log``); [wall s, CPU s (user + sys of the child)]."""
    t, c = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    with open(log, "w") as f:
        r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env={**os.environ, "NERFPOSE_PROGRESS": "0"})
    if r.returncode != 0:
        raise SystemExit(f"failed ({r.returncode}): {' '.join(cmd)}; see {log}")
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return [time.perf_counter() - t, (c1.ru_utime - c.ru_utime) + (c1.ru_stime - c.ru_stime)]


def _fmt_time(v) -> str:
    """A timings.json value: wall s, or [wall s, CPU s] (older files hold the wall time alone)."""
    return f"{v[0]:.0f} ({v[1]:.0f} CPU)" if isinstance(v, list) else f"{v:.0f}"


def add_score(csv: Path, test_gt: Path, A: np.ndarray, pts: np.ndarray, diam: float, symmetric: bool) -> dict:
    gts = bop_io.load_scene_gt(test_gt / "test" / "000001" / "scene_gt.json")
    targets = bop_io.load_test_targets(test_gt / "test_targets_bop19.json")
    res = bop_io.load_results_csv(csv)
    est = {}
    for k in range(len(res)):
        i = int(res.im_id[k])
        if i not in est or res.score[k] > est[i][0]:
            est[i] = (res.score[k], res.R[k], res.t[k])
    inv = np.linalg.inv(A)  # canon_from_gtobj
    errs = []
    for t in targets:
        g = gts[t.im_id][0]
        if t.im_id not in est:
            errs.append(np.inf)
            continue
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = est[t.im_id][1], est[t.im_id][2]
        E = T @ inv  # cam_from_gtobj
        f = adi_error if symmetric else add_error
        errs.append(f(E[:3, :3], E[:3, 3], g.R, g.t, pts))
    errs = np.array(errs)
    return {"targets": len(errs), "add_01d": float((errs < 0.1 * diam).mean()),
            "median_mm": float(np.median(errs)), "estimated": int(np.isfinite(errs).sum())}


def run_object(name: str, args) -> dict:
    spec = OBJECTS[name]
    w = Path(args.work) / name
    caps = {s: w / f"synth_{s}" / "gt" for s in ("up", "down")}
    root, out = w / "ROOT", w / "OUT"
    if not (out / "models" / "obj_000001.ply").is_file():
        raise SystemExit(f"run benchmarks/onboard_merge.py --objects {name} --work {args.work} first")
    size = bop_io.load_dataset_camera(caps["up"] / "camera.json")
    base = dict(frames=1, test_frames=args.test_views, occluders=1, width=size.width, height=size.height, **spec)
    tests = {}
    for tag, flip in (("other face", True), ("standing", False)):
        d = w / f"test_{'flip' if flip else 'up'}"
        if not (d / "gt" / "test_targets_bop19.json").is_file():
            make_capture(d, SynthConfig(flip=flip, seed=args.seed + 100, **base))
        tests[tag] = d / "gt"
    up_scene = caps["up"] / "train" / "000001"
    uponly = w / "UPONLY"
    tfile = w / "timings.json"  # [wall s, CPU s] of the steps run so far (a re-run only scores what exists)
    timings = json.loads(tfile.read_text()) if tfile.is_file() else {}
    if not (uponly / "models" / "obj_000001.ply").is_file():
        timings["reconstruct_up_only_s"] = run(
            [NERFPOSE, "reconstruct", str(up_scene), "--out", str(uponly), "--iters", str(args.iters),
             "--threads", "1"], w / "uponly_reconstruct.log")
    seq = {s: onboarding.sequence_dir(root, 1, s) for s in ("up", "down")}
    seq_out = {s: onboarding.sequence_dir(out, 1, s) for s in ("up", "down")}
    variants = {
        "up only": (train_root(w / "TR_up", [(up_scene, uponly / "train" / "000001")], uponly), uponly,
                    {1: (up_scene, uponly / "train" / "000001")}),
        "up + down": (train_root(w / "TR_merged", [(seq["up"], seq_out["up"]), (seq["down"], seq_out["down"])], out),
                      out, {1: (seq["up"], seq_out["up"])}),
    }
    gt_mesh = bop_io.load_ply(caps["up"] / "models" / "obj_000001.ply")
    pts = np.asarray(gt_mesh.vertices, np.float64)
    diam = float(bop_io.load_models_info(caps["up"] / "models" / "models_info.json")[1].diameter)
    symmetric = name == "box"
    rows = []
    for vname, (tr, _recon, up_pair) in variants.items():
        ck = tr / "checkpoints"
        if not (ck / "regressor_obj_000001.pt").is_file():
            timings[f"train {vname}"] = run([NERFPOSE, "train", str(tr), "--obj-id", "1", "--steps", str(args.steps),
                                             "--threads", "1", "--out", str(ck), "--seed", "0"],
                                            w / f"train_{vname.replace(' ', '')}.log")
        rep = json.loads((ck / "regressor_obj_000001_report.json").read_text()).get("near_symmetry") or {}
        used = [c for c in rep.get("candidates", []) if c.get("used")]
        sym = ", ".join(f"half-turn {c['residual'] * 100:.1f} %" for c in used) or "none"
        # the pipeline's one alignment canonical -> GT model frame, from its up frames
        _, outp = up_pair[1]
        A, _, _ = alignment(bop_io.load_scene_gt(outp / "scene_gt.json"),
                            bop_io.load_scene_gt(caps["up"] / "train" / "000001" / "scene_gt.json"))
        for tag, tgt in tests.items():
            pdir = tr / f"pred_{tag.replace(' ', '_')}"
            csvs = sorted(pdir.glob("*.csv")) if pdir.is_dir() else []
            if not csvs:
                timings[f"predict {vname} {tag}"] = run(
                    [NERFPOSE, "predict", str(tgt), "--checkpoint", str(ck), "--detections", "gt", "--out", str(pdir),
                     "--threads", "1", "--dataset-name", "synth"], w / f"predict_{vname.replace(' ', '')}_{tag[:4]}.log")
                csvs = sorted(pdir.glob("*.csv"))
            s = add_score(csvs[0], tgt, A, pts, diam, symmetric)
            rows.append({"object": name, "variant": vname, "test": tag, "sym": sym, **s})
    tfile.write_text(json.dumps(timings, indent=1))
    return {"rows": rows, "timings": timings}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--objects", nargs="*", default=["box"], choices=list(OBJECTS))
    ap.add_argument("--work", default="/work/scratch/onboard/bench")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--iters", type=int, default=400, help="the up-only reconstruction's steps (as the merged field's)")
    ap.add_argument("--test-views", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--record", default=None, metavar="SECTION")
    ap.add_argument("--note", default="", help="a sentence for the table's text (which data are tuning / held-out)")
    args = ap.parse_args(argv)
    load0, t0 = os.getloadavg()[0], time.perf_counter()
    rows, timings = [], {}
    for name in args.objects:
        r = run_object(name, args)
        rows += r["rows"]
        timings.update({f"{name} {k}": v for k, v in r["timings"].items()})
    lines = ["| object | regressor trained on | near symmetries in the loss | test views | targets | estimated | "
             "ADD-0.1d | median ADD mm |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['object']} | {r['variant']} | {r['sym']} | {r['test']} | {r['targets']} | {r['estimated']} | "
                     f"{r['add_01d']:.3f} | {r['median_mm']:.1f} |")
    lines += ["", f"{args.steps} training steps each (`nerfpose train` defaults, one thread; `--near-symmetry auto`: "
              f"the loss may commit to a half-turned look-alike only when the scenes see the object from opposite "
              f"sides, and `predict` then picks the pose or its look-alike by the model's colours), "
              f"`predict --detections gt`; "
              f"{args.test_views} held-out test views per set (one occluder each; 'other face': the object resting as "
              f"in the down capture, `synth --flip`, seed {args.seed + 100}). ADD-S for the box (symmetric), ADD "
              f"otherwise; each pipeline's predictions mapped to the GT frame by its one rigid alignment from its up "
              f"frames. Wall s (CPU s; when each step ran): "
              + ", ".join(f"{k} {_fmt_time(v)}" for k, v in timings.items())
              + f"; load average {load0:.1f} -> {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores, this run "
              f"{time.perf_counter() - t0:.0f} s." + (f" {args.note}" if args.note else "")]
    text = "\n".join(lines)
    from results import report

    report(text, args.record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
