"""BOP22 COCO tracks: every key equals eval_bop22_coco.py's (toolkit values written in the tests, and an
independent line-by-line reading of the fork, tests/bop_eval/coco_reference.py), CLI, checks."""

from __future__ import annotations

import json
import random

import coco_reference as ref
import numpy as np
import pytest
from coco_toolkit_values import TOOLKIT_SCORES

from nerfpose.bop_eval import coco
from nerfpose.bop_eval.synthetic_coco import RESULT_KINDS, make_coco_results, make_synthetic_coco_bop
from nerfpose.errors import InputError

TRACKS = [("bbox", "amodal", "scores_bop22_coco_bbox.json"), ("segm", "amodal", "scores_bop22_coco_segm.json"),
          ("bbox", "modal", "scores_bop22_coco_bbox_modal.json")]
KEYS = list(coco.RES_TYPES) + [coco.TIME_KEY]


@pytest.fixture(scope="module")
def cds(tmp_path_factory):
    """(datasets_root, dataset_dir) of the data TOOLKIT_SCORES was computed on."""
    root = tmp_path_factory.mktemp("coco")
    return root, make_synthetic_coco_bop(root, name="synthcoco", seed=0)


@pytest.fixture(scope="module")
def results(cds):
    return {k: make_coco_results(cds[1], k, seed=1) for k in RESULT_KINDS}


def _close(a: dict, b: dict, tol: float = 1e-9) -> None:
    assert set(KEYS) <= set(a) and set(KEYS) <= set(b)
    bad = {k: (a[k], b[k]) for k in KEYS if abs(a[k] - b[k]) > tol}
    assert not bad, bad


def test_perturbations_cover_the_cases(cds, results):
    """The data has ignored GT (under 10 % visible), hidden GT, all three COCO area classes, and the
    perturbations do what they say."""
    gt = json.loads((cds[1] / "test" / "000001" / "scene_gt_info.json").read_text())
    vf = [g["visib_fract"] for im in gt.values() for g in im]
    assert any(0 < v < 0.1 for v in vf) and any(v == 0 for v in vf)
    areas = [ref._mask(p).sum() for p in (cds[1] / "test" / "000001" / "mask").iterdir()]
    assert min(areas) < 32 ** 2 and max(areas) > 96 ** 2 and any(32 ** 2 < a < 96 ** 2 for a in areas)
    n = len(results["gt"])
    assert len(results["missing"]) < 0.8 * n and len(results["fp"]) > n and len(results["tied"]) > n
    assert len({r["score"] for r in results["tied"]}) <= 3
    assert any(isinstance(r["segmentation"]["counts"], str) for r in results["gt"])
    assert any(isinstance(r["segmentation"]["counts"], list) for r in results["gt"])


@pytest.mark.parametrize("kind", RESULT_KINDS)
def test_reference_equals_toolkit(cds, results, kind):
    """The independent reading of the fork gives the toolkit's values (no pycocotools needed)."""
    for at, bt, fname in TRACKS:
        _close(ref.evaluate(cds[1], results[kind], at, bt), TOOLKIT_SCORES[(kind, fname)])


@pytest.mark.parametrize("kind", RESULT_KINDS)
def test_production_equals_toolkit(cds, results, kind):
    pytest.importorskip("pycocotools")
    for at, bt, fname in TRACKS:
        gt = coco.load_coco_gt(cds[0], "synthcoco", bbox_type=bt)
        _close(coco.evaluate_bop22(results[kind], gt, (at,))[at], TOOLKIT_SCORES[(kind, fname)])


def test_gt_file_gives_perfect_ap_but_not_perfect_ar1(results):
    s = TOOLKIT_SCORES[("gt", "scores_bop22_coco_segm.json")]
    assert s["AP"] == 1.0 and s["AR100"] == 1.0 and s["AR1"] < 1.0


def test_plain_pycocotools_differs_where_the_fork_keeps_ignore(cds, results):
    """PyPI's COCOeval (ignore overwritten) gives another AR1 on the GT file: the fork's line matters."""
    pytest.importorskip("pycocotools")
    from pycocotools.cocoeval import COCOeval

    gt = coco.load_coco_gt(cds[0], "synthcoco")
    gt_dict, res, _ = coco.merge_scenes(gt, results["gt"], "segm")
    fork = coco.coco_scores(gt_dict, res, "segm")
    orig = coco.fork_cocoeval
    try:
        coco.fork_cocoeval = lambda: COCOeval
        plain = coco.coco_scores(gt_dict, res, "segm")
    finally:
        coco.fork_cocoeval = orig
    assert fork == {k: TOOLKIT_SCORES[("gt", "scores_bop22_coco_segm.json")][k] for k in coco.RES_TYPES}
    assert plain["AR1"] != fork["AR1"]


def _variants(results):
    rng = random.Random(7)
    out = {}
    r = [dict(e) for e in results["tied"]]
    out["tied_reversed_within_image"] = sorted(r, key=lambda e: (e["scene_id"], e["image_id"]))[::-1]
    r = [dict(e) for e in results["fp"]]
    rng.shuffle(r)
    out["fp_shuffled"] = r
    r = [dict(e) for e in results["shift"]]
    for e in r:
        e.pop("time")
    out["no_time"] = r
    r = [dict(e, scene_id=70 + e["scene_id"]) for e in results["gt"]]
    out["no_target_scene"] = r
    return out


@pytest.mark.parametrize("name", ["tied_reversed_within_image", "fp_shuffled", "no_time", "no_target_scene"])
def test_production_equals_reference_on_variants(cds, results, name):
    """Order within an image, shuffled files, no times, nothing in the targets (every key -1)."""
    pytest.importorskip("pycocotools")
    ents = _variants(results)[name]
    for at, bt, fname in TRACKS:
        gt = coco.load_coco_gt(cds[0], "synthcoco", bbox_type=bt)
        got = coco.evaluate_bop22(ents, gt, (at,))[at]
        _close(got, ref.evaluate(cds[1], ents, at, bt))
        _close(got, TOOLKIT_SCORES[(name, fname)])
        if name == "no_target_scene":
            assert all(got[k] == -1.0 for k in KEYS)
        if name == "no_time":
            assert got[coco.TIME_KEY] == -1.0


def test_order_of_tied_scores_matters(cds, results):
    pytest.importorskip("pycocotools")
    gt = coco.load_coco_gt(cds[0], "synthcoco")
    a = coco.evaluate_bop22(results["tied"], gt, ("bbox",))["bbox"]
    b = coco.evaluate_bop22(_variants(results)["tied_reversed_within_image"], gt, ("bbox",))["bbox"]
    assert a != b


def test_empty_boxes_leave_the_bbox_track(cds, results):
    """Entries with ``bbox: []`` count in segm only (the toolkit's filter); the segm areas then come from
    the masks when the first result has no box."""
    pytest.importorskip("pycocotools")
    ents = [dict(e, bbox=[] if i % 3 == 0 else e["bbox"]) for i, e in enumerate(results["erode"])]
    gt = coco.load_coco_gt(cds[0], "synthcoco")
    _close(coco.evaluate_bop22(ents, gt, ("bbox",))["bbox"], ref.evaluate(cds[1], ents, "bbox"))
    # segm with a box-less first result: the toolkit's loadRes fails on uncompressed RLE (refused, naming
    # the entry); with compressed RLE it takes the areas from the masks.
    with pytest.raises(InputError, match="uncompressed"):
        coco.evaluate_bop22(ents, gt, ("segm",))
    for e in ents:
        e["segmentation"] = {"counts": coco.rle_to_string(coco.rle_counts(e["segmentation"])),
                             "size": e["segmentation"]["size"]}
    got = coco.evaluate_bop22(ents, gt, ("segm",))["segm"]
    _close(got, ref.evaluate(cds[1], ents, "segm"))
    _close(got, TOOLKIT_SCORES[("empty_boxes_compressed", "scores_bop22_coco_segm.json")])
    _close(coco.evaluate_bop22(ents, gt, ("bbox",))["bbox"],
           TOOLKIT_SCORES[("empty_boxes_compressed", "scores_bop22_coco_bbox.json")])


def test_gt_file_is_read_when_present(cds, results, tmp_path):
    """scene_gt_coco.json is used where it exists: one with every instance flagged ignore scores -1."""
    pytest.importorskip("pycocotools")
    import shutil

    d = shutil.copytree(cds[1], tmp_path / "synthcoco")
    for s in (1, 2):
        g = coco.load_coco_gt(cds[0], "synthcoco").scenes[s]
        for a in g["annotations"]:
            a["ignore"] = True
        (d / "test" / f"{s:06d}" / "scene_gt_coco.json").write_text(json.dumps(g))
    gt = coco.load_coco_gt(tmp_path, "synthcoco")
    assert all(v.endswith("scene_gt_coco.json") for v in gt.sources.values())
    s = coco.evaluate_bop22(results["gt"], gt, ("bbox",))["bbox"]
    assert s["AP"] == -1.0 and s["AR100"] == -1.0


def test_rle_round_trips(cds):
    rng = np.random.default_rng(0)
    for _ in range(20):
        m = rng.random((int(rng.integers(1, 30)), int(rng.integers(1, 30)))) < rng.random()
        u = coco.binary_mask_to_rle(m)
        assert sum(u["counts"]) == m.size
        s = coco.rle_to_string(u["counts"])
        assert coco.rle_from_string(s) == u["counts"]
        assert np.array_equal(coco.rle_decode(u), m) and np.array_equal(coco.rle_decode({**u, "counts": s}), m)
        assert np.array_equal(ref.decode({**u, "counts": s}), m)
    pc = pytest.importorskip("pycocotools.mask")
    m = ref._mask(next((cds[1] / "test" / "000001" / "mask").iterdir()))
    enc = pc.encode(np.asfortranarray(m.astype(np.uint8)))
    assert enc["counts"].decode() == coco.rle_to_string(coco.binary_mask_to_rle(m)["counts"])


# ----------------------------------------------------------------------------------------- checks, CLI


def _write(path, ents):
    path.write_text(json.dumps(ents))
    return path


@pytest.mark.parametrize("mutate,field", [
    (lambda e: e.pop("score"), "[3].score"),
    (lambda e: e.update(score=float("nan")), "[3].score"),
    (lambda e: e.update(image_id="0"), "[3].image_id"),
    (lambda e: e.update(bbox=[1, 2, 3]), "[3].bbox"),
    (lambda e: e.update(bbox=[1, 2, -3, 4]), "[3].bbox"),
    (lambda e: e.update(segmentation=[[1, 2, 3, 4, 5, 6]]), "[3].segmentation"),
    (lambda e: e.update(segmentation={"counts": [5, 3], "size": [480, 640]}), "[3].segmentation"),
    (lambda e: e.update(segmentation={"counts": [480 * 64], "size": [64, 480]}), "[3].segmentation"),
    (lambda e: e.update(time=e["time"] + 1.0), "[3].time"),
])
def test_bad_entry_exits_2_naming_it(cds, results, tmp_path, capsys, mutate, field):
    from nerfpose.app.cli import main

    ents = [dict(e) for e in results["gt"]]
    mutate(ents[3])
    f = _write(tmp_path / "m_synthcoco-test.json", ents)
    out = tmp_path / "out"
    rc = main(["eval", "--task", "bop22", str(f), "--datasets-root", str(cds[0]), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and field in err and str(f) in err
    assert not out.exists()
    rc = main(["check-results", str(f), "--datasets-root", str(cds[0])])
    assert rc == 2 and field in capsys.readouterr().err


def test_not_json_exits_2(cds, tmp_path, capsys):
    from nerfpose.app.cli import main

    f = tmp_path / "m_synthcoco-test.json"
    f.write_text('[{"scene_id": 1,\n "image_id": }]')
    assert main(["eval", "--task", "bop22", str(f), "--datasets-root", str(cds[0])]) == 2
    assert ":2:" in capsys.readouterr().err


def test_cli_writes_the_toolkit_files(cds, results, tmp_path, capsys):
    pytest.importorskip("pycocotools")
    from nerfpose.app.cli import main

    f = _write(tmp_path / "mfp_synthcoco-test.json", results["fp"])
    out = tmp_path / "out"
    (out / "mfp_synthcoco-test").mkdir(parents=True)
    (out / "mfp_synthcoco-test" / "scores_bop19.json").write_text("{}")
    assert main(["eval", "--task", "bop22", str(f), "--datasets-root", str(cds[0]), "--out", str(out)]) == 0
    d = out / "mfp_synthcoco-test"
    assert (d / "scores_bop19.json").is_file()  # the BOP19 scores of a CSV of the same name are kept
    for _, _, fname in TRACKS[:2]:
        s = json.loads((d / fname).read_text())
        assert list(s) == KEYS
        _close(s, TOOLKIT_SCORES[("fp", fname)])
    meta = json.loads((d / "bop22_meta.json").read_text())
    assert meta["counts"]["gt_ignored"] > 0 and meta["dataset"] == "synthcoco"
    assert "AP50" in capsys.readouterr().out
    assert main(["check-results", str(f), "--datasets-root", str(cds[0])]) == 0


def test_empty_segmentation_in_a_mask_file_and_json_to_bop19(cds, results, tmp_path, capsys):
    from nerfpose.app.cli import main

    ents = [dict(e) for e in results["gt"]]
    ents[5]["segmentation"] = {}
    f = _write(tmp_path / "m_synthcoco-test.json", ents)
    assert main(["eval", "--task", "bop22", str(f), "--datasets-root", str(cds[0])]) == 2
    assert "[5].segmentation" in capsys.readouterr().err
    assert main(["eval", str(f), "--datasets-root", str(cds[0])]) == 2
    assert "--task bop22" in capsys.readouterr().err


def test_gzipped_file(cds, results, tmp_path):
    """``.json.gz`` (the toolkit reads it too): the same scores; NAME is the file name up to its first dot."""
    pytest.importorskip("pycocotools")
    import gzip

    from nerfpose.app.cli import main

    f = tmp_path / "mmissing_synthcoco-test.json.gz"
    f.write_bytes(gzip.compress(json.dumps(results["missing"]).encode()))
    out = tmp_path / "out"
    assert main(["eval", "--task", "bop22", str(f), "--datasets-root", str(cds[0]), "--out", str(out)]) == 0
    s = json.loads((out / "mmissing_synthcoco-test" / "scores_bop22_coco_bbox.json").read_text())
    _close(s, TOOLKIT_SCORES[("missing", "scores_bop22_coco_bbox.json")])
    assert main(["check-results", str(f), "--datasets-root", str(cds[0])]) == 0


def test_dataset_without_coco_gt_or_masks(synth, tmp_path, capsys):
    """The pose-only synthetic dataset has neither scene_gt_coco.json nor mask_visib/: exit 2 saying so."""
    from nerfpose.app.cli import main

    f = _write(tmp_path / "m_synthbop-test.json", [{"scene_id": 1, "image_id": 0, "category_id": 1, "score": 0.5,
                                                    "bbox": [1, 2, 3, 4], "time": 0.1}])
    assert main(["eval", "--task", "bop22", str(f), "--datasets-root", str(synth[0])]) == 2
    err = capsys.readouterr().err
    assert "scene_gt_coco.json" in err and "mask_visib/" in err


def test_segm_mixed_boxes_refused(cds, results):
    """segm: a later result without a box when the first has one is refused (the toolkit crashes or
    reports -1 everywhere there)."""
    pytest.importorskip("pycocotools")
    gt = coco.load_coco_gt(cds[0], "synthcoco")
    for bad in ([], None):
        ents = [dict(e) for e in results["gt"]]
        if bad is None:
            ents[4].pop("bbox")
        else:
            ents[4]["bbox"] = bad
        with pytest.raises(InputError, match="no box while the first has one"):
            coco.evaluate_bop22(ents, gt, ("segm",))
