"""Evaluate BOP result CSVs as the BOP toolkit does (BOP19 AR: VSD, MSSD, MSPD; BOP24 mAP; ADD, ADD-S, n deg n cm).

Dataset and split come from the file name ``METHOD_DATASET-SPLIT[-TYPE][_ANY].csv`` (split on the first
``_``, then ``-``), unless --dataset/--split are given. Everything is validated and computed before
anything is written: on bad input (exit 2) nothing appears under --out. For each CSV, --out DIR gets
``DIR/STEM/scores_bop19.json`` (the toolkit's keys plus recalls per threshold and per object),
``scores_bop24.json`` (--task bop24) and ``per_object.csv``. With --align FILE (``nerfpose align``) the
estimates are poses of a canonical, CAD-free model and are mapped to the CAD frame first.

Decisions: R must be within 0.05 of a rotation (max|R^T R - I|) with det > 0; a NaN/inf pose is
evaluated as wrong (warning naming the line); a NaN score is rejected (the toolkit's order would be
arbitrary); estimates for non-target scenes/images/objects are ignored (one warning with the count).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import logging
import sys
from pathlib import Path

from nerfpose.errors import InputError

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", nargs="+", type=Path,
                        help="result CSV file(s) (BOP19 format); with --task bop22 COCO .json/.json.gz file(s)")
    parser.add_argument("--datasets-root", type=Path, required=True,
                        help="folder holding the BOP dataset folders (e.g. DIR/lmo/)")
    parser.add_argument("--dataset", help="dataset name (default: from the file name)")
    parser.add_argument("--split", help="split name, e.g. test (default: from the file name)")
    parser.add_argument("--split-type", help="split type, e.g. primesense (default: from the file name)")
    parser.add_argument("--targets", type=Path, help="targets file (default: DATASET/test_targets_bop19.json)")
    parser.add_argument("--errors", default="vsd,mssd,mspd",
                        help="comma-separated errors: vsd, mssd, mspd (BOP19 AR), add (ADD, 0.1 d), adi (ADD-S), "
                             "ad, rete (n deg n cm). Default: vsd,mssd,mspd")
    parser.add_argument("--task", default="bop19", choices=["bop19", "bop24", "all", "bop22"],
                        help="bop19 (localisation AR), bop24 (detection mAP over mssd/mspd) or all; bop22: 2D "
                             "detection (bbox) and segmentation (RLE) COCO AP/AR of COCO result JSONs, as the "
                             "toolkit's eval_bop22_coco.py")
    parser.add_argument("--stream", help="per-stream datasets (scene_gt_{stream}.json...): the stream to evaluate "
                                         "(default: the toolkit's eval stream, else the scene's only one)")
    parser.add_argument("--bbox-type", default="amodal", choices=["amodal", "modal"],
                        help="bop22 bbox GT: amodal (full mask, the default, as the toolkit) or modal "
                             "(scene_gt_coco_modal.json)")
    parser.add_argument("--workers", type=workers_arg, default=None, metavar="N|auto",
                        help="processes for the error computation, split by image (not with --ray). Default "
                             "auto: one per "
                             "available core when the error work is estimated at >= 1 s on one core (a cost "
                             "model: model points x symmetries per pair for MSSD/MSPD/ADD, image area per "
                             "VSD pair), else this process alone")
    parser.add_argument("--align", type=Path,
                        help="align.json of `nerfpose align`: estimates are poses of a canonical (reconstructed) "
                             "model; each is mapped to the CAD frame (cam_from_cad = cam_from_canon @ "
                             "inv(cad_from_canon)) before evaluation")
    parser.add_argument("--out", type=Path, help="output folder (default: print only)")
    from nerfpose.cluster import add_ray_argument

    add_ray_argument(parser, "the error computation, by (result file, chunk of images),")


def workers_arg(text: str) -> int | None:
    """``--workers``: a count >= 1, or ``auto`` (None: :func:`nerfpose.bop_eval.evaluate.auto_workers`)."""
    if text.strip().lower() == "auto":
        return None
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'auto', got {text!r}") from None


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4f}"
    return str(v)


def per_object_csv(out: dict) -> str:
    rows = out["per_object"]
    cols = ["obj_id"] + sorted({k for r in rows for k in r if k != "obj_id"},
                               key=lambda k: (k != "targets", k))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([("" if r.get(c) is None else (repr(r[c]) if isinstance(r[c], float) else r[c])) for c in cols])
    return buf.getvalue()


def summary_row(name: str, out: dict) -> dict:
    b19 = out.get("bop19", {})
    b24 = out.get("bop24", {})
    row = {"result": name, "dataset": out["dataset"]}
    for k, lab in (("bop19_average_recall_vsd", "AR_VSD"), ("bop19_average_recall_mssd", "AR_MSSD"),
                   ("bop19_average_recall_mspd", "AR_MSPD"), ("bop19_average_recall", "AR")):
        if k in b19:
            row[lab] = b19[k]
    for n, e in b19.get("errors", {}).items():
        if n not in ("vsd", "mssd", "mspd"):
            row[f"{n.upper()}@{e['thresholds'][0] if n != 'rete' else '5deg_5cm'}"] = (
                e["recalls"][1] if n == "rete" else e["recalls"][0])
    for k, lab in (("bop24_mAP_mssd", "mAP_MSSD"), ("bop24_mAP_mspd", "mAP_MSPD"), ("bop24_mAP", "mAP")):
        if k in b24:
            row[lab] = b24[k]
    row["time/im [s]"] = b19.get("bop19_average_time_per_image", b24.get("bop24_average_time_per_image"))
    return row


def print_table(rows: list[dict], file=None) -> None:
    file = sys.stdout if file is None else file
    cols = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    cells = [[_fmt(r.get(c)) for c in cols] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths)), file=file)
    for row in cells:
        print("  ".join(v.ljust(w) for v, w in zip(row, widths)), file=file)


def errors_and_tasks(args: argparse.Namespace) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The error names and tasks asked by ``--errors``/``--task`` (shared by eval and leaderboard).

    ``--task bop24`` with the default error list means BOP24's own errors (MSSD, MSPD).
    """
    from nerfpose.bop_eval.evaluate import BOP24_ERRORS, parse_errors

    names = parse_errors(args.errors)
    tasks = ("bop19", "bop24") if args.task == "all" else (args.task,)
    if args.task == "bop24" and args.errors == "vsd,mssd,mspd":
        names = BOP24_ERRORS
    if args.workers is not None and args.workers < 1:
        raise InputError("--workers must be >= 1", field="workers")
    if getattr(args, "ray", None) is not None and args.workers is not None:
        raise InputError("--workers and --ray: with --ray the error computation runs as Ray tasks (the cluster's "
                         "workers), not in local processes", field="workers", hint="leave --workers out")
    return names, tasks


def run(args: argparse.Namespace) -> int:
    if args.task == "bop22":
        from nerfpose.bop_eval.coco_cli import run_bop22

        return run_bop22(args)
    from nerfpose.bop_eval.data import load_eval_data
    from nerfpose.bop_eval.evaluate import evaluate
    from nerfpose.bop_eval.results_check import parse_result_name
    from nerfpose.datasets.bop_io import load_results_csv

    names, tasks = errors_and_tasks(args)
    stems = [p.stem for p in args.results]
    if len(set(stems)) != len(stems):
        raise InputError("two result files have the same name; their outputs would collide", field="results")

    alignments = None
    if args.align is not None:
        from nerfpose.bop_eval.align import load_alignment

        alignments = load_alignment(args.align)
    data_cache: dict = {}
    jobs = []
    for path in args.results:
        if not path.is_file():
            raise InputError("result file not found", file=path)
        if path.name.lower().endswith((".json", ".json.gz")):
            raise InputError("a COCO result file (BOP22 2D detection/segmentation)", file=path,
                             hint="evaluate it with --task bop22")
        dataset, split, split_type = args.dataset, args.split, args.split_type
        if dataset is None or split is None:
            try:
                _, d0, s0, st0 = parse_result_name(path.stem)
            except InputError as e:
                raise InputError(e.message, file=path, field=e.field, hint=e.hint) from None
            dataset = dataset or d0
            split = split or s0
            split_type = split_type if split_type is not None else st0
        res = load_results_csv(path)
        align_warnings: list[str] = []
        if alignments is not None:
            from nerfpose.bop_eval.align import apply_alignment

            res, align_warnings = apply_alignment(res, alignments)
        key = (dataset, split, split_type, str(args.targets))
        if key not in data_cache:
            data_cache[key] = load_eval_data(args.datasets_root, dataset, split, split_type, args.targets,
                                             stream=getattr(args, "stream", None))
        jobs.append((path, res, dataset, split, split_type, data_cache[key], align_warnings))

    def one(job, errors_fn=None) -> tuple[Path, dict]:
        path, res, dataset, split, split_type, data, align_warnings = job
        log.info("evaluating %s (%d estimates; dataset %s, split %s)", path.name, len(res), dataset, split)
        out = evaluate(res, args.datasets_root, dataset, split, names, args.targets, tasks=tasks,
                       split_type=split_type, workers=args.workers, data=data, errors_fn=errors_fn)
        out["result_file"] = str(path)
        if alignments is not None:
            out["align_file"] = str(args.align)
            out["warnings"] = align_warnings + out["warnings"]
        return path, out

    if args.ray is None:
        outputs = [one(j) for j in jobs]
    else:
        from nerfpose.bop_eval.ray_eval import RayErrors, map_files
        from nerfpose.cluster import connected

        with connected(args.ray) as ray:
            errors_fn = RayErrors(ray)
            outputs = map_files(lambda j: one(j, errors_fn), jobs, threads=len(jobs))

    # Everything computed: now write (atomically, one folder per result).
    if args.out is not None:
        from nerfpose.atomic import atomic_dir

        for path, out in outputs:
            with atomic_dir(args.out / path.stem) as d:
                meta = {k: out[k] for k in ("result_file", "dataset", "split", "split_type", "targets_file",
                                            "errors", "counts", "warnings", "timing")}
                if "align_file" in out:
                    meta["align_file"] = out["align_file"]
                if "bop19" in out:
                    (d / "scores_bop19.json").write_text(json.dumps({**out["bop19"], "meta": meta}, indent=2) + "\n")
                if "bop24" in out:
                    (d / "scores_bop24.json").write_text(json.dumps({**out["bop24"], "meta": meta}, indent=2) + "\n")
                (d / "per_object.csv").write_text(per_object_csv(out))
    print_table([summary_row(p.stem, o) for p, o in outputs])
    if args.out is not None:
        print(f"scores written under {args.out}/")
    return 0
