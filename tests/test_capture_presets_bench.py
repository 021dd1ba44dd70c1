"""benchmarks/capture_accuracy.py --presets: which captures the preset table synthesises, per renderer."""

import importlib.util
import sys
from pathlib import Path

import pytest

pytest.importorskip("nerfpose.synth.generate")
_DIR = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(_DIR))  # as `python benchmarks/capture_accuracy.py` has it: its `import guard`
_SPEC = importlib.util.spec_from_file_location("bench_capture_accuracy", _DIR / "capture_accuracy.py")
bench = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(bench)

# (object, seed) pairs used to tune capture (issue 30) or the PBR look (seeds 1-3, any object)
_TUNED = {("blob", 0), ("box", 1), ("cylinder", 5), ("dark", 6), ("thin", 7), ("fuze", 8)}


def test_basic_default_is_tuning_and_held_out_x_presets_x_sizes():
    caps = bench.preset_captures("basic", None, None)
    assert len(caps) == (len(bench.TUNING) + len(bench.HELD_OUT)) * len(bench.PRESETS) * len(bench.SIZES)
    assert {c[0] for c in caps} == {"tuning", "held-out"}
    assert {(c[3], c[5]) for c in caps} == set(bench.PRESETS)  # each preset keeps its own frame count


def test_pbr_default_is_held_out_on_both_presets_and_sizes():
    caps = bench.preset_captures("pbr", None, None)
    assert all(c[0] == "held-out" and 1 <= c[5] <= 16 for c in caps)
    assert not {(c[1], c[2]) for c in caps} & _TUNED and all(c[2] not in (1, 2, 3) for c in caps)
    assert {c[3] for c in caps} == {"handheld_far", "hemisphere"}
    assert {c[4] for c in caps} == {(640, 480), (1280, 720)}


def test_captures_argument_parsed_and_checked():
    caps = bench.preset_captures("pbr", ["box:21:handheld_far:1280x720", "dark:22:hemisphere:640x480:9"], 5)
    assert caps == [("held-out", "box", 21, "handheld_far", (1280, 720), 5),
                    ("held-out", "dark", 22, "hemisphere", (640, 480), 9)]
    with pytest.raises(SystemExit, match="object:seed:trajectory:WxH"):
        bench.preset_captures("pbr", ["box:21:1280x720"], None)
