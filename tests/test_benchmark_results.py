"""benchmarks/results.py: each benchmark's section of RESULTS.md is replaced in place, others kept; a
design document's generated blocks are rewritten and its prose kept."""

import importlib.util
import re
from pathlib import Path

import pytest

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


def test_report_prints_and_records_only_with_a_section_name(tmp_path, monkeypatch, capsys):
    p = tmp_path / "RESULTS.md"
    monkeypatch.setattr(results, "RESULTS", p)
    results.report("| a |\n|---|\n| 1 |", None)
    assert "| 1 |" in capsys.readouterr().out and not p.exists()
    results.report("| a |\n|---|\n| 2 |", "gamma", command="python g.py")
    assert "| 2 |" in capsys.readouterr().out
    assert "<!-- section: gamma -->" in p.read_text() and "| 2 |" in p.read_text()


def _load(name: str):
    spec = importlib.util.spec_from_file_location(
        f"bench_{name}", Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_generated_block_replaced_and_the_prose_kept(tmp_path):
    """record_block rewrites only the text between a block's markers (both kept, the note after the
    name too), again on a second run; a document without the block is refused, unchanged."""
    doc = tmp_path / "design.md"
    prose_a, prose_b = "# Design\nThe contract and why.\n", "\nMore reasoning, no figures.\n"
    doc.write_text(prose_a + "<!-- generated: speed (benchmarks/x.py --design) -->\nold | table\n"
                   "<!-- end generated: speed -->\n" + prose_b)
    results.record_block(doc, "speed", "| a |\n|---|\n| 1 |", command="python x.py --design")
    results.record_block(doc, "speed", "| a |\n|---|\n| 2 |", command="python x.py --design")
    text = doc.read_text()
    assert text.startswith(prose_a + "<!-- generated: speed (benchmarks/x.py --design) -->\n| a |")
    assert text.endswith("<!-- end generated: speed -->\n" + prose_b)
    assert "| 2 |" in text and "| 1 |" not in text and "old | table" not in text
    assert "`python x.py --design`" in text and "commit " in text
    before = doc.read_text()
    with pytest.raises(ValueError, match="no generated block 'other'"):
        results.record_block(doc, "other", "| b |")
    assert doc.read_text() == before and not list(tmp_path.glob("*.tmp"))


def _row(variant, steps, solver, add, ar, cpu=0.25):
    return {"variant": variant, "steps": steps, "solver": solver, "s_per_step": 1.0, "cpu_s_per_step": cpu,
            "speed": 0.44 / cpu, "ADD-0.1d": add, "BOP_AR": ar}


def test_design_tables_of_regress_from_the_rows_into_its_blocks(tmp_path):
    """train_throughput.design_tables: one row per checkpoint (variant, steps, run), NeRF-PnP without /
    with the refiner, every solver in the ablation, '-' where one was not graded; both land in a copy
    of regress/design.md's generated blocks, and the rest of the document is unchanged."""
    tt = _load("train_throughput")
    rows = [_row("r34", 200, "pnp", 0.5, 0.6, 0.44), _row("r34", 200, "nerf-pnp", 0.55, 0.665, 0.44),
            _row("r34", 200, "nerf-pnp+refine", 0.571, 0.731, 0.44),
            _row("r34", 200, "nerf-pnp+refine-contour", 0.184, 0.537, 0.44),
            _row("r18", 260, "nerf-pnp", 0.653, 0.716, 0.436)]
    t = tt.design_tables(rows)
    tp, ab = t["regress throughput"].splitlines(), t["regress refiner ablation"].splitlines()
    assert len(tp) == len(ab) == 4  # header, rule, two checkpoints
    assert tp[2] == "| r34 | `defaults` | 200 | 0.440 | 1.00x | 0.550 / 0.665 | 0.571 / 0.731 |"
    assert tp[3] == "| r18 | `--backbone resnet18` | 260 | 0.436 | 1.01x | 0.653 / 0.716 | - |"
    assert ab[2] == "| r34 | 200 | 0.500 / 0.600 | 0.550 / 0.665 | 0.571 / 0.731 | - | 0.184 / 0.537 |"
    src = Path(__file__).resolve().parents[1] / "regress" / "design.md"
    doc = tmp_path / "design.md"
    doc.write_text(src.read_text())
    for name, body in t.items():
        results.record_block(doc, name, body, command="python benchmarks/train_throughput.py --record --design")
    new = doc.read_text()
    assert t["regress throughput"] in new and t["regress refiner ablation"] in new

    def outside(text):  # the document less its generated blocks' contents
        return re.sub(r"(<!-- generated: [^\n]*-->\n).*?(<!-- end generated)", r"\1\2", text, flags=re.S)

    assert outside(new) == outside(src.read_text())
