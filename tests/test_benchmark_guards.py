"""The accuracy benchmarks' regression guards (benchmarks/guard.py, baselines in benchmarks/baselines/).

The comparison itself is tested on made-up figures; the ``slow`` tests run each guarded benchmark with
the command its baseline records (small settings) and ``--guard``: a change that worsens a figure
beyond the baseline's tolerance fails them.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))
import guard  # noqa: E402


def test_compare_flags_only_regressions_beyond_the_tolerance():
    base = {"figures": {"iou": {"value": 0.90, "tolerance": 0.01, "better": "higher"},
                        "err": {"value": 1.0, "tolerance": 0.1, "better": "lower"}}}
    assert guard.compare({"iou": 0.895, "err": 1.05}, base) == ([], [])
    bad, notes = guard.compare({"iou": 0.88, "err": 0.5}, base)
    assert len(bad) == 1 and bad[0].startswith("iou: 0.88") and len(notes) == 1 and notes[0].startswith("err")
    bad, _ = guard.compare({"iou": float("nan")}, base)
    assert [b.split(":")[0] for b in bad] == ["iou", "err"]  # a missing or NaN figure is a regression


def test_finish_writes_a_baseline_that_the_same_figures_pass(tmp_path, capsys):
    args = argparse.Namespace(write_baseline="x", guard=None)
    lim = {"a": guard.Limit(0.1, "higher")}
    assert guard.finish(args, "bench", {"a": 1.0, "b": 2.0}, lim, path=tmp_path) == 0
    data = json.loads((tmp_path / "x.json").read_text())
    assert data["benchmark"] == "bench" and list(data["figures"]) == ["a"]  # only the guarded figures
    args = argparse.Namespace(write_baseline=None, guard="x")
    assert guard.finish(args, "bench", {"a": 0.95}, lim, path=tmp_path) == 0
    assert guard.finish(args, "bench", {"a": 0.85}, lim, path=tmp_path) == 1
    assert "REGRESSION a: 0.85" in capsys.readouterr().out


def test_record_figures_writes_a_results_section(tmp_path):
    (tmp_path / "x.json").write_text(json.dumps({"figures": {"a": {"value": 1.0, "tolerance": 0.1, "better": "higher"}}}))
    args = argparse.Namespace(write_baseline=None, guard="x", record_figures="guard: x")
    res = tmp_path / "RESULTS.md"
    assert guard.finish(args, "bench", {"a": 0.97}, {"a": guard.Limit(0.1, "higher")}, path=tmp_path,
                        results_path=res) == 0
    text = res.read_text()
    assert "## guard: x" in text and "| a | 0.97 | 1.0 | 0.1 | higher |" in text and "- commit: " in text


def _run_baseline_command(name: str, tmp_path: Path, extra: list[str] = ()) -> subprocess.CompletedProcess:
    cmd = shlex.split(json.loads((BENCH / "baselines" / f"{name}.json").read_text())["command"])
    assert cmd[0] == "python" and cmd[1] == f"benchmarks/{name}.py"
    work = ["--data", str(tmp_path / "data")] if name == "pose_ablation" else ["--work", str(tmp_path / "work")]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}
    return subprocess.run([sys.executable, str(BENCH / f"{name}.py"), *_drop(cmd[2:], ("--work", "--data")),
                           *work, *extra, "--guard", name], cwd=BENCH, env=env, capture_output=True, text=True,
                          timeout=1200)


def _drop(argv: list[str], opts: tuple[str, ...]) -> list[str]:
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a in opts:
            skip = True
        else:
            out.append(a)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", ["capture_accuracy", "label_quality", "reconstruct_quality", "pose_ablation"])
def test_benchmark_within_its_baseline(name, tmp_path):
    if name in ("reconstruct_quality", "pose_ablation"):
        pytest.importorskip("torch")
    r = _run_baseline_command(name, tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "figures within tolerance" in r.stdout
