"""The BOP22 2D tracks on the leaderboard: COCO result JSONs -> one table per (dataset, split, track).

``nerfpose leaderboard`` passes its ``.json`` / ``.json.gz`` files here (CSV files go to
:mod:`nerfpose.bop_eval.leaderboard`). Each file is scored by :func:`nerfpose.bop_eval.coco_cli.evaluate_file`
on every track it carries and cached as ``CACHE/bop22-{sha}.json``, the key hashing the file's bytes,
the COCO GT of the target scenes, the dataset/split/bbox type and the nerfpose version. Rows are ranked
by AP (then file name); strings from files are escaped as in the pose tables.
"""

from __future__ import annotations

import hashlib
import html
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from nerfpose.errors import InputError

#: Columns of a track's table, from the toolkit's keys.
COLUMNS = ("AP", "AP50", "AP75", "AP_small", "AP_medium", "AP_large", "AR1", "AR10", "AR100")
TRACK_TITLES = {"bbox": "BOP22 2D detection (bbox)", "segm": "BOP22 2D segmentation (segm)"}


@dataclass
class CocoEntry:
    """One evaluated COCO result file: ``out`` as :func:`evaluate_file` returns it."""

    path: Path
    method: str
    key: str
    out: dict
    cached: bool


def evaluate_coco_many(paths: Sequence[str | Path], datasets_root: str | Path, cache_dir: str | Path | None, *,
                       dataset: str | None = None, split: str | None = None, split_type: str | None = None,
                       targets: str | Path | None = None, bbox_type: str = "amodal",
                       stream: str | None = None, refused: list[tuple[Path, str]] | None = None
                       ) -> list[CocoEntry]:
    """Score COCO result files (cached); a bad file raises InputError naming it before anything is written,
    or, with a ``refused`` list, is appended there as (path, the checker's message) and left out while
    the others are scored (as :func:`nerfpose.bop_eval.leaderboard.evaluate_many`)."""
    from nerfpose import __version__
    from nerfpose.atomic import write_json
    from nerfpose.bop_eval.coco import load_coco_gt
    from nerfpose.bop_eval.coco_cli import evaluate_file, result_name
    from nerfpose.bop_eval.leaderboard import method_name
    from nerfpose.bop_eval.results_check import result_file_target

    gt_cache: dict = {}
    fp: dict = {}
    todo = []

    def refuse(p: Path, e: InputError) -> None:
        if refused is None:
            raise e
        refused.append((p, str(e)))

    for p in map(Path, paths):
        try:
            ds, sp, st = result_file_target(p, result_name(p), dataset, split, split_type)
            gkey = (ds, sp, st, str(targets), bbox_type, stream)
            if gkey not in fp:
                gt_cache[gkey] = load_coco_gt(datasets_root, ds, sp, st, targets, bbox_type, stream)
                fp[gkey] = hashlib.sha256(json.dumps(gt_cache[gkey].scenes, sort_keys=True).encode()).hexdigest()
        except InputError as e:
            refuse(p, e)
            continue
        h = hashlib.sha256()
        for part in (p.read_bytes(), fp[gkey].encode(), json.dumps([ds, sp, st, bbox_type, __version__]).encode()):
            h.update(hashlib.sha256(part).digest())
        todo.append((p, ds, sp, st, h.hexdigest()))
    entries = []
    for p, ds, sp, st, key in todo:
        cpath = Path(cache_dir) / f"bop22-{key}.json" if cache_dir is not None else None
        out = None
        if cpath is not None and cpath.is_file():
            try:
                c = json.loads(cpath.read_text())
                out = c["out"] if c.get("key") == key else None
            except (OSError, ValueError, KeyError, TypeError):
                out = None
        cached = out is not None
        if out is None:
            try:
                out = evaluate_file(p, Path(datasets_root), ds, sp, st, targets, bbox_type, stream, gt_cache)
            except InputError as e:
                refuse(p, e)
                continue
            if cpath is not None:
                write_json(cpath, {"key": key, "result_file": str(p), "out": out})
        out["result_file"] = str(p)
        entries.append(CocoEntry(path=p, method=method_name(result_name(p)), key=key, out=out, cached=cached))
    return entries


def coco_groups(entries: Sequence[CocoEntry]) -> dict[tuple[str, str, str, str], list[dict]]:
    """(dataset, split, split_type, track) -> rows (rank, method, file, the scores, time/im), best AP first."""
    groups: dict[tuple[str, str, str, str], list[tuple[CocoEntry, dict]]] = {}
    for e in entries:
        o = e.out
        for track, s in o["tracks"].items():
            groups.setdefault((o["dataset"], o["split"], o["split_type"] or "", track), []).append((e, s))
    out = {}
    for k in sorted(groups):
        items = sorted(groups[k], key=lambda es: (-es[1]["AP"], es[0].path.name))
        rows = []
        for rank, (e, s) in enumerate(items, 1):
            t = s["average_time_per_image"]
            rows.append({"rank": rank, "method": e.method, "file": e.path.name, **{c: s[c] for c in COLUMNS},
                         "time/im [s]": None if t < 0 else t})
        out[k] = rows
    return out


def _title(key: tuple[str, str, str, str]) -> str:
    ds, sp, st, track = key
    return f"{TRACK_TITLES.get(track, track)}: {ds} / {sp}" + (f" ({st})" if st else "")


def to_markdown(groups: dict) -> str:
    from nerfpose.bop_eval.leaderboard import _columns, _fmt, _md

    out = []
    for key, rows in groups.items():
        cols = _columns(rows)
        out += [f"## {_md(_title(key))}", "", "| " + " | ".join(_md(c) for c in cols) + " |",
                "|" + "|".join("---" for _ in cols) + "|"]
        out += ["| " + " | ".join(_md(_fmt(r.get(c))) for c in cols) + " |" for r in rows]
        out.append("")
    return "\n".join(out)


def to_html_sections(groups: dict) -> str:
    from nerfpose.bop_eval.leaderboard import _html_table

    parts = []
    for gi, (key, rows) in enumerate(groups.items()):
        parts.append(f'<section class="group"><h2>{html.escape(_title(key))}</h2>')
        parts.append('<p class="meta">COCO AP / AR as bop_toolkit\'s eval_bop22_coco.py (GT under 10 % visible '
                     "ignored).</p>")
        parts.append(_html_table(rows, f"bop22-{gi}"))
        parts.append("</section>")
    return "\n".join(parts)


def to_csv(groups: dict) -> str:
    """leaderboard_bop22.csv: one row per (file, track); text guarded against formula injection."""
    from nerfpose.bop_eval.leaderboard import rows_to_csv

    return rows_to_csv([{"dataset": ds, "split": sp, "split_type": st, "track": tr, **r}
                        for (ds, sp, st, tr), g in groups.items() for r in g])
