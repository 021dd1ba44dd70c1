"""The pipeline runner's bookkeeping (keys, skips, resume, reports) with a fake stage runner."""

from __future__ import annotations

from pathlib import Path

import pytest

from nerfpose.app.cli import main
from nerfpose.app.pipeline import STAGES, StageFailed, build_stages, hash_paths, load_config, run_pipeline
from nerfpose.errors import InputError


def _config(tmp_path: Path, extra: str = "") -> Path:
    (tmp_path / "frames").mkdir()
    (tmp_path / "frames" / "000000.png").write_bytes(b"frame0")
    (tmp_path / "board.yaml").write_text("type: charuco\n")
    (tmp_path / "camera.json").write_text("{}")
    cfg = tmp_path / "p.yaml"
    cfg.write_text(
        "out: runs\nobjects:\n  - name: duck\n    obj_id: 3\n    frames: frames\n    board: board.yaml\n"
        "    camera: camera.json\nreconstruct: {iters: 10}\n" + extra)
    return cfg


class FakeCli:
    """Writes each stage's declared outputs; can be told to fail once at a stage."""

    def __init__(self, cfg, fail_at: str | None = None) -> None:
        self.calls: list[list[str]] = []
        self.fail_at = fail_at
        self.stages = {s.argv[0]: s for s in build_stages(cfg, cfg.objects[0])}

    def __call__(self, argv: list[str]) -> int:
        self.calls.append(argv)
        verb = argv[0]
        if verb == self.fail_at:
            self.fail_at = None
            return 1
        for out in self.stages[verb].outputs:
            if out.suffix:
                out.parent.mkdir(parents=True, exist_ok=True)
                out.write_text(f"{verb} output")
            else:
                out.mkdir(parents=True, exist_ok=True)
        return 0


def test_runs_then_skips_then_reruns_only_what_changed(tmp_path):
    cfg = load_config(_config(tmp_path))
    fake = FakeCli(cfg)
    run_pipeline(cfg, run_cli=fake)
    assert [c[0] for c in fake.calls] == ["capture", "label", "reconstruct", "train"]
    fake.calls.clear()
    rep = run_pipeline(cfg, run_cli=fake)
    assert fake.calls == []
    assert all(r["skipped"] for r in rep["objects"]["duck"].values())
    # a changed config section re-runs that stage and everything after it
    data = (tmp_path / "p.yaml").read_text().replace("iters: 10", "iters: 20")
    (tmp_path / "p.yaml").write_text(data)
    cfg = load_config(tmp_path / "p.yaml")
    fake.calls.clear()
    run_pipeline(cfg, run_cli=fake)
    assert [c[0] for c in fake.calls] == ["reconstruct", "train"]
    assert ["--iters", "20"] == fake.calls[0][fake.calls[0].index("--iters"):][:2]
    assert (tmp_path / "runs" / "pipeline_report.html").read_text().startswith("<!doctype html>")


def test_a_failed_stage_resumes_with_resume_flag(tmp_path):
    cfg = load_config(_config(tmp_path))
    fake = FakeCli(cfg, fail_at="reconstruct")
    with pytest.raises(StageFailed, match="reconstruct"):
        run_pipeline(cfg, run_cli=fake)
    fake.calls.clear()
    run_pipeline(cfg, run_cli=fake)
    # capture and label are done; the interrupted reconstruct is resumed, then train runs
    assert [c[0] for c in fake.calls] == ["reconstruct", "train"]
    assert fake.calls[0][-1] == "--resume"
    assert "--resume" not in fake.calls[1]


def test_input_content_keys_the_stage(tmp_path):
    cfg = load_config(_config(tmp_path))
    fake = FakeCli(cfg)
    run_pipeline(cfg, run_cli=fake)
    fake.calls.clear()
    (tmp_path / "frames" / "000000.png").write_bytes(b"another frame")
    run_pipeline(cfg, run_cli=fake)
    assert [c[0] for c in fake.calls] == ["capture", "label", "reconstruct", "train"]


def test_hash_paths_depends_on_content_not_mtime(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    (d / "a.txt").write_text("x")
    h1 = hash_paths([d])
    (d / "a.txt").write_text("x")
    assert hash_paths([d], {}) == h1
    (d / "a.txt").write_text("y")
    assert hash_paths([d]) != h1


def test_test_root_adds_predict_align_eval(tmp_path):
    cfgp = _config(tmp_path)
    gt = tmp_path / "gt" / "train" / "000001"
    gt.mkdir(parents=True)
    (gt / "scene_gt.json").write_text("{}")
    cfgp.write_text(cfgp.read_text().replace("    camera: camera.json\n", "    camera: camera.json\n    test_root: gt\n"))
    names = [s.name for s in build_stages(load_config(cfgp), load_config(cfgp).objects[0])]
    assert names == list(STAGES)


@pytest.mark.parametrize(("text", "field"), [
    ("objects: []\n", "objects"),
    ("out: x\nobjects:\n  - {name: a}\n", "objects/0/frames"),
    ("objects:\n  - {name: a, frames: f}\nbogus: 1\n", "bogus"),
    ("objects:\n  - {name: a, frames: f}\nlabel: 3\n", "label"),
])
def test_bad_config_is_typed(tmp_path, text, field):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(InputError) as e:
        load_config(p)
    assert e.value.field == field


def test_cli_bad_config_exits_2(tmp_path, capsys):
    p = tmp_path / "c.yaml"
    p.write_text("objects: [\n")
    assert main(["pipeline", str(p)]) == 2
    assert "c.yaml" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["pipeline.yaml", "two_objects_real.yaml"])
def test_example_configs_load(name):
    cfg = load_config(Path(__file__).resolve().parents[2] / "examples" / name)
    for obj in cfg.objects:
        stages = build_stages(cfg, obj)
        assert [s.name for s in stages][:4] == ["capture", "label", "reconstruct", "train"]


@pytest.mark.parametrize(("extra", "field", "line", "words"), [
    ("label: {metod: board}\n", "label/metod", 9, "has no option --metod"),
    ("label:\n  method: board\n  obj_id: 2\n", "label/obj_id", 11, "set by the pipeline"),
    ("label: {out: elsewhere}\n", "label/out", 9, "set by the pipeline"),  # reconstruct would find no masks
    ("train: {out: elsewhere}\n", "train/out", 9, "set by the pipeline"),  # predict would find no checkpoint
    ("reconstruct_: 1\n", "reconstruct_", 9, "unknown key"),
    ("train: {steps: many}\n", "train", 9, "invalid int value: 'many'"),
])
def test_stage_options_are_checked_before_anything_runs(tmp_path, capsys, extra, field, line, words):
    """A misspelt option, one the pipeline sets itself, or a value its command would refuse fails at
    load, naming the file, line and STAGE/KEY, not hours later when that stage starts."""
    p = _config(tmp_path, extra)
    with pytest.raises(InputError) as e:
        load_config(p)
    assert (e.value.field, e.value.line) == (field, line)
    assert words in str(e.value)
    assert main(["pipeline", str(p)]) == 2
    assert "p.yaml" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_align_section_reaches_the_align_command(tmp_path):
    cfgp = _config(tmp_path, "align: {scale: rigid}\n")
    gt = tmp_path / "gt" / "train" / "000001"
    gt.mkdir(parents=True)
    (gt / "scene_gt.json").write_text("{}")
    cfgp.write_text(cfgp.read_text().replace("    camera: camera.json\n", "    camera: camera.json\n    test_root: gt\n"))
    cfg = load_config(cfgp)
    align = next(s for s in build_stages(cfg, cfg.objects[0]) if s.name == "align")
    assert align.argv[-2:] == ["--scale", "rigid"]
    cfgp.write_text(cfgp.read_text().replace("scale: rigid", "scale: bogus"))
    with pytest.raises(InputError, match="invalid choice: 'bogus'") as e:
        load_config(cfgp)
    assert e.value.field == "align"


def test_a_section_no_stage_uses_is_reported(tmp_path, caplog):
    with caplog.at_level("WARNING", logger="nerfpose.app.pipeline"):
        load_config(_config(tmp_path, "eval: {errors: [mssd]}\n"))
    assert "section 'eval' is not used" in caplog.text and "p.yaml:9" in caplog.text


def test_false_turns_off_an_option_that_is_on_by_default(tmp_path):
    """``refine: false`` reaches predict as --no-refine (its --refine is on by default); a plain switch set
    false (train's --compile) is left out; true is the flag itself."""
    cfgp = _config(tmp_path, "predict: {refine: false}\ntrain: {compile: false}\n")
    gt = tmp_path / "gt" / "train" / "000001"
    gt.mkdir(parents=True)
    (gt / "scene_gt.json").write_text("{}")
    cfgp.write_text(cfgp.read_text().replace("    camera: camera.json\n", "    camera: camera.json\n    test_root: gt\n"))
    cfg = load_config(cfgp)
    stages = {s.name: s for s in build_stages(cfg, cfg.objects[0])}
    assert stages["predict"].argv[-1] == "--no-refine"
    assert not any(a.endswith("compile") for a in stages["train"].argv)
    cfgp.write_text(cfgp.read_text().replace("refine: false", "refine: true"))
    cfg = load_config(cfgp)
    assert next(s for s in build_stages(cfg, cfg.objects[0]) if s.name == "predict").argv[-1] == "--refine"


def test_capture_figures_come_from_the_reports_summary(tmp_path):
    """The pipeline report's capture figures are the capture report's summary (they were read from
    top-level keys the report does not have, so the figures were empty)."""
    import json

    from nerfpose.app.pipeline import _capture_figures

    (tmp_path / "capture_report.json").write_text(json.dumps({
        "method": "board", "metric": True, "frames": [{"kept": True}],
        "summary": {"frames": 30, "kept": 29, "dropped": {"pose_uncertain": 1}, "median_board_rms_px": 0.21}}))
    assert _capture_figures(tmp_path) == {"frames": 30, "kept": 29, "dropped": {"pose_uncertain": 1},
                                          "median_board_rms_px": 0.21, "method": "board", "metric": True}
    assert _capture_figures(tmp_path / "none") == {}
