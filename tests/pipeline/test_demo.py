"""`nerfpose demo --fast` end to end on a clean install: every stage runs for real, only smaller."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow


def test_demo_fast(tmp_path):
    out = tmp_path / "demo"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}
    r = subprocess.run([sys.executable, "-m", "nerfpose.cli", "demo", "--fast", "--out", str(out)], env=env,
                       capture_output=True, text=True, timeout=1500)
    assert r.returncode == 0, r.stderr[-3000:]
    d = json.loads((out / "demo_report.json").read_text())
    for key in ("bop19_average_recall", "add_0.1d", "nerf_mask_iou", "solver_ms_median", "wall_s"):
        assert key in d and d[key] is not None, key
    st = d["stages"]
    assert st["capture"]["rot_err_deg_median"] < 0.1 and st["capture"]["centre_err_mm_median"] < 1.0
    assert st["label"]["mask_iou_median"] > 0.85
    assert d["nerf_mask_iou"] > 0.85
    # a fixed number of training steps (not minutes): the same figure on a loaded machine as on an idle
    # one (0.0875 on the CPU here; 2 minutes of training under load once gave 0.0)
    assert d["bop19_average_recall"] > 0.02
    assert st["train"]["steps"] == 60
    assert "BOP19 AR" in r.stdout
