"""Predict 6D poses with the trained regressors and NeRF-enabled PnP+RANSAC; write a BOP19 result CSV.

Writes OUT/{method}_{dataset}-{split}.csv (scene_id,im_id,obj_id,score,R,t,time; time = the whole
per-image time: detection + regression + solver). Detections: the dataset's boxes (gt, default), a
BOP default-detections JSON file, or masks:DIR (boxes of the masks in each scene's DIR). --preview
writes pose-contour overlays to OUT/preview/. --coco also writes OUT/{method}_{dataset}-{split}.json, the
COCO detections of the regressed masks (BOP22 format, regress/coco_out.py).
"""

from __future__ import annotations

import argparse
import os


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("root", metavar="DATASET_ROOT")
    parser.add_argument("--split", default="test")
    parser.add_argument("--method", default="nerfpose", help="method name of the CSV (no '_')")
    parser.add_argument("--out", default=".", help="output folder")
    parser.add_argument("--checkpoint", action="append", default=[], metavar="PATH",
                        help="checkpoint file or folder (repeatable; default DATASET_ROOT/checkpoints)")
    parser.add_argument("--detections", default="gt", help="gt | masks:DIR | BOP detections JSON file")
    parser.add_argument("--obj-id", type=int, default=None, help="only this object (checked against the checkpoint)")
    parser.add_argument("--crop-size", type=int, default=None, help="expected crop size (checked against the checkpoint)")
    parser.add_argument("--targets", default=None, help="test targets JSON (default DATASET_ROOT/test_targets_bop19.json)")
    parser.add_argument("--scene-ids", type=int, nargs="*", default=None)
    parser.add_argument("--dataset-name", default=None, help="dataset name in the CSV file name (default: folder name)")
    parser.add_argument("--solver", choices=("nerf-pnp", "pnp"), default="nerf-pnp")
    parser.add_argument("--iterations", type=int, default=96, help="RANSAC minimal samples")
    parser.add_argument("--reproj-threshold", type=float, default=1.5, help="inlier threshold, output-crop px")
    parser.add_argument("--score-weights", default="0.6,0.2,0.2", help="v1,v2,v3 of S_IR, S_Prec, S_Recall")
    parser.add_argument("--top-k", type=int, default=48, help="hypotheses whose masks are rendered (0 = all)")
    parser.add_argument("--mask-threshold", type=float, default=0.5)
    parser.add_argument("--refine", action=argparse.BooleanOptionalAction, default=True,
                        help="polish each pose against the reconstructed model: contour and NOCS agreement with "
                             "the network's outputs (default on; --no-refine: the solver's pose)")
    parser.add_argument("--refine-model", default=None, metavar="PLY",
                        help="model the refiner renders (mm, the checkpoint's NOCS frame; default: the checkpoint's)")
    parser.add_argument("--refine-iterations", type=int, default=4, help="refiner LM iterations (one render each)")
    parser.add_argument("--mask-renderer", choices=("batched", "reconstruct"), default="batched",
                        help="silhouettes for the hypothesis scores: batched ray cast of the checkpoint's mesh, "
                             "or nerfpose.reconstruct.mask_renderer")
    parser.add_argument("--device", default="auto")
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--preview", action="store_true")
    parser.add_argument("--preview-max", type=int, default=50)
    parser.add_argument("--coco", action="store_true",
                        help="also write OUT/{method}_{dataset}-{split}.json: COCO detections of the regressed masks "
                             "(BOP22 format, for `nerfpose eval --task bop22`)")
    parser.add_argument("--seed", type=int, default=0)


def config_from_args(args):
    from nerfpose.regress.predict import PredictConfig
    from nerfpose.regress.refine import RefineConfig
    from nerfpose.regress.solver import SolverConfig
    from nerfpose.regress.train_cli import _floats

    sw = _floats(args.score_weights, 3, "--score-weights")
    solver = SolverConfig(method=args.solver, iterations=args.iterations, reproj_threshold=args.reproj_threshold,
                          weights=sw, top_k=args.top_k, mask_threshold=args.mask_threshold, seed=args.seed)
    return PredictConfig(root=args.root, split=args.split, method=args.method, out_dir=args.out,
                         checkpoints=args.checkpoint, detections=args.detections, obj_id=args.obj_id,
                         crop_size=args.crop_size, targets=args.targets, scene_ids=args.scene_ids or None,
                         dataset_name=args.dataset_name, solver=solver, mask_renderer=args.mask_renderer,
                         refine=args.refine, refine_model=args.refine_model,
                         refine_cfg=RefineConfig(iterations=args.refine_iterations, mask_threshold=args.mask_threshold),
                         device=args.device, threads=args.threads,
                         preview=args.preview, preview_max=args.preview_max, coco=args.coco)


def run(args) -> int:
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import json

    from nerfpose.progress import progress_bar as tqdm
    from nerfpose.regress.predict import predict

    cfg = config_from_args(args)
    bars: list = []

    def progress(i: int, n: int) -> None:
        if not bars:
            bars.append(tqdm(desc="predict", unit="img", total=n))
        bar = bars[0]
        bar.update(i + 1 - bar.n)

    summary = predict(cfg, progress)
    for b in bars:
        b.close()
    from pathlib import Path

    from nerfpose.atomic import write_json

    write_json(Path(summary["csv"]).parent / "predict_report.json", summary)
    print(json.dumps(summary, indent=2))
    return 0
