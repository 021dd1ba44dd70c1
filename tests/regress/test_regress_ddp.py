"""`nerfpose train` under torchrun: 2 CPU processes (gloo), one checkpoint in the one-process format."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from nerfpose.app.cli import main
from nerfpose.datasets import bop_io
from nerfpose.regress.distributed import Dist, from_env

TRAIN = ["--crop-size", "32", "--threads", "1", "--amp", "off", "--no-novel-views"]


def test_batch_split_and_seeds_per_rank(monkeypatch):
    assert [Dist(rank=r, world=2).shard(5) for r in range(2)] == [3, 2]
    assert sum(Dist(rank=r, world=3).shard(16) for r in range(3)) == 16
    assert Dist().shard(16) == 16 and Dist().seed(7) == 7 and Dist(rank=1, world=2).seed(7) != 7
    with pytest.raises(ValueError, match="batch size 1"):
        Dist(rank=0, world=2).shard(1)
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("LOCAL_RANK", "1")
    assert from_env() == Dist(rank=1, world=2, local_rank=1)
    monkeypatch.setenv("RANK", "2")
    with pytest.raises(ValueError, match="RANK=2"):
        from_env()


@pytest.mark.slow
def test_torchrun_two_cpu_processes_train_a_checkpoint_that_predicts(tiny_dataset, tmp_path):
    import torch

    from nerfpose.regress.train import CKPT_FORMAT, load_checkpoint, model_from_checkpoint

    root, ck = tiny_dataset["root"], tmp_path / "ck"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
                           "-m", "nerfpose.app.cli", "train", str(root), "--steps", "3", "--batch-size", "4",
                           "--out", str(ck), *TRAIN], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # rank 0 alone wrote the files: one report (printed once), the usual set, nothing else
    assert sorted(p.name for p in ck.iterdir()) == ["regressor_obj_000001.csv", "regressor_obj_000001.pt",
                                                     "regressor_obj_000001_loss.png",
                                                     "regressor_obj_000001_report.json", "resume_obj_000001.pt"]
    rep = json.loads((ck / "regressor_obj_000001_report.json").read_text())
    assert rep["world_size"] == 2 and rep["rank"] == 0 and rep["steps"] == 3
    assert proc.stdout.count('"world_size": 2') == 1
    c = load_checkpoint(ck / "regressor_obj_000001.pt", obj_id=1, crop_size=32)
    assert c["format"] == CKPT_FORMAT and c["step"] == 3 and c["config"]["batch_size"] == 4
    assert not any(k.startswith("module.") for k in c["model"])  # the plain module's state, not DDP's
    rs = torch.load(ck / "resume_obj_000001.pt", weights_only=True)
    assert "optimizer" in rs and rs["step"] == 3
    net = model_from_checkpoint(c)
    assert set(net.state_dict()) == set(c["model"])
    # the checkpoint predicts (mask threshold 0: every pixel is foreground, so 3 steps give poses)
    out = tmp_path / "pred"
    assert main(["predict", str(root), "--checkpoint", str(ck / "regressor_obj_000001.pt"), "--out", str(out),
                 "--method", "ddp", "--mask-threshold", "0", "--threads", "1"]) == 0
    res = bop_io.load_results_csv(out / f"ddp_{root.name}-test.csv")
    assert len(res) == 4 and np.all(np.isfinite(res.R)) and np.all(np.isfinite(res.t))
