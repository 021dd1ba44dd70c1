"""The down -> up registration of onboard_merge's runs with and without the silhouette polish of its translation.

Offline, from what ``benchmarks/onboard_merge.py`` left in a work folder per object (``OUT/nerf``: the
two single-capture models, their ``board_from_obj`` in ``obj_000001_frames.json``, the chosen fit in the
onboarding report; ``ROOT``: the sequences' masks and cameras; ``synth_up|down``: the GT): the chosen
fit as it was used, then :func:`nerfpose.reconstruct.onboard.refine_translation` of it on the same
silhouette agreement the registration scores with (``silhouette_views`` views per capture, mean IoU of
the down model in the up views and the up model in the down views). Printed per run: the IoU before /
after, the translation moved (mm), the registration's error against the GT turn-over (deg, % of the GT
diameter at the GT model's vertices, symmetry-aware; as onboard_merge) before / after, the evaluations
and CPU seconds of the polish. The merged field is not refitted here (onboard_merge does that).

    OMP_NUM_THREADS=1 python benchmarks/onboard_register.py --runs box=/work/scratch/X/bench/box ...
        [--record SECTION] [--note TEXT]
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
from onboard_merge import OBJECTS, _sym_list, registration_error  # noqa: E402

from nerfpose.datasets import bop_io, onboarding  # noqa: E402
from nerfpose.reconstruct.onboard import OnboardConfig, _views, refine_translation, silhouette_iou  # noqa: E402
from nerfpose.reconstruct.scene import load_scene  # noqa: E402
from nerfpose.synth.objects import get_object  # noqa: E402


def run_one(label: str, w: Path, ocfg: OnboardConfig) -> dict:
    name = label.split(" ")[0]
    spec = OBJECTS[name]
    nerf = w / "OUT" / "nerf"
    frames = json.loads((nerf / "obj_000001_frames.json").read_text())
    rep = json.loads((nerf / "obj_000001_onboarding_report.json").read_text())
    T = np.asarray(rep["registration"]["best"]["up_world_from_down_world"], np.float64)
    models = {}
    for side in ("up", "down"):
        m = bop_io.load_ply(nerf / f"obj_000001_{side}.ply")
        B = np.asarray(frames["single_models"][side]["board_from_obj"], np.float64)
        models[side] = (np.asarray(m.vertices, np.float64) @ B[:3, :3].T + B[:3, 3], np.asarray(m.faces))
    scenes = {s: load_scene(onboarding.sequence_dir(w / "ROOT", 1, s)) for s in ("up", "down")}
    iu, idn = _views(scenes["up"], ocfg.silhouette_views), _views(scenes["down"], ocfg.silhouette_views)

    def agreement(Tc):
        return 0.5 * (silhouette_iou(*models["down"], scenes["up"], iu, Tc)
                      + silhouette_iou(*models["up"], scenes["down"], idn, np.linalg.inv(Tc)))

    info = {s: json.loads((w / f"synth_{s}" / "gt" / "synth_info.json").read_text()) for s in ("up", "down")}
    B_u, B_d = (np.asarray(info[s]["board_from_obj"], np.float64) for s in ("up", "down"))
    gt = bop_io.load_ply(w / "synth_up" / "gt" / "models" / "obj_000001.ply")
    gt_v = np.asarray(gt.vertices, np.float64)
    diam = float(bop_io.load_models_info(w / "synth_up" / "gt" / "models" / "models_info.json")[1].diameter)
    syms = _sym_list(get_object(spec["object"], units=spec.get("mesh_units", "mm")))
    cpu0 = time.process_time()
    up_diam = float(rep["registration"]["voxel_mm"]) / ocfg.voxel_frac  # the up model's diameter, as the fit's
    Tr, s0, s1, n = refine_translation(T, agreement, ocfg.refine_step_frac * up_diam, ocfg.refine_min_mm,
                                       ocfg.refine_evals)
    cpu = time.process_time() - cpu0
    e0, e1 = registration_error(T, B_u, B_d, syms, gt_v, diam), registration_error(Tr, B_u, B_d, syms, gt_v, diam)
    return {"run": label, "iou": (s0, s1), "moved": Tr[:3, 3] - T[:3, 3], "err0": e0, "err1": e1, "evals": n,
            "cpu_s": cpu, "work": str(w)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", nargs="+", required=True, metavar="LABEL=WORKDIR",
                    help="an onboard_merge object folder per run; LABEL starts with the object's name")
    ap.add_argument("--record", default=None, metavar="SECTION")
    ap.add_argument("--note", default="")
    args = ap.parse_args(argv)
    ocfg = OnboardConfig()
    load0 = os.getloadavg()[0]
    rows = []
    for spec in args.runs:
        label, _, w = spec.partition("=")
        rows.append(run_one(label, Path(w), ocfg))
        r = rows[-1]
        print(r["run"], r["err0"], "->", r["err1"], flush=True)
    lines = ["| run | silhouette IoU before / after | moved mm (x, y, z of the up board) | registration err before: "
             "deg / % diam | after: deg / % diam | evaluations | CPU s |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['run']} | {r['iou'][0]:.4f} / {r['iou'][1]:.4f} | "
                     f"{', '.join(f'{x:+.2f}' for x in r['moved'])} | {r['err0'][0]:.2f} / {r['err0'][1]:.2f} | "
                     f"{r['err1'][0]:.2f} / {r['err1'][1]:.2f} | {r['evals']} | {r['cpu_s']:.1f} |")
    lines += ["", f"Offline, from each onboard_merge run's saved single-capture models (density only) and its "
              f"chosen ICP fit: the fit's translation polished by a compass search on the mean silhouette IoU "
              f"of both captures ({ocfg.silhouette_views} views each; first step {ocfg.refine_step_frac:.0%} of "
              f"the up model's diameter, last {ocfg.refine_min_mm} mm, at most {ocfg.refine_evals} IoU "
              f"evaluations: `OnboardConfig.refine_*`). Error against the GT turn-over as onboard_merge's "
              f"'registration err' (the 'before' column equals it). The merged field is not refitted here. "
              f"Runs: " + "; ".join(f"{r['run']}: {r['work']}" for r in rows)
              + f". Load average {load0:.1f} -> {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores."
              + (f" {args.note}" if args.note else "")]
    text = "\n".join(lines)
    from results import report

    report(text, args.record)
    return 0


if __name__ == "__main__":
    sys.exit(main())
