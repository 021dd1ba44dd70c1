"""``nerfpose eval --task bop22``: COCO result JSONs -> the toolkit's ``scores_bop22_coco_{bbox,segm}.json``.

Each file ``METHOD_DATASET-SPLIT[-TYPE][_ANY].json`` (or ``.json.gz``) is checked, then scored on every
track it carries (``bbox`` when an entry has a non-empty box, ``segm`` when one has a mask; each then
needs its key in every entry, as the toolkit's check). Everything is computed before anything is
written: ``OUT/NAME/scores_bop22_coco_{bbox,segm}.json`` hold exactly the toolkit's keys
(``scores_bop22_coco_bbox_modal.json`` with ``--bbox-type modal``), ``OUT/NAME/bop22_meta.json`` the
dataset, the GT files read and the counts. NAME is the file name up to its first ``.``, as the toolkit.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from nerfpose.errors import InputError

log = logging.getLogger(__name__)


def result_name(path: Path) -> str:
    """The toolkit's result name: the file name up to its first ``.``."""
    return path.name.split(".")[0]


def is_coco_file(path: Path) -> bool:
    return path.name.lower().endswith((".json", ".json.gz"))


def scores_file_name(ann_type: str, bbox_type: str = "amodal") -> str:
    """``scores_bop22_coco_{ann_type}.json`` (``..._bbox_modal.json`` for modal boxes), as the toolkit."""
    name = f"scores_bop22_coco_{ann_type}.json"
    if ann_type == "bbox" and bbox_type == "modal":
        name = name.replace(".json", "_modal.json")
    return name


def evaluate_file(path: Path, datasets_root: Path, dataset=None, split=None, split_type=None, targets=None,
                  bbox_type: str = "amodal", stream: str | None = None, gt_cache: dict | None = None) -> dict:
    """Check and score one COCO result file -> {dataset, split, split_type, tracks: {ann_type: scores},
    gt_files, counts}. Raises InputError (exit 2) on bad input."""
    from nerfpose.bop_eval.coco import (
        entry_problems,
        evaluate_bop22,
        load_coco_gt,
        load_coco_results,
        track_problems,
        tracks_present,
    )
    from nerfpose.bop_eval.results_check import parse_result_name

    if not path.is_file():
        raise InputError("result file not found", file=path)
    if not is_coco_file(path):
        raise InputError("a BOP22 result is a COCO .json (or .json.gz) file", file=path, field="file name")
    if dataset is None or split is None:
        try:
            _, d0, s0, st0 = parse_result_name(result_name(path))
        except InputError as e:
            raise InputError(e.message, file=path, field=e.field, hint=e.hint) from None
        dataset, split = dataset or d0, split or s0
        split_type = split_type if split_type is not None else st0
    entries = load_coco_results(path)
    key = (dataset, split, split_type, str(targets), bbox_type, stream)
    cache = gt_cache if gt_cache is not None else {}
    if key not in cache:
        cache[key] = load_coco_gt(datasets_root, dataset, split, split_type, targets, bbox_type, stream)
    gt = cache[key]
    probs = entry_problems(entries, path, gt.image_sizes)
    tracks = tracks_present(entries)
    if not tracks:
        probs.append(InputError("no entry has a box or a mask: nothing to score", file=path))
    for at in tracks:
        probs += track_problems(entries, at, path)
    if probs:
        e = probs[0]
        if len(probs) > 1:
            e = InputError(e.message + f" [and {len(probs) - 1} more; `nerfpose check-results` lists them all]",
                           file=e.file, field=e.field)
        raise e
    try:
        scores = evaluate_bop22(entries, gt, tracks)
    except InputError as e:
        raise InputError(e.message, file=path, field=e.field) from None
    in_targets = sum(1 for r in entries if r["image_id"] in set(gt.target_images.get(r["scene_id"], ())))
    return {"result_file": str(path), "dataset": dataset, "split": split, "split_type": split_type,
            "bbox_type": bbox_type, "stream": stream, "tracks": scores,
            "gt_files": {str(s): v for s, v in gt.sources.items()},
            "counts": {"entries": len(entries), "entries_in_targets": in_targets,
                       "target_images": sum(len(v) for v in gt.target_images.values()),
                       "gt_instances": sum(len(d["annotations"]) for d in gt.scenes.values()),
                       "gt_ignored": sum(bool(a.get("ignore")) for d in gt.scenes.values() for a in d["annotations"])}}


def summary_rows(name: str, out: dict) -> list[dict]:
    rows = []
    for at, s in out["tracks"].items():
        rows.append({"result": name, "dataset": out["dataset"], "track": at, "AP": s["AP"], "AP50": s["AP50"],
                     "AP75": s["AP75"], "AR1": s["AR1"], "AR100": s["AR100"],
                     "time/im [s]": s["average_time_per_image"]})
    return rows


def run_bop22(args: argparse.Namespace) -> int:
    from nerfpose.bop_eval.cli import print_table

    names = [result_name(p) for p in args.results]
    if len(set(names)) != len(names):
        raise InputError("two result files have the same name; their outputs would collide", field="results")
    if args.align is not None:
        raise InputError("--align applies to poses, not to the 2D tracks of --task bop22", field="align")
    cache: dict = {}
    outputs = []
    for path in args.results:
        log.info("evaluating %s (bop22)", path.name)
        outputs.append((path, evaluate_file(path, args.datasets_root, args.dataset, args.split, args.split_type,
                                            args.targets, args.bbox_type, getattr(args, "stream", None), cache)))
    if args.out is not None:
        from nerfpose.atomic import write_text

        # File by file (each atomic), not the folder: OUT/NAME may hold the BOP19 scores of a CSV of the
        # same name, which a folder swap would delete.
        for path, out in outputs:
            d = args.out / result_name(path)
            for at, s in out["tracks"].items():
                write_text(d / scores_file_name(at, out["bbox_type"]), json.dumps(s, indent=2) + "\n")
            meta = {k: v for k, v in out.items() if k != "tracks"}
            write_text(d / "bop22_meta.json", json.dumps(meta, indent=2) + "\n")
    print_table([r for p, o in outputs for r in summary_rows(result_name(p), o)])
    if args.out is not None:
        print(f"scores written under {args.out}/")
    return 0


def check_coco_file(path: Path, datasets_root: Path, dataset=None, split=None, split_type=None, targets=None,
                    stream=None) -> tuple[list[InputError], list[str]]:
    """Every problem and warning of a BOP22 COCO result file (for ``nerfpose check-results``): the file
    name, the toolkit's checks of each entry and of each track it carries, RLE sizes against the target
    images; warnings for entries outside the targets and for objects the dataset lacks."""
    from nerfpose.bop_eval.coco import (
        entry_problems,
        load_coco_gt,
        read_coco_json,
        track_problems,
        tracks_present,
    )
    from nerfpose.bop_eval.results_check import parse_result_name

    problems: list[InputError] = []
    warnings: list[str] = []
    if dataset is None or split is None:
        try:
            _, d0, s0, st0 = parse_result_name(result_name(path))
            dataset, split = dataset or d0, split or s0
            split_type = split_type if split_type is not None else st0
        except InputError as e:
            problems.append(InputError(e.message, file=path, field=e.field, hint=e.hint))
    try:
        entries = read_coco_json(path)
    except InputError as e:
        return problems + [e], warnings
    gt = None
    if dataset is not None and split is not None:
        try:
            gt = load_coco_gt(datasets_root, dataset, split, split_type, targets, stream=stream)
        except InputError as e:
            problems.append(e)
    probs = entry_problems(entries, path, gt.image_sizes if gt is not None else None)
    problems += probs
    if not probs:
        tracks = tracks_present(entries)
        if not tracks:
            problems.append(InputError("no entry has a box or a mask: nothing to score", file=path))
        for at in tracks:
            problems += track_problems(entries, at, path)
        if gt is not None:
            n_out = sum(1 for r in entries if r["image_id"] not in set(gt.target_images.get(r["scene_id"], ())))
            if n_out:
                warnings.append(f"{path}: {n_out} entries are for images that are not evaluation targets (ignored)")
            cats = {c["id"] for d in gt.scenes.values() for c in d["categories"]}
            n_cat = sum(1 for r in entries if r["category_id"] not in cats)
            if n_cat:
                warnings.append(f"{path}: {n_cat} entries are for objects the dataset lacks (ignored)")
    return problems, warnings
