"""kill -9 during reconstruct, then the same `nerfpose pipeline` command: it resumes from the
checkpoint, re-runs nothing that was done, and the final scores equal an uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.slow


def _write_config(path: Path, synth: Path, out: Path) -> None:
    cap = synth / "capture"
    cfg = {
        "out": str(out),
        "objects": [{"name": "obj", "obj_id": 1, "frames": str(cap / "frames"), "board": str(cap / "board.yaml"),
                     "camera": str(cap / "camera.json"), "test_root": str(synth / "gt")}],
        "label": {"voxels": 200000},
        "reconstruct": {"iters": 160, "max_size": 120, "ckpt_every": 20, "threads": 1},
        "train": {"steps": 3, "batch_size": 4, "threads": 1},
        "predict": {"detections": "gt", "threads": 1},
        "eval": {"errors": ["mssd", "mspd"]},
    }
    path.write_text(yaml.safe_dump(cfg))


def _pipeline(cfg: Path, env: dict) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "nerfpose.app.cli", "pipeline", str(cfg)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def test_kill_during_reconstruct_then_resume(tmp_path):
    from nerfpose.synth.generate import SynthConfig, make_capture

    synth = tmp_path / "synth"
    make_capture(synth, SynthConfig(object="blob", frames=14, test_frames=3, occluders=0, seed=5))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OMP_WAIT_POLICY": "PASSIVE"}

    # uninterrupted reference run
    ref_cfg = tmp_path / "ref.yaml"
    _write_config(ref_cfg, synth, tmp_path / "ref")
    assert _pipeline(ref_cfg, env).wait(timeout=900) == 0

    # the run that is killed once the reconstruction has written a checkpoint
    cfg = tmp_path / "run.yaml"
    _write_config(cfg, synth, tmp_path / "run")
    ckpt = tmp_path / "run" / "obj" / "dataset" / "nerf" / "obj_000001_ckpt.pt"
    proc = _pipeline(cfg, env)
    t0 = time.time()
    while not ckpt.exists():
        assert proc.poll() is None, "pipeline ended before the reconstruction wrote a checkpoint"
        assert time.time() - t0 < 600
        time.sleep(0.2)
    time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    rec = tmp_path / "run" / "obj" / ".pipeline"
    assert (rec / "capture.json").exists() and (rec / "label.json").exists()
    assert not (rec / "reconstruct.json").exists()

    assert _pipeline(cfg, env).wait(timeout=900) == 0
    report = json.loads((tmp_path / "run" / "pipeline_report.json").read_text())["objects"]["obj"]
    assert report["capture"]["skipped"] and report["label"]["skipped"]
    assert not report["reconstruct"]["skipped"] and report["reconstruct"]["argv"][-1] == "--resume"

    def scores(root: Path) -> dict:
        p = root / "obj" / "eval" / "nerfpose_gt-test" / "scores_bop19.json"
        d = json.loads(p.read_text())
        return {k: v for k, v in d.items() if k.startswith("bop19_average_recall")}

    assert scores(tmp_path / "run") == scores(tmp_path / "ref")
    # the model itself is the same, byte for byte
    ply = Path("obj") / "dataset" / "models" / "obj_000001.ply"
    assert (tmp_path / "run" / ply).read_bytes() == (tmp_path / "ref" / ply).read_bytes()
