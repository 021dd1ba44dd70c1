"""The unit of error work (image_chunk_errors), its split over processes, and the automatic rule."""

from __future__ import annotations

import importlib
import json

import numpy as np
import pytest

from nerfpose.app.cli import main
from nerfpose.bop_eval.data import load_eval_data
from nerfpose.datasets.bop_io import save_results_csv

ev = importlib.import_module("nerfpose.bop_eval.evaluate")  # the package exports evaluate() by that name


@pytest.fixture(scope="module")
def pairs(synth, synth_results):
    root, _ = synth
    res = synth_results
    data = load_eval_data(root, "synthbop")
    row_img = ev._row_images(res, data)
    sel, _ = ev._select_bop19(res, row_img, data)
    pr, pg = ev._pairs(sel, res, row_img, data)
    needed = {n: np.ones(len(pr), bool) for n in ("vsd", "mssd", "mspd", "rete")}
    needed["mspd"][::3] = False  # some pairs not needed: NaN
    return res, data, pr, pg, needed


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[n], b[n], equal_nan=True) for n in a)


def test_chunks_of_images_give_the_same_errors_to_the_bit(pairs):
    res, data, pr, pg, needed = pairs
    whole = ev.image_chunk_errors(needed, pr, pg, res, data)
    assert np.isnan(whole["mspd"][0]) and np.isfinite(whole["mspd"][1])
    for n_chunks in (2, 5):
        chunks = ev.split_pairs_by_image(pg, data, n_chunks)
        assert sorted(np.concatenate(chunks).tolist()) == list(range(len(pr)))
        imgs = [set(data.gt_image[pg[c]].tolist()) for c in chunks]
        assert all(not (a & b) for i, a in enumerate(imgs) for b in imgs[i + 1:]), "an image in two chunks"
        merged = {n: np.full_like(v, np.nan) for n, v in whole.items()}
        for c in reversed(chunks):  # any order
            part = ev.image_chunk_errors({n: m[c] for n, m in needed.items()}, pr[c], pg[c], res, data)
            for n in merged:
                merged[n][c] = part[n]
        assert _same(merged, whole)
    # And in forked processes.
    timing: dict = {}
    assert _same(ev._all_errors(needed, pr, pg, res, data, 2, timing, None), whole)
    assert timing["workers"] == 2 and len(timing["vsd_s_per_pair"]) > 0


def test_auto_rule(monkeypatch, pairs):
    res, data, pr, pg, _ = pairs
    monkeypatch.setattr(ev, "available_cores", lambda: 2)
    assert ev.auto_workers(ev.AUTO_MIN_SECONDS * 0.99) == 1
    assert ev.auto_workers(ev.AUTO_MIN_SECONDS) == 2
    # The cost model: linear in pairs, points and symmetries (pruned beyond PRUNED_SYMMETRIES); VSD by area.
    one = np.zeros(len(pr), bool)
    one[0] = True
    m = data.model(int(res.obj_id[pr[0]]))
    w = ev.work_seconds({"mspd": one}, pr, res, data)
    assert w == pytest.approx(ev.POINT_SECONDS["mspd"] * len(m.pts) * min(len(m.sym_R), ev.PRUNED_SYMMETRIES))
    assert ev.work_seconds({"mspd": one, "mssd": one}, pr, res, data) > w
    assert ev.work_seconds({"vsd": one}, pr, res, data) == pytest.approx(
        ev.VSD_PAIR_SECONDS * data.width * data.height / (640 * 480))
    assert ev.work_seconds({"rete": np.ones(len(pr), bool)}, pr, res, data) == 0.0
    monkeypatch.setattr(ev, "available_cores", lambda: 1)
    assert ev.auto_workers(100.0) == 1


def test_workers_option(synth, synth_results, tmp_path, capsys):
    root, _ = synth
    p = tmp_path / "m_synthbop-test.csv"
    save_results_csv(p, synth_results)
    outs = []
    for w in (["--workers", "auto"], [], ["--workers", "2"]):
        out = tmp_path / f"out{len(outs)}"
        assert main(["eval", str(p), "--datasets-root", str(root), "--errors", "mssd,mspd", *w, "--out", str(out)]) == 0
        outs.append(json.loads((out / p.stem / "scores_bop19.json").read_text()))
    assert outs[0]["meta"]["timing"]["workers"] == 1  # a small run stays in this process
    assert outs[2]["meta"]["timing"]["workers"] == 2
    for o in outs:
        o["meta"].pop("timing")
    assert outs[0] == outs[1] == outs[2]
    assert main(["eval", str(p), "--datasets-root", str(root), "--workers", "0"]) == 2
    assert main(["eval", str(p), "--datasets-root", str(root), "--workers", "two"]) == 2
    assert "--workers" in capsys.readouterr().err


def test_ray_with_workers_is_refused(synth, synth_results, tmp_path, capsys):
    """--ray runs the errors as Ray tasks: an explicit --workers with it is refused (exit 2, nothing written),
    in eval and leaderboard, before any Ray connection."""
    root, _ = synth
    p = tmp_path / "m_synthbop-test.csv"
    save_results_csv(p, synth_results)
    for verb in ("eval", "leaderboard"):
        out = tmp_path / f"out_{verb}"
        assert main([verb, str(p), "--datasets-root", str(root), "--ray", "--workers", "2", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "--workers and --ray" in err and "leave --workers out" in err
        assert not out.exists()


def test_leaderboard_workers_default_auto(synth, synth_results, tmp_path):
    root, _ = synth
    p = tmp_path / "m_synthbop-test.csv"
    save_results_csv(p, synth_results)
    outs = []
    for w in ([], ["--workers", "2"]):
        out = tmp_path / f"lb{len(outs)}"
        assert main(["leaderboard", str(p), "--datasets-root", str(root), "--errors", "mssd,mspd", *w,
                     "--out", str(out), "--no-cache"]) == 0
        outs.append(json.loads(next((out / "cache").glob("*.json")).read_text())["out"])
    assert outs[0]["timing"]["workers"] == 1 and outs[1]["timing"]["workers"] == 2  # a small run: one process
    assert outs[0]["bop19"] == outs[1]["bop19"]
