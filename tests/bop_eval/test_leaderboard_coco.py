"""The leaderboard shows the BOP22 tracks when COCO result files are given (ranked, cached, escaped)."""

from __future__ import annotations

import json

import pytest

from nerfpose.bop_eval.synthetic_coco import make_coco_results, make_synthetic_coco_bop


def test_leaderboard_bop22_tables(tmp_path, capsys):
    pytest.importorskip("pycocotools")
    from nerfpose.app.cli import main
    from nerfpose.bop_eval.coco import evaluate_bop22, load_coco_gt

    d = make_synthetic_coco_bop(tmp_path / "ds", name="synthcoco", width=160, height=120, n_images=3,
                                n_instances=4, seed=5)
    files = []
    for m, kind in (("good", "gt"), ("<b>shifty", "shift")):
        f = tmp_path / f"{m}_synthcoco-test.json"
        f.write_text(json.dumps(make_coco_results(d, kind, seed=1)))
        files.append(f)
    out = tmp_path / "lb"
    args = ["leaderboard", *map(str, files), "--datasets-root", str(tmp_path / "ds"), "--out", str(out)]
    assert main(args) == 0
    first = capsys.readouterr().out
    assert "2 evaluated, 0 from the cache" in first
    md = (out / "leaderboard.md").read_text()
    page = (out / "leaderboard.html").read_text()
    rows = (out / "leaderboard_bop22.csv").read_text().splitlines()
    assert "BOP22 2D detection (bbox): synthcoco / test" in md and "BOP22 2D segmentation (segm)" in md
    assert "&lt;b&gt;shifty" in page and "<b>shifty" not in page
    # Ranked by AP: the GT file first in each track; values are the evaluator's.
    assert rows[0].startswith("dataset,split,split_type,track,rank,method,file,AP,")
    gt = load_coco_gt(tmp_path / "ds", "synthcoco")
    ap = evaluate_bop22(json.loads(files[1].read_text()), gt)["segm"]["AP"]
    segm = [r for r in rows[1:] if ",segm," in r]
    assert segm[0].split(",")[5] == "good" and repr(ap) in segm[1]
    assert main(args) == 0
    assert "0 evaluated, 2 from the cache" in capsys.readouterr().out
