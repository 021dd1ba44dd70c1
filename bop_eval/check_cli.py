"""Validate a BOP result CSV as the BOP server would, listing every problem (exit 2 if any).

A ``.json`` / ``.json.gz`` file is a BOP22 COCO result: checked by ``coco_cli.check_coco_file``.

Checks the file name (``METHOD_DATASET-SPLIT[-TYPE][_ANY].csv``), every line's syntax (7 fields, numbers,
9 values of R, 3 of t), R close to a rotation, NaN scores, per-image times; warns about non-finite poses,
rows for scenes, images or objects that are not evaluation targets, and more than 100 estimates per
image (BOP24 keeps only the best 100).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from nerfpose.errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", type=Path, help="result CSV file (BOP19), or COCO .json / .json.gz (BOP22)")
    parser.add_argument("--datasets-root", type=Path, required=True, help="folder holding the BOP datasets")
    parser.add_argument("--dataset", help="dataset name (default: from the file name)")
    parser.add_argument("--split", help="split (default: from the file name)")
    parser.add_argument("--split-type", help="split type (default: from the file name)")
    parser.add_argument("--targets", type=Path, help="targets file (default: DATASET/test_targets_bop19.json)")
    parser.add_argument("--stream", help="per-stream datasets (scene_gt_{stream}.json...): the stream to check against")


def parse_lines(text: str, path: str):
    """Parse every line on its own -> (Results of the good lines, list of InputError)."""
    from nerfpose.datasets.bop_io import CSV_HEADER, Results, parse_results_csv

    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    start = 1 if lines and CSV_HEADER in lines[0] else 0
    good, problems = [], []
    for idx in range(start, len(lines)):
        ln = idx + 1
        raw = lines[idx]
        if raw.strip() == "":
            problems.append(InputError("blank line (the toolkit stops here: every line needs 7 fields)", file=path,
                                       line=ln))
            continue
        if CSV_HEADER in raw:
            problems.append(InputError("header line repeated", file=path, line=ln))
            continue
        try:
            r = parse_results_csv(raw, path)
        except InputError as e:
            problems.append(InputError(e.message, file=path, line=ln, field=e.field, hint=e.hint))
            continue
        r.line[:] = ln
        good.append(r)
    if not good:
        res = Results.empty()
    else:
        res = Results(*(np.concatenate([getattr(r, k) for r in good]) for k in
                        ("scene_id", "im_id", "obj_id", "score", "R", "t", "time", "line")))
    res.path = path
    return res, problems


def check_file(path: Path, datasets_root: Path, dataset=None, split=None, split_type=None, targets=None,
               stream=None) -> tuple[list[InputError], list[str]]:
    """All problems and warnings of one result file."""
    from nerfpose.bop_eval.data import load_eval_data
    from nerfpose.bop_eval.evaluate import BOP24_DEFAULT_MAX_PER_IMAGE, _row_images
    from nerfpose.bop_eval.results_check import check_results, parse_result_name

    problems: list[InputError] = []
    warnings: list[str] = []
    if path.suffix.lower() != ".csv":
        problems.append(InputError("the BOP server expects a .csv file", file=path, field="file name"))
    if dataset is None or split is None:
        try:
            _, d0, s0, st0 = parse_result_name(path.stem)
            dataset, split = dataset or d0, split or s0
            split_type = split_type if split_type is not None else st0
        except InputError as e:
            problems.append(InputError(e.message, file=path, field=e.field, hint=e.hint))
    try:
        raw = path.read_bytes()
    except OSError as e:
        return problems + [InputError(f"cannot read: {e}", file=path)], warnings
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        return problems + [InputError("not UTF-8 text", file=path, line=raw[: e.start].count(b"\n") + 1)], warnings
    res, perr = parse_lines(text, str(path))
    problems += perr
    rep = check_results(res, str(path))
    problems += rep.problems
    warnings += rep.warnings
    if len(res) == 0 and not perr:
        problems.append(InputError("no estimates in the file", file=path))
    if dataset is not None and split is not None:
        try:
            data = load_eval_data(datasets_root, dataset, split, split_type, targets, stream=stream)
        except InputError as e:
            problems.append(e)
            data = None
        if data is not None and len(res):
            row_img = _row_images(res, data)
            known = set(data.models_info)
            unknown_obj = np.flatnonzero(~np.isin(res.obj_id, list(known)))
            for k in unknown_obj[:20]:
                problems.append(InputError(f"object {int(res.obj_id[k])} is not an object of dataset {dataset}",
                                           file=path, line=int(res.line[k]), field="obj_id"))
            if len(unknown_obj) > 20:
                problems.append(InputError(f"... {len(unknown_obj) - 20} more rows with unknown objects", file=path,
                                           field="obj_id"))
            n_not_im = int(np.sum(row_img < 0))
            if n_not_im:
                warnings.append(f"{path}: {n_not_im} rows are for images that are not evaluation targets (ignored)")
            tgt = np.array([(int(i), int(o)) in data.quota for i, o in zip(row_img, res.obj_id)], bool)
            n_not_obj = int(np.sum((row_img >= 0) & ~tgt))
            if n_not_obj:
                warnings.append(f"{path}: {n_not_obj} rows are for objects that are not targets of their image (ignored)")
            keys = res.scene_id * (1 << 32) + res.im_id
            _, counts = np.unique(keys, return_counts=True)
            n_big = int(np.sum(counts > BOP24_DEFAULT_MAX_PER_IMAGE))
            if n_big:
                warnings.append(f"{path}: {n_big} images have more than {BOP24_DEFAULT_MAX_PER_IMAGE} estimates "
                                "(BOP24 keeps only the best by score)")
    problems.sort(key=lambda e: (e.line or 0))
    return problems, warnings


def run(args: argparse.Namespace) -> int:
    if not args.results.is_file():
        raise InputError("result file not found", file=args.results)
    from nerfpose.bop_eval.coco_cli import check_coco_file, is_coco_file

    check = check_coco_file if is_coco_file(args.results) else check_file
    problems, warnings = check(args.results, args.datasets_root, args.dataset, args.split, args.split_type,
                               args.targets, stream=args.stream)
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    for p in problems:
        print(f"error: {p}", file=sys.stderr)
    if problems:
        print(f"{args.results}: {len(problems)} problem{'s' if len(problems) > 1 else ''} found", file=sys.stderr)
        return 2
    print(f"{args.results}: OK ({len(warnings)} warning{'s' if len(warnings) != 1 else ''})")
    return 0
