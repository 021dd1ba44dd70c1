"""The short-run path of ``nerfpose eval``: what it must not pay for, and the helpers that avoid it."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from nerfpose.bop_eval.matching import unique_ints
from nerfpose.datasets.bop_io import load_scene_gt_info, save_results_csv
from nerfpose.errors import InputError


@pytest.mark.parametrize("n", [0, 1, 2, 7, 200])
def test_unique_ints_equals_np_unique(n):
    rng = np.random.default_rng(n)
    a = rng.integers(-5, 9, size=(n,))
    assert np.array_equal(unique_ints(a), np.unique(a))
    assert unique_ints(a).dtype == a.dtype
    b = rng.integers(0, 4, size=(n, 3))
    assert np.array_equal(unique_ints(b), np.unique(b))


def test_eval_imports_no_masked_arrays_nor_the_process_pool(synth, synth_results, tmp_path):
    """numpy.ma (np.unique's plain form) and multiprocessing cost start-up time a small run does not need."""
    root, _ = synth
    csv = tmp_path / "mine_synthbop-test.csv"
    save_results_csv(csv, synth_results)
    code = ("import sys; from nerfpose.app.cli import main; "
            f"rc = main(['eval', {str(csv)!r}, '--datasets-root', {str(root)!r}, '--errors', 'mssd,mspd', "
            f"'--workers', '1', '--out', {str(tmp_path / 'out')!r}]); "
            "print('MODS', sorted(m for m in sys.modules if m in ('numpy.ma', 'multiprocessing', 'yaml'))); "
            "sys.exit(rc)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-2000:]
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("MODS")][-1]
    assert line == "MODS []", line  # synthbop is no registry dataset: no YAML either


def test_scene_gt_info_boxes(tmp_path):
    f = tmp_path / "scene_gt_info.json"
    base = {"px_count_all": 10, "px_count_valid": 9, "px_count_visib": 8, "visib_fract": 0.8}
    f.write_text(json.dumps({"3": [dict(base, bbox_obj=[1, 2, 3, 4], bbox_visib=[1.0, 2.9, 3.0, 4.0])]}))
    g = load_scene_gt_info(f)[3][0]
    assert g.bbox_obj == (1, 2, 3, 4) and all(type(v) is int for v in g.bbox_obj)
    assert g.bbox_visib == (1, 2, 3, 4)  # floats truncated, as int() does
    f.write_text(json.dumps({"3": [dict(base, bbox_obj=[1, 2, 3], bbox_visib=[1, 2, 3, 4])]}))
    with pytest.raises(InputError, match="3/0/bbox_obj"):
        load_scene_gt_info(f)
    f.write_text(json.dumps({"3": [dict(base, bbox_obj=[1, 2, "x", 4], bbox_visib=[1, 2, 3, 4])]}))
    with pytest.raises(InputError, match="element 2"):
        load_scene_gt_info(f)
