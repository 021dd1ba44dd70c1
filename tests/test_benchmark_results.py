"""benchmarks/results.py: each benchmark's section of RESULTS.md is replaced in place, others kept."""

import importlib.util
from pathlib import Path

_SPEC = importlib.util.spec_from_file_location(
    "bench_results", Path(__file__).resolve().parents[1] / "benchmarks" / "results.py")
results = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(results)


def test_sections_replaced_in_place_and_others_kept(tmp_path):
    p = tmp_path / "RESULTS.md"
    results.record("alpha", "| x |\n|---|\n| 1 |", command="python a.py", path=p)
    results.record("beta", "| y |\n|---|\n| 2 |", command="python b.py", path=p)
    results.record("alpha", "| x |\n|---|\n| 3 |", command="python a.py --n 3", path=p)
    text = p.read_text()
    assert text.count("<!-- section: alpha -->") == 1 and text.count("<!-- section: beta -->") == 1
    assert "| 3 |" in text and "| 1 |" not in text and "| 2 |" in text
    assert text.index("section: alpha") < text.index("section: beta")  # alpha stays first
    assert "`python a.py --n 3`" in text and "- commit: " in text and "- machine: " in text
    assert not list(tmp_path.glob("*.tmp"))
