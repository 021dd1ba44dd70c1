"""``nerfpose eval`` and ``nerfpose check-results``: outputs, and bad input (exit 2, nothing written)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from nerfpose.app.cli import main
from nerfpose.datasets.bop_io import format_results_csv

NAME = "mymethod_synthbop-test.csv"


@pytest.fixture()
def csv_text(synth_results):
    return format_results_csv(synth_results)


def _lines(text):
    return text.split("\n")


def _write(tmp_path, text, name=NAME):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_eval_writes_scores_and_table(synth, csv_text, tmp_path, capsys):
    root, _ = synth
    p = _write(tmp_path, csv_text)
    out = tmp_path / "out"
    rc = main(["eval", str(p), "--datasets-root", str(root), "--task", "all", "--out", str(out)])
    assert rc == 0
    d = out / p.stem
    s19 = json.loads((d / "scores_bop19.json").read_text())
    for k in ("bop19_average_recall", "bop19_average_recall_vsd", "bop19_average_recall_mssd",
              "bop19_average_recall_mspd", "bop19_average_time_per_image"):
        assert k in s19
    assert s19["bop19_average_recall"] == pytest.approx(np.mean([s19[f"bop19_average_recall_{n}"]
                                                                 for n in ("vsd", "mssd", "mspd")]))
    assert len(s19["errors"]["vsd"]["recalls"]) == 100 and len(s19["errors"]["mssd"]["recalls"]) == 10
    assert set(s19["errors"]["mssd"]["obj_recalls"]["th=0.05"]) == {"1", "2", "3"}
    s24 = json.loads((d / "scores_bop24.json").read_text())
    assert {"bop24_mAP", "bop24_mAP_mssd", "bop24_mAP_mspd"} <= set(s24)
    assert (d / "per_object.csv").read_text().splitlines()[0].startswith("obj_id,targets")
    assert "AR_VSD" in capsys.readouterr().out


def test_extra_errors_and_workers_agree(synth, csv_text, tmp_path):
    root, _ = synth
    p = _write(tmp_path, csv_text)
    outs = []
    for w in ("1", "2"):
        out = tmp_path / f"out{w}"
        assert main(["eval", str(p), "--datasets-root", str(root), "--errors", "vsd,add,adi,rete",
                     "--workers", w, "--out", str(out)]) == 0
        outs.append(json.loads((out / p.stem / "scores_bop19.json").read_text()))
    for n in ("vsd", "add", "adi", "rete"):
        assert outs[0]["errors"][n]["recalls"] == outs[1]["errors"][n]["recalls"]
    # ADD-S is never above ADD (nearest neighbour distances); on this data both are in (0, 1).
    assert outs[0]["errors"]["adi"]["recalls"][0] >= outs[0]["errors"]["add"]["recalls"][0]


def _bad(tmp_path, synth, text, capsys, *extra):
    root, _ = synth
    p = _write(tmp_path, text)
    out = tmp_path / "out"
    rc = main(["eval", str(p), "--datasets-root", str(root), "--errors", "mssd,mspd", "--out", str(out), *extra])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert not out.exists() or not any(out.iterdir())
    assert NAME in err
    return err


def test_wrong_column_count(synth, csv_text, tmp_path, capsys):
    ls = _lines(csv_text)
    ls[3] = ls[3] + ",7"
    err = _bad(tmp_path, synth, "\n".join(ls), capsys)
    assert f"{NAME}:4:" in err and "7 comma-separated fields" in err


def test_not_a_number(synth, csv_text, tmp_path, capsys):
    ls = _lines(csv_text)
    f = ls[2].split(",")
    f[3] = "abc"
    ls[2] = ",".join(f)
    err = _bad(tmp_path, synth, "\n".join(ls), capsys)
    assert f"{NAME}:3:" in err and "'score'" in err


def test_not_a_rotation(synth, csv_text, tmp_path, capsys):
    ls = _lines(csv_text)
    f = ls[5].split(",")
    f[4] = " ".join(["1", "0", "0", "0", "1", "0", "0", "0", "-1"])  # det = -1
    ls[5] = ",".join(f)
    f = ls[7].split(",")
    f[4] = " ".join(["1.1", "0", "0", "0", "1", "0", "0", "0", "1"])  # |R^T R - I| = 0.21
    ls[7] = ",".join(f)
    err = _bad(tmp_path, synth, "\n".join(ls), capsys)
    assert f"{NAME}:6:" in err and "'R'" in err and "1 more problem" in err


def test_tolerates_slightly_non_orthonormal_R(synth, csv_text, tmp_path):
    root, _ = synth
    ls = _lines(csv_text)
    f = ls[5].split(",")
    R = np.array([float(x) for x in f[4].split()]).reshape(3, 3) * (1 + 4e-3)  # like the LM-O GT (9.4e-3)
    f[4] = " ".join(repr(float(x)) for x in R.ravel())
    ls[5] = ",".join(f)
    p = _write(tmp_path, "\n".join(ls))
    assert main(["eval", str(p), "--datasets-root", str(root), "--errors", "mssd"]) == 0


def test_inconsistent_times(synth, csv_text, tmp_path, capsys):
    ls = _lines(csv_text)
    f = ls[2].split(",")
    f[6] = repr(float(f[6]) + 0.01)
    ls[2] = ",".join(f)
    err = _bad(tmp_path, synth, "\n".join(ls), capsys)
    assert f"{NAME}:3:" in err and "'time'" in err


def test_nan_score_rejected(synth, csv_text, tmp_path, capsys):
    ls = _lines(csv_text)
    f = ls[4].split(",")
    f[3] = "nan"
    ls[4] = ",".join(f)
    err = _bad(tmp_path, synth, "\n".join(ls), capsys)
    assert f"{NAME}:5:" in err and "'score'" in err and "NaN" in err


def test_missing_dataset_file(synth, csv_text, tmp_path, capsys):
    root, d = synth
    broken = tmp_path / "root"
    shutil.copytree(d, broken / "synthbop")
    (broken / "synthbop" / "test" / "000001" / "scene_gt_info.json").unlink()
    p = _write(tmp_path, csv_text)
    out = tmp_path / "out"
    rc = main(["eval", str(p), "--datasets-root", str(broken), "--errors", "mssd", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "scene_gt_info.json" in err and not out.exists()


def test_vsd_without_depth(synth, csv_text, tmp_path, capsys):
    root, d = synth
    broken = tmp_path / "root"
    shutil.copytree(d, broken / "synthbop")
    shutil.rmtree(broken / "synthbop" / "test" / "000002" / "depth")
    p = _write(tmp_path, csv_text)
    out = tmp_path / "out"
    rc = main(["eval", str(p), "--datasets-root", str(broken), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "depth" in err and "--errors mssd,mspd" in err and not out.exists()
    assert main(["eval", str(p), "--datasets-root", str(broken), "--errors", "mssd,mspd", "--out", str(out)]) == 0


def test_one_bad_file_writes_nothing_for_any(synth, csv_text, tmp_path, capsys):
    root, _ = synth
    good = _write(tmp_path, csv_text, "good_synthbop-test.csv")
    bad = _write(tmp_path, csv_text + "\n\n", NAME)
    out = tmp_path / "out"
    rc = main(["eval", str(good), str(bad), "--datasets-root", str(root), "--errors", "mssd", "--out", str(out)])
    assert rc == 2 and not out.exists()
    assert NAME in capsys.readouterr().err


def test_nan_pose_warns_and_counts_wrong(synth, csv_text, tmp_path, caplog):
    root, _ = synth
    p = _write(tmp_path, csv_text)
    out0 = tmp_path / "o0"
    assert main(["eval", str(p), "--datasets-root", str(root), "--out", str(out0)]) == 0
    ls = _lines(csv_text)
    # Make every estimate NaN: every error must count it wrong.
    for i in range(1, len(ls)):
        if ls[i]:
            f = ls[i].split(",")
            f[5] = "nan nan nan"
            ls[i] = ",".join(f)
    p2 = _write(tmp_path, "\n".join(ls), "nanpose_synthbop-test.csv")
    out = tmp_path / "o1"
    assert main(["eval", str(p2), "--datasets-root", str(root), "--out", str(out)]) == 0
    s = json.loads((out / p2.stem / "scores_bop19.json").read_text())
    assert s["bop19_average_recall"] == 0.0
    assert "nanpose_synthbop-test.csv:2" in caplog.text and "non-finite" in caplog.text


def test_name_parsing_and_override(synth, csv_text, tmp_path, capsys):
    root, _ = synth
    p = _write(tmp_path, csv_text, "noname.csv")
    assert main(["eval", str(p), "--datasets-root", str(root), "--errors", "mssd"]) == 2
    assert "noname" in capsys.readouterr().err
    assert main(["eval", str(p), "--datasets-root", str(root), "--errors", "mssd", "--dataset", "synthbop",
                 "--split", "test"]) == 0


def test_check_results_lists_every_problem(synth, csv_text, tmp_path, capsys):
    root, _ = synth
    p = _write(tmp_path, csv_text)
    assert main(["check-results", str(p), "--datasets-root", str(root)]) == 0
    ls = _lines(csv_text)
    ls[2] = ls[2] + ",x"                            # line 3: column count
    f = ls[4].split(",")
    f[0] = "1.5"                                    # line 5: scene_id not an integer
    ls[4] = ",".join(f)
    f = ls[6].split(",")
    f[4] = "2 0 0 0 1 0 0 0 1"                      # line 7: not a rotation
    ls[6] = ",".join(f)
    f = ls[8].split(",")
    f[5] = "1 2"                                    # line 9: t with 2 numbers
    ls[8] = ",".join(f)
    f = ls[10].split(",")
    f[3] = "nan"                                    # line 11: NaN score
    ls[10] = ",".join(f)
    p = _write(tmp_path, "\n".join(ls))
    assert main(["check-results", str(p), "--datasets-root", str(root)]) == 2
    err = capsys.readouterr().err
    for ln in (3, 5, 7, 9, 11):
        assert f"{NAME}:{ln}:" in err, (ln, err)
    assert "5 problems found" in err


def test_time_mismatch_message_shows_plain_numbers(tmp_path):
    """A check message reads 'time 1.01 differs from 1.5', not numpy's reprs of them."""
    from nerfpose.bop_eval.results_check import check_results
    from nerfpose.datasets.bop_io import load_results_csv

    p = tmp_path / "m_lmo-test.csv"
    rot = "1 0 0 0 1 0 0 0 1"
    p.write_text("scene_id,im_id,obj_id,score,R,t,time\n"
                 f"1,0,1,1.0,{rot},0 0 100,1.5\n1,0,2,1.0,{rot},0 0 100,1.01\n")
    msgs = [str(e) for e in check_results(load_results_csv(p), str(p)).problems]
    assert any("time 1.01 differs from 1.5 on line 2" in m for m in msgs), msgs
    assert not any("np." in m for m in msgs), msgs
