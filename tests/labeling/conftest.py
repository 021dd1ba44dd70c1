"""Fixtures of the labeling tests: a tiny synthetic board capture, made once per session."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tiny_capture(tmp_path_factory) -> Path:
    """OUT of ``make_capture`` (blob on the default board, 12 frames at 160x120, seed 0)."""
    synth = pytest.importorskip("nerfpose.synth.generate")
    out = tmp_path_factory.mktemp("synth") / "cap"
    synth.make_capture(out, synth.SynthConfig(object="blob", frames=12, test_frames=0, seed=0, width=160,
                                              height=120))
    return out


@pytest.fixture()
def tiny_scene(tiny_capture, tmp_path) -> Path:
    """A weak-label scene copied from the capture's GT train scene: rgb/, scene_camera.json, board.yaml
    (and the GT masks moved to gt_mask/ for grading)."""
    src = tiny_capture / "gt" / "train" / "000001"
    dst = tmp_path / "scene"
    dst.mkdir()
    shutil.copytree(src / "rgb", dst / "rgb")
    shutil.copytree(src / "mask_visib", dst / "gt_mask")
    shutil.copytree(src / "depth", dst / "depth")
    shutil.copy(src / "scene_camera.json", dst / "scene_camera.json")
    shutil.copy(tiny_capture / "capture" / "board.yaml", dst / "board.yaml")
    return dst
