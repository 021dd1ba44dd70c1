"""Evaluate many result CSVs into a leaderboard: leaderboard.md, leaderboard.csv and a self-contained leaderboard.html.

Each CSV is evaluated as by `nerfpose eval` and cached under OUT/cache/{sha}.json (key: the CSV's
content, the dataset's files, the error set and tasks, --align, the nerfpose version), so a re-run with
one new CSV evaluates only that one. The method of a row is the file name before the first '_'. The
HTML page has sortable tables (AR per error and per object, time per image) and recall-versus-
threshold plots as embedded PNGs; open it offline. All files are read and checked before anything is
evaluated; a file that is refused (bad name, syntax, content, dataset) is left out, listed with the
checker's message (stderr, leaderboard.md, leaderboard.html), and the others are scored (COCO files
too: a bad COCO JSON is refused and listed the same way); the exit status
is then 2. With no file left, nothing is written. With --ray the error computation runs as Ray tasks by
(result file, chunk of images), all files at once (:mod:`nerfpose.bop_eval.ray_eval`); the scores and
the cache are the same.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from nerfpose.errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", nargs="+", type=Path,
                        help="result CSV files (BOP19 format); COCO .json/.json.gz files (BOP22) get the 2D tracks' tables")
    parser.add_argument("--datasets-root", type=Path, required=True, help="folder holding the BOP dataset folders")
    parser.add_argument("--out", type=Path, required=True, help="output folder (leaderboard.* and cache/)")
    parser.add_argument("--dataset", help="dataset name for every file (default: from each file name)")
    parser.add_argument("--split", help="split for every file (default: from each file name)")
    parser.add_argument("--split-type", help="split type for every file (default: from each file name)")
    parser.add_argument("--targets", type=Path, help="targets file (default: DATASET/test_targets_bop19.json)")
    parser.add_argument("--errors", default="vsd,mssd,mspd",
                        help="comma-separated errors as `nerfpose eval` (default vsd,mssd,mspd = BOP19 AR)")
    parser.add_argument("--task", default="bop19", choices=["bop19", "bop24", "all"],
                        help="bop19 (AR), bop24 (mAP over mssd/mspd) or all")
    parser.add_argument("--align", type=Path, help="align.json (`nerfpose align`) applied to every estimate")
    from nerfpose.bop_eval.cli import workers_arg

    parser.add_argument("--workers", type=workers_arg, default=None, metavar="N|auto",
                        help="processes for the error computation of each file, split by image (not with --ray); "
                             "default auto, the rule of `nerfpose eval --workers`")
    parser.add_argument("--no-cache", action="store_true", help="evaluate everything again (the cache is rewritten)")
    parser.add_argument("--title", default="nerfpose leaderboard", help="page title")
    parser.add_argument("--bbox-type", default="amodal", choices=["amodal", "modal"], help="BOP22 bbox GT type")
    parser.add_argument("--stream", help="per-stream datasets (scene_gt_{stream}.json...): the stream to evaluate")
    from nerfpose.cluster import add_ray_argument

    add_ray_argument(parser, "the error computation, by (result file, chunk of images),")


def run(args: argparse.Namespace) -> int:
    from nerfpose.atomic import write_text
    from nerfpose.bop_eval import leaderboard as lb
    from nerfpose.bop_eval.cli import errors_and_tasks, print_table
    from nerfpose.progress import progress_bar as tqdm

    names, tasks = errors_and_tasks(args)
    if args.out.exists() and not args.out.is_dir():
        raise InputError("--out exists and is not a folder", file=args.out, field="out")
    cache = args.out / "cache"
    from nerfpose.bop_eval import leaderboard_coco as lbc
    from nerfpose.bop_eval.coco_cli import is_coco_file

    given = list(args.results)
    coco_files = [p for p in args.results if is_coco_file(p)]
    args.results = [p for p in args.results if not is_coco_file(p)]
    refused: list = []
    coco_entries = lbc.evaluate_coco_many(
        coco_files, args.datasets_root, None if args.no_cache else cache, dataset=args.dataset, split=args.split,
        split_type=args.split_type, targets=args.targets, bbox_type=args.bbox_type,
        stream=args.stream, refused=refused) if coco_files else []
    coco_groups = lbc.coco_groups(coco_entries)
    bar = tqdm(total=len(args.results), desc="evaluating", unit="file", leave=False)
    evaluated = []

    def on_evaluate(p: Path) -> None:
        evaluated.append(p)
        bar.set_postfix_str(p.name[:40], refresh=False)
        bar.update(1)


    def evaluate_all(errors_fn=None, threads: int = 1):
        kw = dict(dataset=args.dataset, split=args.split, split_type=args.split_type, targets=args.targets,
                  workers=args.workers, align=args.align, on_evaluate=on_evaluate, refused=refused,
                  errors_fn=errors_fn, threads=threads, stream=args.stream)
        if args.no_cache:
            entries = lb.evaluate_many(args.results, args.datasets_root, None, names, tasks, **kw)
            _rewrite_cache(entries, cache)
            return entries
        return lb.evaluate_many(args.results, args.datasets_root, cache, names, tasks, **kw)

    try:
        if args.ray is None:
            entries = evaluate_all()
        else:
            from nerfpose.bop_eval.ray_eval import RayErrors
            from nerfpose.cluster import connected

            with connected(args.ray) as ray:
                entries = evaluate_all(RayErrors(ray), threads=len(args.results))
    finally:
        bar.close()
    order = {p: i for i, p in enumerate(given)}
    refused.sort(key=lambda r: order.get(r[0], len(order)))
    for p, msg in refused:
        print(f"nerfpose leaderboard: refused {p}: {msg}", file=sys.stderr)
    if not entries and not coco_entries:
        print("nerfpose leaderboard: no result file could be scored; nothing written", file=sys.stderr)
        return 2
    groups = lb.group_entries(entries)
    # Render everything, then write (each file atomically).
    texts = {"leaderboard.csv": lb.to_csv(groups), "leaderboard.md": lb.to_markdown(groups, refused),
             "leaderboard.html": lb.to_html(groups, title=args.title, extra_html=lbc.to_html_sections(coco_groups),
                                            refused=refused)}
    if coco_groups:
        texts["leaderboard.md"] += "\n" + lbc.to_markdown(coco_groups)
        texts["leaderboard_bop22.csv"] = lbc.to_csv(coco_groups)
    for name, text in texts.items():
        write_text(args.out / name, text)
    for key, g in groups.items():
        print(f"== {lb._title(key)}")
        rows = lb.summary_rows(g)
        print_table([{k: v for k, v in r.items() if " obj " not in k} for r in rows])
    for key, rows in coco_groups.items():
        print(f"== {lbc._title(key)}")
        print_table(rows)
    n_coco_cached = sum(e.cached for e in coco_entries)
    print(f"{len(entries) + len(coco_entries)} result file(s), {len(evaluated) + len(coco_entries) - n_coco_cached} "
          f"evaluated, {len(entries) - len(evaluated) + n_coco_cached} from the cache; "
          f"leaderboard written to {args.out}/leaderboard.html (.md, .csv)"
          + (f"; {len(refused)} refused" if refused else ""))
    return 2 if refused else 0


def _rewrite_cache(entries, cache: Path) -> None:
    from nerfpose.atomic import write_json

    for e in entries:
        write_json(cache / f"{e.key}.json", {"key": e.key, "result_file": str(e.path), "out": e.out})
