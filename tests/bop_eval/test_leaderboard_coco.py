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


def test_bad_coco_file_is_refused_and_listed(tmp_path, capsys):
    """A bad COCO file is left out and listed (stderr, leaderboard.md), as a bad CSV; the others are scored;
    exit 2."""
    pytest.importorskip("pycocotools")
    from nerfpose.app.cli import main

    d = make_synthetic_coco_bop(tmp_path / "ds", name="synthcoco", width=160, height=120, n_images=2,
                                n_instances=3, seed=6)
    good = tmp_path / "good_synthcoco-test.json"
    good.write_text(json.dumps(make_coco_results(d, "gt", seed=1)))
    bad_entry = make_coco_results(d, "gt", seed=1)
    del bad_entry[1]["score"]
    bad = tmp_path / "bad_synthcoco-test.json"
    bad.write_text(json.dumps(bad_entry))
    broken = tmp_path / "broken_synthcoco-test.json"
    broken.write_text("[{")
    noname = tmp_path / "noname.json"
    noname.write_text("[]")
    out = tmp_path / "lb"
    assert main(["leaderboard", str(bad), str(good), str(broken), str(noname), "--datasets-root",
                 str(tmp_path / "ds"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    for f in (bad, broken, noname):
        assert f"refused {f}" in err
    assert err.index(str(bad)) < err.index(str(broken)) < err.index(str(noname))  # in the order given
    md = (out / "leaderboard.md").read_text()
    assert "## Refused files" in md and "bad_synthcoco-test.json" in md and "score" in md
    assert "good" in (out / "leaderboard_bop22.csv").read_text()
    assert "bad" not in (out / "leaderboard_bop22.csv").read_text()
