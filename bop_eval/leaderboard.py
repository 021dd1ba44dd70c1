"""Leaderboards: many result CSVs -> cached evaluations -> Markdown, CSV and a self-contained HTML page.

Each CSV is evaluated once: its evaluation (the JSON-ready dict of :func:`nerfpose.bop_eval.evaluate`)
is cached as ``CACHE/{sha}.json`` where the key hashes the CSV's bytes, the dataset side
(:func:`dataset_fingerprint`: targets, GT, cameras, models, depth images of the target scenes), the
dataset/split, the error set and tasks, the alignment file if any, and the nerfpose version. A re-run
with one new CSV therefore evaluates only that one.

The method name of a row is the part of the file name before the first ``_`` (BOP's naming). Every
string taken from a file (method and file names, dataset names) is escaped in the HTML and the
Markdown; the page is self-contained (inline CSS, a few lines of inline JS for sorting, plots as PNG
data URIs) and carries a Content-Security-Policy that allows only its own script.
"""

from __future__ import annotations

import base64
import csv
import hashlib
import html
import io
import json
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nerfpose.errors import InputError

log = logging.getLogger(__name__)

#: Bump when the cached evaluation's layout changes.
CACHE_SCHEMA = 1
#: Files bigger than this are fingerprinted by (size, mtime) instead of their content.
CONTENT_HASH_MAX_BYTES = 64 << 20
#: Colour of the table header (the screenshot test looks for it).
HEADER_RGB = (31, 59, 92)


@dataclass
class Entry:
    """One evaluated result file.

    Attributes:
        path: the CSV. method: name before the first ``_``. dataset, split, split_type: evaluated on.
        key: cache key (hex sha256). out: the evaluation (JSON round-tripped: object ids are strings).
        cached: True when read from the cache.
    """

    path: Path
    method: str
    dataset: str
    split: str
    split_type: str | None
    key: str
    out: dict
    cached: bool

    @property
    def stem(self) -> str:
        return self.path.stem


def method_name(stem: str) -> str:
    """The method of ``METHOD_DATASET-SPLIT...``: everything before the first ``_``."""
    return stem.split("_", 1)[0]


# --------------------------------------------------------------------------------------------------
# Cache keys


def _file_digest(h, path: Path, root: Path, content: bool = True) -> None:
    rel = str(path.relative_to(root)) if path.is_relative_to(root) else str(path)
    h.update(rel.encode() + b"\0")
    try:
        st = path.stat()
    except FileNotFoundError:
        h.update(b"missing\0")
        return
    if content and st.st_size <= CONTENT_HASH_MAX_BYTES:
        h.update(hashlib.sha256(path.read_bytes()).digest())
    else:
        h.update(f"{st.st_size}:{st.st_mtime_ns}\0".encode())


def dataset_fingerprint(data, with_depth: bool) -> str:
    """Hex sha256 of everything of the dataset side an evaluation reads.

    Content of the targets file, camera.json, models_info.json and the evaluation models, and of
    scene_gt / scene_gt_info / scene_camera of the target scenes; the depth images of the target
    images (VSD only) by size and modification time (there can be thousands); the registry entry.
    """
    h = hashlib.sha256()
    h.update(repr(data.info).encode())
    root = Path(data.root)
    _file_digest(h, Path(data.targets_path), root)
    _file_digest(h, root / data.info.camera_file, root)
    _file_digest(h, Path(data.models_dir) / "models_info.json", root)
    for o in sorted(int(k) for k in data.models_info):
        _file_digest(h, Path(data.models_dir) / f"obj_{o:06d}.ply", root)
    from nerfpose.datasets.streams import stream_file

    for s in sorted(set(int(x) for x in data.im_scene)):
        sdir = Path(data.split_dir) / f"{s:06d}"
        st = getattr(data, "scene_streams", {}).get(s)  # per-stream layout: the files of the stream read
        for name in ("scene_gt", "scene_gt_info", "scene_camera"):
            _file_digest(h, stream_file(sdir, name, st), root)
    if with_depth:
        for k in range(len(data.im_id)):
            _file_digest(h, data.depth_path(k), root, content=False)
    return h.hexdigest()


def cache_key(csv_sha: str, fingerprint: str, dataset: str, split: str, split_type: str | None,
              errors: Sequence[str], tasks: Sequence[str], align_sha: str | None = None) -> str:
    """Hex sha256 of what determines an evaluation."""
    from nerfpose import __version__

    doc = {"schema": CACHE_SCHEMA, "nerfpose": __version__, "csv": csv_sha, "dataset_files": fingerprint,
           "dataset": dataset, "split": split, "split_type": split_type, "errors": list(errors),
           "tasks": list(tasks), "align": align_sha}
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()


def _read_cache(path: Path, key: str) -> dict | None:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:
        log.warning("cache entry %s is unreadable (%s): evaluating again", path, e)
        return None
    if not isinstance(doc, dict) or doc.get("key") != key or not isinstance(doc.get("out"), dict):
        log.warning("cache entry %s does not match its key: evaluating again", path)
        return None
    return doc["out"]


# --------------------------------------------------------------------------------------------------
# Evaluation of many files


def evaluate_many(
    paths: Sequence[str | Path],
    datasets_root: str | Path,
    cache_dir: str | Path | None,
    errors: Sequence[str],
    tasks: Sequence[str],
    *,
    dataset: str | None = None,
    split: str | None = None,
    split_type: str | None = None,
    targets: str | Path | None = None,
    workers: int | None = 1,
    align: str | Path | None = None,
    on_evaluate: Callable[[Path], None] | None = None,
    stream: str | None = None,
    refused: list[tuple[Path, str]] | None = None,
    errors_fn: Callable | None = None,
    threads: int = 1,
) -> list[Entry]:
    """Evaluate result CSVs, reusing cached evaluations.

    All files are read and checked (name, syntax, content, dataset) before anything is evaluated or
    written; a bad one raises :class:`InputError` naming it, or, with a ``refused`` list, is appended
    there as (path, the checker's message) and left out while the others are scored. Then each
    uncached file is evaluated and its cache entry written (atomically, complete).

    Args:
        paths: result CSVs (``METHOD_DATASET-SPLIT[-TYPE][_ANY].csv`` unless dataset/split are given).
        cache_dir: folder of ``{key}.json`` entries (None: no cache).
        errors, tasks: as :func:`nerfpose.bop_eval.evaluate`.
        align: an ``align.json`` applied to every estimate first (:mod:`nerfpose.bop_eval.align`).
        on_evaluate: called with the path before each (uncached) evaluation.
        stream: per-stream datasets: the stream to read (:func:`nerfpose.datasets.streams.scene_stream`).
        refused: collects the files refused (see above) instead of raising.
        errors_fn: the error computation of :func:`~nerfpose.bop_eval.evaluate.evaluate` (``--ray``:
            :class:`~nerfpose.bop_eval.ray_eval.RayErrors`); ``threads``: files evaluated at once (each
            thread waits on its own file's tasks, so that all files' chunks are in flight together).
    """
    from nerfpose.atomic import write_json
    from nerfpose.bop_eval.data import load_eval_data
    from nerfpose.bop_eval.evaluate import evaluate
    from nerfpose.bop_eval.results_check import check_results, raise_first, result_file_target
    from nerfpose.datasets.bop_io import parse_results_csv

    alignments, align_sha = None, None
    if align is not None:
        from nerfpose.bop_eval.align import load_alignment

        alignments = load_alignment(align)
        align_sha = hashlib.sha256(Path(align).read_bytes()).hexdigest()
    seen: set[Path] = set()
    todo = []
    data_cache: dict = {}
    fp_cache: dict = {}
    for p in map(Path, paths):
        rp = p.resolve()
        if rp in seen:
            log.warning("%s is given twice: listed once", p)
            continue
        seen.add(rp)
        try:
            ds, sp, st = result_file_target(p, p.stem, dataset, split, split_type)
            raw = p.read_bytes()
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError as e:
                raise InputError("not UTF-8 text", file=p, line=raw[: e.start].count(b"\n") + 1) from None
            res = parse_results_csv(text, str(p))
            raise_first(check_results(res))
            dkey = (ds, sp, st, None if targets is None else str(targets))
            if dkey not in data_cache:
                data_cache[dkey] = load_eval_data(datasets_root, ds, sp, st, targets, stream=stream)
                fp_cache[dkey] = dataset_fingerprint(data_cache[dkey], with_depth="vsd" in errors)
            key = cache_key(hashlib.sha256(raw).hexdigest(), fp_cache[dkey], ds, sp, st, errors, tasks, align_sha)
            todo.append((p, res, ds, sp, st, dkey, key))
        except InputError as e:
            if refused is None:
                raise
            log.warning("%s refused: %s", p, e)
            refused.append((p, str(e)))

    def one(job) -> Entry | None:
        p, res, ds, sp, st, dkey, key = job
        cpath = Path(cache_dir) / f"{key}.json" if cache_dir is not None else None
        out = _read_cache(cpath, key) if cpath is not None else None
        cached = out is not None
        if out is None:
            if on_evaluate:
                on_evaluate(p)
            warnings: list[str] = []
            if alignments is not None:
                from nerfpose.bop_eval.align import apply_alignment

                res, warnings = apply_alignment(res, alignments)
            try:
                out = evaluate(res, datasets_root, ds, sp, errors, targets, tasks=tasks, split_type=st,
                               workers=workers, data=data_cache[dkey], errors_fn=errors_fn)
            except InputError as e:
                if refused is None:
                    raise
                log.warning("%s refused: %s", p, e)
                refused.append((p, str(e)))
                return None
            out["warnings"] = warnings + out["warnings"]
            out = json.loads(json.dumps(out))  # the same types as a cached entry (string object ids)
            if cpath is not None:
                write_json(cpath, {"key": key, "result_file": str(p), "out": out})
        out["result_file"] = str(p)
        return Entry(path=p, method=method_name(p.stem), dataset=ds, split=sp, split_type=st, key=key,
                     out=out, cached=cached)

    from nerfpose.bop_eval.ray_eval import map_files

    entries = [e for e in map_files(one, todo, threads) if e is not None]
    return entries


# --------------------------------------------------------------------------------------------------
# Tables


def _group_key(e: Entry) -> tuple[str, str, str]:
    return (e.dataset, e.split, e.split_type or "")


def group_entries(entries: Sequence[Entry]) -> dict[tuple[str, str, str], list[Entry]]:
    """(dataset, split, split_type) -> entries, best first (AR, else mAP; then file name)."""
    groups: dict[tuple[str, str, str], list[Entry]] = {}
    for e in entries:
        groups.setdefault(_group_key(e), []).append(e)

    def score(e: Entry) -> float:
        b19, b24 = e.out.get("bop19", {}), e.out.get("bop24", {})
        v = b19.get("bop19_average_recall", b24.get("bop24_mAP"))
        if v is None:
            vals = [x for k, x in {**b19, **b24}.items() if k.startswith(("bop19_average_recall", "bop24_mAP"))]
            v = vals[0] if vals else None
        return -math.inf if v is None or not np.isfinite(v) else float(v)

    return {k: sorted(v, key=lambda e: (-score(e), e.stem)) for k, v in sorted(groups.items())}


def _object_headline(po: dict) -> float | None:
    """Per-object headline: BOP19 AR, else the BOP24 mAP (mean of mssd/mspd AP)."""
    if po.get("recall_bop19") is not None:
        return po["recall_bop19"]
    aps = [po[k] for k in ("ap_mssd", "ap_mspd") if po.get(k) is not None]
    return float(np.mean(aps)) if aps else None


def summary_rows(group: Sequence[Entry]) -> list[dict]:
    """Rows of one (dataset, split): rank, method, file, the scores of ``nerfpose eval``'s table,
    time per image, then the per-object headline score (``AR obj N`` / ``mAP obj N``)."""
    from nerfpose.bop_eval.cli import summary_row

    rows = []
    for rank, e in enumerate(group, 1):
        s = summary_row(e.stem, e.out)
        row = {"rank": rank, "method": e.method, "file": e.path.name}
        row.update({k: v for k, v in s.items() if k not in ("result", "dataset")})
        t = row.pop("time/im [s]", None)
        row["time/im [s]"] = None if t is None or t < 0 else t
        for po in e.out.get("per_object", []):
            lab = "AR" if po.get("recall_bop19") is not None else "mAP"
            row[f"{lab} obj {po['obj_id']}"] = _object_headline(po)
        rows.append(row)
    return rows


def object_rows(group: Sequence[Entry]) -> list[dict]:
    """Long table of one (dataset, split): per method and object, AR and the recall of each error
    (and BOP24 AP of mssd/mspd when evaluated); the file name too when two files share a method."""
    rows = []
    dup = len({e.method for e in group}) < len(group)  # then the file name tells the rows apart
    for e in group:
        for po in e.out.get("per_object", []):
            row = {"method": e.method, **({"file": e.path.name} if dup else {}), "obj_id": po["obj_id"],
                   "targets": po.get("targets")}
            if "recall_bop19" in po:
                row["AR"] = po["recall_bop19"]
            for k, v in po.items():
                if k.startswith("recall_") and k != "recall_bop19":
                    row[f"AR_{k[7:].upper()}"] = v
                elif k.startswith("ap_"):
                    row[f"AP_{k[3:].upper()}"] = v
            rows.append(row)
    return rows


def _columns(rows: Sequence[dict]) -> list[str]:
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    return cols


def _fmt(v, digits: int = 4) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return "-" if not np.isfinite(v) else f"{v:.{digits}f}"
    return str(v)


_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def _csv_text(v: str) -> str:
    """A text cell that a spreadsheet will not run as a formula (OWASP "CSV injection"): a leading
    ``'`` before text that starts with = + - @ tab or CR (method names come from file names)."""
    return "'" + v if v.startswith(_FORMULA_START) else v


def to_csv(groups: dict[tuple[str, str, str], list[Entry]]) -> str:
    """leaderboard.csv: one row per result file (dataset, split, split_type, then :func:`summary_rows`);
    numbers as Python reprs, text guarded against formula injection (:func:`_csv_text`)."""
    rows = []
    for (ds, sp, st), g in groups.items():
        for r in summary_rows(g):
            rows.append({"dataset": ds, "split": sp, "split_type": st, **r})
    return rows_to_csv(rows)


def rows_to_csv(rows: Sequence[dict]) -> str:
    """CSV text of ``rows`` (columns in first-seen order, :func:`_columns`): numbers as Python reprs,
    None empty, text guarded against formula injection (:func:`_csv_text`)."""
    cols = _columns(rows)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow(["" if r.get(c) is None else repr(r[c]) if isinstance(r[c], float)
                    else _csv_text(r[c]) if isinstance(r[c], str) else r[c] for c in cols])
    return buf.getvalue()


def _md(s) -> str:
    return html.escape(" ".join(str(s).split()), quote=False).replace("|", "\\|").replace("`", "\\`")


def _title(key: tuple[str, str, str]) -> str:
    ds, sp, st = key
    return f"{ds} / {sp}" + (f" ({st})" if st else "")


def refused_rows(refused: Sequence[tuple[Path, str]]) -> list[dict]:
    """Rows of the files a leaderboard left out: file name and the checker's message."""
    return [{"file": Path(p).name, "refused because": msg} for p, msg in refused]


def to_markdown(groups: dict[tuple[str, str, str], list[Entry]], refused: Sequence[tuple[Path, str]] = ()) -> str:
    """leaderboard.md: one table per (dataset, split), then the refused files if any."""
    out = ["# Leaderboard", ""]
    for key, g in groups.items():
        rows = summary_rows(g)
        cols = _columns(rows)
        out += [f"## {_md(_title(key))}", "", "| " + " | ".join(_md(c) for c in cols) + " |",
                "|" + "|".join("---" for _ in cols) + "|"]
        out += ["| " + " | ".join(_md(_fmt(r.get(c))) for c in cols) + " |" for r in rows]
        out.append("")
    if refused:
        out += ["## Refused files", "", "| file | refused because |", "|---|---|"]
        out += [f"| {_md(r['file'])} | {_md(r['refused because'])} |" for r in refused_rows(refused)]
        out.append("")
    return "\n".join(out)


# --------------------------------------------------------------------------------------------------
# Plots


def recall_curves(e: Entry) -> dict[str, tuple[list[float], list[float], str]]:
    """Curves of one entry: name -> (thresholds, values, x label). BOP19 recall per threshold of each
    multi-threshold error (VSD averaged over its taus); BOP24 mAP per threshold when evaluated."""
    from nerfpose.bop_eval.evaluate import BOP19_TH, MSPD_TH, MSSD_MM_TH

    curves = {}
    errs = e.out.get("bop19", {}).get("errors", {})
    if "vsd" in errs:
        r = np.asarray(errs["vsd"]["recalls"], float).reshape(-1, len(BOP19_TH)).mean(axis=0)
        curves["VSD recall"] = (list(BOP19_TH), r.tolist(), "threshold on VSD (tau averaged)")
    if "mssd" in errs:
        curves["MSSD recall"] = (list(BOP19_TH), errs["mssd"]["recalls"], "threshold / object diameter")
    if "mspd" in errs:
        curves["MSPD recall"] = (list(MSPD_TH), errs["mspd"]["recalls"], "threshold (px at 640 px width)")
    det = e.out.get("bop24", {}).get("errors", {})
    for name, th, lab in (("mssd", BOP19_TH, "threshold / object diameter"), ("mspd", MSPD_TH, "threshold (px)"),
                          ("mssd_mm", MSSD_MM_TH, "threshold (mm)")):
        d = det.get(name)
        if not d:
            continue
        per_t = [v for o, v in d["obj_ap_per_threshold"].items() if d["obj_positives"].get(o)]
        if per_t:
            curves[f"{name.upper()} AP (BOP24)"] = (list(th), np.mean(np.asarray(per_t, float), axis=0).tolist(), lab)
    return curves


def _mpl_text(s: str) -> str:
    """A label matplotlib shows literally (no mathtext from ``$``)."""
    return s.replace("$", r"\$")


def recall_plot_png(group: Sequence[Entry], dpi: int = 90) -> bytes | None:
    """PNG bytes of the curves of one (dataset, split), one panel per curve, one line per entry (None
    when there is no multi-threshold error)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    per = [recall_curves(e) for e in group]
    names = list(dict.fromkeys(n for c in per for n in c))
    if not names:
        return None
    dup = len({e.method for e in group}) < len(group)
    ncol = min(3, len(names))
    nrow = math.ceil(len(names) / ncol)
    fig = Figure(figsize=(4.2 * ncol, 3.3 * nrow + 0.5), dpi=dpi)
    axes = fig.subplots(nrow, ncol, squeeze=False).ravel()
    for ax, n in zip(axes, names):
        for i, (e, c) in enumerate(zip(group, per)):
            if n in c:
                x, y, lab = c[n]
                ax.plot(x, y, marker="o", ms=3, lw=2, color=f"C{i % 10}",
                        label=_mpl_text(e.stem if dup else e.method))
                ax.set_xlabel(lab)
        ax.set_title(n)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    for ax in axes[len(names):]:
        ax.set_visible(False)
    axes[0].legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


# --------------------------------------------------------------------------------------------------
# HTML

_SORT_JS = """
function npSort(th, dir) {
  var table = th.closest('table'), tb = table.tBodies[0];
  var i = Array.prototype.indexOf.call(th.parentNode.children, th);
  var asc = dir ? dir === 'asc' : th.getAttribute('data-dir') !== 'asc';
  var rows = Array.prototype.slice.call(tb.rows);
  rows.sort(function (a, b) {
    var x = a.cells[i].getAttribute('data-v'), y = b.cells[i].getAttribute('data-v');
    if (x === '' || y === '') { return (x === '') - (y === ''); }
    var nx = parseFloat(x), ny = parseFloat(y);
    var c = (!isNaN(nx) && !isNaN(ny)) ? nx - ny : x.localeCompare(y);
    return asc ? c : -c;
  });
  rows.forEach(function (r) { tb.appendChild(r); });
  th.parentNode.querySelectorAll('th').forEach(function (h) { h.removeAttribute('data-dir'); });
  th.setAttribute('data-dir', asc ? 'asc' : 'desc');
}
document.querySelectorAll('table.sortable th').forEach(function (th) {
  th.addEventListener('click', function () { npSort(th); });
});
var m = /^#sort=([^:]+)(?::(asc|desc))?$/.exec(decodeURIComponent(location.hash));
if (m) {
  document.querySelectorAll('table.sortable th').forEach(function (th) {
    if (th.getAttribute('data-key') === m[1]) { npSort(th, m[2] || 'desc'); }
  });
}
""".strip()

_CSS = """
body { font-family: sans-serif; margin: 16px; color: #222; background: #fff; }
table { border-collapse: collapse; margin: 8px 0 20px; font-size: 13px; }
th { background: rgb%s; color: #fff; cursor: pointer; padding: 5px 8px; white-space: nowrap; }
th[data-dir=asc]::after { content: " \\25B2"; } th[data-dir=desc]::after { content: " \\25BC"; }
td { padding: 4px 8px; border-bottom: 1px solid #ddd; white-space: nowrap; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
tbody tr:nth-child(even) { background: #f3f5f8; }
img.plot { max-width: 100%%; display: block; margin: 8px 0 24px; }
.meta { color: #666; font-size: 12px; }
div.scroll { overflow-x: auto; }
""".strip() % (HEADER_RGB,)


def _slug(c: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in c).strip("_")


def _html_table(rows: Sequence[dict], table_id: str) -> str:
    cols = _columns(rows)
    esc = html.escape
    head = "".join(f'<th data-key="{esc(_slug(c))}" title="click to sort">{esc(c)}</th>' for c in cols)
    body = []
    for r in rows:
        cells = []
        for c in cols:
            v = r.get(c)
            num = isinstance(v, (int, float)) and not isinstance(v, bool)
            dv = "" if v is None or (isinstance(v, float) and not np.isfinite(v)) else (repr(v) if num else str(v))
            cells.append(f'<td class="{"num" if num else "txt"}" data-v="{esc(dv)}">{esc(_fmt(v))}</td>')
        body.append("<tr>" + "".join(cells) + "</tr>")
    return (f'<div class="scroll"><table class="sortable" id="{esc(table_id)}"><thead><tr>{head}</tr></thead>'
            f'<tbody>\n{chr(10).join(body)}\n</tbody></table></div>')


def to_html(groups: dict[tuple[str, str, str], list[Entry]], title: str = "nerfpose leaderboard",
            extra_html: str = "", refused: Sequence[tuple[Path, str]] = ()) -> str:
    """The self-contained leaderboard page (sortable tables and embedded PNG plots); ``extra_html``
    (already escaped sections, e.g. the BOP22 tables of :mod:`nerfpose.bop_eval.leaderboard_coco`) follows,
    the refused files last."""
    from nerfpose import __version__

    esc = html.escape
    script_hash = base64.b64encode(hashlib.sha256(_SORT_JS.encode()).digest()).decode()
    csp = (f"default-src 'none'; img-src data:; style-src 'unsafe-inline'; script-src 'sha256-{script_hash}'")
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             f'<meta http-equiv="Content-Security-Policy" content="{csp}">',
             f"<title>{esc(title)}</title><style>{_CSS}</style></head><body>",
             f"<h1>{esc(title)}</h1>",
             f'<p class="meta">nerfpose {esc(__version__)}; click a column header to sort; '
             "AR = BOP19 average recall (mean of VSD, MSSD, MSPD); time per image in seconds.</p>"]
    for gi, (key, g) in enumerate(groups.items()):
        parts.append(f'<section class="group"><h2>{esc(_title(key))}</h2>')
        parts.append(_html_table(summary_rows(g), f"summary-{gi}"))
        png = recall_plot_png(g)
        if png is not None:
            parts.append(f"<h3>Recall versus threshold</h3><img class=\"plot\" alt=\"recall versus threshold, "
                         f"{esc(_title(key))}\" src=\"data:image/png;base64,{base64.b64encode(png).decode()}\">")
        parts.append("<h3>Per object and error</h3>")
        parts.append(_html_table(object_rows(g), f"objects-{gi}"))
        parts.append("</section>")
    if extra_html:
        parts.append(extra_html)
    if refused:
        parts.append('<section class="refused"><h2>Refused files</h2>')
        parts.append(_html_table(refused_rows(refused), "refused"))
        parts.append("</section>")
    parts.append(f"<script>{_SORT_JS}</script></body></html>")
    return "\n".join(parts) + "\n"
