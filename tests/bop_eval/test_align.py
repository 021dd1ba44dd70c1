"""``nerfpose align`` (canonical -> CAD offset) and ``nerfpose eval --align``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from nerfpose.app.cli import main
from nerfpose.bop_eval.align import (
    Alignment,
    align_from_poses,
    apply_alignment,
    load_alignment,
    offset_error,
    save_alignment,
    similarity,
)
from nerfpose.bop_eval.synthetic import make_estimates
from nerfpose.datasets.bop_io import GtInstance, Results, load_scene_gt, save_results_csv, save_scene_gt
from nerfpose.geometry import look_at, project_to_rotation, rotation_angle_deg, rotvec_to_R

#: The deliberately rotated canonical frame: 47 deg about a skew axis, 38 mm away.
OFFSET = similarity(rotvec_to_R(np.deg2rad(47.0) * np.array([0.48, -0.6, 0.64])), np.array([31.0, -22.0, 17.0]))


def _hemisphere_poses(rng, n):
    """(n, 4, 4) cam_from_cad of cameras on a hemisphere 400-600 mm around the object."""
    out = []
    for _ in range(n):
        az, el, r = rng.uniform(0, 2 * np.pi), rng.uniform(0.3, 1.3), rng.uniform(400, 600)
        eye = r * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        out.append(look_at(eye, rng.normal(size=3) * 10.0))
    return np.array(out)


def _pseudo_gt(rng, Tg, offset, rot_deg=0.2, t_mm=0.5, outliers=()):
    """cam_from_canon = cam_from_cad @ offset, with noise, and gross errors on the ``outliers`` frames."""
    Tc = Tg @ offset
    n = len(Tc)
    Tc[:, :3, :3] = Tc[:, :3, :3] @ rotvec_to_R(np.deg2rad(rot_deg) * rng.normal(size=(n, 3)) / np.sqrt(3))
    Tc[:, :3, 3] += rng.normal(size=(n, 3)) * t_mm / np.sqrt(3)
    for i in outliers:
        Tc[i, :3, :3] = Tc[i, :3, :3] @ rotvec_to_R(np.deg2rad(rng.uniform(15, 60)) * rng.normal(size=3))
        Tc[i, :3, 3] += rng.normal(size=3) * 60.0
    return Tc


def _save_poses(path, T, obj_id=1):
    save_scene_gt(path, {i: [GtInstance(obj_id=obj_id, R=T[i, :3, :3], t=T[i, :3, 3])] for i in range(len(T))})


def test_align_from_poses_recovers_the_offset(tmp_path, capsys):
    rng = np.random.default_rng(0)
    Tg = _hemisphere_poses(rng, 60)
    outliers = (3, 11, 20, 33, 41, 52)
    Tc = _pseudo_gt(rng, Tg, OFFSET, outliers=outliers)
    (tmp_path / "gt").mkdir()
    (tmp_path / "recon").mkdir()
    _save_poses(tmp_path / "gt" / "scene_gt.json", Tg)
    _save_poses(tmp_path / "recon" / "scene_gt.json", Tc)
    out = tmp_path / "align.json"
    # A scene_gt.json against a scene folder (both forms are accepted).
    rc = main(["align", "--pseudo-gt", str(tmp_path / "recon" / "scene_gt.json"), "--gt", str(tmp_path / "gt"),
               "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    doc = json.loads(out.read_text())
    assert doc["format"] == "nerfpose-align" and doc["units"] == "mm"
    a = load_alignment(out)[1]
    rot, trans = offset_error(a, OFFSET)
    assert rot <= 0.5 and trans <= 1.0, (rot, trans)
    assert a.scale == 1.0 and doc["objects"]["1"]["scale"] == 1.0  # metric: rigid
    res = doc["objects"]["1"]["residuals"]
    assert len(res) == 60 and doc["objects"]["1"]["inliers"] == 54
    assert {r["im_id"] for r in res if not r["inlier"]} == set(outliers)
    assert doc["objects"]["1"]["method"] == "gt-poses"
    # Without outlier rejection the chordal mean of all frames is off by more than the tolerance.
    R_naive = project_to_rotation((np.swapaxes(Tg[:, :3, :3], 1, 2) @ Tc[:, :3, :3]).sum(0))
    assert rotation_angle_deg(R_naive, OFFSET[:3, :3]) > 0.5


def test_align_similarity_scale():
    rng = np.random.default_rng(1)
    Tg = _hemisphere_poses(rng, 40)
    Tc = _pseudo_gt(rng, Tg, OFFSET, outliers=(0, 7))
    # A reconstruction in half-millimetre units: canonical coordinates and camera translations x2.
    Tc_u = Tc.copy()
    Tc_u[:, :3, 3] *= 2.0
    truth = similarity(OFFSET[:3, :3], OFFSET[:3, 3], 0.5)
    a = align_from_poses(Tc_u, Tg, scale="auto")
    assert a.scale == pytest.approx(0.5, rel=1e-3)
    rot, trans = offset_error(a, truth)
    assert rot <= 0.5 and trans <= 1.0
    # Applying it maps canonical-frame estimates (in units) to mm CAD poses.
    res = Results.from_rows([dict(scene_id=1, im_id=i, obj_id=1, score=1.0, R=Tc_u[i, :3, :3], t=Tc_u[i, :3, 3])
                             for i in range(40)])
    back, _ = apply_alignment(res, {1: a})
    good = np.setdiff1d(np.arange(40), [0, 7])
    assert np.max(rotation_angle_deg(back.R[good], Tg[good, :3, :3])) < 1.0
    assert np.median(np.linalg.norm(back.t[good] - Tg[good, :3, 3], axis=1)) < 1.5
    # --scale rigid keeps s = 1 (and is then wrong in translation, as it must be).
    assert align_from_poses(Tc_u, Tg, scale="rigid").scale == 1.0
    # A metric reconstruction stays rigid under "auto".
    assert align_from_poses(Tc, Tg, scale="auto").scale == 1.0


def test_align_by_icp(tmp_path, capsys):
    import trimesh

    from nerfpose.bop_eval.synthetic import _meshes, _write_ply

    cad = _meshes()[1]
    v, f = np.asarray(cad.vertices, float), np.asarray(cad.faces)
    canon_from_cad = np.linalg.inv(OFFSET)
    recon = trimesh.Trimesh(v @ canon_from_cad[:3, :3].T + canon_from_cad[:3, 3], f, process=False)
    recon = recon.subdivide().subdivide()  # a different tessellation, with surface noise
    rv = np.asarray(recon.vertices) + np.random.default_rng(2).normal(size=recon.vertices.shape) * 0.3
    _write_ply(tmp_path / "recon.ply", rv, np.asarray(recon.faces))
    _write_ply(tmp_path / "cad.ply", v, f)
    out = tmp_path / "align.json"
    rc = main(["align", "--mesh", str(tmp_path / "recon.ply"), "--cad", str(tmp_path / "cad.ply"), "--obj-id", "1",
               "--points", "3000", "--out", str(out)])
    assert rc == 0, capsys.readouterr().err
    a = load_alignment(out)[1]
    rot, trans = offset_error(a, OFFSET)
    assert rot <= 0.5 and trans <= 1.0, (rot, trans)
    doc = json.loads(out.read_text())["objects"]["1"]
    assert doc["method"] == "icp" and doc["scale"] == 1.0 and doc["inliers"] > 2500 and doc["fitness"] > 0.9


def _offsets():
    rng = np.random.default_rng(7)
    return {o: similarity(rotvec_to_R(rng.normal(size=3)), rng.normal(size=3) * 25.0) for o in (1, 2, 3)}


def _to_canonical(res: Results, offsets) -> Results:
    """CAD-frame estimates -> canonical-frame estimates (cam_from_canon = cam_from_cad @ cad_from_canon)."""
    R, t = res.R.copy(), res.t.copy()
    for o, T in offsets.items():
        s = res.obj_id == o
        R[s] = res.R[s] @ T[:3, :3]
        t[s] = np.einsum("nij,j->ni", res.R[s], T[:3, 3]) + res.t[s]
    return Results(res.scene_id, res.im_id, res.obj_id, res.score, R, t, res.time, res.line)


def test_apply_alignment_inverts_the_offset(synth_results):
    offsets = _offsets()
    back, warnings = apply_alignment(_to_canonical(synth_results, offsets),
                                     {o: Alignment(T) for o, T in offsets.items()})
    assert not warnings
    np.testing.assert_allclose(back.R, synth_results.R, atol=1e-12)
    np.testing.assert_allclose(back.t, synth_results.t, atol=1e-9)
    _, warnings = apply_alignment(synth_results, {1: Alignment(offsets[1])})
    assert len(warnings) == 2  # objects 2 and 3 have none


def test_eval_align_gives_the_ar_of_the_gt_frame(synth, synth_results, tmp_path, capsys):
    root, d = synth
    offsets = _offsets()
    rng = np.random.default_rng(3)
    # Pseudo-GT of the (here: test) frames in each object's canonical frame, with noise.
    for sdir in sorted((d / "test").iterdir()):
        gts = load_scene_gt(sdir / "scene_gt.json")
        pseudo = {}
        for im, insts in gts.items():
            pseudo[im] = []
            for g in insts:
                T = _pseudo_gt(rng, similarity(g.R, g.t)[None], offsets[g.obj_id], rot_deg=0.05, t_mm=0.1)[0]
                pseudo[im].append(GtInstance(obj_id=g.obj_id, R=T[:3, :3], t=T[:3, 3]))
        save_scene_gt(tmp_path / "pseudo" / "test" / sdir.name / "scene_gt.json", pseudo)
    est = tmp_path / "align.json"
    assert main(["align", "--pseudo-gt", str(tmp_path / "pseudo" / "test"), "--gt", str(d / "test"),
                 "--out", str(est)]) == 0
    for o, a in load_alignment(est).items():
        rot, trans = offset_error(a, offsets[o])
        assert rot <= 0.5 and trans <= 1.0, (o, rot, trans)
    exact = tmp_path / "exact.json"
    save_alignment(exact, {o: Alignment(T) for o, T in offsets.items()})

    est_rows = make_estimates(d, per_gt=2, seed=11, extras=False)
    save_results_csv(tmp_path / "cad" / "m_synthbop-test.csv", est_rows)
    save_results_csv(tmp_path / "canon" / "m_synthbop-test.csv", _to_canonical(est_rows, offsets))

    def ar(csv, *extra):
        out = tmp_path / f"out{len(list(tmp_path.glob('out*')))}"
        assert main(["eval", str(csv), "--datasets-root", str(root), "--out", str(out), *extra]) == 0
        s = json.loads((out / "m_synthbop-test" / "scores_bop19.json").read_text())
        return s

    ref = ar(tmp_path / "cad" / "m_synthbop-test.csv")
    ex = ar(tmp_path / "canon" / "m_synthbop-test.csv", "--align", str(exact))
    es = ar(tmp_path / "canon" / "m_synthbop-test.csv", "--align", str(est))
    raw = ar(tmp_path / "canon" / "m_synthbop-test.csv")
    assert 0.3 < ref["bop19_average_recall"] < 1.0
    for k in ("bop19_average_recall", "bop19_average_recall_vsd", "bop19_average_recall_mssd",
              "bop19_average_recall_mspd"):
        assert ex[k] == pytest.approx(ref[k], abs=1e-12), k
        assert es[k] == pytest.approx(ref[k], abs=0.01), k
    assert ex["meta"]["align_file"] == str(exact)
    assert raw["bop19_average_recall"] < ref["bop19_average_recall"] - 0.2  # the offset matters


def test_align_bad_input(tmp_path, synth, synth_results, capsys):
    root, _ = synth
    # Neither or both methods.
    assert main(["align", "--out", str(tmp_path / "a.json")]) == 2
    missing = tmp_path / "nope.json"
    assert main(["align", "--pseudo-gt", str(missing), "--gt", str(missing), "--out", str(tmp_path / "a.json")]) == 2
    assert "nope.json" in capsys.readouterr().err
    assert not (tmp_path / "a.json").exists()
    # A broken align.json for eval: exit 2 naming the file and the field, nothing written.
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "nerfpose-align", "objects": {"1": {"cad_from_canon": [[1, 0, 0], [0, 1, 0]]}}}))
    save_results_csv(tmp_path / "m_synthbop-test.csv", synth_results)
    out = tmp_path / "out"
    rc = main(["eval", str(tmp_path / "m_synthbop-test.csv"), "--datasets-root", str(root), "--errors", "mssd",
               "--align", str(bad), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "bad.json" in err and "objects.1.cad_from_canon" in err
    assert not out.exists()
    scaled = np.eye(4)
    scaled[:3, :3] *= 2.0
    bad.write_text(json.dumps({"format": "nerfpose-align", "objects": {"1": {"cad_from_canon": scaled.tolist()}}}))
    rc = main(["eval", str(tmp_path / "m_synthbop-test.csv"), "--datasets-root", str(root), "--errors", "mssd",
               "--align", str(bad), "--out", str(out)])
    assert rc == 2 and "is \"scale\" right?" in capsys.readouterr().err
